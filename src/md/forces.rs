//! Conservative forces of the native MD: shifted Lennard-Jones / WCA pairs on a cell list,
//! harmonic and FENE bonds. Minimum-image convention in a periodic box.

use crate::error::{Error, Result};

/// Lennard-Jones 4ε[(σ/r)¹² − (σ/r)⁶] cut at `cutoff` and shifted to zero there. WCA is the
/// purely repulsive choice `cutoff = 2^(1/6) σ` ([`PairPotential::wca`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PairPotential {
    pub epsilon: f64,
    pub sigma: f64,
    pub cutoff: f64,
}

impl PairPotential {
    /// Weeks–Chandler–Andersen: LJ cut and shifted at its minimum 2^(1/6) σ.
    pub fn wca(epsilon: f64, sigma: f64) -> Self {
        PairPotential {
            epsilon,
            sigma,
            cutoff: 2f64.powf(1.0 / 6.0) * sigma,
        }
    }

    pub fn validate(&self) -> Result<()> {
        for (name, v) in [
            ("epsilon", self.epsilon),
            ("sigma", self.sigma),
            ("cutoff", self.cutoff),
        ] {
            if !(v.is_finite() && v > 0.0) {
                return Err(Error::param(
                    format!("pair.{name}"),
                    v,
                    "must be a finite number > 0",
                ));
            }
        }
        Ok(())
    }

    /// Pairs closer than σ/2 overlap: their repulsion (U ≈ 4ε·2¹² ≈ 1.6e4 ε) cannot be
    /// integrated, and no thermal run reaches it.
    pub fn overlap_r2(&self) -> f64 {
        0.25 * self.sigma * self.sigma
    }

    /// Force magnitude over distance, F(r)/r (so that F_vec = (F/r) · r_vec), for r² < rc².
    #[inline]
    pub fn force_over_r(&self, r2: f64) -> f64 {
        let s2 = self.sigma * self.sigma / r2;
        let s6 = s2 * s2 * s2;
        24.0 * self.epsilon * s6 * (2.0 * s6 - 1.0) / r2
    }
}

/// A bond potential between two particles.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BondKind {
    /// ½ k (r − r0)².
    Harmonic { k: f64, r0: f64 },
    /// −½ k R0² ln(1 − (r/R0)²) (Kremer–Grest with WCA).
    Fene { k: f64, r0: f64 },
}

impl BondKind {
    pub fn validate(&self) -> Result<()> {
        let (k, r0, r0_min) = match *self {
            BondKind::Harmonic { k, r0 } => (k, r0, 0.0),
            BondKind::Fene { k, r0 } => (k, r0, f64::MIN_POSITIVE),
        };
        if !(k.is_finite() && k > 0.0) {
            return Err(Error::param("bond.k", k, "must be a finite number > 0"));
        }
        if !(r0.is_finite() && r0 >= r0_min) {
            return Err(Error::param(
                "bond.r0",
                r0,
                "must be finite and >= 0 (> 0 for FENE)",
            ));
        }
        Ok(())
    }

    /// F(r)/r, or an error when a FENE bond is stretched to its maximum.
    #[inline]
    pub fn force_over_r(&self, r2: f64) -> std::result::Result<f64, f64> {
        match *self {
            BondKind::Harmonic { k, r0 } => {
                let r = r2.sqrt();
                Ok(if r > 0.0 { -k * (r - r0) / r } else { 0.0 })
            }
            BondKind::Fene { k, r0 } => {
                let x = r2 / (r0 * r0);
                if x >= 1.0 {
                    Err(r2.sqrt())
                } else {
                    Ok(-k / (1.0 - x))
                }
            }
        }
    }
}

/// Minimum-image difference a − b in a periodic box.
#[inline]
pub fn min_image(a: [f64; 3], b: [f64; 3], l: [f64; 3]) -> [f64; 3] {
    std::array::from_fn(|k| {
        let d = a[k] - b[k];
        d - l[k] * (d / l[k]).round()
    })
}

/// Linked-cell neighbour search, rebuilt every step (cells of edge ≥ cutoff).
#[derive(Clone, Debug, Default)]
pub struct CellList {
    ncell: [usize; 3],
    head: Vec<usize>,
    next: Vec<usize>,
    /// Unique neighbour cells (incl. itself) of every cell.
    neighbours: Vec<Vec<usize>>,
}

const NONE: usize = usize::MAX;

impl CellList {
    fn cell_of(&self, r: [f64; 3], l: [f64; 3]) -> usize {
        let c: [usize; 3] = std::array::from_fn(|k| {
            let i = (r[k] / l[k] * self.ncell[k] as f64) as usize;
            i.min(self.ncell[k] - 1)
        });
        c[0] + self.ncell[0] * (c[1] + self.ncell[1] * c[2])
    }

