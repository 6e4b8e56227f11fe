//! The architecture: free space as a union of axis-aligned boxes ("spaces"). A box room is one space;
//! an L- or T-shaped room is two overlapping ones; a doorway is a box through the wall thickness
//! joining a room to a farther space. A ray from inside walks from space to space until it leaves
//! the union, and the face it leaves through is the wall, floor or ceiling it sees.

use crate::primitives::Ray;
use glam::{DVec2, DVec3};

/// Face order of a space: `-x, +x, -y, +y, floor (-z), ceiling (+z)`.
pub const FLOOR: usize = 4;
pub const CEILING: usize = 5;

/// What a space is, for placing cameras, furniture and lights.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SpaceKind {
    /// Part of the room the cameras stand in.
    Room,
    /// A passage through a wall (doorway, opening).
    Passage,
    /// A room or hall seen through a passage.
    Beyond,
}

#[derive(Debug, Clone)]
pub struct Space {
    pub min: DVec3,
    pub max: DVec3,
    /// Material index per face, in face order.
    pub materials: [u16; 6],
    pub kind: SpaceKind,
    /// No ceiling: a ray leaving through the top sees the sky, at infinity (courtyards).
    pub open_top: bool,
}

impl Space {
    pub fn contains(&self, p: DVec3, margin: f64) -> bool {
        (p.cmpgt(self.min + DVec3::splat(margin)) & p.cmplt(self.max - DVec3::splat(margin))).all()
    }

    pub fn size(&self) -> DVec3 {
        self.max - self.min
    }

    /// Whether two spaces' interiors overlap, grown by `margin` (walls need room between spaces).
    pub fn overlaps(&self, other: &Space, margin: f64) -> bool {
        (self.min.cmplt(other.max + DVec3::splat(margin))
            & other.min.cmplt(self.max + DVec3::splat(margin)))
        .all()
    }

    /// Where a ray that is inside leaves: `(t, face)`.
    fn exit(&self, ray: &Ray) -> (f64, usize) {
        let mut t_far = f64::INFINITY;
        let mut face = 0;
        for a in 0..3 {
            let d = ray.dir[a];
            if d > 0.0 {
                let t = (self.max[a] - ray.origin[a]) / d;
                if t < t_far {
                    t_far = t;
                    face = 2 * a + 1;
                }
            } else if d < 0.0 {
                let t = (self.min[a] - ray.origin[a]) / d;
                if t < t_far {
                    t_far = t;
                    face = 2 * a;
                }
            }
        }
        (t_far, face)
    }
}

/// Where a ray leaves the free space.
#[derive(Debug, Clone, Copy)]
pub struct ShellHit {
    pub t: f64,
    pub space: usize,
    pub face: usize,
}

impl ShellHit {
    /// Whether the ray left into the sky (through the top of an open space).
    pub fn is_sky(&self, shell: &Shell) -> bool {
        self.face == CEILING && shell.spaces[self.space].open_top
    }

    /// Normal facing into the free space.
    pub fn normal(&self) -> DVec3 {
        let mut n = DVec3::ZERO;
        n[self.face / 2] = if self.face % 2 == 0 { 1.0 } else { -1.0 };
        n
    }

    /// World coordinates on the face's plane, so every wall's texture is continuous across spaces.
    pub fn uv(&self, p: DVec3) -> DVec2 {
        match self.face / 2 {
            0 => DVec2::new(p.y, p.z),
            1 => DVec2::new(p.x, p.z),
            _ => DVec2::new(p.x, p.y),
        }
    }
}

#[derive(Debug, Clone, Default)]
pub struct Shell {
    pub spaces: Vec<Space>,
}

impl Shell {
    /// Whether a point is in the free space, at least `margin` from every boundary of the space
    /// holding it (a point in an overlap counts if one space gives that margin).
    pub fn contains(&self, p: DVec3, margin: f64) -> bool {
        self.spaces.iter().any(|s| s.contains(p, margin))
    }

