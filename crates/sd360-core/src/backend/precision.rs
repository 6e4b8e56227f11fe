//! The number format of the Winograd products (issue 19): fp32 everywhere, or bf16 products with
//! fp32 sums where the CPU has AVX512-BF16 (`vdpbf16ps`: two bf16 products per fp32 lane).
//!
//! bf16 keeps fp32's exponent and 8 of its 24 significand bits. Only the products' operands are
//! rounded (the transformed input and the transformed weights); every sum, the transforms and the
//! epilogue stay fp32. The rounding here is the instruction's, so the portable loops reproduce
//! what the vector kernel computes (up to the order of fp32 sums) on every CPU, and the tests
//! compare the two where the CPU has the instruction.

use std::fmt;
use std::str::FromStr;

/// What the Winograd products multiply in.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default)]
pub enum Precision {
    #[default]
    Fp32,
    /// bf16 operands, fp32 accumulation.
    Bf16,
}

impl Precision {
    pub fn name(self) -> &'static str {
        match self {
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        }
    }
}

impl fmt::Display for Precision {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

impl FromStr for Precision {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        [Precision::Fp32, Precision::Bf16]
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| format!("unknown precision {s:?} (fp32 or bf16)"))
    }
}

/// Whether this CPU has the bf16 dot product the vector kernel uses (AVX512-BF16 with AVX512-BW
/// for the interleave).
pub fn bf16_units() -> bool {
    #[cfg(target_arch = "x86_64")]
    {
        std::arch::is_x86_feature_detected!("avx512bf16") && std::arch::is_x86_feature_detected!("avx512bw") && std::arch::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// fp32 -> bf16 bits as `vcvtne2ps2bf16` rounds: to nearest, ties to even, denormals to zero,
/// NaN kept quiet.
pub fn to_bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) | 0x40) as u16;
    }
    if x.abs() < f32::MIN_POSITIVE {
        return ((bits >> 16) & 0x8000) as u16;
    }
    let lsb = (bits >> 16) & 1;
    (bits.wrapping_add(0x7fff + lsb) >> 16) as u16
}

pub fn from_bf16(b: u16) -> f32 {
    f32::from_bits((b as u32) << 16)
}

/// Two bf16 values in one 32-bit word, `lo` in the low half (the element `vdpbf16ps` pairs with
/// the other operand's low half).
pub fn pair(lo: f32, hi: f32) -> u32 {
    to_bf16(lo) as u32 | (to_bf16(hi) as u32) << 16
}

/// One lane of `vdpbf16ps`: `acc + x.hi · w.hi + x.lo · w.lo`, the high pair first as the
/// instruction's definition orders them. The products of two bf16 values are exact in fp32; each
/// sum rounds to nearest; denormal results become zero.
pub fn dot_pair(acc: f32, x: u32, w: u32) -> f32 {
    let ftz = |v: f32| if v.abs() < f32::MIN_POSITIVE { 0.0f32.copysign(v) } else { v };
    let part = |s: u32| {
        let (a, b) = (from_bf16((x >> s) as u16), from_bf16((w >> s) as u16));
        let daz = |v: f32| if v.abs() < f32::MIN_POSITIVE { 0.0 } else { v };
        daz(a) * daz(b)
    };
    let high = ftz(acc + part(16));
    ftz(high + part(0))
}

