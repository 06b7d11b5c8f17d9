//! The D3Q19 velocity set, its weights and the weighted-orthogonal mode basis.
//!
//! Directions follow ESPResSo 4.2 (`lb.cpp`): rest, the six nearest neighbours, then the twelve
//! next-nearest ones, with every opposite pair adjacent (odd index `i`, opposite `i + 1`).
//! Weights are 1/3, 1/18, 1/36 (D09 eq. 26–35, DL09 §3), c_s² = 1/3.
//!
//! The mode basis is the one of DL09 table 1 / ESPResSo 4.2 (docs/physics.md §2), orthogonal with
//! respect to the weights: Σ_i w_i e_ki e_li = b_k δ_kl.

/// Number of velocities.
pub const Q: usize = 19;

/// Speed of sound squared in lattice units.
pub const CS2: f64 = 1.0 / 3.0;

/// Named directions (waLBerla-style compass names: E = +x, N = +y, T = +z).
pub mod dir {
    pub const C: usize = 0;
    pub const E: usize = 1;
    pub const W: usize = 2;
    pub const N: usize = 3;
    pub const S: usize = 4;
    pub const T: usize = 5;
    pub const B: usize = 6;
    pub const NE: usize = 7;
    pub const SW: usize = 8;
    pub const SE: usize = 9;
    pub const NW: usize = 10;
    pub const TE: usize = 11;
    pub const BW: usize = 12;
    pub const BE: usize = 13;
    pub const TW: usize = 14;
    pub const TN: usize = 15;
    pub const BS: usize = 16;
    pub const BN: usize = 17;
    pub const TS: usize = 18;
}

/// Lattice velocities c_i in units of a/τ.
pub const C: [[i32; 3]; Q] = [
    [0, 0, 0],
    [1, 0, 0],
    [-1, 0, 0],
    [0, 1, 0],
    [0, -1, 0],
    [0, 0, 1],
    [0, 0, -1],
    [1, 1, 0],
    [-1, -1, 0],
    [1, -1, 0],
    [-1, 1, 0],
    [1, 0, 1],
    [-1, 0, -1],
    [1, 0, -1],
    [-1, 0, 1],
    [0, 1, 1],
    [0, -1, -1],
    [0, 1, -1],
    [0, -1, 1],
];

const W0: f64 = 1.0 / 3.0;
const W1: f64 = 1.0 / 18.0;
const W2: f64 = 1.0 / 36.0;

/// Weights w_i (D09 eq. 26: a^{c_i}).
pub const W: [f64; Q] = [
    W0, W1, W1, W1, W1, W1, W1, W2, W2, W2, W2, W2, W2, W2, W2, W2, W2, W2, W2,
];

/// Index of the opposite direction: `C[OPP[i]] == -C[i]`.
pub const OPP: [usize; Q] = [
    0, 2, 1, 4, 3, 6, 5, 8, 7, 10, 9, 12, 11, 14, 13, 16, 15, 18, 17,
];

/// Normalisation of the modes, b_k = Σ_i w_i e_ki² (docs/physics.md §2).
pub const B: [f64; Q] = [
    1.0,
    1.0 / 3.0,
    1.0 / 3.0,
    1.0 / 3.0,
    2.0 / 3.0,
    4.0 / 9.0,
    4.0 / 3.0,
    1.0 / 9.0,
    1.0 / 9.0,
    1.0 / 9.0,
    2.0 / 3.0,
    2.0 / 3.0,
    2.0 / 3.0,
    2.0 / 9.0,
    2.0 / 9.0,
    2.0 / 9.0,
    2.0,
    4.0 / 9.0,
    4.0 / 3.0,
];

/// Value of mode polynomial k at velocity c (DL09 table 1):
/// 1; c_x, c_y, c_z; c²−1; c_x²−c_y²; c²−3c_z²; c_xc_y, c_xc_z, c_yc_z; (3c²−5)c_α;
/// (c_y²−c_z²)c_x, (c_x²−c_z²)c_y, (c_x²−c_y²)c_z; 3c⁴−6c²+1; (2c²−3)(c_x²−c_y²);
/// (2c²−3)(c²−3c_z²).
pub fn mode_polynomial(k: usize, c: [i32; 3]) -> f64 {
    let [x, y, z] = c.map(f64::from);
    let c2 = x * x + y * y + z * z;
    match k {
        0 => 1.0,
        1 => x,
        2 => y,
        3 => z,
        4 => c2 - 1.0,
        5 => x * x - y * y,
        6 => c2 - 3.0 * z * z,
        7 => x * y,
        8 => x * z,
        9 => y * z,
        10 => (3.0 * c2 - 5.0) * x,
        11 => (3.0 * c2 - 5.0) * y,
        12 => (3.0 * c2 - 5.0) * z,
        13 => (y * y - z * z) * x,
        14 => (x * x - z * z) * y,
        15 => (x * x - y * y) * z,
        16 => 3.0 * c2 * c2 - 6.0 * c2 + 1.0,
        17 => (2.0 * c2 - 3.0) * (x * x - y * y),
        18 => (2.0 * c2 - 3.0) * (c2 - 3.0 * z * z),
        _ => panic!("mode index {k} out of range 0..19"),
    }
}

