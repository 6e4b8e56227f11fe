//! Real rigs: how two cameras on a bar sit relative to the vertical axis the network assumes
//! (SPEC section 7), the `rig.json` file that records it, re-projection onto that axis, and the
//! estimation of a rig from its own image pairs.
//!
//! Frames: the top camera's frame and the bottom camera's frame are those of [`crate::geometry`]
//! for each camera's own image. The rig frame has `z` along the baseline (up, from the bottom
//! centre to the top one) and longitudes of the top camera turned as little as possible. A rotation
//! `A_to_B` takes a ray written in frame A to the same ray written in frame B.

pub mod align;
pub mod aligner;
pub mod estimate;
pub mod import;
pub mod matching;
pub mod pose_tags;
pub mod reproject;

use crate::error::{Error, Result};
use glam::{DMat3, DVec3};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// The `format` field of a rig file.
pub const RIG_FORMAT: &str = "sd360-rig";
/// The version this build writes and reads.
pub const RIG_VERSION: u32 = 1;

/// Where the two cameras sit.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rig {
    /// Bottom-camera rays into the top camera's frame.
    pub bottom_to_top: DMat3,
    /// Top-camera rays into the rig frame.
    pub top_to_rig: DMat3,
    /// Distance between the camera centres, metres; `None` when unknown (images alone cannot tell).
    pub baseline: Option<f64>,
}

impl Rig {
    /// A perfectly built rig: both cameras level on one axis, longitudes agreeing.
    pub fn ideal(baseline: Option<f64>) -> Self {
        Self { bottom_to_top: DMat3::IDENTITY, top_to_rig: DMat3::IDENTITY, baseline }
    }

    /// From a calibrated relative pose `X_b = R_bt·X_t + t_bt` (top to bottom camera, metres):
    /// the bottom centre in the top frame is `c = −R_btᵀ t_bt`; the top camera is turned by the
    /// smallest rotation taking `c` to `−z` (SPEC section 7).
    pub fn from_relative_pose(r_bt: DMat3, t_bt: DVec3) -> Result<Self> {
        let c = -(r_bt.transpose() * t_bt);
        let length = c.length();
        if !(length.is_finite() && length > 1e-6) {
            return Err(Error::Invalid(format!(
                "the relative pose puts the two camera centres {length} m apart; a rig needs a baseline"
            )));
        }
        Ok(Self {
            bottom_to_top: r_bt.transpose(),
            top_to_rig: minimal_rotation(c / length, -DVec3::Z),
            baseline: Some(length),
        })
    }

    /// Bottom-camera rays into the rig frame.
    pub fn bottom_to_rig(&self) -> DMat3 {
        self.top_to_rig * self.bottom_to_top
    }

    /// Whether re-projecting changes nothing (both rotations the identity to 1e-12).
    pub fn is_ideal(&self) -> bool {
        let near = |m: DMat3| m.abs_diff_eq(DMat3::IDENTITY, 1e-12);
        near(self.bottom_to_top) && near(self.top_to_rig)
    }

    pub fn read(path: &Path) -> Result<Self> {
        let text = crate::io::input::read_text(path, crate::io::input::InputKind::Text)?;
        Self::parse(path, &text)
    }

    /// A rig file's text; `path` names it in errors.
    pub fn parse(path: &Path, text: &str) -> Result<Self> {
        let file: RigFile = serde_json::from_str(text)
            .map_err(|e| Error::data(path, format!("not an sd360 rig file: {e}")))?;
        file.into_rig().map_err(|m| Error::data(path, m))
    }

    /// Writes the rig (and, when given, how it was estimated) atomically.
    pub fn write(&self, path: &Path, estimate: Option<serde_json::Value>) -> Result<()> {
        let file = RigFile::from_rig(self, estimate);
        let text = serde_json::to_string_pretty(&file).expect("rig serialises");
        crate::io::write_atomic(path, |w| w.write_all(format!("{text}\n").as_bytes()))
    }
}

