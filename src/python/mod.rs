//! The Python module `fluctlb._native` (pyo3 + numpy): thin wrappers that convert and forward.
//! Parameters are keyword arguments in MD units as in the Rust engine; fields come back as
//! numpy arrays (x slowest); `step` releases the GIL and checks for Ctrl-C every ~0.1 s.
//! Errors map once, in [`to_pyerr`], onto the exception tree of `fluctlb._errors`.
//!
//! The classes are `frozen` and keep their engine object in a `Mutex`: a call while another
//! thread holds it (a `step` or `run` with the GIL released) raises `BusyError`, not a panic.

mod openmm;

use std::borrow::Cow;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::coupling::{Coupling, CouplingParams, Particles};
use crate::error::Error;
use crate::fluid::{Fluid, FluidParams};
use crate::lattice::d3q19::{C, Q, W};
use crate::schema::{Schema, Threads};
use crate::Face;

/// The one mapping of [`Error`] to Python exceptions (classes defined in `fluctlb/_errors.py`):
/// parameters → `ParameterError` (a `ValueError`), instabilities → `UnstableError` with the
/// step, configuration → `ConfigError`, I/O → `FluctlbIOError` (an `OSError`).
pub fn to_pyerr(e: Error) -> PyErr {
    Python::attach(|py| {
        let class = match &e {
            Error::InvalidParameter { .. } => "ParameterError",
            Error::Unstable { .. } => "UnstableError",
            Error::Config(_) => "ConfigError",
            Error::Io { .. } => "FluctlbIOError",
            Error::Internal(_) => "InternalError",
        };
        let made = py
            .import("fluctlb._errors")
            .and_then(|m| m.getattr(class))
            .and_then(|c| match &e {
                Error::Unstable { step, .. } => c.call1((e.to_string(), *step)),
                _ => c.call1((e.to_string(),)),
            });
        match made {
            Ok(obj) => PyErr::from_value(obj),
            Err(err) => err,
        }
    })
}

fn param_err(name: &str, value: impl std::fmt::Display, valid: &str) -> PyErr {
    to_pyerr(Error::param(name, value, valid))
}

/// `fluctlb.BusyError` for an object another thread is using.
fn busy(what: &str) -> PyErr {
    let msg = format!(
        "{what} is in use by another thread (a step() or run() is running); wait for it \
         (join the thread) before using it"
    );
    Python::attach(|py| {
        match py
            .import("fluctlb._errors")
            .and_then(|m| m.getattr("BusyError"))
            .and_then(|c| c.call1((msg,)))
        {
            Ok(obj) => PyErr::from_value(obj),
            Err(err) => err,
        }
    })
}

/// Lock `m` without waiting: `BusyError` naming `what` if another thread holds it.
fn lock<'a, T>(m: &'a Mutex<T>, what: &str) -> PyResult<MutexGuard<'a, T>> {
    match m.try_lock() {
        Ok(g) => Ok(g),
        Err(TryLockError::Poisoned(p)) => Ok(p.into_inner()),
        Err(TryLockError::WouldBlock) => Err(busy(what)),
    }
}

/// Wall time between Ctrl-C checks of `Fluid.step` and `System.run`.
const SIGNAL_CHECK: Duration = Duration::from_millis(100);

/// Call `step` up to `n` times, stopping once [`SIGNAL_CHECK`] has passed; the number done.
fn for_a_while(
    n: u64,
    mut step: impl FnMut() -> crate::error::Result<()>,
) -> crate::error::Result<u64> {
    let t = Instant::now();
    let mut done = 0;
    while done < n {
        step()?;
        done += 1;
        if t.elapsed() >= SIGNAL_CHECK {
            break;
        }
    }
    Ok(done)
}

/// An integer in 0 ..= 2^64 − 1 from any Python object, or a `ParameterError` naming `name`
/// with the value as given.
fn u64_arg(name: &str, obj: &Bound<'_, PyAny>, valid: &str) -> PyResult<u64> {
    obj.extract::<u64>().map_err(|_| {
        let shown = obj
            .str()
            .map(|s| s.to_string())
            .unwrap_or_else(|_| "?".into());
        param_err(name, shown, valid)
    })
}

/// A `seed` keyword: an integer in 0 ..= 2^64 − 1.
struct Seed(u64);

impl<'a, 'py> FromPyObject<'a, 'py> for Seed {
    type Error = PyErr;
    fn extract(obj: Borrowed<'a, 'py, PyAny>) -> PyResult<Self> {
        u64_arg(
            "seed",
            &obj,
            "must be an integer in 0 ..= 18446744073709551615 (2^64 - 1)",
        )
        .map(Seed)
    }
}

