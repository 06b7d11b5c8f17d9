//! The C ABI on a fluid split over a host's ranks (issue 14): the host's transport table (here
//! over the in-process ranks, as an MPI host's would be over its communicator), cuts from the
//! host's sub-boxes (`fluctlb_grid_cuts`, an uneven 30 nodes over 4 ranks), particles held by
//! any rank. Forces are bitwise those of the undivided solvent, observables global (the same
//! bits on every rank, the undivided values to round-off), and a failure on one rank is the
//! same failure on all.

use std::ffi::CStr;
use std::ptr::{null, null_mut};

use fluctlb::capi::*;
use fluctlb::comm::host::in_process_table;
use fluctlb::comm::{in_process, Transport};

const SHAPE: [u64; 3] = [30, 6, 5];

fn builder() -> *mut FluctlbParamBuilder {
    let b = fluctlb_params_new();
    for (k, v) in [
        ("shape", "30 6 5"),
        ("agrid", "1"),
        ("tau", "0.02"),
        ("dt", "0.01"),
        ("viscosity", "2"),
        ("kT", "1"),
        ("friction", "5"),
        ("seed", "11"),
        ("threads", "1"),
    ] {
        let (k, v) = (
            std::ffi::CString::new(k).unwrap(),
            std::ffi::CString::new(v).unwrap(),
        );
        assert_eq!(unsafe { fluctlb_params_set(b, k.as_ptr(), v.as_ptr()) }, 0);
    }
    b
}

fn message(h: *mut FluctlbSolvent) -> String {
    unsafe { CStr::from_ptr(fluctlb_last_error(h)) }
        .to_string_lossy()
        .into_owned()
}

/// Cuts of LAMMPS-like sub-boxes: `px` equal slabs along x.
fn cuts(px: usize) -> Vec<u64> {
    let mut c = Vec::new();
    for (a, parts) in [px, 1, 1].into_iter().enumerate() {
        let split: Vec<f64> = (0..=parts).map(|p| p as f64 / parts as f64).collect();
        let mut out = vec![0u64; parts + 1];
        let rc = unsafe { fluctlb_grid_cuts(SHAPE[a], parts, split.as_ptr(), out.as_mut_ptr()) };
        assert_eq!(rc, 0);
        c.extend(out);
    }
    c
}

/// Particles: positions spread over the box, velocities, ids 0..n.
fn gas(n: usize) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
    let mut x = Vec::new();
    let mut v = Vec::new();
    for i in 0..n {
        let f = i as f64;
        x.push([
            (f * 7.31 + 0.2) % 30.0,
            (f * 1.77 + 0.4) % 6.0,
            (f * 2.13 + 0.1) % 5.0,
        ]);
        v.push([0.1 * (f * 0.7).sin(), 0.1 * (f * 1.3).cos(), 0.05]);
    }
    (x, v)
}

/// What a rank (or the undivided solvent) reports after `steps` coupled MD steps: forces of
/// its particles by id, [kinetic kT, thermal kT, mass, fluid p, total p], and the last forces
/// of every particle after "migration" (asked for by id, whoever computed them).
type Report = (Vec<(u64, [u64; 3])>, Vec<f64>, Vec<[f64; 3]>);

