//! Rigs from the calibration files users already have: Kalibr's camchain YAML (`T_cn_cnm1` of each
//! camera after the first), and JSON with OpenCV `stereoCalibrate`'s `R` and `T` (points of the
//! first camera into the second's: `X_2 = R·X_1 + T`), as nested or flat arrays or OpenCV's
//! matrix objects, or Euler angles instead of `R`.
//!
//! Those tools write camera frames in the optical convention (x right, y down, z forward); an
//! equirectangular camera's "forward" is taken to be its image's centre column. Files already in
//! sd360's frames (x forward, y left, z up) are read with [`Frames::Sd360`].

use super::{from_euler_zyx, Rig};
use crate::error::{Error, Result};
use glam::{DMat3, DVec3};
use std::path::Path;
use yaml_rust2::{Yaml, YamlLoader};

/// The camera frame convention of a calibration file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frames {
    /// x right, y down, z forward (Kalibr, OpenCV, ROS optical frames).
    Optical,
    /// x forward (the image centre column), y left, z up.
    Sd360,
}

/// sd360 camera-frame coordinates of optical-frame coordinates.
fn optical_to_sd360() -> DMat3 {
    // x_sd = z_opt, y_sd = −x_opt, z_sd = −y_opt (columns: where each optical axis goes).
    DMat3::from_cols(DVec3::new(0.0, -1.0, 0.0), DVec3::new(0.0, 0.0, -1.0), DVec3::new(1.0, 0.0, 0.0))
}

/// A relative pose `X_b = r·X_t + t` in the file's frames, as a rig.
fn rig_of(r: DMat3, t: Option<DVec3>, frames: Frames, path: &Path) -> Result<Rig> {
    let c = match frames {
        Frames::Optical => optical_to_sd360(),
        Frames::Sd360 => DMat3::IDENTITY,
    };
    let r = c * r * c.transpose();
    check_rotation(r, path)?;
    match t {
        Some(t) => Rig::from_relative_pose(r, c * t).map_err(|e| Error::data(path, e.to_string())),
        // Without a translation the baseline is taken along the top camera's vertical.
        None => Ok(Rig { bottom_to_top: r.transpose(), top_to_rig: DMat3::IDENTITY, baseline: None }),
    }
}

fn check_rotation(r: DMat3, path: &Path) -> Result<()> {
    super::check_rotation(r).map_err(|why| Error::data(path, format!("the rotation {why}")))
}

/// Reads a Kalibr camchain: `top` and `bottom` name its cameras (`cam0`, `cam1`, ...).
pub fn from_kalibr(path: &Path, top: &str, bottom: &str, frames: Frames) -> Result<Rig> {
    let text = crate::io::input::read_text(path, crate::io::input::InputKind::Text)?;
    parse_kalibr(path, &text, top, bottom, frames)
}

/// A Kalibr camchain's text; `path` names it in errors.
pub fn parse_kalibr(path: &Path, text: &str, top: &str, bottom: &str, frames: Frames) -> Result<Rig> {
    let docs = YamlLoader::load_from_str(text).map_err(|e| Error::data(path, format!("not YAML: {e}")))?;
    let doc = docs.first().ok_or_else(|| Error::data(path, "empty YAML file"))?;
    // Each camera's pose relative to cam0, composed along the chain.
    let mut poses: Vec<(DMat3, DVec3)> = vec![(DMat3::IDENTITY, DVec3::ZERO)];
    let mut n = 1;
    while !doc[format!("cam{n}").as_str()].is_badvalue() {
        let cam = format!("cam{n}");
        let t = &doc[cam.as_str()]["T_cn_cnm1"];
        let (r, tr) = transform_4x4(t).ok_or_else(|| {
            Error::data(path, format!("{cam}.T_cn_cnm1 must be a 4x4 matrix of numbers"))
        })?;
        let (pr, pt) = poses[n - 1];
        poses.push((r * pr, r * pt + tr));
        n += 1;
    }
    let index = |name: &str| -> Result<usize> {
        let i = name.strip_prefix("cam").and_then(|s| s.parse::<usize>().ok());
        match i {
            Some(i) if i < poses.len() && !doc[name].is_badvalue() => Ok(i),
            _ => Err(Error::data(
                path,
                format!("no camera {name:?} (the file has cam0..cam{})", poses.len() - 1),
            )),
        }
    };
    let (ti, bi) = (index(top)?, index(bottom)?);
    if ti == bi {
        return Err(Error::data(path, format!("the top and the bottom camera are both {top}")));
    }
    // X_b = Rb·X_0 + tb, X_t = Rt·X_0 + tt  ⇒  X_b = Rb·Rtᵀ·(X_t − tt) + tb.
    let ((rt, tt), (rb, tb)) = (poses[ti], poses[bi]);
    let r = rb * rt.transpose();
    rig_of(r, Some(tb - r * tt), frames, path)
}

