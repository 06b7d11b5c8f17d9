//! Deterministic hydrodynamics (k_BT = 0): the LB solves Navier–Stokes with the viscosities
//! of D09 eqs. 49–50, and the walls are where they should be.

use fluctlb::analysis::{self, linear_fit};
use fluctlb::lattice::d3q19::CS2;
use fluctlb::{Face, Fluid, FluidParams, GhostModes};

/// Shear-wave decay A(t) = A₀ exp(−ν k² t) (DL09 §5.3) gives back the input ν within 1 % for
/// ν ≤ 1/4, both ghost choices. Lattice 8 × 1 × 64 (the batched kernel path, k = 2π/64); the
/// remaining error is the O(k²) lattice dispersion. The fit skips the first 20 steps, where the
/// non-equilibrium stress builds up from the equilibrium start.
#[test]
fn shear_wave_decay_gives_the_viscosity() {
    for ghosts in [GhostModes::Zero, GhostModes::Trt] {
        for nu in [0.05, 1.0 / 6.0, 0.25] {
            let measured = analysis::shear_wave_decay_viscosity(
                FluidParams {
                    shape: [8, 1, 64],
                    viscosity: nu,
                    ghost_modes: ghosts,
                    ..Default::default()
                },
                1,
            )
            .unwrap();
            let rel = measured / nu - 1.0;
            println!(
                "shear wave {ghosts:?} nu={nu:.4}: measured {measured:.6} ({:+.3} %)",
                100.0 * rel
            );
            assert!(rel.abs() < 0.01, "{ghosts:?} nu={nu}: measured {measured}");
        }
    }
}

/// A standing sound wave from a density perturbation at rest: δρ_k(t) = e^{−Γt}(cos ωt +
/// (Γ/ω) sin ωt), whose extrema lie exactly at t_n = nπ/ω with |δρ_k| = e^{−Γ t_n}. So the
/// extremum times give ω, their logarithms Γ, and c_s = √(ω² + Γ²)/k must be 1/√3 within 1 %,
/// Γ = ½(4ν/3 + ν_b) k² (DL09 eq. 31) within 2 % (the damping is a small quantity; its O(k²)
/// lattice correction is larger in relative terms). Lattice 8 × 1 × 128.
#[test]
fn sound_wave_speed_and_damping() {
    let (nu, nub) = (1.0 / 6.0, 0.3);
    let mut fl = Fluid::new(FluidParams {
        shape: [8, 1, 128],
        viscosity: nu,
        bulk_viscosity: Some(nub),
        ..Default::default()
    })
    .unwrap();
    let nz = 128.0;
    let k = std::f64::consts::TAU / nz;
    let eps = 1e-4;
    fl.set_equilibrium(|_, _, z| (1.0 + eps * (k * (z as f64 + 0.5)).sin(), [0.0; 3]))
        .unwrap();
    let amp = |fl: &Fluid| {
        let d = fl.density_field(); // (nx, ny, nz), z fastest
        let mut s = 0.0;
        for (i, r) in d.iter().enumerate() {
            let z = i % 128;
            s += (r - 1.0) * (k * (z as f64 + 0.5)).sin();
        }
        2.0 * s / d.len() as f64
    };
    let mut series = vec![amp(&fl)];
    let period = std::f64::consts::TAU / (CS2.sqrt() * k);
    let steps = (6.0 * period) as usize;
    for _ in 0..steps {
        fl.step().unwrap();
        series.push(amp(&fl));
    }
    // Extrema by parabolic interpolation through the three samples around each local |max|.
    let (mut te, mut le) = (Vec::new(), Vec::new());
    for i in 1..series.len() - 1 {
        let (a, b, c) = (series[i - 1].abs(), series[i].abs(), series[i + 1].abs());
        if b > a && b >= c && b > 0.05 * eps {
            let d = 0.5 * (a - c) / (a - 2.0 * b + c);
            te.push(i as f64 + d);
            le.push((b - 0.25 * (a - c) * d).ln());
        }
    }
    assert!(te.len() >= 8, "found {} extrema", te.len());
    let idx: Vec<f64> = (0..te.len()).map(|n| n as f64).collect();
    let (_, half_period) = linear_fit(&idx, &te);
    let omega = std::f64::consts::PI / half_period;
    let (_, slope) = linear_fit(&te, &le);
    let gamma = -slope;
    let cs = (omega * omega + gamma * gamma).sqrt() / k;
    let gamma_th = 0.5 * (4.0 * nu / 3.0 + nub) * k * k;
    println!(
        "sound: c_s = {cs:.6} vs {:.6} ({:+.3} %), damping {gamma:.4e} vs {gamma_th:.4e} ({:+.2} %)",
        CS2.sqrt(),
        100.0 * (cs / CS2.sqrt() - 1.0),
        100.0 * (gamma / gamma_th - 1.0)
    );
    assert!((cs / CS2.sqrt() - 1.0).abs() < 0.01);
    assert!((gamma / gamma_th - 1.0).abs() < 0.02);
}

