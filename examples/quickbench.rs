use fluctlb::*;
fn main() {
    for (kt, noise) in [
        (0.0, NoiseKind::Uniform),
        (1e-4, NoiseKind::Uniform),
        (1e-4, NoiseKind::Gaussian),
    ] {
        for th in [1, 2] {
            let mut f = Fluid::new(FluidParams {
                shape: [64, 64, 64],
                kt,
                noise,
                ..Default::default()
            })
            .unwrap();
            f.set_threads(th).unwrap();
            f.run(3).unwrap();
            let t = std::time::Instant::now();
            let n = 60;
            f.run(n).unwrap();
            let dt = t.elapsed().as_secs_f64();
            println!(
                "kT={kt} {noise:?} threads={th}: {:.1} MLUPS",
                (64f64.powi(3) * n as f64) / dt / 1e6
            );
        }
    }
}
