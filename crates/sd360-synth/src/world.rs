//! One random scene and rig from one seed: floor plan, rig position, furniture, lights, ambient.

use crate::furniture::Placer;
use crate::layout::{generate_shell, Plan};
use crate::materials;
use crate::rig::{place_rig, Rig};
use crate::rng::{log_uniform, normal, stream, uniform};
use crate::scene::{Light, Scene};
use crate::shell::CEILING;
use glam::{DVec3, Vec3};

/// How far the rig keeps from the walls of the space it stands in, metres. Closer, one wall fills
/// half the panorama, which real captures avoid.
const WALL_MARGIN: f64 = 0.6;
/// How far the sun is put, metres: far enough for parallel light over a courtyard.
const SUN_DISTANCE: f64 = 2000.0;

/// Scene and rig of a pair. `max_yaw` (radians) bounds the rig's turn about the vertical.
pub fn generate(pair_seed: u64, baseline: f64, max_yaw: f64) -> (Scene, Rig) {
    generate_with(pair_seed, baseline, max_yaw, &Plan::ROOM)
}

/// [`generate`] with the main space drawn from `plan`.
pub fn generate_with(pair_seed: u64, baseline: f64, max_yaw: f64, plan: &Plan) -> (Scene, Rig) {
    let mut rng = stream(pair_seed, 1);
    let mut materials = Vec::new();
    let shell = generate_shell(&mut rng, &mut materials, plan);
    let rig = place_rig(&mut rng, &shell, baseline, WALL_MARGIN, max_yaw);
    let (objects, mut lights) = {
        let mut placer = Placer::new(&mut rng, &shell, rig, &mut materials);
        placer.furnish();
        (placer.objects, placer.lights)
    };
    let mut shell = shell;
    let ambient = if plan.open {
        // The sky, one material for every open top, and the sun far above.
        materials.push(materials::sky(&mut rng));
        let sky = (materials.len() - 1) as u16;
        for s in shell.spaces.iter_mut().filter(|s| s.open_top) {
            s.materials[CEILING] = sky;
        }
        let elevation = uniform(&mut rng, 0.25, 1.4);
        let azimuth = uniform(&mut rng, -std::f64::consts::PI, std::f64::consts::PI);
        let toward = DVec3::new(
            elevation.cos() * azimuth.cos(),
            elevation.cos() * azimuth.sin(),
            elevation.sin(),
        );
        let centre = rig.bottom + toward * SUN_DISTANCE;
        // The sun's disc is half a degree wide: soft shadow edges a few centimetres wide.
        let across = toward.cross(DVec3::Z).normalize_or(DVec3::X);
        let up = across.cross(toward);
        let r = SUN_DISTANCE * 0.0044;
        let points = [(-1.0, -1.0), (1.0, 1.0), (1.0, -1.0), (-1.0, 1.0)]
            .map(|(a, b)| centre + across * (a * r) + up * (b * r));
        let irradiance = log_uniform(&mut rng, 2.0, 8.0);
        let warm = Vec3::new(1.0, 0.95, 0.85) + Vec3::splat(normal(&mut rng) as f32 * 0.03);
        lights.push(Light {
            points,
            intensity: warm * (irradiance * SUN_DISTANCE * SUN_DISTANCE) as f32,
            far: true,
        });
        Vec3::new(0.8, 0.9, 1.1) * (irradiance * uniform(&mut rng, 0.1, 0.5)) as f32
    } else {
        if lights.is_empty() {
            // Every space refused a fixture (tiny spaces): hang one above the rig.
            let p = rig.top() + DVec3::Z * 0.3;
            lights.push(Light {
                points: [p; 4],
                intensity: Vec3::splat(4.0),
                far: false,
            });
        }
        // Ambient as a share of a typical light's irradiance across a room: from moody to flat.
        let room_height = shell.spaces[0].size().z;
        let typical = lights
            .iter()
            .map(|l| l.intensity / (room_height * room_height) as f32)
            .fold(Vec3::ZERO, |a, b| a + b)
            / lights.len() as f32;
        typical * uniform(&mut rng, 0.05, 0.45) as f32
    };
    (
        Scene {
            shell,
            objects,
            materials,
            lights,
            ambient,
            textures: None,
            meshes: None,
        },
        rig,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::RIG_CLEARANCE;

    #[test]
    fn scenes_are_furnished_lit_and_keep_clear_of_the_rig() {
        let mut objects = 0;
        for seed in 0..60u64 {
            let (scene, rig) = generate(seed * 7919, 0.2, std::f64::consts::PI);
            assert!(!scene.lights.is_empty() && scene.lights.len() <= crate::furniture::MAX_LIGHTS);
            assert!(scene.shell.contains(rig.bottom, 0.1) && scene.shell.contains(rig.top(), 0.1));
            let h = rig.bottom.z - scene.shell.spaces[0].min.z;
            assert!((0.8..=1.8).contains(&h), "bottom camera at {h} m");
            for o in &scene.objects {
                assert!(rig.clear_of(&o.shape, RIG_CLEARANCE * 0.999));
            }
            objects += scene.objects.len();
        }
        assert!(
            objects > 60 * 10,
            "scenes too empty: {objects} objects in 60"
        );
    }
}
