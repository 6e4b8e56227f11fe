//! The camera rig: a bottom camera and a top camera `baseline` above it on the vertical axis, both
//! turned by the same yaw. Camera frames are those of `sd360_core::geometry` (z up, x toward the
//! image centre column).

use crate::primitives::Shape;
use crate::rng::{uniform, SceneRng};
use crate::shell::{Shell, SpaceKind};
use glam::{DMat3, DVec3};

/// Closest any surface may come to a camera centre or to the pole between them, metres. Real rigs
/// have a body; a surface closer than this would fill half the sphere.
pub const RIG_CLEARANCE: f64 = 0.2;

#[derive(Debug, Clone, Copy)]
pub struct Rig {
    pub bottom: DVec3,
    pub baseline: f64,
    /// Rotation of both camera frames about +z, radians.
    pub yaw: f64,
    /// A rig error: the bottom camera's frame turned by this rotation (of camera-frame rays)
    /// away from the ideal one. The ground truth stays that of the ideal rig.
    pub bottom_rotation: Option<DMat3>,
}

impl Rig {
    pub fn top(&self) -> DVec3 {
        self.bottom + DVec3::Z * self.baseline
    }

    /// A camera-frame direction in the world frame.
    #[inline]
    pub fn to_world(&self, d: DVec3) -> DVec3 {
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        DVec3::new(c * d.x - s * d.y, s * d.x + c * d.y, d.z)
    }

    /// A world-frame direction in the camera frame.
    #[inline]
    pub fn to_camera(&self, d: DVec3) -> DVec3 {
        let (c, s) = (self.yaw.cos(), self.yaw.sin());
        DVec3::new(c * d.x + s * d.y, -s * d.x + c * d.y, d.z)
    }

    /// A misalignment of the bottom camera: a tilt of `tilt` radians about the horizontal axis
    /// at longitude `axis_lon`, after a turn of `yaw` radians about the vertical.
    pub fn misalignment(tilt: f64, axis_lon: f64, yaw: f64) -> DMat3 {
        let axis = DVec3::new(axis_lon.cos(), -axis_lon.sin(), 0.0);
        DMat3::from_axis_angle(axis, tilt) * DMat3::from_rotation_z(yaw)
    }

    /// Whether a shape keeps at least `margin` from the cameras and the pole joining them.
    pub fn clear_of(&self, shape: &Shape, margin: f64) -> bool {
        (0..=4).all(|i| {
            let p = self.bottom + DVec3::Z * (self.baseline * i as f64 / 4.0);
            shape.distance(p) >= margin
        })
    }
}

/// A rig inside one of the room's spaces, its bottom camera at 0.8-1.8 m (lowered where the ceiling
/// demands it), at least `wall_margin` from that space's walls. `max_yaw` bounds the yaw; the room
/// is axis-aligned, so the yaw is what turns its walls relative to the image columns.
pub fn place_rig(
    rng: &mut SceneRng,
    shell: &Shell,
    baseline: f64,
    wall_margin: f64,
    max_yaw: f64,
) -> Rig {
    let rooms: Vec<_> = shell
        .spaces
        .iter()
        .filter(|s| s.kind == SpaceKind::Room)
        .filter(|s| s.size().x > 2.0 * wall_margin && s.size().y > 2.0 * wall_margin)
        .collect();
    // Weighted by floor area, so a small alcove gets the camera as often as its share of the floor.
    let areas: Vec<f64> = rooms.iter().map(|s| s.size().x * s.size().y).collect();
    let space = rooms[crate::rng::weighted(rng, &areas)];
    let x = uniform(rng, space.min.x + wall_margin, space.max.x - wall_margin);
    let y = uniform(rng, space.min.y + wall_margin, space.max.y - wall_margin);
    let floor = space.min.z;
    let ceiling = space.max.z;
    let highest = (ceiling - floor - baseline - RIG_CLEARANCE - 0.1).clamp(0.8, 1.8);
    let z = uniform(rng, 0.8, highest);
    let yaw = uniform(rng, -max_yaw, max_yaw);
    Rig {
        bottom: DVec3::new(x, y, floor + z),
        baseline,
        yaw,
        bottom_rotation: None,
    }
}
