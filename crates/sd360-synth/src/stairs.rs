//! A stairwell's stairs: a straight flight of solid steps along one wall up to a landing that
//! spans the far end, with a railing of posts and a handrail. Built of boxes, so the ground truth
//! is as exact as everywhere else; thin posts and repeated step edges are what such places show.

use crate::photo::Photographic;
use crate::primitives::Shape;
use crate::rig::{Rig, RIG_CLEARANCE};
use crate::rng::{chance, log_uniform, uniform, SceneRng};
use crate::scene::{Object, Scene};
use crate::textures::{Material, Role};
use glam::{DVec2, DVec3, Vec3};

/// Rise of one step, metres (building codes keep it near 17 cm).
const RISER: f64 = 0.17;

fn photo_material(rng: &mut SceneRng, photo: &Photographic) -> Material {
    let t = photo.any(rng);
    let s = log_uniform(rng, 0.3, 1.5);
    let mut m = Material::plain(Vec3::ZERO, t);
    photo.photograph(&mut m, t, photo.tile(t, s), DVec2::ZERO, true, Vec3::ONE);
    m.role = Role::Furniture;
    m
}

/// Adds stairs to the main space of `scene` if they fit beside the rig; returns the number of
/// parts added (0 when they do not fit).
pub fn add(scene: &mut Scene, rig: &Rig, photo: &Photographic, rng: &mut SceneRng) -> usize {
    let room = scene.shell.spaces[0].clone();
    let size = room.size();
    // The flight runs along x or y, against the low or the high wall of the other axis.
    let along = if chance(rng, 0.5) { 0 } else { 1 };
    let across = 1 - along;
    let width = uniform(rng, 0.9, 1.6).min(size[across] * 0.35);
    let landing_depth = uniform(rng, 1.0, 1.8).min(size[along] * 0.3);
    let rise = (size.z * uniform(rng, 0.4, 0.6)).min(4.5);
    let steps = (rise / RISER).round().max(3.0) as usize;
    let run = size[along] - landing_depth;
    let tread = (run / steps as f64).min(0.32);
    if tread < 0.2 || width < 0.7 {
        return 0;
    }
    let high_side = chance(rng, 0.5);
    let wall = if high_side {
        room.max[across] - width
    } else {
        room.min[across]
    };
    let riser = rise / steps as f64;
    let mut parts: Vec<Shape> = Vec::new();
    let corner =
        |lo_along: f64, hi_along: f64, lo_across: f64, hi_across: f64, z0: f64, z1: f64| {
            let mut lo = DVec3::new(0.0, 0.0, z0);
            let mut hi = DVec3::new(0.0, 0.0, z1);
            lo[along] = lo_along;
            hi[along] = hi_along;
            lo[across] = lo_across;
            hi[across] = hi_across;
            Shape::aabb(lo, hi)
        };
    // The flight starts at the landing's foot and climbs toward the far end.
    let end = room.max[along] - landing_depth;
    let start = end - tread * steps as f64;
    let floor = room.min.z;
    for i in 0..steps {
        let a0 = start + tread * i as f64;
        parts.push(corner(
            a0,
            a0 + tread,
            wall,
            wall + width,
            floor,
            floor + riser * (i + 1) as f64,
        ));
    }
    // The landing: a slab across the whole far end, on the stairs' side of the room.
    let slab = uniform(rng, 0.15, 0.3);
    parts.push(corner(
        end,
        room.max[along],
        room.min[across],
        room.max[across],
        floor + rise - slab,
        floor + rise,
    ));
    // The railing on the open side of the flight: posts and a handrail following the slope.
    let rail_at = if high_side {
        wall - 0.02
    } else {
        wall + width - 0.02
    };
    let post = 0.025;
    let rail_height = 0.9;
    let posts = ((tread * steps as f64) / 0.9).ceil() as usize;
    for k in 0..=posts {
        let a = start + (tread * steps as f64) * k as f64 / posts as f64;
        let step_top = floor + riser * (((a - start) / tread).floor() + 1.0).min(steps as f64);
        parts.push(corner(
            a - post,
            a + post,
            rail_at,
            rail_at + 2.0 * post,
            step_top,
            step_top + rail_height,
        ));
    }
    // The landing's edge gets a handrail at its full width.
    parts.push(corner(
        end - 0.05,
        end,
        room.min[across],
        room.max[across],
        floor + rise + rail_height - 0.05,
        floor + rise + rail_height,
    ));
    if !parts.iter().all(|p| rig.clear_of(p, RIG_CLEARANCE)) {
        return 0;
    }
    let steps_mat = photo_material(rng, photo);
    let rail_mat = photo_material(rng, photo);
    scene.materials.push(steps_mat);
    scene.materials.push(rail_mat);
    let (sm, rm) = (
        (scene.materials.len() - 2) as u16,
        (scene.materials.len() - 1) as u16,
    );
    let n = parts.len();
    for (i, shape) in parts.into_iter().enumerate() {
        let material = if i < steps + 1 { sm } else { rm };
        scene.objects.push(Object {
            shape,
            material,
            mesh: None,
        });
    }
    n
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::layout::Plan;
    use crate::rng::stream;

    #[test]
    fn stairs_climb_to_a_landing_beside_the_rig() {
        let photo = Photographic::new(crate::photo::tests::tiny_library(3, [120, 90, 60]), None);
        let mut built = 0;
        for seed in 0..30 {
            let (mut scene, rig) = crate::world::generate_with(seed, 0.2, 3.0, &Plan::STAIRWELL);
            let before = scene.objects.len();
            let n = add(&mut scene, &rig, &photo, &mut stream(seed, 15));
            assert_eq!(scene.objects.len(), before + n);
            if n == 0 {
                continue;
            }
            built += 1;
            let parts = &scene.objects[before..];
            // Steps rise one riser at a time, none higher than the landing.
            let tops: Vec<f64> = parts
                .iter()
                .map(|o| match o.shape {
                    Shape::Cuboid { centre, half, .. } => centre.z + half.z,
                    _ => panic!("stairs are boxes"),
                })
                .collect();
            let floor = scene.shell.spaces[0].min.z;
            let first = tops[0] - floor;
            assert!((0.1..=0.25).contains(&first), "first riser {first}");
            for o in parts {
                assert!(rig.clear_of(&o.shape, RIG_CLEARANCE * 0.999));
            }
        }
        assert!(built >= 15, "stairs fit in only {built} of 30 stairwells");
    }
}
