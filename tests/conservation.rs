//! Exact properties of the stream–collide step: conservation of mass and momentum (to
//! round-off, 1e-12 relative), streaming of a single population, uniform flow.

use fluctlb::fluid::collision::{collide, Relaxation};
use fluctlb::lattice::d3q19::{C, Q, W};
use fluctlb::{Face, Fluid, FluidParams, GhostModes, NoiseKind};

fn thermal(shape: [usize; 3], noise: NoiseKind) -> FluidParams {
    FluidParams {
        shape,
        density: 1.7,
        viscosity: 0.2,
        bulk_viscosity: Some(0.35),
        kt: 1e-3,
        seed: 3,
        noise,
        ..Default::default()
    }
}

fn rel_err(a: f64, b: f64, scale: f64) -> f64 {
    (a - b).abs() / scale
}

/// Periodic box with noise and a body force: mass exactly constant, momentum grows by exactly
/// the applied force each step, P(t) = P(0) + t·V·f (reported momentum includes f/2 at both
/// ends, docs/physics.md §4). Checked every step for 200 steps, both noise kinds, lanes + remainder
/// (nx = 13).
#[test]
fn periodic_mass_and_momentum_with_noise_and_force() {
    for noise in [NoiseKind::Gaussian, NoiseKind::Uniform] {
        let f = [2e-5, -1e-5, 3e-5];
        let mut fluid = Fluid::new(FluidParams {
            force_density: f,
            ..thermal([13, 6, 5], noise)
        })
        .unwrap();
        let nodes = (13 * 6 * 5) as f64;
        let m0 = fluid.total_mass();
        let p0 = fluid.total_momentum();
        for t in 1..=200 {
            fluid.step().unwrap();
            assert!(
                rel_err(fluid.total_mass(), m0, m0) < 1e-12,
                "mass at step {t}"
            );
            let p = fluid.total_momentum();
            for a in 0..3 {
                let want = p0[a] + t as f64 * nodes * f[a];
                // Scale: thermal momentum per node √(ρ kT) summed over nodes.
                let scale = nodes * (1.7e-3f64).sqrt();
                assert!(
                    rel_err(p[a], want, scale) < 1e-12,
                    "momentum {a} at step {t}"
                );
            }
        }
    }
}

/// Walls on z, a moving wall, a solid sphere, noise and a body force: total fluid mass
/// stays exactly constant (tangential walls exchange momentum, never mass).
#[test]
fn mass_conserved_with_walls_solids_and_noise() {
    for ghosts in [GhostModes::Zero, GhostModes::Trt] {
        let shape = [16, 10, 12];
        let mut fluid = Fluid::new(FluidParams {
            force_density: [1e-6, 0.0, 0.0],
            ghost_modes: ghosts,
            ..thermal(shape, NoiseKind::Gaussian)
        })
        .unwrap();
        fluid.add_wall(Face::ZLo, [0.0; 3]).unwrap();
        fluid.add_wall(Face::ZHi, [0.01, 0.0, 0.0]).unwrap();
        let mut mask = vec![false; 16 * 10 * 12];
        for z in 0..12 {
            for y in 0..10 {
                for x in 0..16 {
                    let d2 = (x as f64 - 7.5).powi(2)
                        + (y as f64 - 4.5).powi(2)
                        + (z as f64 - 5.5).powi(2);
                    mask[x + 16 * (y + 10 * z)] = d2 < 9.0;
                }
            }
        }
        fluid.set_solid(mask).unwrap();
        let m0 = fluid.total_mass();
        for t in 1..=300 {
            fluid.step().unwrap();
            assert!(
                rel_err(fluid.total_mass(), m0, m0) < 1e-12,
                "{ghosts:?} step {t}"
            );
        }
    }
}

/// A force put on one node adds exactly that momentum to the fluid in the next step.
#[test]
fn node_force_adds_its_momentum() {
    let mut fluid = Fluid::new(thermal([8, 8, 8], NoiseKind::Uniform)).unwrap();
    fluid.step().unwrap();
    let before = fluid.total_momentum();
    fluid.add_node_force(3, 4, 5, [1e-3, 2e-3, -1e-3]);
    // Reported momentum counts half of the pending force (docs/physics.md §4).
    let mid = fluid.total_momentum();
    fluid.step().unwrap();
    let after = fluid.total_momentum();
    let f = [1e-3, 2e-3, -1e-3];
    for a in 0..3 {
        assert!((mid[a] - before[a] - 0.5 * f[a]).abs() < 1e-14);
        assert!((after[a] - before[a] - f[a]).abs() < 1e-14);
    }
}

