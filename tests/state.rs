//! Checkpoints (src/io/state.rs): a run saved and restored into a freshly built fluid and host
//! coupling continues bitwise; a state of another shape, τ/Δt or parameter, a truncated,
//! corrupted, over-long or version-1 file is refused, changing nothing; a killed save leaves
//! the previous checkpoint intact.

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
    // Cut after the length field (20 B), inside the populations and inside the host part.
    for cut in [20, 1000, full - 5] {
        let path = dir.join(format!("cut{cut}.state"));
        std::fs::write(&path, &bytes[..cut]).unwrap();
        let (mut f2, mut h2) = build([4, 4, 4], 0.01);
        let e = state::load(&path, &mut f2, Some(&mut h2))
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("truncated: expected") && e.contains(&format!("the file has {cut}")),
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

fn fluid(p: FluidParams) -> Fluid {
    Fluid::new(p).unwrap()
}

fn base() -> FluidParams {
    FluidParams {
        shape: [4, 3, 5],
        tau: 0.02,
        viscosity: 2.0,
        kt: 1.0,
        seed: 4,
        ..Default::default()
    }
}

/// FNV-1a 64 (the checksum of the format), to forge files whose only fault is the one tested.
fn fnv1a(bytes: &[u8]) -> u64 {
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for &b in bytes {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn reseal(b: &mut [u8]) {
    let n = b.len() - 8;
    let sum = fnv1a(&b[..n]);
    b[n..].copy_from_slice(&sum.to_le_bytes());
}

#[test]
fn corrupted_trailing_and_old_states_are_refused() {
    let mut f1 = fluid(base());
    f1.run(3).unwrap();
    let bytes = state::to_bytes(&f1, None).unwrap();
    let check = |b: &[u8], want: &str| {
        let mut f2 = fluid(base());
        let before = f2.velocity_field();
        let e = state::from_bytes(b, &mut f2, None).unwrap_err().to_string();
        assert!(e.contains(want), "{e}");
        assert_eq!(f2.steps_done(), 0, "nothing changed");
        assert_eq!(f2.velocity_field(), before, "nothing changed");
    };
    // One flipped byte anywhere after the version: in the parameters, the populations, the
    // checksum itself.
    for at in [40, 400, bytes.len() / 2, bytes.len() - 1] {
        let mut b = bytes.clone();
        b[at] ^= 0x10;
        check(&b, "corrupted: checksum");
    }
    let mut b = bytes.clone();
    b.extend_from_slice(b"junk");
    check(&b, "4 trailing bytes after the checksum");
    // A version-1 file (magic, u32 1, shape, ...) names its version.
    let mut b = bytes.clone();
    b[8..12].copy_from_slice(&1u32.to_le_bytes());
    check(&b, "format version 1, this fluctlb reads version 2");
    check(&b, "save it again");
    check(b"FLUCTLBX\x02\0\0\0", "no fluctlb state header");
    // The good bytes load.
    let mut f2 = fluid(base());
    state::from_bytes(&bytes, &mut f2, None).unwrap();
    assert_eq!(f2.steps_done(), 3);
    assert_eq!(f2.velocity_field(), f1.velocity_field());
}

#[test]
fn states_of_other_parameters_are_refused_naming_them() {
    let mut f1 = fluid(base());
    f1.add_wall(fluctlb::fluid::boundaries::Face::ZLo, [0.0; 3])
        .unwrap();
    let mut mask = vec![false; 60];
    mask[7] = true;
    f1.set_solid(mask.clone()).unwrap();
    f1.run(2).unwrap();
    let bytes = state::to_bytes(&f1, None).unwrap();
    let cases: Vec<(FluidParams, &str)> = vec![
        (
            FluidParams { kt: 2.0, ..base() },
            "checkpoint has kT = 1, this fluid kT = 2",
        ),
        (
            FluidParams {
                viscosity: 1.5,
                ..base()
            },
            "checkpoint has viscosity = 2, this fluid viscosity = 1.5",
        ),
        (
            FluidParams {
                bulk_viscosity: Some(3.0),
                ..base()
            },
            "bulk_viscosity = 2, this fluid bulk_viscosity = 3",
        ),
        (
            FluidParams { seed: 5, ..base() },
            "checkpoint has seed = 4, this fluid seed = 5",
        ),
        (
            FluidParams {
                density: 1.25,
                ..base()
            },
            "density = 1, this fluid density = 1.25",
        ),
        (
            FluidParams {
                force_density: [0.0, 1e-3, 0.0],
                ..base()
            },
            "force_density[y] = 0, this fluid force_density[y] = 0.001",
        ),
        (
            FluidParams {
                shape: [4, 3, 6],
                ..base()
            },
            "checkpoint has shape [4, 3, 5], the fluid has [4, 3, 6]",
        ),
        (
            FluidParams {
                noise: fluctlb::rng::NoiseKind::Uniform,
                ..base()
            },
            "noise = gaussian, this fluid noise = uniform",
        ),
    ];
    for (p, want) in cases {
        let shape = p.shape;
        let mut f2 = Fluid::new(p).unwrap();
        if shape == [4, 3, 5] {
            f2.add_wall(fluctlb::fluid::boundaries::Face::ZLo, [0.0; 3])
                .unwrap();
            f2.set_solid(mask.clone()).unwrap();
        }
        let e = state::from_bytes(&bytes, &mut f2, None)
            .unwrap_err()
            .to_string();
        assert!(e.contains(want), "{e}");
        assert_eq!(f2.steps_done(), 0);
    }
    // Walls and the solid mask are part of the state's identity too.
    let mut f2 = fluid(base());
    f2.set_solid(mask.clone()).unwrap();
    let e = state::from_bytes(&bytes, &mut f2, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(
            "checkpoint has a wall moving at [0.0, 0.0, 0.0] at face zlo, this fluid has no wall"
        ),
        "{e}"
    );
    let mut f2 = fluid(base());
    f2.add_wall(fluctlb::fluid::boundaries::Face::ZLo, [0.0; 3])
        .unwrap();
    mask[8] = true;
    f2.set_solid(mask.clone()).unwrap();
    let e = state::from_bytes(&bytes, &mut f2, None)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("checkpoint has a solid mask of 1 nodes") && e.contains("this fluid has 2"),
        "{e}"
    );
    // The same geometry loads and continues bitwise.
    let mut f2 = fluid(base());
    f2.add_wall(fluctlb::fluid::boundaries::Face::ZLo, [0.0; 3])
        .unwrap();
    mask[8] = false;
    f2.set_solid(mask).unwrap();
    state::from_bytes(&bytes, &mut f2, None).unwrap();
    f1.run(3).unwrap();
    f2.run(3).unwrap();
    assert_eq!(f2.velocity_field(), f1.velocity_field());
    assert_eq!(f2.boundary_momentum(), f1.boundary_momentum());
}

#[test]
fn inconsistent_counters_are_refused() {
    let (mut f1, mut h1) = build([4, 4, 4], 0.01);
    drive(&mut f1, &mut h1, 0, 3);
    let mut b = state::to_bytes(&f1, Some(&h1)).unwrap();
    // From the end: checksum 8, forces 8 + 12·24, ids 12·8, count 8, last step 8, flags 2,
    // substep 8, MD step 8, k 8.
    let n = b.len();
    let at_substep = n - 8 - (8 + 288) - 96 - 8 - 8 - 2 - 8;
    let k = u64::from_le_bytes(b[at_substep - 16..at_substep - 8].try_into().unwrap());
    assert_eq!(k, 2, "tau/dt");
    b[at_substep..at_substep + 8].copy_from_slice(&k.to_le_bytes());
    reseal(&mut b);
    let (mut f2, mut h2) = build([4, 4, 4], 0.01);
    let e = state::from_bytes(&b, &mut f2, Some(&mut h2))
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("inconsistent counters: MD step 2, substep 2 of tau/dt = 2"),
        "{e}"
    );
    assert_eq!(h2.last_step(), None);
    assert_eq!(f2.steps_done(), 0);
}

#[test]
fn a_killed_or_failed_save_leaves_the_previous_checkpoint() {
    let dir = std::env::temp_dir().join(format!("fluctlb-atomic-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("run.state");
    let (mut f1, mut h1) = build([4, 4, 4], 0.01);
    drive(&mut f1, &mut h1, 0, 3);
    state::save(&path, &f1, Some(&h1)).unwrap();
    let good = std::fs::read(&path).unwrap();
    let names = || {
        let mut v: Vec<String> = std::fs::read_dir(&dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        v.sort();
        v
    };
    assert_eq!(names(), ["run.state"], "no temporary file left");
    drive(&mut f1, &mut h1, 3, 4);
    // Killed halfway through writing: the old file is intact and loads.
    let half = good.len() / 2;
    let e = state::save_interrupted(&path, &f1, Some(&h1), half).unwrap_err();
    assert!(e.to_string().contains("interrupted"), "{e}");
    assert_eq!(std::fs::read(&path).unwrap(), good);
    let tmp = format!("run.state.tmp-{}", std::process::id());
    assert_eq!(
        std::fs::metadata(dir.join(&tmp)).unwrap().len(),
        half as u64
    );
    let (mut f2, mut h2) = build([4, 4, 4], 0.01);
    state::load(&path, &mut f2, Some(&mut h2)).unwrap();
    assert_eq!(h2.last_step(), Some(2));
    // The half-written temporary file itself is refused as truncated.
    let e = state::load(&dir.join(&tmp), &mut f2, Some(&mut h2))
        .unwrap_err()
        .to_string();
    assert!(e.contains("truncated"), "{e}");
    // The next save replaces it and the old file in one rename.
    state::save(&path, &f1, Some(&h1)).unwrap();
    assert_eq!(names(), ["run.state"]);
    let (mut f3, mut h3) = build([4, 4, 4], 0.01);
    state::load(&path, &mut f3, Some(&mut h3)).unwrap();
    assert_eq!(h3.last_step(), Some(6));
    // A save that fails (the target is a directory; the directory does not exist) reports it
    // and leaves what was there.
    let sub = dir.join("sub");
    std::fs::create_dir(&sub).unwrap();
    std::fs::write(sub.join("keep"), b"x").unwrap();
    let e = state::save(&sub, &f1, Some(&h1)).unwrap_err().to_string();
    assert!(e.contains("I/O error"), "{e}");
    assert_eq!(std::fs::read(sub.join("keep")).unwrap(), b"x");
    assert_eq!(names(), ["run.state", "sub"], "no temporary file left");
    let e = state::save(&dir.join("none/run.state"), &f1, None)
        .unwrap_err()
        .to_string();
    assert!(e.contains("I/O error"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

fn system_fluid() -> FluidParams {
    FluidParams {
        shape: [8, 6, 6],
        seed: 9,
        ..base()
    }
}

/// A native MD system (FENE chain with WCA in a thermal fluid, τ/Δt = 2) on an 8×6×6 fluid.
fn chain_system(n: usize, mass: f64) -> fluctlb::System {
    use fluctlb::md::forces::{BondKind, PairPotential};
    let fluid = fluid(system_fluid());
    let mut s = fluctlb::System::new(
        fluid,
        CouplingParams {
            friction: 2.0,
            dt: 0.01,
            seed: 9,
            ..Default::default()
        },
    )
    .unwrap();
    let r: Vec<[f64; 3]> = (0..n).map(|i| [1.0 + 0.97 * i as f64, 3.0, 3.0]).collect();
    s.add_particles(0, mass, &r, &vec![[0.0; 3]; n]).unwrap();
    let bonds: Vec<(usize, usize)> = (1..n).map(|i| (i - 1, i)).collect();
    s.add_bonds(&bonds, BondKind::Fene { k: 30.0, r0: 1.5 })
        .unwrap();
    s.set_pair(PairPotential::wca(1.0, 1.0)).unwrap();
    s
}

/// Positions, velocities, populations and the step count.
type Snapshot = (Vec<[f64; 3]>, Vec<[f64; 3]>, Vec<[f64; 19]>, u64);

/// A [`Snapshot`] of `s`, for bitwise comparison.
fn snapshot(s: &fluctlb::System) -> Snapshot {
    let f = s.fluid().unwrap();
    let pops = (0..8)
        .flat_map(|x| (0..6).flat_map(move |y| (0..6).map(move |z| (x, y, z))))
        .map(|(x, y, z)| f.populations_at(x, y, z))
        .collect();
    (
        s.positions.clone(),
        s.velocities.clone(),
        pops,
        s.steps_done(),
    )
}

/// `System::save` / `load`: a system rebuilt the same way and loaded continues bitwise (odd step
/// count: the state holds an LB step half done); a system with other particles, or a fluid-only
/// checkpoint, is refused, changing nothing.
#[test]
fn system_checkpoint_continues_bitwise() {
    let dir = std::env::temp_dir().join(format!("fluctlb-system-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let path = dir.join("system.state");
    let mut a = chain_system(6, 1.0);
    a.run(15).unwrap();
    a.save(&path).unwrap();
    a.run(20).unwrap();
    let want = snapshot(&a);

    let mut b = chain_system(6, 1.0);
    b.load(&path).unwrap();
    assert_eq!(b.steps_done(), 15);
    b.run(20).unwrap();
    assert!(snapshot(&b) == want, "the restored run differs");
    assert_eq!(b.total_momentum(), a.total_momentum());

    for (mut other, expect) in [
        (chain_system(5, 1.0), "6 particles, this system has 5"),
        (
            chain_system(6, 2.0),
            "mass 1; this system's has id 0, type 0, mass 2",
        ),
    ] {
        let before = snapshot(&other);
        let e = other.load(&path).unwrap_err().to_string();
        assert!(e.contains(expect), "{e}");
        assert!(
            snapshot(&other) == before,
            "a refused load changed the system"
        );
    }
    // A fluid checkpoint has no particles; a system checkpoint's fluid loads into a fluid.
    let fluid_only = dir.join("fluid.state");
    state::save(&fluid_only, a.fluid().unwrap(), None).unwrap();
    let e = b.load(&fluid_only).unwrap_err().to_string();
    assert!(e.contains("holds no particle state"), "{e}");
    let mut f = fluid(system_fluid());
    state::load(&path, &mut f, None).unwrap();
    assert_eq!(f.steps_done(), 7);
    let lv = fluctlb::System::langevin([4.0; 3], 0.01, 1.0, 1.0, 1).unwrap();
    let e = lv
        .save(&dir.join("langevin.state"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("Langevin solvent"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
