//! Counter-based random numbers: Philox4x32-10 (Salmon et al., SC'11, "Parallel random numbers:
//! as easy as 1, 2, 3"), bit-exact with Random123 (known-answer tests below).
//!
//! A random block is a pure function of (key, counter): there is no state to store, to split
//! between threads or to write into checkpoints. fluctlb keys every draw by
//!
//! * key     = the user's 64-bit `seed` (a *key*, not a counter offset: docs/physics.md §5 names
//!   ESPResSo's offset seeding, which correlated "independent" runs, as the trap to avoid);
//! * counter = (step, global index, sub-block, stream): `step` is the LB step for the fluid and
//!   the MD step for particles, the index is the global node index or particle id, the
//!   sub-block numbers the 4-word blocks drawn for one index, and the stream separates fluid
//!   from particle noise.
//!
//! Hence the same seed gives bitwise the same numbers whatever the thread count or (later) domain
//! decomposition.

/// Philox multipliers and Weyl key increments (Random123 `philox.h`).
const M0: u32 = 0xD251_1F53;
const M1: u32 = 0xCD9E_8D57;
const W0: u32 = 0x9E37_79B9;
const W1: u32 = 0xBB67_AE85;

/// Random streams (the top counter word), so fluid and particle noise never share numbers.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
#[repr(u32)]
pub enum Stream {
    /// LB mode noise, indexed by global node.
    Fluid = 0,
    /// Particle coupling noise, indexed by particle id.
    Particle = 1,
}

#[inline(always)]
fn mulhilo(a: u32, b: u32) -> (u32, u32) {
    let p = a as u64 * b as u64;
    ((p >> 32) as u32, p as u32)
}

/// One Philox4x32-10 block.
#[inline(always)]
pub fn philox4x32_10(ctr: [u32; 4], key: [u32; 2]) -> [u32; 4] {
    let [mut c0, mut c1, mut c2, mut c3] = ctr;
    let [mut k0, mut k1] = key;
    for r in 0..10 {
        if r > 0 {
            k0 = k0.wrapping_add(W0);
            k1 = k1.wrapping_add(W1);
        }
        let (hi0, lo0) = mulhilo(M0, c0);
        let (hi1, lo1) = mulhilo(M1, c2);
        let n0 = hi1 ^ c1 ^ k0;
        let n2 = hi0 ^ c3 ^ k1;
        c0 = n0;
        c1 = lo1;
        c2 = n2;
        c3 = lo0;
    }
    [c0, c1, c2, c3]
}

/// Four random words for (seed, stream, step, index, sub-block). `index` must be below 2^40 and
/// `sub` below 256 (checked in debug builds; the fluid and the particles guarantee it).
#[inline(always)]
pub fn block(seed: u64, stream: Stream, step: u64, index: u64, sub: u32) -> [u32; 4] {
    debug_assert!(index < crate::lattice::MAX_NODES && sub < 256);
    let ctr = [
        step as u32,
        (step >> 32) as u32,
        index as u32,
        ((index >> 32) as u32) | (sub << 8) | ((stream as u32) << 16),
    ];
    philox4x32_10(ctr, [seed as u32, (seed >> 32) as u32])
}

/// 2^-32.
const TWO_M32: f64 = 1.0 / 4_294_967_296.0;

/// A u32 mapped to the open interval (0, 1), symmetric about ½: (u + ½)·2^-32.
#[inline(always)]
pub fn open01(u: u32) -> f64 {
    (u as f64 + 0.5) * TWO_M32
}

/// A u32 mapped to zero-mean, unit-variance uniform noise: √12 · (U − ½) with U in (0, 1).
/// The map is exactly antisymmetric under u → 2³²−1−u, so the mean is zero to the last bit
/// (docs/physics.md §5: ESPResSo once drew from (0, 1] and created spurious flows).
#[inline(always)]
pub fn uniform_unit(u: u32) -> f64 {
    const SQRT12: f64 = 3.464_101_615_137_754_6;
    SQRT12 * (open01(u) - 0.5)
}

/// Two independent standard normals from two words (Box–Muller). U1 lies in (0, 1), so the
/// logarithm is finite; the largest |z| is √(−2 ln 2^-33) ≈ 6.75. The logarithm and the
/// sine/cosine are the branch-free polynomials below (not libm), so that the compiler
/// vectorises them over nodes; both are accurate to a few 1e-16.
#[inline(always)]
pub fn gaussian_pair(a: u32, b: u32) -> (f64, f64) {
    let r = (-2.0 * ln_unit(open01(a))).sqrt();
    let (s, c) = sin_cos_turn(open01(b));
    (r * c, r * s)
}

/// 1/(2k+1), k = 0..10: the atanh series of [`ln_unit`].
const LN_COEF: [f64; 11] = {
    let mut c = [0.0; 11];
    let mut k = 0;
    while k < 11 {
        c[k] = 1.0 / (2 * k + 1) as f64;
        k += 1;
    }
    c
};

/// Taylor coefficients (−1)^k/(2k+1)! of sin φ/φ and (−1)^k/(2k)! of cos φ in φ², k = 0..8.
const SIN_COEF: [f64; 9] = taylor(1);
const COS_COEF: [f64; 9] = taylor(0);

const fn taylor(odd: usize) -> [f64; 9] {
    let mut c = [0.0; 9];
    let mut k = 0;
    let mut fact = 1.0; // (2k + odd)!
    let mut n = 1;
    while n <= odd {
        fact *= n as f64;
        n += 1;
    }
    while k < 9 {
        c[k] = if k % 2 == 0 { 1.0 / fact } else { -1.0 / fact };
        fact *= ((2 * k + odd + 1) * (2 * k + odd + 2)) as f64;
        k += 1;
    }
    c
}

/// ln x for normal x in (0, 1]: x = m 2^e with m in [√½, √2), ln m = 2 atanh(s),
/// s = (m − 1)/(m + 1), |s| < 0.172, series to s²¹ (truncation < 1e-17).
#[inline(always)]
pub fn ln_unit(x: f64) -> f64 {
    const LN2: f64 = std::f64::consts::LN_2;
    let bits = x.to_bits();
    let e = ((bits >> 52) & 0x7ff) as i64 - 1023;
    let m = f64::from_bits((bits & 0x000f_ffff_ffff_ffff) | 0x3ff0_0000_0000_0000);
    let big = m > std::f64::consts::SQRT_2;
    let m = if big { 0.5 * m } else { m };
    let e = if big { e + 1 } else { e };
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    // Horner with fused multiply-adds (one rounding per step, and the same in the vector path).
    let mut p = LN_COEF[10];
    for k in (0..10).rev() {
        p = p.mul_add(s2, LN_COEF[k]);
    }
    2.0 * s * p + e as f64 * LN2
}

/// (sin 2πu, cos 2πu) for u in [0, 1]: quadrant q = round(4u), φ = (4u − q)·π/2 in
/// [−π/4, π/4], Taylor series of sin to φ¹⁷ and cos to φ¹⁶ (truncation < 1e-17).
/// The fallback without FMA hardware is correct but slow (`mul_add` is then a libm call).
#[inline(always)]
pub fn sin_cos_turn(u: f64) -> (f64, f64) {
    let t = 4.0 * u;
    let q = (t + 0.5).floor();
    let phi = (t - q) * std::f64::consts::FRAC_PI_2;
    let p2 = phi * phi;
    // sin φ = φ Σ (−φ²)^k/(2k+1)!, cos φ = Σ (−φ²)^k/(2k)!, Horner in φ² with fused steps.
    let (mut sp, mut cp) = (SIN_COEF[8], COS_COEF[8]);
    for k in (0..8).rev() {
        sp = sp.mul_add(p2, SIN_COEF[k]);
        cp = cp.mul_add(p2, COS_COEF[k]);
    }
    let (s, c) = (phi * sp, cp);
    match (q as i64) & 3 {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    }
}

