//! Arithmetic over a small fixed batch of nodes ("lanes"), so that one generic collision serves
//! the scalar slow paths (`f64`) and the kernel (`Lanes`, eight nodes at once). Every operation
//! on `Lanes` is a plain loop over eight values, which LLVM turns into one vector instruction;
//! the loop vectoriser alone does not vectorise a 19-population collision.

use std::ops::{Add, Mul, Neg, Sub};

/// Number of nodes processed together by the kernel.
pub const LANES: usize = 8;

/// What the collision needs of a number type.
pub trait Real:
    Copy
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Mul<f64, Output = Self>
    + Neg<Output = Self>
{
    fn splat(v: f64) -> Self;
    fn sqrt(self) -> Self;
    fn recip(self) -> Self;
}

impl Real for f64 {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        v
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        f64::sqrt(self)
    }
    #[inline(always)]
    fn recip(self) -> Self {
        1.0 / self
    }
}

/// Eight f64 values: one AVX-512 register where the build targets AVX-512 (always, with the
/// project's `target-cpu=native` on this machine kind), an array elsewhere. Explicit 512-bit
/// intrinsics because LLVM's auto-vectoriser prefers 256-bit vectors on these CPUs.
#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub struct Lanes(std::arch::x86_64::__m512d);

#[cfg(all(target_arch = "x86_64", target_feature = "avx512f"))]
mod imp {
    use super::{Lanes, LANES};
    use std::arch::x86_64::*;
    use std::ops::{Add, Mul, Neg, Sub};

    impl Add for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn add(self, o: Lanes) -> Lanes {
            // SAFETY (all intrinsics in this module): the cfg guarantees AVX-512F.
            Lanes(unsafe { _mm512_add_pd(self.0, o.0) })
        }
    }
    impl Sub for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn sub(self, o: Lanes) -> Lanes {
            Lanes(unsafe { _mm512_sub_pd(self.0, o.0) })
        }
    }
    impl Mul for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn mul(self, o: Lanes) -> Lanes {
            Lanes(unsafe { _mm512_mul_pd(self.0, o.0) })
        }
    }
    impl Mul<f64> for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn mul(self, o: f64) -> Lanes {
            Lanes(unsafe { _mm512_mul_pd(self.0, _mm512_set1_pd(o)) })
        }
    }
    impl Neg for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn neg(self) -> Lanes {
            Lanes(unsafe { _mm512_sub_pd(_mm512_setzero_pd(), self.0) })
        }
    }
    impl Lanes {
        #[inline(always)]
        pub fn splat(v: f64) -> Lanes {
            Lanes(unsafe { _mm512_set1_pd(v) })
        }
        #[inline(always)]
        pub fn sqrt(self) -> Lanes {
            Lanes(unsafe { _mm512_sqrt_pd(self.0) })
        }
        #[inline(always)]
        pub fn recip(self) -> Lanes {
            Lanes(unsafe { _mm512_div_pd(_mm512_set1_pd(1.0), self.0) })
        }
        /// Load eight consecutive values starting at `at`.
        #[inline(always)]
        pub fn load(s: &[f64], at: usize) -> Lanes {
            let s = &s[at..at + LANES];
            // SAFETY: `s` holds exactly LANES values; unaligned load.
            Lanes(unsafe { _mm512_loadu_pd(s.as_ptr()) })
        }
        /// Store eight consecutive values starting at `at`.
        #[inline(always)]
        pub fn store(self, s: &mut [f64], at: usize) {
            let s = &mut s[at..at + LANES];
            // SAFETY: `s` holds exactly LANES values; unaligned store.
            unsafe { _mm512_storeu_pd(s.as_mut_ptr(), self.0) }
        }
        pub fn to_array(self) -> [f64; LANES] {
            let mut a = [0.0; LANES];
            self.store(&mut a, 0);
            a
        }
    }
}

/// Eight f64 values (portable fallback).
#[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
#[derive(Clone, Copy, Debug)]
#[repr(align(64))]
pub struct Lanes(pub [f64; LANES]);

#[cfg(not(all(target_arch = "x86_64", target_feature = "avx512f")))]
mod imp {
    use super::{Lanes, LANES};
    use std::ops::{Add, Mul, Neg, Sub};

    macro_rules! lanewise {
        ($tr:ident, $f:ident, $op:tt) => {
            impl $tr for Lanes {
                type Output = Lanes;
                #[inline(always)]
                fn $f(self, o: Lanes) -> Lanes {
                    let mut v = [0.0; LANES];
                    for l in 0..LANES {
                        v[l] = self.0[l] $op o.0[l];
                    }
                    Lanes(v)
                }
            }
        };
    }
    lanewise!(Add, add, +);
    lanewise!(Sub, sub, -);
    lanewise!(Mul, mul, *);

    impl Mul<f64> for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn mul(self, o: f64) -> Lanes {
            Lanes(self.0.map(|v| v * o))
        }
    }
    impl Neg for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn neg(self) -> Lanes {
            Lanes(self.0.map(|v| -v))
        }
    }
    impl Lanes {
        #[inline(always)]
        pub fn splat(v: f64) -> Lanes {
            Lanes([v; LANES])
        }
        #[inline(always)]
        pub fn sqrt(self) -> Lanes {
            Lanes(self.0.map(f64::sqrt))
        }
        #[inline(always)]
        pub fn recip(self) -> Lanes {
            Lanes(self.0.map(|v| 1.0 / v))
        }
        /// Load eight consecutive values starting at `at`.
        #[inline(always)]
        pub fn load(s: &[f64], at: usize) -> Lanes {
            let mut v = [0.0; LANES];
            v.copy_from_slice(&s[at..at + LANES]);
            Lanes(v)
        }
        /// Store eight consecutive values starting at `at`.
        #[inline(always)]
        pub fn store(self, s: &mut [f64], at: usize) {
            s[at..at + LANES].copy_from_slice(&self.0);
        }
        pub fn to_array(self) -> [f64; LANES] {
            self.0
        }
    }
}

impl Real for Lanes {
    #[inline(always)]
    fn splat(v: f64) -> Self {
        Lanes::splat(v)
    }
    #[inline(always)]
    fn sqrt(self) -> Self {
        Lanes::sqrt(self)
    }
    #[inline(always)]
    fn recip(self) -> Self {
        Lanes::recip(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn lanes_arithmetic_matches_scalar() {
        let a: Vec<f64> = (0..LANES).map(|i| 1.0 + i as f64 * 0.37).collect();
        let b: Vec<f64> = (0..LANES).map(|i| 2.0 - i as f64 * 0.11).collect();
        let (x, y) = (Lanes::load(&a, 0), Lanes::load(&b, 0));
        let r = ((x + y) * x - y * 3.0 + (-x)).sqrt() * x.recip();
        let r = r.to_array();
        for l in 0..LANES {
            let (p, q) = (a[l], b[l]);
            let want = ((p + q) * p - q * 3.0 + (-p)).sqrt() * (1.0 / p);
            assert_eq!(r[l].to_bits(), want.to_bits(), "lane {l}");
        }
    }
}