/// The on-disk form; rotations as row-major 3x3 matrices (acting on column vectors), angles only
/// for people reading the file.
#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct RigFile {
    format: String,
    version: u32,
    /// Metres, or absent.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    baseline_m: Option<f64>,
    bottom_to_top: Rotation,
    top_to_rig: Rotation,
    /// How the rig was found (written by `sd360 align`; ignored on reading).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    estimate: Option<serde_json::Value>,
}

#[derive(Debug, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Rotation {
    /// Row-major; `ray_out = matrix · ray_in`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    matrix: Option<[[f64; 3]; 3]>,
    /// Alternative to the matrix: `Rz(yaw)·Ry(pitch)·Rx(roll)` in degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    euler_deg: Option<Euler>,
    /// The rotation's angle about its axis, degrees (written for reading; ignored on input).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    angle_deg: Option<f64>,
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
struct Euler {
    yaw: f64,
    pitch: f64,
    roll: f64,
}

impl Rotation {
    fn of(m: DMat3) -> Self {
        let rows = m.transpose().to_cols_array_2d();
        let (yaw, pitch, roll) = euler_zyx(m);
        Self {
            matrix: Some(rows),
            euler_deg: Some(Euler { yaw: yaw.to_degrees(), pitch: pitch.to_degrees(), roll: roll.to_degrees() }),
            angle_deg: Some(rotation_angle(m).to_degrees()),
        }
    }

    fn to_mat(&self, name: &str) -> Result<DMat3, String> {
        match (&self.matrix, &self.euler_deg) {
            (Some(rows), _) => {
                let m = DMat3::from_cols_array_2d(rows).transpose();
                check_rotation(m).map_err(|why| format!("{name}.matrix {why}"))?;
                Ok(m)
            }
            (None, Some(e)) => {
                if ![e.yaw, e.pitch, e.roll].iter().all(|v| v.is_finite()) {
                    return Err(format!("{name}.euler_deg has a value that is not a number"));
                }
                Ok(from_euler_zyx(e.yaw.to_radians(), e.pitch.to_radians(), e.roll.to_radians()))
            }
            (None, None) => Err(format!("{name} needs a matrix or euler_deg")),
        }
    }
}

impl RigFile {
    fn from_rig(rig: &Rig, estimate: Option<serde_json::Value>) -> Self {
        Self {
            format: RIG_FORMAT.into(),
            version: RIG_VERSION,
            baseline_m: rig.baseline,
            bottom_to_top: Rotation::of(rig.bottom_to_top),
            top_to_rig: Rotation::of(rig.top_to_rig),
            estimate,
        }
    }

    fn into_rig(self) -> Result<Rig, String> {
        if self.format != RIG_FORMAT {
            return Err(format!("format is {:?}, expected {RIG_FORMAT:?}", self.format));
        }
        if self.version != RIG_VERSION {
            return Err(format!(
                "rig file version {} (this build reads version {RIG_VERSION})",
                self.version
            ));
        }
        if let Some(b) = self.baseline_m {
            if !(b.is_finite() && b > 0.0) {
                return Err(format!("baseline_m must be a positive number of metres, got {b}"));
            }
        }
        Ok(Rig {
            bottom_to_top: self.bottom_to_top.to_mat("bottom_to_top")?,
            top_to_rig: self.top_to_rig.to_mat("top_to_rig")?,
            baseline: self.baseline_m,
        })
    }
}

/// The largest entry of `RᵀR − I`: how far `m` is from an orthogonal matrix.
pub(crate) fn orthogonality_error(m: DMat3) -> f64 {
    (m.transpose() * m - DMat3::IDENTITY).to_cols_array().iter().fold(0.0f64, |a, v| a.max(v.abs()))
}

/// A proper rotation to 1e-6 (files hold printed decimals), or why not.
fn check_rotation(m: DMat3) -> Result<(), String> {
    if !m.to_cols_array().iter().all(|v| v.is_finite()) {
        return Err("has a value that is not a number".into());
    }
    let off = orthogonality_error(m);
    if off > 1e-6 {
        return Err(format!("is not a rotation (RᵀR differs from I by {off:.2e})"));
    }
    if m.determinant() < 0.0 {
        return Err("is a reflection (determinant −1), not a rotation: is one image mirrored?".into());
    }
    Ok(())
}

