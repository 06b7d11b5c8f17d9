//! The particle–fluid coupling (AD99; docs/physics.md §7): exact kernel properties, adjointness of
//! interpolation and spreading, momentum conservation and the particle temperature for
//! k = τ/Δt = 1, 2, 5.

use fluctlb::analysis::block_mean_stderr;
use fluctlb::coupling::NodeVelocities;
use fluctlb::{Coupling, CouplingParams, Fluid, FluidParams, NoiseKind, Particles, System};

fn fluid(shape: [usize; 3], kt: f64, seed: u64) -> Fluid {
    Fluid::new(FluidParams {
        shape,
        agrid: 0.5,
        tau: 0.2,
        density: 8.0,                            // 1 mass unit per node
        viscosity: 8.0 * 0.25 * 0.5 * 0.5 / 0.2, // lattice ν = 1/4
        kt,
        seed,
        ..Default::default()
    })
    .unwrap()
}

/// Particles with positions and velocities only (ids = index, global Γ, all coupled).
fn plain<'a>(positions: &'a [[f64; 3]], velocities: &'a [[f64; 3]]) -> Particles<'a> {
    Particles {
        positions,
        velocities,
        ids: None,
        friction: None,
        coupled: None,
    }
}

fn one(pos: [f64; 3], vel: [f64; 3]) -> ([[f64; 3]; 1], [[f64; 3]; 1]) {
    ([pos], [vel])
}

/// Fluid at rest, k_BT = 0: F = −Γ v exactly, and the fluid receives exactly −F Δt, spread
/// with weights that sum to one (also across the periodic boundary).
#[test]
fn drag_in_a_fluid_at_rest_is_exact() {
    let mut fl = fluid([6, 5, 4], 0.0, 1);
    let c = Coupling::new(
        &fl,
        CouplingParams {
            friction: 2.5,
            dt: 0.05,
            ..Default::default()
        },
    )
    .unwrap();
    for pos in [[1.13, 0.77, 1.51], [0.02, 2.49, 1.99], [2.99, 0.0, 0.6]] {
        let (r, v) = one(pos, [0.3, -0.1, 0.05]);
        let mut f = [[0.0; 3]];
        let before = fl.pending_momentum();
        c.forces(&mut fl, plain(&r, &v), &mut f).unwrap();
        let after = fl.pending_momentum();
        for a in 0..3 {
            assert!((f[0][a] + 2.5 * v[0][a]).abs() < 1e-15, "force {a}");
            assert!(
                (after[a] - before[a] + f[0][a] * 0.05).abs() < 1e-15,
                "spread {a}"
            );
        }
    }
}

/// A particle moving with a uniform flow feels no force.
#[test]
fn co_moving_particle_feels_no_force() {
    let mut fl = fluid([6, 6, 6], 0.0, 1);
    let u0 = [0.04, -0.02, 0.01];
    fl.set_equilibrium(|_, _, _| (8.0, u0)).unwrap();
    let c = Coupling::new(
        &fl,
        CouplingParams {
            friction: 1.0,
            dt: 0.2,
            ..Default::default()
        },
    )
    .unwrap();
    let (r, v) = one([1.7, 0.1, 2.95], u0);
    let mut f = [[1.0; 3]];
    c.forces(&mut fl, plain(&r, &v), &mut f).unwrap();
    assert!(f[0].iter().all(|x| x.abs() < 1e-15), "{:?}", f[0]);
}

