//! The Python module `fluctlb._native` (pyo3 + numpy): thin wrappers that convert and forward.
//! Parameters are keyword arguments in MD units as in the Rust engine; fields come back as
//! numpy arrays (x slowest); `step` releases the GIL and checks for Ctrl-C between chunks of
//! steps. Errors map once, in [`to_pyerr`], onto the exception tree of `fluctlb._errors`.

mod openmm;

use numpy::{
    IntoPyArray, PyArray1, PyArrayDyn, PyArrayMethods, PyReadonlyArray1, PyReadonlyArray2,
    PyReadonlyArray3, PyUntypedArrayMethods,
};
use pyo3::prelude::*;

use crate::coupling::{Coupling, CouplingParams, Particles};
use crate::error::Error;
use crate::fluid::{Fluid, FluidParams, GhostModes};
use crate::lattice::d3q19::{C, Q, W};
use crate::rng::NoiseKind;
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

/// An (N, 3) float64 C-contiguous array as a slice of [f64; 3], or a clear error naming it.
fn rows3<'a>(name: &str, a: &'a PyReadonlyArray2<'_, f64>) -> PyResult<&'a [[f64; 3]]> {
    let shape = a.shape();
    if shape.len() != 2 || shape[1] != 3 {
        return Err(param_err(
            name,
            format!("shape {shape:?}"),
            "must have shape (N, 3)",
        ));
    }
    let flat = a
        .as_slice()
        .map_err(|_| param_err(name, "a non-contiguous array", "must be C-contiguous"))?;
    // SAFETY: [f64; 3] has the layout of three consecutive f64, and flat.len() = 3 N.
    Ok(unsafe { std::slice::from_raw_parts(flat.as_ptr() as *const [f64; 3], shape[0]) })
}

/// A fluctuating D3Q19 lattice Boltzmann fluid (see the README for every keyword).
#[pyclass(name = "Fluid", module = "fluctlb._native")]
pub struct PyFluid {
    inner: Fluid,
}

#[pymethods]
impl PyFluid {
    #[new]
    #[pyo3(signature = (shape, agrid=1.0, tau=1.0, density=1.0, viscosity=1.0/6.0, bulk_viscosity=None, kT=0.0, seed=0, force_density=(0.0, 0.0, 0.0), ghost_modes="zero", noise="gaussian", threads=0))]
    #[allow(non_snake_case, clippy::too_many_arguments)]
    fn new(
        shape: (usize, usize, usize),
        agrid: f64,
        tau: f64,
        density: f64,
        viscosity: f64,
        bulk_viscosity: Option<f64>,
        kT: f64,
        seed: u64,
        force_density: (f64, f64, f64),
        ghost_modes: &str,
        noise: &str,
        threads: usize,
    ) -> PyResult<Self> {
        let params = FluidParams {
            shape: [shape.0, shape.1, shape.2],
            agrid,
            tau,
            density,
            viscosity,
            bulk_viscosity,
            kt: kT,
            seed,
            force_density: [force_density.0, force_density.1, force_density.2],
            ghost_modes: GhostModes::parse(ghost_modes, "ghost_modes").map_err(to_pyerr)?,
            noise: NoiseKind::parse(noise, "noise").map_err(to_pyerr)?,
        };
        let mut inner = Fluid::new(params).map_err(to_pyerr)?;
        inner.set_threads(threads).map_err(to_pyerr)?;
        Ok(PyFluid { inner })
    }

    /// Advance `n` LB steps with the GIL released; Ctrl-C stops between chunks of steps;
    /// `progress` shows a bar.
    #[pyo3(signature = (n=1, progress=false))]
    fn step(&mut self, py: Python<'_>, n: u64, progress: bool) -> PyResult<()> {
        let bar = if progress {
            indicatif::ProgressBar::new(n)
        } else {
            indicatif::ProgressBar::hidden()
        };
        let chunk = (1u64 << 22) / self.inner.block().len() as u64 + 1;
        let mut left = n;
        while left > 0 {
            let k = left.min(chunk);
            let fluid = &mut self.inner;
            py.detach(|| fluid.run(k)).map_err(to_pyerr)?;
            left -= k;
            bar.inc(k);
            py.check_signals()?;
        }
        bar.finish_and_clear();
        Ok(())
    }

