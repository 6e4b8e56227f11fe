//! The learnable cost volume's shifted bottom features (SPEC section 2, "Learnable cost volume"):
//! level 0 is the bottom feature map, level i = S(level i−1) with S the 7x1 depthwise shift filter
//! (replicate padding in rows at every step, so the levels are applied in sequence, never as one
//! composed kernel). Drives `shaders/lcv.wgsl`.

use super::super::plan::{human_bytes, Binding, Plan};
use super::super::tensor::{GpuTensor, MapView};
use crate::error::{Error, Result};
use std::sync::Arc;

/// Taps of the shift filter.
pub const TAPS: usize = 7;
/// Columns and rows of one workgroup's tile (must match `shaders/lcv.wgsl`).
const TILE_COLS: usize = 64;
const TILE_ROWS: usize = 8;

#[repr(C)]
#[derive(Clone, Copy, bytemuck::Pod, bytemuck::Zeroable)]
struct Params {
    channels: u32,
    height: u32,
    width: u32,
    base: u32,
    tiles_x: u32,
    tiles_y: u32,
    tiles: u32,
    _pad: u32,
}

pub struct Lcv {
    weight: Arc<wgpu::Buffer>,
}

impl Lcv {
    /// `weight`: the 7 taps `w[0..7]`, `S(f)[y] = Σ_k w[k]·f[clamp(y + k − 3)]`.
    pub fn new(plan: &mut Plan, weight: &[f32]) -> Result<Self> {
        if weight.len() != TAPS {
            return Err(Error::Invalid(format!("LCV shift filter has {} taps, expected {TAPS}", weight.len())));
        }
        if let Some(k) = weight.iter().position(|w| !w.is_finite()) {
            return Err(Error::Invalid(format!("LCV shift filter tap {k} is {}", weight[k])));
        }
        Ok(Self { weight: plan.constant("lcv weight", weight)? })
    }

    /// Dims of the shifted volume for `levels` levels of `bottom`: `[D, C, H, W]`.
    pub fn output_dims(bottom: &MapView, levels: usize) -> [usize; 4] {
        [levels, bottom.channels, bottom.height(), bottom.width()]
    }

