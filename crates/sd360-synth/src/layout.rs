//! Floor plans: a box room, sometimes with an arm (L or T shape), and doorways or openings through
//! thick walls into farther rooms and halls.

use crate::materials;
use crate::rng::{chance, int, log_uniform, uniform, weighted, SceneRng};
use crate::shell::{Shell, Space, SpaceKind};
use crate::textures::Material;
use glam::DVec3;

/// Materials of one room: walls, floor, ceiling, in [`Space::materials`] order.
fn room_materials(rng: &mut SceneRng, materials: &mut Vec<Material>) -> [u16; 6] {
    let mut add = |m: Material| {
        materials.push(m);
        (materials.len() - 1) as u16
    };
    let wall = add(materials::wall(rng));
    let mut walls = [wall; 4];
    // An accent wall now and then.
    if chance(rng, 0.3) {
        walls[int(rng, 0, 3)] = add(materials::wall(rng));
    }
    let floor = add(materials::floor(rng));
    let ceiling = add(materials::ceiling(rng));
    [walls[0], walls[1], walls[2], walls[3], floor, ceiling]
}

/// Axis (0 = x, 1 = y) and direction (+1 / −1) of a space's wall `side` (face index 0..4).
fn side_axis(side: usize) -> (usize, f64) {
    (side / 2, if side % 2 == 1 { 1.0 } else { -1.0 })
}

/// The main space's proportions: width and depth log-uniform, the depth kept within `aspect` of
/// the width, height uniform; metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plan {
    pub width: (f64, f64),
    pub depth: (f64, f64),
    pub aspect: f64,
    pub height: (f64, f64),
    /// Open to the sky (the height is that of the walls).
    pub open: bool,
}

impl Plan {
    /// The procedural style's rooms (renderer version 1).
    pub const ROOM: Plan = Plan {
        width: (2.5, 12.0),
        depth: (2.5, 12.0),
        aspect: 3.5,
        height: (2.4, 4.0),
        open: false,
    };
    /// Rooms from box rooms to large living spaces.
    pub const WIDE_ROOM: Plan = Plan {
        width: (2.0, 15.0),
        depth: (2.0, 15.0),
        aspect: 4.0,
        height: (2.3, 4.2),
        open: false,
    };
    pub const HALL: Plan = Plan {
        width: (8.0, 25.0),
        depth: (8.0, 25.0),
        aspect: 3.0,
        height: (4.0, 9.0),
        open: false,
    };
    pub const CORRIDOR: Plan = Plan {
        width: (1.4, 3.0),
        depth: (8.0, 30.0),
        aspect: 25.0,
        height: (2.3, 3.5),
        open: false,
    };
    /// A courtyard: walls all round, the sky above.
    pub const COURTYARD: Plan = Plan {
        width: (6.0, 30.0),
        depth: (6.0, 30.0),
        aspect: 3.0,
        height: (3.0, 12.0),
        open: true,
    };
    /// A stairwell: high enough for a flight of stairs up to a landing.
    pub const STAIRWELL: Plan = Plan {
        width: (3.5, 9.0),
        depth: (5.0, 12.0),
        aspect: 3.0,
        height: (4.5, 8.0),
        open: false,
    };
    pub const OPEN_PLAN: Plan = Plan {
        width: (10.0, 25.0),
        depth: (8.0, 20.0),
        aspect: 3.0,
        height: (2.6, 3.6),
        open: false,
    };
}

/// The photographic style's plans and how often each is drawn.
pub const PHOTOGRAPHIC_PLANS: [(Plan, f64); 6] = [
    (Plan::WIDE_ROOM, 0.45),
    (Plan::HALL, 0.12),
    (Plan::CORRIDOR, 0.12),
    (Plan::OPEN_PLAN, 0.11),
    (Plan::COURTYARD, 0.11),
    (Plan::STAIRWELL, 0.09),
];

pub fn generate_shell(rng: &mut SceneRng, materials: &mut Vec<Material>, plan: &Plan) -> Shell {
    let w = log_uniform(rng, plan.width.0, plan.width.1);
    let d = log_uniform(rng, plan.depth.0, plan.depth.1)
        .clamp(w / plan.aspect, w * plan.aspect)
        .min(plan.depth.1);
    let h = uniform(rng, plan.height.0, plan.height.1);
    let mats = room_materials(rng, materials);
    let mut spaces = vec![Space {
        min: DVec3::ZERO,
        max: DVec3::new(w, d, h),
        materials: mats,
        kind: SpaceKind::Room,
        open_top: plan.open,
    }];

    if chance(rng, 0.4) {
        add_arm(rng, &mut spaces, mats);
    }
    let doors = weighted(rng, &[0.3, 0.45, 0.25]);
    for _ in 0..doors {
        // A few tries: a side may be taken by the arm or too short for a door.
        for _ in 0..8 {
            if add_door(rng, &mut spaces, materials) {
                break;
            }
        }
    }
    Shell { spaces }
}