fn number(y: &Yaml) -> Option<f64> {
    y.as_f64().or_else(|| y.as_i64().map(|v| v as f64))
}

fn transform_4x4(y: &Yaml) -> Option<(DMat3, DVec3)> {
    let rows = y.as_vec()?;
    if rows.len() != 4 {
        return None;
    }
    let mut m = [[0.0; 4]; 4];
    for (i, row) in rows.iter().enumerate() {
        let row = row.as_vec()?;
        if row.len() != 4 {
            return None;
        }
        for (j, v) in row.iter().enumerate() {
            m[i][j] = number(v)?;
        }
    }
    let r = DMat3::from_cols_array_2d(&[[m[0][0], m[1][0], m[2][0]], [m[0][1], m[1][1], m[2][1]], [m[0][2], m[1][2], m[2][2]]]);
    Some((r, DVec3::new(m[0][3], m[1][3], m[2][3])))
}

/// Numbers of a JSON value: a flat or nested array, or an OpenCV matrix object (`data`).
fn numbers(v: &serde_json::Value) -> Option<Vec<f64>> {
    let v = v.get("data").unwrap_or(v);
    let mut out = Vec::new();
    fn walk(v: &serde_json::Value, out: &mut Vec<f64>) -> Option<()> {
        match v {
            serde_json::Value::Array(a) => a.iter().try_for_each(|x| walk(x, out)),
            serde_json::Value::Number(n) => {
                out.push(n.as_f64()?);
                Some(())
            }
            _ => None,
        }
    }
    walk(v, &mut out)?;
    Some(out)
}

/// Reads `R` (or `rotation`, or `euler_deg` {yaw, pitch, roll}: `Rz·Ry·Rx`) and optionally `T`
/// (or `translation`, metres) of a stereo calibration, top camera first.
pub fn from_stereo_json(path: &Path, frames: Frames) -> Result<Rig> {
    let text = crate::io::input::read_text(path, crate::io::input::InputKind::Text)?;
    parse_stereo_json(path, &text, frames)
}

