//! The C ABI (src/capi): status codes and messages, null pointers, the step bookkeeping of
//! `HostCoupling` (repeated calls without side effect, one LB step per τ/Δt MD steps),
//! conservation, and bitwise agreement with the native MD.

use std::ffi::CStr;
use std::ptr::{null, null_mut};

use fluctlb::capi::*;
use fluctlb::{CouplingParams, Fluid, FluidParams, System};

fn params() -> FluctlbParams {
    let mut p = std::mem::MaybeUninit::<FluctlbParams>::uninit();
    assert_eq!(unsafe { fluctlb_params_default(p.as_mut_ptr()) }, 0);
    let mut p = unsafe { p.assume_init() };
    p.shape = [6, 6, 6];
    p.tau = 0.02;
    p.dt = 0.01;
    p.viscosity = 2.0;
    p.kt = 1.0;
    p.friction = 5.0;
    p.seed = 11;
    p.threads = 1;
    p
}

fn new(p: &FluctlbParams) -> Result<*mut FluctlbSolvent, (i32, String)> {
    let mut h = null_mut();
    let rc = unsafe { fluctlb_solvent_new(p, &mut h) };
    if rc == 0 {
        Ok(h)
    } else {
        assert!(h.is_null());
        let msg = unsafe { CStr::from_ptr(fluctlb_last_error(null())) };
        Err((rc, msg.to_string_lossy().into_owned()))
    }
}

fn message(h: *mut FluctlbSolvent) -> String {
    unsafe { CStr::from_ptr(fluctlb_last_error(h)) }
        .to_string_lossy()
        .into_owned()
}

#[test]
fn bad_parameters_give_code_and_message() {
    let mut p = params();
    p.viscosity = -1.0;
    let (rc, msg) = new(&p).unwrap_err();
    assert_eq!(rc, FluctlbStatus::FLUCTLB_INVALID_PARAMETER as i32);
    assert!(msg.contains("viscosity = -1"), "{msg}");
    let mut p = params();
    p.dt = 0.015;
    let (_, msg) = new(&p).unwrap_err();
    assert!(msg.contains("tau/dt = 1.333"), "{msg}");
    let mut p = params();
    p.ghost = 7;
    let (_, msg) = new(&p).unwrap_err();
    assert!(msg.contains("ghost = 7: 0 (zero) or 1 (trt)"), "{msg}");
    // NULL arguments are refused, never dereferenced.
    assert_eq!(
        unsafe { fluctlb_solvent_new(null(), &mut null_mut()) },
        1,
        "NULL params"
    );
    assert_eq!(unsafe { fluctlb_solvent_new(&params(), null_mut()) }, 1);
    let msg = unsafe { CStr::from_ptr(fluctlb_last_error(null())) };
    assert!(msg.to_str().unwrap().contains("out = NULL"));
    assert_eq!(unsafe { fluctlb_params_default(null_mut()) }, 1);
    unsafe { fluctlb_solvent_free(null_mut()) };
}

#[test]
fn null_arrays_and_zero_particles() {
    let h = new(&params()).unwrap();
    // A rank with no atoms passes n = 0 and NULL arrays: fine.
    let rc = unsafe { fluctlb_solvent_forces(h, 0, 0, null(), null(), null(), null(), null_mut()) };
    assert_eq!(rc, 0, "{}", message(h));
    // n > 0 with NULL is refused with the argument named, and the handle keeps the message.
    let x = [1.0; 3];
    let rc =
        unsafe { fluctlb_solvent_forces(h, 1, 1, x.as_ptr(), null(), null(), null(), null_mut()) };
    assert_eq!(rc, 1);
    assert!(
        message(h).contains("v = NULL: must point to 3 values"),
        "{}",
        message(h)
    );
    let rc = unsafe { fluctlb_solvent_add_wall(h, 9, null()) };
    assert_eq!(rc, 1);
    assert!(message(h).contains("face = 9"));
    assert_eq!(
        unsafe {
            fluctlb_solvent_forces(null_mut(), 0, 0, null(), null(), null(), null(), null_mut())
        },
        1
    );
    unsafe { fluctlb_solvent_free(h) };
}

