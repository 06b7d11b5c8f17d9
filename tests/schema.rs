//! The one parameter schema (issue 13 item 4): every key round-trips through its text, unknown
//! keys and bad values are named, a failing set changes nothing, and the defaults are the
//! structs' `Default`.

use fluctlb::coupling::SolventParams;
use fluctlb::schema::{Schema, Threads};
use fluctlb::{CouplingParams, FluidParams, GhostModes, NoiseKind, Precision};

/// Values other than the defaults, as text, for every key of a solvent.
const OTHER: &[(&str, &str)] = &[
    ("shape", "8 6 4"),
    ("agrid", "0.5"),
    ("tau", "0.25"),
    ("density", "2.5"),
    ("viscosity", "0.30000000000000004"),
    ("bulk_viscosity", "0.7"),
    ("kT", "1e-4"),
    ("seed", "18446744073709551615"),
    ("force_density", "[1e-5, 0, -2]"),
    ("ghost_modes", "trt"),
    ("noise", "uniform"),
    ("precision", "f32"),
    ("friction", "3.5"),
    ("dt", "0.125"),
    ("threads", "3"),
];

fn round_trips<T: Schema + PartialEq + std::fmt::Debug>(t: &T) {
    for k in T::keys() {
        let text = t.get(k).unwrap();
        let mut u = t.clone();
        u.set(k, &text).unwrap();
        assert_eq!(&u, t, "{k} = {text}");
    }
}

#[test]
fn every_key_round_trips_through_its_text() {
    let keys = SolventParams::keys();
    assert_eq!(keys, OTHER.iter().map(|(k, _)| *k).collect::<Vec<_>>());
    let d = SolventParams::default();
    round_trips(&d);
    let p = d.clone().with(OTHER.iter().copied()).unwrap();
    round_trips(&p);
    for (k, _) in OTHER {
        assert_ne!(p.get(k).unwrap(), d.get(k).unwrap(), "{k} was not set");
    }
    assert_eq!(
        p.fluid,
        FluidParams {
            shape: [8, 6, 4],
            agrid: 0.5,
            tau: 0.25,
            density: 2.5,
            viscosity: 0.1 + 0.2,
            bulk_viscosity: Some(0.7),
            kt: 1e-4,
            seed: u64::MAX,
            force_density: [1e-5, 0.0, -2.0],
            ghost_modes: GhostModes::Trt,
            noise: NoiseKind::Uniform,
            precision: Precision::F32,
        }
    );
    // The particle noise takes the fluid's kT, seed and noise.
    assert_eq!(
        p.coupling(),
        CouplingParams {
            friction: 3.5,
            dt: 0.125,
            kt: None,
            seed: u64::MAX,
            noise: NoiseKind::Uniform,
        }
    );
    assert_eq!(p.threads, 3);
    // A whole copy through text: get every key of p, set it on the defaults.
    let texts: Vec<(&str, String)> = keys.iter().map(|k| (*k, p.get(k).unwrap())).collect();
    let q = d.with(texts.iter().map(|(k, v)| (*k, v.as_str()))).unwrap();
    assert_eq!(q, p);
    let c = CouplingParams::default()
        .with([("kT", "2"), ("seed", "5"), ("noise", "uniform")])
        .unwrap();
    round_trips(&c);
    assert_eq!(c.kt, Some(2.0));
    assert_eq!(c.clone().with([("kT", "none")]).unwrap().kt, None);
    round_trips(&(FluidParams::default(), Threads(2)));
}

#[test]
fn defaults_are_the_structs() {
    let d = SolventParams::default();
    assert_eq!(d.fluid, FluidParams::default());
    assert_eq!(d.threads, 0);
    let c = CouplingParams::default();
    assert_eq!(d.coupling().friction, c.friction);
    assert_eq!(d.coupling().dt, c.dt);
    assert_eq!(d.get("viscosity").unwrap(), "0.16666666666666666");
    assert_eq!(d.get("bulk_viscosity").unwrap(), "none");
    assert_eq!(d.get("shape").unwrap(), "16 16 16");
}

#[test]
fn unknown_key_is_named_with_the_valid_ones() {
    let mut p = SolventParams::default();
    let e = p.set("viscosty", "0.1").unwrap_err().to_string();
    assert!(e.contains("viscosty = 0.1"), "{e}");
    assert!(e.contains("unknown keyword 'viscosty'"), "{e}");
    for k in SolventParams::keys() {
        assert!(e.contains(k), "{e} lacks {k}");
    }
    // A fluid has no coupling keys.
    let e = FluidParams::default()
        .set("friction", "1")
        .unwrap_err()
        .to_string();
    assert!(e.contains("unknown keyword 'friction'"), "{e}");
    assert!(p.get("nope").is_err());
}

#[test]
fn bad_values_name_key_value_and_what_is_accepted() {
    let cases = [
        ("viscosity", "abc", "viscosity expects a number, got 'abc'"),
        (
            "seed",
            "-3",
            "seed expects a whole number >= 0, got '-3' (at most",
        ),
        ("seed", "1.5", "seed = 1.5"),
        ("seed", "18446744073709551616", "2^64 - 1"),
        (
            "threads",
            "-1",
            "threads = -1: threads expects a whole number >= 0, got '-1' (0: all cores)",
        ),
        ("ghost", "nine", "ghost must be zero or trt, got 'nine'"),
        ("ghost_modes", "mrt", "ghost_modes = mrt"),
        (
            "noise",
            "pink",
            "noise must be gaussian or uniform, got 'pink' (one of \"gaussian\", \"uniform\")",
        ),
        (
            "precision",
            "f16",
            "precision must be f64 or f32, got 'f16'",
        ),
        (
            "force_density",
            "1 2",
            "force_density expects 3 numbers, got '1 2'",
        ),
        (
            "shape",
            "4 4",
            "shape expects 3 whole numbers >= 0, got '4 4'",
        ),
        ("shape", "4 -4 4", "shape = 4 -4 4"),
        (
            "bulk_viscosity",
            "x",
            "bulk_viscosity expects a number or none, got 'x'",
        ),
        ("dt", "", "dt expects a number, got ''"),
    ];
    for (k, v, want) in cases {
        let mut p = SolventParams::default();
        let e = p.set(k, v).unwrap_err();
        assert_eq!(e.code(), 1);
        let e = e.to_string();
        assert!(e.contains(want), "{k} {v}: {e:?} lacks {want:?}");
        assert_eq!(p, SolventParams::default(), "{k} {v} changed the params");
    }
}

#[test]
fn a_failing_set_changes_nothing() {
    let p = SolventParams::default()
        .with([("viscosity", "0.2"), ("force_density", "1 2 3")])
        .unwrap();
    let mut q = p.clone();
    // The third component is bad: the first two must not be written.
    assert!(q.set("force_density", "4 5 x").is_err());
    assert_eq!(q, p);
    assert!(q.set("shape", "2 3 -1").is_err());
    assert_eq!(q, p);
    // `with` stops at the first error; the value it was called on is untouched.
    assert!(q
        .clone()
        .with([("tau", "2"), ("noise", "pink"), ("seed", "4")])
        .is_err());
    assert_eq!(q, p);
}

#[test]
fn ranges_are_checked_where_the_values_are_used() {
    // Text that parses is accepted by the builder; the fluid refuses the range, naming it.
    let p = SolventParams::default()
        .with([("viscosity", "-1")])
        .unwrap();
    let e = fluctlb::Fluid::new(p.fluid).err().unwrap().to_string();
    assert!(e.contains("viscosity = -1") && e.contains("> 0"), "{e}");
}
