//! Seed figure 1 in small: the velocity autocorrelation of tracers in the thermal LB fluid has
//! the hydrodynamic long-time tail C(t) = (k_BT/12ρ) [π (D + ν) t]^(−3/2) per component, and the
//! deterministic decay of a kicked particle equals the normalised VACF (linear response).
//!
//! Statistics: the tracers are split into 8 groups with their own multiple-tau correlators;
//! the tail amplitude (measured/theory over the fit window) has its standard error from the
//! spread of the 8 group values. `vacf_tail_long` (make test-long) runs long enough for the
//! 20 % test at t = 10…40 (measured 1.13 ± 0.02 of theory); `vacf_tail_short` (make test)
//! checks t = 8…20 (1.18 ± 0.08) to 20 % or 4 of its standard errors, whichever is larger.
//! Tracers: m = 0.5, Γ = 0.4 (ΓΔt/m = 0.8, Γτ/ρa³ = 0.4), so the exponential decay (time
//! m/Γ_eff ≈ 1.6) is gone from the window.

use fluctlb::md::observables::Correlator;
use fluctlb::{CouplingParams, Fluid, FluidParams, System};

const L: usize = 32;
const NU: f64 = 1.0 / 6.0;
const KT: f64 = 1e-4;
const GAMMA: f64 = 0.4;
const MASS: f64 = 0.5;
/// MD time step = τ (ΓΔt/m = 0.8 < 1: no overshoot of the friction update).
const DT: f64 = 1.0;
const GROUPS: usize = 8;

fn tracers(n: usize, kt: f64, seed: u64) -> System {
    let fl = Fluid::new(FluidParams {
        shape: [L; 3],
        viscosity: NU,
        kt,
        seed,
        noise: fluctlb::NoiseKind::Uniform,
        ..Default::default()
    })
    .unwrap();
    let mut s = System::new(
        fl,
        CouplingParams {
            friction: GAMMA,
            dt: 1.0,
            seed: seed + 1,
            ..Default::default()
        },
    )
    .unwrap();
    for i in 0..n as u64 {
        let w = |j| {
            fluctlb::rng::open01(
                fluctlb::rng::block(seed, fluctlb::rng::Stream::Particle, 7777, i, j)[0],
            ) * L as f64
        };
        s.add_particle(0, MASS, [w(0), w(1), w(2)], [0.0; 3])
            .unwrap();
    }
    s
}

fn theory(t: f64, d: f64) -> f64 {
    KT / 12.0 * (std::f64::consts::PI * (d + NU) * t).powf(-1.5)
}

/// (lag, C_group(lag)) for each group after `steps` MD steps of sampling; also D from the MSD.
fn measure(n: usize, steps: u64, seed: u64) -> (Vec<Vec<(f64, f64)>>, f64) {
    let mut s = tracers(n, KT, seed);
    s.run(600).unwrap(); // thermalise the fluid modes near the tracers and the tracers
    let per = n / GROUPS;
    let mut corr: Vec<Correlator> = (0..GROUPS)
        .map(|_| Correlator::new(3 * per, 16, 7, DT))
        .collect();
    let start = s.unwrapped.clone();
    let mut buf = vec![0.0; 3 * per];
    for _ in 0..steps {
        s.step().unwrap();
        for (g, c) in corr.iter_mut().enumerate() {
            for p in 0..per {
                buf[3 * p..3 * p + 3].copy_from_slice(&s.velocities[g * per + p]);
            }
            c.push(&buf);
        }
    }
    let msd = fluctlb::md::observables::msd(&start, &s.unwrapped);
    let d = msd / (6.0 * steps as f64 * DT);
    (corr.iter().map(|c| c.result()).collect(), d)
}

/// Ratio measured/theory over the window, per group; mean and standard error.
fn tail_amplitude(groups: &[Vec<(f64, f64)>], d: f64, t1: f64, t2: f64) -> (f64, f64) {
    let ratios: Vec<f64> = groups
        .iter()
        .map(|g| {
            let pts: Vec<&(f64, f64)> = g.iter().filter(|(t, _)| *t >= t1 && *t <= t2).collect();
            let num: f64 = pts.iter().map(|(_, c)| c).sum();
            let den: f64 = pts.iter().map(|(t, _)| theory(*t, d)).sum();
            num / den
        })
        .collect();
    let m = ratios.iter().sum::<f64>() / GROUPS as f64;
    let var = ratios.iter().map(|r| (r - m).powi(2)).sum::<f64>() / (GROUPS - 1) as f64;
    (m, (var / GROUPS as f64).sqrt())
}

