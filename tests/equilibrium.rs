//! Statistical mechanics of the fluctuating fluid (DSL07; docs/physics.md §8). Every check compares a
//! time average with its prediction, with a tolerance of 4 standard errors; the standard error
//! comes from 20 block averages of the sampled series, and each test also requires that error to
//! be small enough (below the accuracy the issue asks for) so the test can fail.

use fluctlb::analysis::block_mean_stderr;
use fluctlb::lattice::d3q19::{CS2, Q};
use fluctlb::{Fluid, FluidParams, GhostModes, NoiseKind};

const BLOCKS: usize = 20;

struct Run {
    fluid: Fluid,
    kt_l: f64,
    rho_l: f64,
}

fn thermal_fluid(rho: f64, kt: f64, noise: NoiseKind, ghosts: GhostModes, seed: u64) -> Run {
    let p = FluidParams {
        shape: [16, 16, 16],
        density: rho,
        viscosity: 0.25 * rho, // ν = 0.25
        bulk_viscosity: Some(0.4 * rho),
        kt,
        seed,
        noise,
        ghost_modes: ghosts,
        ..Default::default()
    };
    let mut fluid = Fluid::new(p).unwrap();
    // Thermalise: the slowest hydrodynamic mode (k = 2π/16, ν = 0.25) decays in 1/(νk²) ≈ 26
    // steps; 300 steps are > 10 relaxation times.
    fluid.run(300).unwrap();
    let lp = fluid.lattice().clone();
    Run {
        fluid,
        kt_l: lp.kt,
        rho_l: lp.rho,
    }
}

fn check(name: &str, series: &[f64], expected: f64, max_rel_se: f64) {
    let (m, se) = block_mean_stderr(series, BLOCKS);
    println!(
        "{name}: measured {m:.6e} ± {se:.1e}, expected {expected:.6e} ({:+.3} %)",
        100.0 * (m / expected - 1.0)
    );
    assert!(
        se < max_rel_se * expected.abs(),
        "{name}: standard error {se:e} too large for a {max_rel_se} check"
    );
    assert!(
        (m - expected).abs() < 4.0 * se,
        "{name}: measured {m:e} ± {se:e}, expected {expected:e} ({:+.3} %)",
        100.0 * (m / expected - 1.0)
    );
}

/// Equipartition ⟨j_α²⟩ = ρ k_BT (1 − 1/N) (total momentum fixed at zero), every mode variance
/// ⟨δm_k²⟩ = μ ρ b_k (μ = k_BT/c_s²), and the density fluctuation ⟨δρ²⟩ = μ ρ (1 − 1/N), i.e.
/// a flat structure factor S = ρ k_BT / c_s². For ρ = 1 and ρ = 2.5, Gaussian and uniform
/// noise. Statistics: 400 samples × 4096 nodes; expected relative standard error of a variance
/// √(2 / (N_nodes · N_samples)) ≈ 0.1 % (somewhat more from time correlation).
#[test]
fn equipartition_and_mode_variances() {
    for (rho, noise, ghosts, seed) in [
        (1.0, NoiseKind::Gaussian, GhostModes::Zero, 11),
        (2.5, NoiseKind::Uniform, GhostModes::Trt, 12),
    ] {
        let mut run = thermal_fluid(rho, 1e-4, noise, ghosts, seed);
        let n = run.fluid.fluid_nodes() as f64;
        let mut jj = Vec::new();
        let mut modes = vec![Vec::new(); Q];
        let mut drho = Vec::new();
        for _ in 0..400 {
            run.fluid.run(4).unwrap();
            let mut s_j = 0.0;
            let mut s_r = 0.0;
            run.fluid.for_each_fluid_node(|v| {
                let (r, j) = v.rho_j();
                s_j += j[0] * j[0] + j[1] * j[1] + j[2] * j[2];
                s_r += (r - run.rho_l).powi(2);
            });
            jj.push(s_j / (3.0 * n));
            drho.push(s_r / n);
            let mv = run.fluid.mode_variances();
            for k in 4..Q {
                modes[k].push(mv.measured[k]);
            }
        }
        let tag = format!("rho={rho} {noise:?}");
        let mu = run.kt_l / CS2;
        check(
            &format!("{tag} <j^2>"),
            &jj,
            run.rho_l * run.kt_l * (1.0 - 1.0 / n),
            0.01,
        );
        check(
            &format!("{tag} <drho^2>"),
            &drho,
            mu * run.rho_l * (1.0 - 1.0 / n),
            0.01,
        );
        let b = fluctlb::lattice::d3q19::B;
        for k in 4..Q {
            check(
                &format!("{tag} mode {k}"),
                &modes[k],
                mu * run.rho_l * b[k],
                0.01,
            );
        }
        // The fluid's own thermometer agrees (MD units = lattice units here).
        let kt = run.fluid.kinetic_temperature();
        assert!(
            (kt / (1e-4 * (1.0 - 1.0 / n)) - 1.0).abs() < 0.05,
            "{tag}: kinetic kT {kt}"
        );
    }
}