/// Adjointness: Σ_nodes u_node · p_node = (−F Δt) · u(R) for the momentum p spread by one
/// particle, with u(R) = v + F/Γ the velocity the particle saw (k_BT = 0 in the coupling, a
/// thermal fluid so that u varies from node to node). Positions include the periodic edges.
#[test]
fn interpolation_and_spreading_are_adjoint() {
    let mut fl = fluid([5, 4, 6], 1e-3, 9);
    fl.run(30).unwrap();
    let c = Coupling::new(
        &fl,
        CouplingParams {
            friction: 1.5,
            dt: 0.1,
            kt: Some(0.0),
            ..Default::default()
        },
    )
    .unwrap();
    let [nx, ny, nz] = fl.shape();
    let u = fl.velocity_field(); // MD units, (nx, ny, nz, 3); no pending force yet
    for (k, pos) in [
        [0.01, 1.2, 2.3],
        [2.49, 1.99, 0.0],
        [1.3, 0.3, 2.999],
        [0.7, 1.6, 1.4],
    ]
    .iter()
    .enumerate()
    {
        let mut fl = fluid([5, 4, 6], 1e-3, 9);
        fl.run(30).unwrap();
        let (r, v) = one(*pos, [0.1 * k as f64, -0.2, 0.3]);
        let mut f = [[0.0; 3]];
        c.forces(&mut fl, plain(&r, &v), &mut f).unwrap();
        let ur: Vec<f64> = (0..3).map(|a| v[0][a] + f[0][a] / 1.5).collect();
        let mut lhs = 0.0;
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    let p = fl.pending_momentum_at(x, y, z);
                    let o = 3 * ((x * ny + y) * nz + z);
                    lhs += (0..3).map(|a| u[o + a] * p[a]).sum::<f64>();
                }
            }
        }
        let rhs: f64 = (0..3).map(|a| -f[0][a] * 0.1 * ur[a]).sum();
        assert!(
            (lhs - rhs).abs() < 1e-15 + 1e-12 * rhs.abs(),
            "position {pos:?}: {lhs} vs {rhs}"
        );
    }
}

fn ideal_gas(k: u64, n: usize, friction: f64, seed: u64) -> System {
    let fl = fluid([12, 12, 12], 1e-2, seed);
    let dt = 0.2 / k as f64;
    let mut s = System::new(
        fl,
        CouplingParams {
            friction,
            dt,
            seed: seed + 100,
            noise: NoiseKind::Gaussian,
            kt: None,
        },
    )
    .unwrap();
    let l = s.box_lengths();
    for i in 0..n {
        let w = |j: u64| {
            fluctlb::rng::open01(
                fluctlb::rng::block(
                    seed,
                    fluctlb::rng::Stream::Particle,
                    999,
                    i as u64,
                    j as u32,
                )[0],
            )
        };
        s.add_particle(0, 1.0, [w(0) * l[0], w(1) * l[1], w(2) * l[2]], [0.0; 3])
            .unwrap();
    }
    s
}

/// Total momentum of fluid + particles is conserved to round-off with thermal noise on both,
/// for k = 1, 2, 5 (relative to the thermal momentum scale √(N m kT)).
#[test]
fn total_momentum_conserved_for_k_1_2_5() {
    for k in [1, 2, 5] {
        let mut s = ideal_gas(k, 200, 0.5, 3);
        let p0 = s.total_momentum();
        let scale = (1728.0f64 * 1e-2).sqrt() * 2.0;
        let mut worst = 0.0f64;
        for step in 0..(100 * k) {
            s.step().unwrap();
            let p = s.total_momentum();
            worst = worst.max((0..3).map(|a| (p[a] - p0[a]).abs()).fold(0.0, f64::max) / scale);
            for a in 0..3 {
                assert!(
                    (p[a] - p0[a]).abs() < 1e-12 * scale,
                    "k={k} step {step} component {a}: {:e}",
                    p[a] - p0[a]
                );
            }
        }
        println!("k={k}: largest momentum drift {worst:.1e} of sqrt(N m kT)");
    }
}

/// Γτ/(ρa³) above 0.3 warns (particle temperature off by ≳ 1 %), above 2 is refused; a time
/// step that does not divide τ is refused.
#[test]
fn friction_and_time_step_checks() {
    let fl = fluid([4, 4, 4], 0.0, 1);
    let c = |friction: f64, dt: f64| {
        Coupling::new(
            &fl,
            CouplingParams {
                friction,
                dt,
                ..Default::default()
            },
        )
    };
    assert!(c(0.2, 0.1).unwrap().warnings().is_empty());
    let warn = c(2.0, 0.1).unwrap(); // Γτ/(ρa³) = 2.0·0.2/1
    assert!(
        warn.warnings()[0].contains("0.400 > 0.3"),
        "{:?}",
        warn.warnings()
    );
    let e = c(11.0, 0.1).unwrap_err().to_string();
    assert!(e.contains("friction = 11") && e.contains("unstable"), "{e}");
    let e = c(0.2, 0.07).unwrap_err().to_string();
    assert!(e.contains("dt = 0.07") && e.contains("whole number"), "{e}");
    assert_eq!(c(0.2, 0.04).unwrap().steps_per_lb(), 5);
}

