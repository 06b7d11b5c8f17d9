//! The engine side of `fluctlb.openmm.LBForce` that the C ABI does not cover: the parameter
//! checks made when the force is built (before any Context, so errors and warnings come at
//! once) and the Python `Fluid` of the solvent a compiled force drives.
//!
//! The compiled force (`openmm_force/`) drives the engine through `include/fluctlb.h`, resolved
//! from this extension; `fluctlb.openmm` reaches the same handle through the same C ABI.

use pyo3::prelude::*;

use super::{coupling_params, to_pyerr, PyFluid, Seed};
use crate::coupling::{CouplingParams, HostCoupling};
use crate::error::Error;

/// Check the coupling parameters of an LBForce against `probe` (a fluid with the parameters
/// of the ones the force will build; any shape): friction, kT, per-particle frictions, the
/// selection. Returns the engine's warnings (fluid and coupling, once each).
#[pyfunction]
#[pyo3(signature = (probe, friction, kT=None, seed=Seed(0), noise="gaussian", particles=None,
                    particle_friction=None))]
#[allow(non_snake_case)]
pub fn openmm_check(
    probe: Bound<'_, PyFluid>,
    friction: f64,
    kT: Option<f64>,
    seed: Seed,
    noise: &str,
    particles: Option<Vec<usize>>,
    particle_friction: Option<Vec<f64>>,
) -> PyResult<Vec<String>> {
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
    Ok(warnings)
}

/// The fluid of the C handle at address `solvent` (what the compiled force's
/// `fluctlb_openmm_solvent` returns), shared: a `Fluid` that sees every step the force makes.
/// A `ParameterError` if `solvent` is no live handle.
#[pyfunction]
pub fn openmm_fluid(solvent: usize) -> PyResult<PyFluid> {
    crate::capi::shared_fluid(solvent)
        .map(PyFluid::shared)
        .ok_or_else(|| {
            to_pyerr(Error::param(
                "solvent",
                format!("{solvent:#x}"),
                "must be a live fluctlb solvent handle",
            ))
        })
}