    /// Fills `shifted` (`[D][C][H][W]`) from `bottom` (`[C][H][W]`): level 0 is a copy, level i =
    /// S(level i−1), one dispatch per level.
    pub fn record(&self, plan: &mut Plan, label: &str, bottom: &MapView, shifted: &GpuTensor) -> Result<()> {
        let (c, h, w) = (bottom.channels, bottom.height(), bottom.width());
        let levels = shifted.levels();
        if shifted.dims[1..] != [c, h, w] {
            return Err(Error::Invalid(format!(
                "{label}: shifted volume {:?} does not match bottom features [{c}, {h}, {w}]",
                shifted.dims
            )));
        }
        if levels == 0 || c * h * w == 0 {
            return Err(Error::Invalid(format!("{label}: empty shifted volume {:?}", shifted.dims)));
        }
        if Arc::ptr_eq(&bottom.tensor.buffer, &shifted.buffer) {
            return Err(Error::Invalid(format!("{label}: bottom features and shifted volume share one buffer")));
        }
        let level = shifted.level_len();
        if levels > 1 && 2 * level > plan.max_binding_floats() {
            return Err(Error::Invalid(format!(
                "{label}: two LCV levels of [{c}, {h}, {w}] ({}) exceed the device's storage binding limit of {}",
                human_bytes((2 * level * 4) as u64),
                human_bytes(plan.max_binding_bytes() as u64)
            )));
        }
        let tiles_x = w.div_ceil(TILE_COLS);
        let tiles_y = h.div_ceil(TILE_ROWS);
        let tiles = tiles_x * tiles_y * c;
        let max = plan.gpu.limits.max_compute_workgroups_per_dimension as usize;
        let groups_x = tiles.min(max);
        let groups_y = tiles.div_ceil(groups_x);
        if groups_y > max || tiles > u32::MAX as usize || levels * level > u32::MAX as usize {
            return Err(Error::Invalid(format!("{label}: LCV level [{c}, {h}, {w}] is too large for one dispatch")));
        }
        plan.copy(&bottom.tensor.buffer, bottom.offset(), &shifted.buffer, 0, level);
        for i in 1..levels {
            let offset = (i - 1) * level;
            let (_, _, base) = plan.storage_range(offset, 2 * level)?;
            let params = Params {
                channels: c as u32,
                height: h as u32,
                width: w as u32,
                base,
                tiles_x: tiles_x as u32,
                tiles_y: tiles_y as u32,
                tiles: tiles as u32,
                _pad: 0,
            };
            plan.dispatch(
                &format!("{label} level {i}"),
                "lcv",
                "shift",
                &[
                    Binding::Storage { buffer: &shifted.buffer, offset, len: 2 * level },
                    Binding::Storage { buffer: &self.weight, offset: 0, len: TAPS },
                    Binding::Uniform(bytemuck::bytes_of(&params)),
                ],
                [groups_x as u32, groups_y as u32, 1],
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::test_util::{assert_close, gpu, gpu_with, random, upload};
    use super::*;

    /// `S` applied once on the host, exactly as the SPEC writes it.
    fn shift_once(f: &[f32], w: &[f32], c: usize, h: usize, wd: usize) -> Vec<f32> {
        let mut out = vec![0.0f32; c * h * wd];
        for ch in 0..c {
            for y in 0..h {
                for x in 0..wd {
                    let mut acc = 0.0f64;
                    for (k, wk) in w.iter().enumerate() {
                        let yy = (y as isize + k as isize - 3).clamp(0, h as isize - 1) as usize;
                        acc += *wk as f64 * f[(ch * h + yy) * wd + x] as f64;
                    }
                    out[(ch * h + y) * wd + x] = acc as f32;
                }
            }
        }
        out
    }

    /// All D levels, S applied iteratively.
    fn reference(f: &[f32], w: &[f32], levels: usize, c: usize, h: usize, wd: usize) -> Vec<f32> {
        let mut all = f.to_vec();
        let mut cur = f.to_vec();
        for _ in 1..levels {
            cur = shift_once(&cur, w, c, h, wd);
            all.extend_from_slice(&cur);
        }
        all
    }

    /// Runs the op on the GPU; `None` when GPU tests are skipped.
    fn run(w: &[f32], input: &[f32], levels: usize, [c, h, wd]: [usize; 3], cap: Option<u64>) -> Option<Vec<f32>> {
        let mut plan = Plan::new(gpu_with(cap)?);
        // Bottom features at a channel offset of a larger map, as in the network.
        let extra = 2;
        let mut map = random(extra * h * wd, 99);
        map.extend_from_slice(input);
        let bottom = upload(&mut plan, [1, c + extra, h, wd], &map);
        let shifted = plan.tensor("shifted", [levels, c, h, wd]).unwrap();
        let lcv = Lcv::new(&mut plan, w).unwrap();
        lcv.record(&mut plan, "lcv", &bottom.channels_view(extra, c), &shifted).unwrap();
        assert_eq!(plan.labels().len(), levels - 1, "one dispatch per shifted level");
        plan.submit().unwrap();
        Some(plan.gpu.read(&shifted.buffer, 0, shifted.len()).unwrap())
    }

    /// SPEC's initial filter shape (w[2] = 0.3, w[3] = 0.7) and a random filter normalised to
    /// Σ|w| = 1 (so 51 steps stay bounded), D = 51 on C 3, H 8, W 5.
    #[test]
    fn matches_iterated_reference() {
        let dims = [3, 8, 5];
        let n = dims.iter().product::<usize>();
        let input = random(n, 1);
        let mut rw = random(TAPS, 2);
        let norm: f32 = rw.iter().map(|v| v.abs()).sum();
        rw.iter_mut().for_each(|v| *v /= norm);
        let initial = [0.0, 0.0, 0.3, 0.7, 0.0, 0.0, 0.0];
        for (name, w) in [("initial filter", &initial[..]), ("random filter", &rw[..])] {
            let Some(got) = run(w, &input, 51, dims, None) else { return };
            let want = reference(&input, w, 51, dims[0], dims[1], dims[2]);
            assert_eq!(&got[..n], &input[..], "{name}: level 0 is the input unchanged");
            // Values stay in [-1, 1]; 51 sequential 7-tap sums in f32 vs f64.
            assert_close(&got, &want, 1e-5, name);
            // The borders separately, so a padding bug is reported as such.
            let (h, wd) = (dims[1], dims[2]);
            for level in 0..51 {
                for ch in 0..dims[0] {
                    for y in [0, 1, 2, h - 3, h - 2, h - 1] {
                        let at = ((level * dims[0] + ch) * h + y) * wd;
                        assert_close(&got[at..at + wd], &want[at..at + wd], 1e-5, &format!("{name}: level {level} channel {ch} row {y}"));
                    }
                }
            }
        }
    }

    /// The iterated definition differs from one composed kernel at the borders; the GPU must
    /// follow the definition (this also shows the comparison above can tell them apart).
    #[test]
    fn padding_at_every_step_not_composed() {
        let dims = [1, 8, 3];
        let (h, wd) = (dims[1], dims[2]);
        let input = random(h * wd, 5);
        let w = [0.1, 0.0, 0.3, 0.4, 0.0, 0.0, 0.2];
        let levels = 4;
        let Some(got) = run(&w, &input, levels, dims, None) else { return };
        // Composed kernel of level 3 (19 taps, offsets -9..=9), applied once with replicate padding.
        let mut composed = vec![1.0f64];
        for _ in 0..3 {
            let mut next = vec![0.0f64; composed.len() + 6];
            for (i, a) in composed.iter().enumerate() {
                for (k, b) in w.iter().enumerate() {
                    next[i + k] += a * *b as f64;
                }
            }
            composed = next;
        }
        let once: Vec<f32> = (0..h * wd)
            .map(|i| {
                let (y, x) = (i / wd, i % wd);
                let acc: f64 = composed
                    .iter()
                    .enumerate()
                    .map(|(k, c)| c * input[(y as isize + k as isize - 9).clamp(0, h as isize - 1) as usize * wd + x] as f64)
                    .sum();
                acc as f32
            })
            .collect();
        let want = reference(&input, &w, levels, 1, h, wd);
        let l3 = &got[3 * h * wd..];
        assert_close(l3, &want[3 * h * wd..], 1e-5, "level 3 vs iterated reference");
        let worst = l3.iter().zip(&once).map(|(a, b)| (a - b).abs()).fold(0.0f32, f32::max);
        assert!(worst > 1e-3, "level 3 should differ from the composed kernel at the borders (max diff {worst})");
    }

    /// Single-tap filters move rows by exactly 3 per level, saturating at both borders:
    /// w[0] = 1: level i row y = input row max(y − 3i, 0); w[6] = 1: row min(y + 3i, H − 1).
    #[test]
    fn replicate_padding_at_both_borders() {
        // W 70 > one 64-column tile, H 19 not a multiple of the 8-row tile, 2 channels.
        let dims = [2, 19, 70];
        let (c, h, wd) = (dims[0], dims[1], dims[2]);
        let input = random(c * h * wd, 7);
        let levels = 5;
        for (tap, step) in [(0usize, -3isize), (6, 3)] {
            let mut w = [0.0f32; TAPS];
            w[tap] = 1.0;
            let Some(got) = run(&w, &input, levels, dims, None) else { return };
            for i in 0..levels {
                for ch in 0..c {
                    for y in 0..h {
                        let from = (y as isize + step * i as isize).clamp(0, h as isize - 1) as usize;
                        let at = ((i * c + ch) * h + y) * wd;
                        let src = (ch * h + from) * wd;
                        assert_eq!(&got[at..at + wd], &input[src..src + wd], "tap {tap}: level {i} channel {ch} row {y}");
                    }
                }
            }
        }
    }

    #[test]
    fn rejects_other_tap_counts() {
        let Some(g) = gpu() else { return };
        let mut plan = Plan::new(g);
        let err = Lcv::new(&mut plan, &[0.0; 6]).err().expect("6 taps must be rejected");
        assert!(err.to_string().contains("6 taps"), "{err}");
        assert!(Lcv::new(&mut plan, &[0.0; 8]).is_err());
        assert!(Lcv::new(&mut plan, &[0.0, 0.0, f32::NAN, 1.0, 0.0, 0.0, 0.0]).is_err());
    }

    /// Two levels must fit one storage binding: with an 8 KiB binding limit a 960-byte level pair
    /// runs, a 2 x 12 KiB pair is an error, not a validation failure.
    #[test]
    fn binding_limit() {
        let cap = Some(8192);
        let dims = [3, 8, 5];
        let input = random(dims.iter().product(), 3);
        let w = [0.0, 0.0, 0.3, 0.7, 0.0, 0.0, 0.0];
        let Some(got) = run(&w, &input, 6, dims, cap) else { return };
        assert_close(&got, &reference(&input, &w, 6, dims[0], dims[1], dims[2]), 1e-5, "small binding limit");

        let Some(g) = gpu_with(cap) else { return };
        let mut plan = Plan::new(g);
        let bottom = plan.tensor("bottom", [1, 3, 32, 32]).unwrap();
        let shifted = plan.tensor("shifted", [4, 3, 32, 32]).unwrap();
        let lcv = Lcv::new(&mut plan, &w).unwrap();
        let err = lcv.record(&mut plan, "lcv", &bottom.map(), &shifted).err().expect("levels too large for one binding");
        assert!(err.to_string().contains("storage binding limit"), "{err}");
        let wrong = plan.tensor("wrong", [4, 3, 32, 31]).unwrap();
        assert!(lcv.record(&mut plan, "lcv", &bottom.map(), &wrong).is_err(), "mismatched dims");
    }
}