/// Streaming: the post-collision populations of a perturbed node arrive at x + c_i, and every
/// other node keeps the rest state. The collision output is computed independently with the
/// public `collide`.
#[test]
fn single_perturbed_node_streams_to_its_neighbours() {
    let p = FluidParams {
        shape: [9, 8, 7],
        viscosity: 0.13,
        ..Default::default()
    };
    let mut fluid = Fluid::new(p.clone()).unwrap();
    let (lp, _) = p.to_lattice().unwrap();
    let x0 = [0usize, 7, 3]; // on the x and y faces, so the periodic wrap is exercised
    let mut n = fluid.populations_at(x0[0], x0[1], x0[2]);
    n[7] += 0.01; // a displaced population in direction NE
    n[2] += 0.004;
    fluid.set_populations_at(x0[0], x0[1], x0[2], &n).unwrap();
    let (post, _, _) = collide(&n, [0.0; 3], &Relaxation::new(&lp), None);
    fluid.step().unwrap();
    let [nx, ny, nz] = p.shape;
    let mut arrived = vec![[false; Q]; nx * ny * nz];
    for (i, c) in C.iter().enumerate() {
        let t = [
            (x0[0] as i32 + c[0]).rem_euclid(nx as i32) as usize,
            (x0[1] as i32 + c[1]).rem_euclid(ny as i32) as usize,
            (x0[2] as i32 + c[2]).rem_euclid(nz as i32) as usize,
        ];
        let got = fluid.populations_at(t[0], t[1], t[2])[i];
        assert!((got - post[i]).abs() < 1e-16, "direction {i} at {t:?}");
        arrived[t[0] + nx * (t[1] + ny * t[2])][i] = true;
    }
    for z in 0..nz {
        for y in 0..ny {
            for x in 0..nx {
                let n = fluid.populations_at(x, y, z);
                for i in 0..Q {
                    if !arrived[x + nx * (y + ny * z)][i] {
                        assert!((n[i] - W[i]).abs() < 1e-16, "({x},{y},{z}) dir {i}");
                    }
                }
            }
        }
    }
}

/// A uniform flow is an exact steady state of the periodic LB: after 100 steps every node still
/// has the initial velocity to round-off.
#[test]
fn uniform_flow_stays_uniform() {
    let mut fluid = Fluid::new(FluidParams {
        shape: [12, 5, 7],
        density: 0.9,
        viscosity: 0.07,
        ghost_modes: GhostModes::Trt,
        ..Default::default()
    })
    .unwrap();
    let u0 = [0.03, -0.02, 0.01];
    fluid.set_equilibrium(|_, _, _| (0.9, u0)).unwrap();
    fluid.run(100).unwrap();
    let v = fluid.velocity_field();
    for (k, &vk) in v.iter().enumerate() {
        assert!((vk - u0[k % 3]).abs() < 1e-14, "component {k}: {vk}");
    }
}

/// Mass has no systematic drift in a long thermal run (issue 10.5). Before the collision set
/// the rest population to ρ − Σ others, the back transform lost 2⁻⁵⁴ ≈ 5.6e-17 of the mass
/// per step, always downwards: −1.1e-12 after 2·10⁴ steps. Now each node's stored values sum
/// to its ρ up to the unbiased round-off of one 18-term sum and one ρ sum (~ε each), a random
/// walk: relative drift ~ ε √(T/N) = 1.1e-16 · √(2e4/512) ≈ 7e-16 after T = 2·10⁴ steps of
/// N = 512 nodes, below the round-off of `total_mass` itself (~ε√(19N) ≈ 1e-14; measured
/// +5e-15). The bound 1e-13 is ten times that and 1/11 of the old drift.
#[test]
fn thermal_mass_has_no_systematic_drift() {
    for noise in [NoiseKind::Gaussian, NoiseKind::Uniform] {
        let mut fluid = Fluid::new(thermal([8, 8, 8], noise)).unwrap();
        let m0 = fluid.total_mass();
        fluid.run(20_000).unwrap();
        let drift = fluid.total_mass() / m0 - 1.0;
        eprintln!("{noise:?}: relative mass drift after 2e4 steps {drift:e}");
        assert!(
            drift.abs() < 1e-13,
            "{noise:?}: relative mass drift {drift:e}"
        );
    }
}

/// Walls take up momentum by bounce-back, counted in `boundary_momentum`: fluid + walls is
/// constant to round-off in a channel with a moving wall, noise, a body force balanced by the
/// walls, and a solid obstacle (the body force adds V·f per step, accounted for).
#[test]
fn fluid_plus_boundary_momentum_is_conserved() {
    let f = [0.0, 2e-6, 1e-6];
    let mut fluid = Fluid::new(FluidParams {
        force_density: f,
        ..thermal([10, 6, 7], NoiseKind::Gaussian)
    })
    .unwrap();
    fluid.add_wall(Face::XLo, [0.0, 0.0, 0.0]).unwrap();
    fluid.add_wall(Face::XHi, [0.0, 0.0, 0.02]).unwrap();
    let mut mask = vec![false; 10 * 6 * 7];
    mask[3 + 10 * (2 + 6 * 3)] = true;
    mask[4 + 10 * (2 + 6 * 3)] = true;
    fluid.set_solid(mask).unwrap();
    let total = |fl: &Fluid| {
        let (p, b) = (fl.total_momentum(), fl.boundary_momentum());
        [p[0] + b[0], p[1] + b[1], p[2] + b[2]]
    };
    let fluid_nodes = fluid.fluid_nodes() as f64;
    let p0 = total(&fluid);
    let mut moved = 0.0;
    for t in 1..=300 {
        fluid.step().unwrap();
        let p = total(&fluid);
        for a in 0..3 {
            let want = p0[a] + t as f64 * fluid_nodes * f[a];
            let scale = fluid_nodes * (1.7e-3f64).sqrt();
            assert!(
                rel_err(p[a], want, scale) < 1e-12,
                "momentum {a} at step {t}: {} vs {want}",
                p[a]
            );
        }
        moved = fluid.boundary_momentum()[2];
    }
    // The moving wall drags the fluid: the walls really exchanged momentum.
    assert!(moved.abs() > 1e-3, "boundary momentum z {moved}");
}