/// The full basis matrix `E[k][i]` = e_k(c_i). Used by tests and slow paths; the kernel uses the
/// hand-factored transforms in `fluid::modes`, which are tested against this matrix.
pub fn basis() -> [[f64; Q]; Q] {
    let mut e = [[0.0; Q]; Q];
    for (k, row) in e.iter_mut().enumerate() {
        for (i, v) in row.iter_mut().enumerate() {
            *v = mode_polynomial(k, C[i]);
        }
    }
    e
}

/// Kinds of mode, for choosing relaxation parameters.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ModeKind {
    /// Mass and momentum (k = 0..3): conserved by the collision.
    Conserved,
    /// Bulk stress (k = 4).
    Bulk,
    /// Shear stresses (k = 5..9).
    Shear,
    /// Ghost modes odd in c (k = 10..15).
    OddGhost,
    /// Ghost modes even in c (k = 16..18).
    EvenGhost,
}

/// Which kind mode k is.
pub const fn mode_kind(k: usize) -> ModeKind {
    match k {
        0..=3 => ModeKind::Conserved,
        4 => ModeKind::Bulk,
        5..=9 => ModeKind::Shear,
        10..=15 => ModeKind::OddGhost,
        _ => ModeKind::EvenGhost,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weight_moments() {
        // Seed eqs. 27–31 with κ4 = 0, σ4 = σ2² = c_s⁴ (isotropy conditions for Navier–Stokes).
        let sum: f64 = W.iter().sum();
        assert!((sum - 1.0).abs() < 1e-15);
        for a in 0..3 {
            let m1: f64 = (0..Q).map(|i| W[i] * C[i][a] as f64).sum();
            assert_eq!(m1, 0.0);
            for b in 0..3 {
                let m2: f64 = (0..Q).map(|i| W[i] * (C[i][a] * C[i][b]) as f64).sum();
                let want = if a == b { CS2 } else { 0.0 };
                assert!((m2 - want).abs() < 1e-15, "second moment {a}{b}");
                for g in 0..3 {
                    let m3: f64 = (0..Q)
                        .map(|i| W[i] * (C[i][a] * C[i][b] * C[i][g]) as f64)
                        .sum();
                    assert!(m3.abs() < 1e-15);
                    for d in 0..3 {
                        let m4: f64 = (0..Q)
                            .map(|i| W[i] * (C[i][a] * C[i][b] * C[i][g] * C[i][d]) as f64)
                            .sum();
                        let delta = |p: usize, q: usize| if p == q { 1.0 } else { 0.0 };
                        let want = CS2
                            * CS2
                            * (delta(a, b) * delta(g, d)
                                + delta(a, g) * delta(b, d)
                                + delta(a, d) * delta(b, g));
                        assert!((m4 - want).abs() < 1e-15, "fourth moment {a}{b}{g}{d}");
                    }
                }
            }
        }
    }

    #[test]
    fn opposites_and_names() {
        for i in 0..Q {
            assert_eq!(OPP[OPP[i]], i);
            for a in 0..3 {
                assert_eq!(C[OPP[i]][a], -C[i][a]);
            }
            assert_eq!(W[OPP[i]], W[i]);
        }
        assert_eq!(C[dir::E], [1, 0, 0]);
        assert_eq!(C[dir::NW], [-1, 1, 0]);
        assert_eq!(C[dir::BE], [1, 0, -1]);
        assert_eq!(C[dir::TS], [0, -1, 1]);
    }

    #[test]
    fn modes_orthogonal_with_normalisation_b() {
        let e = basis();
        for k in 0..Q {
            for l in 0..Q {
                let s: f64 = (0..Q).map(|i| W[i] * e[k][i] * e[l][i]).sum();
                let want = if k == l { B[k] } else { 0.0 };
                assert!((s - want).abs() < 1e-14, "modes {k},{l}: {s} vs {want}");
            }
        }
    }
}
