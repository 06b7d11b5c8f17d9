//! Arithmetic over a small fixed batch of nodes ("lanes"), so that one generic collision serves
//! the scalar slow paths (`f64`) and the kernel (`Lanes`, eight nodes at once). Every operation
//! on `Lanes` is a plain loop over eight values, which LLVM turns into vector instructions of
//! the width the kernel variant enables ([`KernelVariant`]: one zmm register with AVX-512, two
//! ymm with AVX2, four xmm on the baseline); the loop vectoriser alone does not vectorise a
//! 19-population collision.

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

/// Eight f64 values. A plain array on every target: each operation is a loop over the eight
/// lanes, which LLVM turns into vector instructions of whatever width the enclosing kernel
/// variant enables (see [`KernelVariant`]). Only IEEE-exact operations (+, −, ×, ÷, √ and, in
/// the noise, fused multiply-adds written as `mul_add`) are used, so every variant gives the
/// same bits.
#[derive(Clone, Copy, Debug)]
#[repr(align(64))]
pub struct Lanes(pub [f64; LANES]);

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

/// Which compiled version of the hot kernels (row collision and its noise) a fluid runs. The
/// build targets the baseline of its architecture; the x86-64 variants are the same source
/// compiled with `#[target_feature]` and chosen at run time, bitwise equal to `Portable`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KernelVariant {
    /// Baseline instructions of the target (SSE2 on x86-64).
    Portable,
    /// x86-64 with AVX2 and FMA (256-bit vectors).
    Avx2,
    /// x86-64 with AVX-512F/DQ (512-bit vectors).
    Avx512,
}

/// Environment variable that forces a kernel variant (`portable`, `avx2`, `avx512`).
pub const KERNEL_ENV: &str = "FLUCTLB_KERNEL";

impl KernelVariant {
    pub const ALL: [KernelVariant; 3] = [
        KernelVariant::Portable,
        KernelVariant::Avx2,
        KernelVariant::Avx512,
    ];

    /// The user-facing name.
    pub fn name(self) -> &'static str {
        match self {
            KernelVariant::Portable => "portable",
            KernelVariant::Avx2 => "avx2",
            KernelVariant::Avx512 => "avx512",
        }
    }

    /// Whether this CPU can run the variant.
    pub fn available(self) -> bool {
        match self {
            KernelVariant::Portable => true,
            #[cfg(target_arch = "x86_64")]
            KernelVariant::Avx2 => {
                is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma")
            }
            #[cfg(target_arch = "x86_64")]
            KernelVariant::Avx512 => {
                is_x86_feature_detected!("avx512f")
                    && is_x86_feature_detected!("avx512dq")
                    && is_x86_feature_detected!("avx2")
                    && is_x86_feature_detected!("fma")
            }
            #[cfg(not(target_arch = "x86_64"))]
            _ => false,
        }
    }

    /// The fastest variant this CPU runs.
    pub fn best() -> KernelVariant {
        let mut v = KernelVariant::ALL;
        v.reverse();
        v.into_iter()
            .find(|k| k.available())
            .unwrap_or(KernelVariant::Portable)
    }

    /// The variant named `name` (`key` names the setting in errors); refused if this CPU lacks it.
    pub fn parse(name: &str, key: &str) -> crate::Result<KernelVariant> {
        let avail: Vec<&str> = KernelVariant::ALL
            .iter()
            .filter(|k| k.available())
            .map(|k| k.name())
            .collect();
        let range = format!("one of {} on this CPU", avail.join(", "));
        match KernelVariant::ALL.into_iter().find(|k| k.name() == name) {
            Some(k) if k.available() => Ok(k),
            _ => Err(crate::Error::param(key, name, range)),
        }
    }

    /// The variant a new fluid uses: [`KERNEL_ENV`] if set, else the best available.
    pub fn from_env() -> crate::Result<KernelVariant> {
        match std::env::var(KERNEL_ENV) {
            Ok(v) if !v.is_empty() => KernelVariant::parse(&v, KERNEL_ENV),
            _ => Ok(KernelVariant::best()),
        }
    }
}

