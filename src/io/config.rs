//! The TOML run configuration of `fluctlb run`. Keys mirror [`FluidParams`]; unknown keys are
//! refused, and every range error names the key as `section.key`.
//!
//! ```toml
//! [fluid]
//! shape = [32, 32, 32]
//! agrid = 1.0            # lattice spacing
//! tau = 1.0              # LB time step
//! density = 1.0
//! viscosity = 0.1667     # dynamic shear viscosity
//! bulk_viscosity = 0.1667  # optional, default = viscosity
//! kT = 1e-4
//! seed = 42
//! force_density = [0.0, 0.0, 0.0]
//! ghost_modes = "zero"   # or "trt"
//! noise = "gaussian"     # or "uniform"
//!
//! [[wall]]
//! face = "zlo"           # xlo xhi ylo yhi zlo zhi
//! velocity = [0.0, 0.0, 0.0]
//!
//! [init]                 # optional: a shear wave u_x = A sin(2π m (z+½)/nz)
//! shear_wave = { amplitude = 0.01, mode = 1 }
//!
//! [run]
//! steps = 1000
//! output_every = 10      # rows of observables.csv
//! fields_every = 0       # .npy fields; 0 = only at the end
//! threads = 0            # 0 = all cores
//! ```

use serde::Deserialize;

use crate::error::{Error, Result};
use crate::fluid::boundaries::Face;
use crate::fluid::{FluidParams, GhostModes};
use crate::rng::NoiseKind;

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Config {
    pub fluid: FluidSection,
    #[serde(default)]
    pub wall: Vec<WallSection>,
    #[serde(default)]
    pub init: InitSection,
    #[serde(default)]
    pub run: RunSection,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FluidSection {
    pub shape: [usize; 3],
    #[serde(default = "one")]
    pub agrid: f64,
    #[serde(default = "one")]
    pub tau: f64,
    #[serde(default = "one")]
    pub density: f64,
    pub viscosity: f64,
    pub bulk_viscosity: Option<f64>,
    #[serde(rename = "kT", default)]
    pub kt: f64,
    #[serde(default)]
    pub seed: u64,
    #[serde(default)]
    pub force_density: [f64; 3],
    #[serde(default = "zero_ghosts")]
    pub ghost_modes: String,
    #[serde(default = "gaussian")]
    pub noise: String,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct WallSection {
    pub face: String,
    #[serde(default)]
    pub velocity: [f64; 3],
}

#[derive(Debug, Default, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct InitSection {
    pub shear_wave: Option<ShearWave>,
}

/// u_x(z) = amplitude · sin(2π mode (z + ½)/nz), MD velocity units.
#[derive(Debug, Clone, Copy, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ShearWave {
    pub amplitude: f64,
    #[serde(default = "one_usize")]
    pub mode: usize,
}

#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunSection {
    #[serde(default = "thousand")]
    pub steps: u64,
    #[serde(default = "ten")]
    pub output_every: u64,
    #[serde(default)]
    pub fields_every: u64,
    #[serde(default)]
    pub threads: usize,
}

impl Default for RunSection {
    fn default() -> Self {
        RunSection {
            steps: thousand(),
            output_every: ten(),
            fields_every: 0,
            threads: 0,
        }
    }
}

fn one() -> f64 {
    1.0
}
fn one_usize() -> usize {
    1
}
fn thousand() -> u64 {
    1000
}
fn ten() -> u64 {
    10
}
fn zero_ghosts() -> String {
    "zero".into()
}
fn gaussian() -> String {
    "gaussian".into()
}

impl Config {
    /// Parse a configuration from TOML text.
    pub fn parse(text: &str) -> Result<Config> {
        let c: Config = toml::from_str(text).map_err(|e| Error::Config(e.to_string()))?;
        if c.run.output_every == 0 {
            return Err(Error::param("run.output_every", 0, "must be >= 1"));
        }
        if let Some(w) = c.init.shear_wave {
            if !w.amplitude.is_finite() {
                return Err(Error::param(
                    "init.shear_wave.amplitude",
                    w.amplitude,
                    "must be finite",
                ));
            }
            if w.mode == 0 || w.mode > c.fluid.shape[2] / 2 {
                return Err(Error::param(
                    "init.shear_wave.mode",
                    w.mode,
                    format!("must lie in 1..={} (nz/2)", c.fluid.shape[2] / 2),
                ));
            }
        }
        Ok(c)
    }

    /// Read and parse a configuration file.
    pub fn load(path: &std::path::Path) -> Result<Config> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.display().to_string(),
            source,
        })?;
        Config::parse(&text)
    }

    /// The fluid parameters (validated later by `Fluid::new`, with `fluid.` prefixed names).
    pub fn fluid_params(&self) -> Result<FluidParams> {
        let f = &self.fluid;
        Ok(FluidParams {
            shape: f.shape,
            agrid: f.agrid,
            tau: f.tau,
            density: f.density,
            viscosity: f.viscosity,
            bulk_viscosity: f.bulk_viscosity,
            kt: f.kt,
            seed: f.seed,
            force_density: f.force_density,
            ghost_modes: GhostModes::parse(&f.ghost_modes, "fluid.ghost_modes")?,
            noise: NoiseKind::parse(&f.noise, "fluid.noise")?,
        })
    }

    /// Walls as (face, velocity) pairs.
    pub fn walls(&self) -> Result<Vec<(Face, [f64; 3])>> {
        self.wall
            .iter()
            .map(|w| {
                Face::parse(&w.face)
                    .map(|f| (f, w.velocity))
                    .map_err(|e| e.in_section("wall"))
            })
            .collect()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unknown_key_is_named() {
        let e = Config::parse("[fluid]\nshape=[4,4,4]\nviscosity=0.1\nviscosty=2\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("viscosty"), "{e}");
    }

    #[test]
    fn bad_choice_is_named() {
        let c = Config::parse("[fluid]\nshape=[4,4,4]\nviscosity=0.1\nnoise=\"pink\"\n").unwrap();
        let e = c.fluid_params().unwrap_err().to_string();
        assert!(
            e.contains("fluid.noise = pink") && e.contains("uniform"),
            "{e}"
        );
    }
}