/// Steady Poiseuille flow between halfway bounce-back walls at z = 0 and z = H driven by a body
/// force f: u(z) = f z (H − z) / (2ρν) at the nodes z = ½ … H − ½.
/// * TRT, Λ = 3/16: the bounce-back wall sits exactly halfway, the profile is exact to
///   round-off (Ginzburg & d'Humières 2003); we require 1e-9 of u_max.
/// * Zero ghosts: still an exact parabola of the right curvature (checked to 1e-9), shifted by
///   the TRT bounce-back slip u_s = f (16Λ − 3)/(24 ρ ν) with Λ = (1/λ_e − ½)(1/λ_o − ½) =
///   3ν/2 for λ_o = 1 (Ginzburg & d'Humières 2003: the parabola u = f/(2ρν)[z(H−z) +
///   (16Λ−3)/12]); checked to 1e-6 at two viscosities, where it changes sign.
#[test]
fn poiseuille_profile() {
    let (h, f, rho) = (16usize, 1e-6, 1.3);
    for ghosts in [GhostModes::Trt, GhostModes::Zero] {
        for nu in [1.0 / 6.0, 0.1] {
            let (u, exact) = analysis::poiseuille_profile(FluidParams {
                shape: [8, 2, h],
                density: rho,
                viscosity: nu * rho,
                force_density: [f, 0.0, 0.0],
                ghost_modes: ghosts,
                ..Default::default()
            })
            .unwrap();
            let umax = f * (h * h) as f64 / (8.0 * rho * nu);
            let err: Vec<f64> = (0..h).map(|z| u[z] - exact[z]).collect();
            let max_err = err.iter().fold(0.0f64, |m, e| m.max(e.abs())) / umax;
            // The deviation of a parabola from a parabola of the same curvature is constant.
            let spread = err.iter().fold(f64::MIN, |m, &e| m.max(e))
                - err.iter().fold(f64::MAX, |m, &e| m.min(e));
            println!(
                "Poiseuille {ghosts:?} nu={nu:.4}: max |u - u_exact|/u_max = {max_err:.3e}, \
                 slip {:.4e} (in units of f/(rho nu): {:.5}), non-constant part {:.1e}",
                err[0],
                err[0] * rho * nu / f,
                spread / umax
            );
            assert!(spread / umax < 1e-9, "profile is not an exact parabola");
            match ghosts {
                GhostModes::Trt => assert!(max_err < 1e-9, "TRT: {max_err:e}"),
                GhostModes::Zero => {
                    // Ghosts at γ = 0: Λ = (1/λ_e − ½)·½ = 3ν/2; slip in units of f/(ρν).
                    let lam = 1.5 * nu;
                    let want = (16.0 * lam - 3.0) / 24.0;
                    let got = err[0] * rho * nu / f;
                    assert!((got - want).abs() < 1e-6, "slip {got} vs {want}");
                }
            }
        }
    }
}