struct Gas {
    x: Vec<f64>,
    v: Vec<f64>,
    ids: Vec<u64>,
}

fn gas(n: usize) -> Gas {
    // Deterministic scattered positions and velocities.
    let x = (0..3 * n)
        .map(|i| (i as f64 * 0.618_033_988_75).fract() * 6.0)
        .collect();
    let v = (0..3 * n)
        .map(|i| (i as f64 * 0.414_213_562).fract() - 0.5)
        .collect();
    Gas {
        x,
        v,
        ids: (0..n as u64).collect(),
    }
}

#[test]
fn repeated_calls_have_no_side_effect_and_steps_are_consecutive() {
    let h = new(&params()).unwrap();
    let g = gas(20);
    let mut f1 = vec![0.0; 60];
    let mut f2 = vec![0.0; 60];
    let call = |step: u64, out: &mut [f64]| unsafe {
        fluctlb_solvent_forces(
            h,
            step,
            20,
            g.x.as_ptr(),
            g.v.as_ptr(),
            g.ids.as_ptr(),
            null(),
            out.as_mut_ptr(),
        )
    };
    let obs = || {
        let (mut p, mut kt, mut lb, mut md) = ([0.0; 3], 0.0, 0, 0);
        assert_eq!(
            unsafe { fluctlb_solvent_observables(h, p.as_mut_ptr(), &mut kt, &mut lb, &mut md) },
            0
        );
        (p, lb, md)
    };
    assert_eq!(call(5, &mut f1), 0);
    let after_first = obs();
    for _ in 0..3 {
        assert_eq!(call(5, &mut f2), 0);
    }
    assert_eq!(f1, f2, "repeated call returns the same forces");
    assert_eq!(obs(), after_first, "and has no side effect on the fluid");
    // Reordered particles get their own forces back (matched by id).
    let mut rev = vec![0.0; 3];
    let (xr, vr, idr) = (&g.x[57..60], &g.v[57..60], [19u64]);
    assert_eq!(
        unsafe {
            fluctlb_solvent_forces(
                h,
                5,
                1,
                xr.as_ptr(),
                vr.as_ptr(),
                idr.as_ptr(),
                null(),
                rev.as_mut_ptr(),
            )
        },
        0
    );
    assert_eq!(rev, f1[57..60]);
    // k = τ/Δt = 2: the fluid steps after every second MD step.
    assert_eq!(call(6, &mut f2), 0);
    assert_eq!(obs().1, 0);
    assert_eq!(call(7, &mut f2), 0);
    assert_eq!((obs().1, obs().2), (1, 2));
    assert_eq!(unsafe { fluctlb_solvent_end_step(h) }, 0);
    assert_eq!(
        unsafe { fluctlb_solvent_end_step(h) },
        0,
        "a second close is a no-op"
    );
    assert_eq!((obs().1, obs().2), (1, 3));
    assert_eq!(call(8, &mut f2), 0);
    assert_eq!(
        obs().2,
        3,
        "the step closed by end_step is not closed again"
    );
    // Skipping or going back is refused with the steps named.
    assert_eq!(call(10, &mut f2), 1);
    assert!(
        message(h).contains("step = 10: must be 8"),
        "{}",
        message(h)
    );
    assert_eq!(call(3, &mut f2), 1);
    unsafe { fluctlb_solvent_free(h) };
}

