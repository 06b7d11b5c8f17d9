//! The fluid split into subdomains (issue 13.1): a non-cubic box cut 1×1×1, 2×1×1, 2×2×1,
//! 3×2×2 (and unevenly), each subdomain in its own thread with the in-process transport,
//! runs bitwise the same as one block: noise (keyed by the global node), a body force, a
//! moving wall and a wall at rest on the global z faces, a solid sphere cut by the subdomain
//! faces, a non-uniform initial state (written partly into ghosts, returned to the owners),
//! and coupled particles (two MD steps per LB step, moving across the subdomain faces and the
//! periodic ones, each rank holding an arbitrary shuffled share). The MPI transport is held to
//! the same test.

use fluctlb::comm::{in_process, Transport};
use fluctlb::lattice::subdomain::Decomposition;
use fluctlb::{Coupling, CouplingParams, Face, Fluid, FluidParams, Particles, Precision};

mod split_setup;
use split_setup::{params, solid_mask, SHAPE};

const STEPS: u64 = 60;
/// MD steps per LB step, MD time step, particle mass.
const K: u64 = 2;
const DT: f64 = 0.5;
const MASS: f64 = 3.0;
const PARTICLES: usize = 150;

/// A particle: id, position, velocity.
type Particle = (u64, [f64; 3], [f64; 3]);
/// Particle forces by id.
type Forces = Vec<(u64, [f64; 3])>;

/// Particles all over the box (between the walls), from a fixed pseudo-random sequence.
fn particles() -> Vec<Particle> {
    let mut x = 0x9e37_79b9_7f4a_7c15u64;
    let mut next = || {
        x ^= x << 13;
        x ^= x >> 7;
        x ^= x << 17;
        (x >> 11) as f64 / (1u64 << 53) as f64
    };
    (0..PARTICLES)
        .map(|k| {
            let r = std::array::from_fn(|a| next() * SHAPE[a] as f64);
            let v = std::array::from_fn(|_| 0.05 * (next() - 0.5));
            (1000 + 7 * k as u64, r, v)
        })
        .collect()
}

/// A shear wave plus a density ripple, by global node.
fn initial(g: [usize; 3]) -> (f64, [f64; 3]) {
    let k = 2.0 * std::f64::consts::PI;
    let (x, y, z) = (g[0] as f64, g[1] as f64, g[2] as f64);
    (
        1.0 + 0.01 * (k * x / 12.0).sin(),
        [
            0.01 * (k * y / 10.0).cos(),
            0.005 * (k * z / 9.0).sin(),
            0.0,
        ],
    )
}

/// Set up the fluid of one subdomain (the whole box for one), run, and return its pre-collision
/// populations by global node (x fastest).
fn run_part(
    p: FluidParams,
    d: &Decomposition,
    t: Box<dyn Transport>,
    mut mine: Vec<Particle>,
    overlap: bool,
) -> (Vec<(u64, [f64; 19])>, Forces) {
    let sub = d.subdomain(t.rank()).unwrap();
    let b = sub.block.clone();
    let mut f = Fluid::new_subdomain(p, sub, t).unwrap();
    f.set_threads(1).unwrap();
    f.set_overlap(overlap);
    f.add_wall(Face::ZLo, [0.0; 3]).unwrap();
    f.add_wall(Face::ZHi, [0.02, 0.0, 0.0]).unwrap();
    let glob = |x: usize, y: usize, z: usize| [x + b.offset[0], y + b.offset[1], z + b.offset[2]];
    f.set_solid(solid_mask(&b)).unwrap();
    f.set_equilibrium(|x, y, z| initial(glob(x, y, z))).unwrap();
    let c = Coupling::new(
        &f,
        CouplingParams {
            friction: 0.4,
            dt: DT,
            seed: 5,
            ..Default::default()
        },
    )
    .unwrap();
    let mut c = c;
    let mut forces = vec![[0.0; 3]; mine.len()];
    for _ in 0..STEPS * K {
        let ids: Vec<u64> = mine.iter().map(|m| m.0).collect();
        let pos: Vec<[f64; 3]> = mine.iter().map(|m| m.1).collect();
        let vel: Vec<[f64; 3]> = mine.iter().map(|m| m.2).collect();
        let q = Particles {
            positions: &pos,
            velocities: &vel,
            ids: Some(&ids),
            friction: None,
            coupled: None,
        };
        c.forces(&mut f, q, &mut forces).unwrap();
        // Euler steps, reflected at the z walls; x and y wrap through the periodic faces.
        for (m, fo) in mine.iter_mut().zip(&forces) {
            for a in 0..3 {
                m.2[a] += fo[a] * DT / MASS;
                m.1[a] += m.2[a] * DT;
            }
            let l = SHAPE[2] as f64;
            if !(0.0..=l).contains(&m.1[2]) {
                m.1[2] = m.1[2].clamp(0.0, l);
                m.2[2] = -m.2[2];
            }
        }
        c.end_step(&mut f).unwrap();
    }
    assert_eq!(f.steps_done(), STEPS);
    let fo = mine.iter().zip(forces).map(|(m, fo)| (m.0, fo)).collect();
    let mut out = Vec::new();
    for z in 0..b.shape[2] {
        for y in 0..b.shape[1] {
            for x in 0..b.shape[0] {
                out.push((b.global_index(x, y, z), f.populations_at(x, y, z)));
            }
        }
    }
    (out, fo)
}