/// Particle temperature m⟨v_α²⟩ = k_BT from full-step velocities (docs/physics.md §7), within 2 %,
/// for k = 1, 2, 5, with Γτ/(ρa³) = 0.1 (below the 0.3 warning). 300 particles; samples every
/// 2τ (the velocity relaxes in m/Γ = 2τ), 400 samples after 100τ of equilibration; the test
/// also requires the block standard error to be below 0.5 %.
#[test]
fn particle_temperature_for_k_1_2_5() {
    for k in [1u64, 2, 5] {
        let mut s = ideal_gas(k, 300, 0.5, 20 + k);
        s.run(500 * k).unwrap();
        let mut t = Vec::new();
        for _ in 0..400 {
            s.run(10 * k).unwrap();
            t.push(s.particle_temperature());
        }
        let (m, se) = block_mean_stderr(&t, 20);
        println!(
            "particle kT, k={k}: {m:.5e} ± {se:.1e} (input 1e-2, {:+.2} %)",
            100.0 * (m / 1e-2 - 1.0)
        );
        assert!(se < 0.005 * 1e-2, "k={k}: standard error {se:e}");
        assert!(
            (m / 1e-2 - 1.0).abs() < 0.02 && (m - 1e-2).abs() < 4.0 * se + 0.0,
            "k={k}: {m:e} ± {se:e}"
        );
    }
}

/// Per-particle friction and exclusion: F_i = −Γ_i v_i in a fluid at rest; an excluded particle
/// gets no force and gives none to the fluid. Thermal noise keyed by particle id: the forces do
/// not depend on the order in which the particles are passed.
#[test]
fn per_particle_friction_exclusion_and_order_independence() {
    let mut fl = fluid([6, 6, 6], 0.0, 1);
    let c = Coupling::new(
        &fl,
        CouplingParams {
            friction: 1.0,
            dt: 0.2,
            ..Default::default()
        },
    )
    .unwrap();
    let r = [[0.4, 1.1, 2.2], [2.0, 0.3, 1.7], [1.5, 2.5, 0.9]];
    let v = [[0.1, 0.0, 0.0], [0.0, 0.2, 0.0], [0.0, 0.0, -0.3]];
    let g = [0.5, 2.0, 1.0];
    let coupled = [true, true, false];
    let mut f = [[9.0; 3]; 3];
    c.forces(
        &mut fl,
        Particles {
            positions: &r,
            velocities: &v,
            ids: None,
            friction: Some(&g),
            coupled: Some(&coupled),
        },
        &mut f,
    )
    .unwrap();
    for i in 0..3 {
        for a in 0..3 {
            let want = if coupled[i] { -g[i] * v[i][a] } else { 0.0 };
            assert!((f[i][a] - want).abs() < 1e-15, "particle {i}");
        }
    }
    let pend = fl.pending_momentum();
    for a in 0..3 {
        assert!((pend[a] + 0.2 * (f[0][a] + f[1][a])).abs() < 1e-15);
    }
    // Order independence with noise (ids carried along with the particles).
    let mut th = fluid([6, 6, 6], 1e-3, 2);
    th.run(5).unwrap();
    let c = Coupling::new(
        &th,
        CouplingParams {
            friction: 1.0,
            dt: 0.2,
            seed: 3,
            ..Default::default()
        },
    )
    .unwrap();
    let ids = [10u64, 20, 30];
    let mut f1 = [[0.0; 3]; 3];
    c.forces(
        &mut th,
        Particles {
            positions: &r,
            velocities: &v,
            ids: Some(&ids),
            friction: None,
            coupled: None,
        },
        &mut f1,
    )
    .unwrap();
    let perm = [2usize, 0, 1];
    let (rp, vp, ip): (Vec<_>, Vec<_>, Vec<_>) = (
        perm.map(|k| r[k]).to_vec(),
        perm.map(|k| v[k]).to_vec(),
        perm.map(|k| ids[k]).to_vec(),
    );
    let mut f2 = [[0.0; 3]; 3];
    c.forces(
        &mut th,
        Particles {
            positions: &rp,
            velocities: &vp,
            ids: Some(&ip),
            friction: None,
            coupled: None,
        },
        &mut f2,
    )
    .unwrap();
    for (j, &k) in perm.iter().enumerate() {
        assert_eq!(f2[j], f1[k], "particle id {}", ids[k]);
    }
}