#[test]
fn same_trajectory_as_native_md_and_momentum_conserved() {
    // Velocity Verlet written against the C ABI, as the LAMMPS fix drives it, vs fluctlb::System.
    let p = params();
    let h = new(&p).unwrap();
    let n = 30;
    let g = gas(n);
    let (mut x, mut v) = (g.x.clone(), g.v.clone());
    let mut f = vec![0.0; 3 * n];
    let mass = vec![1.0; n];
    let dt = p.dt;
    let total = |v: &[f64]| {
        let mut out = [0.0; 3];
        assert_eq!(
            unsafe {
                fluctlb_solvent_total_momentum(h, 0, n, mass.as_ptr(), v.as_ptr(), out.as_mut_ptr())
            },
            0
        );
        out
    };
    let p0 = total(&v);
    for step in 0..100u64 {
        for k in 0..3 * n {
            v[k] += 0.5 * dt * f[k];
            x[k] += dt * v[k];
        }
        let rc = unsafe {
            fluctlb_solvent_forces(
                h,
                step,
                n,
                x.as_ptr(),
                v.as_ptr(),
                g.ids.as_ptr(),
                null(),
                f.as_mut_ptr(),
            )
        };
        assert_eq!(rc, 0, "{}", message(h));
        for k in 0..3 * n {
            v[k] += 0.5 * dt * f[k];
        }
        assert_eq!(unsafe { fluctlb_solvent_end_step(h) }, 0);
        let pt = total(&v);
        for a in 0..3 {
            assert!((pt[a] - p0[a]).abs() < 1e-12, "momentum {pt:?} vs {p0:?}");
        }
    }
    let fluid = Fluid::new(FluidParams {
        shape: [6, 6, 6],
        tau: p.tau,
        viscosity: p.viscosity,
        kt: p.kt,
        seed: p.seed,
        ..Default::default()
    })
    .unwrap();
    let mut sys = System::new(
        fluid,
        CouplingParams {
            friction: p.friction,
            dt,
            seed: p.seed,
            ..Default::default()
        },
    )
    .unwrap();
    for i in 0..n {
        let r = [g.x[3 * i], g.x[3 * i + 1], g.x[3 * i + 2]];
        let u = [g.v[3 * i], g.v[3 * i + 1], g.v[3 * i + 2]];
        sys.add_particle(0, 1.0, r, u).unwrap();
    }
    sys.run(100).unwrap();
    let mut worst: f64 = 0.0;
    for i in 0..n {
        for a in 0..3 {
            let d = (x[3 * i + a] - sys.unwrapped[i][a]).abs();
            worst = worst.max(d);
        }
    }
    assert!(worst < 1e-11, "positions differ by {worst}");
    let ps = sys.total_momentum();
    let pc = total(&v);
    for a in 0..3 {
        assert!((ps[a] - pc[a]).abs() < 1e-11);
    }
    unsafe { fluctlb_solvent_free(h) };
}

#[test]
fn state_round_trip_through_the_abi() {
    let h = new(&params()).unwrap();
    let g = gas(8);
    let mut f = vec![0.0; 24];
    let step = |h: *mut FluctlbSolvent, s: u64, f: &mut [f64]| unsafe {
        fluctlb_solvent_forces(
            h,
            s,
            8,
            g.x.as_ptr(),
            g.v.as_ptr(),
            g.ids.as_ptr(),
            null(),
            f.as_mut_ptr(),
        )
    };
    for s in 0..7 {
        assert_eq!(step(h, s, &mut f), 0);
    }
    let (mut data, mut len) = (null(), 0usize);
    assert_eq!(
        unsafe { fluctlb_solvent_save_state(h, &mut data, &mut len) },
        0
    );
    let saved = unsafe { std::slice::from_raw_parts(data, len) }.to_vec();
    let h2 = new(&params()).unwrap();
    assert_eq!(
        unsafe { fluctlb_solvent_load_state(h2, saved.as_ptr(), saved.len()) },
        0
    );
    let mut f2 = vec![0.0; 24];
    for s in 7..20 {
        assert_eq!(step(h, s, &mut f), 0);
        assert_eq!(step(h2, s, &mut f2), 0, "{}", message(h2));
        assert_eq!(f, f2);
    }
    // Truncated data is refused with a message, leaving the solvent usable.
    assert_eq!(
        unsafe { fluctlb_solvent_load_state(h2, saved.as_ptr(), 20) },
        4
    );
    assert!(message(h2).contains("I/O error"), "{}", message(h2));
    assert_eq!(step(h2, 20, &mut f2), 0);
    unsafe {
        fluctlb_solvent_free(h);
        fluctlb_solvent_free(h2);
    }
}