/// The fluid's Box–Muller pair, in f32 arithmetic (the fluid's thermal noise needs no more than
/// f32's 2^-24 relative precision, and f32 lanes are twice as many per register as f64 ones and
/// have a cheaper divide and square root). U1 = ⌊a/2⌋·2^-31 + 2^-32 (rounded) lies in
/// [2^-32, 1], so the logarithm is finite and the largest |z| is √(64 ln 2) ≈ 6.66; U2 keeps the
/// top 24 bits of b, (⌊b/2^8⌋ + ½)·2^-24, exact. Returns (r cos 2πU2, r sin 2πU2), each within
/// a few f32 ulps of the exact map. Integer steps and IEEE operations only (fused where written
/// `mul_add`), so the lane versions below give the same bits.
#[inline(always)]
pub fn gaussian_pair_f32(a: u32, b: u32) -> (f32, f32) {
    let r = radius_f32(a);
    let (s, c) = sin_cos_f32(b);
    (r * c, r * s)
}

/// 1/(2k+1), k = 0..4: the atanh series of [`radius_f32`]'s logarithm (truncation < 2e-9
/// relative for |s| < 0.172).
const LN_COEF_F32: [f32; 5] = [1.0, 1.0 / 3.0, 0.2, 1.0 / 7.0, 1.0 / 9.0];
/// Taylor coefficients of sin φ/φ (to φ¹⁰) and cos φ (to φ¹²) in φ², |φ| ≤ π/4: truncation
/// below 3e-9 and 1.2e-10.
const SIN_COEF_F32: [f32; 6] = f32_coef(&SIN_COEF);
const COS_COEF_F32: [f32; 7] = f32_coef(&COS_COEF);
/// π/2 · 2^-24: φ = d · PHI_F32 for the integer d of [`sin_cos_f32`].
const PHI_F32: f32 = (std::f64::consts::FRAC_PI_2 / 16_777_216.0) as f32;
const TWO_M31_F32: f32 = 1.0 / 2_147_483_648.0;
const TWO_M32_F32: f32 = 1.0 / 4_294_967_296.0;

const fn f32_coef<const N: usize>(c: &[f64; 9]) -> [f32; N] {
    let mut o = [0.0f32; N];
    let mut k = 0;
    while k < N {
        o[k] = c[k] as f32;
        k += 1;
    }
    o
}

/// √(−2 ln U1) of [`gaussian_pair_f32`]: ln x = e ln 2 + 2 atanh((m − 1)/(m + 1)) with
/// x = m 2^e, m in [√½, √2).
#[inline(always)]
fn radius_f32(a: u32) -> f32 {
    let x = ((a >> 1) as i32 as f32).mul_add(TWO_M31_F32, TWO_M32_F32);
    let bits = x.to_bits();
    let m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > std::f32::consts::SQRT_2;
    let m = if big { 0.5 * m } else { m };
    let e = (((bits >> 23) & 0xff) + big as u32) as i32 - 127;
    let s = (m - 1.0) / (m + 1.0);
    let s2 = s * s;
    let mut p = LN_COEF_F32[4];
    for k in (0..4).rev() {
        p = p.mul_add(s2, LN_COEF_F32[k]);
    }
    let ln = (e as f32).mul_add(std::f32::consts::LN_2, (2.0 * s) * p);
    (-2.0 * ln).sqrt()
}

/// (sin 2πU2, cos 2πU2) of [`gaussian_pair_f32`] from the integer k = ⌊b/2^8⌋: quadrant
/// q = round(4U2) = (k + 2^21) >> 22, φ = (4U2 − q)·π/2 = d·π/2·2^-24 with the integer
/// d = 4k + 2 − q·2^24 (|d| ≤ 2^23 + 2, exact in f32).
#[inline(always)]
fn sin_cos_f32(b: u32) -> (f32, f32) {
    let k = b >> 8;
    let q = (k + (1 << 21)) >> 22;
    let d = (4 * k + 2) as i32 - (q << 24) as i32;
    let phi = d as f32 * PHI_F32;
    let p2 = phi * phi;
    let mut sp = SIN_COEF_F32[5];
    for k in (0..5).rev() {
        sp = sp.mul_add(p2, SIN_COEF_F32[k]);
    }
    let mut cp = COS_COEF_F32[6];
    for k in (0..6).rev() {
        cp = cp.mul_add(p2, COS_COEF_F32[k]);
    }
    let (s, c) = ((phi * sp).to_bits(), cp.to_bits());
    // Quadrants 0..3 give (s, c), (c, −s), (−s, −c), (−c, s): swap when odd, flip the sign
    // bit of sin when q & 2, of cos when q is 1 or 2.
    let odd = 0u32.wrapping_sub(q & 1);
    let sin_v = (c & odd) | (s & !odd);
    let cos_v = (s & odd) | (c & !odd);
    (
        f32::from_bits(sin_v ^ ((q & 2) << 30)),
        f32::from_bits(cos_v ^ (((q ^ (q >> 1)) & 1) << 31)),
    )
}

/// Distribution of the unit-variance noise.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseKind {
    /// Standard normal (the seed's choice, exact detailed balance).
    Gaussian,
    /// Uniform with unit variance, √12 (U − ½): cheaper, same second moments (ESPResSo, lbmpy).
    Uniform,
}

impl crate::schema::Choice for NoiseKind {
    const NAMES: &'static [(&'static str, Self)] = &[
        ("gaussian", NoiseKind::Gaussian),
        ("uniform", NoiseKind::Uniform),
    ];
}

impl NoiseKind {
    /// Parse the user-facing name (`gaussian` or `uniform`); errors name `key`.
    pub fn parse(name: &str, key: &str) -> crate::Result<Self> {
        crate::schema::Choice::parse_named(key, name)
    }

    /// The user-facing name.
    pub fn name(self) -> &'static str {
        crate::schema::Choice::named(self)
    }
}

/// Sixteen unit-variance numbers for one index: four Philox blocks (sub-blocks 0..3); the
/// fluid's noise. Gaussian pairs come from [`gaussian_pair_f32`].
#[inline(always)]
pub fn sixteen(kind: NoiseKind, seed: u64, stream: Stream, step: u64, index: u64) -> [f64; 16] {
    let mut w = [0u32; 16];
    for s in 0..4 {
        let b = block(seed, stream, step, index, s as u32);
        w[4 * s..4 * s + 4].copy_from_slice(&b);
    }
    let mut out = [0.0; 16];
    match kind {
        NoiseKind::Uniform => {
            for (o, &u) in out.iter_mut().zip(w.iter()) {
                *o = uniform_unit(u);
            }
        }
        NoiseKind::Gaussian => {
            for p in 0..8 {
                let (g0, g1) = gaussian_pair_f32(w[2 * p], w[2 * p + 1]);
                out[2 * p] = g0 as f64;
                out[2 * p + 1] = g1 as f64;
            }
        }
    }
    out
}

/// Three unit-variance numbers for one index from one Philox block (the particle noise:
/// one number per Cartesian component).
#[inline]
pub fn three(kind: NoiseKind, seed: u64, stream: Stream, step: u64, index: u64) -> [f64; 3] {
    let w = block(seed, stream, step, index, 0);
    match kind {
        NoiseKind::Uniform => [uniform_unit(w[0]), uniform_unit(w[1]), uniform_unit(w[2])],
        NoiseKind::Gaussian => {
            let (a, b) = gaussian_pair(w[0], w[1]);
            let (c, _) = gaussian_pair(w[2], w[3]);
            [a, b, c]
        }
    }
}