/// Couette flow: wall z = H moving with U, wall z = 0 at rest. u(z) = U z / H at the nodes.
/// In the Stokes limit halfway bounce-back reproduces the linear profile exactly with either
/// ghost choice (the second derivative vanishes, so no Λ-dependent slip). At finite U there
/// is the O(u³) error of the second-order LB equilibrium (low-Mach physics, seed §3; measured:
/// relative error ≈ 3.6e-3·U², U in lattice units). We require 1e-8 of U at U = 1e-3 and check
/// that the relative error grows as U² (ratio 4 ± 10 % from U = 1e-3 to 2e-3), so a wall
/// position error (constant relative error, ratio 1) cannot hide in it.
#[test]
fn couette_profile() {
    let h = 12usize;
    for ghosts in [GhostModes::Zero, GhostModes::Trt] {
        let mut errs = Vec::new();
        for uw in [1e-3, 2e-3] {
            let nu = 0.2;
            let mut fl = Fluid::new(FluidParams {
                shape: [8, 1, h],
                viscosity: nu,
                ghost_modes: ghosts,
                ..Default::default()
            })
            .unwrap();
            fl.add_wall(Face::ZHi, [uw, 0.0, 0.0]).unwrap();
            let m0 = fl.total_mass();
            let steps = (40.0 * (h * h) as f64 / (nu * std::f64::consts::PI.powi(2))) as u64;
            fl.run(steps).unwrap();
            let v = fl.velocity_field();
            let mut max_err = 0.0f64;
            for z in 0..h {
                let want = uw * (z as f64 + 0.5) / h as f64;
                max_err = max_err.max((v[3 * z] - want).abs() / uw);
            }
            println!("Couette {ghosts:?} U={uw}: max |u - u_exact|/U = {max_err:.3e}");
            // Mass is conserved with the moving wall (round-off accumulates over the steps).
            assert!((fl.total_mass() / m0 - 1.0).abs() < 1e-12);
            errs.push(max_err);
        }
        assert!(errs[0] < 1e-8, "{ghosts:?}: {:e}", errs[0]);
        let ratio = errs[1] / errs[0];
        assert!(
            (ratio / 4.0 - 1.0).abs() < 0.1,
            "{ghosts:?}: relative error ratio {ratio}"
        );
    }
}

/// The pressure tensor is the physical stress: in a steady Couette flow u_x = U (z + ½)/H its
/// xz component is −η U/(H a) (MD units) at every node, at lattice ν = 0.3 and
/// 0.0144 (γ_s = 0.29 and −0.84). The raw second moment is larger by 2/(1 + γ_s) =
/// (ν + 1/6)/ν (×1.56 and ×12.6). Non-unit a, τ, ρ check the conversion. The flow starts
/// from the exact profile, so it only needs the stress to build up (≪ 1000 steps); the linear
/// profile is exact for the LB, so we require 1e-6 (measured ≤ 3e-8; the issue asks for 1 %).
#[test]
fn pressure_tensor_is_the_viscous_stress() {
    let h = 12usize;
    let (agrid, tau, rho) = (0.5, 0.01, 0.85);
    for nu_l in [0.3, 0.0144] {
        let eta = nu_l * agrid * agrid / tau * rho;
        let uw = 0.01 * agrid / tau; // lattice 0.01
        let mut fl = Fluid::new(FluidParams {
            shape: [4, 1, h],
            agrid,
            tau,
            density: rho,
            viscosity: eta,
            ..Default::default()
        })
        .unwrap();
        fl.add_wall(Face::ZHi, [uw, 0.0, 0.0]).unwrap();
        fl.set_equilibrium(|_, _, z| (rho, [uw * (z as f64 + 0.5) / h as f64, 0.0, 0.0]))
            .unwrap();
        fl.run(1000).unwrap();
        let want = -eta * uw / (h as f64 * agrid);
        let (p, raw) = (fl.pressure_tensor_field(), fl.pressure_tensor_raw_field());
        let mut worst = 0.0f64;
        for z in 0..h {
            let k = 9 * z; // node (0, 0, z); component (x, z) = 3·0 + 2
            worst = worst.max((p[k + 2] / want - 1.0).abs());
            assert!(
                (p[k + 2] - p[k + 6]).abs() < 1e-12 * want.abs(),
                "symmetric"
            );
        }
        let ratio = fl.mean_pressure_tensor_raw()[0][2] / fl.mean_pressure_tensor()[0][2];
        println!(
            "nu={nu_l}: max |P_xz/(-eta du/dz) - 1| = {worst:.2e}, raw/physical = {ratio:.3}, raw at z=0 {:.3e}",
            raw[2]
        );
        assert!(worst < 1e-6, "nu={nu_l}: {worst}");
        let g = (6.0 * nu_l - 1.0) / (6.0 * nu_l + 1.0);
        assert!(
            (ratio / (2.0 / (1.0 + g)) - 1.0).abs() < 0.01,
            "raw/physical {ratio}"
        );
    }
}
