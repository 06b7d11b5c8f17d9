//! The engine side of `fluctlb.openmm.LBForce`: a [`PyHostCoupling`] (fluid + host coupling +
//! particle selection) and the plain C callbacks through which the compiled OpenMM force
//! (`openmm_force/`, a `CustomCPPForceImpl`) reaches it.
//!
//! The OpenMM force holds a key, not a pointer: the key names an entry of a registry here that
//! keeps the Python object alive while a C++ force refers to it (acquire/release). Every
//! callback takes the GIL, catches panics and writes its error message into the caller's
//! buffer; the C++ side turns a non-zero return into an `OpenMMException`.

use std::collections::HashMap;
use std::ffi::c_char;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Mutex;

use numpy::{PyArrayDyn, PyReadonlyArray1};
use pyo3::prelude::*;

use super::{array2, coupling_params, rows3, shaped, slice1, to_pyerr, PyFluid, Seed};
use crate::coupling::{CouplingParams, HostCoupling, Particles};
use crate::error::{Error, Result};

/// A fluid coupled to the particles of an OpenMM System, driven by OpenMM's step count.
#[pyclass(name = "HostCoupling", module = "fluctlb._native")]
pub struct PyHostCoupling {
    /// Builds the fluid for a Context's box: `factory((nx, ny, nz)) -> Fluid`.
    factory: Py<PyAny>,
    /// Lattice spacing and LB time step of the fluids `factory` makes.
    agrid: f64,
    fluid: Option<Py<PyFluid>>,
    params: CouplingParams,
    /// Made when a Context attaches (it knows dt); kept across re-attachment with the same dt.
    host: Option<HostCoupling>,
    attached: bool,
    /// Indices of the coupled particles in the System (None: all).
    particles: Option<Vec<usize>>,
    /// Friction of each coupled particle (None: the global one).
    friction: Option<Vec<f64>>,
    xs: Vec<[f64; 3]>,
    vs: Vec<[f64; 3]>,
    ids: Vec<u64>,
    out: Vec<[f64; 3]>,
}

fn box_matches(fluid: &crate::Fluid, box_l: [f64; 3]) -> Result<()> {
    let p = fluid.params();
    for a in 0..3 {
        let want = p.shape[a] as f64 * p.agrid;
        if (box_l[a] - want).abs() > 1e-9 * want {
            return Err(Error::param(
                "periodic box",
                format!("{box_l:?}"),
                format!(
                    "must be the fluid's shape x agrid = {:?} (a rectangular box, fixed: no \
                     barostat)",
                    p.shape.map(|n| n as f64 * p.agrid)
                ),
            ));
        }
    }
    Ok(())
}

impl PyHostCoupling {
    fn host(&self) -> Result<&HostCoupling> {
        self.host.as_ref().ok_or_else(|| {
            Error::param(
                "LBForce",
                "not in a Context",
                "create a Context (or Simulation) with the System first",
            )
        })
    }

    /// Validate against a new Context: time step, box, number of particles.
    fn attach_impl(&mut self, py: Python<'_>, dt: f64, box_l: [f64; 3], n: usize) -> Result<()> {
        if self.attached {
            return Err(Error::param(
                "LBForce",
                "already in a Context",
                "one LBForce drives one Context at a time; delete the other Context first",
            ));
        }
        let shape = crate::lattice::grid_shape(box_l, self.agrid)?;
        let same = match &self.fluid {
            Some(f) => fluid_lock(f)?.shape() == shape,
            None => false,
        };
        if !same {
            if self.host.as_ref().is_some_and(|h| h.last_step().is_some()) {
                return Err(Error::param(
                    "periodic box",
                    format!("{box_l:?}"),
                    "differs from the box the fluid has run in; make a new LBForce",
                ));
            }
            let made = self
                .factory
                .call1(py, ((shape[0], shape[1], shape[2]),))
                .and_then(|f| f.extract::<Py<PyFluid>>(py).map_err(PyErr::from))
                .map_err(|e| Error::Internal(format!("building the fluid: {e}")))?;
            self.fluid = Some(made);
            self.host = None;
        }
        let fluid = fluid_lock(self.fluid.as_ref().expect("just made"))?;
        box_matches(&fluid, box_l)?;
        if let Some(p) = &self.particles {
            if let Some(&bad) = p.iter().find(|&&i| i >= n) {
                return Err(Error::param(
                    "particles",
                    bad,
                    format!("must be indices below the System's {n} particles"),
                ));
            }
        }
        let keep = self
            .host
            .as_ref()
            .is_some_and(|h| h.coupling().params().dt == dt);
        if !keep {
            if self.host.as_ref().is_some_and(|h| h.last_step().is_some()) {
                return Err(Error::param(
                    "dt",
                    dt,
                    "the fluid has run with another time step; make a new LBForce",
                ));
            }
            self.host = Some(HostCoupling::new(
                &fluid,
                CouplingParams {
                    dt,
                    ..self.params.clone()
                },
            )?);
        }
        self.attached = true;
        Ok(())
    }