/// An arm off one side of the room, overlapping into it so the union has no wall between them.
fn add_arm(rng: &mut SceneRng, spaces: &mut Vec<Space>, mats: [u16; 6]) {
    let room = spaces[0].clone();
    let side = int(rng, 0, 3);
    let (axis, dir) = side_axis(side);
    let along = 1 - axis;
    let length = room.size()[along];
    let width = uniform(rng, 1.5, (0.8 * length).max(1.6)).min(length);
    // Flush with an end (an L) more often than in the middle (a T).
    let offset = if chance(rng, 0.6) {
        if chance(rng, 0.5) {
            0.0
        } else {
            length - width
        }
    } else {
        uniform(rng, 0.0, length - width)
    };
    let reach = uniform(rng, 1.5, 6.0);
    let height = if chance(rng, 0.7) {
        room.max.z
    } else {
        uniform(rng, 2.4, room.max.z.max(2.41))
    };
    let mut min = room.min;
    let mut max = room.max;
    min[along] = room.min[along] + offset;
    max[along] = min[along] + width;
    if dir > 0.0 {
        min[axis] = room.max[axis] - 0.5;
        max[axis] = room.max[axis] + reach;
    } else {
        max[axis] = room.min[axis] + 0.5;
        min[axis] = room.min[axis] - reach;
    }
    max.z = height;
    spaces.push(Space {
        min,
        max,
        materials: mats,
        kind: SpaceKind::Room,
        open_top: room.open_top,
    });
}