    #[getter]
    fn shape(&self) -> (usize, usize, usize) {
        let [x, y, z] = self.inner.shape();
        (x, y, z)
    }

    #[getter]
    fn steps_done(&self) -> u64 {
        self.inner.steps_done()
    }

    /// Mass density, (nx, ny, nz).
    #[getter]
    fn density<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let [x, y, z] = self.inner.shape();
        shaped(py, self.inner.density_field(), &[x, y, z])
    }

    /// Hydrodynamic velocity (j + f/2)/ρ, (nx, ny, nz, 3).
    #[getter]
    fn velocity<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let [x, y, z] = self.inner.shape();
        shaped(py, self.inner.velocity_field(), &[x, y, z, 3])
    }

    /// Physical pressure tensor Π^eq + ½(1+γ)Π^neq (viscous stress in flows), (nx, ny, nz, 3, 3).
    #[getter]
    fn pressure_tensor<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let [x, y, z] = self.inner.shape();
        shaped(py, self.inner.pressure_tensor_field(), &[x, y, z, 3, 3])
    }

    /// Raw second moment Σ n_i c_i c_i of the pre-collision populations (for Green–Kubo),
    /// (nx, ny, nz, 3, 3).
    #[getter]
    fn pressure_tensor_raw<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let [x, y, z] = self.inner.shape();
        shaped(py, self.inner.pressure_tensor_raw_field(), &[x, y, z, 3, 3])
    }

    /// Pre-collision populations (nx, ny, nz, 19) in lattice units (mass per node), direction
    /// order `fluctlb.D3Q19_VELOCITIES`. A copy: the engine stores them pulled and post-collision.
    #[getter]
    fn get_populations<'py>(&self, py: Python<'py>) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
        let [nx, ny, nz] = self.inner.shape();
        let mut out = vec![0.0; nx * ny * nz * Q];
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    let n = self.inner.populations_at(x, y, z);
                    let o = ((x * ny + y) * nz + z) * Q;
                    out[o..o + Q].copy_from_slice(&n);
                }
            }
        }
        shaped(py, out, &[nx, ny, nz, Q])
    }

    #[setter]
    fn set_populations(&mut self, value: PyReadonlyArrayDyn<'_, f64>) -> PyResult<()> {
        let [nx, ny, nz] = self.inner.shape();
        if value.shape() != [nx, ny, nz, Q] {
            return Err(param_err(
                "populations",
                format!("shape {:?}", value.shape()),
                &format!("must have shape ({nx}, {ny}, {nz}, {Q})"),
            ));
        }
        let v = value.as_array();
        for x in 0..nx {
            for y in 0..ny {
                for z in 0..nz {
                    let n: [f64; Q] = std::array::from_fn(|i| v[[x, y, z, i]]);
                    if n.iter().any(|p| !p.is_finite()) {
                        return Err(param_err(
                            "populations",
                            format!("non-finite at ({x}, {y}, {z})"),
                            "must be finite",
                        ));
                    }
                    if !self
                        .inner
                        .walls()
                        .is_solid(self.inner.block().node(x, y, z))
                    {
                        self.inner
                            .set_populations_at(x, y, z, &n)
                            .map_err(to_pyerr)?;
                    }
                }
            }
        }
        Ok(())
    }

    fn total_mass(&self) -> f64 {
        self.inner.total_mass()
    }

    fn total_momentum(&self) -> (f64, f64, f64) {
        let p = self.inner.total_momentum();
        (p[0], p[1], p[2])
    }

    /// Momentum queued by the coupling for the next LB step (half of it is already in
    /// `total_momentum()`).
    fn pending_momentum(&self) -> (f64, f64, f64) {
        let p = self.inner.pending_momentum();
        (p[0], p[1], p[2])
    }

    fn kinetic_temperature(&self) -> f64 {
        self.inner.kinetic_temperature()
    }

    /// Make `face` ("xlo" … "zhi") a no-slip wall moving with `velocity` (tangential).
    #[pyo3(signature = (face, velocity=(0.0, 0.0, 0.0)))]
    fn add_wall(&mut self, face: &str, velocity: (f64, f64, f64)) -> PyResult<()> {
        let f = Face::parse(face).map_err(to_pyerr)?;
        self.inner
            .add_wall(f, [velocity.0, velocity.1, velocity.2])
            .map_err(to_pyerr)
    }

    /// Solid nodes from a boolean (nx, ny, nz) array.
    fn set_solid(&mut self, mask: PyReadonlyArray3<'_, bool>) -> PyResult<()> {
        let [nx, ny, nz] = self.inner.shape();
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
        self.inner.set_solid(flat).map_err(to_pyerr)
    }

    /// Warnings about parameters that work but lose accuracy.
    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.inner.warnings().to_vec()
    }
}