/// The smallest rotation taking unit vector `a` to unit vector `b` (Rodrigues; `a = −b` has no
/// unique answer and turns about an axis perpendicular to both).
pub fn minimal_rotation(a: DVec3, b: DVec3) -> DMat3 {
    let v = a.cross(b);
    let s = v.length();
    let c = a.dot(b);
    if s < 1e-15 {
        if c > 0.0 {
            return DMat3::IDENTITY;
        }
        return DMat3::from_axis_angle(a.any_orthonormal_vector(), std::f64::consts::PI);
    }
    let k = skew(v);
    DMat3::IDENTITY + k + k * k * ((1.0 - c) / (s * s))
}

pub(crate) fn skew(v: DVec3) -> DMat3 {
    DMat3::from_cols(DVec3::new(0.0, v.z, -v.y), DVec3::new(-v.z, 0.0, v.x), DVec3::new(v.y, -v.x, 0.0))
}

/// `Rz(yaw)·Ry(pitch)·Rx(roll)`, radians.
pub fn from_euler_zyx(yaw: f64, pitch: f64, roll: f64) -> DMat3 {
    DMat3::from_rotation_z(yaw) * DMat3::from_rotation_y(pitch) * DMat3::from_rotation_x(roll)
}

/// The inverse of [`from_euler_zyx`] (yaw, pitch, roll), radians.
pub fn euler_zyx(m: DMat3) -> (f64, f64, f64) {
    // Row-major elements: m.col(j)[i] is row i, column j.
    let r = |i: usize, j: usize| m.col(j)[i];
    let pitch = (-r(2, 0)).clamp(-1.0, 1.0).asin();
    let yaw = r(1, 0).atan2(r(0, 0));
    let roll = r(2, 1).atan2(r(2, 2));
    (yaw, pitch, roll)
}

/// Angle of a rotation about its axis, radians.
pub fn rotation_angle(m: DMat3) -> f64 {
    let trace = m.x_axis.x + m.y_axis.y + m.z_axis.z;
    // Near zero the arccosine loses precision; the skew part's norm keeps it.
    let skew_norm = DVec3::new(m.y_axis.z - m.z_axis.y, m.z_axis.x - m.x_axis.z, m.x_axis.y - m.y_axis.x).length() / 2.0;
    skew_norm.atan2((trace - 1.0) / 2.0)
}

