//! What a dataset is rendered with, and the checks on it.

use crate::error::SynthError;
use crate::photo::Photographic;
use std::fmt;
use std::str::FromStr;

/// Bump whenever a change makes the same seed render different pixels: `meta.json` records it, and
/// resuming a dataset rendered by another version is refused rather than mixing two renderers.
pub const RENDERER_VERSION: u32 = 1;
/// The same for what the photographic style adds (textures, clutter, consumer cameras).
pub const PHOTOGRAPHIC_VERSION: u32 = 2;

/// Smallest image height accepted; below it rooms are a few pixels wide.
pub const MIN_HEIGHT: usize = 16;
/// Largest image height accepted (2048 x 4096 is already 8 M pixels per image).
pub const MAX_HEIGHT: usize = 4096;

#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Split {
    Train,
    Val,
    Test,
}

impl Split {
    pub const ALL: [Split; 3] = [Split::Train, Split::Val, Split::Test];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// Mixed into pair seeds so the splits never share a scene.
    pub fn salt(self) -> u64 {
        match self {
            Split::Train => 0x7472_6169_6e00_0001,
            Split::Val => 0x7661_6c00_0000_0002,
            Split::Test => 0x7465_7374_0000_0003,
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Split {
    type Err = SynthError;
    fn from_str(s: &str) -> Result<Self, SynthError> {
        Split::ALL
            .into_iter()
            .find(|x| x.name() == s)
            .ok_or_else(|| {
                SynthError::Config(format!("unknown split {s:?} (expected train, val or test)"))
            })
    }
}

/// Settings of a synthetic dataset split. Pair `n` depends only on these and `n`.
#[derive(Debug, Clone, PartialEq)]
pub struct SynthConfig {
    /// Image height in rows; width is twice that. A multiple of 16 (the network's constraint).
    pub height: usize,
    /// Vertical distance between the cameras, metres.
    pub baseline: f64,
    pub seed: u64,
    pub split: Split,
    /// Colour anti-aliasing: 1 = the pixel centre only; 2 = quincunx (the centre and the four pixel
    /// corners, corners shared between neighbours: five samples for two rays per pixel, the
    /// default); n ≥ 3 = an n x n stratified grid.
    pub samples: u32,
    /// Largest turn of the rig about the vertical, degrees. The rooms are axis-aligned, so this
    /// decides at which longitudes walls and corners can appear; 180 allows any.
    pub max_yaw_deg: f64,
    /// Differences between the two cameras as real rigs have them: exposure, white balance, blur
    /// and sensor noise; in the photographic style also each camera's lens optics, tone curve and
    /// JPEG, and small rig errors. Off gives identical, perfectly aligned cameras (for testing).
    pub camera_effects: bool,
    /// The photographic style (photographs on surfaces, gloss, clutter, consumer cameras, rig
    /// errors); `None` renders the procedural rooms exactly as renderer version 1 did.
    pub photo: Option<Photographic>,
    /// One known rig error for every pair (instead of the photographic style's random ones); a
    /// zero error renders a perfectly built rig.
    pub misalign: Option<Misalign>,
}

/// A rig error: the bottom camera tilted by `tilt_deg` about the horizontal axis at longitude
/// `axis_lon_deg`, after a turn of `yaw_deg` about the vertical.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Misalign {
    pub tilt_deg: f64,
    pub yaw_deg: f64,
    pub axis_lon_deg: f64,
}

impl Misalign {
    /// Bottom-camera rays into the top camera's frame (`rig.json`'s `bottom_to_top`).
    pub fn bottom_to_top(&self) -> glam::DMat3 {
        crate::rig::Rig::misalignment(
            self.tilt_deg.to_radians(),
            self.axis_lon_deg.to_radians(),
            self.yaw_deg.to_radians(),
        )
    }
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            height: 512,
            baseline: sd360_core::DEFAULT_BASELINE,
            seed: 0,
            split: Split::Train,
            samples: 2,
            max_yaw_deg: 180.0,
            camera_effects: true,
            photo: None,
            misalign: None,
        }
    }
}

impl SynthConfig {
    pub fn width(&self) -> usize {
        self.height * 2
    }

    pub fn validate(&self) -> Result<(), SynthError> {
        let bad = |m: String| Err(SynthError::Config(m));
        if self.height % 16 != 0 {
            return bad(format!("height {} is not a multiple of 16", self.height));
        }
        if !(MIN_HEIGHT..=MAX_HEIGHT).contains(&self.height) {
            return bad(format!(
                "height {} is outside {MIN_HEIGHT}..={MAX_HEIGHT}",
                self.height
            ));
        }
        if !(self.baseline.is_finite() && self.baseline > 0.0 && self.baseline <= 0.6) {
            // The rig must fit in rooms from 2.4 m high with its bottom camera at 0.8 m or more.
            return bad(format!(
                "baseline {} m must be above 0 and at most 0.6 m",
                self.baseline
            ));
        }
        if !(1..=8).contains(&self.samples) {
            return bad(format!("samples {} must be in 1..=8", self.samples));
        }
        if !(self.max_yaw_deg.is_finite() && (0.0..=180.0).contains(&self.max_yaw_deg)) {
            return bad(format!("max yaw {}° must be in 0..=180", self.max_yaw_deg));
        }
        if let Some(m) = &self.misalign {
            let ok = |v: f64, max: f64| v.is_finite() && v.abs() <= max;
            if !(ok(m.tilt_deg, 10.0) && ok(m.yaw_deg, 180.0) && ok(m.axis_lon_deg, 360.0)) {
                return bad(format!(
                    "misalignment tilt {}°, yaw {}°, axis {}° must be finite, the tilt at most 10°, \
                     the yaw at most 180°",
                    m.tilt_deg, m.yaw_deg, m.axis_lon_deg
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validation_names_the_problem() {
        let ok = SynthConfig::default();
        assert!(ok.validate().is_ok());
        let e = SynthConfig {
            height: 500,
            ..ok.clone()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("multiple of 16"), "{e}");
        let e = SynthConfig {
            baseline: -0.1,
            ..ok.clone()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("baseline"), "{e}");
        let e = SynthConfig {
            samples: 0,
            ..ok.clone()
        }
        .validate()
        .unwrap_err();
        assert!(e.to_string().contains("samples"), "{e}");
        assert!("val".parse::<Split>().unwrap() == Split::Val);
        assert!("training".parse::<Split>().is_err());
    }
}