/// [`three`] for `L` arbitrary indices at once: `out[k][l]` is number k of `index[l]`, bitwise
/// (the lane maps of `sixteen_x8_lanes`; LLVM vectorises the lanes with the width of the
/// enclosing kernel variant). Each index must be below 2^40.
#[inline(always)]
pub fn three_lanes<const L: usize>(
    kind: NoiseKind,
    (seed, stream, step): (u64, Stream, u64),
    index: &[u64; L],
) -> [[f64; L]; 3] {
    let key = [seed as u32, (seed >> 32) as u32];
    let ctr = [
        [step & 0xFFFF_FFFF; L],
        [step >> 32; L],
        index.map(|i| i & 0xFFFF_FFFF),
        index.map(|i| (i >> 32) | ((stream as u64) << 16)),
    ];
    let w = philox4x32_10_lanes(ctr, key);
    match kind {
        NoiseKind::Uniform => [
            uniform_lanes(&w[0]),
            uniform_lanes(&w[1]),
            uniform_lanes(&w[2]),
        ],
        NoiseKind::Gaussian => {
            // gaussian_pair(w0, w1) = (r0 cos1, r0 sin1); of gaussian_pair(w2, w3) the first.
            let (r0, r2) = (radius_lanes(&w[0]), radius_lanes(&w[2]));
            let (s1, c1) = sin_cos_lanes(&w[1]);
            let (_, c3) = sin_cos_lanes(&w[3]);
            let mut out = [[0.0; L]; 3];
            for l in 0..L {
                out[0][l] = r0[l] * c1[l];
                out[1][l] = r0[l] * s1[l];
                out[2][l] = r2[l] * c3[l];
            }
            out
        }
    }
}

/// [`philox4x32_10`] on `L` counters at once (same key). The 32-bit words live in 64-bit
/// lanes, so that each 32×32→64 multiply is one `vpmuludq` and the hi/lo halves are a shift
/// and a mask: no packing between rounds. Returns the words (< 2³²) as u64.
#[inline(always)]
pub fn philox4x32_10_lanes<const L: usize>(ctr: [[u64; L]; 4], key: [u32; 2]) -> [[u64; L]; 4] {
    const LO: u64 = 0xFFFF_FFFF;
    /// One round with round key (k0, k1).
    #[inline(always)]
    fn round<const L: usize>(c: [[u64; L]; 4], k0: u64, k1: u64) -> [[u64; L]; 4] {
        let mut n = [[0u64; L]; 4];
        for l in 0..L {
            let p0 = M0 as u64 * (c[0][l] & LO);
            let p1 = M1 as u64 * (c[2][l] & LO);
            n[0][l] = (p1 >> 32) ^ c[1][l] ^ k0;
            n[1][l] = p1 & LO;
            n[2][l] = (p0 >> 32) ^ c[3][l] ^ k1;
            n[3][l] = p0 & LO;
        }
        n
    }
    // Round r's key is key + r·W (mod 2³²), as the scalar's running sum.
    let k = |r: u32| {
        (
            key[0].wrapping_add(W0.wrapping_mul(r)) as u64,
            key[1].wrapping_add(W1.wrapping_mul(r)) as u64,
        )
    };
    // The rounds unrolled: in a loop, LLVM drops the masks of the multiply operands as
    // redundant (it sees through the loop at the IR level) and then cannot prove them 32-bit
    // in the backend, which emits three `vpmuludq` per 64-bit multiply instead of one.
    let mut c = ctr;
    macro_rules! rounds {
        ($($r:literal)*) => {$(
            let (k0, k1) = k($r);
            c = round(c, k0, k1);
        )*};
    }
    rounds!(0 1 2 3 4 5 6 7 8 9);
    c
}

/// [`philox4x32_10_lanes`] for eight counters (portable; LLVM vectorises the lanes with the
/// width of the enclosing kernel variant).
#[inline(always)]
pub fn philox4x32_10_x8(ctr: [[u64; 8]; 4], key: [u32; 2]) -> [[u64; 8]; 4] {
    philox4x32_10_lanes(ctr, key)
}

/// [`philox4x32_10_x8`] of four counter sets at once with AVX-512 integer intrinsics (bitwise
/// the same words), round by round: four independent dependency chains (multiply, shift, XOR
/// per round) keep the vector units busy where one chain waits on the multiply's latency
/// (noise of one node 16.4 → 9.2 ns uniform, 27.3 → 16.5 Gaussian). High halves of the
/// 64-bit lanes are left dirty between rounds (`vpmuludq` reads only the low halves) and
/// masked at the end.
///
/// # Safety
/// The CPU must support AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn philox4x32_10_x8x4_avx512(ctr: [[[u64; 8]; 4]; 4], key: [u32; 2]) -> [[[u64; 8]; 4]; 4] {
    use std::arch::x86_64::*;
    const B: usize = 4;
    // SAFETY: loads and stores use arrays of exactly 8 u64.
    unsafe {
        let ld = |a: &[u64; 8]| _mm512_loadu_si512(a.as_ptr() as *const __m512i);
        let mut c: [[__m512i; 4]; B] = std::array::from_fn(|b| ctr[b].each_ref().map(ld));
        let m0 = _mm512_set1_epi64(M0 as i64);
        let m1 = _mm512_set1_epi64(M1 as i64);
        let (mut k0, mut k1) = (key[0], key[1]);
        for r in 0..10 {
            if r > 0 {
                k0 = k0.wrapping_add(W0);
                k1 = k1.wrapping_add(W1);
            }
            let kk0 = _mm512_set1_epi64(k0 as i64);
            let kk1 = _mm512_set1_epi64(k1 as i64);
            for cb in c.iter_mut() {
                let p0 = _mm512_mul_epu32(m0, cb[0]);
                let p1 = _mm512_mul_epu32(m1, cb[2]);
                // 0x96 = three-way XOR.
                cb[0] = _mm512_ternarylogic_epi64::<0x96>(_mm512_srli_epi64::<32>(p1), cb[1], kk0);
                cb[2] = _mm512_ternarylogic_epi64::<0x96>(_mm512_srli_epi64::<32>(p0), cb[3], kk1);
                cb[1] = p1;
                cb[3] = p0;
            }
        }
        let mask = _mm512_set1_epi64(0xFFFF_FFFF);
        let mut out = [[[0u64; 8]; 4]; B];
        for (ob, cb) in out.iter_mut().zip(c) {
            for (o, v) in ob.iter_mut().zip(cb) {
                _mm512_storeu_si512(o.as_mut_ptr() as *mut __m512i, _mm512_and_si512(v, mask));
            }
        }
        out
    }
}

/// The first `count` (≤ 16) numbers of [`sixteen`] for (seed, stream, step) and the eight
/// consecutive indices `index0 .. index0 + 8`, written to `out[k * stride + l]`. Bitwise equal to calling
/// [`sixteen`] per index.
#[inline(always)]
pub fn sixteen_x8(
    kind: NoiseKind,
    key: (u64, Stream, u64),
    index0: u64,
    count: usize,
    out: &mut [f64],
    stride: usize,
) {
    // SAFETY: the portable instantiation uses no optional instructions.
    unsafe { sixteen_x8_on::<false>(kind, key, index0, count, out, stride) }
}

/// [`sixteen_x8`], with AVX-512 intrinsics for Philox and Box–Muller if `AVX512` (bitwise the
/// same numbers). Inline it into a `#[target_feature]` kernel so the intrinsics inline too.
///
/// # Safety
/// With `AVX512`, the CPU must support AVX-512F and AVX-512DQ.
#[inline(always)]
pub(crate) unsafe fn sixteen_x8_on<const AVX512: bool>(
    kind: NoiseKind,
    key: (u64, Stream, u64),
    index0: u64,
    count: usize,
    out: &mut [f64],
    stride: usize,
) {
    #[cfg(target_arch = "x86_64")]
    if AVX512 {
        // SAFETY: forwarded from the caller.
        unsafe { sixteen_x8_avx512(kind, key, index0, count, out, stride) };
        return;
    }
    sixteen_x8_lanes(kind, key, index0, count, out, stride);
}

