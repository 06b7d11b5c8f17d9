//! Best single-step time of a periodic fluid, robust on a shared machine (the fastest of many
//! short samples, where `fluctlb bench` averages over segments): for A/B comparisons of kernels.
//! It also prints a hash of the final populations' bits, so that two builds can be checked to
//! give the same results bitwise.
//! Usage: step_timing [size=32] [steps=200] [threads=1] [kt=0] [precision=f64] [noise=gaussian|uniform]
use fluctlb::{Fluid, FluidParams, NoiseKind, Precision};
use std::time::Instant;

fn main() -> fluctlb::Result<()> {
    let args: Vec<String> = std::env::args().collect();
    let arg = |k: usize, d: &str| args.get(k).cloned().unwrap_or_else(|| d.to_string());
    let size: usize = arg(1, "32").parse().expect("a size");
    let steps: usize = arg(2, "200").parse().expect("a step count");
    let threads: usize = arg(3, "1").parse().expect("a thread count");
    let kt: f64 = arg(4, "0").parse().expect("a temperature");
    let precision = match arg(5, "f64").as_str() {
        "f32" => Precision::F32,
        _ => Precision::F64,
    };
    let noise = match arg(6, "gaussian").as_str() {
        "uniform" => NoiseKind::Uniform,
        _ => NoiseKind::Gaussian,
    };
    let mut fluid = Fluid::new(FluidParams {
        shape: [size; 3],
        kt,
        precision,
        noise,
        ..Default::default()
    })?;
    fluid.set_threads(threads)?;
    fluid.run(3)?;
    let mut best = f64::INFINITY;
    for _ in 0..steps {
        let t = Instant::now();
        fluid.step()?;
        best = best.min(t.elapsed().as_secs_f64());
    }
    let mut hash = 0xcbf2_9ce4_8422_2325u64; // FNV-1a over the populations' bits
    for z in 0..size {
        for y in 0..size {
            for x in 0..size {
                for v in fluid.populations_at(x, y, z) {
                    hash = (hash ^ v.to_bits()).wrapping_mul(0x0100_0000_01b3);
                }
            }
        }
    }
    let nodes = (size * size * size) as f64;
    println!(
        "{size}^3 threads {threads} kt {kt} {:?} kernel {}: best {:.3} ms/step, {:.1} MLUPS, {:.2} ns/node, hash {hash:016x}",
        precision,
        fluid.kernel().name(),
        best * 1e3,
        nodes / best / 1e6,
        best / nodes * 1e9
    );
    Ok(())
}