/// Lane `j` of the result: `(lo[j], hi[j])` as bf16, `lo` in the low half ([`pair`] of 16 lanes).
///
/// # Safety
/// The CPU must have AVX512-BF16 and AVX512-BW ([`bf16_units`]).
#[cfg(target_arch = "x86_64")]
#[inline]
#[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
pub unsafe fn interleave(lo: std::arch::x86_64::__m512, hi: std::arch::x86_64::__m512) -> std::arch::x86_64::__m512i {
    use std::arch::x86_64::*;
    // 32 bf16: lo's 16 in the low half, hi's in the high half; then lo0 hi0 lo1 hi1 ...
    let packed: __m512i = unsafe { std::mem::transmute(_mm512_cvtne2ps_pbh(hi, lo)) };
    let order = _mm512_set_epi16(
        31, 15, 30, 14, 29, 13, 28, 12, 27, 11, 26, 10, 25, 9, 24, 8, 23, 7, 22, 6, 21, 5, 20, 4, 19, 3, 18, 2, 17, 1, 16, 0,
    );
    _mm512_permutexvar_epi16(order, packed)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rounds_to_nearest_even_as_the_instruction() {
        assert_eq!(from_bf16(to_bf16(1.0)), 1.0);
        // 1 + 2^-8 lies halfway between 1 and 1 + 2^-7: ties go to the even significand (1.0)
        assert_eq!(from_bf16(to_bf16(1.0 + 1.0 / 256.0)), 1.0);
        // 1 + 3·2^-8 lies halfway between 1 + 2^-7 and 1 + 2^-6: the even one is 1 + 2^-6
        assert_eq!(from_bf16(to_bf16(1.0 + 3.0 / 256.0)), 1.0 + 1.0 / 64.0);
        assert_eq!(from_bf16(to_bf16(1.0 + 1.5 / 256.0)), 1.0 + 1.0 / 128.0);
        assert_eq!(from_bf16(to_bf16(-3.0)), -3.0);
        assert_eq!(from_bf16(to_bf16(1e-40)), 0.0, "denormals to zero");
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
        assert_eq!(from_bf16(to_bf16(f32::INFINITY)), f32::INFINITY);
        // relative error at most half a unit of the 8-bit significand: 2^-8
        for i in 0..10_000 {
            let x = 0.37 + i as f32 * 1.3e-3;
            assert!(((from_bf16(to_bf16(x)) - x) / x).abs() <= 1.0 / 256.0, "{x}");
        }
        assert_eq!(dot_pair(0.5, pair(2.0, 3.0), pair(0.25, -1.0)), 0.5 - 3.0 + 0.5);
        assert_eq!("bf16".parse::<Precision>().unwrap(), Precision::Bf16);
        assert!("fp16".parse::<Precision>().unwrap_err().contains("fp32 or bf16"));
    }

    /// The rounding and the dot product against the instruction itself, where the CPU has it.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn matches_vdpbf16ps_where_the_cpu_has_it() {
        if !bf16_units() {
            eprintln!("no AVX512-BF16 on this CPU: the emulation is checked against itself only");
            return;
        }
        // magnitudes over several octaves, both signs
        let values: Vec<f32> = (0..3 * 16 * 64u32).map(|i| ((i.wrapping_mul(2654435761) >> 8) as f32 / (1u32 << 24) as f32 - 0.5) * (1 << (i % 7)) as f32).collect();
        for chunk in values.chunks(48) {
            let (x, w, acc) = (&chunk[..16], &chunk[16..32], &chunk[32..48]);
            let (got_pairs, got) = unsafe { hardware(x, w, acc) };
            for j in 0..16 {
                let (xp, wp) = (pair(x[(2 * j) % 16], x[(2 * j + 1) % 16]), pair(w[(2 * j) % 16], w[(2 * j + 1) % 16]));
                assert_eq!(got_pairs[j], pair(x[j], w[j]), "conversion, lane {j}");
                let want = dot_pair(acc[j], xp, wp);
                // a CPU that rounds once where the definition rounds twice differs by an ulp of
                // the terms' magnitude, not of the (possibly cancelled) result
                let terms = acc[j].abs() + dot_pair(0.0, xp & 0x7fff_7fff, wp & 0x7fff_7fff);
                assert!((got[j] - want).abs() <= 2.0 * f32::EPSILON * terms, "dot, lane {j}: {} against {want}", got[j]);
            }
        }
    }

    /// Lane `j`: the pair `(x[j], w[j])` as `vcvtne2ps2bf16` and a permute pack it, and
    /// `vdpbf16ps` of `acc` with the pairs `(x[2j], x[2j+1])` and `(w[2j], w[2j+1])` (mod 16).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512bw,avx512bf16")]
    unsafe fn hardware(x: &[f32], w: &[f32], acc: &[f32]) -> ([u32; 16], [f32; 16]) {
        use std::arch::x86_64::*;
        let (vx, vw) = unsafe { (_mm512_loadu_ps(x.as_ptr()), _mm512_loadu_ps(w.as_ptr())) };
        let mut pairs = [0u32; 16];
        unsafe { _mm512_storeu_si512(pairs.as_mut_ptr().cast(), interleave(vx, vw)) };
        let (px, pw) = (_mm512_cvtne2ps_pbh(vx, vx), _mm512_cvtne2ps_pbh(vw, vw));
        let mut out = [0.0f32; 16];
        unsafe { _mm512_storeu_ps(out.as_mut_ptr(), _mm512_dpbf16_ps(_mm512_loadu_ps(acc.as_ptr()), px, pw)) };
        (pairs, out)
    }

    #[cfg(target_arch = "x86_64")]
    use super::interleave;
}
