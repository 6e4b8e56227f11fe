//! Which vector instructions sd360's CPU kernels ([`super::direct_conv_kernel`],
//! [`super::direct_regression`]) run on.
//!
//! AVX-512 is on servers and some desktops; AVX2 with FMA on nearly every x86-64 CPU since 2013
//! (the common laptop and desktop, AMD before Zen 4). The rewrite picks one, records it in each
//! fused node (attribute `isa`), and the op runs that one: the choice is part of the graph, so a
//! benchmark or a test can ask for AVX2 on a CPU that also has AVX-512.

use std::fmt;
use std::str::FromStr;

/// An instruction set a kernel is written for, weakest first.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash)]
pub enum Isa {
    /// Plain loops: any CPU, slowly (the tests' second opinion; the backend uses tract's
    /// convolutions instead).
    Portable,
    /// AVX2 + FMA: 8-lane vectors, 16 registers.
    Avx2,
    /// AVX-512F: 16-lane vectors, 32 registers, lane masks.
    Avx512,
}

impl Isa {
    /// The best this CPU runs.
    pub fn detect() -> Isa {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx512f") {
                return Isa::Avx512;
            }
            if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma") {
                return Isa::Avx2;
            }
        }
        Isa::Portable
    }

    /// Whether this CPU can run code written for `self`.
    pub fn runs_here(self) -> bool {
        self <= Isa::detect()
    }

    /// `self`, or the error that says this CPU cannot run it.
    pub fn require(self) -> Result<Isa, String> {
        if self.runs_here() { Ok(self) } else { Err(format!("this CPU has no {self} (it runs {})", Isa::detect())) }
    }

    /// Every instruction set this CPU runs, best first (what the kernel tests cover).
    pub fn supported() -> Vec<Isa> {
        [Isa::Avx512, Isa::Avx2, Isa::Portable].into_iter().filter(|i| i.runs_here()).collect()
    }

    /// A vector kernel (faster than tract's convolutions), not the portable loops.
    pub fn is_vector(self) -> bool {
        self != Isa::Portable
    }

    pub fn name(self) -> &'static str {
        match self {
            Isa::Portable => "portable",
            Isa::Avx2 => "avx2",
            Isa::Avx512 => "avx512",
        }
    }

    /// How the notes and errors name it.
    pub fn label(self) -> &'static str {
        match self {
            Isa::Portable => "portable loops",
            Isa::Avx2 => "AVX2",
            Isa::Avx512 => "AVX-512",
        }
    }
}

impl fmt::Display for Isa {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.label())
    }
}

impl FromStr for Isa {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        [Isa::Portable, Isa::Avx2, Isa::Avx512]
            .into_iter()
            .find(|i| i.name() == s)
            .ok_or_else(|| format!("unknown instruction set {s:?} (avx512, avx2 or portable)"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_and_order_by_strength() {
        for isa in [Isa::Portable, Isa::Avx2, Isa::Avx512] {
            assert_eq!(isa.name().parse::<Isa>().unwrap(), isa);
        }
        assert!("sse".parse::<Isa>().unwrap_err().contains("avx512, avx2"));
        let here = Isa::supported();
        assert_eq!(here.first(), Some(&Isa::detect()));
        assert!(here.contains(&Isa::Portable));
        assert!(here.windows(2).all(|w| w[0] > w[1]));
        assert_eq!(Isa::Portable.require(), Ok(Isa::Portable));
        if !Isa::Avx512.runs_here() {
            assert!(Isa::Avx512.require().unwrap_err().contains("this CPU has no AVX-512"));
        }
    }
}