#[test]
fn grid_shape_and_friction_checks() {
    let mut out = [0u64; 3];
    let ok = [6.0, 4.5, 3.0];
    assert_eq!(
        unsafe { fluctlb_grid_shape(ok.as_ptr(), 1.5, out.as_mut_ptr()) },
        0
    );
    assert_eq!(out, [4, 3, 2]);
    let bad = [6.0, 4.4, 3.0];
    assert_eq!(
        unsafe { fluctlb_grid_shape(bad.as_ptr(), 1.5, out.as_mut_ptr()) },
        1
    );
    let msg = unsafe { CStr::from_ptr(fluctlb_last_error(null())) };
    assert!(msg
        .to_str()
        .unwrap()
        .contains("box length along y = 4.4: must be a whole number"));
    let h = new(&params()).unwrap();
    let g = [5.0, -1.0];
    assert_eq!(
        unsafe { fluctlb_solvent_check_frictions(h, 2, g.as_ptr()) },
        1
    );
    assert!(message(h).contains("friction[1] = -1"), "{}", message(h));
    assert_eq!(
        unsafe { fluctlb_solvent_check_frictions(h, 1, g.as_ptr()) },
        0
    );
    unsafe { fluctlb_solvent_free(h) };
}

#[test]
fn bogus_counts_are_refused_before_any_read() {
    let h = new(&params()).unwrap();
    let x = [1.0; 3];
    let mut out = [0.0; 3];
    // 3n wraps to 0 in 64 bits for n = 2^64/3 + 1 (old code read and wrote out of bounds).
    for n in [usize::MAX / 3 + 1, usize::MAX, (1usize << 40) + 1] {
        let rc = unsafe {
            fluctlb_solvent_forces(
                h,
                1,
                n,
                x.as_ptr(),
                x.as_ptr(),
                null(),
                null(),
                out.as_mut_ptr(),
            )
        };
        assert_eq!(rc, 1);
        let m = message(h);
        assert!(
            m.contains(&format!("n = {n}: at most 1099511627776 particles")),
            "{m}"
        );
        let rc = unsafe { fluctlb_solvent_last_forces(h, n, null(), out.as_mut_ptr()) };
        assert_eq!(rc, 1, "{}", message(h));
        let rc = unsafe {
            fluctlb_solvent_total_momentum(h, 0, n, x.as_ptr(), x.as_ptr(), out.as_mut_ptr())
        };
        assert_eq!(rc, 1, "{}", message(h));
        let rc = unsafe { fluctlb_solvent_check_frictions(h, n, x.as_ptr()) };
        assert_eq!(rc, 1, "{}", message(h));
    }
    assert_eq!(out, [0.0; 3], "nothing written");
    // A byte length beyond the address space is refused too.
    let rc = unsafe { fluctlb_solvent_load_state(h, x.as_ptr().cast(), usize::MAX) };
    assert_eq!(rc, 1);
    assert!(
        message(h).contains("exceeds the address space"),
        "{}",
        message(h)
    );
    // The handle still works.
    let rc = unsafe { fluctlb_solvent_end_step(h) };
    assert_eq!(rc, 0, "{}", message(h));
    unsafe { fluctlb_solvent_free(h) };
}

#[test]
fn calls_from_two_threads_on_one_handle_are_serialised() {
    let h = new(&params()).unwrap();
    let addr = h as usize;
    let g = gas(8);
    let worker = |steps: std::ops::Range<u64>| {
        let g = &g;
        move || {
            let h = addr as *mut FluctlbSolvent;
            let mut out = vec![0.0; 24];
            let mut done = 0;
            for step in steps {
                let rc = unsafe {
                    fluctlb_solvent_forces(
                        h,
                        step,
                        8,
                        g.x.as_ptr(),
                        g.v.as_ptr(),
                        g.ids.as_ptr(),
                        null(),
                        out.as_mut_ptr(),
                    )
                };
                done += (rc == 0) as u32;
                let mut kt = 0.0;
                assert_eq!(
                    unsafe {
                        fluctlb_solvent_observables(h, null_mut(), &mut kt, null_mut(), null_mut())
                    },
                    0
                );
                assert!(kt.is_finite());
            }
            done
        }
    };
    // Both threads walk steps 0..200; every step is accepted once (by whichever thread comes
    // first, or by both when it is a repeat of the current step) and the handle stays sound.
    let (a, b) = std::thread::scope(|s| {
        let a = s.spawn(worker(0..200));
        let b = s.spawn(worker(0..200));
        (a.join().unwrap(), b.join().unwrap())
    });
    assert!(a + b >= 200, "{a} + {b}");
    let mut md = 0;
    assert_eq!(
        unsafe { fluctlb_solvent_observables(h, null_mut(), null_mut(), null_mut(), &mut md) },
        0
    );
    assert!(md >= 150, "md steps {md}");
    unsafe { fluctlb_solvent_free(h) };
}