/// A stereo calibration's JSON text; `path` names it in errors.
pub fn parse_stereo_json(path: &Path, text: &str, frames: Frames) -> Result<Rig> {
    let v: serde_json::Value =
        serde_json::from_str(text).map_err(|e| Error::data(path, format!("not JSON: {e}")))?;
    let field = |names: &[&str]| names.iter().find_map(|n| v.get(*n));
    let r = if let Some(rv) = field(&["R", "rotation"]) {
        let n = numbers(rv).filter(|n| n.len() == 9).ok_or_else(|| {
            Error::data(path, "R must hold 9 numbers (3x3, row by row)")
        })?;
        DMat3::from_cols_array(&[n[0], n[3], n[6], n[1], n[4], n[7], n[2], n[5], n[8]])
    } else if let Some(e) = field(&["euler_deg"]) {
        let angle = |k: &str| e.get(k).and_then(|x| x.as_f64());
        match (angle("yaw"), angle("pitch"), angle("roll")) {
            (Some(y), Some(p), Some(r)) => from_euler_zyx(y.to_radians(), p.to_radians(), r.to_radians()),
            _ => return Err(Error::data(path, "euler_deg needs numbers yaw, pitch and roll (degrees)")),
        }
    } else {
        return Err(Error::data(path, "no rotation: expected R (3x3), rotation or euler_deg"));
    };
    let t = match field(&["T", "translation"]) {
        Some(tv) => {
            let n = numbers(tv)
                .filter(|n| n.len() == 3)
                .ok_or_else(|| Error::data(path, "T must hold 3 numbers (metres)"))?;
            Some(DVec3::new(n[0], n[1], n[2]))
        }
        None => None,
    };
    rig_of(r, t, frames, path)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rig::rotation_angle;

    /// A rig whose bottom camera sits 0.19 m below the top one, turned by `r_sd` (top to bottom,
    /// sd360 frames), written in optical frames.
    fn optical_pose(r_sd: DMat3) -> (DMat3, DVec3) {
        let c = optical_to_sd360();
        let t_sd = -(r_sd * DVec3::new(0.0, 0.0, -0.19));
        (c.transpose() * r_sd * c, c.transpose() * t_sd)
    }

    fn rows(m: DMat3, t: DVec3) -> String {
        let r = |i: usize| format!("[{}, {}, {}, {}]", m.col(0)[i], m.col(1)[i], m.col(2)[i], t[i]);
        format!("  - {}\n  - {}\n  - {}\n  - [0.0, 0.0, 0.0, 1.0]\n", r(0), r(1), r(2))
    }

    #[test]
    fn kalibr_and_opencv_files_give_the_rig() {
        let dir = tempfile::tempdir().unwrap();
        let r_sd = from_euler_zyx(0.05, 0.004, -0.003);
        let (r, t) = optical_pose(r_sd);
        let yaml = format!(
            "cam0:\n  camera_model: omni\n  intrinsics: [1, 2, 3, 4]\ncam1:\n  T_cn_cnm1:\n{}  camera_model: omni\n",
            rows(r, t)
        );
        let path = dir.path().join("camchain.yaml");
        std::fs::write(&path, yaml).unwrap();
        let rig = from_kalibr(&path, "cam0", "cam1", Frames::Optical).unwrap();
        assert!(rotation_angle(rig.bottom_to_top * r_sd) < 1e-12, "{:?}", rig.bottom_to_top);
        assert!((rig.baseline.unwrap() - 0.19).abs() < 1e-12);
        assert!(rig.top_to_rig.abs_diff_eq(DMat3::IDENTITY, 1e-12));
        // The same chain read the other way round is the inverse pose.
        let flipped = from_kalibr(&path, "cam1", "cam0", Frames::Optical).unwrap();
        assert!(rotation_angle(flipped.bottom_to_top * r_sd.transpose()) < 1e-12);
        let e = from_kalibr(&path, "cam0", "cam2", Frames::Optical).unwrap_err().to_string();
        assert!(e.contains("camchain.yaml") && e.contains("cam2"), "{e}");

        let opencv = format!(
            r#"{{"R": {{"type_id": "opencv-matrix", "rows": 3, "cols": 3, "dt": "d", "data": {:?}}}, "T": {:?}}}"#,
            r.transpose().to_cols_array(),
            t.to_array()
        );
        let path = dir.path().join("stereo.json");
        std::fs::write(&path, opencv).unwrap();
        let rig = from_stereo_json(&path, Frames::Optical).unwrap();
        assert!(rotation_angle(rig.bottom_to_top * r_sd) < 1e-12);

        std::fs::write(&path, r#"{"euler_deg": {"yaw": 3, "pitch": 0.5, "roll": 0}}"#).unwrap();
        let rig = from_stereo_json(&path, Frames::Sd360).unwrap();
        assert!(rotation_angle(rig.bottom_to_top * from_euler_zyx(3f64.to_radians(), 0.5f64.to_radians(), 0.0)) < 1e-12);
        assert_eq!(rig.baseline, None);

        for (text, needle) in [
            (r#"{"R": [1, 2]}"#, "9 numbers"),
            (r#"{"T": [0, 0, 1]}"#, "no rotation"),
            (r#"{"R": [[1,0,0],[0,1,0],[0,0,-1]]}"#, "mirrored"),
            (r#"{"R": [[1,0,0],[0,1,0],[0,0,1]], "T": [0, 0]}"#, "3 numbers"),
        ] {
            std::fs::write(&path, text).unwrap();
            let e = from_stereo_json(&path, Frames::Optical).unwrap_err().to_string();
            assert!(e.contains("stereo.json") && e.contains(needle), "{e}");
        }
    }
}
