//! Stability detection (docs/physics.md §5): thermal fluctuations above the speed of sound are not
//! instabilities, genuine divergences are caught and named, and Boltzmann numbers that cannot
//! run are refused up front.

use fluctlb::analysis::block_mean_stderr;
use fluctlb::lattice::d3q19::{CS2, Q, W};
use fluctlb::{Error, Fluid, FluidParams};

fn unstable(e: Error) -> (u64, String) {
    match e {
        Error::Unstable { step, reason } => (step, reason),
        other => panic!("expected an instability, got {other:?}"),
    }
}

/// ESPResSo's lb_stats fluid: lattice ρ = 0.10625, k_BT = 6e-4, ν = 0.12, Boltzmann number
/// √(kT/(ρc_s²)) = 0.130. Thermal node speeds |u|² ~ (kT/ρ) χ²₃ pass c_s² = 0.333 for
/// χ²₃ > 59; the old check stopped it at LB step 507. It must run 5000 steps, and
/// equipartition ⟨j²⟩/3 = ρ kT (1 − 1/N) (DSL07; fixed total momentum) must hold within 4 SE.
/// Samples every 10 steps over 4500 steps, SE from 20 blocks (each ≫ the j correlation time);
/// per sample the relative SE is √(2/(3N)) ≈ 2 %, so over 450 samples ≲ 0.2 % (required < 0.5 %).
#[test]
fn lb_stats_fluid_runs_and_is_at_its_temperature() {
    let mut fl = Fluid::new(FluidParams {
        shape: [12, 12, 12],
        agrid: 0.5,
        tau: 0.01,
        density: 0.85,
        viscosity: 2.55,
        kt: 1.5,
        seed: 1,
        ..Default::default()
    })
    .unwrap();
    assert!(
        fl.warnings()[0].contains("Boltzmann number 0.130"),
        "{:?}",
        fl.warnings()
    );
    let lp = fl.lattice().clone();
    let n = fl.fluid_nodes() as f64;
    fl.run(500).unwrap();
    let (mut jj, mut kin) = (Vec::new(), Vec::new());
    for _ in 0..450 {
        fl.run(10).unwrap();
        let mut s = 0.0;
        fl.for_each_fluid_node(|v| {
            let (_, j) = v.rho_j();
            s += j[0] * j[0] + j[1] * j[1] + j[2] * j[2];
        });
        jj.push(s / (3.0 * n));
        kin.push(fl.kinetic_temperature());
    }
    assert_eq!(fl.steps_done(), 5000);
    // Statistical tolerance 4 SE, plus O(Bo²) for the nonlinear (ρuu) terms of the
    // equilibrium, which at Bo = 0.13 are no longer negligible (measured: +0.8 %).
    let bo2 = lp.kt / (lp.rho * CS2);
    let want = lp.rho * lp.kt * (1.0 - 1.0 / n);
    let (m, se) = block_mean_stderr(&jj, 20);
    println!(
        "<j^2>/3 = {m:.6e} ± {se:.1e}, expected {want:.6e} ({:+.2} %, Bo^2 = {bo2:.4})",
        100.0 * (m / want - 1.0)
    );
    // ⟨ρu²⟩ = ⟨j²⟩⟨1/ρ⟩ with independent Gaussian ρ: kT (1 − 1/N)(1 + Bo²) to O(Bo⁴).
    let (k, kse) = block_mean_stderr(&kin, 20);
    let kwant = 1.5 * (1.0 - 1.0 / n) * (1.0 + bo2);
    println!(
        "kinetic kT = {k:.5} ± {kse:.1e}, expected {kwant:.5} ({:+.2} %)",
        100.0 * (k / kwant - 1.0)
    );
    assert!(se < 0.005 * want, "SE {se:e}");
    assert!(
        (m - want).abs() < 4.0 * se + bo2 * want,
        "<j^2>/3 = {m:e} ± {se:e}, expected {want:e}"
    );
    assert!(
        (k - kwant).abs() < 4.0 * kse + bo2 * kwant,
        "kinetic kT {k} ± {kse:e}, expected {kwant}"
    );
}