/// The text of a keyword's value for [`Schema::set`] (the one parser of every front end):
/// `None` → `none`, Python ints and floats as `str` writes them (exact: shortest round trip),
/// sequences as their elements separated by spaces, other numbers (numpy scalars) by value.
fn text_of(obj: &Bound<'_, PyAny>) -> PyResult<String> {
    use pyo3::types::{PyBool, PyFloat, PyInt, PyString};
    if obj.is_none() {
        return Ok("none".into());
    }
    if obj.is_instance_of::<PyBool>() {
        return Ok(if obj.is_truthy()? { "true" } else { "false" }.into());
    }
    if obj.is_instance_of::<PyString>() {
        return obj.extract::<String>();
    }
    if obj.is_instance_of::<PyInt>() || obj.is_instance_of::<PyFloat>() {
        return Ok(obj.str()?.to_string());
    }
    if obj.hasattr("__len__")? && obj.hasattr("__iter__")? {
        let parts = obj
            .try_iter()?
            .map(|x| x.and_then(|x| text_of(&x)))
            .collect::<PyResult<Vec<_>>>()?;
        return Ok(parts.join(" "));
    }
    if obj.hasattr("__index__")? {
        return Ok(obj.call_method0("__index__")?.str()?.to_string());
    }
    if let Ok(v) = obj.extract::<f64>() {
        return Ok(format!("{v}"));
    }
    Ok(obj.str()?.to_string())
}

/// `params` with each keyword set through the schema, in the order given.
fn set_keywords<T: Schema>(
    mut params: T,
    kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
) -> PyResult<T> {
    if let Some(kw) = kwargs {
        for (k, v) in kw.iter() {
            let key: String = k.extract()?;
            params.set(&key, &text_of(&v)?).map_err(to_pyerr)?;
        }
    }
    Ok(params)
}

/// The defaults of the schema's keys as text: `{"fluid": {...}, "coupling": {...}}` (for the
/// stub check in tests/python/test_fluid.py).
#[pyfunction]
fn parameter_defaults<'py>(py: Python<'py>) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    fn table<'py, T: Schema>(py: Python<'py>, t: &T) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
        let d = pyo3::types::PyDict::new(py);
        for k in T::keys() {
            d.set_item(k, t.get(k).map_err(to_pyerr)?)?;
        }
        Ok(d)
    }
    let d = pyo3::types::PyDict::new(py);
    d.set_item(
        "fluid",
        table(py, &(FluidParams::default(), Threads::default()))?,
    )?;
    d.set_item("coupling", table(py, &CouplingParams::default())?)?;
    Ok(d)
}

/// A float64 2-d numpy array from any object, or a `TypeError` naming the argument, the type,
/// shape and dtype it got (no silent conversion of other dtypes).
fn array2<'py>(name: &str, obj: &Bound<'py, PyAny>) -> PyResult<PyReadonlyArray2<'py, f64>> {
    obj.extract::<PyReadonlyArray2<'py, f64>>().map_err(|_| {
        let attr = |a: &str| obj.getattr(a).and_then(|v| v.str().map(|s| s.to_string())).unwrap_or_else(|_| "?".into());
        let ty = obj.get_type().name().map(|n| n.to_string()).unwrap_or_else(|_| "?".into());
        pyo3::exceptions::PyTypeError::new_err(format!(
            "{name} must be a float64 numpy array of shape (N, 3); got {ty} with shape {} and dtype {}",
            attr("shape"),
            attr("dtype")
        ))
    })
}

/// An (N, 3) float64 array as rows [f64; 3], or a clear error naming it: C-contiguous arrays
/// are used in place, any other layout (Fortran order, strided views) is copied row by row.
fn rows3<'a>(name: &str, a: &'a PyReadonlyArray2<'_, f64>) -> PyResult<Cow<'a, [[f64; 3]]>> {
    let shape = a.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(param_err(
            name,
            format!("shape {shape:?}"),
            "must have shape (N, 3)",
        ));
    }
    if a.is_c_contiguous() {
        if let Ok(flat) = a.as_slice() {
            // SAFETY: [f64; 3] has the layout of three consecutive f64, and flat.len() = 3 N.
            let rows =
                unsafe { std::slice::from_raw_parts(flat.as_ptr() as *const [f64; 3], shape[0]) };
            return Ok(Cow::Borrowed(rows));
        }
    }
    Ok(Cow::Owned(
        a.as_array()
            .rows()
            .into_iter()
            .map(|r| [r[0], r[1], r[2]])
            .collect(),
    ))
}

/// A 1-d array as a slice: in place if contiguous, else copied.
fn slice1<'a, T: numpy::Element + Copy>(a: &'a PyReadonlyArray1<'_, T>) -> Cow<'a, [T]> {
    match a.as_slice() {
        Ok(s) => Cow::Borrowed(s),
        Err(_) => Cow::Owned(a.as_array().iter().copied().collect()),
    }
}

