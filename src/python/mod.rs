//! The Python module `fluctlb._native` (pyo3 + numpy): thin wrappers that convert and forward.
//! Parameters are keyword arguments in MD units as in the Rust engine; fields come back as
//! numpy arrays (x slowest); `step` releases the GIL and checks for Ctrl-C every ~0.1 s.
//! Errors map once, in [`to_pyerr`], onto the exception tree of `fluctlb._errors`. A `Fluid` made
//! with an mpi4py communicator is split over its ranks ([`mpi`]); its calls are then collective,
//! and the ranks agree on every error ([`agreed`]).
//!
//! The classes are `frozen` and keep their engine object in a `Mutex`: a call while another
//! thread holds it (a `step` or `run` with the GIL released) raises `BusyError`, not a panic.

mod mpi;
mod openmm;

use std::borrow::Cow;
use std::sync::{Arc, Mutex, MutexGuard, TryLockError};
use std::time::{Duration, Instant};

use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::comm::{self, Reduce};
use crate::coupling::{Coupling, CouplingParams, Particles};
use crate::error::Error;
use crate::fluid::{Fluid, FluidParams};
use crate::lattice::d3q19::{C, Q, W};
use crate::lattice::subdomain::Decomposition;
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

/// `n` steps of a split fluid: in chunks of ~0.1 s whose length the ranks agree on (the
/// slowest rank's), checking for Ctrl-C between them; a Ctrl-C on any rank stops every rank
/// after the same step (`KeyboardInterrupt` on all), so that none waits for another.
fn split_steps(
    py: Python<'_>,
    fluid: &mut Fluid,
    n: u64,
    bar: &indicatif::ProgressBar,
) -> PyResult<()> {
    let (mut left, mut chunk) = (n, 1u64);
    while left > 0 {
        let k = chunk.min(left);
        let t = Instant::now();
        let r = py.detach(|| (0..k).try_for_each(|_| fluid.step()));
        agreed(fluid, r).map_err(to_pyerr)?;
        left -= k;
        bar.inc(k);
        let per_step = t.elapsed().as_secs_f64() / k as f64;
        let want = (SIGNAL_CHECK.as_secs_f64() / per_step.max(1e-9)).clamp(1.0, 1e6);
        let interrupt = py.check_signals().err();
        let mut v = [want.floor(), -f64::from(u8::from(interrupt.is_some()))];
        fluid
            .comm()
            .all_reduce(&mut v, Reduce::Min)
            .map_err(to_pyerr)?;
        if v[1] < 0.0 {
            bar.finish_and_clear();
            return Err(interrupt.unwrap_or_else(|| {
                pyo3::exceptions::PyKeyboardInterrupt::new_err(
                    "interrupted on another rank (every rank stopped after the same step)",
                )
            }));
        }
        chunk = v[0] as u64;
    }
    bar.finish_and_clear();
    Ok(())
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

/// [`set_keywords`] with the engine's error (for a split fluid, whose ranks agree on it).
fn keywords_checked<T: Schema>(
    mut params: T,
    kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
) -> crate::error::Result<T> {
    if let Some(kw) = kwargs {
        for (k, v) in kw.iter() {
            let key: String = k.extract().map_err(|e| from_py("keyword", e))?;
            let text = text_of(&v).map_err(|e| from_py(&key, e))?;
            params.set(&key, &text)?;
        }
    }
    Ok(params)
}

/// A Python error (a value that does not convert) as the engine's, for [`agreed`].
fn from_py(name: &str, e: PyErr) -> Error {
    Error::param(name, "refused", e.to_string())
}

/// On a split fluid, `r` agreed by every rank: each gets the same error, that of the rank
/// that saw the cause (so no rank goes on to a collective call the others skip). Collective
/// there; `r` itself on one block.
fn agreed<T>(f: &Fluid, r: crate::error::Result<T>) -> crate::error::Result<T> {
    if f.subdomain().is_split() {
        comm::agree_same(f.comm(), r)
    } else {
        r
    }
}

/// On a split fluid, `v` summed over the ranks (in rank order: the same bits on every rank).
fn summed<const N: usize>(f: &Fluid, mut v: [f64; N]) -> PyResult<[f64; N]> {
    if f.subdomain().is_split() {
        f.comm().all_reduce(&mut v, Reduce::Sum).map_err(to_pyerr)?;
    }
    Ok(v)
}

/// Three whole numbers (a decomposition) from a Python sequence.
fn three(name: &str, obj: &Bound<'_, PyAny>) -> crate::error::Result<[usize; 3]> {
    obj.extract::<(usize, usize, usize)>()
        .map(|(a, b, c)| [a, b, c])
        .map_err(|_| {
            let shown = obj
                .str()
                .map(|s| s.to_string())
                .unwrap_or_else(|_| "?".into());
            Error::param(
                name,
                shown,
                "must be three whole numbers >= 1 (parts along x, y, z)",
            )
        })
}

/// Which block of a per-node array a call got: the local block of a split fluid, or the whole
/// lattice (of which this rank takes its block). `what` names the argument.
fn block_or_whole(
    f: &Fluid,
    what: &str,
    shape: &[usize],
    comps: &[usize],
) -> crate::error::Result<[usize; 3]> {
    let b = f.block();
    let local: Vec<usize> = b.shape.iter().chain(comps).copied().collect();
    let whole: Vec<usize> = b.global.iter().chain(comps).copied().collect();
    if shape == local.as_slice() {
        Ok([0; 3])
    } else if shape == whole.as_slice() {
        Ok(b.offset)
    } else {
        let fmt = |v: &[usize]| {
            v.iter()
                .map(|x| x.to_string())
                .collect::<Vec<_>>()
                .join(", ")
        };
        let valid = if local == whole {
            format!("must have shape ({})", fmt(&local))
        } else {
            format!(
                "must have the shape of this rank's block ({}) or of the whole lattice ({})",
                fmt(&local),
                fmt(&whole)
            )
        };
        Err(Error::param(what, format!("shape {shape:?}"), valid))
    }
}

/// The field `name` of this rank's block, flat (x slowest), with its per-node shape.
fn local_field(f: &Fluid, name: &str) -> crate::error::Result<(Vec<f64>, Vec<usize>)> {
    Ok(match name {
        "density" => (f.density_field(), vec![]),
        "velocity" => (f.velocity_field(), vec![3]),
        "pressure_tensor" => (f.pressure_tensor_field(), vec![3, 3]),
        "pressure_tensor_raw" => (f.pressure_tensor_raw_field(), vec![3, 3]),
        "populations" => (local_populations(f), vec![Q]),
        other => {
            return Err(Error::param(
                "field",
                format!("\"{other}\""),
                "one of \"density\", \"velocity\", \"pressure_tensor\", \
                 \"pressure_tensor_raw\", \"populations\"",
            ))
        }
    })
}

/// Pre-collision populations of this rank's block, (nx, ny, nz, 19) flat.
fn local_populations(f: &Fluid) -> Vec<f64> {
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
    out
}

/// The blocks of every rank (`local`, x slowest, `comps` values a node) put together at rank
/// `root` as the whole lattice; `None` elsewhere. Collective.
fn gather_field(
    f: &Fluid,
    local: &[f64],
    comps: usize,
    root: usize,
) -> crate::error::Result<Option<Vec<f64>>> {
    let sub = f.subdomain();
    let Some(parts) = comm::gather_bytes(f.comm(), comm::as_bytes(local), root)? else {
        return Ok(None);
    };
    let d = Decomposition::from_cuts(sub.block.global, sub.cuts.clone(), sub.parts)?;
    let [_, gy, gz] = sub.block.global;
    let mut out = vec![0.0; sub.block.global.iter().product::<usize>() * comps];
    for (r, bytes) in parts.iter().enumerate() {
        let b = d.subdomain(r)?.block;
        let [nx, ny, nz] = b.shape;
        if bytes.len() != nx * ny * nz * comps * 8 {
            return Err(Error::Internal(format!(
                "gather: rank {r} sent {} B for a block of {nx} x {ny} x {nz}",
                bytes.len()
            )));
        }
        let mut v = vec![0.0f64; nx * ny * nz * comps];
        comm::as_bytes_mut(&mut v).copy_from_slice(bytes);
        let o = b.offset;
        // One run of nz nodes at a time (z fastest in both).
        let run = nz * comps;
        for x in 0..nx {
            for y in 0..ny {
                let src = (x * ny + y) * run;
                let dst = (((x + o[0]) * gy + y + o[1]) * gz + o[2]) * comps;
                out[dst..dst + run].copy_from_slice(&v[src..src + run]);
            }
        }
    }
    Ok(Some(out))
}

/// A fluid over the ranks of an mpi4py communicator: every rank makes its block, the ranks
/// agreeing on the outcome (and on the shape and decomposition, checked). Collective.
fn split_fluid(
    comm: &Bound<'_, PyAny>,
    shape: &Bound<'_, PyAny>,
    decomposition: Option<&Bound<'_, PyAny>>,
    kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
) -> PyResult<(Fluid, mpi::PyTransport)> {
    let t = mpi::PyTransport::dup(comm)?;
    let (rank, size) = (comm::Transport::rank(&t), comm::Transport::size(&t));
    let parsed = (|| {
        let mut p = (FluidParams::default(), Threads::default());
        p.set("shape", &text_of(shape).map_err(|e| from_py("shape", e))?)?;
        let (params, threads) = keywords_checked(p, kwargs)?;
        let parts = match decomposition {
            Some(d) if !d.is_none() => three("decomposition", d)?,
            _ => Decomposition::dims(params.shape, size).ok_or_else(|| {
                Error::param(
                    "comm",
                    format!("{size} ranks"),
                    format!(
                        "a shape {:?} cannot be cut into {size} blocks of at least one node",
                        params.shape
                    ),
                )
            })?,
        };
        if parts.iter().product::<usize>() != size {
            return Err(Error::param(
                "decomposition",
                format!("{parts:?}"),
                format!("the parts must multiply to the {size} ranks of comm"),
            ));
        }
        Ok((params, threads, parts))
    })();
    let (params, threads, parts) = comm::agree_same(&t, parsed).map_err(to_pyerr)?;
    // Every rank must cut the same lattice the same way.
    let key: Vec<f64> = params
        .shape
        .iter()
        .chain(&parts)
        .map(|&v| v as f64)
        .collect();
    let (mut lo, mut hi) = (key.clone(), key);
    let same = comm::Transport::all_reduce(&t, &mut lo, Reduce::Min)
        .and_then(|()| comm::Transport::all_reduce(&t, &mut hi, Reduce::Max));
    same.map_err(to_pyerr)?;
    if lo != hi {
        return Err(param_err(
            "shape and decomposition",
            "differ between ranks",
            "every rank of comm must make the fluid with the same shape and decomposition",
        ));
    }
    let made = (|| {
        let sub = Decomposition::even(params.shape, parts)?.subdomain(rank)?;
        let mut f = Fluid::new_subdomain(params, sub, Box::new(t.clone()))?;
        f.set_threads(threads.0)?;
        Ok(f)
    })();
    let f = comm::agree_same(&t, made).map_err(to_pyerr)?;
    Ok((f, t))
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
    /// The mpi4py transport of a split fluid (for its counters).
    mpi: Option<Arc<mpi::MpiComm>>,
}

impl PyFluid {
    fn new_from(inner: Fluid) -> Self {
        Self::shared(Arc::new(Mutex::new(inner)))
    }

    fn shared(inner: Arc<Mutex<Fluid>>) -> Self {
        PyFluid {
            inner,
            coupled: Mutex::new(None),
            mpi: None,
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
    ///
    /// `comm` (an mpi4py communicator of several ranks) splits the lattice into one block per
    /// rank, `decomposition` parts along x, y, z (default: the cut of least area); every rank
    /// makes the fluid with the same arguments. A communicator of one rank is no split.
    #[new]
    #[pyo3(signature = (shape, comm=None, decomposition=None, **kwargs))]
    fn new(
        shape: &Bound<'_, PyAny>,
        comm: Option<&Bound<'_, PyAny>>,
        decomposition: Option<&Bound<'_, PyAny>>,
        kwargs: Option<&Bound<'_, pyo3::types::PyDict>>,
    ) -> PyResult<Self> {
        let comm = comm.filter(|c| !c.is_none());
        let decomposition = decomposition.filter(|d| !d.is_none());
        match comm {
            Some(c) if mpi::rank_size(c)?.1 > 1 => {
                let (f, t) = split_fluid(c, shape, decomposition, kwargs)?;
                return Ok(PyFluid {
                    mpi: Some(t.0),
                    ..PyFluid::new_from(f)
                });
            }
            _ => {
                if let Some(d) = decomposition {
                    let parts = three("decomposition", d).map_err(to_pyerr)?;
                    if parts != [1; 3] {
                        return Err(param_err(
                            "decomposition",
                            format!("{parts:?}"),
                            "must be (1, 1, 1) without a communicator of several ranks (comm)",
                        ));
                    }
                }
            }
        }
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
        if fluid.subdomain().is_split() {
            return split_steps(py, fluid, n, &bar);
        }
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

    /// Shape (nx, ny, nz) of this rank's block of a split fluid (the whole lattice if not
    /// split); the field properties (`density`, `populations`, ...) are of this block.
    #[getter]
    fn local_shape(&self) -> PyResult<(usize, usize, usize)> {
        let [x, y, z] = self.lock()?.shape();
        Ok((x, y, z))
    }

    /// Global index of this rank's first node.
    #[getter]
    fn local_offset(&self) -> PyResult<(usize, usize, usize)> {
        let [x, y, z] = self.lock()?.block().offset;
        Ok((x, y, z))
    }

    /// What this rank's transport carried so far, of a split fluid (None if not split):
    /// `calls`, `bytes_sent` and `seconds` inside the calls (the waiting for other ranks
    /// included).
    fn transport_stats<'py>(
        &self,
        py: Python<'py>,
    ) -> PyResult<Option<Bound<'py, pyo3::types::PyDict>>> {
        let Some(m) = &self.mpi else {
            return Ok(None);
        };
        let (calls, bytes, secs) = m.stats();
        let d = pyo3::types::PyDict::new(py);
        d.set_item("calls", calls)?;
        d.set_item("bytes_sent", bytes)?;
        d.set_item("seconds", secs)?;
        Ok(Some(d))
    }

    /// Parts along x, y, z of the split over the ranks of `comm` ((1, 1, 1) if not split).
    #[getter]
    fn decomposition(&self) -> PyResult<(usize, usize, usize)> {
        let [x, y, z] = self.lock()?.subdomain().parts;
        Ok((x, y, z))
    }

    /// The whole field `name` ("density", "velocity", "pressure_tensor",
    /// "pressure_tensor_raw", "populations") gathered from every rank: a numpy array of the
    /// whole lattice on rank `root`, None elsewhere. Collective on a split fluid.
    #[pyo3(signature = (name, root=0))]
    fn gather<'py>(
        &self,
        py: Python<'py>,
        name: &str,
        root: usize,
    ) -> PyResult<Option<Bound<'py, PyArrayDyn<f64>>>> {
        let f = self.lock()?;
        let ranks: usize = f.subdomain().parts.iter().product();
        let field = (|| {
            if root >= ranks {
                return Err(Error::param(
                    "root",
                    root,
                    format!("must be a rank, below {ranks}"),
                ));
            }
            local_field(&f, name)
        })();
        let (local, comps) = agreed(&f, field).map_err(to_pyerr)?;
        let per: usize = comps.iter().product();
        let whole = if f.subdomain().is_split() {
            let g = py.detach(|| gather_field(&f, &local, per, root));
            agreed(&f, g).map_err(to_pyerr)?
        } else {
            Some(local)
        };
        let shape: Vec<usize> = f.params().shape.iter().chain(&comps).copied().collect();
        whole.map(|w| read_only(shaped(py, w, &shape)?)).transpose()
    }

    /// Shape of the whole lattice (of a split fluid too: see `local_shape`).
    #[getter]
    fn shape(&self) -> PyResult<(usize, usize, usize)> {
        let [x, y, z] = self.lock()?.params().shape;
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
        read_only(shaped(py, local_populations(&f), &[nx, ny, nz, Q])?)
    }

    /// All populations at once, any memory layout; checked before any node is written. Of a
    /// split fluid: this rank's block, or the whole lattice (each rank takes its block);
    /// collective.
    #[setter]
    fn set_populations(&self, value: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        let mut f = self.lock()?;
        let [nx, ny, nz] = f.shape();
        let v = value.as_array();
        let checked = block_or_whole(&f, "populations", value.shape(), &[Q]).and_then(|o| {
            for x in 0..nx {
                for y in 0..ny {
                    for z in 0..nz {
                        let at = [x + o[0], y + o[1], z + o[2]];
                        if (0..Q).any(|i| !v[[at[0], at[1], at[2], i]].is_finite()) {
                            return Err(Error::param(
                                "populations",
                                format!("non-finite at ({}, {}, {})", at[0], at[1], at[2]),
                                "must be finite",
                            ));
                        }
                    }
                }
            }
            Ok(o)
        });
        let o = agreed(&f, checked).map_err(to_pyerr)?;
        let mut set = || -> crate::error::Result<()> {
            for x in 0..nx {
                for y in 0..ny {
                    for z in 0..nz {
                        let n: [f64; Q] =
                            std::array::from_fn(|i| v[[x + o[0], y + o[1], z + o[2], i]]);
                        if !f.walls().is_solid(f.block().node(x, y, z)) {
                            f.set_populations_at(x, y, z, &n)?;
                        }
                    }
                }
            }
            Ok(())
        };
        let r = set();
        agreed(&f, r).map_err(to_pyerr)
    }

    // The totals of a split fluid are of the whole lattice (collective).
    fn total_mass(&self) -> PyResult<f64> {
        let f = self.lock()?;
        Ok(summed(&f, [f.total_mass()])?[0])
    }

    fn total_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let f = self.lock()?;
        let p = summed(&f, f.total_momentum())?;
        Ok((p[0], p[1], p[2]))
    }

    /// Momentum queued by the coupling for the next LB step (half of it is already in
    /// `total_momentum()`).
    fn pending_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let f = self.lock()?;
        let p = summed(&f, f.pending_momentum())?;
        Ok((p[0], p[1], p[2]))
    }

    /// Momentum the walls and solids have taken up (bounce-back and the coupling's share next
    /// to them); fluid + particles + this is conserved.
    fn boundary_momentum(&self) -> PyResult<(f64, f64, f64)> {
        let f = self.lock()?;
        let p = summed(&f, f.boundary_momentum())?;
        Ok((p[0], p[1], p[2]))
    }

    fn kinetic_temperature(&self) -> PyResult<f64> {
        let f = self.lock()?;
        if !f.subdomain().is_split() {
            return Ok(f.kinetic_temperature());
        }
        // The mean over the fluid nodes of every block.
        let n = f.fluid_nodes() as f64;
        let [s, n] = summed(&f, [f.kinetic_temperature() * n, n])?;
        Ok(s / n)
    }

    /// Make `face` ("xlo" … "zhi") a no-slip wall moving with `velocity` (tangential).
    #[pyo3(signature = (face, velocity=(0.0, 0.0, 0.0)))]
    fn add_wall(&self, face: &str, velocity: (f64, f64, f64)) -> PyResult<()> {
        let mut fl = self.lock()?;
        let r =
            Face::parse(face).and_then(|f| fl.add_wall(f, [velocity.0, velocity.1, velocity.2]));
        agreed(&fl, r).map_err(to_pyerr)
    }

    /// Solid nodes from a boolean (nx, ny, nz) array; of a split fluid, this rank's block or
    /// the whole lattice (each rank takes its block); collective.
    fn set_solid(&self, mask: PyReadonlyArray3<'_, bool>) -> PyResult<()> {
        let mut f = self.lock()?;
        let [nx, ny, nz] = f.shape();
        let o = agreed(&f, block_or_whole(&f, "mask", mask.shape(), &[])).map_err(to_pyerr)?;
        let m = mask.as_array();
        let mut flat = vec![false; nx * ny * nz];
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    flat[x + nx * (y + ny * z)] = m[[x + o[0], y + o[1], z + o[2]]];
                }
            }
        }
        let r = f.set_solid(flat);
        agreed(&f, r).map_err(to_pyerr)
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
        let r = py.detach(|| crate::io::state::save(&path, fluid, None));
        agreed(fluid, r).map_err(to_pyerr)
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
        let r = py.detach(|| crate::io::state::load(&path, fluid, None));
        agreed(fluid, r).map_err(to_pyerr)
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
        {
            // A split fluid's ranks agree on the arguments first (the call is collective).
            let f = self.fluid.get().lock()?;
            if f.subdomain().is_split() {
                let check = (|| -> PyResult<()> {
                    rows3("positions", &array2("positions", positions)?)?;
                    rows3("velocities", &array2("velocities", velocities)?)?;
                    Ok(())
                })();
                let check = check.map_err(|e| from_py("positions, velocities", e));
                agreed(&f, check).map_err(to_pyerr)?;
            }
        }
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
        let done = coupling.forces(&mut fluid, p, &mut out);
        agreed(&fluid, done).map_err(to_pyerr)?;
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
        let r = coupling.end_step(&mut fluid);
        agreed(&fluid, r).map_err(to_pyerr)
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
        let ranks: usize = user.subdomain().parts.iter().product();
        if ranks > 1 {
            return Err(param_err(
                "fluid",
                format!("split over {ranks} ranks (comm)"),
                "the native System runs on one rank: make its Fluid without comm (or with a \
                 communicator of one rank); on several ranks couple particles with Coupling",
            ));
        }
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
