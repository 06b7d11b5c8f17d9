//! The `fluctlb` command line: a run writes its CSV and numpy fields and prints the measured kT
//! and viscosity; configuration errors name the key, the value and the valid range.

use std::path::PathBuf;
use std::process::Command;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fluctlb"))
}

/// `fluctlb run CONFIG --out OUT --quiet`.
fn run_cfg(cfg: &std::path::Path, out: &std::path::Path) -> std::process::Output {
    bin()
        .args([
            "run",
            cfg.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
            "--quiet",
        ])
        .output()
        .unwrap()
}

fn tmpdir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fluctlb_cli_{name}_{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

#[test]
fn run_writes_csv_and_npy_and_reports() {
    let d = tmpdir("run");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        r#"
[fluid]
shape = [8, 8, 16]
viscosity = 0.16666666666666666
kT = 1e-4
seed = 7
[[wall]]
face = "xlo"
[init]
shear_wave = { amplitude = 0.01, mode = 1 }
[run]
steps = 40
output_every = 4
"#,
    )
    .unwrap();
    let out = run_cfg(&cfg, &d.join("o"));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(stdout.contains("fluid kT: measured"), "{stdout}");
    assert!(
        stdout.contains("shear viscosity from the decay"),
        "{stdout}"
    );
    let csv = std::fs::read_to_string(d.join("o/observables.csv")).unwrap();
    let lines: Vec<&str> = csv.lines().collect();
    assert_eq!(lines.len(), 1 + 11, "header + steps 0, 4, …, 40");
    assert!(lines[0].starts_with("step,time,mass,momentum_x"));
    assert!(lines[0].ends_with("shear_amplitude"));
    let npy = std::fs::read(d.join("o/fields/velocity_00000040.npy")).unwrap();
    assert_eq!(&npy[..6], b"\x93NUMPY");
    let header = String::from_utf8_lossy(&npy[10..128]);
    assert!(header.contains("'shape': (8, 8, 16, 3)"), "{header}");
    assert_eq!(npy.len(), 128 + 8 * 8 * 8 * 16 * 3);
}

#[test]
fn the_same_config_gives_the_same_csv() {
    let d = tmpdir("repro");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        "[fluid]\nshape = [8, 4, 4]\nviscosity = 0.1\nkT = 1e-4\nseed = 3\n[run]\nsteps = 20\n",
    )
    .unwrap();
    let mut csv = Vec::new();
    for (o, threads) in [("a", "1"), ("b", "2")] {
        let st = bin()
            .args([
                "run",
                cfg.to_str().unwrap(),
                "--out",
                d.join(o).to_str().unwrap(),
                "--quiet",
                "--threads",
                threads,
            ])
            .status()
            .unwrap();
        assert!(st.success());
        csv.push(std::fs::read(d.join(o).join("observables.csv")).unwrap());
    }
    assert_eq!(csv[0], csv[1]);
}

#[test]
fn config_errors_name_key_value_and_range() {
    let d = tmpdir("bad");
    let cases = [
        ("[fluid]\nshape = [8, 8, 8]\nviscosity = -0.1\n", &["fluid.viscosity = -0.1", "> 0"][..]),
        ("[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\nkT = -1\n", &["fluid.kT = -1", ">= 0"][..]),
        ("[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\nghost_modes = \"mrt\"\n", &["fluid.ghost_modes = mrt", "trt"][..]),
        ("[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\n[[wall]]\nface = \"up\"\n", &["wall.face = up", "zlo"][..]),
        ("[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\ndensty = 1\n", &["unknown field", "densty"][..]),
        ("[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\n[init]\nshear_wave = { amplitude = 0.1, mode = 9 }\n", &["init.shear_wave.mode = 9", "1..=4"][..]),
    ];
    for (i, (text, parts)) in cases.iter().enumerate() {
        let cfg = d.join(format!("c{i}.toml"));
        std::fs::write(&cfg, text).unwrap();
        let out = run_cfg(&cfg, &d.join("o"));
        assert!(!out.status.success());
        let err = String::from_utf8_lossy(&out.stderr);
        for p in *parts {
            assert!(err.contains(p), "case {i}: {err:?} lacks {p:?}");
        }
    }
}

#[test]
fn two_walls_on_one_face_are_refused() {
    use fluctlb::io::config::Config;
    let base = "[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\n";
    let two = format!(
        "{base}[[wall]]\nface = \"zhi\"\n[[wall]]\nface = \"zlo\"\n\
         [[wall]]\nface = \"zlo\"\nvelocity = [0.01, 0.0, 0.0]\n"
    );
    let e = Config::parse(&two).unwrap_err().to_string();
    for p in ["wall.face = zlo", "entries 2 and 3", "give each face once"] {
        assert!(e.contains(p), "{e:?} lacks {p:?}");
    }
    let ok = format!("{base}[[wall]]\nface = \"zlo\"\n[[wall]]\nface = \"zhi\"\n");
    assert_eq!(Config::parse(&ok).unwrap().walls().unwrap().len(), 2);
}

