//! The coupling next to walls and solids (issue 10.1; docs/physics.md, "Coupling next to
//! walls"): the stencil ends on the wall plane, so a particle sees the wall's velocity at the
//! wall and the Couette profile in between; the momentum of boundary corners goes to the walls
//! and is counted; the native MD reflects particles at the walls.

use fluctlb::{
    Coupling, CouplingParams, Face, Fluid, FluidParams, GhostModes, NoiseKind, Particles, System,
};

fn at_rest(positions: &[[f64; 3]], velocities: &[[f64; 3]]) -> Vec<[f64; 3]> {
    assert_eq!(positions.len(), velocities.len());
    vec![[0.0; 3]; positions.len()]
}

/// Steady Couette flow between a wall at rest (x = 0) and one moving with U (x = L): halfway
/// bounce-back with the TRT ghost rates puts the walls exactly on the box faces, so the node
/// velocities are U (i + ½)/L to round-off once the transient has decayed (decay time
/// L²/(π²ν) = 61 steps at L = 10, ν = 1/6; 3000 steps leave e⁻⁴⁹) up to the compressibility
/// error ∝ U² (3.6e-9 U at U = 1e-3 in `tests/hydrodynamics.rs`, so ~3e-7 U at U = 0.01; the
/// tolerance is 2e-6 U, the old stencil was off by 0.4 U). A resting particle feels
/// F = Γ u(r), so u_z(r)/U = r/L must hold at every position, including within a/2 of the
/// walls, where the old periodic stencil mixed in the far side (0.59 at x = 9.9, 0.41 at 0.1).
#[test]
fn couette_profile_seen_by_particles_up_to_the_walls() {
    for (axis, lo, hi, shape) in [
        (0, Face::XLo, Face::XHi, [10, 4, 4]),
        (2, Face::ZLo, Face::ZHi, [4, 3, 8]),
    ] {
        let mut fluid = Fluid::new(FluidParams {
            shape,
            viscosity: 1.0 / 6.0,
            ghost_modes: GhostModes::Trt,
            ..Default::default()
        })
        .unwrap();
        let u_wall = 0.01;
        let t = if axis == 2 { 1 } else { 2 }; // the tangential component that moves
        let mut uw = [0.0; 3];
        uw[t] = u_wall;
        fluid.add_wall(lo, [0.0; 3]).unwrap();
        fluid.add_wall(hi, uw).unwrap();
        fluid.run(3000).unwrap();
        let l = shape[axis] as f64;
        let gamma = 0.1;
        let c = Coupling::new(
            &fluid,
            CouplingParams {
                friction: gamma,
                dt: 1.0,
                ..Default::default()
            },
        )
        .unwrap();
        let xs = [l - 0.5, l - 0.1, l, 0.1, 0.0, 0.37, 0.5 * l];
        let pos: Vec<[f64; 3]> = xs
            .iter()
            .map(|&x| {
                let mut r = [1.3, 1.7, 2.2];
                r[axis] = x;
                r
            })
            .collect();
        let vel = vec![[0.0; 3]; pos.len()];
        let mut f = at_rest(&pos, &vel);
        let seen = c.fluid_velocity(&mut fluid, &pos).unwrap();
        c.forces(
            &mut fluid,
            Particles {
                positions: &pos,
                velocities: &vel,
                ids: None,
                friction: None,
                coupled: None,
            },
            &mut f,
        )
        .unwrap();
        for (k, &x) in xs.iter().enumerate() {
            let got = f[k][t] / gamma / u_wall;
            assert!(
                (got - x / l).abs() < 2e-6,
                "axis {axis}, x = {x}: u/U = {got}, Couette {}",
                x / l
            );
            // The coupling's own view of u is the one in the force.
            assert!((seen[k][t] / u_wall - got).abs() < 1e-12);
        }
    }
}