fn shaped<'py>(
    py: Python<'py>,
    v: Vec<f64>,
    shape: &[usize],
) -> PyResult<Bound<'py, PyArrayDyn<f64>>> {
    v.into_pyarray(py).reshape(shape.to_vec())
}

use numpy::PyReadonlyArrayDyn;

/// Friction + noise coupling of point particles to a `Fluid` (physics.md §7).
#[pyclass(name = "Coupling", module = "fluctlb._native")]
pub struct PyCoupling {
    fluid: Py<PyFluid>,
    inner: Coupling,
}

#[pymethods]
impl PyCoupling {
    #[new]
    #[pyo3(signature = (fluid, friction, dt, kT=None, seed=0, noise="gaussian"))]
    #[allow(non_snake_case)]
    fn new(
        fluid: Bound<'_, PyFluid>,
        friction: f64,
        dt: f64,
        kT: Option<f64>,
        seed: u64,
        noise: &str,
    ) -> PyResult<Self> {
        let params = coupling_params(friction, dt, kT, seed, noise)?;
        let inner = Coupling::new(&fluid.borrow().inner, params).map_err(to_pyerr)?;
        Ok(PyCoupling {
            fluid: fluid.unbind(),
            inner,
        })
    }

    /// Coupling forces (N, 3) at this MD step; their opposite times dt goes to the fluid.
    /// `positions`, `velocities`: (N, 3) float64 C-contiguous; `ids` (N,) uint64 noise keys;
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
        let ids_s = match &ids {
            Some(a) => Some(
                a.as_slice()
                    .map_err(|_| param_err("ids", "non-contiguous", "must be C-contiguous"))?,
            ),
            None => None,
        };
        let g_s = match &friction {
            Some(a) => Some(
                a.as_slice()
                    .map_err(|_| param_err("friction", "non-contiguous", "must be C-contiguous"))?,
            ),
            None => None,
        };
        let mut out = vec![[0.0; 3]; r.len()];
        let mut fluid = self.fluid.borrow_mut(py);
        let p = Particles {
            positions: r,
            velocities: v,
            ids: ids_s,
            friction: g_s,
            coupled: None,
        };
        self.inner
            .forces(&mut fluid.inner, p, &mut out)
            .map_err(to_pyerr)?;
        let flat: Vec<f64> = out.into_iter().flatten().collect();
        shaped(py, flat, &[r.len(), 3])
    }

    /// Close the MD step: every tau/dt calls the fluid advances one LB step (returns True).
    fn end_step(&mut self, py: Python<'_>) -> PyResult<bool> {
        let mut fluid = self.fluid.borrow_mut(py);
        self.inner.end_step(&mut fluid.inner).map_err(to_pyerr)
    }

    #[getter]
    fn steps_per_lb(&self) -> u64 {
        self.inner.steps_per_lb()
    }

    #[getter]
    fn warnings(&self) -> Vec<String> {
        self.inner.warnings().to_vec()
    }
}

#[pymodule]
fn _native(m: &Bound<'_, PyModule>) -> PyResult<()> {
    m.add_class::<PyFluid>()?;
    m.add_class::<PyCoupling>()?;
    m.add_class::<PySystem>()?;
    m.add_class::<openmm::PyHostCoupling>()?;
    m.add_function(wrap_pyfunction!(openmm::openmm_register, m)?)?;
    m.add_function(wrap_pyfunction!(openmm::openmm_callbacks, m)?)?;
    let vel: Vec<f64> = C.iter().flat_map(|c| c.map(f64::from)).collect();
    m.add(
        "D3Q19_VELOCITIES",
        vel.into_pyarray(m.py()).reshape([Q, 3])?,
    )?;
    m.add("D3Q19_WEIGHTS", PyArray1::from_slice(m.py(), &W))?;
    Ok(())
}