/// Particle i is held by rank `holder(i)`: its slab for most, another one for every 5th.
fn run_rank(
    h: *mut FluctlbSolvent,
    rank: usize,
    ranks: usize,
    x0: &[[f64; 3]],
    v: &[[f64; 3]],
    steps: usize,
) -> Report {
    let holder = |i: usize| {
        let slab = ((x0[i][0] / 30.0) * ranks as f64) as usize;
        if i.is_multiple_of(5) {
            (slab + 1) % ranks
        } else {
            slab
        }
    };
    let mine: Vec<usize> = (0..x0.len()).filter(|&i| holder(i) == rank).collect();
    let ids: Vec<u64> = mine.iter().map(|&i| i as u64).collect();
    let mut x: Vec<f64> = mine.iter().flat_map(|&i| x0[i]).collect();
    let vs: Vec<f64> = mine.iter().flat_map(|&i| v[i]).collect();
    let mut f = vec![0.0; x.len()];
    for _ in 0..steps {
        let rc = unsafe {
            fluctlb_solvent_next_forces(
                h,
                ids.len(),
                x.as_ptr(),
                vs.as_ptr(),
                ids.as_ptr(),
                null(),
                f.as_mut_ptr(),
            )
        };
        assert_eq!(rc, 0, "{}", message(h));
        assert_eq!(unsafe { fluctlb_solvent_end_step(h) }, 0, "{}", message(h));
        for (k, xk) in x.iter_mut().enumerate() {
            *xk += 0.01 * vs[k];
        }
    }
    let forces = ids
        .iter()
        .zip(f.chunks_exact(3))
        .map(|(&id, f)| (id, [f[0].to_bits(), f[1].to_bits(), f[2].to_bits()]))
        .collect();
    let mut obs = vec![0.0; 9];
    let (mut kt, mut tkt, mut mass) = (0.0, 0.0, 0.0);
    let (mut p, mut total) = ([0.0; 3], [0.0; 3]);
    let m = vec![1.0; ids.len()];
    unsafe {
        assert_eq!(
            fluctlb_solvent_observables(h, p.as_mut_ptr(), &mut kt, null_mut(), null_mut()),
            0
        );
        assert_eq!(fluctlb_solvent_fluid_stats(h, &mut tkt, &mut mass), 0);
        assert_eq!(
            fluctlb_solvent_total_momentum(
                h,
                0,
                ids.len(),
                m.as_ptr(),
                vs.as_ptr(),
                total.as_mut_ptr()
            ),
            0
        );
    }
    obs[..3].copy_from_slice(&[kt, tkt, mass]);
    obs[3..6].copy_from_slice(&p);
    obs[6..].copy_from_slice(&total);
    // The particles "migrated": rank r asks for those the next rank held.
    let asked: Vec<u64> = (0..x0.len() as u64)
        .filter(|&i| holder(i as usize) == (rank + 1) % ranks)
        .collect();
    let mut last = vec![[0.0; 3]; asked.len()];
    let rc = unsafe {
        fluctlb_solvent_last_forces(h, asked.len(), asked.as_ptr(), last.as_mut_ptr().cast())
    };
    assert_eq!(rc, 0, "{}", message(h));
    (forces, obs, last)
}