/// The populations of the run on the subdomains of `d`, in global order, and the last
/// particle forces by id. Rank r holds the particles k with (7k + r) mod ranks = 0, a share
/// unrelated to where they are, in reversed order. With `overlap`, the ghost exchange overlaps
/// the interior update.
fn split_run(p: &FluidParams, d: Decomposition, overlap: bool) -> (Vec<[f64; 19]>, Forces) {
    let n = d.len();
    let ranks = in_process(n);
    let all_p = particles();
    let parts: Vec<_> = std::thread::scope(|s| {
        let hs: Vec<_> = ranks
            .into_iter()
            .map(|t| {
                let r = t.rank();
                let mut mine: Vec<Particle> = all_p
                    .iter()
                    .enumerate()
                    .filter(|(k, _)| (k * 7 + r) % n == 0)
                    .map(|(_, m)| *m)
                    .collect();
                mine.reverse();
                let (p, d) = (p.clone(), &d);
                s.spawn(move || run_part(p, d, Box::new(t), mine, overlap))
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    let mut all = vec![None; SHAPE.iter().product()];
    let mut forces = Vec::new();
    for (nodes, fo) in parts {
        for (g, n) in nodes {
            assert!(all[g as usize].replace(n).is_none(), "node {g} owned twice");
        }
        forces.extend(fo);
    }
    forces.sort_by_key(|f| f.0);
    assert_eq!(forces.len(), PARTICLES);
    let pops = all
        .into_iter()
        .map(|n| n.expect("every node owned"))
        .collect();
    (pops, forces)
}

fn bits(v: &[[f64; 19]]) -> Vec<u64> {
    v.iter().flatten().map(|x| x.to_bits()).collect()
}

#[test]
fn split_runs_are_bitwise_the_run_of_one_block() {
    for precision in [Precision::F64, Precision::F32] {
        let p = params(precision);
        let (whole, whole_f) = split_run(&p, Decomposition::even(SHAPE, [1, 1, 1]).unwrap(), true);
        // The run is not trivial: the fluid moved, the particles felt it.
        assert!(whole.iter().any(|n| (n[1] - n[2]).abs() > 1e-4));
        assert!(whole_f.iter().all(|f| f.1 != [0.0; 3]));
        // With and without the exchange overlapped by the interior (z only: the step fuses
        // the coupling's velocity pass instead when it is lent the buffer).
        let mut splits = vec![
            Decomposition::even(SHAPE, [2, 1, 1]).unwrap(),
            Decomposition::even(SHAPE, [1, 1, 2]).unwrap(),
            Decomposition::even(SHAPE, [1, 3, 1]).unwrap(),
            Decomposition::even(SHAPE, [2, 2, 1]).unwrap(),
            Decomposition::even(SHAPE, [3, 2, 2]).unwrap(),
            // Uneven, one-node-thin parts; the z cut between the walls.
            Decomposition::from_cuts(
                SHAPE,
                [vec![0, 1, 7, 12], vec![0, 9, 10], vec![0, 4, 9]],
                [3, 2, 2],
            )
            .unwrap(),
        ];
        if precision == Precision::F32 {
            splits.truncate(3);
        }
        let n = splits.len();
        for (k, d) in splits.into_iter().enumerate() {
            let parts = d.parts();
            for overlap in [true, false].into_iter().take(1 + usize::from(k + 2 >= n)) {
                let (got, got_f) = split_run(&p, d.clone(), overlap);
                assert!(
                bits(&got) == bits(&whole),
                "{precision:?}, parts {parts:?}, overlap {overlap}: populations differ from the undivided run"
            );
                let fbits = |f: &[(u64, [f64; 3])]| -> Vec<(u64, [u64; 3])> {
                    f.iter().map(|(i, v)| (*i, v.map(f64::to_bits))).collect()
                };
                assert!(
                    fbits(&got_f) == fbits(&whole_f),
                    "{precision:?}, parts {parts:?}, overlap {overlap}: particle forces differ"
                );
            }
        }
    }
}

/// Bad input on one rank fails the collective call on every rank (none waits for the failed
/// one), naming the cause there; what a split fluid cannot do yet is refused by name.
#[test]
fn bad_input_on_one_rank_fails_every_rank() {
    let d = Decomposition::even(SHAPE, [2, 1, 2]).unwrap();
    let ranks = in_process(d.len());
    let errors: Vec<[String; 4]> = std::thread::scope(|s| {
        let hs: Vec<_> = ranks
            .into_iter()
            .map(|t| {
                let d = &d;
                s.spawn(move || {
                    let r = t.rank();
                    let sub = d.subdomain(r).unwrap();
                    let len = sub.block.len();
                    let mut f =
                        Fluid::new_subdomain(params(Precision::F64), sub, Box::new(t)).unwrap();
                    let mask = vec![false; if r == 1 { len + 1 } else { len }];
                    let e_mask = f.set_solid(mask).unwrap_err().to_string();
                    let c = Coupling::new(&f, CouplingParams::default()).unwrap();
                    let bad = if r == 2 { f64::NAN } else { 1.0 };
                    let (pos, vel, ids) = ([[bad, 1.0, 1.0]], [[0.0; 3]], [r as u64]);
                    let q = Particles {
                        positions: &pos,
                        velocities: &vel,
                        ids: Some(&ids),
                        friction: None,
                        coupled: None,
                    };
                    let mut out = [[0.0; 3]];
                    let e_nan = c.forces(&mut f, q, &mut out).unwrap_err().to_string();
                    let good = [[1.0; 3]];
                    let q = Particles {
                        positions: &good,
                        ids: None,
                        ..q
                    };
                    let e_ids = c.forces(&mut f, q, &mut out).unwrap_err().to_string();
                    // Still in step: the failed calls left every rank able to go on.
                    f.run(3).unwrap();
                    // A checkpoint with a host coupling passed by rank 1 only
                    // (tests/checkpoint_split.rs): refused by every rank.
                    let host = fluctlb::coupling::HostCoupling::new(&f, Default::default());
                    let host = host.unwrap();
                    let e_save = fluctlb::io::state::to_bytes(&f, (r == 1).then_some(&host))
                        .unwrap_err()
                        .to_string();
                    [e_mask, e_nan, e_ids, e_save]
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for (r, [mask, nan, ids, save]) in errors.iter().enumerate() {
        if r == 1 {
            assert!(mask.contains("solid mask length = 301"), "{mask}");
        } else {
            assert!(mask.contains("the call on another rank"), "{mask}");
        }
        if r == 2 {
            assert!(
                nan.contains("particle 0") && nan.contains("finite"),
                "{nan}"
            );
        } else {
            assert!(nan.contains("the call on another rank"), "{nan}");
        }
        assert!(ids.contains("ids = not given"), "{ids}");
        assert!(save.contains("checkpoint of a split fluid"), "{save}");
    }
}

/// A run that goes unstable inside one rank's block stops every rank at the same step with the
/// message of the undivided run (the same global node named).
#[test]
fn instability_in_one_block_is_reported_alike_by_every_rank() {
    let run = |parts: [usize; 3]| -> Vec<String> {
        let d = Decomposition::even(SHAPE, parts).unwrap();
        let ranks = in_process(d.len());
        std::thread::scope(|s| {
            let hs: Vec<_> = ranks
                .into_iter()
                .map(|t| {
                    let d = &d;
                    s.spawn(move || {
                        let sub = d.subdomain(t.rank()).unwrap();
                        let o = sub.block.offset;
                        let p = FluidParams {
                            shape: SHAPE,
                            ..Default::default()
                        };
                        let mut f = Fluid::new_subdomain(p, sub, Box::new(t)).unwrap();
                        // One supersonic node at global (9, 7, 2).
                        f.set_equilibrium(|x, y, z| {
                            let hot = [x + o[0], y + o[1], z + o[2]] == [9, 7, 2];
                            (1.0, [if hot { 0.9 } else { 0.0 }, 0.0, 0.0])
                        })
                        .unwrap();
                        f.run(5).unwrap_err().to_string()
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().unwrap()).collect()
        })
    };
    let whole = run([1, 1, 1]);
    assert!(whole[0].contains("node (9, 7, 2)"), "{}", whole[0]);
    for parts in [[2, 2, 1], [3, 2, 2]] {
        for (r, e) in run(parts).iter().enumerate() {
            assert_eq!(e, &whole[0], "parts {parts:?}, rank {r}");
        }
    }
}