/// A fluctuating D3Q19 lattice Boltzmann fluid (see the README for every keyword).
#[pyclass(name = "Fluid", module = "fluctlb._native", frozen, weakref)]
pub struct PyFluid {
    /// Shared with the C handle of an OpenMM force (`openmm::openmm_fluid`), else its own.
    inner: Arc<Mutex<Fluid>>,
    /// What couples particles to this fluid ("a Coupling", "a System"), if anything.
    coupled: Mutex<Option<&'static str>>,
}

impl PyFluid {
    fn new_from(inner: Fluid) -> Self {
        Self::shared(Arc::new(Mutex::new(inner)))
    }

    fn shared(inner: Arc<Mutex<Fluid>>) -> Self {
        PyFluid {
            inner,
            coupled: Mutex::new(None),
        }
    }

    /// The engine fluid, or `BusyError` while another thread steps it.
    fn lock(&self) -> PyResult<MutexGuard<'_, Fluid>> {
        lock(&self.inner, "Fluid")
    }

    /// Mark the fluid as coupled by `by`; a `ParameterError` if something already is (two
    /// couplings would step it twice per MD step).
    fn claim(&self, by: &'static str) -> PyResult<()> {
        let mut c = self.coupled.lock().unwrap_or_else(|e| e.into_inner());
        if let Some(other) = *c {
            return Err(param_err(
                "fluid",
                format!("already coupled to {other}"),
                "one Coupling or System per Fluid (a second would step the fluid twice per MD \
                 step); delete the other one first",
            ));
        }
        *c = Some(by);
        Ok(())
    }

    fn release(&self) {
        *self.coupled.lock().unwrap_or_else(|e| e.into_inner()) = None;
    }
}

#[pymethods]
impl PyFluid {
    /// `shape` and the keywords of the one schema (README, "Units"), parsed by the engine with
    /// its defaults.
    #[new]
    #[pyo3(signature = (shape, **kwargs))]
    fn new(
        shape: &Bound<'_, PyAny>,
        kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
    ) -> PyResult<Self> {
        let mut p = (FluidParams::default(), Threads::default());
        p.set("shape", &text_of(shape)?).map_err(to_pyerr)?;
        let (params, threads) = set_keywords(p, kwargs)?;
        let mut inner = Fluid::new(params).map_err(to_pyerr)?;
        inner.set_threads(threads.0).map_err(to_pyerr)?;
        Ok(PyFluid::new_from(inner))
    }

    /// Advance `n` LB steps with the GIL released; Ctrl-C stops it (checked every ~0.1 s);
    /// `progress` shows a bar.
    #[pyo3(signature = (n=1, progress=false))]
    fn step(&self, py: Python<'_>, n: u64, progress: bool) -> PyResult<()> {
        let bar = if progress {
            indicatif::ProgressBar::new(n)
        } else {
            indicatif::ProgressBar::hidden()
        };
        let mut guard = self.lock()?;
        let fluid = &mut *guard;
        let mut left = n;
        while left > 0 {
            let k = py
                .detach(|| for_a_while(left, || fluid.step()))
                .map_err(to_pyerr)?;
            left -= k;
            bar.inc(k);
            py.check_signals()?;
        }
        bar.finish_and_clear();
        Ok(())
    }

    #[getter]
    fn shape(&self) -> PyResult<(usize, usize, usize)> {
        let [x, y, z] = self.lock()?.shape();
        Ok((x, y, z))
    }

    #[getter]
    fn steps_done(&self) -> PyResult<u64> {
        Ok(self.lock()?.steps_done())
    }