fn split_run(px: usize, steps: usize) -> Vec<Report> {
    let (x, v) = gas(40);
    let ranks = in_process(px);
    let c = cuts(px);
    std::thread::scope(|s| {
        let hs: Vec<_> = ranks
            .iter()
            .map(|t| {
                let (c, x, v) = (&c, &x, &v);
                s.spawn(move || {
                    let b = builder();
                    let tb = in_process_table(t);
                    let parts = [px as u64, 1, 1];
                    let mut h = null_mut();
                    let rc = unsafe {
                        fluctlb_solvent_new_split(b, &tb, parts.as_ptr(), c.as_ptr(), &mut h)
                    };
                    assert_eq!(rc, 0, "{}", message(null_mut()));
                    let r = run_rank(h, t.rank(), px, x, v, steps);
                    unsafe {
                        fluctlb_solvent_free(h);
                        fluctlb_params_free(b);
                    }
                    r
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    })
}

#[test]
fn grid_cuts_give_each_node_to_the_slab_of_its_centre() {
    // 30 nodes over 4 slabs of 7.5: node 7's centre 7.5 lies on the cut, in the upper slab.
    assert_eq!(cuts(4)[..5], [0, 7, 15, 22, 30]);
    let split = [0.0, 0.3, 1.0];
    let mut out = [0u64; 3];
    assert_eq!(
        unsafe { fluctlb_grid_cuts(10, 2, split.as_ptr(), out.as_mut_ptr()) },
        0
    );
    assert_eq!(out, [0, 3, 10]); // centres 0.5, 1.5, 2.5 below 3.0
                                 // A slab that holds no node centre is refused, naming it.
    let split = [0.0, 0.01, 1.0];
    let rc = unsafe { fluctlb_grid_cuts(10, 2, split.as_ptr(), out.as_mut_ptr()) };
    assert_eq!(rc, 1);
    let msg = unsafe { CStr::from_ptr(fluctlb_last_error(null())) }.to_string_lossy();
    assert!(
        msg.contains("slab 0") && msg.contains("at least one"),
        "{msg}"
    );
    let split = [0.0, 0.6, 0.5, 1.0];
    let mut out = [0u64; 4];
    let rc = unsafe { fluctlb_grid_cuts(10, 3, split.as_ptr(), out.as_mut_ptr()) };
    assert_eq!(rc, 1);
}

#[test]
fn split_solvent_forces_bitwise_and_observables_global() {
    let steps = 6;
    let whole = split_run(1, steps).remove(0);
    assert_eq!(whole.0.len(), 40);
    assert!(whole
        .0
        .iter()
        .all(|(_, f)| f.iter().all(|&b| f64::from_bits(b) != 0.0)));
    for px in [2, 4] {
        let reps = split_run(px, steps);
        assert!(reps.iter().all(|r| !r.0.is_empty() && !r.2.is_empty()));
        // Forces: bitwise those of the undivided solvent, whichever rank held the particle.
        let mut f: Vec<_> = reps.iter().flat_map(|r| r.0.clone()).collect();
        f.sort();
        let mut w = whole.0.clone();
        w.sort();
        assert!(f == w, "forces differ on {px} ranks");
        // Observables: the same bits on every rank, the undivided values to round-off.
        for r in &reps {
            assert!(r
                .1
                .iter()
                .zip(&reps[0].1)
                .all(|(a, b)| a.to_bits() == b.to_bits()));
        }
        for (k, (a, b)) in reps[0].1.iter().zip(&whole.1).enumerate() {
            assert!(
                (a - b).abs() <= 1e-12 * b.abs().max(1.0),
                "observable {k}: {a} vs {b}"
            );
        }
        // Last forces found across ranks (the "migrated" particles): the undivided values.
        let all: std::collections::HashMap<u64, [u64; 3]> = w.iter().copied().collect();
        for (rank, r) in reps.iter().enumerate() {
            let next = &reps[(rank + 1) % px].0;
            assert_eq!(r.2.len(), next.len());
            for (got, (id, _)) in r.2.iter().zip(next) {
                assert_eq!(got.map(f64::to_bits), all[id], "rank {rank} id {id}");
            }
        }
    }
}

#[test]
fn a_failure_on_one_rank_is_the_same_failure_on_all() {
    let ranks = in_process(3);
    let c = {
        let mut c = vec![0, 10, 20, 30];
        c.extend([0, 6, 0, 5]);
        c
    };
    let msgs: Vec<(String, String)> = std::thread::scope(|s| {
        let hs: Vec<_> = ranks
            .iter()
            .map(|t| {
                let c = &c;
                s.spawn(move || {
                    let b = builder();
                    let tb = in_process_table(t);
                    let parts = [3u64, 1, 1];
                    let mut h = null_mut();
                    // Rank 2 cuts differently: every rank refuses.
                    let mut mine = c.clone();
                    if t.rank() == 2 {
                        mine[1] = 11;
                    }
                    let rc = unsafe {
                        fluctlb_solvent_new_split(b, &tb, parts.as_ptr(), mine.as_ptr(), &mut h)
                    };
                    assert_eq!(rc, 1);
                    assert!(h.is_null());
                    let made = message(null_mut());
                    let rc = unsafe {
                        fluctlb_solvent_new_split(b, &tb, parts.as_ptr(), c.as_ptr(), &mut h)
                    };
                    assert_eq!(rc, 0, "{}", message(null_mut()));
                    // Rank 1 passes a NULL array: every rank fails with its message (no hang).
                    let x = [1.0, 1.0, 1.0];
                    let xp = if t.rank() == 1 { null() } else { x.as_ptr() };
                    let (id, mut f) = ([t.rank() as u64], [0.0; 3]);
                    let rc = unsafe {
                        fluctlb_solvent_next_forces(
                            h,
                            1,
                            xp,
                            x.as_ptr(),
                            id.as_ptr(),
                            null(),
                            f.as_mut_ptr(),
                        )
                    };
                    assert_eq!(rc, 1);
                    let forced = message(h);
                    // Duplicate ids over ranks: refused on every rank.
                    let rc = unsafe {
                        fluctlb_solvent_next_forces(
                            h,
                            1,
                            x.as_ptr(),
                            x.as_ptr(),
                            [0u64].as_ptr(),
                            null(),
                            f.as_mut_ptr(),
                        )
                    };
                    assert_eq!(rc, 1);
                    let dup = message(h);
                    unsafe {
                        fluctlb_solvent_free(h);
                        fluctlb_params_free(b);
                    }
                    (made, format!("{forced} | {dup}"))
                })
            })
            .collect();
        hs.into_iter().map(|h| h.join().unwrap()).collect()
    });
    for m in &msgs {
        assert_eq!(m, &msgs[0]);
    }
    assert!(msgs[0].0.contains("differ between ranks"), "{}", msgs[0].0);
    assert!(msgs[0].1.contains("x = NULL"), "{}", msgs[0].1);
    assert!(
        msgs[0].1.contains("must be unique over all ranks"),
        "{}",
        msgs[0].1
    );
}