/// Maxwell distribution of the particle velocities (k = 1, 2, 5): χ² of 24 bins of
/// v_α √(m/kT) over [−3, 3] plus two tails against the standard normal; samples 40 MD·k steps
/// apart (≫ m/Γ_eff) are independent; accept χ² < 25 + 5√50.
#[test]
fn particle_velocities_are_maxwellian() {
    for k in [1u64, 2, 5] {
        let mut s = ideal_gas(k, 300, 0.5, 40 + k);
        s.run(500 * k).unwrap();
        let mut h = fluctlb::analysis::NormalHistogram::default();
        let sigma = 1e-2f64.sqrt();
        for _ in 0..100 {
            s.run(40 * k).unwrap();
            for v in &s.velocities {
                for &va in v {
                    h.add(va / sigma);
                }
            }
        }
        let chi2 = h.chi2();
        println!("particle Maxwell histogram, k={k}: chi2 = {chi2:.1} (25 dof)");
        assert!(chi2 < 25.0 + 5.0 * 50f64.sqrt(), "k={k}: chi2 = {chi2}");
    }
}

/// For few particles the coupling computes node velocities only at their stencil nodes; the
/// values, and so the forces, must be bitwise those of the full pass — near moving walls, a
/// solid obstacle, with body force, noise and the last step's coupling force field.
#[test]
fn sparse_node_velocities_equal_the_full_pass() {
    use fluctlb::Face;
    let make = || {
        let mut f = Fluid::new(FluidParams {
            shape: [12, 10, 14],
            kt: 1e-4,
            seed: 9,
            force_density: [1e-6, 0.0, 0.0],
            ..Default::default()
        })
        .unwrap();
        f.add_wall(Face::ZLo, [0.0; 3]).unwrap();
        f.add_wall(Face::ZHi, [0.01, 0.0, 0.0]).unwrap();
        let mask = (0..12 * 10 * 14)
            .map(|k| {
                let (x, y, z) = (k % 12, (k / 12) % 10, k / 120);
                let d2 =
                    (x as f64 - 5.5).powi(2) + (y as f64 - 4.5).powi(2) + (z as f64 - 7.0).powi(2);
                d2 < 4.0
            })
            .collect();
        f.set_solid(mask).unwrap();
        f
    };
    let params = CouplingParams {
        friction: 0.3,
        dt: 1.0,
        seed: 4,
        ..Default::default()
    };
    // Many particles (dense path) leave a last-step force field; then few particles (sparse).
    let crowd: Vec<[f64; 3]> = (0..800)
        .map(|i| {
            [
                (i as f64 * 0.61).fract() * 12.0,
                (i as f64 * 0.37).fract() * 10.0,
                1.0 + (i as f64 * 0.13).fract() * 12.0,
            ]
        })
        .collect();
    let few: Vec<[f64; 3]> = crowd[..40].to_vec();
    let v = vec![[1e-3, -2e-3, 5e-4]; 800];
    let run = |precompute: bool| {
        let mut f = make();
        let c = Coupling::new(&f, params.clone()).unwrap();
        let mut out = vec![[0.0; 3]; 800];
        for _ in 0..3 {
            c.forces(&mut f, plain(&crowd, &v), &mut out).unwrap();
            f.step().unwrap();
        }
        if precompute {
            // The full pass (fluid_velocity fills the coupling's cache): the coupling then uses it.
            c.fluid_velocity(&mut f, &[[6.0, 5.0, 7.0]]).unwrap();
        }
        let mut got = vec![[0.0; 3]; 40];
        c.forces(&mut f, plain(&few, &v[..40]), &mut got).unwrap();
        got
    };
    let (sparse, full) = (run(false), run(true));
    assert!(sparse.iter().flatten().any(|&x| x != 0.0));
    assert_eq!(sparse, full);
}

