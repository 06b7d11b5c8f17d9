//! Checkpoints of a fluid split over subdomains (src/io/state.rs, issue 13.3; the restart test
//! of issue 14 in process): a split fluid saves collectively the file the undivided run writes
//! (the format knows no decomposition), and a file saved on some split loads into any other,
//! continuing bitwise the uninterrupted undivided run. A 12×10×9 box with noise, a body force,
//! per-node forces (pending and last step's fields), a wall at rest and a moving one, and a
//! solid sphere cut by the subdomain faces; each subdomain in its own thread (in-process
//! transport). Bad files are refused by every rank with the undivided run's message, changing
//! nothing; an interrupted save leaves the previous file.

use std::path::{Path, PathBuf};

use fluctlb::comm::{in_process, Transport};
use fluctlb::coupling::HostCoupling;
use fluctlb::io::state;
use fluctlb::lattice::subdomain::Decomposition;
use fluctlb::lattice::Block;
use fluctlb::{Face, Fluid, FluidParams, Particles, Precision};

mod split_setup;
use split_setup::{params, solid, solid_mask, SHAPE};

/// LB steps before the save and after it.
const N: u64 = 20;
const M: u64 = 15;

/// A shear wave plus a density ripple by global node; `other` a different state (overwritten
/// by a load).
fn initial(g: [usize; 3], other: bool) -> (f64, [f64; 3]) {
    let k = 2.0 * std::f64::consts::PI;
    let (x, y, z) = (g[0] as f64, g[1] as f64, g[2] as f64);
    let s = if other { -3.0 } else { 1.0 };
    (
        1.0 + 0.01 * s * (k * x / 12.0).sin(),
        [
            0.01 * s * (k * y / 10.0).cos(),
            0.005 * (k * z / 9.0).sin(),
            0.0,
        ],
    )
}

/// The setup of a run: walls and solid mask or a periodic box.
#[derive(Clone, Copy)]
struct Setup {
    precision: Precision,
    walls: bool,
}

/// The fluid of one subdomain of `d` (the whole box for one).
fn build(s: Setup, d: &Decomposition, t: Box<dyn Transport>, other: bool) -> Fluid {
    let sub = d.subdomain(t.rank()).unwrap();
    let b = sub.block.clone();
    let mut f = Fluid::new_subdomain(params(s.precision), sub, t).unwrap();
    f.set_threads(1).unwrap();
    let glob = |x: usize, y: usize, z: usize| [x + b.offset[0], y + b.offset[1], z + b.offset[2]];
    if s.walls {
        f.add_wall(Face::ZLo, [0.0; 3]).unwrap();
        f.add_wall(Face::ZHi, [0.02, 0.0, 0.0]).unwrap();
        f.set_solid(solid_mask(&b)).unwrap();
    }
    f.set_equilibrium(|x, y, z| initial(glob(x, y, z), other))
        .unwrap();
    if other {
        // Populations of a node on the low faces written into the ghosts (pending for their owners
        // until the next exchange): the load voids them.
        let z = (0..b.shape[2]).find(|&z| !solid(glob(0, 0, z))).unwrap();
        let mut n = f.populations_at(0, 0, z);
        n.iter_mut().for_each(|v| *v *= 1.5);
        f.set_populations_at(0, 0, z, &n).unwrap();
    } else {
        push(&mut f, 0);
    }
    f
}

/// The per-node forces queued for step `s`: two global nodes that move through the box (on
/// the faces of the splits too), added by the rank that owns each.
fn push(f: &mut Fluid, s: u64) {
    let b = f.subdomain().block.clone();
    let s = s as usize;
    for (g, force) in [
        ([(5 * s) % 12, (3 * s) % 10, 1 + s % 7], [1e-3, -2e-3, 5e-4]),
        ([11 - s % 12, s % 10, 4], [-7e-4, 0.0, 1e-3]),
    ] {
        let l: [usize; 3] = std::array::from_fn(|a| g[a].wrapping_sub(b.offset[a]));
        if (0..3).all(|a| l[a] < b.shape[a]) {
            f.add_node_force(l[0], l[1], l[2], force);
        }
    }
}

/// `n` steps from step `from`, queuing each next step's forces (as the coupling does).
fn run(f: &mut Fluid, from: u64, n: u64) {
    assert_eq!(f.steps_done(), from);
    for s in from..from + n {
        f.step().unwrap();
        push(f, s + 1);
    }
}

/// Pre-collision populations of the block by global node.
fn populations(f: &Fluid) -> Vec<(u64, [f64; 19])> {
    let b: Block = f.subdomain().block.clone();
    let mut out = Vec::new();
    for z in 0..b.shape[2] {
        for y in 0..b.shape[1] {
            for x in 0..b.shape[0] {
                out.push((b.global_index(x, y, z), f.populations_at(x, y, z)));
            }
        }
    }
    out
}