/// [`sixteen_x8`] in plain lane loops that LLVM vectorises with the width of the enclosing
/// kernel variant (SSE2, AVX2). Philox runs one sub-block (eight lanes) at a time in
/// registers; the uniform map follows each block, while Box–Muller waits for all four and
/// then runs as one loop over the 8 pairs × 8 lanes (its long dependency chains, ln and
/// sin/cos polynomials, then overlap across loop iterations).
#[inline(always)]
fn sixteen_x8_lanes(
    kind: NoiseKind,
    (seed, stream, step): (u64, Stream, u64),
    index0: u64,
    count: usize,
    out: &mut [f64],
    stride: usize,
) {
    const L: usize = 8;
    // Pair p = (numbers 2p, 2p + 1) of every index in lanes p·8 .. p·8 + 8.
    const P: usize = 8 * L;
    let key = [seed as u32, (seed >> 32) as u32];
    let idx: [u64; L] = std::array::from_fn(|l| index0 + l as u64);
    let (mut a, mut b) = ([0u64; P], [0u64; P]);
    for sub in 0..4 {
        let ctr = [
            [step & 0xFFFF_FFFF; L],
            [step >> 32; L],
            idx.map(|i| i & 0xFFFF_FFFF),
            idx.map(|i| (i >> 32) | ((sub as u64) << 8) | ((stream as u64) << 16)),
        ];
        // Word j of sub-block s is number 4s + j.
        let w = philox4x32_10_lanes(ctr, key);
        match kind {
            NoiseKind::Uniform => {
                for (j, word) in w.iter().enumerate() {
                    let k = 4 * sub + j;
                    if k < count {
                        out[k * stride..k * stride + L].copy_from_slice(&uniform_lanes(word));
                    }
                }
            }
            NoiseKind::Gaussian => {
                for h in 0..2 {
                    let p = 2 * sub + h;
                    a[p * L..(p + 1) * L].copy_from_slice(&w[2 * h]);
                    b[p * L..(p + 1) * L].copy_from_slice(&w[2 * h + 1]);
                }
            }
        }
    }
    if kind == NoiseKind::Gaussian {
        let (g0, g1) = gaussian_f32_lanes(&a, &b);
        for p in 0..8 {
            // gaussian_pair_f32 returns (r cos, r sin).
            for (k, g) in [(2 * p, &g0), (2 * p + 1, &g1)] {
                if k < count {
                    let o = &mut out[k * stride..k * stride + L];
                    for l in 0..L {
                        o[l] = g[p * L + l] as f64;
                    }
                }
            }
        }
    }
}

/// [`sixteen_x8_on`] with AVX-512 intrinsics for Philox and Box–Muller, one sub-block at a time.
///
/// # Safety
/// The CPU must support AVX-512F and AVX-512DQ.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn sixteen_x8_avx512(
    kind: NoiseKind,
    (seed, stream, step): (u64, Stream, u64),
    index0: u64,
    count: usize,
    out: &mut [f64],
    stride: usize,
) {
    const L: usize = 8;
    let key = [seed as u32, (seed >> 32) as u32];
    let idx: [u64; L] = std::array::from_fn(|l| index0 + l as u64);
    let ctr: [[[u64; L]; 4]; 4] = std::array::from_fn(|sub| {
        [
            [step & 0xFFFF_FFFF; L],
            [step >> 32; L],
            idx.map(|i| i & 0xFFFF_FFFF),
            idx.map(|i| (i >> 32) | ((sub as u64) << 8) | ((stream as u64) << 16)),
        ]
    });
    // SAFETY: the caller guarantees AVX-512F.
    let words = unsafe { philox4x32_10_x8x4_avx512(ctr, key) };
    for (sub, w) in words.into_iter().enumerate() {
        let base = 4 * sub;
        match kind {
            NoiseKind::Uniform => {
                for (j, word) in w.iter().enumerate() {
                    let k = base + j;
                    if k < count {
                        let o = &mut out[k * stride..k * stride + L];
                        for l in 0..L {
                            o[l] = uniform_unit(word[l] as u32);
                        }
                    }
                }
            }
            NoiseKind::Gaussian => {
                // Both pairs of the sub-block in one 16-lane f32 Box–Muller: lanes 0..8 pair
                // (w0, w1), lanes 8..16 pair (w2, w3).
                // SAFETY: the caller guarantees AVX-512F/DQ.
                let g = unsafe { gaussian_x16_f32_avx512(&w) };
                for (j, g) in g.iter().enumerate() {
                    let k = base + j;
                    if k < count {
                        out[k * stride..k * stride + L].copy_from_slice(g);
                    }
                }
            }
        }
    }
}

/// Bits of 1.0 and 2^52 (the exponents of the magic-number conversions below).
const ONE_BITS: u64 = 0x3ff0_0000_0000_0000;
const TWO52_BITS: u64 = 0x4330_0000_0000_0000;
/// 2^52 as f64.
const TWO52: f64 = 4_503_599_627_370_496.0;
/// 1 − 2^-33 and 1.5 − 2^-33 (exact: 34 significant bits at most).
const OPEN_SUB: f64 = 1.0 - TWO_M32 * 0.5;
const HALF_OPEN_SUB: f64 = 1.5 - TWO_M32 * 0.5;

/// 1 + u·2^-32 − `sub` for a word u < 2³² in a u64 lane, without an integer→float conversion
/// (AVX2 has none for 64-bit lanes): 1 + u·2^-32 is exact as bits (0x3ff… | u << 20), and the
/// difference is representable, hence exact, for both offsets used. So `sub` = [`OPEN_SUB`]
/// gives (u + ½)·2^-32 = [`open01`](u) and `sub` = [`HALF_OPEN_SUB`] gives [`open01`](u) − ½
/// (exact in the scalar map too: an integer times 2^-33 below ½ in magnitude), bit for bit.
#[inline(always)]
fn open01_minus(w: u64, sub: f64) -> f64 {
    f64::from_bits(ONE_BITS | (w << 20)) - sub
}

/// [`uniform_unit`] on words < 2³² in u64 lanes, bitwise equal lane by lane.
#[inline(always)]
fn uniform_lanes<const N: usize>(w: &[u64; N]) -> [f64; N] {
    const SQRT12: f64 = 3.464_101_615_137_754_6;
    let mut o = [0.0; N];
    for l in 0..N {
        o[l] = SQRT12 * open01_minus(w[l], HALF_OPEN_SUB);
    }
    o
}

/// [`gaussian_pair`] on pairs of words (< 2³² in u64 lanes), bitwise equal lane by lane
/// (the tests' view of the maps that [`sixteen_x8_lanes`] runs).
#[cfg(test)]
#[inline(always)]
fn gaussian_lanes<const N: usize>(a: &[u64; N], b: &[u64; N]) -> ([f64; N], [f64; N]) {
    let r = radius_lanes(a);
    let (sin_v, cos_v) = sin_cos_lanes(b);
    let (mut g0, mut g1) = ([0.0; N], [0.0; N]);
    for l in 0..N {
        g0[l] = r[l] * cos_v[l];
        g1[l] = r[l] * sin_v[l];
    }
    (g0, g1)
}

/// The Box–Muller radius √(−2 [`ln_unit`]([`open01`](a))) on words < 2³² in u64 lanes: the
/// IEEE operations of the scalar functions in the same order (fused where they fuse), the
/// integer→float conversion of the exponent by a magic number (2^52 + n as bits, minus 2^52)
/// and the mantissa branch as a select. Bitwise equal lane by lane.
#[inline(always)]
fn radius_lanes<const N: usize>(a: &[u64; N]) -> [f64; N] {
    const MANT: u64 = 0x000f_ffff_ffff_ffff;
    let mut r = [0.0; N];
    for l in 0..N {
        let bits = open01_minus(a[l], OPEN_SUB).to_bits();
        let m = f64::from_bits((bits & MANT) | ONE_BITS);
        let big = m > std::f64::consts::SQRT_2;
        let m = if big { 0.5 * m } else { m };
        // e as f64 = (2^52 + E + big) − (2^52 + 1023), exact (E < 2^11).
        let e =
            f64::from_bits(TWO52_BITS | (((bits >> 52) & 0x7ff) + big as u64)) - (TWO52 + 1023.0);
        let s = (m - 1.0) / (m + 1.0);
        let s2 = s * s;
        let mut p = LN_COEF[10];
        for k in (0..10).rev() {
            p = p.mul_add(s2, LN_COEF[k]);
        }
        let ln = 2.0 * s * p + e * std::f64::consts::LN_2;
        r[l] = (-2.0 * ln).sqrt();
    }
    r
}