    /// Where the ray leaves the union of spaces. `None` if its origin is outside all of them.
    pub fn exit(&self, ray: &Ray) -> Option<ShellHit> {
        // A step along the ray that counts as "inside" past a shared boundary.
        const STEP: f64 = 1e-7;
        let mut t = 0.0;
        let mut hit: Option<ShellHit> = None;
        // Each round moves into another convex space, which the ray cannot re-enter once it has
        // left it, so the walk ends after at most one round per space.
        for _ in 0..=self.spaces.len() {
            let probe = ray.at(t + STEP);
            let mut best: Option<ShellHit> = None;
            for (i, s) in self.spaces.iter().enumerate() {
                if !s.contains(probe, 0.0) {
                    continue;
                }
                let (te, face) = s.exit(ray);
                if te > t + STEP && best.is_none_or(|b| te > b.t) {
                    best = Some(ShellHit {
                        t: te,
                        space: i,
                        face,
                    });
                }
            }
            match best {
                Some(b) => {
                    t = b.t;
                    hit = Some(b);
                }
                None => break,
            }
        }
        hit
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn space(min: [f64; 3], max: [f64; 3]) -> Space {
        Space {
            min: DVec3::from(min),
            max: DVec3::from(max),
            materials: [0; 6],
            kind: SpaceKind::Room,
            open_top: false,
        }
    }

    fn ray(o: [f64; 3], d: [f64; 3]) -> Ray {
        Ray {
            origin: DVec3::from(o),
            dir: DVec3::from(d).normalize(),
        }
    }

    #[test]
    fn box_room_exit_faces() {
        let shell = Shell {
            spaces: vec![space([0.0, 0.0, 0.0], [4.0, 3.0, 2.5])],
        };
        let h = shell.exit(&ray([1.0, 1.0, 1.0], [1.0, 0.0, 0.0])).unwrap();
        assert!((h.t - 3.0).abs() < 1e-12 && h.face == 1);
        assert!(h.normal().abs_diff_eq(-DVec3::X, 0.0));
        let h = shell.exit(&ray([1.0, 1.0, 1.0], [0.0, 0.0, -1.0])).unwrap();
        assert!((h.t - 1.0).abs() < 1e-12 && h.face == FLOOR);
        assert!(shell.exit(&ray([5.0, 1.0, 1.0], [1.0, 0.0, 0.0])).is_none());
    }

    #[test]
    fn l_shaped_room_sees_into_its_arm_and_through_a_door() {
        // Main room, an arm along +y on its low-x half, a doorway at x = 4 and a hall beyond.
        let shell = Shell {
            spaces: vec![
                space([0.0, 0.0, 0.0], [4.0, 3.0, 2.5]),
                space([0.0, 2.0, 0.0], [2.0, 6.0, 2.5]),
                space([3.99, 1.0, 0.0], [4.21, 2.0, 2.0]),
                space([4.2, -2.0, 0.0], [10.0, 5.0, 3.0]),
            ],
        };
        // Along +y at x = 1: through the arm to its far wall at y = 6.
        let h = shell.exit(&ray([1.0, 0.5, 1.0], [0.0, 1.0, 0.0])).unwrap();
        assert!((h.t - 5.5).abs() < 1e-9 && h.space == 1, "{h:?}");
        // Along +y at x = 3: the main room's wall at y = 3 (the arm does not reach x = 3).
        let h = shell.exit(&ray([3.0, 0.5, 1.0], [0.0, 1.0, 0.0])).unwrap();
        assert!((h.t - 2.5).abs() < 1e-9 && h.space == 0, "{h:?}");
        // Through the door at y = 1.5, z = 1: the far wall of the hall at x = 10.
        let h = shell.exit(&ray([1.0, 1.5, 1.0], [1.0, 0.0, 0.0])).unwrap();
        assert!((h.t - 9.0).abs() < 1e-9 && h.space == 3, "{h:?}");
        // Above the door: the wall at x = 4.
        let h = shell.exit(&ray([1.0, 1.5, 2.2], [1.0, 0.0, 0.0])).unwrap();
        assert!((h.t - 3.0).abs() < 1e-9 && h.space == 0, "{h:?}");
        // Into the door's jamb: leaves the passage through its side at y = 2.
        let d = DVec3::new(1.0, 0.162, 0.0).normalize();
        let h = shell.exit(&ray([1.0, 1.5, 1.0], d.into())).unwrap();
        assert_eq!(h.space, 2, "{h:?}");
        assert_eq!(h.face, 3);
    }
}