    /// Forces on all System particles (zero for uncoupled ones) at OpenMM step `step`. With
    /// every particle coupled the host's arrays are used as they are (no copy).
    fn compute_impl(
        &mut self,
        step: u64,
        x: &[[f64; 3]],
        v: &[[f64; 3]],
        box_l: [f64; 3],
        out: &mut [[f64; 3]],
    ) -> Result<()> {
        let mut fluid =
            fluid_lock(self.fluid.as_ref().ok_or_else(|| {
                Error::param("LBForce", "not in a Context", "no Context attached")
            })?)?;
        box_matches(&fluid, box_l)?;
        let host = self
            .host
            .as_mut()
            .ok_or_else(|| Error::param("LBForce", "not in a Context", "no Context attached"))?;
        let friction = self.friction.as_deref();
        let Some(p) = &self.particles else {
            if self.ids.len() != x.len() {
                self.ids = (0..x.len() as u64).collect();
            }
            let particles = Particles {
                positions: x,
                velocities: v,
                ids: Some(&self.ids),
                friction,
                coupled: None,
            };
            return host.forces(&mut fluid, step, particles, out);
        };
        // A selection: gather it, compute, scatter (zero for the others).
        self.xs.clear();
        self.vs.clear();
        self.ids.clear();
        for &i in p {
            self.xs.push(x[i]);
            self.vs.push(v[i]);
            self.ids.push(i as u64);
        }
        self.out.clear();
        self.out.resize(p.len(), [0.0; 3]);
        let particles = Particles {
            positions: &self.xs,
            velocities: &self.vs,
            ids: Some(&self.ids),
            friction,
            coupled: None,
        };
        host.forces(&mut fluid, step, particles, &mut self.out)?;
        out.fill([0.0; 3]);
        for (&i, f) in p.iter().zip(&self.out) {
            out[i] = *f;
        }
        Ok(())
    }
}

