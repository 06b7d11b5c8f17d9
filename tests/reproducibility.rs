//! The counter-based noise makes runs bitwise reproducible: independent of the thread count,
//! equal for equal seeds, different (and uncorrelated) for different seeds.

use fluctlb::{Fluid, FluidParams, NoiseKind};

fn run(seed: u64, threads: usize, noise: NoiseKind) -> Vec<f64> {
    let mut fluid = Fluid::new(FluidParams {
        shape: [20, 9, 11],
        kt: 1e-4,
        seed,
        noise,
        force_density: [1e-6, 0.0, 0.0],
        ..Default::default()
    })
    .unwrap();
    fluid.set_threads(threads).unwrap();
    fluid.run(30).unwrap();
    fluid.velocity_field()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

#[test]
fn one_and_two_threads_are_bitwise_equal() {
    for noise in [NoiseKind::Gaussian, NoiseKind::Uniform] {
        assert_eq!(
            bits(&run(5, 1, noise)),
            bits(&run(5, 2, noise)),
            "{noise:?}"
        );
        assert_eq!(
            bits(&run(5, 2, noise)),
            bits(&run(5, 3, noise)),
            "{noise:?}"
        );
    }
}

#[test]
fn same_seed_equal_different_seed_uncorrelated() {
    let a = run(1, 2, NoiseKind::Gaussian);
    assert_eq!(bits(&a), bits(&run(1, 2, NoiseKind::Gaussian)));
    let b = run(2, 2, NoiseKind::Gaussian);
    assert_ne!(bits(&a), bits(&b));
    // Correlation coefficient of the velocity fields of two seeds: for n independent values its
    // standard deviation is 1/√n; we require |r| < 5/√n. (Seeds used as RNG keys, not offsets.)
    let n = a.len() as f64;
    let ma = a.iter().sum::<f64>() / n;
    let mb = b.iter().sum::<f64>() / n;
    let cov: f64 = a.iter().zip(&b).map(|(x, y)| (x - ma) * (y - mb)).sum();
    let va: f64 = a.iter().map(|x| (x - ma).powi(2)).sum();
    let vb: f64 = b.iter().map(|y| (y - mb).powi(2)).sum();
    let r = cov / (va * vb).sqrt();
    assert!(r.abs() < 5.0 / n.sqrt(), "r = {r}");
}

/// Particles coupled to the fluid (the coupling's parallel pass and the fluid on a pool of
/// `threads`): the trajectory does not depend on the thread count either.
fn run_particles(threads: usize) -> Vec<[f64; 3]> {
    use fluctlb::{CouplingParams, System};
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    pool.install(|| {
        let fluid = Fluid::new(FluidParams {
            shape: [10, 8, 12],
            kt: 1e-4,
            seed: 2,
            ..Default::default()
        })
        .unwrap();
        let mut sys = System::new(
            fluid,
            CouplingParams {
                friction: 0.3,
                dt: 0.5,
                seed: 3,
                ..Default::default()
            },
        )
        .unwrap();
        for i in 0..900 {
            let r = [
                (i as f64 * 0.731).fract() * 10.0,
                (i as f64 * 0.377).fract() * 8.0,
                (i as f64 * 0.113).fract() * 12.0,
            ];
            sys.add_particle(0, 1.0, r, [0.0; 3]).unwrap();
        }
        sys.run(40).unwrap();
        sys.positions.clone()
    })
}

#[test]
fn coupled_particles_are_thread_count_independent() {
    let one = run_particles(1);
    assert_eq!(one, run_particles(2));
    assert_eq!(one, run_particles(3));
}