    /// Storage precision of the populations, "f64" or "f32".
    #[getter]
    fn precision(&self) -> PyResult<&'static str> {
        Ok(self.lock()?.precision().name())
    }

    /// Mass density, (nx, ny, nz); a read-only copy.
    #[getter]
    fn density<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let f = self.lock()?;
        let [x, y, z] = f.shape();
        read_only(shaped(py, f.density_field(), &[x, y, z])?)
    }

    /// Hydrodynamic velocity (j + f/2)/ρ, (nx, ny, nz, 3); a read-only copy.
    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let f = self.lock()?;
        let [x, y, z] = f.shape();
        read_only(shaped(py, f.velocity_field(), &[x, y, z, 3])?)
    }

    /// Physical pressure tensor Π^eq + ½(1+γ)Π^neq (viscous stress in flows), (nx, ny, nz, 3, 3);
    /// a read-only copy.
    #[getter]
    fn pressure_tensor<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let f = self.lock()?;
        let [x, y, z] = f.shape();
        read_only(shaped(py, f.pressure_tensor_field(), &[x, y, z, 3, 3])?)
    }

    /// Raw second moment Σ n_i c_i c_i of the pre-collision populations (for Green–Kubo),
    /// (nx, ny, nz, 3, 3); a read-only copy.
    #[getter]
    fn pressure_tensor_raw<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let f = self.lock()?;
        let [x, y, z] = f.shape();
        read_only(shaped(py, f.pressure_tensor_raw_field(), &[x, y, z, 3, 3])?)
    }

    /// Pre-collision populations (nx, ny, nz, 19) in lattice units (mass per node), direction
    /// order `fluctlb.D3Q19_VELOCITIES`. A read-only copy (the engine stores them pulled and
    /// post-collision): change them by assigning a whole array, `fluid.populations = p`.
    #[getter]
    fn get_populations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let f = self.lock()?;
        let [nx, ny, nz] = f.shape();
        let mut out = vec![0.0; nx * ny * nz * Q];
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    let n = f.populations_at(x, y, z);
                    let o = ((x * ny + y) * nz + z) * Q;
                    out[o..o + Q].copy_from_slice(&n);
                }
            }
        }
        read_only(shaped(py, out, &[nx, ny, nz, Q])?)
    }

    /// All populations at once, any memory layout; checked before any node is written.
    #[setter]
    fn set_populations(&self, value: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        let mut f = self.lock()?;
        let [nx, ny, nz] = f.shape();
        if value.shape() != [nx, ny, nz, Q] {
            return Err(param_err(
                "populations",
                format!("shape {:?}", value.shape()),
                &format!("must have shape ({nx}, {ny}, {nz}, {Q})"),
            ));
        }
        let v = value.as_array();
        if let Some((idx, _)) = v.indexed_iter().find(|(_, p)| !p.is_finite()) {
            return Err(param_err(
                "populations",
                format!("non-finite at ({}, {}, {})", idx[0], idx[1], idx[2]),
                "must be finite",
            ));
        }
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    let n: [f64; Q] = std::array::from_fn(|i| v[[x, y, z, i]]);
                    if !f.walls().is_solid(f.block().node(x, y, z)) {
                        f.set_populations_at(x, y, z, &n).map_err(to_pyerr)?;
                    }
                }
            }
        }
        Ok(())
    }

    fn total_mass(&self) -> PyResult<f64> {
        Ok(self.lock()?.total_mass())
    }

    fn total_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let p = self.lock()?.total_momentum();
        Ok((p[0], p[1], p[2]))
    }

    /// Momentum queued by the coupling for the next LB step (half of it is already in
    /// `total_momentum()`).
    fn pending_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let p = self.lock()?.pending_momentum();
        Ok((p[0], p[1], p[2]))
    }

    /// Momentum the walls and solids have taken up (bounce-back and the coupling's share next
    /// to them); fluid + particles + this is conserved.
    fn boundary_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let p = self.lock()?.boundary_momentum();
        Ok((p[0], p[1], p[2]))
    }

    fn kinetic_temperature(&self) -> PyResult<f64> {
        Ok(self.lock()?.kinetic_temperature())
    }

    /// Make `face` ("xlo" … "zhi") a no-slip wall moving with `velocity` (tangential).
    #[pyo3(signature = (face, velocity=(0.0, 0.0, 0.0)))]
    fn add_wall(&self, face: &str, velocity: (f64, f64, f64)) -> PyResult<()> {
        let f = Face::parse(face).map_err(to_pyerr)?;
        self.lock()?
            .add_wall(f, [velocity.0, velocity.1, velocity.2])
            .map_err(to_pyerr)
    }

    /// Solid nodes from a boolean (nx, ny, nz) array.
    fn set_solid(&self, mask: PyReadonlyArray3<'_, bool>) -> PyResult<()> {
        let mut f = self.lock()?;
        let [nx, ny, nz] = f.shape();
        if mask.shape() != [nx, ny, nz] {
            return Err(param_err(
                "mask",
                format!("shape {:?}", mask.shape()),
                &format!("must have shape ({nx}, {ny}, {nz})"),
            ));
        }
        let m = mask.as_array();
        let mut flat = vec![false; nx * ny * nz];
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    flat[x + nx * (y + ny * z)] = m[[x, y, z]];
                }
            }
        }
        f.set_solid(flat).map_err(to_pyerr)
    }

    /// Warnings about parameters that work but lose accuracy.
    #[getter]
    fn warnings(&self) -> PyResult<Vec<String>> {
        Ok(self.lock()?.warnings().to_vec())
    }

    /// Write a checkpoint of the fluid to `path`, atomically (src/io/state.rs).
    fn save(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        let guard = self.lock()?;
        let fluid = &*guard;
        py.detach(|| crate::io::state::save(&path, fluid, None))
            .map_err(to_pyerr)
    }

    /// Restore a checkpoint of [`save`] into this fluid, built with the same parameters,
    /// walls and solid mask; refused, changing nothing, if it does not fit or is damaged.
    fn load(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        if let Some(by) = *self.coupled.lock().unwrap_or_else(|e| e.into_inner()) {
            return Err(param_err(
                "fluid",
                format!("coupled to {by}"),
                "load a checkpoint into a fluid before coupling it (the coupling's step \
                 bookkeeping is not part of a fluid checkpoint)",
            ));
        }
        let mut guard = self.lock()?;
        let fluid = &mut *guard;
        py.detach(|| crate::io::state::load(&path, fluid, None))
            .map_err(to_pyerr)
    }
}