/// The coupling keywords shared by `Coupling` and `System`.
fn coupling_params(
    friction: f64,
    dt: f64,
    kt: Option<f64>,
    seed: u64,
    noise: &str,
) -> PyResult<CouplingParams> {
    Ok(CouplingParams {
        friction,
        dt,
        kt,
        seed,
        noise: NoiseKind::parse(noise, "noise").map_err(to_pyerr)?,
    })
}

/// A one-node fluid that holds the place of the user's `Fluid` inside a `System` between calls
/// (the Python `Fluid` object owns the real one; `System` swaps it in for each call).
fn placeholder() -> PyResult<Fluid> {
    Fluid::new(FluidParams {
        shape: [1, 1, 1],
        ..Default::default()
    })
    .map_err(to_pyerr)
}

/// The native MD (velocity Verlet, LB coupling between the half kicks) on a `Fluid`.
#[pyclass(name = "System", module = "fluctlb._native")]
pub struct PySystem {
    fluid: Py<PyFluid>,
    inner: crate::md::System,
    /// Set once numpy views of the particle arrays exist: the arrays must not move then.
    exported: bool,
}

impl PySystem {
    /// Run `f` with the user's fluid swapped into the engine.
    fn with_fluid<R>(&mut self, py: Python<'_>, f: impl FnOnce(&mut crate::md::System) -> R) -> R {
        let mut pf = self.fluid.borrow_mut(py);
        std::mem::swap(
            self.inner.fluid_mut().expect("lattice solvent"),
            &mut pf.inner,
        );
        let r = f(&mut self.inner);
        std::mem::swap(
            self.inner.fluid_mut().expect("lattice solvent"),
            &mut pf.inner,
        );
        r
    }
}

#[pymethods]
impl PySystem {
    #[new]
    #[pyo3(signature = (fluid, dt, friction, kT=None, seed=0, noise="gaussian"))]
    #[allow(non_snake_case)]
    fn new(
        fluid: Bound<'_, PyFluid>,
        dt: f64,
        friction: f64,
        kT: Option<f64>,
        seed: u64,
        noise: &str,
    ) -> PyResult<Self> {
        let params = coupling_params(friction, dt, kT, seed, noise)?;
        // Validate first, so that an error leaves the user's fluid where it is.
        Coupling::new(&fluid.borrow().inner, params.clone()).map_err(to_pyerr)?;
        let real = std::mem::replace(&mut fluid.borrow_mut().inner, placeholder()?);
        let mut inner = crate::md::System::new(real, params).map_err(to_pyerr)?;
        // The engine keeps a placeholder; the Python Fluid keeps the real fluid.
        std::mem::swap(
            inner.fluid_mut().expect("lattice solvent"),
            &mut fluid.borrow_mut().inner,
        );
        Ok(PySystem {
            fluid: fluid.unbind(),
            inner,
            exported: false,
        })
    }

    /// Add particles from (N, 3) positions (and velocities); `masses` and `types` scalars or (N,).
    #[pyo3(signature = (positions, velocities=None, masses=1.0, types=0))]
    fn add_particles(
        &mut self,
        positions: &Bound<'_, PyAny>,
        velocities: Option<&Bound<'_, PyAny>>,
        masses: f64,
        types: usize,
    ) -> PyResult<Vec<usize>> {
        let positions = array2("positions", positions)?;
        let velocities = velocities.map(|v| array2("velocities", v)).transpose()?;
        if self.exported {
            return Err(param_err(
                "add_particles",
                "called after positions/velocities/forces were read",
                "add all particles before taking numpy views of the particle arrays",
            ));
        }
        let r = rows3("positions", &positions)?;
        let v: Vec<[f64; 3]> = match &velocities {
            Some(a) => {
                let v = rows3("velocities", a)?;
                if v.len() != r.len() {
                    return Err(param_err(
                        "velocities",
                        format!("length {}", v.len()),
                        &format!("must equal the number of positions {}", r.len()),
                    ));
                }
                v.to_vec()
            }
            None => vec![[0.0; 3]; r.len()],
        };
        r.iter()
            .zip(&v)
            .map(|(ri, vi)| {
                self.inner
                    .add_particle(types, masses, *ri, *vi)
                    .map_err(to_pyerr)
            })
            .collect()
    }