/// Loads and stores of a batch of [`LANES`] nodes.
pub trait LaneVec: Real {
    /// Nodes per batch.
    const WIDTH: usize;
    fn load(s: &[f64], at: usize) -> Self;
    fn store(self, s: &mut [f64], at: usize);
    /// Load `WIDTH` values from `p`.
    ///
    /// # Safety
    /// `p .. p + WIDTH` must be readable.
    unsafe fn load_ptr(p: *const f64) -> Self;
    /// Store `WIDTH` values to `p`.
    ///
    /// # Safety
    /// `p .. p + WIDTH` must be writable and not aliased.
    unsafe fn store_ptr(self, p: *mut f64);
    /// Load `WIDTH` f32 from `p`, converted to f64 (exact).
    ///
    /// # Safety
    /// `p .. p + WIDTH` must be readable.
    unsafe fn load_f32_ptr(p: *const f32) -> Self;
    /// Store `WIDTH` values to `p`, rounded to f32 (IEEE round to nearest, ties to even: the
    /// same bits as `as f32`).
    ///
    /// # Safety
    /// `p .. p + WIDTH` must be writable and not aliased.
    unsafe fn store_f32_ptr(self, p: *mut f32);
}

/// How a grid stores a population n_i: [`f64`] as is, [`f32`] as the deviation from the rest
/// equilibrium δ_i = n_i − w_i ρ₀ (`rest` = w_i ρ₀), so that the 24-bit mantissa resolves the
/// small non-equilibrium and thermal parts. Conversions happen at loads and stores only: the
/// arithmetic stays f64.
pub trait Store: crate::lattice::memory::Pod {
    /// n from the stored value `s`.
    fn get(s: Self, rest: f64) -> f64;
    /// The stored value of n.
    fn put(n: f64, rest: f64) -> Self;
    /// [`Store::get`] of a row of values into `dst` (same length).
    fn get_row(src: &[Self], rest: f64, dst: &mut [f64]);
    /// The values as n_i, if they are stored as such (f64): then read in place.
    fn as_f64(s: &[Self]) -> Option<&[f64]>;
    /// [`Store::get`] of `WIDTH` consecutive values.
    ///
    /// # Safety
    /// `p .. p + L::WIDTH` must be readable.
    unsafe fn load<L: LaneVec>(p: *const Self, rest: f64) -> L;
    /// [`Store::put`] of `WIDTH` consecutive values.
    ///
    /// # Safety
    /// `p .. p + L::WIDTH` must be writable and not aliased.
    unsafe fn store<L: LaneVec>(v: L, p: *mut Self, rest: f64);
}

impl Store for f64 {
    #[inline(always)]
    fn get(s: f64, _rest: f64) -> f64 {
        s
    }
    #[inline(always)]
    fn put(n: f64, _rest: f64) -> f64 {
        n
    }
    #[inline(always)]
    fn get_row(src: &[f64], _rest: f64, dst: &mut [f64]) {
        dst.copy_from_slice(src);
    }
    #[inline(always)]
    fn as_f64(s: &[f64]) -> Option<&[f64]> {
        Some(s)
    }
    #[inline(always)]
    unsafe fn load<L: LaneVec>(p: *const f64, _rest: f64) -> L {
        // SAFETY: forwarded from the caller.
        unsafe { L::load_ptr(p) }
    }
    #[inline(always)]
    unsafe fn store<L: LaneVec>(v: L, p: *mut f64, _rest: f64) {
        // SAFETY: forwarded from the caller.
        unsafe { v.store_ptr(p) }
    }
}

impl Store for f32 {
    #[inline(always)]
    fn get(s: f32, rest: f64) -> f64 {
        rest + s as f64
    }
    #[inline(always)]
    fn put(n: f64, rest: f64) -> f32 {
        (n - rest) as f32
    }
    #[inline(always)]
    fn get_row(src: &[f32], rest: f64, dst: &mut [f64]) {
        assert_eq!(src.len(), dst.len());
        for (d, &v) in dst.iter_mut().zip(src) {
            *d = rest + v as f64;
        }
    }
    #[inline(always)]
    fn as_f64(_: &[f32]) -> Option<&[f64]> {
        None
    }
    #[inline(always)]
    unsafe fn load<L: LaneVec>(p: *const f32, rest: f64) -> L {
        // SAFETY: forwarded from the caller.
        L::splat(rest) + unsafe { L::load_f32_ptr(p) }
    }
    #[inline(always)]
    unsafe fn store<L: LaneVec>(v: L, p: *mut f32, rest: f64) {
        // SAFETY: forwarded from the caller.
        unsafe { (v - L::splat(rest)).store_f32_ptr(p) }
    }
}