/// [`sin_cos_turn`]([`open01`](b)) on words < 2³² in u64 lanes, bitwise equal lane by lane.
/// t + ½ = (b + ½ + 2^29)·2^-30 exactly, so the scalar floor(t + ½) is the integer
/// (b + 2^29) >> 30 (0..=4), converted exactly by a magic number; the quadrant match becomes
/// a swap and sign flips.
#[inline(always)]
fn sin_cos_lanes<const N: usize>(b: &[u64; N]) -> ([f64; N], [f64; N]) {
    let (mut sin_o, mut cos_o) = ([0.0; N], [0.0; N]);
    for l in 0..N {
        let t = 4.0 * open01_minus(b[l], OPEN_SUB);
        let qi = (b[l] + (1 << 29)) >> 30;
        let q = f64::from_bits(TWO52_BITS | qi) - TWO52;
        let phi = (t - q) * std::f64::consts::FRAC_PI_2;
        let p2 = phi * phi;
        let (mut sp, mut cp) = (SIN_COEF[8], COS_COEF[8]);
        for k in (0..8).rev() {
            sp = sp.mul_add(p2, SIN_COEF[k]);
            cp = cp.mul_add(p2, COS_COEF[k]);
        }
        let (s, c) = ((phi * sp).to_bits(), cp.to_bits());
        // Quadrants 0..3 give (s, c), (c, −s), (−s, −c), (−c, s): swap when odd, negate
        // (flip the sign bit, as unary minus does) sin when q & 2, cos when q is 1 or 2.
        let odd = 0u64.wrapping_sub(qi & 1);
        let sin_v = (c & odd) | (s & !odd);
        let cos_v = (s & odd) | (c & !odd);
        sin_o[l] = f64::from_bits(sin_v ^ ((qi & 2) << 62));
        cos_o[l] = f64::from_bits(cos_v ^ (((qi ^ (qi >> 1)) & 1) << 63));
    }
    (sin_o, cos_o)
}

/// [`gaussian_pair_f32`] on pairs of words (< 2³² in u64 lanes), bitwise equal lane by lane:
/// the same integer steps and IEEE operations, the mantissa branch as a select.
#[inline(always)]
fn gaussian_f32_lanes<const N: usize>(a: &[u64; N], b: &[u64; N]) -> ([f32; N], [f32; N]) {
    let (mut g0, mut g1) = ([0.0f32; N], [0.0f32; N]);
    for l in 0..N {
        let (z0, z1) = gaussian_pair_f32(a[l] as u32, b[l] as u32);
        g0[l] = z0;
        g1[l] = z1;
    }
    (g0, g1)
}