/// Mean pressure tensor (ρ c_s² + k_BT/a³) δ_αβ, physical and raw: the thermal part kT is small next to ρc_s²,
/// so we test the excess tr Π/3 − ρ c_s² against kT (1 − 1/N) (and Π_αβ, α ≠ β, against 0).
/// Per node, tr Π/3 = (m₄ + ρ)/3 fluctuates with variance (μρb₄ + μρ)/9 = 5kTρ/9, so one
/// snapshot of N = 4096 nodes has a standard error of √(5ρ/(9 kT N)) ≈ 0.37 kT at kT = 1e-3;
/// 800 snapshots bring it to ≈ 1.3 % (more with time correlation; the test requires < 3 %).
#[test]
fn mean_pressure_tensor() {
    let mut run = thermal_fluid(1.0, 1e-3, NoiseKind::Gaussian, GhostModes::Zero, 21);
    let n = run.fluid.fluid_nodes() as f64;
    let (mut diag, mut off) = (Vec::new(), Vec::new());
    let (mut diag_raw, mut off_raw) = (Vec::new(), Vec::new());
    for _ in 0..800 {
        run.fluid.run(2).unwrap();
        let (p, r) = (
            run.fluid.mean_pressure_tensor(),
            run.fluid.mean_pressure_tensor_raw(),
        );
        // Total mass is fixed, so ⟨ρ⟩ = ρ exactly and the mean of ρc_s² is known.
        diag.push((p[0][0] + p[1][1] + p[2][2]) / 3.0 - run.rho_l * CS2);
        off.push((p[0][1] + p[0][2] + p[1][2]) / 3.0);
        diag_raw.push((r[0][0] + r[1][1] + r[2][2]) / 3.0 - run.rho_l * CS2);
        off_raw.push((r[0][1] + r[0][2] + r[1][2]) / 3.0);
    }
    // Raw second moment and physical stress Π^eq + ½(1+γ)Π^neq have the same mean: ⟨Π^neq⟩ =
    // ⟨Π_raw⟩ − ⟨ρc_s² + ρuu⟩ = 0, both excesses being ⟨ρuu⟩ = kT (1 − 1/N) (+O(kT²/ρ)).
    // The physical one fluctuates less (×½(1+γ) on Π^neq), so the same 3 % bound holds.
    for (tag, diag, off) in [("", &diag, &off), (" (raw)", &diag_raw, &off_raw)] {
        check(
            &format!("pressure excess{tag}"),
            diag,
            run.kt_l * (1.0 - 1.0 / n),
            0.03,
        );
        let (m, se) = block_mean_stderr(off, BLOCKS);
        assert!(
            m.abs() < 4.0 * se && se < 0.03 * run.kt_l,
            "off-diagonal{tag} {m:e} ± {se:e}"
        );
    }
}

/// Maxwell distribution of node velocities: u_x √(ρ/kT) is standard normal (to O(√(kT/ρ))).
/// χ² of 24 bins over [−3, 3] plus the two tails (25 degrees of freedom) from 60 snapshots
/// 20 steps apart (velocity autocorrelation at 20 steps ~ 1e-3: independent samples); accept
/// χ² < 25 + 5·√50.
#[test]
fn node_velocities_are_maxwellian() {
    let mut run = thermal_fluid(1.0, 1e-4, NoiseKind::Gaussian, GhostModes::Zero, 31);
    let mut h = fluctlb::analysis::NormalHistogram::default();
    let sigma = (run.kt_l / run.rho_l).sqrt();
    for _ in 0..60 {
        run.fluid.run(20).unwrap();
        run.fluid.for_each_fluid_node(|v| {
            let (r, j) = v.rho_j();
            for ja in j {
                h.add(ja / r / sigma);
            }
        });
    }
    let chi2 = h.chi2();
    println!("Maxwell histogram: chi2 = {chi2:.1} for 25 degrees of freedom");
    assert!(chi2 < 25.0 + 5.0 * 50f64.sqrt(), "chi2 = {chi2}");
}
