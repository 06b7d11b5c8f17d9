//! Time correlations of the particles: a multiple-tau correlator (Ramírez, Sinha & Gardiner,
//! J. Chem. Phys. 133, 154103 (2010)) so that long-time tails cost O(log t), and the mean-square
//! displacement.

/// Multiple-tau correlator of a vector signal x(t) ∈ ℝⁿ (e.g. all particle velocities):
/// C(τ) = ⟨x(t+τ) · x(t)⟩ / n. Level 0 keeps the last `p` samples at spacing Δ; level l keeps
/// block averages of 2^l samples. Lags at level l ≥ 1 start at p/2, so every lag is measured
/// once, with resolution τ/p.
#[derive(Clone, Debug)]
pub struct Correlator {
    p: usize,
    n: usize,
    dt: f64,
    /// Per level: ring buffer of p samples (each n values), newest first index.
    buf: Vec<Vec<Vec<f64>>>,
    filled: Vec<usize>,
    head: Vec<usize>,
    /// Per level: sum of samples awaiting averaging into the next level, and their count.
    acc: Vec<Vec<f64>>,
    acc_n: Vec<usize>,
    corr: Vec<Vec<f64>>,
    count: Vec<Vec<u64>>,
}

impl Correlator {
    /// `n` components per sample, `p` lags per level (even, ≥ 4), `levels` levels, samples
    /// `dt` apart.
    pub fn new(n: usize, p: usize, levels: usize, dt: f64) -> Self {
        assert!(p >= 4 && p.is_multiple_of(2) && levels >= 1 && n >= 1);
        Correlator {
            p,
            n,
            dt,
            buf: vec![vec![vec![0.0; n]; p]; levels],
            filled: vec![0; levels],
            head: vec![0; levels],
            acc: vec![vec![0.0; n]; levels],
            acc_n: vec![0; levels],
            corr: vec![vec![0.0; p]; levels],
            count: vec![vec![0; p]; levels],
        }
    }

    /// Add the next sample (length n).
    pub fn push(&mut self, x: &[f64]) {
        assert_eq!(x.len(), self.n);
        self.push_level(0, x);
    }

    fn push_level(&mut self, l: usize, x: &[f64]) {
        let p = self.p;
        let h = (self.head[l] + p - 1) % p;
        self.head[l] = h;
        self.buf[l][h].copy_from_slice(x);
        self.filled[l] = (self.filled[l] + 1).min(p);
        let first = if l == 0 { 0 } else { p / 2 };
        for j in first..self.filled[l] {
            let old = &self.buf[l][(h + j) % p];
            let d: f64 = x.iter().zip(old).map(|(a, b)| a * b).sum();
            self.corr[l][j] += d;
            self.count[l][j] += 1;
        }
        if l + 1 < self.buf.len() {
            for (a, v) in self.acc[l].iter_mut().zip(x) {
                *a += v;
            }
            self.acc_n[l] += 1;
            if self.acc_n[l] == 2 {
                let avg: Vec<f64> = self.acc[l].iter().map(|v| 0.5 * v).collect();
                self.acc[l].iter_mut().for_each(|v| *v = 0.0);
                self.acc_n[l] = 0;
                self.push_level(l + 1, &avg);
            }
        }
    }

    /// (lag time, C(lag)) for every lag measured at least once, increasing.
    pub fn result(&self) -> Vec<(f64, f64)> {
        let mut out = Vec::new();
        for l in 0..self.buf.len() {
            let first = if l == 0 { 0 } else { self.p / 2 };
            for j in first..self.p {
                if self.count[l][j] > 0 {
                    let lag = j as f64 * self.dt * (1u64 << l) as f64;
                    out.push((
                        lag,
                        self.corr[l][j] / (self.count[l][j] as f64 * self.n as f64),
                    ));
                }
            }
        }
        out
    }
}

/// Mean-square displacement ⟨|r(t) − r(0)|²⟩ of unwrapped positions against a reference.
pub fn msd(reference: &[[f64; 3]], now: &[[f64; 3]]) -> f64 {
    let s: f64 = reference
        .iter()
        .zip(now)
        .map(|(a, b)| (0..3).map(|k| (b[k] - a[k]).powi(2)).sum::<f64>())
        .sum();
    s / reference.len() as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    /// An AR(1) signal x_{t+1} = φ x_t + noise has C(τ)/C(0) = φ^τ; the block-averaged levels
    /// see the average of it over their window.
    #[test]
    fn correlator_reproduces_exponential_decay() {
        let phi: f64 = 0.9;
        let n = 64;
        let mut c = Correlator::new(n, 16, 6, 1.0);
        let mut x = vec![0.0; n];
        for t in 0..200_000u64 {
            for (k, v) in x.iter_mut().enumerate() {
                let z = crate::rng::uniform_unit(
                    crate::rng::block(1, crate::rng::Stream::Particle, t, k as u64, 0)[0],
                );
                *v = phi * *v + z * (1.0 - phi * phi).sqrt();
            }
            c.push(&x);
        }
        let r = c.result();
        // Level 0 lags are exact; statistical error ~ 1/√(n · samples) ≈ 3e-4.
        for &(lag, cv) in r.iter().filter(|(lag, _)| *lag < 16.0) {
            assert!(
                (cv - phi.powf(lag)).abs() < 3e-3,
                "lag {lag}: {cv} vs {}",
                phi.powf(lag)
            );
        }
        assert_eq!(r.last().unwrap().0, 15.0 * 32.0);
    }
}