/// A thermal fluid (Bo = 0.05) under an unbounded body force: the mean flow gains f/ρ = 0.01
/// per step and passes c_s = 0.577 at step ≈ 57; with thermal speeds on top a node is
/// supersonic a little earlier. The run must stop there, naming the step and the cause.
#[test]
fn thermal_fluid_driven_past_mach_one_is_caught() {
    let mut fl = Fluid::new(FluidParams {
        shape: [8, 8, 8],
        kt: 0.05f64.powi(2) * CS2,
        force_density: [0.01, 0.0, 0.0],
        seed: 4,
        ..Default::default()
    })
    .unwrap();
    let (step, reason) = unstable(fl.run(200).unwrap_err());
    println!("{reason}");
    assert!((45..=58).contains(&step), "step {step}: {reason}");
    assert!(reason.starts_with(&format!("LB step {step}: ")), "{reason}");
    assert!(reason.contains("speed of sound"), "{reason}");
}

/// Near the stability limit (ν = 1e-3, γ_s ≈ −0.99) a shear flow of amplitude 0.4 in a thermal
/// fluid (Bo = 0.1) diverges within a few steps (a node far beyond c_s, then a density ≤ 0):
/// caught, with the step, the cause and the node.
#[test]
fn low_viscosity_blow_up_is_caught() {
    let mut fl = Fluid::new(FluidParams {
        shape: [16, 16, 16],
        viscosity: 1e-3,
        kt: 0.1f64.powi(2) * CS2 * 0.99,
        seed: 5,
        ..Default::default()
    })
    .unwrap();
    let k = std::f64::consts::TAU / 16.0;
    fl.set_equilibrium(|_, y, z| {
        (
            1.0,
            [0.4 * (k * z as f64).sin(), 0.4 * (k * y as f64).cos(), 0.0],
        )
    })
    .unwrap();
    let (step, reason) = unstable(fl.run(500).unwrap_err());
    println!("{reason}");
    assert!(step < 100, "step {step}: {reason}");
    assert!(reason.starts_with(&format!("LB step {step}: ")), "{reason}");
    assert!(
        (reason.contains("speed of sound") || reason.contains("density became non-positive"))
            && reason.contains("node ("),
        "{reason}"
    );
}

/// An overflowing velocity is reported as such, at its node, with short numbers (issue 15:
/// it used to read "non-finite or non-positive (minimum 1e0)").
#[test]
fn overflowing_velocity_is_named() {
    let mut fl = Fluid::new(FluidParams {
        shape: [4, 4, 4],
        ..Default::default()
    })
    .unwrap();
    let mut n: [f64; Q] = std::array::from_fn(|i| W[i]);
    n[1] = 1e160; // direction +x
    n[2] = -1e160;
    fl.set_populations_at(1, 2, 3, &n).unwrap();
    let (step, reason) = unstable(fl.step().unwrap_err());
    println!("{reason}");
    assert_eq!(step, 0);
    assert!(
        reason.contains("LB step 0: the velocity overflowed at node (1, 2, 3)")
            && reason.contains("density 8.889e-1, velocity (2.250e160, 0.000e0, 0.000e0)"),
        "{reason}"
    );
}

/// A non-positive density is named with its node and value.
#[test]
fn negative_density_is_named() {
    let mut fl = Fluid::new(FluidParams {
        shape: [4, 4, 4],
        kt: 1e-4,
        ..Default::default()
    })
    .unwrap();
    fl.set_populations_at(2, 0, 1, &std::array::from_fn(|i| -0.5 * W[i]))
        .unwrap();
    let (step, reason) = unstable(fl.step().unwrap_err());
    println!("{reason}");
    assert_eq!(step, 0);
    assert!(
        reason.contains("density became non-positive at node (2, 0, 1) (density -5.000e-1"),
        "{reason}"
    );
}

/// Boltzmann numbers between the warning (0.1) and the refusal (0.25) run: Bo = 0.16 on 16³
/// for 500 steps (it used to stop at once: thermal speeds above c_s). Above 0.25 densities go
/// negative within a few steps, so it is refused up front, naming kT.
#[test]
fn boltzmann_number_warned_runs_refused_cannot() {
    let at = |bo: f64| {
        Fluid::new(FluidParams {
            shape: [16, 16, 16],
            viscosity: 0.12,
            kt: bo * bo * CS2,
            seed: 6,
            ..Default::default()
        })
    };
    let mut fl = at(0.16).unwrap();
    assert!(
        fl.warnings()[0].contains("Boltzmann number 0.160"),
        "{:?}",
        fl.warnings()
    );
    fl.run(500).unwrap();
    assert!(at(0.25).is_ok());
    let e = at(0.3).err().expect("refused").to_string();
    assert!(e.contains("kT = 0.03") && e.contains("0.300 > 0.25"), "{e}");
}