/// Make a fresh array read-only (writes raise instead of changing a copy that is then lost).
fn read_only<'py, T>(a: Bound<'py, T>) -> PyResult<Bound<'py, T>> {
    let kw = pyo3::types::PyDict::new(a.py());
    kw.set_item("write", false)?;
    a.as_any().call_method("setflags", (), Some(&kw))?;
    Ok(a)
}

fn shaped<'py>(
    py: Python<'py>,
    v: Vec<f64>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    v.into_pyarray(py).reshape(shape.to_vec())
}

use numpy::PyReadonlyArrayDyn;

/// Friction + noise coupling of point particles to a `Fluid` (docs/physics.md §7).
#[pyclass(name = "Coupling", module = "fluctlb._native", frozen)]
pub struct PyCoupling {
    fluid: Py<PyFluid>,
    inner: Mutex<Coupling>,
}

impl Drop for PyCoupling {
    fn drop(&mut self) {
        self.fluid.get().release();
    }
}

#[pymethods]
impl PyCoupling {
    #[new]
    #[pyo3(signature = (fluid, friction, dt, **kwargs))]
    fn new(
        fluid: Bound<'_, PyFluid>,
        friction: &Bound<'_, PyAny>,
        dt: &Bound<'_, PyAny>,
        kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
    ) -> PyResult<Self> {
        let params = coupling_keywords(friction, dt, kwargs)?;
        let pf = fluid.get();
        let inner = Coupling::new(&*pf.lock()?, params).map_err(to_pyerr)?;
        pf.claim("a Coupling")?;
        Ok(PyCoupling {
            fluid: fluid.unbind(),
            inner: Mutex::new(inner),
        })
    }

    /// Coupling forces (N, 3) at this MD step; their opposite times dt goes to the fluid.
    /// `positions`, `velocities`: (N, 3) float64 (any layout); `ids` (N,) uint64 noise keys;
    /// `friction` (N,) per-particle Γ.
    #[pyo3(signature = (positions, velocities, ids=None, friction=None))]
    fn forces<'py>(
        &self,
        py: Python<'py>,
        positions: &Bound<'py, PyAny>,
        velocities: &Bound<'py, PyAny>,
        ids: Option<PyReadonlyArray1<'py, u64>>,
        friction: Option<PyReadonlyArray1<'py, f64>>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let (positions, velocities) = (
            array2("positions", positions)?,
            array2("velocities", velocities)?,
        );
        let r = rows3("positions", &positions)?;
        let v = rows3("velocities", &velocities)?;
        let ids_s = ids.as_ref().map(slice1);
        let g_s = friction.as_ref().map(slice1);
        let mut out = vec![[0.0; 3]; r.len()];
        let coupling = lock(&self.inner, "Coupling")?;
        let mut fluid = self.fluid.get().lock()?;
        let p = Particles {
            positions: &r,
            velocities: &v,
            ids: ids_s.as_deref(),
            friction: g_s.as_deref(),
            coupled: None,
        };
        coupling.forces(&mut fluid, p, &mut out).map_err(to_pyerr)?;
        let flat: Vec<f64> = out.into_iter().flatten().collect();
        shaped(py, flat, &[r.len(), 3])
    }

    /// The fluid velocity u(r) (N, 3) that particles at `positions` see in this MD step, the u
    /// of F = -friction (v - u(r)) + noise (not `Fluid.velocity`: see docs/physics.md).
    fn fluid_velocity<'py>(
        &self,
        py: Python<'py>,
        positions: &Bound<'py, PyAny>,
    ) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let positions = array2("positions", positions)?;
        let r = rows3("positions", &positions)?;
        let coupling = lock(&self.inner, "Coupling")?;
        let mut fluid = self.fluid.get().lock()?;
        let u = coupling.fluid_velocity(&mut fluid, &r).map_err(to_pyerr)?;
        let flat: Vec<f64> = u.into_iter().flatten().collect();
        shaped(py, flat, &[r.len(), 3])
    }

    /// Close the MD step: every tau/dt calls the fluid advances one LB step (returns True).
    fn end_step(&self) -> PyResult<bool> {
        let mut coupling = lock(&self.inner, "Coupling")?;
        let mut fluid = self.fluid.get().lock()?;
        coupling.end_step(&mut fluid).map_err(to_pyerr)
    }

    #[getter]
    fn steps_per_lb(&self) -> PyResult<u64> {
        Ok(lock(&self.inner, "Coupling")?.steps_per_lb())
    }

    #[getter]
    fn warnings(&self) -> PyResult<Vec<String>> {
        Ok(lock(&self.inner, "Coupling")?.warnings().to_vec())
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFluid>()?;
    m.add_class::<PyCoupling>()?;
    m.add_class::<PySystem>()?;
    m.add_function(wrap_pyfunction!(effective_friction, m)?)?;
    m.add_function(wrap_pyfunction!(parameter_defaults, m)?)?;
    m.add_function(wrap_pyfunction!(openmm::openmm_check, m)?)?;
    m.add_function(wrap_pyfunction!(openmm::openmm_fluid, m)?)?;
    let vel: Vec<f64> = C.iter().flat_map(|c| c.map(f64::from)).collect();
    m.add(
        "D3Q19_VELOCITIES",
        vel.into_pyarray(m.py()).reshape([Q, 3])?,
    )?;
    m.add("D3Q19_WEIGHTS", PyArray1::from_slice(m.py(), &W))?;
    Ok(())
}