/// A step that follows a full velocity pass computes the next step's node velocities inside
/// its slabs of planes (one per thread); with the pass that completes them they must be
/// bitwise those of a separate pass over the same populations — for any thread count (and so
/// slab split), both precisions, every kernel variant, next to moving walls and a solid,
/// with body force, noise and the last step's per-node forces.
#[test]
fn fused_node_velocities_equal_the_separate_pass() {
    use fluctlb::fluid::simd::KernelVariant;
    use fluctlb::Precision;
    let shape = [12, 10, 14];
    let [nx, ny, nz] = shape;
    let make = |precision: Precision, threads: usize, k: KernelVariant| {
        walled_fluid(precision, 5, threads, k)
    };
    // The per-node forces of step s (every plane, so that f_last matters everywhere).
    let push = |f: &mut Fluid, s: usize| {
        for k in 0..200 {
            let (x, y, z) = ((3 * k + s) % nx, (7 * k) % ny, 1 + (k + 2 * s) % (nz - 2));
            let w = 1e-4 * (1.0 + (k % 5) as f64);
            f.add_node_force(x, y, z, [w, -0.5 * w, 0.25 * w]);
        }
    };
    let steps = 4;
    let variants: Vec<KernelVariant> = KernelVariant::ALL
        .into_iter()
        .filter(|k| k.available())
        .collect();
    for precision in [Precision::F64, Precision::F32] {
        // The separate pass: the velocities are asked for once, after the last step only.
        let separate: Vec<Vec<[f64; 3]>> = (1..=steps)
            .map(|n| {
                let mut f = make(precision, 1, KernelVariant::Portable);
                for s in 0..n {
                    push(&mut f, s);
                    f.step().unwrap();
                }
                NodeVelocities::new().all(&mut f).to_vec()
            })
            .collect();
        for &k in &variants {
            for threads in [1, 2, 3, 5] {
                // Asked for after every step: from the second step on, fused.
                let mut f = make(precision, threads, k);
                let mut nv = NodeVelocities::new();
                for s in 0..steps {
                    push(&mut f, s);
                    f.step().unwrap();
                    let fused = nv.all(&mut f);
                    assert!(fused.iter().flatten().any(|&u| u != 0.0));
                    assert!(
                        fused == &separate[s][..],
                        "{precision:?}, {k:?}, {threads} threads, step {s}"
                    );
                    // As the coupling does after each full pass: the next step fills most.
                    nv.lend(&mut f);
                }
            }
        }
    }
}

/// A thermal 12×10×14 fluid with a body force, a wall at rest at z = 0, a moving wall at the
/// top and a solid sphere (radius 2 about (5.5, 4.5, 7)), on `threads` threads with kernel `k`.
fn walled_fluid(
    precision: fluctlb::Precision,
    seed: u64,
    threads: usize,
    k: fluctlb::fluid::simd::KernelVariant,
) -> Fluid {
    use fluctlb::Face;
    let shape = [12, 10, 14];
    let [nx, ny, nz] = shape;
    let mut f = Fluid::new(FluidParams {
        shape,
        kt: 1e-4,
        seed,
        force_density: [1e-6, 0.0, 0.0],
        precision,
        ..Default::default()
    })
    .unwrap();
    f.set_kernel(k).unwrap();
    f.set_threads(threads).unwrap();
    f.add_wall(Face::ZLo, [0.0; 3]).unwrap();
    f.add_wall(Face::ZHi, [0.01, 0.0, 0.0]).unwrap();
    let mask = (0..nx * ny * nz)
        .map(|k| {
            let (x, y, z) = (k % nx, (k / nx) % ny, k / (nx * ny));
            (x as f64 - 5.5).powi(2) + (y as f64 - 4.5).powi(2) + (z as f64 - 7.0).powi(2) < 4.0
        })
        .collect();
    f.set_solid(mask).unwrap();
    f
}