/// The kicked particle: k_BT = 0, v(0) = v0 along x; mean and standard error of v(t)/v0 over
/// 16 random positions (the thermal VACF averages over positions too).
fn kicked(lags: &[f64]) -> Vec<(f64, f64)> {
    let tmax = (lags.iter().cloned().fold(0.0, f64::max) / DT).round() as usize;
    let positions = 16;
    let mut runs = vec![vec![0.0; tmax + 1]; positions];
    for (k, run) in runs.iter_mut().enumerate() {
        let mut s = tracers(0, 0.0, 1);
        let w = |j| {
            fluctlb::rng::open01(
                fluctlb::rng::block(k as u64, fluctlb::rng::Stream::Particle, 5, 0, j)[0],
            )
        };
        s.add_particle(
            0,
            MASS,
            [10.0 + w(0), 10.0 + w(1), 10.0 + w(2)],
            [1e-3, 0.0, 0.0],
        )
        .unwrap();
        run[0] = 1.0;
        for t in 1..=tmax {
            s.step().unwrap();
            run[t] = s.velocities[0][0] / 1e-3;
        }
    }
    lags.iter()
        .map(|&t| {
            let v: Vec<f64> = runs.iter().map(|r| r[(t / DT).round() as usize]).collect();
            let m = v.iter().sum::<f64>() / positions as f64;
            let var = v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (positions - 1) as f64;
            (m, (var / positions as f64).sqrt())
        })
        .collect()
}

fn check(n: usize, steps: u64, t1: f64, t2: f64, seed: u64, max_rel_se: f64, tolerance: f64) {
    let (groups, d) = measure(n, steps, seed);
    let (amp, se) = tail_amplitude(&groups, d, t1, t2);
    for (t, c) in groups[0].iter().filter(|(t, _)| *t <= 2.0 * t2) {
        let pooled: f64 = groups
            .iter()
            .map(|g| g.iter().find(|(u, _)| u == t).unwrap().1)
            .sum::<f64>()
            / GROUPS as f64;
        println!(
            "  C({t}) = {:.4e}  theory {:.4e}  ratio {:.3}",
            pooled,
            theory(*t, d),
            pooled / theory(*t, d)
        );
        let _ = c;
    }
    println!("VACF tail t in [{t1}, {t2}]: measured/theory = {amp:.3} ± {se:.3} (D = {d:.2e})");
    assert!(se < max_rel_se, "standard error {se} too large");
    assert!(
        (amp - 1.0).abs() < tolerance.max(4.0 * se),
        "tail amplitude {amp} ± {se}"
    );
    // Linear response: the kicked decay equals the normalised VACF (all groups pooled).
    let lags: Vec<f64> = groups[0]
        .iter()
        .map(|(t, _)| *t)
        .filter(|&t| t <= t2)
        .collect();
    let kick = kicked(&lags);
    for (li, &t) in lags.iter().enumerate() {
        let vals: Vec<f64> = groups.iter().map(|g| g[li].1 / g[0].1).collect();
        let m = vals.iter().sum::<f64>() / GROUPS as f64;
        let sd = (vals.iter().map(|v| (v - m).powi(2)).sum::<f64>()
            / (GROUPS - 1) as f64
            / GROUPS as f64)
            .sqrt();
        let (km, ks) = kick[li];
        if t <= 3.0 || li % 4 == 0 {
            println!("t = {t:4}: kicked {km:.5} ± {ks:.5}, normalised VACF {m:.5} ± {sd:.5}");
        }
        // Besides the statistics, the discrete scheme leaves a small equal-time correlation
        // between a thermal particle's velocity and the fluid around it, which the kicked
        // particle (fluid at rest) lacks: measured 4.4e-4 at t = 1 in the long run. Allow 1e-3.
        let err = (sd * sd + ks * ks).sqrt();
        assert!(
            (km - m).abs() < 4.0 * err + 1e-3,
            "t = {t}: kicked {km} ± {ks} vs VACF {m} ± {sd}"
        );
    }
}

#[test]
fn vacf_tail_short() {
    check(800, 4000, 8.0, 20.0, 11, 0.2, 0.2);
}

#[test]
#[ignore = "long statistical run: make test-long"]
fn vacf_tail_long() {
    check(1000, 30000, 10.0, 40.0, 12, 0.07, 0.2);
}