/// The bits of the populations of the whole box, from every rank's share.
fn whole(parts: Vec<Vec<(u64, [f64; 19])>>) -> Vec<u64> {
    let mut all = vec![None; SHAPE.iter().product()];
    for (g, n) in parts.into_iter().flatten() {
        assert!(all[g as usize].replace(n).is_none(), "node {g} owned twice");
    }
    all.into_iter()
        .flat_map(|n| n.expect("every node owned"))
        .map(f64::to_bits)
        .collect()
}

/// Run `job` on every rank of `d` (own thread, in-process transport), given its rank's fluid;
/// the results in rank order.
fn on_ranks<R: Send>(
    s: Setup,
    d: &Decomposition,
    other: bool,
    job: impl Fn(usize, &mut Fluid) -> R + Sync,
) -> Vec<R> {
    let job = &job;
    std::thread::scope(|sc| {
        let hs: Vec<_> = in_process(d.len())
            .into_iter()
            .map(|t| {
                sc.spawn(move || {
                    let r = t.rank();
                    let mut f = build(s, d, Box::new(t), other);
                    job(r, &mut f)
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

fn even(parts: [usize; 3]) -> Decomposition {
    Decomposition::even(SHAPE, parts).unwrap()
}

/// Uneven, one-node-thin parts; the z cut between the walls.
fn uneven() -> Decomposition {
    Decomposition::from_cuts(
        SHAPE,
        [vec![0, 1, 7, 12], vec![0, 9, 10], vec![0, 4, 9]],
        [3, 2, 2],
    )
    .unwrap()
}

fn temp_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("fluctlb-{name}-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Byte offset of the boundary momentum (f64 × 3) in a state file (layout in src/io/state.rs):
/// magic, version, length (20); shape (24); six parameters (48); seed (8); force density (24);
/// ghost modes, noise (2) and, in version 3, precision (1); six faces (6 × 25); solid count
/// and hash (16); steps (8).
fn boundary_momentum_at(precision: Precision) -> usize {
    20 + 24 + 48 + 8 + 24 + 2 + usize::from(precision == Precision::F32) + 150 + 16 + 8
}

fn f64_at(b: &[u8], at: usize) -> f64 {
    f64::from_le_bytes(b[at..at + 8].try_into().unwrap())
}

/// The undivided run: its file after N steps, and the populations after N + M.
fn undivided(s: Setup, path: &Path) -> (Vec<u8>, Vec<u64>) {
    let pops = on_ranks(s, &even([1, 1, 1]), false, |_, f| {
        run(f, 0, N);
        state::save(path, f, None).unwrap();
        run(f, N, M);
        populations(f)
    });
    (std::fs::read(path).unwrap(), whole(pops))
}

/// A split save writes the undivided run's file; a file saved on 2 ranks (or 1) continues
/// bitwise on 1, on 12 (even and uneven) and on 4 ranks.
#[test]
fn split_saves_write_the_undivided_file_and_restart_on_any_split() {
    let dir = temp_dir("ckpt-split");
    for precision in [Precision::F64, Precision::F32] {
        for walls in [true, false] {
            let s = Setup { precision, walls };
            let what = format!("{precision:?}, walls {walls}");
            let one = dir.join("one.state");
            let (file_one, reference) = undivided(s, &one);
            let two = dir.join("two.state");
            let got = on_ranks(s, &even([2, 1, 1]), false, |_, f| {
                run(f, 0, N);
                state::save(&two, f, None).unwrap();
                state::to_bytes(f, None).unwrap()
            });
            let file_two = std::fs::read(&two).unwrap();
            assert!(got[0] == file_two && got[1].is_empty(), "{what}: to_bytes");
            assert_eq!(file_two.len(), file_one.len(), "{what}");
            let at = boundary_momentum_at(precision);
            let differ: Vec<usize> = (0..file_one.len())
                .filter(|&k| file_one[k] != file_two[k])
                .collect();
            if walls {
                // Byte for byte but the boundary momentum, which each block sums over its own wall
                // and solid nodes (another order of the same terms), and the checksum.
                let end = file_one.len() - 8;
                assert!(
                    differ
                        .iter()
                        .all(|&k| (at..at + 24).contains(&k) || k >= end),
                    "{what}: bytes {differ:?} differ"
                );
                for a in 0..3 {
                    let (p1, p2) = (f64_at(&file_one, at + 8 * a), f64_at(&file_two, at + 8 * a));
                    // Two orders of summing the same K terms differ by at most K ε Σ|t|
                    // (recursive summation, Higham §4.2), the bounce-back terms 2 n_i c_i ≲ 0.12:
                    // K ≲ N · 2000 = 4e4 (5 links at each of 240 wall nodes, ≲ 10 at each of ~90
                    // solid-surface nodes), Σ|t| ≲ N · 200 = 4e3, so ≲ 1.8e-8 (seen: 5e-12).
                    assert!(
                        p1 != 0.0 && (p1 - p2).abs() < 1.8e-8,
                        "{what}: {p1} vs {p2}"
                    );
                }
            } else {
                assert!(differ.is_empty(), "{what}: bytes {differ:?} differ");
            }
            // The 2-rank file into 1, 12 (even, uneven) ranks; the 1-rank file into 4.
            let splits = [
                (even([1, 1, 1]), &two, &file_two),
                (even([3, 2, 2]), &two, &file_two),
                (uneven(), &two, &file_two),
                (even([2, 2, 1]), &one, &file_one),
            ];
            for (k, (d, path, file)) in splits.into_iter().enumerate() {
                let parts = d.parts();
                let bytes: &[u8] = file;
                let out = on_ranks(s, &d, true, |r, f| {
                    // The uneven split loads through from_bytes, with the bytes on rank 0 only.
                    if k == 2 {
                        let mine = if r == 0 { bytes } else { &[] };
                        state::from_bytes(mine, f, None).unwrap();
                    } else {
                        state::load(path, f, None).unwrap();
                    }
                    // Saved again at once: the file loaded, whatever the split.
                    let again = state::to_bytes(f, None).unwrap();
                    run(f, N, M);
                    (again, populations(f))
                });
                assert!(out[0].0 == *file, "{what}, parts {parts:?}: saved again");
                let pops = whole(out.into_iter().map(|o| o.1).collect());
                assert!(
                    pops == reference,
                    "{what}, parts {parts:?}: the continuation differs from the \
                     uninterrupted run"
                );
            }
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A corrupted, truncated, over-long, missing or mismatched file is refused by every rank of a
/// split fluid with the message of the undivided fluid, changing no rank's state. A host
/// coupling's state is saved whole (every rank's last forces, by id) and loads on any split;
/// passed by some ranks only, every rank refuses.
#[test]
fn bad_files_are_refused_alike_by_every_rank_changing_nothing() {
    let dir = temp_dir("ckpt-split-bad");
    let s = Setup {
        precision: Precision::F64,
        walls: true,
    };
    let good = dir.join("good.state");
    let (file, _) = undivided(s, &good);
    let mut corrupted = file.clone();
    corrupted[1000] ^= 0x04;
    let mut trailing = file.clone();
    trailing.extend_from_slice(&[0; 5]);
    let other_seed = dir.join("seed.state");
    {
        let mut f = Fluid::new(FluidParams {
            seed: 18,
            ..params(Precision::F64)
        })
        .unwrap();
        f.add_wall(Face::ZLo, [0.0; 3]).unwrap();
        f.add_wall(Face::ZHi, [0.02, 0.0, 0.0]).unwrap();
        state::save(&other_seed, &f, None).unwrap();
    }
    let cases: Vec<(&str, PathBuf)> = [
        ("corrupted", corrupted),
        ("truncated", file[..file.len() / 2].to_vec()),
        ("trailing", trailing),
    ]
    .into_iter()
    .map(|(name, bytes)| {
        let p = dir.join(format!("{name}.state"));
        std::fs::write(&p, bytes).unwrap();
        (name, p)
    })
    .chain([("missing", dir.join("missing.state")), ("seed", other_seed)])
    .collect();
    let expect = [
        "checksum",
        "truncated",
        "trailing",
        "No such file",
        "seed = 18",
    ];
    for ((name, path), expect) in cases.iter().zip(expect) {
        let e_one = on_ranks(s, &even([1, 1, 1]), false, |_, f| {
            state::load(path, f, None).unwrap_err().to_string()
        });
        assert!(e_one[0].contains(expect), "{name}: {}", e_one[0]);
        for d in [even([2, 2, 1]), uneven()] {
            let parts = d.parts();
            let out = on_ranks(s, &d, false, |_, f| {
                run(f, 0, 3);
                let before = (populations(f), f.steps_done());
                let e = state::load(path, f, None).unwrap_err().to_string();
                let bytes = std::fs::read(path).unwrap_or_default();
                let e_bytes = state::from_bytes(&bytes, f, None).unwrap_err().to_string();
                let unchanged = (populations(f), f.steps_done()) == before;
                // Still in step with the other ranks.
                run(f, 3, 2);
                (e, e_bytes, unchanged)
            });
            for (r, (e, e_bytes, unchanged)) in out.iter().enumerate() {
                assert_eq!(e, &e_one[0], "{name}, parts {parts:?}, rank {r}");
                let e_bytes_one = e_one[0].replace(&path.display().to_string(), "<restart data>");
                if *name != "missing" {
                    assert_eq!(e_bytes, &e_bytes_one, "{name}, parts {parts:?}, rank {r}");
                }
                assert!(
                    unchanged,
                    "{name}, parts {parts:?}, rank {r}: state changed"
                );
            }
        }
    }
    // A host coupling with a split fluid: each rank couples its own particles, and the save
    // holds every rank's last forces by id. Passed by one rank only, every rank fails.
    let hostfile = dir.join("host.state");
    let coupled = on_ranks(s, &even([2, 1, 1]), false, |r, f| {
        let mut host = HostCoupling::new(f, Default::default()).unwrap();
        let ids: Vec<u64> = (0..4).map(|i| 10 * r as u64 + i).collect();
        let pos: Vec<[f64; 3]> = ids
            .iter()
            .map(|&i| [(i % 12) as f64 + 0.3, 2.5, 4.5])
            .collect();
        let vel = vec![[1e-2, -5e-3, 0.0]; ids.len()];
        let mut out = vec![[0.0; 3]; ids.len()];
        let p = Particles {
            positions: &pos,
            velocities: &vel,
            ids: Some(&ids),
            friction: None,
            coupled: None,
        };
        host.forces(f, 0, p, &mut out).unwrap();
        state::save(&hostfile, f, Some(&host)).unwrap();
        let one = state::to_bytes(f, (r == 1).then_some(&host))
            .unwrap_err()
            .to_string();
        (ids, out, one, host.coupling().md_step())
    });
    let mut last: Vec<(u64, [f64; 3])> = Vec::new();
    let md_step = coupled[0].3;
    for (ids, out, one, _) in &coupled {
        assert!(one.contains("passed by some ranks only"), "{one}");
        last.extend(ids.iter().copied().zip(out.iter().copied()));
    }
    assert!(last.iter().all(|(_, f)| f != &[0.0; 3]));
    let ids: Vec<u64> = last.iter().map(|l| l.0).collect();
    let want: Vec<[f64; 3]> = last.iter().map(|l| l.1).collect();
    // Loaded on 1 rank and on 3×2×2: every particle's last force, by id, and the counters.
    for parts in [[1, 1, 1], [3, 2, 2]] {
        let got = on_ranks(s, &even(parts), true, |_, f| {
            let mut host = HostCoupling::new(f, Default::default()).unwrap();
            state::load(&hostfile, f, Some(&mut host)).unwrap();
            let mut back = vec![[0.0; 3]; ids.len()];
            host.last_forces_in(f, &ids, &mut back).unwrap();
            (back, host.coupling().md_step())
        });
        for (back, step) in got {
            assert_eq!(back, want, "parts {parts:?}");
            assert_eq!(step, md_step, "parts {parts:?}");
        }
    }
    assert_eq!(std::fs::read(&good).unwrap(), file, "a refused save wrote");
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A split save killed halfway (rank 0's write) fails on every rank with rank 0's message and
/// leaves the previous checkpoint, which loads.
#[test]
fn an_interrupted_split_save_leaves_the_previous_file() {
    let dir = temp_dir("ckpt-split-kill");
    let path = dir.join("run.state");
    let s = Setup {
        precision: Precision::F64,
        walls: true,
    };
    let out = on_ranks(s, &even([2, 2, 1]), false, |_, f| {
        run(f, 0, N);
        state::save(&path, f, None).unwrap();
        let saved = state::to_bytes(f, None).unwrap();
        run(f, N, 4);
        let half = saved.len() / 2;
        let e = state::save_interrupted(&path, f, None, half)
            .unwrap_err()
            .to_string();
        state::load(&path, f, None).unwrap();
        let steps = f.steps_done();
        (saved, e, steps, state::to_bytes(f, None).unwrap())
    });
    let saved = &out[0].0;
    assert_eq!(&std::fs::read(&path).unwrap(), saved, "the previous file");
    for (r, (_, e, steps, again)) in out.iter().enumerate() {
        assert!(e.contains("save interrupted"), "rank {r}: {e}");
        assert_eq!(e, &out[0].1, "rank {r}");
        assert_eq!(*steps, N, "rank {r}");
        if r == 0 {
            assert_eq!(again, saved);
        }
    }
    std::fs::remove_dir_all(&dir).unwrap();
}