/// The deposit of −FΔt does not depend on the order of the particles nor on the thread count,
/// bitwise: the same forces (matched by id), the same queued force field, the same momentum
/// handed to the walls and, after the LB step, the same populations — dense and sparse node
/// velocities, next to moving walls and a solid obstacle, and for every kernel variant.
#[test]
fn deposit_is_bitwise_independent_of_particle_order_threads_and_variant() {
    use fluctlb::fluid::simd::KernelVariant;
    let shape = [12, 10, 14];
    let [nx, ny, nz] = shape;
    let make = |threads: usize, k: KernelVariant| {
        let mut f = walled_fluid(fluctlb::Precision::F64, 21, threads, k);
        f.run(2).unwrap();
        f
    };
    let params = CouplingParams {
        friction: 0.3,
        dt: 0.1,
        seed: 5,
        ..Default::default()
    };
    // Ids unique but not in the order of the particles; positions up to both walls.
    let n = 1500;
    let ids: Vec<u64> = (0..n as u64).map(|i| (i * 7919) % 10007 + 3).collect();
    let pos: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            let f = |s: f64| (i as f64 * s).fract();
            [f(0.618) * 12.0, f(0.377) * 10.0, f(0.131) * 14.0]
        })
        .collect();
    let vel: Vec<[f64; 3]> = (0..n)
        .map(|i| [1e-3 * (i % 5) as f64, -2e-3, 5e-4 * (i % 3) as f64])
        .collect();
    // A permutation: reversed, then every other particle swapped with its neighbour.
    let mut perm: Vec<usize> = (0..n).rev().collect();
    for k in (0..n - 1).step_by(2) {
        perm.swap(k, k + 1);
    }
    let run = |order: &[usize], threads: usize, k: KernelVariant, count: usize| {
        let mut f = make(threads, k);
        let c = Coupling::new(&f, params.clone()).unwrap();
        let sel: Vec<usize> = order.iter().copied().filter(|&i| i < count).collect();
        let (p, v, id): (Vec<_>, Vec<_>, Vec<_>) =
            sel.iter().map(|&i| (pos[i], vel[i], ids[i])).collect();
        let mut out = vec![[0.0; 3]; sel.len()];
        let mut forces = vec![[0u64; 3]; count];
        let mut queued = Vec::new();
        for _ in 0..3 {
            c.forces(
                &mut f,
                Particles {
                    positions: &p,
                    velocities: &v,
                    ids: Some(&id),
                    friction: None,
                    coupled: None,
                },
                &mut out,
            )
            .unwrap();
            for (j, &i) in sel.iter().enumerate() {
                forces[i] = out[j].map(f64::to_bits);
            }
            for z in 0..nz {
                for y in 0..ny {
                    for x in 0..nx {
                        queued.extend(f.pending_momentum_at(x, y, z).map(f64::to_bits));
                    }
                }
            }
            queued.extend(f.boundary_momentum().map(f64::to_bits));
            f.step().unwrap();
        }
        let mut pops = Vec::new();
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    pops.extend(f.populations_at(x, y, z).map(f64::to_bits));
                }
            }
        }
        assert!(forces.iter().flatten().any(|&b| f64::from_bits(b) != 0.0));
        (forces, queued, pops)
    };
    let identity: Vec<usize> = (0..n).collect();
    let portable = KernelVariant::Portable;
    // 1500 particles: every node velocity in one pass; 40: only at the stencil nodes.
    for count in [n, 40] {
        let want = run(&identity, 1, portable, count);
        for k in KernelVariant::ALL.into_iter().filter(|k| k.available()) {
            for threads in [1, 2] {
                for order in [&identity, &perm] {
                    let got = run(order, threads, k, count);
                    let what = format!("{count} particles, {threads} threads, {k:?}");
                    assert!(got.0 == want.0, "forces differ: {what}");
                    assert!(got.1 == want.1, "queued momentum differs: {what}");
                    assert!(got.2 == want.2, "populations differ: {what}");
                }
            }
        }
    }
}