/// The effective friction of a point particle for these parameters (README, "Effective
/// friction"): g of 1/Γ_eff = 1/Γ + 1/(g η a) averaged over positions in the lattice cell, its
/// range, the mobility spread and Γ_eff in an infinite box and in a box of edge `box_l`.
#[pyfunction]
#[pyo3(signature = (friction, dt=None, box_l=None, box_nodes=8, per_axis=4, **kwargs))]
fn effective_friction<'py>(
    py: Python<'py>,
    friction: &Bound<'py, PyAny>,
    dt: Option<&Bound<'py, PyAny>>,
    box_l: Option<f64>,
    box_nodes: usize,
    per_axis: usize,
    kwargs: Option<&Bound<'py, pyo3::types::PyDict>>,
) -> PyResult<Bound<'py, pyo3::types::PyDict>> {
    let fp = set_keywords(FluidParams::default(), kwargs)?;
    let mut cp = CouplingParams::default();
    cp.set("friction", &text_of(friction)?).map_err(to_pyerr)?;
    // dt defaults to tau (one MD step per LB step).
    let dt = match dt {
        Some(d) => text_of(d)?,
        None => crate::schema::text(fp.tau),
    };
    cp.set("dt", &dt).map_err(to_pyerr)?;
    let scan = crate::coupling::FrictionScan {
        box_nodes,
        per_axis,
    };
    if let Some(l) = box_l {
        if !(l.is_finite() && l > 0.0) {
            return Err(param_err("box_l", l, "must be a finite number > 0"));
        }
    }
    let e = py
        .detach(|| crate::coupling::effective_friction(&fp, &cp, scan))
        .map_err(to_pyerr)?;
    let d = pyo3::types::PyDict::new(py);
    d.set_item("g", e.g_mean)?;
    d.set_item("g_min", e.g_min)?;
    d.set_item("g_max", e.g_max)?;
    d.set_item("mobility_spread", e.mobility_spread)?;
    d.set_item("gamma_eff", e.gamma_eff)?;
    if let Some(l) = box_l {
        d.set_item("gamma_eff_box", e.gamma_eff_in_box(l))?;
    }
    Ok(d)
}

/// Coupling parameters from typed values (the OpenMM host's), through the schema like the
/// keywords of [`coupling_keywords`].
fn coupling_params(
    friction: f64,
    dt: f64,
    kt: Option<f64>,
    seed: u64,
    noise: &str,
) -> PyResult<CouplingParams> {
    let (f, d, k, s) = (
        crate::schema::text(friction),
        crate::schema::text(dt),
        crate::schema::text_optional(kt),
        seed.to_string(),
    );
    let pairs = [
        ("friction", f.as_str()),
        ("dt", d.as_str()),
        ("kT", k.as_str()),
        ("seed", s.as_str()),
        ("noise", noise),
    ];
    CouplingParams::default().with(pairs).map_err(to_pyerr)
}

/// The coupling of `Coupling` and `System`: `friction`, `dt` and the keywords (kT, seed,
/// noise) through the schema, with its defaults.
fn coupling_keywords(
    friction: &Bound<'_, PyAny>,
    dt: &Bound<'_, PyAny>,
    kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
) -> PyResult<CouplingParams> {
    let mut p = CouplingParams::default();
    p.set("friction", &text_of(friction)?).map_err(to_pyerr)?;
    p.set("dt", &text_of(dt)?).map_err(to_pyerr)?;
    set_keywords(p, kwargs)
}