#[test]
fn integrator_and_engine_counted_steps() {
    let p = params();
    let (h, h2) = (new(&p).unwrap(), new(&p).unwrap());
    // Bad handle and kind: an error naming them, no panic.
    assert_eq!(unsafe { fluctlb_solvent_set_integrator(null_mut(), 0) }, 1);
    assert_eq!(unsafe { fluctlb_solvent_set_integrator(h, 7) }, 1);
    assert!(
        message(h).contains("integrator = 7: FLUCTLB_VELOCITY_VERLET (0) or FLUCTLB_LEAPFROG (1)"),
        "{}",
        message(h)
    );
    assert_eq!(
        unsafe { fluctlb_solvent_steps(null_mut(), null_mut(), null_mut(), null_mut()) },
        1
    );
    let steps = |h: *mut FluctlbSolvent| {
        let (mut has, mut last, mut next) = (-1, 99, 99);
        assert_eq!(
            unsafe { fluctlb_solvent_steps(h, &mut has, &mut last, &mut next) },
            0
        );
        (has, last, next)
    };
    assert_eq!(steps(h), (0, 0, 0), "before any forces");
    assert_eq!(
        unsafe { fluctlb_solvent_set_integrator(h, FluctlbIntegrator::FLUCTLB_LEAPFROG as i32) },
        0
    );
    assert_eq!(
        unsafe { fluctlb_solvent_set_integrator(h, FluctlbIntegrator::FLUCTLB_LEAPFROG as i32) },
        0,
        "the same kind again is fine"
    );
    // next_forces numbers the steps 0, 1, 2, ... exactly as explicit steps do (bitwise).
    let n = 8;
    let g = gas(n);
    let (mut f, mut f2) = (vec![0.0; 3 * n], vec![0.0; 3 * n]);
    for step in 0..4u64 {
        let rc = unsafe {
            fluctlb_solvent_next_forces(
                h,
                n,
                g.x.as_ptr(),
                g.v.as_ptr(),
                g.ids.as_ptr(),
                null(),
                f.as_mut_ptr(),
            )
        };
        assert_eq!(rc, 0, "{}", message(h));
        let rc = unsafe {
            fluctlb_solvent_forces(
                h2,
                step,
                n,
                g.x.as_ptr(),
                g.v.as_ptr(),
                g.ids.as_ptr(),
                null(),
                f2.as_mut_ptr(),
            )
        };
        assert_eq!(rc, 0, "{}", message(h2));
        assert_eq!(f, f2, "step {step}");
        assert_eq!(steps(h), (1, step, step + 1));
    }
    // NULL arrays with n > 0 are refused with the argument named.
    let rc =
        unsafe { fluctlb_solvent_next_forces(h, n, null(), null(), null(), null(), null_mut()) };
    assert_eq!(rc, 1);
    assert!(message(h).contains("x = NULL"), "{}", message(h));
    assert_eq!(steps(h), (1, 3, 4), "a refused call takes no step");
    // Once forces exist the integrator is fixed.
    assert_eq!(
        unsafe {
            fluctlb_solvent_set_integrator(h, FluctlbIntegrator::FLUCTLB_VELOCITY_VERLET as i32)
        },
        1
    );
    assert!(message(h).contains("must stay Leapfrog"), "{}", message(h));
    // The owed kick: leapfrog owes all of the last kick at the step of the last forces (3),
    // none at the next; velocity Verlet (h2) owes half of it at any step.
    let mass = vec![1.0; n];
    let total = |h: *mut FluctlbSolvent, step: u64| {
        let mut out = [0.0; 3];
        let rc = unsafe {
            fluctlb_solvent_total_momentum(
                h,
                step,
                n,
                mass.as_ptr(),
                g.v.as_ptr(),
                out.as_mut_ptr(),
            )
        };
        assert_eq!(rc, 0, "{}", message(h));
        out
    };
    let mut fluid = [0.0; 3];
    assert_eq!(
        unsafe {
            fluctlb_solvent_observables(h, fluid.as_mut_ptr(), null_mut(), null_mut(), null_mut())
        },
        0
    );
    let (kick, mv): (Vec<f64>, Vec<f64>) = (0..3)
        .map(|a| {
            let k: f64 = (0..n).map(|i| p.dt * f[3 * i + a]).sum();
            let m: f64 = (0..n).map(|i| g.v[3 * i + a]).sum();
            (k, m)
        })
        .unzip();
    let (now, next, vv) = (total(h, 3), total(h, 4), total(h2, 4));
    for a in 0..3 {
        let scale = kick[a].abs() + mv[a].abs() + fluid[a].abs() + 1.0;
        assert!((next[a] - (fluid[a] + mv[a])).abs() < 1e-12 * scale);
        assert!((now[a] - next[a] - kick[a]).abs() < 1e-12 * scale);
        assert!((vv[a] - next[a] - 0.5 * kick[a]).abs() < 1e-12 * scale);
    }
    assert_eq!(
        total(h2, 4),
        total(h2, 0),
        "velocity Verlet does not use the step"
    );
    unsafe {
        fluctlb_solvent_free(h);
        fluctlb_solvent_free(h2);
    }
}