/// [`gaussian_pair_f32`] for both pairs of one Philox sub-block of eight indices
/// (`w[word][lane]`), as 16 f32 lanes with AVX-512 intrinsics performing the same integer
/// steps and IEEE operations in the same order (bitwise equal). Returns, widened to f64,
/// the numbers 0..4 of the sub-block for the eight lanes: r₀cos₁, r₀sin₁, r₂cos₃, r₂sin₃.
///
/// # Safety
/// The CPU must support AVX-512F and AVX-512DQ.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq")]
#[inline]
unsafe fn gaussian_x16_f32_avx512(w: &[[u64; 8]; 4]) -> [[f64; 8]; 4] {
    // SAFETY: loads and stores use arrays of exactly 8 lanes.
    unsafe {
        use std::arch::x86_64::*;
        let set = _mm512_set1_ps;
        let int = _mm512_set1_epi32;
        let ld =
            |v: &[u64; 8]| _mm512_cvtepi64_epi32(_mm512_loadu_si512(v.as_ptr() as *const __m512i));
        // Words as 16 u32 lanes: lanes 0..8 the first pair's, 8..16 the second's.
        let join =
            |lo: __m256i, hi: __m256i| _mm512_inserti64x4::<1>(_mm512_castsi256_si512(lo), hi);
        let a = join(ld(&w[0]), ld(&w[2]));
        let b = join(ld(&w[1]), ld(&w[3]));
        // radius_f32
        let x = _mm512_fmadd_ps(
            _mm512_cvtepi32_ps(_mm512_srli_epi32::<1>(a)),
            set(TWO_M31_F32),
            set(TWO_M32_F32),
        );
        let bits = _mm512_castps_si512(x);
        let m = _mm512_castsi512_ps(_mm512_or_si512(
            _mm512_and_si512(bits, int(0x007f_ffff)),
            int(0x3f80_0000),
        ));
        let big = _mm512_cmp_ps_mask::<_CMP_GT_OQ>(m, set(std::f32::consts::SQRT_2));
        let m = _mm512_mask_mul_ps(m, big, set(0.5), m);
        let eb = _mm512_and_si512(_mm512_srli_epi32::<23>(bits), int(0xff));
        let eb = _mm512_mask_add_epi32(eb, big, eb, int(1));
        let e = _mm512_cvtepi32_ps(_mm512_sub_epi32(eb, int(127)));
        let s = _mm512_div_ps(_mm512_sub_ps(m, set(1.0)), _mm512_add_ps(m, set(1.0)));
        let s2 = _mm512_mul_ps(s, s);
        let mut p = set(LN_COEF_F32[4]);
        for k in (0..4).rev() {
            p = _mm512_fmadd_ps(p, s2, set(LN_COEF_F32[k]));
        }
        let ln = _mm512_fmadd_ps(
            e,
            set(std::f32::consts::LN_2),
            _mm512_mul_ps(_mm512_mul_ps(set(2.0), s), p),
        );
        let r = _mm512_sqrt_ps(_mm512_mul_ps(set(-2.0), ln));
        // sin_cos_f32
        let k = _mm512_srli_epi32::<8>(b);
        let q = _mm512_srli_epi32::<22>(_mm512_add_epi32(k, int(1 << 21)));
        let d = _mm512_sub_epi32(
            _mm512_add_epi32(_mm512_slli_epi32::<2>(k), int(2)),
            _mm512_slli_epi32::<24>(q),
        );
        let phi = _mm512_mul_ps(_mm512_cvtepi32_ps(d), set(PHI_F32));
        let p2 = _mm512_mul_ps(phi, phi);
        let mut sp = set(SIN_COEF_F32[5]);
        for k in (0..5).rev() {
            sp = _mm512_fmadd_ps(sp, p2, set(SIN_COEF_F32[k]));
        }
        let mut cp = set(COS_COEF_F32[6]);
        for k in (0..6).rev() {
            cp = _mm512_fmadd_ps(cp, p2, set(COS_COEF_F32[k]));
        }
        let (sn, cs) = (_mm512_mul_ps(phi, sp), cp);
        let odd = _mm512_test_epi32_mask(q, int(1));
        let sin_v = _mm512_mask_blend_ps(odd, sn, cs);
        let cos_v = _mm512_mask_blend_ps(odd, cs, sn);
        let sign = set(-0.0);
        let flip_sin = _mm512_test_epi32_mask(q, int(2));
        let flip_cos =
            _mm512_test_epi32_mask(_mm512_xor_si512(q, _mm512_srli_epi32::<1>(q)), int(1));
        let sin_v = _mm512_mask_xor_ps(sin_v, flip_sin, sin_v, sign);
        let cos_v = _mm512_mask_xor_ps(cos_v, flip_cos, cos_v, sign);
        let (g0, g1) = (_mm512_mul_ps(r, cos_v), _mm512_mul_ps(r, sin_v));
        let mut out = [[0.0; 8]; 4];
        let wide = [
            _mm512_cvtps_pd(_mm512_castps512_ps256(g0)),
            _mm512_cvtps_pd(_mm512_castps512_ps256(g1)),
            _mm512_cvtps_pd(_mm512_extractf32x8_ps::<1>(g0)),
            _mm512_cvtps_pd(_mm512_extractf32x8_ps::<1>(g1)),
        ];
        for (o, v) in out.iter_mut().zip(wide) {
            _mm512_storeu_pd(o.as_mut_ptr(), v);
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    // Known-answer vectors from Random123 `tests/kat_vectors` (philox4x32 10 ...).
    #[test]
    fn random123_known_answers() {
        assert_eq!(
            philox4x32_10([0, 0, 0, 0], [0, 0]),
            [0x6627e8d5, 0xe169c58d, 0xbc57ac4c, 0x9b00dbd8]
        );
        assert_eq!(
            philox4x32_10([u32::MAX; 4], [u32::MAX; 2]),
            [0x408f276d, 0x41c83b0e, 0xa20bc7c6, 0x6d5451fd]
        );
        assert_eq!(
            philox4x32_10(
                [0x243f6a88, 0x85a308d3, 0x13198a2e, 0x03707344],
                [0xa4093822, 0x299f31d0]
            ),
            [0xd16cfe09, 0x94fdcceb, 0x5001e420, 0x24126ea1]
        );
    }

    #[test]
    fn uniform_map_is_antisymmetric() {
        for u in [0u32, 1, 12345, 1 << 31, u32::MAX - 7, u32::MAX] {
            assert_eq!(uniform_unit(u), -uniform_unit(u32::MAX - u));
        }
        assert!(open01(0) > 0.0 && open01(u32::MAX) < 1.0);
    }

    /// Sample moments of N draws: mean has standard error 1/√N, the variance √(2/N) (Gaussian)
    /// or √(0.8/N) (uniform: fourth moment 9/5), the fourth moment √(96/N) (Gaussian: E z⁸ = 105,
    /// Var z⁴ = 105 − 9). Tolerances are 5 standard errors.
    #[test]
    fn moments_of_both_distributions() {
        let n_idx = 50_000u64;
        for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
            let (mut s1, mut s2, mut s4) = (0.0, 0.0, 0.0);
            let mut n = 0.0;
            for i in 0..n_idx {
                for z in sixteen(kind, 7, Stream::Fluid, 3, i) {
                    s1 += z;
                    s2 += z * z;
                    s4 += z * z * z * z;
                    n += 1.0;
                }
            }
            let (m1, m2, m4) = (s1 / n, s2 / n, s4 / n);
            let se = 1.0 / n.sqrt();
            assert!(m1.abs() < 5.0 * se, "{kind:?} mean {m1}");
            let (var_se, k4, k4_se) = match kind {
                NoiseKind::Gaussian => (2f64.sqrt() * se, 3.0, 96f64.sqrt() * se),
                // uniform on (−√3, √3): E z⁴ = 9/5, E z⁸ = 81/9 → Var z⁴ = 9 − 3.24
                NoiseKind::Uniform => (0.8f64.sqrt() * se, 1.8, 5.76f64.sqrt() * se),
            };
            assert!((m2 - 1.0).abs() < 5.0 * var_se, "{kind:?} variance {m2}");
            assert!((m4 - k4).abs() < 5.0 * k4_se, "{kind:?} fourth moment {m4}");
        }
    }

    /// Correlation between neighbouring counters, keys and streams: each estimate of
    /// ⟨z_a z_b⟩ from N pairs has standard error 1/√N; tolerance 5/√N.
    #[test]
    fn neighbouring_counters_and_keys_are_uncorrelated() {
        let n = 200_000u64;
        type Pair = fn(u64) -> (f64, f64);
        let pairs: [(&str, Pair); 4] = [
            ("index", |i| {
                (
                    first(1, Stream::Fluid, 0, i),
                    first(1, Stream::Fluid, 0, i + 1),
                )
            }),
            ("step", |i| {
                (
                    first(1, Stream::Fluid, i, 5),
                    first(1, Stream::Fluid, i + 1, 5),
                )
            }),
            ("seed", |i| {
                (
                    first(i, Stream::Fluid, 2, 9),
                    first(i + 1, Stream::Fluid, 2, 9),
                )
            }),
            ("stream", |i| {
                (
                    first(3, Stream::Fluid, 2, i),
                    first(3, Stream::Particle, 2, i),
                )
            }),
        ];
        for (what, f) in pairs {
            let mut s = 0.0;
            for i in 0..n {
                let (a, b) = f(i);
                s += a * b;
            }
            let c = s / n as f64;
            assert!(c.abs() < 5.0 / (n as f64).sqrt(), "{what}: correlation {c}");
        }
    }

    #[test]
    fn polynomial_ln_and_sin_cos_match_libm() {
        for i in 0..100_000u32 {
            let w = i.wrapping_mul(0x9E37_79B9) ^ (i >> 3);
            let x = open01(w);
            let l = ln_unit(x);
            assert!(
                (l - x.ln()).abs() <= 4e-16 * x.ln().abs().max(1.0),
                "ln {x}"
            );
            let (s, c) = sin_cos_turn(x);
            let (s0, c0) = (std::f64::consts::TAU * x).sin_cos();
            assert!(
                (s - s0).abs() < 1e-15 && (c - c0).abs() < 1e-15,
                "sincos {x}"
            );
        }
        assert_eq!(sin_cos_turn(0.0), (0.0, 1.0));
        assert!((ln_unit(open01(0)) - open01(0).ln()).abs() < 1e-14);
    }

    #[test]
    fn x8_matches_scalar_philox() {
        let ctr: [[u64; 8]; 4] = std::array::from_fn(|w| {
            std::array::from_fn(|l| (0x9E37_79B9u64 * (4 * l + w + 1) as u64) & 0xFFFF_FFFF)
        });
        let key = [0xa409_3822, 0x299f_31d0];
        let out = philox4x32_10_x8(ctr, key);
        for l in 0..8 {
            let want = philox4x32_10(std::array::from_fn(|w| ctr[w][l] as u32), key);
            for w in 0..4 {
                assert_eq!(out[w][l], want[w] as u64, "lane {l} word {w}");
            }
        }
    }

    #[test]
    fn lanes_match_scalar() {
        for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
            let mut out = vec![0.0; 15 * 8];
            sixteen_x8(
                kind,
                (99, Stream::Fluid, 12),
                (1u64 << 32) - 3,
                15,
                &mut out,
                8,
            );
            for l in 0..8 {
                let r = sixteen(kind, 99, Stream::Fluid, 12, (1u64 << 32) - 3 + l as u64);
                for k in 0..15 {
                    assert_eq!(out[k * 8 + l].to_bits(), r[k].to_bits(), "{kind:?} {k} {l}");
                }
            }
        }
    }

    /// [`three_lanes`] gives [`three`] bit for bit, for scattered indices up to the 2^40 limit,
    /// steps across 2^32, both kinds and streams, as compiled for every kernel variant.
    #[test]
    fn three_lanes_match_scalar() {
        #[inline(always)]
        fn lanes(kind: NoiseKind, key: (u64, Stream, u64), idx: &[u64; 8]) -> [[f64; 8]; 3] {
            three_lanes(kind, key, idx)
        }
        /// # Safety
        /// The CPU must support AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn lanes_avx2(
            kind: NoiseKind,
            key: (u64, Stream, u64),
            idx: &[u64; 8],
        ) -> [[f64; 8]; 3] {
            lanes(kind, key, idx)
        }
        let mut idx: Vec<u64> = vec![0, 1, (1 << 32) - 1, 1 << 32, (1 << 40) - 1, 123_456_789_012];
        idx.extend((0..4000u64).map(|i| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 13) % (1 << 40)));
        idx.extend(0..4000);
        let keys = [
            (0u64, Stream::Particle, 0u64),
            (99, Stream::Particle, 12),
            (u64::MAX, Stream::Particle, (1 << 32) + 5),
            (0x0123_4567_89ab_cdef, Stream::Fluid, u64::MAX),
        ];
        for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
            for &key in &keys {
                for c in idx.chunks(8) {
                    let ix: [u64; 8] = std::array::from_fn(|l| c[l % c.len()]);
                    let mut got = vec![lanes(kind, key, &ix)];
                    #[cfg(target_arch = "x86_64")]
                    if KernelVariant::Avx2.available() {
                        // SAFETY: checked just above.
                        got.push(unsafe { lanes_avx2(kind, key, &ix) });
                    }
                    for g in got {
                        for l in 0..8 {
                            let want = three(kind, key.0, key.1, key.2, ix[l]);
                            for k in 0..3 {
                                assert_eq!(
                                    g[k][l].to_bits(),
                                    want[k].to_bits(),
                                    "{kind:?} {key:?} index {} number {k}",
                                    ix[l]
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    /// The AVX-512 Philox and Box–Muller give the scalar numbers bit for bit (where the CPU
    /// has AVX-512; the portable path is checked above).
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn avx512_lanes_match_scalar() {
        if !crate::fluid::simd::KernelVariant::Avx512.available() {
            return;
        }
        for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
            for index0 in [0u64, 977, (1u64 << 32) - 3] {
                let mut out = vec![0.0; 16 * 8];
                // SAFETY: AVX-512F/DQ checked above.
                unsafe {
                    sixteen_x8_on::<true>(kind, (99, Stream::Fluid, 12), index0, 16, &mut out, 8)
                };
                for l in 0..8 {
                    let r = sixteen(kind, 99, Stream::Fluid, 12, index0 + l as u64);
                    for k in 0..16 {
                        assert_eq!(out[k * 8 + l].to_bits(), r[k].to_bits(), "{kind:?} {k} {l}");
                    }
                }
            }
        }
    }

    fn first(seed: u64, stream: Stream, step: u64, index: u64) -> f64 {
        uniform_unit(block(seed, stream, step, index, 0)[0])
    }

    /// χ² test of the 32-bit words over 64 equal bins: mean 63, sd √126 ≈ 11.2; we accept
    /// χ² < 63 + 5·11.2.
    #[test]
    fn words_are_uniform_chi_square() {
        let mut bins = [0u64; 64];
        let n_blocks = 100_000u64;
        for i in 0..n_blocks {
            for w in block(11, Stream::Fluid, 0, i, 0) {
                bins[(w >> 26) as usize] += 1;
            }
        }
        let expect = (4 * n_blocks) as f64 / 64.0;
        let chi2: f64 = bins
            .iter()
            .map(|&b| (b as f64 - expect).powi(2) / expect)
            .sum();
        assert!(chi2 < 63.0 + 5.0 * 126f64.sqrt(), "chi2 = {chi2}");
    }

    use crate::fluid::simd::KernelVariant;

    /// Lanes of the word-level maps: the width at which `sixteen_x8_lanes` runs Box–Muller.
    const W: usize = 64;
    /// Gaussian pair and uniform map of W word pairs, as compiled into a variant's kernel.
    type WordMaps = ([f64; W], [f64; W], [f64; W]);

    #[inline(always)]
    fn word_maps_lanes(a: &[u64; W], b: &[u64; W]) -> WordMaps {
        let (g0, g1) = gaussian_lanes(a, b);
        (g0, g1, uniform_lanes(a))
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn word_maps_avx2(a: &[u64; W], b: &[u64; W]) -> WordMaps {
        word_maps_lanes(a, b)
    }

    /// # Safety
    /// The CPU must support AVX-512F/DQ, AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
    unsafe fn word_maps_avx512(a: &[u64; W], b: &[u64; W]) -> WordMaps {
        word_maps_lanes(a, b)
    }

    fn word_maps(v: KernelVariant, a: &[u64; W], b: &[u64; W]) -> WordMaps {
        assert!(v.available());
        match v {
            KernelVariant::Portable => word_maps_lanes(a, b),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: checked above.
            KernelVariant::Avx2 => unsafe { word_maps_avx2(a, b) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: checked above.
            KernelVariant::Avx512 => unsafe { word_maps_avx512(a, b) },
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!(),
        }
    }

    /// # Safety
    /// The CPU must support AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2,fma")]
    unsafe fn x8_avx2(kind: NoiseKind, key: (u64, Stream, u64), i0: u64, out: &mut [f64]) {
        // SAFETY: no AVX-512.
        unsafe { sixteen_x8_on::<false>(kind, key, i0, 16, out, 8) }
    }

    /// # Safety
    /// The CPU must support AVX-512F/DQ, AVX2 and FMA.
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
    unsafe fn x8_avx512(kind: NoiseKind, key: (u64, Stream, u64), i0: u64, out: &mut [f64]) {
        // SAFETY: this function's features.
        unsafe { sixteen_x8_on::<true>(kind, key, i0, 16, out, 8) }
    }

    /// [`sixteen_x8_on`] as compiled into `variant`'s kernel: 16 numbers × 8 lanes.
    fn x8(v: KernelVariant, kind: NoiseKind, key: (u64, Stream, u64), i0: u64) -> [f64; 128] {
        assert!(v.available());
        let mut out = [0.0; 16 * 8];
        match v {
            KernelVariant::Portable => {
                // SAFETY: no optional instructions.
                unsafe { sixteen_x8_on::<false>(kind, key, i0, 16, &mut out, 8) }
            }
            #[cfg(target_arch = "x86_64")]
            // SAFETY: checked above.
            KernelVariant::Avx2 => unsafe { x8_avx2(kind, key, i0, &mut out) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: checked above.
            KernelVariant::Avx512 => unsafe { x8_avx512(kind, key, i0, &mut out) },
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!(),
        }
        out
    }

    fn variants() -> Vec<KernelVariant> {
        KernelVariant::ALL
            .into_iter()
            .filter(|v| v.available())
            .collect()
    }

    /// Words at the edges of the maps: 0, 1, 2³²−1; each power of two (the exponent of
    /// U1 = (a + ½)·2^-32 steps there) and ⌊√2·2^j⌋ (the mantissa branch of `ln_unit` flips
    /// there), and the quadrant edges of `sin_cos_turn` (4U2 + ½ crosses an integer between
    /// b = q·2^30 − 2^29 − 1 and q·2^30 − 2^29) and q·2^30 (φ near 0), each ±2.
    fn edge_words() -> Vec<u64> {
        let mut c: Vec<i64> = vec![0, 1, u32::MAX as i64];
        for j in 0..32 {
            c.push(1i64 << j);
            c.push((std::f64::consts::SQRT_2 * (1u64 << j) as f64) as i64);
        }
        for q in 0..=4i64 {
            c.push(q << 30);
            c.push((q << 30) - (1 << 29));
        }
        let mut w: Vec<u64> = c
            .iter()
            .flat_map(|&x| (x - 2..=x + 2).filter(|v| (0..=u32::MAX as i64).contains(v)))
            .map(|v| v as u64)
            .collect();
        w.sort_unstable();
        w.dedup();
        w
    }

    /// Every variant's lane Box–Muller maps (f64: the particles'; f32: the fluid's) and uniform
    /// map give the scalar numbers bit for bit at all pairs of edge words (both roles: radius
    /// word and angle word; for the f32 map U1's exponent steps at powers of two of a/2, its
    /// mantissa branch near √2 times them, and the quadrant edges of b are the f64 map's).
    #[test]
    fn lane_maps_match_scalar_at_edge_words() {
        let w = edge_words();
        let pairs: Vec<(u64, u64)> = w
            .iter()
            .flat_map(|&a| w.iter().map(move |&b| (a, b)))
            .collect();
        for v in variants() {
            for chunk in pairs.chunks(W) {
                let a: [u64; W] = std::array::from_fn(|l| chunk[l % chunk.len()].0);
                let b: [u64; W] = std::array::from_fn(|l| chunk[l % chunk.len()].1);
                let (g0, g1, uni) = word_maps(v, &a, &b);
                let (f0, f1) = f32_maps(v, &a, &b);
                for l in 0..W {
                    let (z0, z1) = gaussian_pair(a[l] as u32, b[l] as u32);
                    let (y0, y1) = gaussian_pair_f32(a[l] as u32, b[l] as u32);
                    let msg = || format!("{v:?} a={:#x} b={:#x}", a[l], b[l]);
                    assert_eq!(g0[l].to_bits(), z0.to_bits(), "{}", msg());
                    assert_eq!(g1[l].to_bits(), z1.to_bits(), "{}", msg());
                    assert_eq!(f0[l].to_bits(), (y0 as f64).to_bits(), "{}", msg());
                    assert_eq!(f1[l].to_bits(), (y1 as f64).to_bits(), "{}", msg());
                    assert_eq!(
                        uni[l].to_bits(),
                        uniform_unit(a[l] as u32).to_bits(),
                        "{}",
                        msg()
                    );
                }
            }
        }
    }

    /// The fluid's f32 Box–Muller of W word pairs as compiled into a variant's kernel, widened
    /// (AVX-512: the 16-lane intrinsics, fed 16 pairs at a time as two pairs of a sub-block).
    fn f32_maps(v: KernelVariant, a: &[u64; W], b: &[u64; W]) -> ([f64; W], [f64; W]) {
        #[inline(always)]
        fn lanes(a: &[u64; W], b: &[u64; W]) -> ([f64; W], [f64; W]) {
            let (g0, g1) = gaussian_f32_lanes(a, b);
            (g0.map(f64::from), g1.map(f64::from))
        }
        /// # Safety
        /// The CPU must support AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(a: &[u64; W], b: &[u64; W]) -> ([f64; W], [f64; W]) {
            lanes(a, b)
        }
        /// # Safety
        /// The CPU must support AVX-512F/DQ.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
        unsafe fn avx512(a: &[u64; W], b: &[u64; W]) -> ([f64; W], [f64; W]) {
            let (mut g0, mut g1) = ([0.0; W], [0.0; W]);
            for c in 0..W / 16 {
                let at = |v: &[u64; W], h: usize| -> [u64; 8] {
                    std::array::from_fn(|l| v[16 * c + 8 * h + l])
                };
                let w = [at(a, 0), at(b, 0), at(a, 1), at(b, 1)];
                // SAFETY: this function's features.
                let z = unsafe { gaussian_x16_f32_avx512(&w) };
                for h in 0..2 {
                    let r = 16 * c + 8 * h..16 * c + 8 * h + 8;
                    g0[r.clone()].copy_from_slice(&z[2 * h]);
                    g1[r].copy_from_slice(&z[2 * h + 1]);
                }
            }
            (g0, g1)
        }
        assert!(v.available());
        match v {
            KernelVariant::Portable => lanes(a, b),
            #[cfg(target_arch = "x86_64")]
            // SAFETY: checked above.
            KernelVariant::Avx2 => unsafe { avx2(a, b) },
            #[cfg(target_arch = "x86_64")]
            // SAFETY: checked above.
            KernelVariant::Avx512 => unsafe { avx512(a, b) },
            #[cfg(not(target_arch = "x86_64"))]
            _ => unreachable!(),
        }
    }

    /// The f32 Box–Muller against the exact map of the same U1, U2 (f64 libm): the radius
    /// within 4 f32 ulps (6 roundings of the logarithm and the square root, each ≤ ½ ulp, and
    /// the truncated series), sine and cosine within 3e-7 absolute (φ's rounding, 2 ulps of the
    /// Horner steps); exactly 0 and ±1 at the quadrant centres.
    #[test]
    fn f32_box_muller_is_accurate() {
        let ulp = f32::EPSILON as f64;
        for i in 0..200_000u32 {
            let w = i.wrapping_mul(0x9E37_79B9) ^ (i >> 3);
            for a in [w, w & 0xff, w >> 20] {
                // U1 as the map forms it: ⌊a/2⌋ rounded to f32, then one fused rounding.
                let k = (a >> 1) as f32 as f64;
                let u1 = (k * 2f64.powi(-31) + 2f64.powi(-32)) as f32 as f64;
                let exact = (-2.0 * u1.ln()).sqrt();
                let r = radius_f32(a) as f64;
                assert!(
                    (r - exact).abs() <= 4.0 * ulp * exact.max(1e-30),
                    "r a={a:#x}: {r} vs {exact}"
                );
            }
            let u2 = ((w >> 8) as f64 + 0.5) * 2f64.powi(-24);
            let (s0, c0) = (std::f64::consts::TAU * u2).sin_cos();
            let (s, c) = sin_cos_f32(w);
            assert!(
                (s as f64 - s0).abs() < 3e-7 && (c as f64 - c0).abs() < 3e-7,
                "sincos b={w:#x}: ({s}, {c}) vs ({s0}, {c0})"
            );
        }
        assert!(radius_f32(0).is_finite() && radius_f32(u32::MAX) >= 0.0);
    }

    /// Every variant's [`sixteen_x8_on`] gives [`sixteen`] bit for bit over many counters:
    /// indices across 2^32 and up to the 2^40 limit, steps across 2^32, several seeds, both
    /// streams.
    #[test]
    fn lanes_match_scalar_over_counters_every_variant() {
        let mut index0s: Vec<u64> = vec![0, 8, (1 << 32) - 3, (1 << 32) - 8, (1 << 40) - 8];
        index0s.extend(
            (0..300u64).map(|i| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 24) % ((1 << 40) - 8)),
        );
        let keys = [
            (0u64, Stream::Fluid, 0u64),
            (99, Stream::Fluid, 12),
            (u64::MAX, Stream::Particle, (1 << 32) + 5),
            (0x0123_4567_89ab_cdef, Stream::Fluid, u64::MAX),
        ];
        for v in variants() {
            for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
                for &key in &keys {
                    for &i0 in &index0s {
                        let out = x8(v, kind, key, i0);
                        for l in 0..8 {
                            let r = sixteen(kind, key.0, key.1, key.2, i0 + l as u64);
                            for k in 0..16 {
                                assert_eq!(
                                    out[k * 8 + l].to_bits(),
                                    r[k].to_bits(),
                                    "{v:?} {kind:?} {key:?} index {} number {k}",
                                    i0 + l as u64
                                );
                            }
                        }
                    }
                }
            }
        }
    }

    /// All 2³² words through the lane maps of the fastest variant available, against the
    /// scalar radius, sine/cosine and uniform map (`cargo test --release --lib -- --ignored
    /// exhaustive`; about 7 CPU minutes, the scalar side dominating).
    #[test]
    #[ignore]
    fn exhaustive_words_match_scalar() {
        use rayon::prelude::*;
        let v = *variants().last().unwrap();
        let bad: u64 = (0..(1u64 << 32) / W as u64)
            .into_par_iter()
            .map(|c| {
                let a: [u64; W] = std::array::from_fn(|l| c * W as u64 + l as u64);
                // Angle words a permutation of the radius words, so pairs mix.
                let b: [u64; W] = std::array::from_fn(|l| a[W - 1 - l]);
                let (g0, g1, uni) = word_maps(v, &a, &b);
                let (f0, f1) = f32_maps(v, &a, &b);
                let mut bad = 0;
                for l in 0..W {
                    let (z0, z1) = gaussian_pair(a[l] as u32, b[l] as u32);
                    let (y0, y1) = gaussian_pair_f32(a[l] as u32, b[l] as u32);
                    bad += (g0[l].to_bits() != z0.to_bits()) as u64
                        + (g1[l].to_bits() != z1.to_bits()) as u64
                        + (f0[l].to_bits() != (y0 as f64).to_bits()) as u64
                        + (f1[l].to_bits() != (y1 as f64).to_bits()) as u64
                        + (uni[l].to_bits() != uniform_unit(a[l] as u32).to_bits()) as u64;
                }
                bad
            })
            .sum();
        assert_eq!(bad, 0, "{v:?}: {bad} numbers differ");
    }

    /// Time of the noise of one 128-node row per variant and kind (best of many short trials,
    /// so that other load on the machine drops out): `cargo test --release -- --ignored
    /// --nocapture noise_row_timing`.
    #[test]
    #[ignore]
    fn noise_row_timing() {
        for v in variants() {
            for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
                let mut best = f64::INFINITY;
                let mut sink = 0.0;
                for trial in 0..200u64 {
                    let t = std::time::Instant::now();
                    for row in 0..16u64 {
                        let i0 = (trial * 16 + row) * 128;
                        for x in (0..128).step_by(8) {
                            sink += x8(v, kind, (5, Stream::Fluid, trial), i0 + x)[3];
                        }
                    }
                    best = best.min(t.elapsed().as_secs_f64() / (16.0 * 128.0));
                }
                println!("{v:?} {kind:?}: {:.2} ns/node ({sink:.1})", best * 1e9);
            }
        }
    }
}