/// A doorway (or a raised opening) in an outer wall of a room space, and the space behind it.
/// Returns false, changing nothing, when the chosen spot does not work.
fn add_door(rng: &mut SceneRng, spaces: &mut Vec<Space>, materials: &mut Vec<Material>) -> bool {
    let rooms: Vec<usize> = (0..spaces.len())
        .filter(|&i| spaces[i].kind == SpaceKind::Room)
        .collect();
    let host = spaces[rooms[int(rng, 0, rooms.len() - 1)]].clone();
    let side = int(rng, 0, 3);
    let (axis, dir) = side_axis(side);
    let along = 1 - axis;
    let span = host.size()[along];
    let wide_opening = chance(rng, 0.2);
    let width = if wide_opening {
        uniform(rng, 1.5, 3.5)
    } else {
        uniform(rng, 0.7, 1.6)
    }
    .min(span - 0.4);
    if width < 0.6 {
        return false;
    }
    let (sill, top) = if chance(rng, 0.25) {
        // A window-like opening through to another space.
        let sill = uniform(rng, 0.6, 1.1);
        (sill, (sill + uniform(rng, 0.8, 1.4)).min(host.max.z - 0.15))
    } else {
        (0.0, uniform(rng, 1.9, 2.4).min(host.max.z - 0.1))
    };
    if top - sill < 0.5 {
        return false;
    }
    let centre = uniform(
        rng,
        host.min[along] + 0.2 + width / 2.0,
        host.max[along] - 0.2 - width / 2.0,
    );
    let thickness = uniform(rng, 0.08, 0.3);
    let wall = if dir > 0.0 {
        host.max[axis]
    } else {
        host.min[axis]
    };

    // The passage, overlapping a centimetre into the host and the space beyond.
    let mut pmin = DVec3::new(0.0, 0.0, host.min.z + sill);
    let mut pmax = DVec3::new(0.0, 0.0, host.min.z + top);
    pmin[along] = centre - width / 2.0;
    pmax[along] = centre + width / 2.0;
    let (a0, a1) = (wall - dir * 0.01, wall + dir * (thickness + 0.01));
    pmin[axis] = a0.min(a1);
    pmax[axis] = a0.max(a1);

    // The space beyond: any size from a corridor to a hall, its wall range covering the passage.
    let depth = log_uniform(rng, 1.2, 15.0);
    let breadth = uniform(rng, (width + 0.6).max(1.5), 15.0);
    let lo = uniform(rng, pmax[along] + 0.2 - breadth, pmin[along] - 0.2);
    let mut bmin = DVec3::new(0.0, 0.0, host.min.z);
    let mut bmax = DVec3::new(
        0.0,
        0.0,
        host.min.z + uniform(rng, (top + 0.3).max(2.4), 5.0),
    );
    bmin[along] = lo;
    bmax[along] = lo + breadth;
    let (b0, b1) = (wall + dir * thickness, wall + dir * (thickness + depth));
    bmin[axis] = b0.min(b1);
    bmax[axis] = b0.max(b1);
    let beyond = Space {
        min: bmin,
        max: bmax,
        materials: [0; 6],
        kind: SpaceKind::Beyond,
        open_top: false,
    };
    // The passage must lead out of the room, not into another part of it, and the new space must
    // not cut into existing ones (walls between spaces need their thickness).
    let leads_inside = [0.01, 0.5, 0.99].iter().any(|&f| {
        let mut p = (pmin + pmax) * 0.5;
        p[along] = pmin[along] + f * (pmax[along] - pmin[along]);
        p[axis] = wall + dir * 0.02;
        spaces.iter().any(|s| s.contains(p, 0.0))
    });
    if leads_inside {
        return false;
    }
    if spaces.iter().any(|s| s.overlaps(&beyond, 0.05)) {
        return false;
    }
    let beyond_mats = room_materials(rng, materials);
    let jamb = if chance(rng, 0.6) {
        host.materials[side]
    } else {
        materials.push(materials::furniture(rng, false));
        (materials.len() - 1) as u16
    };
    let mut passage_mats = [jamb; 6];
    passage_mats[crate::shell::FLOOR] = host.materials[crate::shell::FLOOR];
    spaces.push(Space {
        min: pmin,
        max: pmax,
        materials: passage_mats,
        kind: SpaceKind::Passage,
        open_top: false,
    });
    spaces.push(Space {
        materials: beyond_mats,
        ..beyond
    });
    true
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::stream;

    #[test]
    fn shells_are_closed_rooms_of_the_promised_size() {
        for seed in 0..200 {
            let mut rng = stream(seed, 1);
            let mut mats = Vec::new();
            let shell = generate_shell(&mut rng, &mut mats, &Plan::ROOM);
            let room = &shell.spaces[0];
            let size = room.size();
            assert!(
                (2.5..=12.0).contains(&size.x) && (2.5..=12.0).contains(&size.y),
                "{size}"
            );
            assert!((2.4..=4.0).contains(&size.z));
            for s in &shell.spaces {
                assert!(s.materials.iter().all(|&m| (m as usize) < mats.len()));
            }
            // From the middle of the room, every direction ends on a surface.
            let o = (room.min + room.max) * 0.5;
            for k in 0..64 {
                let a = k as f64 * 0.7;
                let dir = DVec3::new(a.cos(), a.sin(), (k as f64 * 0.37).sin()).normalize();
                let hit = shell.exit(&crate::primitives::Ray { origin: o, dir });
                assert!(
                    hit.is_some_and(|h| h.t.is_finite() && h.t > 0.0),
                    "seed {seed}"
                );
            }
        }
    }
}

#[cfg(test)]
mod plan_tests {
    use super::*;
    use crate::rng::stream;

    #[test]
    fn every_plan_gives_closed_spaces_of_its_size() {
        for (plan, _) in PHOTOGRAPHIC_PLANS {
            for seed in 0..50 {
                let mut mats = Vec::new();
                let shell = generate_shell(&mut stream(seed, 1), &mut mats, &plan);
                let size = shell.spaces[0].size();
                let (w, d) = (size.x, size.y);
                assert!(
                    (plan.width.0..=plan.width.1).contains(&w),
                    "{plan:?}: {size}"
                );
                assert!(
                    d <= plan.depth.1 && d >= w / plan.aspect - 1e-9,
                    "{plan:?}: {size}"
                );
                assert!((plan.height.0..=plan.height.1).contains(&size.z));
                let o = (shell.spaces[0].min + shell.spaces[0].max) * 0.5;
                for k in 0..32 {
                    let a = k as f64 * 0.7;
                    let dir = DVec3::new(a.cos(), a.sin(), (k as f64 * 0.37).sin()).normalize();
                    let hit = shell.exit(&crate::primitives::Ray { origin: o, dir });
                    assert!(hit.is_some_and(|h| h.t.is_finite() && h.t > 0.0));
                    // Only open plans see the sky, and only looking up.
                    let sky = hit.unwrap().is_sky(&shell);
                    assert!(!sky || (plan.open && dir.z > 0.0), "{plan:?} {dir}");
                }
                if plan.open {
                    let up = shell.exit(&crate::primitives::Ray {
                        origin: o,
                        dir: DVec3::Z,
                    });
                    assert!(up.unwrap().is_sky(&shell));
                }
            }
        }
    }
}
