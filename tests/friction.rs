//! Friction of a point particle in the LB fluid (AD99; D09 eq. 51; docs/physics.md §7).
//!
//! * Bare friction: at the first step after a kick the force is −Γ (v − u(R)) exactly.
//! * Effective friction of a dragged particle in a periodic box of edge L:
//!   1/Γ_eff(L) = 1/Γ + 1/(g η a) − 2.837297/(6πηL). We drag one particle with a constant force
//!   F (and the opposite force spread uniformly over the fluid, so the total force is zero), take
//!   the steady velocity relative to the mean fluid velocity, v_rel = F/Γ_eff(L), solve for g at
//!   L = 8, 16, 32 and require the three values to agree within 1 %.
//!
//! g depends on which fluid velocity the particle sees: with u = (j + (f_body + f_last)/2)/ρ
//! (the convention of `coupling`, which gives the right particle temperature) we measure
//! g ≈ 8.6 at ν = 1/6 and Γ = 1 on a node line; seeing j/ρ alone gives g ≈ 16.2, the value
//! usually quoted (16–23) for ESPResSo-like couplings.

use fluctlb::{CouplingParams, Fluid, FluidParams, System};

const NU: f64 = 1.0 / 6.0;
const GAMMA: f64 = 1.0;

fn drag(l: usize, force: f64) -> f64 {
    let p = FluidParams {
        shape: [l, l, l],
        viscosity: NU,
        ..Default::default()
    };
    let c = CouplingParams {
        friction: GAMMA,
        dt: 1.0,
        ..Default::default()
    };
    fluctlb::analysis::drag_mobility(&p, &c, 10.0, force).unwrap()
}

#[test]
fn bare_friction_at_the_first_step() {
    let fl = Fluid::new(FluidParams {
        shape: [8, 8, 8],
        viscosity: NU,
        ..Default::default()
    })
    .unwrap();
    let mut s = System::new(
        fl,
        CouplingParams {
            friction: GAMMA,
            dt: 0.5,
            ..Default::default()
        },
    )
    .unwrap();
    s.add_particle(0, 10.0, [3.3, 4.1, 2.7], [0.02, -0.01, 0.005])
        .unwrap();
    let v_half = {
        // The first half kick has no force yet: v(Δt/2) = v(0).
        s.velocities[0]
    };
    s.step().unwrap();
    // After the step v = v_half + Δt/2m F, so F = (v − v_half)·2m/Δt; the fluid was at rest.
    for a in 0..3 {
        let f = (s.velocities[0][a] - v_half[a]) * 2.0 * 10.0 / 0.5;
        assert!(
            (f / v_half[a] + GAMMA).abs() < 1e-12,
            "component {a}: F/v = {}",
            f / v_half[a]
        );
    }
}

#[test]
fn effective_friction_g_is_independent_of_l() {
    let eta = NU; // ρ = 1
    let mut gs = Vec::new();
    for l in [8usize, 16, 32] {
        let mobility = drag(l, 0.02);
        let g = fluctlb::analysis::fitted_g(mobility, GAMMA, eta, 1.0, l as f64);
        println!("L = {l}: 1/Gamma_eff = {mobility:.6}, g = {g:.4}");
        gs.push(g);
    }
    let mean = gs.iter().sum::<f64>() / 3.0;
    for (g, l) in gs.iter().zip([8, 16, 32]) {
        assert!(
            (g / mean - 1.0).abs() < 0.01,
            "L = {l}: g = {g} vs mean {mean}"
        );
    }
    println!("g = {mean:.3} (nu = 1/6, Gamma = {GAMMA}, path along a node line)");
}

/// `effective_friction` (pinned particle, positions over the cell): on a node line
/// (offsets δy = δz = 0, averaged over δx) it must agree with the dragged particle above
/// (g ≈ 8.6; both deterministic, so the 3 % tolerance covers the difference between a pinned
/// and a slowly moving particle and the x sampling, not noise); the cell average lies between
/// the node-line value and the largest; and the result does not depend on the box (8 vs 12
/// nodes, 1 % as above). Measured: node line 8.53 vs dragged 8.59; cell average g = 13.8
/// (10.9 to 17.2 over the 4³ offsets, mobility spread 4 %).
#[test]
fn effective_friction_function_matches_the_drag_and_is_box_independent() {
    use fluctlb::coupling::{effective_friction, FrictionScan};
    let p = FluidParams {
        viscosity: NU,
        ..Default::default()
    };
    let c = CouplingParams {
        friction: GAMMA,
        dt: 1.0,
        ..Default::default()
    };
    let t0 = std::time::Instant::now();
    let e8 = effective_friction(&p, &c, FrictionScan::default()).unwrap();
    println!(
        "g mean {:.3}, min {:.3}, max {:.3}, mobility spread {:.3} ({:.1} s)",
        e8.g_mean,
        e8.g_min,
        e8.g_max,
        e8.mobility_spread,
        t0.elapsed().as_secs_f64()
    );
    // On a node line (δy = δz = 0), the x offsets a dragged particle passes through.
    let pinned = CouplingParams {
        kt: Some(0.0),
        ..c.clone()
    };
    let line_p = FluidParams {
        shape: [8; 3],
        ..p.clone()
    };
    let line: Vec<f64> = (0..8)
        .map(|k| {
            let d = [(k as f64 + 0.5) / 8.0, 0.0, 0.0];
            fluctlb::coupling::effective::mobility_at(&line_p, &pinned, d).unwrap()
        })
        .collect();
    let hasimoto = fluctlb::analysis::HASIMOTO / (6.0 * std::f64::consts::PI * NU * 8.0);
    let mu_line = line.iter().sum::<f64>() / line.len() as f64 + hasimoto;
    let g_line = 1.0 / (NU * (mu_line - 1.0 / GAMMA));
    let g_drag = fluctlb::analysis::fitted_g(drag(16, 0.02), GAMMA, NU, 1.0, 16.0);
    println!("g near a node line {g_line:.3}, dragged {g_drag:.3}");
    assert!((g_line / g_drag - 1.0).abs() < 0.03, "{g_line} vs {g_drag}");
    // A node line is where a point particle is most mobile (smallest g).
    assert!(g_line < e8.g_mean, "{g_line} vs mean {}", e8.g_mean);
    assert!(e8.g_min < e8.g_mean && e8.g_mean < e8.g_max);
    let scan = |box_nodes| {
        effective_friction(
            &p,
            &c,
            FrictionScan {
                box_nodes,
                per_axis: 2,
            },
        )
        .unwrap()
        .g_mean
    };
    let (g8, g12) = (scan(8), scan(12));
    assert!(
        (g12 / g8 - 1.0).abs() < 0.01,
        "L = 12: {g12} vs L = 8: {g8}"
    );
}