#[test]
fn bench_prints_mlups_and_bytes() {
    let out = bin()
        .args([
            "bench",
            "--size",
            "8",
            "--threads",
            "1",
            "--kernel",
            "uniform",
            "--seconds",
            "0.05",
            "--copy-mib",
            "8",
        ])
        .output()
        .unwrap();
    let s = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success());
    assert!(s.contains("bytes moved per node update: 304"), "{s}");
    assert!(s.contains("fluct-uniform") && s.contains("of bound"), "{s}");
}

#[test]
fn particle_runs_write_csv_and_vacf() {
    let d = tmpdir("particles");
    let xyz = d.join("p.xyz");
    std::fs::write(
        &xyz,
        "3\ncomment\n0 1.0 1.0 1.0\n0 4.5 2.0 3.0\n1 7.0 7.0 7.0\n",
    )
    .unwrap();
    let configs = [
        ("tracers", "kind = \"tracers\"\nn = 40\nmass = 0.5\nfriction = 0.4\ndt = 0.5\n[analysis]\ntail_window = [2.0, 6.0]\n"),
        ("polymer", "kind = \"polymer\"\nn = 6\nmass = 1.0\nfriction = 0.4\ndt = 1.0\nbond = \"harmonic\"\nbond_k = 0.5\nwca = false\n"),
        ("single", "kind = \"single\"\nposition = [2.0, 2.0, 2.0]\nvelocity = [0.01, 0.0, 0.0]\nfriction = 0.4\ndt = 1.0\n"),
        ("xyz", &format!("kind = \"xyz\"\nfile = \"{}\"\nfriction = 0.4\ndt = 1.0\n", xyz.display())),
        ("langevin", "kind = \"tracers\"\nn = 16\nfriction = 0.4\ndt = 1.0\nsolvent = \"langevin\"\n"),
    ];
    for (name, particles) in configs {
        let cfg = d.join(format!("{name}.toml"));
        std::fs::write(
            &cfg,
            format!("[fluid]\nshape = [8, 8, 8]\nviscosity = 0.16666666666666666\nkT = 1e-4\n[particles]\n{particles}[run]\nsteps = 60\noutput_every = 5\n"),
        )
        .unwrap();
        let o = d.join(name);
        let out = run_cfg(&cfg, &o);
        let stdout = String::from_utf8_lossy(&out.stdout);
        assert!(
            out.status.success(),
            "{name}: {stdout}\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        assert!(stdout.contains("particle kT: measured"), "{name}: {stdout}");
        let csv = std::fs::read_to_string(o.join("particles.csv")).unwrap();
        assert_eq!(csv.lines().count(), 1 + 12, "{name}");
        assert!(csv.starts_with("step,time,kT_particles,momentum_x"));
        let vacf = std::fs::read_to_string(o.join("vacf.csv")).unwrap();
        assert!(vacf.starts_with("lag,vacf,stderr,tail_theory"), "{name}");
        if name == "tracers" {
            assert!(stdout.contains("VACF tail over t in [2, 6]"), "{stdout}");
        }
    }
}

#[test]
fn particle_config_errors_are_named() {
    let d = tmpdir("pbad");
    let cases = [
        (
            "kind = \"gas\"\nfriction = 0.4\ndt = 1.0\n",
            &["particles.kind = gas", "tracers"][..],
        ),
        (
            "kind = \"tracers\"\nfriction = 9.0\ndt = 1.0\n",
            &["particles.friction = 9", "unstable"][..],
        ),
        (
            "kind = \"tracers\"\nfriction = 0.4\ndt = 0.3\n",
            &["particles.dt = 0.3", "whole number"][..],
        ),
        (
            "kind = \"tracers\"\nfriction = 0.4\ndt = 1.0\nsolvent = \"dpd\"\n",
            &["particles.solvent = dpd", "langevin"][..],
        ),
        (
            "kind = \"tracers\"\nfriction = 0.4\ndt = 1.0\nmass = 0.1\n",
            &["particles.mass[0] = 0.1", "below 2"][..],
        ),
    ];
    for (i, (p, parts)) in cases.iter().enumerate() {
        let cfg = d.join(format!("c{i}.toml"));
        std::fs::write(
            &cfg,
            format!("[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\n[particles]\n{p}"),
        )
        .unwrap();
        let out = run_cfg(&cfg, &d.join("o"));
        assert!(!out.status.success(), "case {i} accepted");
        let err = String::from_utf8_lossy(&out.stderr);
        for part in *parts {
            assert!(err.contains(part), "case {i}: {err:?} lacks {part:?}");
        }
    }
}

/// Exit code and stderr of a config that must be refused (exit 1, never a signal).
fn refused(d: &std::path::Path, name: &str, text: &str) -> String {
    let cfg = d.join(format!("{name}.toml"));
    std::fs::write(&cfg, text).unwrap();
    let out = run_cfg(&cfg, &d.join(format!("o_{name}")));
    let err = String::from_utf8_lossy(&out.stderr).into_owned();
    assert_eq!(out.status.code(), Some(1), "{name}: {err}");
    err
}

#[test]
fn huge_shapes_and_counts_are_errors_not_aborts() {
    let d = tmpdir("huge");
    let err = refused(
        &d,
        "shape",
        "[fluid]\nshape = [4000, 4000, 4000]\nviscosity = 0.1\n",
    );
    assert!(
        err.contains("fluid.shape = [4000, 4000, 4000]") && err.contains("needs 19.5 TB"),
        "{err}"
    );
    let p = "[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\n[particles]\nkind = \"tracers\"\nfriction = 0.4\ndt = 1.0\n";
    let err = refused(&d, "n", &format!("{p}n = 1000000000000\n"));
    assert!(
        err.contains("particles.n = 1000000000000") && err.contains("needs 256.0 TB"),
        "{err}"
    );
}

#[test]
fn zero_particles_and_zero_threads_are_refused_clearly() {
    let d = tmpdir("zero");
    let p = "[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\n[particles]\nfriction = 0.4\ndt = 1.0\n";
    let err = refused(&d, "n0", &format!("{p}kind = \"tracers\"\nn = 0\n"));
    assert!(err.contains("particles.n = 0: must be >= 1"), "{err}");
    let xyz = d.join("empty.xyz");
    std::fs::write(&xyz, "0\nno atoms\n").unwrap();
    let err = refused(
        &d,
        "xyz0",
        &format!("{p}kind = \"xyz\"\nfile = \"{}\"\n", xyz.display()),
    );
    assert!(err.contains("holds 0 particles"), "{err}");
    let out = bin()
        .args(["bench", "--size", "8", "--threads", "1", "--threads", "0"])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(
        err.contains("--threads = 0: each thread count must be >= 1"),
        "{err}"
    );
}

#[test]
fn stale_fields_are_moved_and_an_unstable_run_dumps_its_last_fields() {
    let d = tmpdir("fields");
    let o = d.join("o");
    std::fs::create_dir_all(o.join("fields")).unwrap();
    std::fs::write(o.join("fields/density_00099999.npy"), b"old").unwrap();
    let cfg = d.join("c.toml");
    // f/ρ = 0.05 per step with no wall: Mach 1 within 12 steps (tests/bad_input.rs).
    std::fs::write(
        &cfg,
        "[fluid]\nshape = [4, 4, 4]\nviscosity = 0.16666666666666666\nforce_density = [0.05, 0.0, 0.0]\n[run]\nsteps = 100\noutput_every = 1\n",
    )
    .unwrap();
    let out = run_cfg(&cfg, &o);
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "{err}");
    assert!(err.contains("unstable at LB step"), "{err}");
    assert!(
        err.contains("moved 1 .npy file(s) of an earlier run"),
        "{err}"
    );
    let names: Vec<String> = std::fs::read_dir(o.join("fields"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(!names.iter().any(|n| n.contains("00099999")), "{names:?}");
    assert!(
        names.iter().any(|n| n.starts_with("unstable_density_")),
        "{names:?}"
    );
    assert!(err.contains("wrote the last fields"), "{err}");
    let moved = std::fs::read_dir(&o)
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.to_string_lossy().contains("fields_earlier_run_"))
        .expect("marked folder");
    assert!(moved.join("density_00099999.npy").exists());
}

#[cfg(unix)]
#[test]
fn sigint_leaves_whole_rows_and_final_fields() {
    let d = tmpdir("sigint");
    let cfg = d.join("c.toml");
    std::fs::write(
        &cfg,
        "[fluid]\nshape = [8, 8, 8]\nviscosity = 0.1\nkT = 1e-4\n[run]\nsteps = 100000000\noutput_every = 1\n",
    )
    .unwrap();
    let o = d.join("o");
    let child = bin()
        .args([
            "run",
            cfg.to_str().unwrap(),
            "--out",
            o.to_str().unwrap(),
            "--quiet",
        ])
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .unwrap();
    let csv = o.join("observables.csv");
    let t0 = std::time::Instant::now();
    while std::fs::read_to_string(&csv).map_or(0, |s| s.lines().count()) < 50 {
        assert!(t0.elapsed().as_secs() < 60, "no rows written");
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let st = Command::new("kill")
        .args(["-INT", &child.id().to_string()])
        .status()
        .unwrap();
    assert!(st.success());
    let out = child.wait_with_output().unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(130), "{err}");
    assert!(err.contains("interrupted at LB step"), "{err}");
    let text = std::fs::read_to_string(&csv).unwrap();
    assert!(text.ends_with('\n'));
    let cols: Vec<usize> = text.lines().map(|l| l.split(',').count()).collect();
    assert!(cols.iter().all(|&c| c == 7), "{cols:?}");
    for l in text.lines().skip(1) {
        assert!(l.split(',').all(|v| v.parse::<f64>().is_ok()), "{l}");
    }
    let last: u64 = text
        .lines()
        .last()
        .unwrap()
        .split(',')
        .next()
        .unwrap()
        .parse()
        .unwrap();
    let dens = o.join(format!("fields/density_{last:08}.npy"));
    assert!(dens.exists(), "no final fields {}", dens.display());
}