#[pymethods]
impl PyHostCoupling {
    /// `probe`: a fluid with the parameters of the ones `factory((nx, ny, nz))` will build
    /// (any shape; it validates friction and kT now). `particles`: System indices to couple
    /// (None: all); `particle_friction`: their Γ (None: `friction`).
    #[new]
    #[pyo3(signature = (probe, factory, friction, kT=None, seed=Seed(0), noise="gaussian",
                        particles=None, particle_friction=None))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn new(
        probe: Bound<'_, PyFluid>,
        factory: Py<PyAny>,
        friction: f64,
        kT: Option<f64>,
        seed: Seed,
        noise: &str,
        particles: Option<Vec<usize>>,
        particle_friction: Option<Vec<f64>>,
    ) -> PyResult<Self> {
        let probe = &*probe.get().lock()?;
        let params = coupling_params(friction, probe.params().tau, kT, seed.0, noise)?;
        let check = HostCoupling::new(probe, params.clone()).map_err(to_pyerr)?;
        if let Some(g) = &particle_friction {
            check.coupling().check_frictions(g).map_err(to_pyerr)?;
            let expect = particles.as_ref().map(|p| p.len());
            if expect.is_some_and(|n| n != g.len()) {
                return Err(to_pyerr(Error::param(
                    "particle_friction",
                    format!("length {}", g.len()),
                    format!("must match particles (length {})", expect.unwrap_or(0)),
                )));
            }
        }
        if let Some(p) = &particles {
            let mut seen = std::collections::HashSet::new();
            if let Some(d) = p.iter().find(|&&i| !seen.insert(i)) {
                return Err(to_pyerr(Error::param(
                    "particles",
                    d,
                    "each particle index at most once",
                )));
            }
        }
        Ok(PyHostCoupling {
            factory,
            agrid: probe.params().agrid,
            fluid: None,
            params,
            host: None,
            attached: false,
            particles,
            friction: particle_friction,
            xs: Vec::new(),
            vs: Vec::new(),
            ids: Vec::new(),
            out: Vec::new(),
        })
    }

    /// The fluid of the current (or last) Context; None before the first.
    #[getter]
    fn fluid(&self, py: Python<'_>) -> Option<Py<PyFluid>> {
        self.fluid.as_ref().map(|f| f.clone_ref(py))
    }

    /// Bind to a Context: MD time step `dt`, box lengths, number of System particles.
    fn attach(&mut self, py: Python<'_>, dt: f64, box_l: [f64; 3], n: usize) -> PyResult<()> {
        self.attach_impl(py, dt, box_l, n).map_err(to_pyerr)
    }

    /// The Context went away (its state stays for the next one).
    fn detach(&mut self) {
        self.attached = false;
    }

    /// Forces (N, 3) on all System particles at OpenMM step `step` (see `HostCoupling`).
    fn compute<'py>(
        &mut self,
        py: Python<'py>,
        step: u64,
        positions: &Bound<'py, PyAny>,
        velocities: &Bound<'py, PyAny>,
        box_l: [f64; 3],
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (x, v) = (
            array2("positions", positions)?,
            array2("velocities", velocities)?,
        );
        let (x, v) = (rows3("positions", &x)?, rows3("velocities", &v)?);
        let mut out = vec![[0.0; 3]; x.len()];
        if let Some(f) = &self.fluid {
            drop(f.get().lock()?); // BusyError if another thread steps the fluid
        }
        self.compute_impl(step, &x, &v, box_l, &mut out)
            .map_err(to_pyerr)?;
        let flat: Vec<f64> = out.into_iter().flatten().collect();
        shaped(py, flat, &[x.len(), 3])
    }

    /// Conserved momentum of fluid and particles: `masses` (N,), `velocities` (N, 3) of all
    /// System particles; `owed_kick`: the part of the last coupling kick FΔt not yet in the
    /// velocities (leapfrog: 1 if the forces of the current step were computed, else 0).
    #[pyo3(signature = (masses, velocities, owed_kick=0.0))]
    fn total_momentum<'py>(
        &self,
        masses: PyReadonlyArray1<'py, f64>,
        velocities: &Bound<'py, PyAny>,
        owed_kick: f64,
    ) -> PyResult<(f64, f64, f64)> {
        let v = array2("velocities", velocities)?;
        let v = rows3("velocities", &v)?;
        let m = slice1(&masses);
        let (Some(host), Some(fluid)) = (&self.host, &self.fluid) else {
            return Err(to_pyerr(Error::param(
                "LBForce",
                "not in a Context",
                "create a Context (or Simulation) with the System first",
            )));
        };
        let p = host
            .total_momentum(&*fluid.get().lock()?, &m, &v, owed_kick)
            .map_err(to_pyerr)?;
        Ok((p[0], p[1], p[2]))
    }

    /// OpenMM step of the last force computation (None before the first).
    #[getter]
    fn last_step(&self) -> Option<u64> {
        self.host.as_ref().and_then(|h| h.last_step())
    }

    /// MD steps closed so far.
    #[getter]
    fn md_steps(&self) -> u64 {
        self.host.as_ref().map_or(0, |h| h.md_steps())
    }

    /// Write fluid + coupling state to `path` (pair with `Simulation.saveCheckpoint`).
    fn save_state(&self, path: PathBuf) -> PyResult<()> {
        let host = self.host().map_err(to_pyerr)?;
        let fluid = self
            .fluid
            .as_ref()
            .expect("a host has a fluid")
            .get()
            .lock()?;
        crate::io::state::save(&path, &fluid, Some(host)).map_err(to_pyerr)
    }

    /// Restore a state written by `save_state` (pair with `Simulation.loadCheckpoint`).
    fn load_state(&mut self, path: PathBuf) -> PyResult<()> {
        let Some(fluid) = &self.fluid else {
            return Err(to_pyerr(Error::param(
                "LBForce",
                "not in a Context",
                "create the Context (Simulation) first, then load the state",
            )));
        };
        let mut fluid = fluid.get().lock()?;
        let host = self.host.as_mut().ok_or_else(|| {
            to_pyerr(Error::param(
                "LBForce",
                "not in a Context",
                "create the Context (Simulation) first, then load the state",
            ))
        })?;
        crate::io::state::load(&path, &mut fluid, Some(host)).map_err(to_pyerr)
    }
}

