//! Every rejected parameter gives a typed error whose message names the parameter, the value
//! and the valid range; unstable runs stop with an error that names the step.

use fluctlb::{Error, Face, Fluid, FluidParams};

fn err(p: FluidParams) -> String {
    match Fluid::new(p) {
        Ok(_) => panic!("accepted"),
        Err(e) => {
            assert!(matches!(e, Error::InvalidParameter { .. }), "{e:?}");
            e.to_string()
        }
    }
}

fn contains_all(msg: &str, parts: &[&str]) {
    for p in parts {
        assert!(msg.contains(p), "message {msg:?} lacks {p:?}");
    }
}

#[test]
fn each_parameter_is_checked() {
    let d = FluidParams::default;
    contains_all(
        &err(FluidParams { agrid: 0.0, ..d() }),
        &["agrid = 0", "> 0"],
    );
    contains_all(&err(FluidParams { tau: -1.0, ..d() }), &["tau = -1", "> 0"]);
    contains_all(
        &err(FluidParams {
            density: f64::NAN,
            ..d()
        }),
        &["density = NaN", "> 0"],
    );
    contains_all(
        &err(FluidParams {
            viscosity: 0.0,
            ..d()
        }),
        &["viscosity = 0", "> 0"],
    );
    contains_all(
        &err(FluidParams {
            bulk_viscosity: Some(-0.1),
            ..d()
        }),
        &["bulk_viscosity = -0.1", "> 0"],
    );
    contains_all(
        &err(FluidParams { kt: -1e-3, ..d() }),
        &["kT = -0.001", ">= 0"],
    );
    contains_all(
        &err(FluidParams {
            shape: [4, 0, 4],
            ..d()
        }),
        &["shape[y] = 0", "at least 1"],
    );
    contains_all(
        &err(FluidParams {
            force_density: [0.0, f64::INFINITY, 0.0],
            ..d()
        }),
        &["force_density[y] = inf", "finite"],
    );
    // A viscosity so small that γ_s rounds to −1.
    contains_all(
        &err(FluidParams {
            viscosity: 1e-18,
            ..d()
        }),
        &["viscosity = 1e-18", "(-1, 1)"],
    );
    // Thermal fluctuations of 100 % per node.
    contains_all(
        &err(FluidParams { kt: 0.4, ..d() }),
        &["kT = 0.4", "Boltzmann number"],
    );
}

#[test]
fn mach_number_of_driven_flows_is_checked() {
    // Poiseuille u_max = f H²/(8 ρ ν) = 1e-3 · 256 / (8/6) = 0.19 → Ma 0.33: warned.
    let mut fl = Fluid::new(FluidParams {
        force_density: [1e-3, 0.0, 0.0],
        ..Default::default()
    })
    .unwrap();
    assert!(fl.warnings().iter().any(|w| w.contains("without bound")));
    fl.add_wall(Face::ZLo, [0.0; 3]).unwrap();
    assert!(
        fl.warnings().iter().any(|w| w.contains("Mach number 0.33")),
        "{:?}",
        fl.warnings()
    );
    // Twice the force and walls twice as far: Ma 2.7, refused.
    let mut fl = Fluid::new(FluidParams {
        shape: [4, 4, 32],
        force_density: [2e-3, 0.0, 0.0],
        ..Default::default()
    })
    .unwrap();
    let e = fl.add_wall(Face::ZLo, [0.0; 3]).unwrap_err().to_string();
    contains_all(&e, &["force_density", "Mach number", "below Mach 0.5"]);
    // A wall faster than Mach 0.5.
    let mut fl = Fluid::new(FluidParams::default()).unwrap();
    let e = fl
        .add_wall(Face::ZHi, [0.4, 0.0, 0.0])
        .unwrap_err()
        .to_string();
    contains_all(&e, &["wall zhi velocity", "Mach number 0.693"]);
    // A wall moving through itself.
    let e = fl
        .add_wall(Face::XLo, [0.1, 0.0, 0.0])
        .unwrap_err()
        .to_string();
    contains_all(&e, &["wall xlo velocity", "tangential"]);
}