impl LaneVec for Lanes {
    const WIDTH: usize = LANES;
    #[inline(always)]
    fn load(s: &[f64], at: usize) -> Self {
        Lanes::load(s, at)
    }
    #[inline(always)]
    fn store(self, s: &mut [f64], at: usize) {
        Lanes::store(self, s, at)
    }
    #[inline(always)]
    unsafe fn load_ptr(p: *const f64) -> Self {
        // SAFETY: forwarded from the caller.
        Lanes(unsafe { p.cast::<[f64; LANES]>().read_unaligned() })
    }
    #[inline(always)]
    unsafe fn store_ptr(self, p: *mut f64) {
        // SAFETY: forwarded from the caller.
        unsafe { p.cast::<[f64; LANES]>().write_unaligned(self.0) }
    }
    #[inline(always)]
    unsafe fn load_f32_ptr(p: *const f32) -> Self {
        // SAFETY: forwarded from the caller.
        Lanes(unsafe { p.cast::<[f32; LANES]>().read_unaligned() }.map(f64::from))
    }
    #[inline(always)]
    unsafe fn store_f32_ptr(self, p: *mut f32) {
        // SAFETY: forwarded from the caller.
        unsafe {
            p.cast::<[f32; LANES]>()
                .write_unaligned(self.0.map(|v| v as f32))
        }
    }
}

#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub struct Lanes512(std::arch::x86_64::__m512d);

#[cfg(target_arch = "x86_64")]
mod imp512 {
    use super::{LaneVec, Lanes512 as Lanes, Real, LANES};
    use std::arch::x86_64::*;
    use std::ops::{Add, Mul, Neg, Sub};

    impl Add for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn add(self, o: Lanes) -> Lanes {
            // SAFETY (all intrinsics in this module): `Lanes512` is only used inside the
            // AVX-512 kernel variant, entered after the CPU was checked.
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
            let sign = unsafe { _mm512_set1_epi64(i64::MIN) };
            Lanes(unsafe {
                _mm512_castsi512_pd(_mm512_xor_si512(_mm512_castpd_si512(self.0), sign))
            })
        }
    }
    impl Real for Lanes {
        #[inline(always)]
        fn splat(v: f64) -> Lanes {
            Lanes(unsafe { _mm512_set1_pd(v) })
        }
        #[inline(always)]
        fn sqrt(self) -> Lanes {
            Lanes(unsafe { _mm512_sqrt_pd(self.0) })
        }
        #[inline(always)]
        fn recip(self) -> Lanes {
            Lanes(unsafe { _mm512_div_pd(_mm512_set1_pd(1.0), self.0) })
        }
    }
    impl LaneVec for Lanes {
        const WIDTH: usize = LANES;
        /// Load eight consecutive values starting at `at`.
        #[inline(always)]
        fn load(s: &[f64], at: usize) -> Lanes {
            let s = &s[at..at + LANES];
            // SAFETY: `s` holds exactly LANES values; unaligned load.
            Lanes(unsafe { _mm512_loadu_pd(s.as_ptr()) })
        }
        /// Store eight consecutive values starting at `at`.
        #[inline(always)]
        fn store(self, s: &mut [f64], at: usize) {
            let s = &mut s[at..at + LANES];
            // SAFETY: `s` holds exactly LANES values; unaligned store.
            unsafe { _mm512_storeu_pd(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        unsafe fn load_ptr(p: *const f64) -> Lanes {
            // SAFETY: forwarded from the caller.
            Lanes(unsafe { _mm512_loadu_pd(p) })
        }
        #[inline(always)]
        unsafe fn store_ptr(self, p: *mut f64) {
            // SAFETY: forwarded from the caller.
            unsafe { _mm512_storeu_pd(p, self.0) }
        }
        #[inline(always)]
        unsafe fn load_f32_ptr(p: *const f32) -> Lanes {
            // SAFETY: forwarded from the caller (eight f32 = one ymm load).
            Lanes(unsafe { _mm512_cvtps_pd(_mm256_loadu_ps(p)) })
        }
        #[inline(always)]
        unsafe fn store_f32_ptr(self, p: *mut f32) {
            // SAFETY: forwarded from the caller; rounds under the default MXCSR (to nearest).
            unsafe { _mm256_storeu_ps(p, _mm512_cvtpd_ps(self.0)) }
        }
    }
}

/// Four f64 values in one ymm register: the AVX2 kernel's batch (sixteen ymm registers hold a
/// node batch's 19 populations with few spills; eight lanes as two ymm halves spilled heavily).
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy, Debug)]
#[repr(transparent)]
pub struct Lanes256(std::arch::x86_64::__m256d);

