//! Throughput measurements: MLUPS of the stream–collide step and the machine's copy bandwidth,
//! measured by the same code so that their ratio is meaningful.
//!
//! A node update moves 19 doubles in and 19 out: 304 B. The bandwidth bound is therefore
//! copy bandwidth / 304 B (STREAM convention: a copy of n doubles moves 16 n bytes).

use std::time::Instant;

use rayon::prelude::*;

use crate::fluid::{Fluid, FluidParams};
use crate::lattice::d3q19::Q;
use crate::rng::NoiseKind;
use crate::Result;

/// Bytes moved per node update (19 reads + 19 writes of f64).
pub const BYTES_PER_NODE: f64 = (2 * Q * 8) as f64;

/// Which collision the benchmark runs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// k_BT = 0: no random numbers.
    Deterministic,
    /// Thermal, with the given noise.
    Fluctuating(NoiseKind),
}

impl Kernel {
    pub fn name(self) -> String {
        match self {
            Kernel::Deterministic => "deterministic".into(),
            Kernel::Fluctuating(k) => format!("fluct-{}", k.name()),
        }
    }
}

/// Million lattice-node updates per second of a cubic `size`³ fluid on `threads` threads,
/// timed over at least `min_seconds` after two warm-up steps.
pub fn mlups(size: usize, threads: usize, kernel: Kernel, min_seconds: f64) -> Result<f64> {
    let (kt, noise) = match kernel {
        Kernel::Deterministic => (0.0, NoiseKind::Uniform),
        Kernel::Fluctuating(k) => (1e-4, k),
    };
    let mut fluid = Fluid::new(FluidParams {
        shape: [size; 3],
        kt,
        noise,
        ..Default::default()
    })?;
    fluid.set_threads(threads)?;
    fluid.run(2)?;
    let mut steps = 0u64;
    let t0 = Instant::now();
    let mut batch = 1u64;
    while t0.elapsed().as_secs_f64() < min_seconds {
        fluid.run(batch)?;
        steps += batch;
        batch = (batch * 2).min(64);
    }
    let dt = t0.elapsed().as_secs_f64();
    Ok((size * size * size) as f64 * steps as f64 / dt / 1e6)
}

/// Copy bandwidth (GB/s, counting read + write) of `threads` threads over two buffers of
/// `mib` MiB each, best of `repeats`. Use buffers far larger than the last-level cache.
pub fn copy_bandwidth(threads: usize, mib: usize, repeats: usize) -> f64 {
    let n = mib * (1 << 20) / 8;
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("thread pool");
    pool.install(|| {
        let src: Vec<f64> = (0..n).into_par_iter().map(|i| i as f64).collect();
        let mut dst = vec![0.0f64; n];
        dst.par_chunks_mut(1 << 16)
            .for_each(|c| c.iter_mut().for_each(|v| *v = 1.0));
        let chunk = n.div_ceil(threads * 16).max(1);
        let mut best = 0.0f64;
        for _ in 0..repeats {
            let t = Instant::now();
            dst.par_chunks_mut(chunk)
                .zip(src.par_chunks(chunk))
                .for_each(|(d, s)| d.copy_from_slice(s));
            let dt = t.elapsed().as_secs_f64();
            best = best.max(16.0 * n as f64 / dt / 1e9);
        }
        std::hint::black_box(&dst);
        best
    })
}
