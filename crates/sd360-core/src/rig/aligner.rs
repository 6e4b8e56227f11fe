//! Applying a rig to its frames: both images turned onto the rig axis before depth is estimated,
//! and the results turned back into the top camera's frame. The maps are made once per image size.

use super::align::{align, AlignParams, PairInput};
use super::reproject::Reprojection;
use super::Rig;
use crate::io::color::ColorImage;
use crate::map::ScalarMap;
use crate::pipeline::Estimate;

/// A rig with its re-projection maps for the last image size seen; or, made with
/// [`Aligner::per_pair`], a rig estimated from each pair itself.
pub struct Aligner {
    pub rig: Rig,
    maps: Option<Maps>,
    per_pair: Option<AlignParams>,
    note: Option<String>,
}

struct Maps {
    top: Reprojection,
    bottom: Reprojection,
    back: Reprojection,
}

impl Aligner {
    pub fn new(rig: Rig) -> Self {
        Self { rig, maps: None, per_pair: None, note: None }
    }

    /// Each pair aligned by the rig `sd360 align` finds in that pair alone (for a pair without a
    /// calibrated rig). Where it finds none the pair is used as it is, and [`Aligner::take_note`]
    /// says why.
    pub fn per_pair(params: AlignParams) -> Self {
        Self { rig: Rig::ideal(None), maps: None, per_pair: Some(params), note: None }
    }

    /// Why the last pair was not aligned, in per-pair mode.
    pub fn take_note(&mut self) -> Option<String> {
        self.note.take()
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
        if let Some(p) = &self.per_pair {
            let pair = PairInput { name: "the pair".into(), top, bottom };
            self.rig = match align(&[pair], None, p) {
                Ok(found) => found.rig,
                Err(e) => {
                    self.note = Some(e.to_string());
                    Rig::ideal(None)
                }
            };
            self.maps = None;
        }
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

#[cfg(test)]
mod tests {
    use super::*;
    use crate::geometry::Equirect;
    use crate::rig::from_euler_zyx;
    use glam::{DMat3, DVec3};

    #[test]
    fn outputs_come_back_in_the_top_cameras_frame() {
        let (h, w) = (64, 128);
        let eq = Equirect::new(h, w);
        let top_to_rig = from_euler_zyx(0.3, 0.05, -0.04);
        let mut al = Aligner::new(Rig { bottom_to_top: DMat3::IDENTITY, top_to_rig, baseline: None });
        // A depth that depends on the direction in the rig frame: 2 + x + z/2 metres.
        let f = |p: DVec3| (2.0 + p.x + 0.5 * p.z) as f32;
        let in_rig: Vec<f32> = (0..h * w).map(|i| f(eq.ray(i / w, i % w))).collect();
        let map = ScalarMap::new(h, w, in_rig.clone());
        let e = Estimate { disparity: map.clone(), depth: map, confidence: None };
        let back = al.to_top_frame(&e);
        // Top pixel q shows the rig-frame direction top_to_rig·q; nearest neighbour is within
        // a pixel (0.05 rad here, so within 0.08 m of this field).
        let worst = (0..h * w)
            .map(|i| (back.depth.data[i] - f(top_to_rig * eq.ray(i / w, i % w))).abs())
            .fold(0.0, f32::max);
        assert!(worst < 0.08, "worst {worst}");
        // The images go the other way: the rig-frame top image at p is the input at top_to_rigᵀ·p.
        let top = ColorImage { height: h, width: w, data: (0..h * w).flat_map(|i| [in_rig[i] / 4.0; 3]).collect() };
        let (t, _) = al.align(&top, &top);
        let g = |p: DVec3| f(top_to_rig.transpose() * p) / 4.0;
        let worst = (h / 8..h - h / 8)
            .flat_map(|r| (0..w).map(move |c| (r, c)))
            .map(|(r, c)| (t.pixel(r, c)[0] - g(eq.ray(r, c))).abs())
            .fold(0.0, f32::max);
        assert!(worst < 0.01, "worst {worst}");
    }
}
