//! `Coupling::node_load`: the per-node sum Σ_i w_i Γ_i τ/(ρa³) that the LAMMPS fix checks at
//! setup (exact values for simple placements).

use fluctlb::{Coupling, CouplingParams, Fluid, FluidParams};

fn setup() -> (Fluid, Coupling) {
    let fluid = Fluid::new(FluidParams {
        shape: [6, 6, 6],
        agrid: 0.5,
        tau: 0.2,
        density: 8.0, // ρa³ = 1
        viscosity: 8.0 * 0.25 * 0.5 * 0.5 / 0.2,
        ..Default::default()
    })
    .unwrap();
    let c = Coupling::new(
        &fluid,
        CouplingParams {
            friction: 2.0, // Γτ/(ρa³) = 0.4
            dt: 0.2,
            ..Default::default()
        },
    )
    .unwrap();
    (fluid, c)
}

#[test]
fn node_load_sums_weights_times_friction() {
    let (fluid, c) = setup();
    // One particle on the centre of node (2, 3, 1): its full Γτ/(ρa³) there.
    let on = [[1.25, 1.75, 0.75]];
    let l = c.node_load(&fluid, &on, None).unwrap();
    assert!((l.max - 0.4).abs() < 1e-12 && l.node == [2, 3, 1] && l.particles == 1);
    // At a cell centre: 1/8 on each of 8 nodes.
    let l = c.node_load(&fluid, &[[1.5, 1.5, 1.5]], None).unwrap();
    assert!((l.max - 0.05).abs() < 1e-12 && l.particles == 1);
    // 27 on one node: 27 × 0.4; per-particle frictions count with their own Γ; periodic images
    // (x + L) land on the same node.
    let many = vec![[1.25 + 3.0, 1.75, 0.75]; 27];
    let l = c.node_load(&fluid, &many, None).unwrap();
    assert!((l.max - 10.8).abs() < 1e-9 && l.node == [2, 3, 1] && l.particles == 27);
    let g: Vec<f64> = (0..27).map(|i| if i < 10 { 1.0 } else { 0.0 }).collect();
    let l = c.node_load(&fluid, &many, Some(&g)).unwrap();
    assert!((l.max - 10.0 * 0.2).abs() < 1e-9);
    // No particles: load 0; bad input refused.
    assert_eq!(c.node_load(&fluid, &[], None).unwrap().max, 0.0);
    assert!(c.node_load(&fluid, &[[f64::NAN, 0.0, 0.0]], None).is_err());
    assert!(c.node_load(&fluid, &on, Some(&[1.0, 2.0])).is_err());
}
