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
use crate::coupling::{CouplingParams, HostCoupling, Integrator, Particles};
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
    /// Made fresh, with a fresh fluid, when a Context attaches (it knows dt and the box).
    host: Option<HostCoupling>,
    attached: bool,
    /// MD time step of the Context attached last.
    dt: f64,
    /// Engine step = OpenMM step + `step_offset` (`continue_at` renumbers OpenMM's steps).
    step_offset: i64,
    /// Accept OpenMM's default 2 nm box (otherwise taken as "no box set").
    allow_default_box: bool,
    /// Warnings of the fluid and coupling parameters (fluctlb.openmm passes them to
    /// `warnings.warn`).
    warnings: Vec<String>,
    /// The JSON parameters of `fluctlb.openmm.LBForce` (what XmlSerializer writes).
    #[pyo3(get, set)]
    spec: Option<String>,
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

    /// Bind to a new Context (time step, box, particle masses): a fresh fluid and coupling
    /// state (`load_state` then restores a saved one).
    fn attach_impl(
        &mut self,
        py: Python<'_>,
        dt: f64,
        box_l: [f64; 3],
        masses: &[f64],
    ) -> Result<()> {
        if self.attached {
            return Err(Error::param(
                "LBForce",
                "already in a Context",
                "one LBForce drives one Context at a time; delete the other Context first",
            ));
        }
        if box_l == [2.0; 3] && !self.allow_default_box {
            return Err(Error::param(
                "periodic box",
                format!("{box_l:?} nm"),
                "is OpenMM's default box (no periodic box set?): set the box the fluid fills \
                 with System.setDefaultPeriodicBoxVectors (or the Topology's box before \
                 createSystem), or pass allow_default_box=True for a 2 nm box on purpose",
            ));
        }
        let n = masses.len();
        let shape = crate::lattice::grid_shape(box_l, self.agrid)?;
        if let Some(p) = &self.particles {
            if let Some(&bad) = p.iter().find(|&&i| i >= n) {
                return Err(Error::param(
                    "particles",
                    bad,
                    format!("must be indices below the System's {n} particles"),
                ));
            }
        }
        // Stability of the particle update, known now that masses are (the native MD's check).
        let coupled: Vec<usize> = match &self.particles {
            Some(p) => p.clone(),
            None => (0..n).collect(),
        };
        for (j, &i) in coupled.iter().enumerate() {
            let g = self
                .friction
                .as_ref()
                .map_or(self.params.friction, |f| f[j]);
            let m = masses[i];
            if m <= 0.0 {
                return Err(Error::param(
                    format!("mass of particle {i}"),
                    m,
                    "must be > 0 to couple it (a massless particle does not move: leave it \
                     out with particles=)",
                ));
            }
            let r = g * dt / m;
            if r >= 2.0 {
                return Err(Error::param(
                    format!("mass of particle {i}"),
                    format!("{m} amu"),
                    format!(
                        "friction*dt/mass = {g}*{dt}/{m} = {r:.3} must be below 2 (the particle \
                         update is unstable): a heavier particle, a smaller friction or dt, or \
                         leave it out with particles="
                    ),
                ));
            }
        }
        let made = self
            .factory
            .call1(py, ((shape[0], shape[1], shape[2]),))
            .and_then(|f| f.extract::<Py<PyFluid>>(py).map_err(PyErr::from))
            .map_err(|e| Error::Internal(format!("building the fluid: {e}")))?;
        let host = {
            let fluid = fluid_lock(&made)?;
            box_matches(&fluid, box_l)?;
            HostCoupling::new(
                &fluid,
                CouplingParams {
                    dt,
                    ..self.params.clone()
                },
            )?
        };
        let mut host = host;
        // OpenMM's VerletIntegrator is leapfrog (the only integrator LBForce accepts).
        host.set_integrator(Integrator::Leapfrog)?;
        self.fluid = Some(made);
        self.host = Some(host);
        self.dt = dt;
        self.step_offset = 0;
        self.attached = true;
        Ok(())
    }

    /// The engine step of OpenMM step `step`, refusing a jump with what to do.
    fn engine_step(&self, step: u64) -> Result<u64> {
        let es = step as i64 + self.step_offset;
        let last = self.host.as_ref().and_then(|h| h.last_step());
        match last {
            Some(l) if es != l as i64 && es != l as i64 + 1 => {
                let omm_last = l as i64 - self.step_offset;
                Err(Error::param(
                    "OpenMM step",
                    step,
                    format!(
                        "the fluid is at step {omm_last} and can only repeat it or go on to \
                         {}: the step count jumped (Simulation.currentStep, setStepCount, \
                         loadCheckpoint or loadState?). After loading an earlier state, \
                         load the fluid saved with it: force.load_state(path) \
                         (LBCheckpointReporter writes both); for a fresh fluid: \
                         force.reset(); to go on with this fluid from step {step} (a renumbered \
                         run): force.continue_at({step})",
                        omm_last + 1
                    ),
                ))
            }
            _ if es < 0 => Err(Error::Internal(format!("engine step {es} < 0"))),
            _ => Ok(es as u64),
        }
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
        let step = self.engine_step(step)?;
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
    /// (None: all); `particle_friction`: their Γ (None: `friction`); `allow_default_box`:
    /// accept OpenMM's default 2 nm box, else refused as "no box set".
    #[new]
    #[pyo3(signature = (probe, factory, friction, kT=None, seed=Seed(0), noise="gaussian",
                        particles=None, particle_friction=None, allow_default_box=false))]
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
        allow_default_box: bool,
    ) -> PyResult<Self> {
        let probe = &*probe.get().lock()?;
        let params = coupling_params(friction, probe.params().tau, kT, seed.0, noise)?;
        let check = HostCoupling::new(probe, params.clone()).map_err(to_pyerr)?;
        let mut warnings = probe.warnings().to_vec();
        if particle_friction.is_none() {
            warnings.extend_from_slice(check.coupling().warnings());
        }
        if let Some(g) = &particle_friction {
            check.coupling().check_frictions(g).map_err(to_pyerr)?;
            // The per-friction warnings (Γτ/ρa³), once per distinct value.
            let mut seen: Vec<f64> = Vec::new();
            for &gi in g {
                if seen.contains(&gi) {
                    continue;
                }
                seen.push(gi);
                let p = CouplingParams {
                    friction: gi,
                    ..params.clone()
                };
                let c = HostCoupling::new(probe, p).map_err(to_pyerr)?;
                for w in c.coupling().warnings() {
                    if !warnings.contains(w) {
                        warnings.push(w.clone());
                    }
                }
            }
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
            dt: 0.0,
            step_offset: 0,
            allow_default_box,
            warnings,
            spec: None,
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

    /// Bind to a Context: MD time step `dt`, box lengths, the masses of all System particles.
    fn attach(
        &mut self,
        py: Python<'_>,
        dt: f64,
        box_l: [f64; 3],
        masses: Vec<f64>,
    ) -> PyResult<()> {
        self.attach_impl(py, dt, box_l, &masses).map_err(to_pyerr)
    }

    /// The Context went away (the next one gets a fresh fluid).
    fn detach(&mut self) {
        self.attached = false;
    }

    /// Warnings about parameters that work but lose accuracy (fluid and coupling).
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.warnings.clone()
    }

    /// A fresh fluid and coupling state for the current Context; the next force evaluation,
    /// at any step, is its first.
    fn reset(&mut self, py: Python<'_>) -> PyResult<()> {
        let Some(old) = &self.fluid else {
            return Err(to_pyerr(Error::param(
                "LBForce",
                "not in a Context",
                "create a Context (or Simulation) with the System first",
            )));
        };
        let shape = fluid_lock(old).map_err(to_pyerr)?.shape();
        let made = self
            .factory
            .call1(py, ((shape[0], shape[1], shape[2]),))?
            .extract::<Py<PyFluid>>(py)?;
        let host = HostCoupling::new(
            &*fluid_lock(&made).map_err(to_pyerr)?,
            CouplingParams {
                dt: self.dt,
                ..self.params.clone()
            },
        )
        .map_err(to_pyerr)?;
        let mut host = host;
        host.set_integrator(Integrator::Leapfrog)
            .map_err(to_pyerr)?;
        self.fluid = Some(made);
        self.host = Some(host);
        self.step_offset = 0;
        Ok(())
    }

    /// Go on with this fluid, the next force evaluation being at OpenMM step `step` (after
    /// `Simulation.currentStep = step` or `setStepCount`: a renumbered run).
    fn continue_at(&mut self, step: u64) -> PyResult<()> {
        let last = self.host().map_err(to_pyerr)?.last_step();
        if let Some(l) = last {
            // Engine step l + 1 (the next MD step) is OpenMM step `step`.
            self.step_offset = l as i64 + 1 - step as i64;
        }
        Ok(())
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
    /// System particles at OpenMM step `step` (the Context's step count; None: before any
    /// force of the current step). The engine adds the kick of the last forces the leapfrog
    /// velocities v(step−½) still lack (all of it if the forces of `step` were computed).
    #[pyo3(signature = (masses, velocities, step=None))]
    fn total_momentum<'py>(
        &self,
        masses: PyReadonlyArray1<'py, f64>,
        velocities: &Bound<'py, PyAny>,
        step: Option<u64>,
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
        let es = step.and_then(|s| u64::try_from(s as i64 + self.step_offset).ok());
        let p = host
            .total_momentum(&*fluid.get().lock()?, &m, &v, es)
            .map_err(to_pyerr)?;
        Ok((p[0], p[1], p[2]))
    }

    /// OpenMM step of the last force computation (None before the first).
    #[getter]
    fn last_step(&self) -> Option<i64> {
        self.host
            .as_ref()
            .and_then(|h| h.last_step())
            .map(|l| l as i64 - self.step_offset)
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
        if self.step_offset == 0 {
            return crate::io::state::save(&path, &fluid, Some(host)).map_err(to_pyerr);
        }
        // Saved in OpenMM's numbering, that of the checkpoint beside it.
        let mut h = host.clone();
        let mut st = h.state();
        st.last_step = st
            .last_step
            .map(|l| (l as i64 - self.step_offset).max(0) as u64);
        h.set_state(st).map_err(|e| to_pyerr(Error::Internal(e)))?;
        crate::io::state::save(&path, &fluid, Some(&h)).map_err(to_pyerr)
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
        crate::io::state::load(&path, &mut fluid, Some(host)).map_err(to_pyerr)?;
        self.step_offset = 0;
        Ok(())
    }

    /// The object a compiled force of key `key` refers to (`LBForce.cast`).
    #[staticmethod]
    fn from_key(key: u64) -> PyResult<Py<PyHostCoupling>> {
        lookup(key).map_err(to_pyerr)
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

/// Whether Python can still be entered: not so once Py_FinalizeEx has begun, when OpenMM
/// objects still alive are destroyed (their Python references are then left to the exit;
/// Python::attach would panic).
fn python_alive() -> bool {
    // SAFETY: Py_IsInitialized may be called at any time.
    unsafe { pyo3::ffi::Py_IsInitialized() != 0 }
}

extern "C" fn cb_release(key: u64) {
    if !python_alive() {
        return;
    }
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
    masses: *const f64,
    err: *mut c_char,
    err_len: usize,
) -> i32 {
    guarded(err, err_len, || {
        let obj = lookup(key)?;
        if n > 0 && masses.is_null() {
            return Err(Error::Internal("null masses".into()));
        }
        // SAFETY: the C++ side passes 3 box lengths and n masses (non-null when n > 0).
        let b = unsafe { std::slice::from_raw_parts(box_l, 3) };
        let m: &[f64] = if n == 0 {
            &[]
        } else {
            unsafe { std::slice::from_raw_parts(masses, n) }
        };
        Python::attach(|py| host_mut(py, &obj)?.attach_impl(py, dt, [b[0], b[1], b[2]], m))
    })
}

/// XmlSerializer's deserialize: a new engine object from the JSON `spec` of an LBForce
/// (`fluctlb.openmm._host_from_spec`), registered; its key into `key`.
extern "C" fn cb_create(
    spec: *const c_char,
    key: *mut u64,
    err: *mut c_char,
    err_len: usize,
) -> i32 {
    guarded(err, err_len, || {
        if spec.is_null() || key.is_null() {
            return Err(Error::Internal("null spec or key".into()));
        }
        // SAFETY: the C++ side passes a NUL-terminated string.
        let spec = unsafe { std::ffi::CStr::from_ptr(spec) }
            .to_string_lossy()
            .into_owned();
        let k = Python::attach(|py| -> Result<u64> {
            let made = py
                .import("fluctlb.openmm")
                .and_then(|m| m.getattr("_host_from_spec"))
                .and_then(|f| f.call1((spec,)))
                .and_then(|h| h.extract::<Py<PyHostCoupling>>().map_err(PyErr::from))
                .map_err(|e| Error::Internal(format!("rebuilding the LBForce: {e}")))?;
            Ok(openmm_register(made))
        })?;
        // SAFETY: checked non-null; the caller's out parameter.
        unsafe { *key = k };
        Ok(())
    })
}

extern "C" fn cb_detach(key: u64) {
    if !python_alive() {
        return;
    }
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

/// Addresses of the callbacks (acquire, release, attach, detach, compute, create) for the
/// compiled OpenMM force, which receives them once through `fluctlb_openmm_init`.
#[pyfunction]
pub fn openmm_callbacks() -> (usize, usize, usize, usize, usize, usize) {
    (
        cb_acquire as *const () as usize,
        cb_release as *const () as usize,
        cb_attach as *const () as usize,
        cb_detach as *const () as usize,
        cb_compute as *const () as usize,
        cb_create as *const () as usize,
    )
}