#[cfg(target_arch = "x86_64")]
mod imp256 {
    use super::{LaneVec, Lanes256 as Lanes, Real};
    use std::arch::x86_64::*;
    use std::ops::{Add, Mul, Neg, Sub};

    impl Add for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn add(self, o: Lanes) -> Lanes {
            // SAFETY (all intrinsics in this module): `Lanes256` is only used inside the AVX2
            // kernel variant, entered after the CPU was checked.
            Lanes(unsafe { _mm256_add_pd(self.0, o.0) })
        }
    }
    impl Sub for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn sub(self, o: Lanes) -> Lanes {
            Lanes(unsafe { _mm256_sub_pd(self.0, o.0) })
        }
    }
    impl Mul for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn mul(self, o: Lanes) -> Lanes {
            Lanes(unsafe { _mm256_mul_pd(self.0, o.0) })
        }
    }
    impl Mul<f64> for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn mul(self, o: f64) -> Lanes {
            Lanes(unsafe { _mm256_mul_pd(self.0, _mm256_set1_pd(o)) })
        }
    }
    impl Neg for Lanes {
        type Output = Lanes;
        #[inline(always)]
        fn neg(self) -> Lanes {
            Lanes(unsafe { _mm256_xor_pd(self.0, _mm256_set1_pd(-0.0)) })
        }
    }
    impl Real for Lanes {
        #[inline(always)]
        fn splat(v: f64) -> Lanes {
            Lanes(unsafe { _mm256_set1_pd(v) })
        }
        #[inline(always)]
        fn sqrt(self) -> Lanes {
            Lanes(unsafe { _mm256_sqrt_pd(self.0) })
        }
        #[inline(always)]
        fn recip(self) -> Lanes {
            Lanes(unsafe { _mm256_div_pd(_mm256_set1_pd(1.0), self.0) })
        }
    }
    impl LaneVec for Lanes {
        const WIDTH: usize = 4;
        #[inline(always)]
        fn load(s: &[f64], at: usize) -> Lanes {
            let s = &s[at..at + 4];
            // SAFETY: `s` holds exactly 4 values; unaligned load.
            Lanes(unsafe { _mm256_loadu_pd(s.as_ptr()) })
        }
        #[inline(always)]
        fn store(self, s: &mut [f64], at: usize) {
            let s = &mut s[at..at + 4];
            // SAFETY: `s` holds exactly 4 values; unaligned store.
            unsafe { _mm256_storeu_pd(s.as_mut_ptr(), self.0) }
        }
        #[inline(always)]
        unsafe fn load_ptr(p: *const f64) -> Lanes {
            // SAFETY: forwarded from the caller.
            Lanes(unsafe { _mm256_loadu_pd(p) })
        }
        #[inline(always)]
        unsafe fn store_ptr(self, p: *mut f64) {
            // SAFETY: forwarded from the caller.
            unsafe { _mm256_storeu_pd(p, self.0) }
        }
        #[inline(always)]
        unsafe fn load_f32_ptr(p: *const f32) -> Lanes {
            // SAFETY: forwarded from the caller (four f32 = one xmm load).
            Lanes(unsafe { _mm256_cvtps_pd(_mm_loadu_ps(p)) })
        }
        #[inline(always)]
        unsafe fn store_f32_ptr(self, p: *mut f32) {
            // SAFETY: forwarded from the caller; rounds under the default MXCSR (to nearest).
            unsafe { _mm_storeu_ps(p, _mm256_cvtpd_ps(self.0)) }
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