    /// WCA (default) or shifted LJ between all particles.
    #[pyo3(signature = (epsilon=1.0, sigma=1.0, cutoff=None))]
    fn set_pair(&mut self, epsilon: f64, sigma: f64, cutoff: Option<f64>) -> PyResult<()> {
        let mut p = crate::md::forces::PairPotential::wca(epsilon, sigma);
        if let Some(c) = cutoff {
            p.cutoff = c;
        }
        self.inner.set_pair(p).map_err(to_pyerr)
    }

    /// Bonds from an (M, 2) integer array: kind "fene" or "harmonic" with k and r0.
    #[pyo3(signature = (pairs, kind="fene", k=30.0, r0=1.5))]
    fn add_bonds(
        &mut self,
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
        for row in a.rows() {
            let (i, j) = (row[0], row[1]);
            if i < 0 || j < 0 {
                return Err(param_err(
                    "pairs",
                    format!("({i}, {j})"),
                    "indices must be >= 0",
                ));
            }
            self.inner
                .add_bond(i as usize, j as usize, b)
                .map_err(to_pyerr)?;
        }
        Ok(())
    }

    /// `n` MD steps with the GIL released (Ctrl-C between chunks); `progress` shows a bar.
    #[pyo3(signature = (n, progress=false))]
    fn run(&mut self, py: Python<'_>, n: u64, progress: bool) -> PyResult<()> {
        let bar = if progress {
            indicatif::ProgressBar::new(n)
        } else {
            indicatif::ProgressBar::hidden()
        };
        let chunk = 1000u64; // MD steps between Ctrl-C checks
        let mut left = n;
        while left > 0 {
            let k = left.min(chunk);
            let fluid = self.fluid.clone_ref(py);
            let mut pf = fluid.borrow_mut(py);
            let sys = &mut self.inner;
            std::mem::swap(sys.fluid_mut().expect("lattice solvent"), &mut pf.inner);
            let r = py.detach(|| sys.run(k));
            std::mem::swap(sys.fluid_mut().expect("lattice solvent"), &mut pf.inner);
            drop(pf);
            r.map_err(to_pyerr)?;
            bar.inc(k);
            left -= k;
            py.check_signals()?;
        }
        bar.finish_and_clear();
        Ok(())
    }

    fn __len__(&self) -> usize {
        self.inner.len()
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

    fn particle_temperature(&self) -> f64 {
        self.inner.particle_temperature()
    }

    /// Conserved total momentum of fluid + particles.
    fn total_momentum(&mut self, py: Python<'_>) -> (f64, f64, f64) {
        let p = self.with_fluid(py, |s| s.total_momentum());
        (p[0], p[1], p[2])
    }

    #[getter]
    fn fluid(&self, py: Python<'_>) -> Py<PyFluid> {
        self.fluid.clone_ref(py)
    }
}

/// A read-only numpy array viewing one of the system's particle arrays; it keeps the System
/// alive, and the System refuses to add particles (which would move the arrays) from then on.
fn view<'py>(
    slf: Bound<'py, PySystem>,
    which: fn(&crate::md::System) -> &Vec<[f64; 3]>,
) -> PyResult<Bound<'py, PyAny>> {
    let (ptr, n) = {
        let mut me = slf.borrow_mut();
        me.exported = true;
        let v = which(&me.inner);
        (v.as_ptr() as *const f64, v.len())
    };
    // SAFETY: the Vec lives inside the pyclass object passed as the array's base, so it outlives
    // the view; `exported` stops add_particles from reallocating it; nothing else resizes it.
    let arr = unsafe {
        let a = numpy::ndarray::ArrayView2::from_shape_ptr((n, 3), ptr);
        numpy::PyArray2::borrow_from_array(&a, slf.into_any())
    };
    let kw = pyo3::types::PyDict::new(arr.py());
    kw.set_item("write", false)?;
    arr.call_method("setflags", (), Some(&kw))?;
    Ok(arr.into_any())
}