/// Python objects that compiled OpenMM forces refer to, by key, with the number of forces.
type Registry = HashMap<u64, (Py<PyHostCoupling>, usize)>;
static REGISTRY: Mutex<Option<Registry>> = Mutex::new(None);
static NEXT_KEY: AtomicU64 = AtomicU64::new(1);

/// Register `obj` for compiled forces; returns its key (released when no force refers to it).
#[pyfunction]
pub fn openmm_register(obj: Py<PyHostCoupling>) -> u64 {
    let key = NEXT_KEY.fetch_add(1, Ordering::Relaxed);
    let mut reg = REGISTRY.lock().unwrap_or_else(|e| e.into_inner());
    reg.get_or_insert_with(HashMap::new).insert(key, (obj, 0));
    key
}

fn lookup(key: u64) -> Result<Py<PyHostCoupling>> {
    // GIL first, then the registry lock (cb_release takes the lock without the GIL).
    Python::attach(|py| {
        let reg = REGISTRY.lock().unwrap_or_else(|e| e.into_inner());
        reg.as_ref()
            .and_then(|m| m.get(&key))
            .map(|(o, _)| o.clone_ref(py))
            .ok_or_else(|| {
                Error::param(
                    "LBForce key",
                    key,
                    "not known in this process (an LBForce cannot be deserialized in another \
                     process: build it there with fluctlb.openmm.LBForce)",
                )
            })
    })
}

/// The engine fluid of a host, or an error if another thread is stepping it.
fn fluid_lock(f: &Py<PyFluid>) -> Result<std::sync::MutexGuard<'_, crate::Fluid>> {
    f.get().inner.try_lock().or_else(|e| match e {
        std::sync::TryLockError::Poisoned(p) => Ok(p.into_inner()),
        std::sync::TryLockError::WouldBlock => Err(Error::param(
            "LBForce",
            "fluid in use by another thread",
            "do not step force.fluid from another thread while the Context runs",
        )),
    })
}

/// The host behind a key, or an error if it is already in use (re-entrant call).
fn host_mut<'py>(
    py: Python<'py>,
    obj: &'py Py<PyHostCoupling>,
) -> Result<PyRefMut<'py, PyHostCoupling>> {
    obj.try_borrow_mut(py).map_err(|_| {
        Error::param(
            "LBForce",
            "in use by another thread",
            "one thread at a time may use an LBForce's Context",
        )
    })
}

fn write_err(e: &Error, buf: *mut c_char, len: usize) -> i32 {
    if !buf.is_null() && len > 0 {
        let msg = e.to_string();
        let b = msg.as_bytes();
        let k = b.len().min(len - 1);
        // SAFETY: the caller provides `len` writable bytes at `buf`.
        unsafe {
            std::ptr::copy_nonoverlapping(b.as_ptr(), buf.cast::<u8>(), k);
            *buf.add(k) = 0;
        }
    }
    e.code()
}