#[test]
fn continue_at_renumbers_and_precision_is_checked() {
    let mut p = params();
    p.precision = 5;
    let (rc, msg) = new(&p).unwrap_err();
    assert_eq!(rc, 1);
    assert!(msg.contains("precision = 5: 0 (f64) or 1 (f32)"), "{msg}");
    p.precision = 1;
    let h32 = new(&p).unwrap();
    unsafe { fluctlb_solvent_free(h32) };
    assert_eq!(unsafe { fluctlb_solvent_continue_at(null_mut(), 0) }, 1);
    let h = new(&params()).unwrap();
    let g = gas(4);
    let mut f = vec![0.0; 12];
    let call = |s: u64, f: &mut [f64]| unsafe {
        fluctlb_solvent_forces(
            h,
            s,
            4,
            g.x.as_ptr(),
            g.v.as_ptr(),
            g.ids.as_ptr(),
            null(),
            f.as_mut_ptr(),
        )
    };
    let steps = || {
        let (mut has, mut last, mut next, mut md) = (0, 0, 0, 0);
        assert_eq!(
            unsafe { fluctlb_solvent_steps(h, &mut has, &mut last, &mut next) },
            0
        );
        assert_eq!(
            unsafe { fluctlb_solvent_observables(h, null_mut(), null_mut(), null_mut(), &mut md) },
            0
        );
        (has, last, next, md)
    };
    // Before the first forces it does nothing: the first call may be at any step.
    assert_eq!(unsafe { fluctlb_solvent_continue_at(h, 7) }, 0);
    assert_eq!(steps(), (0, 0, 0, 0));
    for s in 0..3 {
        assert_eq!(call(s, &mut f), 0, "{}", message(h));
    }
    assert_eq!(steps(), (1, 2, 3, 2));
    // Renumbered: the next forces are at step 0 and close step 2 as step 3 would have.
    assert_eq!(unsafe { fluctlb_solvent_continue_at(h, 0) }, 0);
    assert_eq!(steps(), (1, 2, 0, 2));
    assert_eq!(
        call(2, &mut f),
        1,
        "the old last step is no longer repeated"
    );
    assert!(
        message(h).contains("step = 2: must be 0 (the next MD step)"),
        "{}",
        message(h)
    );
    assert_eq!(call(0, &mut f), 0, "{}", message(h));
    assert_eq!(steps(), (1, 0, 1, 3));
    assert_eq!(call(0, &mut f), 0, "repeated, no side effect");
    assert_eq!(steps(), (1, 0, 1, 3));
    assert_eq!(call(5, &mut f), 1);
    assert!(message(h).contains("step = 5: must be 0"), "{}", message(h));
    unsafe { fluctlb_solvent_free(h) };
    // A pointer that is no live handle (freed already) is ignored, not freed again.
    unsafe { fluctlb_solvent_free(h) };
}

