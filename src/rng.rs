//! Counter-based random numbers: Philox4x32-10 (Salmon et al., SC'11, "Parallel random numbers:
//! as easy as 1, 2, 3"), bit-exact with Random123 (known-answer tests below).
//!
//! A random block is a pure function of (key, counter): there is no state to store, to split
//! between threads or to write into checkpoints. fluctlb keys every draw by
//!
//! * key     = the user's 64-bit `seed` (a *key*, not a counter offset: physics.md §5 names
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
/// (physics.md §5: ESPResSo once drew from (0, 1] and created spurious flows).
#[inline(always)]
pub fn uniform_unit(u: u32) -> f64 {
    const SQRT12: f64 = 3.464_101_615_137_754_6;
    SQRT12 * (open01(u) - 0.5)
}

/// Two independent standard normals from two words (Box–Muller). U1 lies in (0, 1), so the
/// logarithm is finite; the largest |z| is √(−2 ln 2^-33) ≈ 6.75.
#[inline(always)]
pub fn gaussian_pair(a: u32, b: u32) -> (f64, f64) {
    let r = (-2.0 * open01(a).ln()).sqrt();
    let (s, c) = (std::f64::consts::TAU * open01(b)).sin_cos();
    (r * c, r * s)
}

/// Distribution of the unit-variance noise.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NoiseKind {
    /// Standard normal (the seed's choice, exact detailed balance).
    Gaussian,
    /// Uniform with unit variance, √12 (U − ½): cheaper, same second moments (ESPResSo, lbmpy).
    Uniform,
}

impl NoiseKind {
    /// Parse the user-facing name (`gaussian` or `uniform`).
    pub fn parse(name: &str, key: &str) -> crate::Result<Self> {
        match name {
            "gaussian" => Ok(NoiseKind::Gaussian),
            "uniform" => Ok(NoiseKind::Uniform),
            other => Err(crate::Error::param(
                key,
                other,
                "one of \"gaussian\", \"uniform\"",
            )),
        }
    }

    /// The user-facing name.
    pub fn name(self) -> &'static str {
        match self {
            NoiseKind::Gaussian => "gaussian",
            NoiseKind::Uniform => "uniform",
        }
    }
}

/// Sixteen unit-variance numbers for one index: four Philox blocks (sub-blocks 0..3).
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
                let (g0, g1) = gaussian_pair(w[2 * p], w[2 * p + 1]);
                out[2 * p] = g0;
                out[2 * p + 1] = g1;
            }
        }
    }
    out
}

/// [`philox4x32_10`] on `L` counters at once (same key). The 32-bit words live in 64-bit
/// lanes, so that each 32×32→64 multiply is one `vpmuludq` and the hi/lo halves are a shift
/// and a mask: no packing between rounds. Returns the words (< 2³²) as u64.
#[inline(always)]
pub fn philox4x32_10_lanes<const L: usize>(ctr: [[u64; L]; 4], key: [u32; 2]) -> [[u64; L]; 4] {
    const LO: u64 = 0xFFFF_FFFF;
    let [mut c0, mut c1, mut c2, mut c3] = ctr;
    let (mut k0, mut k1) = (key[0] as u64, key[1] as u64);
    for r in 0..10 {
        if r > 0 {
            k0 = (k0 + W0 as u64) & LO;
            k1 = (k1 + W1 as u64) & LO;
        }
        let mut n = [[0u64; L]; 4];
        for l in 0..L {
            let p0 = M0 as u64 * (c0[l] & LO);
            let p1 = M1 as u64 * (c2[l] & LO);
            n[0][l] = (p1 >> 32) ^ c1[l] ^ k0;
            n[1][l] = p1 & LO;
            n[2][l] = (p0 >> 32) ^ c3[l] ^ k1;
            n[3][l] = p0 & LO;
        }
        [c0, c1, c2, c3] = n;
    }
    [c0, c1, c2, c3]
}

/// The first `count` (≤ 16) numbers of [`sixteen`] for (seed, stream, step) and the `L`
/// consecutive indices `index0 .. index0 + L`, written to `out[k * stride + l]`. Bitwise equal to calling
/// [`sixteen`] per index.
#[inline(always)]
pub fn sixteen_lanes<const L: usize>(
    kind: NoiseKind,
    (seed, stream, step): (u64, Stream, u64),
    index0: u64,
    count: usize,
    out: &mut [f64],
    stride: usize,
) {
    let key = [seed as u32, (seed >> 32) as u32];
    let idx: [u64; L] = std::array::from_fn(|l| index0 + l as u64);
    for sub in 0..4u32 {
        let ctr = [
            [step & 0xFFFF_FFFF; L],
            [step >> 32; L],
            idx.map(|i| i & 0xFFFF_FFFF),
            idx.map(|i| (i >> 32) | ((sub as u64) << 8) | ((stream as u64) << 16)),
        ];
        let w = philox4x32_10_lanes(ctr, key);
        let base = 4 * sub as usize;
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
                for p in 0..2 {
                    for l in 0..L {
                        let (g0, g1) = gaussian_pair(w[2 * p][l] as u32, w[2 * p + 1][l] as u32);
                        let k = base + 2 * p;
                        if k < count {
                            out[k * stride + l] = g0;
                        }
                        if k + 1 < count {
                            out[(k + 1) * stride + l] = g1;
                        }
                    }
                }
            }
        }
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
    fn lanes_match_scalar() {
        for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
            let mut out = vec![0.0; 15 * 8];
            sixteen_lanes::<8>(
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
}
