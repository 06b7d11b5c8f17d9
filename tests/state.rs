//! Checkpoints (src/io/state.rs): a run saved and restored into a freshly built fluid and host
//! coupling continues bitwise; a state of another shape or τ/Δt is refused, changing nothing.

use fluctlb::coupling::HostCoupling;
use fluctlb::io::state;
use fluctlb::{CouplingParams, Fluid, FluidParams, Particles};

fn build(shape: [usize; 3], dt: f64) -> (Fluid, HostCoupling) {
    let fluid = Fluid::new(FluidParams {
        shape,
        tau: 0.02,
        viscosity: 2.0,
        kt: 1.0,
        seed: 4,
        ..Default::default()
    })
    .unwrap();
    let host = HostCoupling::new(
        &fluid,
        CouplingParams {
            friction: 5.0,
            dt,
            seed: 4,
            ..Default::default()
        },
    )
    .unwrap();
    (fluid, host)
}

/// Drive `steps` host steps from `first` with a fixed set of particles moving on straight lines.
fn drive(fluid: &mut Fluid, host: &mut HostCoupling, first: u64, steps: u64) -> Vec<[f64; 3]> {
    let ids: Vec<u64> = (0..12).collect();
    let mut out = vec![[0.0; 3]; 12];
    for s in first..first + steps {
        let x: Vec<[f64; 3]> = (0..12)
            .map(|i| [0.3 * i as f64 + 0.01 * s as f64, 1.0 + 0.2 * i as f64, 2.5])
            .collect();
        let v = vec![[0.1, -0.05, 0.02]; 12];
        host.forces(
            fluid,
            s,
            Particles {
                positions: &x,
                velocities: &v,
                ids: Some(&ids),
                friction: None,
                coupled: None,
            },
            &mut out,
        )
        .unwrap();
    }
    out
}

#[test]
fn restored_run_continues_bitwise() {
    let dir = std::env::temp_dir().join(format!("fluctlb-state-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.state");
    let (mut f1, mut h1) = build([6, 5, 4], 0.01);
    drive(&mut f1, &mut h1, 0, 13); // odd: the state holds an LB step half done
    state::save(&path, &f1, Some(&h1)).unwrap();
    let want = drive(&mut f1, &mut h1, 13, 20);
    let (mut f2, mut h2) = build([6, 5, 4], 0.01);
    state::load(&path, &mut f2, Some(&mut h2)).unwrap();
    assert_eq!(h2.last_step(), Some(12));
    let got = drive(&mut f2, &mut h2, 13, 20);
    assert_eq!(got, want);
    assert_eq!(f2.velocity_field(), f1.velocity_field());
    assert_eq!(f2.steps_done(), f1.steps_done());

    // Another shape, or another tau/dt, is refused and leaves the target untouched.
    let (mut f3, mut h3) = build([6, 5, 5], 0.01);
    let e = state::load(&path, &mut f3, Some(&mut h3))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("shape [6, 5, 4], the fluid has [6, 5, 5]"),
        "{e}"
    );
    let (mut f4, mut h4) = build([6, 5, 4], 0.02);
    let before = f4.velocity_field();
    let e = state::load(&path, &mut f4, Some(&mut h4))
        .unwrap_err()
        .to_string();
    assert!(e.contains("tau/dt = 2, this run has 1"), "{e}");
    assert_eq!(f4.velocity_field(), before);
    assert_eq!(h4.last_step(), None);
    let e = state::load(&dir.join("missing"), &mut f4, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("I/O error"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn truncated_states_say_so_with_the_sizes() {
    let dir = std::env::temp_dir().join(format!("fluctlb-trunc-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let (mut f1, mut h1) = build([4, 4, 4], 0.01);
    drive(&mut f1, &mut h1, 0, 3);
    let bytes = state::to_bytes(&f1, Some(&h1)).unwrap();
    let full = bytes.len();
    // Cut inside the populations (header 44 B, then 8 + 19·64·8 B) and inside the host part.
    for cut in [20, 1000, full - 5] {
        let path = dir.join(format!("cut{cut}.state"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let (mut f2, mut h2) = build([4, 4, 4], 0.01);
        let e = state::load(&path, &mut f2, Some(&mut h2))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("truncated: expected at least")
                && e.contains(&format!("the file has {cut}")),
            "{e}"
        );
        assert!(!e.contains("fill whole buffer"), "{e}");
        let e = state::from_bytes(&bytes[..cut], &mut f2, Some(&mut h2))
            .unwrap_err()
            .to_string();
        assert!(e.contains("truncated"), "{e}");
        assert_eq!(f2.steps_done(), 0, "nothing changed");
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