// --- the parameter builder (string keys, one schema) ---

fn builder_message(b: *mut FluctlbParamBuilder) -> String {
    unsafe { CStr::from_ptr(fluctlb_params_last_error(b)) }
        .to_string_lossy()
        .into_owned()
}

fn set(b: *mut FluctlbParamBuilder, key: &str, value: &str) -> Result<(), String> {
    let (k, v) = (
        std::ffi::CString::new(key).unwrap(),
        std::ffi::CString::new(value).unwrap(),
    );
    match unsafe { fluctlb_params_set(b, k.as_ptr(), v.as_ptr()) } {
        0 => Ok(()),
        rc => {
            assert_eq!(rc, 1);
            Err(builder_message(b))
        }
    }
}

fn get(b: *mut FluctlbParamBuilder, key: &str) -> String {
    let k = std::ffi::CString::new(key).unwrap();
    let mut out = null();
    assert_eq!(unsafe { fluctlb_params_get(b, k.as_ptr(), &mut out) }, 0);
    unsafe { CStr::from_ptr(out) }
        .to_string_lossy()
        .into_owned()
}

/// Forces of 20 particles over 30 MD steps and the final state bytes of a solvent.
fn trajectory(h: *mut FluctlbSolvent) -> (Vec<f64>, Vec<u8>) {
    let g = gas(20);
    let mut all = Vec::new();
    let mut f = vec![0.0; 60];
    for step in 0..30 {
        let rc = unsafe {
            fluctlb_solvent_forces(
                h,
                step,
                20,
                g.x.as_ptr(),
                g.v.as_ptr(),
                g.ids.as_ptr(),
                null(),
                f.as_mut_ptr(),
            )
        };
        assert_eq!(rc, 0, "{}", message(h));
        all.extend_from_slice(&f);
    }
    let (mut data, mut len) = (null(), 0);
    assert_eq!(
        unsafe { fluctlb_solvent_save_state(h, &mut data, &mut len) },
        0
    );
    let bytes = unsafe { std::slice::from_raw_parts(data, len) }.to_vec();
    (all, bytes)
}

#[test]
fn builder_makes_the_solvent_of_the_struct_bitwise() {
    // The defaults of the struct are the builder's, key by key.
    let mut d = std::mem::MaybeUninit::<FluctlbParams>::uninit();
    assert_eq!(unsafe { fluctlb_params_default(d.as_mut_ptr()) }, 0);
    let d = unsafe { d.assume_init() };
    let b = fluctlb_params_new();
    assert!(!b.is_null());
    assert_eq!(get(b, "viscosity").parse::<f64>().unwrap(), d.viscosity);
    assert_eq!(get(b, "friction").parse::<f64>().unwrap(), d.friction);
    assert_eq!(get(b, "dt").parse::<f64>().unwrap(), d.dt);
    assert_eq!(
        get(b, "shape"),
        format!("{} {} {}", d.shape[0], d.shape[1], d.shape[2])
    );
    assert_eq!(get(b, "bulk_viscosity"), "none");
    assert!(d.bulk_viscosity.is_nan());
    // The solvent of `params()`, once from the struct and once by key (numbers as %.17g).
    let p = params();
    for (k, v) in [
        ("shape", "6 6 6"),
        ("tau", "0.02"),
        ("dt", "0.01"),
        ("viscosity", "2"),
        ("kT", "1"),
        ("friction", "5"),
        ("seed", "11"),
        ("threads", "1"),
    ] {
        set(b, k, v).unwrap();
    }
    let mut h = null_mut();
    assert_eq!(
        unsafe { fluctlb_solvent_new_from(b, &mut h) },
        0,
        "{}",
        builder_message(b)
    );
    let from_struct = new(&p).unwrap();
    assert_eq!(trajectory(h), trajectory(from_struct));
    unsafe {
        fluctlb_solvent_free(h);
        fluctlb_solvent_free(from_struct);
    }
    // A key the struct lacks: f32 storage.
    set(b, "precision", "f32").unwrap();
    let mut h = null_mut();
    assert_eq!(unsafe { fluctlb_solvent_new_from(b, &mut h) }, 0);
    unsafe {
        fluctlb_solvent_free(h);
        fluctlb_params_free(b);
    }
}