/// The engine side of a `System`.
struct SystemState {
    sys: crate::md::System,
    /// Set once numpy views of the particle arrays exist: the arrays must not move then.
    exported: bool,
}

/// The native MD (velocity Verlet, LB coupling between the half kicks) on a `Fluid`.
#[pyclass(name = "System", module = "fluctlb._native", frozen)]
pub struct PySystem {
    fluid: Py<PyFluid>,
    inner: Mutex<SystemState>,
}

impl Drop for PySystem {
    fn drop(&mut self) {
        self.fluid.get().release();
    }
}

impl PySystem {
    fn lock(&self) -> PyResult<MutexGuard<'_, SystemState>> {
        lock(&self.inner, "System")
    }

    /// Run `f` with the system and the user's fluid (the engine's system does not own it).
    fn with_fluid<R>(
        &self,
        f: impl FnOnce(&mut crate::md::System, &mut Fluid) -> R,
    ) -> PyResult<R> {
        let mut st = self.lock()?;
        let mut pf = self.fluid.get().lock()?;
        Ok(f(&mut st.sys, &mut pf))
    }
}

#[pymethods]
impl PySystem {
    #[new]
    #[pyo3(signature = (fluid, dt, friction, **kwargs))]
    fn new(
        fluid: Bound<'_, PyFluid>,
        dt: &Bound<'_, PyAny>,
        friction: &Bound<'_, PyAny>,
        kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
    ) -> PyResult<Self> {
        let params = coupling_keywords(friction, dt, kwargs)?;
        let pf = fluid.get();
        let user = pf.lock()?;
        // The Python Fluid keeps the fluid; the engine's system takes it in each call.
        let inner = crate::md::System::coupled(&user, params).map_err(to_pyerr)?;
        drop(user);
        pf.claim("a System")?;
        Ok(PySystem {
            fluid: fluid.unbind(),
            inner: Mutex::new(SystemState {
                sys: inner,
                exported: false,
            }),
        })
    }

    /// Add particles from (N, 3) positions (and velocities), any memory layout; `masses` and
    /// `types` scalars. All rows are checked before any particle is added.
    #[pyo3(signature = (positions, velocities=None, masses=1.0, types=0))]
    fn add_particles(
        &self,
        positions: &Bound<'_, PyAny>,
        velocities: Option<&Bound<'_, PyAny>>,
        masses: f64,
        types: usize,
    ) -> PyResult<Vec<usize>> {
        let positions = array2("positions", positions)?;
        let velocities = velocities.map(|v| array2("velocities", v)).transpose()?;
        let mut st = self.lock()?;
        if st.exported {
            return Err(param_err(
                "add_particles",
                "called after positions/velocities/forces were read",
                "add all particles before taking numpy views of the particle arrays",
            ));
        }
        let r = rows3("positions", &positions)?;
        let v = match &velocities {
            Some(a) => rows3("velocities", a)?,
            None => Cow::Owned(vec![[0.0; 3]; r.len()]),
        };
        st.sys
            .add_particles(types, masses, &r, &v)
            .map_err(to_pyerr)
    }

    /// WCA (default) or shifted LJ between all particles.
    #[pyo3(signature = (epsilon=1.0, sigma=1.0, cutoff=None))]
    fn set_pair(&self, epsilon: f64, sigma: f64, cutoff: Option<f64>) -> PyResult<()> {
        let mut p = crate::md::forces::PairPotential::wca(epsilon, sigma);
        if let Some(c) = cutoff {
            p.cutoff = c;
        }
        self.lock()?.sys.set_pair(p).map_err(to_pyerr)
    }

    /// Bonds from an (M, 2) integer array: kind "fene" or "harmonic" with k and r0. All pairs
    /// are checked before any bond is added.
    #[pyo3(signature = (pairs, kind="fene", k=30.0, r0=1.5))]
    fn add_bonds(
        &self,
        pairs: PyReadonlyArray2<'_, i64>,
        kind: &str,
        k: f64,
        r0: f64,
    ) -> PyResult<()> {
        use crate::md::forces::BondKind;
        let b = match kind {
            "fene" => BondKind::Fene { k, r0 },
            "harmonic" => BondKind::Harmonic { k, r0 },
            other => return Err(param_err("kind", other, "one of \"fene\", \"harmonic\"")),
        };
        let a = pairs.as_array();
        if a.ncols() != 2 {
            return Err(param_err(
                "pairs",
                format!("shape {:?}", pairs.shape()),
                "must have shape (M, 2)",
            ));
        }
        let mut ij = Vec::with_capacity(a.nrows());
        for row in a.rows() {
            let (i, j) = (row[0], row[1]);
            if i < 0 || j < 0 {
                return Err(param_err(
                    "pairs",
                    format!("({i}, {j})"),
                    "indices must be >= 0",
                ));
            }
            ij.push((i as usize, j as usize));
        }
        self.lock()?.sys.add_bonds(&ij, b).map_err(to_pyerr)
    }

