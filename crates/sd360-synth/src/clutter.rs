//! Clutter, after FlyingThings3D: many objects at random places and depths with random
//! photographs on them. A network can only get such a scene right by matching the two views; the
//! room's usual layout says nothing about where a floating box is.

use crate::photo::Photographic;
use crate::primitives::Shape;
use crate::rig::{Rig, RIG_CLEARANCE};
use crate::rng::{chance, int, log_uniform, normal, uniform, SceneRng};
use crate::scene::{Object, Scene};
use crate::shell::SpaceKind;
use crate::textures::{Material, Role};
use glam::{DVec2, DVec3, Vec3};

/// Share of photographic scenes that get clutter.
pub const CLUTTER_SHARE: f64 = 0.3;
/// Objects a cluttered scene gets at most (on top of its furniture).
pub const MAX_CLUTTER: usize = 60;

/// A random direction, uniform on the sphere.
fn direction(rng: &mut SceneRng) -> DVec3 {
    DVec3::new(normal(rng), normal(rng), normal(rng)).normalize_or(DVec3::X)
}

fn random_shape(rng: &mut SceneRng, centre: DVec3) -> Shape {
    let size = log_uniform(rng, 0.04, 0.6);
    match int(rng, 0, 4) {
        0 | 1 => {
            let half = DVec3::new(
                size * uniform(rng, 0.2, 1.0),
                size * uniform(rng, 0.2, 1.0),
                size * uniform(rng, 0.2, 1.0),
            );
            Shape::cuboid(centre, half, uniform(rng, -3.2, 3.2))
        }
        2 => {
            // Thin poles and slabs too: thin structures are what layout priors miss first.
            let half = if chance(rng, 0.5) {
                DVec3::new(size * 0.06, size * 0.06, size * 2.0)
            } else {
                DVec3::new(size * 1.5, size * 1.2, size * 0.05)
            };
            Shape::cuboid(centre, half, uniform(rng, -3.2, 3.2))
        }
        3 => Shape::Sphere {
            centre,
            radius: size,
        },
        _ => {
            let h = size * uniform(rng, 0.5, 4.0);
            Shape::Cylinder {
                base: centre - DVec3::Z * (h / 2.0),
                radius: size * uniform(rng, 0.1, 0.8),
                height: h,
            }
        }
    }
}

fn material(rng: &mut SceneRng, photo: &Photographic) -> Material {
    let texture = photo.any(rng);
    let s = log_uniform(rng, 0.1, 1.2);
    let k = (normal(rng) * 0.2).exp() as f32;
    let angle = uniform(rng, 0.0, std::f64::consts::TAU);
    let mut m = Material::plain(Vec3::ZERO, rng_u32(rng));
    let offset = DVec2::new(uniform(rng, 0.0, 5.0), uniform(rng, 0.0, 5.0));
    photo.photograph(
        &mut m,
        texture,
        photo.tile(texture, s),
        offset,
        true,
        Vec3::splat(k),
    );
    m.rot = (angle.cos(), angle.sin());
    m.role = Role::Other;
    if chance(rng, 0.2) {
        m.gloss = log_uniform(rng, 0.03, 0.5) as f32;
        m.shininess = log_uniform(rng, 10.0, 400.0) as f32;
    }
    m
}

fn rng_u32(rng: &mut SceneRng) -> u32 {
    int(rng, 0, u32::MAX as usize) as u32
}

/// Adds clutter to a scene, keeping clear of the rig and with every object's centre in free
/// space. Returns how many objects were added.
pub fn add(scene: &mut Scene, rig: &Rig, photo: &Photographic, rng: &mut SceneRng) -> usize {
    let wanted = int(rng, 15, MAX_CLUTTER);
    let middle = rig.bottom + DVec3::Z * (rig.baseline / 2.0);
    let mut added = 0;
    for _ in 0..wanted * 4 {
        if added == wanted {
            break;
        }
        // Distances spread over orders of magnitude, so near and far objects are equally common.
        let centre = middle + direction(rng) * log_uniform(rng, 0.45, 9.0);
        let shape = random_shape(rng, centre);
        let inside = scene
            .shell
            .spaces
            .iter()
            .any(|s| s.kind != SpaceKind::Passage && s.contains(centre, 0.02));
        if !inside || !rig.clear_of(&shape, RIG_CLEARANCE) {
            continue;
        }
        let m = material(rng, photo);
        scene.materials.push(m);
        scene.objects.push(Object {
            shape,
            material: (scene.materials.len() - 1) as u16,
            mesh: None,
        });
        added += 1;
    }
    added
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream;
    use crate::textures::Pattern;

    #[test]
    fn clutter_is_in_free_space_and_clear_of_the_rig() {
        let photo = Photographic::new(crate::photo::tests::tiny_library(4, [90, 90, 90]), None);
        let mut total = 0;
        for seed in 0..20 {
            let (mut scene, rig) = crate::world::generate(seed, 0.2, 3.14);
            let before = scene.objects.len();
            let n = add(&mut scene, &rig, &photo, &mut stream(seed, 10));
            assert_eq!(scene.objects.len(), before + n);
            for o in &scene.objects[before..] {
                assert!(rig.clear_of(&o.shape, RIG_CLEARANCE * 0.999));
                assert!(scene.shell.contains(o.shape.bounding_sphere().0, 0.0));
                let m = &scene.materials[o.material as usize];
                assert!(matches!(m.pattern, Pattern::Image { .. }));
            }
            total += n;
        }
        assert!(total > 20 * 10, "only {total} clutter objects in 20 scenes");
    }
}
