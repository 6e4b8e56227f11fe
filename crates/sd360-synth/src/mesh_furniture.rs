//! Furniture meshes placed in a photographic scene: on floors, hanging from ceilings (lights), and
//! in cluttered scenes anywhere in the air, each with its catalogue materials and textures.

use crate::mesh::MeshRef;
use crate::photo::Photographic;
use crate::primitives::Shape;
use crate::rig::{Rig, RIG_CLEARANCE};
use crate::rng::{chance, int, log_uniform, uniform, weighted, SceneRng};
use crate::scene::{Object, Scene};
use crate::shell::{Space, SpaceKind};
use crate::textures::{Material, Role};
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
    let tables = table_tops(scene);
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
        let turn = int(rng, 0, 3) as f64 * FRAC_PI_2 + uniform(rng, -0.05, 0.05);
        let lights = (mesh.category == "Lights" && !space.open_top) as u8 as f64;
        let spot = weighted(
            rng,
            &[0.35, 0.3, 0.2, 0.15 * lights, 0.4 * floating as u8 as f64],
        );
        let Some((centre, yaw)) = (match spot {
            1 => against_wall(rng, &space, half),
            2 => on_top(rng, &tables, half),
            _ => {
                let margin = half.x.hypot(half.y);
                let size = space.size();
                if size.x < 2.0 * margin || size.y < 2.0 * margin || size.z < 2.0 * half.z + 0.02 {
                    continue;
                }
                let x = uniform(rng, space.min.x + margin, space.max.x - margin);
                let y = uniform(rng, space.min.y + margin, space.max.y - margin);
                let z = match spot {
                    3 => space.max.z - half.z - 0.001,
                    4 => uniform(rng, space.min.z + half.z, space.max.z - half.z),
                    _ => space.min.z + half.z + 0.001,
                };
                let yaw = if chance(rng, 0.6) {
                    turn
                } else {
                    uniform(rng, -PI, PI)
                };
                Some((DVec3::new(x, y, z), yaw))
            }
        }) else {
            continue;
        };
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
                let tile = DVec2::splat(mesh.uv_metres * scale);
                photo.photograph(&mut m, t, tile, DVec2::ZERO, true, glam::Vec3::ONE);
            } else if recolour && chance(rng, 0.5) {
                // Catalogue colours are flat: some parts get a photograph instead.
                let t = photo.any(rng);
                let tile = DVec2::splat(log_uniform(rng, 0.2, 1.0));
                photo.photograph(&mut m, t, tile, DVec2::ZERO, true, glam::Vec3::ONE);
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

/// Against one of the space's walls, its back to it and its front (+y) into the room.
fn against_wall(rng: &mut SceneRng, space: &Space, half: DVec3) -> Option<(DVec3, f64)> {
    let side = int(rng, 0, 3);
    let (axis, dir) = (side / 2, if side % 2 == 1 { 1.0 } else { -1.0 });
    let along = 1 - axis;
    let (lo, hi) = (space.min[along] + half.x, space.max[along] - half.x);
    if hi <= lo || space.size()[axis] < 2.0 * half.y || space.size().z < 2.0 * half.z + 0.02 {
        return None;
    }
    // The item's front (−sin yaw, cos yaw) must point away from the wall, along −dir on `axis`.
    let mut inward = DVec2::ZERO;
    inward[axis] = -dir;
    let yaw = (-inward.x).atan2(inward.y);
    let wall = if dir > 0.0 {
        space.max[axis]
    } else {
        space.min[axis]
    };
    let mut c = DVec3::new(0.0, 0.0, space.min.z + half.z + 0.001);
    c[along] = uniform(rng, lo, hi);
    c[axis] = wall - dir * (half.y + 0.005);
    Some((c, yaw))
}

/// A box of the scene whose top is at table height (a table, a cabinet, a shelf board):
/// centre, half size, cos and sin of its yaw.
type TableTop = (DVec3, DVec3, f64, f64);

/// The boxes small meshes may stand on. Meshes never become tables, so the list made before
/// placing them holds throughout.
fn table_tops(scene: &Scene) -> Vec<TableTop> {
    let floor = scene.shell.spaces[0].min.z;
    scene
        .objects
        .iter()
        .filter(|o| o.mesh.is_none())
        .filter_map(|o| match o.shape {
            Shape::Cuboid {
                centre,
                half: h,
                cos,
                sin,
            } => Some((centre, h, cos, sin)),
            _ => None,
        })
        .filter(|&(c, h, _, _)| (0.35..=1.3).contains(&(c.z + h.z - floor)) && h.z < 0.6)
        .collect()
}

/// On one of the `tables` wide enough, turned as it is.
fn on_top(rng: &mut SceneRng, tables: &[TableTop], half: DVec3) -> Option<(DVec3, f64)> {
    if half.z > 0.35 {
        return None; // only small things stand on tables
    }
    let tops: Vec<TableTop> = tables
        .iter()
        .copied()
        .filter(|&(_, h, _, _)| h.x >= half.x && h.y >= half.y)
        .collect();
    if tops.is_empty() {
        return None;
    }
    let (c, h, cos, sin) = tops[int(rng, 0, tops.len() - 1)];
    let (dx, dy) = (
        uniform(rng, -(h.x - half.x), h.x - half.x),
        uniform(rng, -(h.y - half.y), h.y - half.y),
    );
    let centre = DVec3::new(
        c.x + cos * dx - sin * dy,
        c.y + sin * dx + cos * dy,
        c.z + h.z + half.z + 0.001,
    );
    Some((centre, sin.atan2(cos)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::mesh::{Mesh, MeshLibrary, MeshMaterial};
    use crate::rng::stream;

    /// A box mesh of the given size.
    fn cube(size: [f64; 3], category: &str) -> Mesh {
        let m = MeshMaterial::matte(glam::Vec3::ONE, None);
        Mesh::from_boxes(
            "cube",
            category,
            &[(DVec3::ZERO, DVec3::from(size), 0)],
            vec![m],
        )
    }

    #[test]
    fn meshes_stand_on_floors_against_walls_and_on_tables() {
        let lib = MeshLibrary {
            meshes: vec![
                cube([0.8, 0.5, 0.9], "Living room"),
                cube([0.2, 0.15, 0.25], "Kitchen"),
            ],
            skipped: Vec::new(),
            digest: 1,
        };
        let photo = Photographic::new(crate::photo::tests::tiny_library(2, [99, 99, 99]), None)
            .with_furniture(lib);
        let (mut walls, mut tables, mut floors) = (0, 0, 0);
        for seed in 0..40 {
            let (mut scene, rig) = crate::world::generate(seed, 0.2, 3.0);
            let before = scene.objects.len();
            let n = place(&mut scene, &rig, &photo, &mut stream(seed, 14), false);
            let floor = scene.shell.spaces[0].min.z;
            for o in &scene.objects[before..before + n] {
                assert!(rig.clear_of(&o.shape, RIG_CLEARANCE * 0.999));
                let Shape::Cuboid { centre, half, .. } = o.shape else {
                    panic!("not a box")
                };
                assert!(scene.shell.contains(centre, 0.0));
                let bottom = centre.z - half.z;
                if (bottom - floor).abs() > 0.01 {
                    // Not on the floor: on some other box's top.
                    assert!(
                        scene.objects[..before].iter().any(|b| match b.shape {
                            Shape::Cuboid {
                                centre: c, half: h, ..
                            } => (c.z + h.z - bottom).abs() < 0.01,
                            _ => false,
                        }),
                        "seed {seed}: floats at {bottom}"
                    );
                    tables += 1;
                } else {
                    let (lo, hi) = o.shape.footprint();
                    let touches = scene.shell.spaces.iter().any(|s| {
                        (lo.x - s.min.x).abs() < 0.02
                            || (s.max.x - hi.x).abs() < 0.02
                            || (lo.y - s.min.y).abs() < 0.02
                            || (s.max.y - hi.y).abs() < 0.02
                    });
                    if touches {
                        walls += 1;
                    } else {
                        floors += 1;
                    }
                }
            }
        }
        assert!(
            walls > 10 && tables > 5 && floors > 10,
            "{walls} {tables} {floors}"
        );
    }
}