fn guarded(buf: *mut c_char, len: usize, f: impl FnOnce() -> Result<()>) -> i32 {
    match catch_unwind(AssertUnwindSafe(f)) {
        Ok(Ok(())) => 0,
        Ok(Err(e)) => write_err(&e, buf, len),
        Err(_) => write_err(
            &Error::Internal("panic in the OpenMM callback".into()),
            buf,
            len,
        ),
    }
}

extern "C" fn cb_acquire(key: u64) -> i32 {
    let mut reg = REGISTRY.lock().unwrap_or_else(|e| e.into_inner());
    match reg.as_mut().and_then(|m| m.get_mut(&key)) {
        Some(e) => {
            e.1 += 1;
            0
        }
        None => 1,
    }
}

extern "C" fn cb_release(key: u64) {
    let _ = catch_unwind(|| {
        let removed = {
            let mut reg = REGISTRY.lock().unwrap_or_else(|e| e.into_inner());
            let Some(m) = reg.as_mut() else { return };
            match m.get_mut(&key) {
                Some(e) if e.1 > 1 => {
                    e.1 -= 1;
                    None
                }
                Some(_) => m.remove(&key),
                None => None,
            }
        };
        // Drop the Python reference with the GIL held.
        if let Some((obj, _)) = removed {
            Python::attach(|_| drop(obj));
        }
    });
}

extern "C" fn cb_attach(
    key: u64,
    dt: f64,
    box_l: *const f64,
    n: usize,
    err: *mut c_char,
    err_len: usize,
) -> i32 {
    guarded(err, err_len, || {
        let obj = lookup(key)?;
        // SAFETY: the C++ side passes 3 box lengths.
        let b = unsafe { std::slice::from_raw_parts(box_l, 3) };
        Python::attach(|py| host_mut(py, &obj)?.attach_impl(py, dt, [b[0], b[1], b[2]], n))
    })
}

extern "C" fn cb_detach(key: u64) {
    let _ = catch_unwind(|| {
        if let Ok(obj) = lookup(key) {
            Python::attach(|py| {
                if let Ok(mut h) = obj.try_borrow_mut(py) {
                    h.detach();
                }
            });
        }
    });
}

#[allow(clippy::too_many_arguments)]
extern "C" fn cb_compute(
    key: u64,
    step: u64,
    n: usize,
    x: *const f64,
    v: *const f64,
    box_l: *const f64,
    out: *mut f64,
    err: *mut c_char,
    err_len: usize,
) -> i32 {
    guarded(err, err_len, || {
        let obj = lookup(key)?;
        if n > 0 && (x.is_null() || v.is_null() || out.is_null()) {
            return Err(Error::Internal("null particle arrays".into()));
        }
        // SAFETY: the C++ side passes n×3 positions, velocities and forces (non-null when
        // n > 0, checked above); [f64; 3] has the layout and alignment of three f64.
        let rows = |p: *const f64| unsafe {
            if n == 0 {
                &[][..]
            } else {
                std::slice::from_raw_parts(p.cast::<[f64; 3]>(), n)
            }
        };
        let (x, v) = (rows(x), rows(v));
        let out: &mut [[f64; 3]] = if n == 0 {
            &mut []
        } else {
            // SAFETY: as above, writable and not aliased by x or v.
            unsafe { std::slice::from_raw_parts_mut(out.cast::<[f64; 3]>(), n) }
        };
        // SAFETY: 3 box lengths.
        let b = unsafe { std::slice::from_raw_parts(box_l, 3) };
        Python::attach(|py| host_mut(py, &obj)?.compute_impl(step, x, v, [b[0], b[1], b[2]], out))
    })
}

/// Addresses of the callbacks (acquire, release, attach, detach, compute) for the compiled
/// OpenMM force, which receives them once through `fluctlb_openmm_init`.
#[pyfunction]
pub fn openmm_callbacks() -> (usize, usize, usize, usize, usize) {
    (
        cb_acquire as *const () as usize,
        cb_release as *const () as usize,
        cb_attach as *const () as usize,
        cb_detach as *const () as usize,
        cb_compute as *const () as usize,
    )
}