    /// `n` MD steps with the GIL released (Ctrl-C checked every ~0.1 s); `progress` shows a bar.
    #[pyo3(signature = (n, progress=false))]
    fn run(&self, py: Python<'_>, n: u64, progress: bool) -> PyResult<()> {
        let bar = if progress {
            indicatif::ProgressBar::new(n)
        } else {
            indicatif::ProgressBar::hidden()
        };
        let mut st = self.lock()?;
        let mut pf = self.fluid.get().lock()?;
        let (sys, fluid) = (&mut st.sys, &mut *pf);
        let mut left = n;
        let r = loop {
            if left == 0 {
                break Ok(());
            }
            match py.detach(|| for_a_while(left, || sys.step_in(fluid))) {
                Ok(k) => {
                    bar.inc(k);
                    left -= k;
                }
                Err(e) => break Err(to_pyerr(e)),
            }
            if let Err(e) = py.check_signals() {
                break Err(e);
            }
        };
        bar.finish_and_clear();
        r
    }

    fn __len__(&self) -> PyResult<usize> {
        Ok(self.lock()?.sys.len())
    }

    /// Read-only numpy view (N, 3) of the live positions (wrapped into the box).
    #[getter]
    fn positions<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        view(slf, |s| &s.positions)
    }
    /// Read-only numpy view (N, 3) of the live positions without periodic wrapping (for MSDs).
    #[getter]
    fn unwrapped<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        view(slf, |s| &s.unwrapped)
    }
    /// Read-only numpy view (N, 3) of the live (full-step) velocities.
    #[getter]
    fn velocities<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        view(slf, |s| &s.velocities)
    }
    /// Read-only numpy view (N, 3) of the conservative + external forces of the last step.
    #[getter]
    fn forces<'py>(slf: Bound<'py, Self>) -> PyResult<Bound<'py, PyAny>> {
        view(slf, |s| &s.forces)
    }

    fn particle_temperature(&self) -> PyResult<f64> {
        Ok(self.lock()?.sys.particle_temperature())
    }

    /// Conserved total momentum of fluid + particles.
    fn total_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let p = self
            .with_fluid(|s, f| s.total_momentum_in(f))?
            .map_err(to_pyerr)?;
        Ok((p[0], p[1], p[2]))
    }

    /// Momentum the reflecting walls took up from the particles (fluid + particles +
    /// `fluid.boundary_momentum()` + this is conserved).
    fn wall_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let p = self.lock()?.sys.wall_momentum();
        Ok((p[0], p[1], p[2]))
    }

    #[getter]
    fn fluid(&self, py: Python<'_>) -> Py<PyFluid> {
        self.fluid.clone_ref(py)
    }

    /// Write a checkpoint of the system (fluid, coupling counters, particles) to `path`,
    /// atomically.
    fn save(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        self.with_fluid(|s, f| py.detach(|| s.save_in(f, &path)))?
            .map_err(to_pyerr)
    }

    /// Restore a checkpoint of `save` into this system, built the same way (fluid parameters,
    /// walls, mask, tau/dt, particles with the same ids, types and masses); refused, changing
    /// nothing, otherwise. Live views of positions etc. stay valid.
    fn load(&self, py: Python<'_>, path: std::path::PathBuf) -> PyResult<()> {
        self.with_fluid(|s, f| py.detach(|| s.load_in(f, &path)))?
            .map_err(to_pyerr)
    }
}

/// A read-only numpy array viewing one of the system's particle arrays; it keeps the System
/// alive, and the System refuses to add particles (which would move the arrays) from then on.
fn view<'py>(
    slf: Bound<'py, PySystem>,
    which: fn(&crate::md::System) -> &Vec<[f64; 3]>,
) -> PyResult<Bound<'py, PyAny>> {
    let (ptr, n) = {
        let mut st = slf.get().lock()?;
        st.exported = true;
        let v = which(&st.sys);
        (v.as_ptr() as *const f64, v.len())
    };
    // SAFETY: the Vec lives inside the pyclass object passed as the array's base, so it outlives
    // the view; `exported` stops add_particles from reallocating it; nothing else resizes it.
    let arr = unsafe {
        let a = numpy::ndarray::ArrayView2::from_shape_ptr((n, 3), ptr);
        numpy::PyArray2::borrow_from_array(&a, slf.into_any())
    };
    read_only(arr.into_any())
}
