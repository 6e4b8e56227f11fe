//! Applying a rig to its frames: both images turned onto the rig axis before depth is estimated,
//! and the results turned back into the top camera's frame. The maps are made once per image size.

use super::reproject::Reprojection;
use super::Rig;
use crate::io::color::ColorImage;
use crate::map::ScalarMap;
use crate::pipeline::Estimate;

/// A rig with its re-projection maps for the last image size seen.
pub struct Aligner {
    pub rig: Rig,
    maps: Option<Maps>,
}

struct Maps {
    top: Reprojection,
    bottom: Reprojection,
    back: Reprojection,
}

impl Aligner {
    pub fn new(rig: Rig) -> Self {
        Self { rig, maps: None }
    }

    fn maps(&mut self, height: usize, width: usize) -> &Maps {
        if !self.maps.as_ref().is_some_and(|m| m.top.fits(height, width)) {
            self.maps = Some(Maps {
                top: Reprojection::new(self.rig.top_to_rig, height, width),
                bottom: Reprojection::new(self.rig.bottom_to_rig(), height, width),
                back: Reprojection::new(self.rig.top_to_rig.transpose(), height, width),
            });
        }
        self.maps.as_ref().expect("maps just made")
    }

    /// Both images in the rig frame.
    pub fn align(&mut self, top: &ColorImage, bottom: &ColorImage) -> (ColorImage, ColorImage) {
        let m = self.maps(top.height, top.width);
        (m.top.color(top), m.bottom.color(bottom))
    }

    /// An estimate made in the rig frame, in the top camera's own frame (nearest neighbour: no
    /// depth is invented between a foreground and a background pixel).
    pub fn to_top_frame(&mut self, e: &Estimate) -> Estimate {
        let m = self.maps(e.depth.height, e.depth.width);
        let back = |s: &ScalarMap| ScalarMap::new(s.height, s.width, m.back.nearest(&s.data));
        Estimate { disparity: back(&e.disparity), depth: back(&e.depth), confidence: e.confidence.as_ref().map(back) }
    }
}