#[test]
fn choices_and_masks_are_checked() {
    let e = Face::parse("top").unwrap_err().to_string();
    contains_all(&e, &["face = top", "zhi"]);
    let mut fl = Fluid::new(FluidParams::default()).unwrap();
    let e = fl.set_solid(vec![false; 7]).unwrap_err().to_string();
    contains_all(&e, &["solid mask length = 7", "4096"]);
    let e = fl.set_solid(vec![true; 4096]).unwrap_err().to_string();
    contains_all(&e, &["at least one fluid node"]);
    let e = fl
        .set_equilibrium(|_, _, _| (-1.0, [0.0; 3]))
        .unwrap_err()
        .to_string();
    contains_all(
        &e,
        &["initial state at node (0, 0, 0)", "density must be > 0"],
    );
}

#[test]
fn unstable_run_names_the_step() {
    // An unbounded body force accelerates the fluid by f/ρ per step: 0.05 per step passes the
    // speed of sound 0.577 within 12 steps.
    let mut fl = Fluid::new(FluidParams {
        shape: [4, 4, 4],
        force_density: [0.05, 0.0, 0.0],
        ..Default::default()
    })
    .unwrap();
    let e = fl.run(100).unwrap_err();
    match &e {
        Error::Unstable { step, reason } => {
            assert!(*step >= 10 && *step <= 12, "step {step}");
            assert!(reason.contains("speed of sound"), "{reason}");
        }
        other => panic!("{other:?}"),
    }
    assert!(e.to_string().contains("unstable at LB step"), "{e}");
}

#[test]
fn huge_legal_shape_is_an_error_not_an_abort() {
    // 6.4e10 nodes < MAX_NODES = 2^40, but 304 B per node = 19.5 TB: refused up front.
    let msg = err(FluidParams {
        shape: [4000, 4000, 4000],
        ..FluidParams::default()
    });
    contains_all(
        &msg,
        &["shape = [4000, 4000, 4000]", "needs 19.5 TB", "populations"],
    );
}

#[test]
fn messages_keep_floats_short_and_blame_the_right_parameter() {
    let d = FluidParams::default;
    let e = err(FluidParams {
        viscosity: -1e308,
        ..d()
    });
    contains_all(&e, &["viscosity = -1e308", "> 0"]);
    assert!(e.len() < 120, "{e}");
    // A tiny agrid makes the lattice viscosity huge: the message names the combination and
    // agrid's value, not viscosity alone.
    let e = err(FluidParams {
        agrid: 1e-200,
        ..d()
    });
    contains_all(
        &e,
        &[
            "viscosity*tau/(density*agrid^2) = ",
            "agrid = 1e-200",
            "(-1, 1)",
        ],
    );
    assert!(e.len() < 300, "{e}");
    let e = err(FluidParams { tau: 1e300, ..d() });
    contains_all(&e, &["tau = 1e300"]);
}

#[test]
fn overlapping_wca_particles_are_named() {
    use fluctlb::md::forces::PairPotential;
    let mut s = fluctlb::System::langevin([8.0; 3], 0.01, 1.0, 1.0, 1).unwrap();
    for x in [1.0, 1.5, 1.6] {
        s.add_particle(0, 1.0, [x, 2.0, 2.0], [0.0; 3]).unwrap();
    }
    s.set_pair(PairPotential::wca(1.0, 1.0)).unwrap();
    let e = s.step().unwrap_err();
    assert!(matches!(e, Error::InvalidParameter { .. }), "{e:?}");
    // The closest pair is named, with its distance.
    contains_all(
        &e.to_string(),
        &[
            "positions = particles 1 and 2 at distance 1.0000e-1",
            "overlap",
            "sigma/2 = 0.5",
        ],
    );
    assert_eq!(s.steps_done(), 0, "nothing moved");
}