/// Tilt of a rotation's `z` axis away from `z` and its turn about `z`, radians: how far a camera is
/// off level and how far it is turned.
pub fn tilt_and_turn(m: DMat3) -> (f64, f64) {
    let z = m * DVec3::Z;
    let tilt = z.z.clamp(-1.0, 1.0).acos();
    let level = minimal_rotation(z, DVec3::Z) * m;
    let turn = level.x_axis.y.atan2(level.x_axis.x);
    (tilt, turn)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_pose_brings_both_cameras_onto_one_axis() {
        let r_bt = from_euler_zyx(0.05, -0.01, 0.02);
        // Bottom centre 0.19 m below the top one, the bar leaning 1°, in the top frame.
        let c = DVec3::new(0.19 * 1f64.to_radians().sin(), 0.0, -0.19 * 1f64.to_radians().cos());
        let t_bt = -(r_bt * c);
        let rig = Rig::from_relative_pose(r_bt, t_bt).unwrap();
        assert!((rig.baseline.unwrap() - 0.19).abs() < 1e-12);
        // The baseline lies on −z of the rig frame, seen from either camera.
        let in_rig = rig.top_to_rig * c;
        assert!((in_rig.normalize() + DVec3::Z).length() < 1e-12);
        let from_bottom = rig.bottom_to_rig() * (r_bt * c) ;
        assert!((from_bottom.normalize() + DVec3::Z).length() < 1e-12);
        // Longitudes agree: a far point seen from both cameras has one rig-frame direction.
        let far = DVec3::new(3.0, -40.0, 7.0);
        let in_top = far;
        let in_bottom = r_bt * far + t_bt;
        let a = rig.top_to_rig * in_top.normalize();
        let b = rig.bottom_to_rig() * in_bottom.normalize();
        let lon = |v: DVec3| (-v.y).atan2(v.x);
        assert!((lon(a) - lon(b)).abs() < 1e-12, "{} vs {}", lon(a), lon(b));
    }

    #[test]
    fn euler_round_trip_and_angles() {
        let (y, p, r) = (0.3, -0.2, 0.1);
        let m = from_euler_zyx(y, p, r);
        let (y2, p2, r2) = euler_zyx(m);
        assert!((y - y2).abs() < 1e-12 && (p - p2).abs() < 1e-12 && (r - r2).abs() < 1e-12);
        let small = DMat3::from_axis_angle(DVec3::new(0.6, 0.8, 0.0), 1e-7);
        assert!((rotation_angle(small) - 1e-7).abs() < 1e-15);
        let m = DMat3::from_axis_angle(DVec3::X, 0.01) * DMat3::from_rotation_z(0.05);
        let (tilt, turn) = tilt_and_turn(m);
        assert!((tilt - 0.01).abs() < 1e-12 && (turn - 0.05).abs() < 1e-4, "{tilt} {turn}");
    }

    #[test]
    fn file_round_trip_and_errors() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("rig.json");
        let rig = Rig {
            bottom_to_top: from_euler_zyx(0.03, 0.004, -0.006),
            top_to_rig: from_euler_zyx(0.0, 0.001, 0.002),
            baseline: Some(0.191),
        };
        rig.write(&path, Some(serde_json::json!({"pairs": 3}))).unwrap();
        let back = Rig::read(&path).unwrap();
        assert!(back.bottom_to_top.abs_diff_eq(rig.bottom_to_top, 1e-15));
        assert!(back.top_to_rig.abs_diff_eq(rig.top_to_rig, 1e-15));
        assert_eq!(back.baseline, Some(0.191));

        let euler = r#"{"format": "sd360-rig", "version": 1, "bottom_to_top": {"euler_deg": {"yaw": 2, "pitch": 0.5, "roll": 0}},
                       "top_to_rig": {"matrix": [[1,0,0],[0,1,0],[0,0,1]]}}"#;
        std::fs::write(&path, euler).unwrap();
        let e = Rig::read(&path).unwrap();
        assert!(e.bottom_to_top.abs_diff_eq(from_euler_zyx(2f64.to_radians(), 0.5f64.to_radians(), 0.0), 1e-15));
        assert_eq!(e.baseline, None);

        for (text, needle) in [
            (r#"{"format": "sd360-rig", "version": 2, "bottom_to_top": {}, "top_to_rig": {}}"#, "version 2"),
            (r#"{"format": "x", "version": 1, "bottom_to_top": {}, "top_to_rig": {}}"#, "expected \"sd360-rig\""),
            (
                r#"{"format": "sd360-rig", "version": 1, "bottom_to_top": {"matrix": [[1,0,0],[0,1,0],[0,0,-1]]}, "top_to_rig": {"matrix": [[1,0,0],[0,1,0],[0,0,1]]}}"#,
                "mirrored",
            ),
            (
                r#"{"format": "sd360-rig", "version": 1, "bottom_to_top": {"matrix": [[2,0,0],[0,1,0],[0,0,1]]}, "top_to_rig": {"matrix": [[1,0,0],[0,1,0],[0,0,1]]}}"#,
                "not a rotation",
            ),
            (r#"{"format": "sd360-rig", "version": 1, "bottom_to_top": {}, "top_to_rig": {}}"#, "needs a matrix"),
            ("[1, 2]", "not an sd360 rig file"),
        ] {
            std::fs::write(&path, text).unwrap();
            let err = Rig::read(&path).unwrap_err().to_string();
            assert!(err.contains("rig.json") && err.contains(needle), "{err}");
        }
    }
}
