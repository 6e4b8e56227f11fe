//! Furniture meshes placed in a photographic scene: on floors, hanging from ceilings (lights), and
//! in cluttered scenes anywhere in the air, each with its catalogue materials and textures.

use crate::mesh::MeshRef;
use crate::photo::Photographic;
use crate::primitives::Shape;
use crate::rig::{Rig, RIG_CLEARANCE};
use crate::rng::{chance, int, log_uniform, uniform, weighted, SceneRng};
use crate::scene::{Object, Scene};
use crate::shell::SpaceKind;
use crate::textures::{Material, Pattern, Role};
use glam::{DVec2, DVec3};
use std::f64::consts::{FRAC_PI_2, PI};

/// Meshes a scene gets: (fewest, most).
pub const MESHES_PER_SCENE: (usize, usize) = (3, 12);

/// Places meshes; `floating` (cluttered scenes) lets a share of them hang anywhere. Returns how
/// many were placed.
pub fn place(
    scene: &mut Scene,
    rig: &Rig,
    photo: &Photographic,
    rng: &mut SceneRng,
    floating: bool,
) -> usize {
    let Some(lib) = photo.furniture.clone() else {
        return 0;
    };
    scene.meshes = Some(lib.clone());
    let spaces: Vec<usize> = (0..scene.shell.spaces.len())
        .filter(|&i| scene.shell.spaces[i].kind != SpaceKind::Passage)
        .collect();
    let areas: Vec<f64> = spaces
        .iter()
        .map(|&i| {
            let s = scene.shell.spaces[i].size();
            s.x * s.y
        })
        .collect();
    let wanted = int(rng, MESHES_PER_SCENE.0, MESHES_PER_SCENE.1);
    let mut placed = 0;
    for _ in 0..wanted * 8 {
        if placed == wanted {
            break;
        }
        let k = int(rng, 0, lib.meshes.len() - 1);
        let mesh = &lib.meshes[k];
        let scale = log_uniform(rng, 0.85, 1.15);
        let half = mesh.size * (scale * 0.5);
        let space = scene.shell.spaces[spaces[weighted(rng, &areas)]].clone();
        let yaw = if chance(rng, 0.6) {
            int(rng, 0, 3) as f64 * FRAC_PI_2 + uniform(rng, -0.05, 0.05)
        } else {
            uniform(rng, -PI, PI)
        };
        let margin = half.x.hypot(half.y);
        let size = space.size();
        if size.x < 2.0 * margin || size.y < 2.0 * margin || size.z < 2.0 * half.z + 0.02 {
            continue;
        }
        let x = uniform(rng, space.min.x + margin, space.max.x - margin);
        let y = uniform(rng, space.min.y + margin, space.max.y - margin);
        let z = if floating && chance(rng, 0.4) {
            uniform(rng, space.min.z + half.z, space.max.z - half.z)
        } else if mesh.category == "Lights" && chance(rng, 0.4) {
            space.max.z - half.z - 0.001
        } else {
            space.min.z + half.z + 0.001
        };
        let centre = DVec3::new(x, y, z);
        let shape = Shape::cuboid(centre, half, yaw);
        if !rig.clear_of(&shape, RIG_CLEARANCE) || !scene.shell.contains(centre, 0.0) {
            continue;
        }
        let base = scene.materials.len();
        let recolour = chance(rng, 0.3);
        for (j, mm) in mesh.materials.iter().enumerate() {
            let mut m = Material::plain(mm.kd, (k * 131 + j) as u32);
            m.role = Role::Furniture;
            m.gloss = mm.gloss;
            m.shininess = mm.shininess;
            if let Some(t) = mm.library_texture {
                photograph(&mut m, t, mesh.uv_metres * scale, mm.kd);
            } else if recolour && chance(rng, 0.5) {
                // Catalogue colours are flat: some parts get a photograph instead.
                let t = photo.any(rng);
                let mean = photo.library.textures[t as usize].mean;
                photograph(&mut m, t, log_uniform(rng, 0.2, 1.0), mean);
            }
            scene.materials.push(m);
        }
        scene.objects.push(Object {
            shape,
            material: base as u16,
            mesh: Some(MeshRef {
                mesh: k as u32,
                scale,
            }),
        });
        placed += 1;
    }
    placed
}

/// Puts library texture `t` on `m`, `tile` metres per repeat; `mean` is its average albedo.
fn photograph(m: &mut Material, t: u32, tile: f64, mean: glam::Vec3) {
    m.pattern = Pattern::Image {
        texture: t,
        tile: DVec2::splat(tile),
        offset: DVec2::ZERO,
        wrap: true,
    };
    m.a = glam::Vec3::ONE;
    m.b = mean;
}