#[test]
fn builder_names_bad_keys_and_values_and_keeps_its_state() {
    let b = fluctlb_params_new();
    set(b, "viscosity", "0.5").unwrap();
    let e = set(b, "colour", "blue").unwrap_err();
    assert!(
        e.contains("unknown keyword 'colour'") && e.contains("viscosity"),
        "{e}"
    );
    let e = set(b, "viscosity", "abc").unwrap_err();
    assert!(e.contains("viscosity expects a number, got 'abc'"), "{e}");
    assert_eq!(get(b, "viscosity"), "0.5");
    let e = set(b, "force_density", "1 2").unwrap_err();
    assert!(
        e.contains("force_density expects 3 numbers, got '1 2'"),
        "{e}"
    );
    assert_eq!(get(b, "force_density"), "0 0 0");
    // The engine's range checks, at creation: nothing made, the message on both.
    set(b, "density", "0").unwrap();
    let mut h = null_mut();
    assert_eq!(unsafe { fluctlb_solvent_new_from(b, &mut h) }, 1);
    assert!(h.is_null());
    assert!(
        builder_message(b).contains("density = 0"),
        "{}",
        builder_message(b)
    );
    let msg = unsafe { CStr::from_ptr(fluctlb_last_error(null())) };
    assert!(msg.to_str().unwrap().contains("density = 0"));
    // NULL arguments are refused, never dereferenced.
    let k = c"viscosity";
    assert_eq!(unsafe { fluctlb_params_set(b, k.as_ptr(), null()) }, 1);
    assert!(builder_message(b).contains("value = NULL"));
    assert_eq!(
        unsafe { fluctlb_params_set(null_mut(), k.as_ptr(), k.as_ptr()) },
        1
    );
    assert_eq!(unsafe { fluctlb_params_get(b, k.as_ptr(), null_mut()) }, 1);
    assert_eq!(unsafe { fluctlb_solvent_new_from(null_mut(), &mut h) }, 1);
    assert_eq!(unsafe { fluctlb_solvent_new_from(b, null_mut()) }, 1);
    let mut out = null();
    assert_eq!(
        unsafe { fluctlb_params_get(b, c"nope".as_ptr(), &mut out) },
        1
    );
    unsafe {
        fluctlb_params_free(b);
        fluctlb_params_free(null_mut());
    }
}

/// The one velocity-update check both hosts call: ΓΔt/m below 2 is stable, at or above 2 (or
/// NaN) refused with a message; the ratio comes back either way.
#[test]
fn velocity_update_ratio_is_the_engines_check() {
    let mut r = 0.0;
    assert_eq!(
        unsafe { fluctlb_velocity_update_ratio(5.0, 0.01, 0.5, &mut r) },
        0
    );
    assert_eq!(r, 0.1);
    assert_eq!(
        unsafe { fluctlb_velocity_update_ratio(5.0, 0.01, 0.02, &mut r) },
        1
    );
    assert_eq!(r, 2.5);
    let msg = unsafe { std::ffi::CStr::from_ptr(fluctlb_last_error(null())) }
        .to_string_lossy()
        .into_owned();
    assert!(
        msg.contains("friction*dt/mass = 5*0.01/0.02 = 2.5"),
        "{msg}"
    );
    assert_eq!(
        unsafe { fluctlb_velocity_update_ratio(1.0, 2.0, 1.0, null_mut()) },
        1
    );
    assert_eq!(
        unsafe { fluctlb_velocity_update_ratio(f64::NAN, 1.0, 1.0, null_mut()) },
        1
    );
}