/// Fluid + particles + walls: the total momentum is constant to round-off with particles
/// next to a moving wall and next to a solid obstacle, noise on, k = τ/Δt = 2. The walls take
/// up the bounce-back momentum, the coupling's boundary share and the reflections.
#[test]
fn momentum_with_walls_is_exact_when_the_walls_are_counted() {
    let mut fluid = Fluid::new(FluidParams {
        shape: [6, 5, 8],
        agrid: 1.0,
        tau: 1.0,
        density: 1.0,
        viscosity: 0.2,
        kt: 1e-3,
        seed: 5,
        noise: NoiseKind::Gaussian,
        ..Default::default()
    })
    .unwrap();
    fluid.add_wall(Face::ZLo, [0.0, 0.0, 0.0]).unwrap();
    fluid.add_wall(Face::ZHi, [0.02, 0.0, 0.0]).unwrap();
    let mut mask = vec![false; 6 * 5 * 8];
    mask[2 + 6 * (2 + 5 * 4)] = true;
    fluid.set_solid(mask).unwrap();
    let mut sys = System::new(
        fluid,
        CouplingParams {
            friction: 0.3,
            dt: 0.5,
            seed: 9,
            ..Default::default()
        },
    )
    .unwrap();
    // Next to each wall, inside the solid node's cell, next to it, and in the bulk; fast
    // towards the walls so that they reflect.
    let start = [
        ([1.0, 1.0, 0.2], [0.0, 0.1, -0.6]),
        ([3.0, 2.0, 7.9], [0.1, 0.0, 0.7]),
        ([2.5, 2.5, 4.5], [0.05, 0.0, 0.0]),
        ([3.4, 2.5, 4.5], [-0.05, 0.02, 0.0]),
        ([4.0, 4.0, 3.0], [0.0, 0.0, 0.1]),
    ];
    for (r, v) in start {
        sys.add_particle(0, 1.0, r, v).unwrap();
    }
    let total = |s: &System| {
        let p = s.total_momentum();
        let b = s.fluid().unwrap().boundary_momentum();
        let w = s.wall_momentum();
        [p[0] + b[0] + w[0], p[1] + b[1] + w[1], p[2] + b[2] + w[2]]
    };
    let p0 = total(&sys);
    let mut reflected = false;
    for step in 0..400 {
        sys.step().unwrap();
        let p = total(&sys);
        for a in 0..3 {
            // Scale √(N m kT) + fluid √(V ρ kT) ≈ 0.5; round-off ~1e-15 per step.
            assert!((p[a] - p0[a]).abs() < 1e-12, "step {step}, axis {a}");
        }
        reflected |= sys.wall_momentum()[2] != 0.0;
        for r in &sys.positions {
            assert!(
                (0.0..=8.0).contains(&r[2]),
                "particle left the channel: {r:?}"
            );
        }
    }
    assert!(reflected, "no particle reached a wall");
    assert!(sys.fluid().unwrap().boundary_momentum() != [0.0; 3]);
}

/// The old behaviour: a particle at z = 0.3 moving at −0.5 landed at z = 7.8 (periodic wrap
/// through the wall). Now it is reflected to z = 0.2 with v_z = +0.5.
#[test]
fn native_md_reflects_particles_at_the_walls() {
    let mut fluid = Fluid::new(FluidParams {
        shape: [4, 4, 8],
        ..Default::default()
    })
    .unwrap();
    fluid.add_wall(Face::ZLo, [0.0; 3]).unwrap();
    let mut sys = System::new(
        fluid,
        CouplingParams {
            friction: 1e-9,
            dt: 1.0,
            ..Default::default()
        },
    )
    .unwrap();
    sys.add_particle(0, 1.0, [2.0, 2.0, 0.3], [0.0, 0.0, -0.5])
        .unwrap();
    sys.step().unwrap();
    assert!(
        (sys.positions[0][2] - 0.2).abs() < 1e-6,
        "{:?}",
        sys.positions[0]
    );
    assert!((sys.velocities[0][2] - 0.5).abs() < 1e-6);
    // Positions beyond a wall are refused, naming the particle and the range.
    let e = sys
        .add_particle(0, 1.0, [1.0, 1.0, 8.5], [0.0; 3])
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("particle 1 position z = 8.5") && e.contains("0 <= z <= 8"),
        "{e}"
    );
}

/// Duplicated particle ids would give two particles the same noise: refused, naming both.
#[test]
fn duplicated_ids_are_refused() {
    let mut fluid = Fluid::new(FluidParams {
        shape: [4, 4, 4],
        kt: 1e-3,
        ..Default::default()
    })
    .unwrap();
    let c = Coupling::new(&fluid, CouplingParams::default()).unwrap();
    let pos = [[1.0; 3], [2.0; 3], [3.0; 3]];
    let vel = [[0.0; 3]; 3];
    let mut f = [[0.0; 3]; 3];
    let p = |ids| Particles {
        positions: &pos,
        velocities: &vel,
        ids: Some(ids),
        friction: None,
        coupled: None,
    };
    let before = fluid.pending_momentum();
    let e = c
        .forces(&mut fluid, p(&[7, 3, 7]), &mut f)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("ids[2] = 7") && e.contains("ids[0] is 7 too"),
        "{e}"
    );
    assert_eq!(fluid.pending_momentum(), before, "no half-applied force");
    c.forces(&mut fluid, p(&[7, 3, 8]), &mut f).unwrap();
}