    /// Rebuild for positions (inside the box) and the given cutoff.
    pub fn build(&mut self, pos: &[[f64; 3]], l: [f64; 3], cutoff: f64) {
        let ncell: [usize; 3] = std::array::from_fn(|k| ((l[k] / cutoff).floor() as usize).max(1));
        if ncell != self.ncell {
            self.ncell = ncell;
            let total = ncell.iter().product();
            self.neighbours = (0..total)
                .map(|c| {
                    let [cx, cy, cz] = [
                        c % ncell[0],
                        (c / ncell[0]) % ncell[1],
                        c / (ncell[0] * ncell[1]),
                    ];
                    let mut v = Vec::with_capacity(27);
                    for dz in -1i64..=1 {
                        for dy in -1i64..=1 {
                            for dx in -1i64..=1 {
                                let w = |i: usize, d: i64, n: usize| {
                                    (i as i64 + d).rem_euclid(n as i64) as usize
                                };
                                let n = w(cx, dx, ncell[0])
                                    + ncell[0]
                                        * (w(cy, dy, ncell[1]) + ncell[1] * w(cz, dz, ncell[2]));
                                if !v.contains(&n) {
                                    v.push(n);
                                }
                            }
                        }
                    }
                    v
                })
                .collect();
        }
        self.head.clear();
        self.head.resize(self.neighbours.len(), NONE);
        self.next.clear();
        self.next.resize(pos.len(), NONE);
        for (i, &r) in pos.iter().enumerate() {
            let c = self.cell_of(r, l);
            self.next[i] = self.head[c];
            self.head[c] = i;
        }
    }

    /// Call `f(i, j, d = r_i − r_j, r²)` once for every pair i < j closer than `cutoff`.
    pub fn for_each_pair(
        &self,
        pos: &[[f64; 3]],
        l: [f64; 3],
        cutoff: f64,
        mut f: impl FnMut(usize, usize, [f64; 3], f64),
    ) {
        let rc2 = cutoff * cutoff;
        for c in 0..self.head.len() {
            let mut i = self.head[c];
            while i != NONE {
                for &nc in &self.neighbours[c] {
                    let mut j = self.head[nc];
                    while j != NONE {
                        if j > i {
                            let d = min_image(pos[i], pos[j], l);
                            let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                            if r2 < rc2 {
                                f(i, j, d, r2);
                            }
                        }
                        j = self.next[j];
                    }
                }
                i = self.next[i];
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cell_list_finds_the_same_pairs_as_all_pairs() {
        let l = [7.3, 5.1, 9.0];
        let pos: Vec<[f64; 3]> = (0..300u64)
            .map(|i| {
                let w = |j| {
                    crate::rng::open01(
                        crate::rng::block(5, crate::rng::Stream::Particle, 0, i, j)[0],
                    )
                };
                [w(0) * l[0], w(1) * l[1], w(2) * l[2]]
            })
            .collect();
        for rc in [1.0, 2.4, 3.0] {
            let mut cl = CellList::default();
            cl.build(&pos, l, rc);
            let mut a = Vec::new();
            cl.for_each_pair(&pos, l, rc, |i, j, _, _| a.push((i, j)));
            let mut b = Vec::new();
            for i in 0..pos.len() {
                for j in i + 1..pos.len() {
                    let d = min_image(pos[i], pos[j], l);
                    if d.iter().map(|x| x * x).sum::<f64>() < rc * rc {
                        b.push((i, j));
                    }
                }
            }
            a.sort();
            assert_eq!(a, b, "cutoff {rc}");
        }
    }

    #[test]
    fn lj_force_is_minus_the_derivative() {
        let p = PairPotential {
            epsilon: 1.3,
            sigma: 0.9,
            cutoff: 2.5,
        };
        let v = |r: f64| 4.0 * p.epsilon * ((p.sigma / r).powi(12) - (p.sigma / r).powi(6));
        for r in [0.85, 1.0, 1.3, 2.0] {
            let h = 1e-6;
            let f = -(v(r + h) - v(r - h)) / (2.0 * h);
            assert!(
                (p.force_over_r(r * r) * r - f).abs() < 1e-6 * f.abs().max(1.0),
                "r = {r}"
            );
        }
        let fene = BondKind::Fene { k: 30.0, r0: 1.5 };
        let vf = |r: f64| -0.5 * 30.0 * 1.5f64.powi(2) * (1.0 - (r / 1.5).powi(2)).ln();
        for r in [0.5, 1.0, 1.4] {
            let h = 1e-6;
            let f = -(vf(r + h) - vf(r - h)) / (2.0 * h);
            assert!((fene.force_over_r(r * r).unwrap() * r - f).abs() < 1e-5 * f.abs().max(1.0));
        }
        assert!(fene.force_over_r(1.5 * 1.5).is_err());
    }
}
