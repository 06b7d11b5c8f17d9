//! The TOML run configuration of `fluctlb run`. `[fluid]` holds keys of the one schema
//! ([`FluidParams::FIELDS`], parsed by [`Schema::set`] as for Python and the C ABI), with its
//! defaults (every key is optional: a 16³ lattice in lattice units, ρ = 1, η = 1/6, athermal);
//! unknown keys are refused, and every range error names the key as `section.key`.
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
//! precision = "f64"      # or "f32" (storage only; arithmetic stays f64)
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
use crate::fluid::FluidParams;
use crate::schema::Schema;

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
    pub particles: Option<ParticlesSection>,
    #[serde(default)]
    pub analysis: AnalysisSection,
}

/// `[particles]`: what to put in the fluid and how it is coupled (MD units). With particles,
/// `run.steps` counts MD steps.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ParticlesSection {
    /// "tracers" (random ideal gas), "polymer" (bead–spring chain), "single", "xyz".
    pub kind: String,
    /// Number of tracers or polymer beads.
    #[serde(default = "one_usize")]
    pub n: usize,
    #[serde(default = "one")]
    pub mass: f64,
    /// Bare friction Γ.
    pub friction: f64,
    /// MD time step; tau/dt must be a whole number.
    pub dt: f64,
    #[serde(default)]
    pub seed: u64,
    /// "lb" (coupled to the fluid) or "langevin" (same Γ and kT, no hydrodynamics).
    #[serde(default = "lb")]
    pub solvent: String,
    /// Constant external force on every particle.
    #[serde(default)]
    pub force: [f64; 3],
    /// `single`: initial position and velocity.
    pub position: Option<[f64; 3]>,
    #[serde(default)]
    pub velocity: [f64; 3],
    /// `xyz`: file with "N", a comment line, then "TYPE x y z" per particle.
    pub file: Option<String>,
    /// `polymer`: "fene" (default, k = 30, r0 = 1.5) or "harmonic" (k, r0 = bond length).
    pub bond: Option<String>,
    pub bond_k: Option<f64>,
    pub bond_r0: Option<f64>,
    /// `polymer`: initial bond length.
    #[serde(default = "bond_length")]
    pub bond_length: f64,
    /// WCA repulsion between all particles (default: on for polymers, off otherwise).
    pub wca: Option<bool>,
    #[serde(default = "one")]
    pub epsilon: f64,
    #[serde(default = "one")]
    pub sigma: f64,
}

/// `[analysis]`: what the run measures besides the CSV time series.
#[derive(Debug, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnalysisSection {
    /// Write vacf.csv (multiple-tau correlator of all particle velocities).
    #[serde(default = "yes")]
    pub vacf: bool,
    /// Window (MD time) over which the VACF is compared with the hydrodynamic tail.
    pub tail_window: Option<[f64; 2]>,
    /// Measure g (and Γ_eff) by dragging one particle through a 16³ copy of the fluid, to
    /// predict the diffusion coefficient.
    #[serde(default)]
    pub measure_friction: bool,
}

impl Default for AnalysisSection {
    fn default() -> Self {
        AnalysisSection {
            vacf: true,
            tail_window: None,
            measure_friction: false,
        }
    }
}

fn lb() -> String {
    "lb".into()
}
fn yes() -> bool {
    true
}
fn bond_length() -> f64 {
    0.97
}

/// `[fluid]`: keys of [`FluidParams`] with their values as text, in file order; the keys are
/// checked when the file is read, the values by [`Config::fluid_params`].
#[derive(Debug, Default)]
pub struct FluidSection(pub Vec<(String, String)>);

/// The text of a TOML value for [`Schema::set`]: strings as they are, numbers as Rust writes
/// them (exact), arrays as their elements separated by spaces.
fn value_text(v: &toml::Value) -> String {
    match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) => format!("{f}"),
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Array(a) => a.iter().map(value_text).collect::<Vec<_>>().join(" "),
        other => other.to_string(),
    }
}

impl<'de> Deserialize<'de> for FluidSection {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        let table = toml::Table::deserialize(d)?;
        let keys = FluidParams::keys();
        let mut pairs = Vec::with_capacity(table.len());
        for (k, v) in table {
            if !FluidParams::FIELDS
                .iter()
                .any(|f| f.name == k || f.alias == Some(&k))
            {
                let list: Vec<String> = keys.iter().map(|k| format!("`{k}`")).collect();
                return Err(serde::de::Error::custom(format!(
                    "unknown field `{k}`, expected one of {}",
                    list.join(", ")
                )));
            }
            pairs.push((k, value_text(&v)));
        }
        Ok(FluidSection(pairs))
    }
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
            let nz = c.fluid_shape()?[2];
            if w.mode == 0 || w.mode > nz / 2 {
                return Err(Error::param(
                    "init.shear_wave.mode",
                    w.mode,
                    format!("must lie in 1..={} (nz/2)", nz / 2),
                ));
            }
        }
        // One [[wall]] per face: a second one would silently replace the first.
        let walls = c.walls()?;
        for (j, (face, _)) in walls.iter().enumerate() {
            if let Some(i) = walls[..j].iter().position(|(f, _)| f == face) {
                return Err(Error::param(
                    "wall.face",
                    face.name(),
                    format!(
                        "[[wall]] entries {} and {} both name face {}: give each face once",
                        i + 1,
                        j + 1,
                        face.name()
                    ),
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

    /// The fluid parameters: the defaults with the `[fluid]` keys set in file order (ranges
    /// are validated later by `Fluid::new`; name them with `fluid.` prefixed).
    pub fn fluid_params(&self) -> Result<FluidParams> {
        let pairs = self.fluid.0.iter().map(|(k, v)| (k.as_str(), v.as_str()));
        FluidParams::default()
            .with(pairs)
            .map_err(|e| e.in_section("fluid"))
    }

    /// `fluid.shape` alone (the other keys are parsed by [`Config::fluid_params`]).
    fn fluid_shape(&self) -> Result<[usize; 3]> {
        let shape = self.fluid.0.iter().filter(|(k, _)| k == "shape");
        let pairs = shape.map(|(k, v)| (k.as_str(), v.as_str()));
        FluidParams::default()
            .with(pairs)
            .map(|p| p.shape)
            .map_err(|e| e.in_section("fluid"))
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
    fn fluid_defaults_are_those_of_fluid_params() {
        let c = Config::parse("[fluid]\n").unwrap();
        assert_eq!(c.fluid_params().unwrap(), FluidParams::default());
    }

    #[test]
    fn unknown_key_is_named() {
        let e = Config::parse("[fluid]\nshape=[4,4,4]\nviscosity=0.1\nviscosty=2\n")
            .unwrap_err()
            .to_string();
        assert!(e.contains("viscosty"), "{e}");
    }

    #[test]
    fn every_fluid_key_is_read_from_toml() {
        let text = "[fluid]\nshape = [8, 6, 4]\nagrid = 0.5\ntau = 0.25\ndensity = 2\n\
                    viscosity = 0.3\nbulk_viscosity = 0.7\nkT = 1e-4\nseed = 99\n\
                    force_density = [1e-5, 0, -2]\nghost_modes = \"trt\"\nnoise = \"uniform\"\n\
                    precision = \"f32\"\n";
        let p = Config::parse(text).unwrap().fluid_params().unwrap();
        let want = FluidParams {
            shape: [8, 6, 4],
            agrid: 0.5,
            tau: 0.25,
            density: 2.0,
            viscosity: 0.3,
            bulk_viscosity: Some(0.7),
            kt: 1e-4,
            seed: 99,
            force_density: [1e-5, 0.0, -2.0],
            ghost_modes: crate::GhostModes::Trt,
            noise: crate::NoiseKind::Uniform,
            precision: crate::Precision::F32,
        };
        assert_eq!(p, want);
        // The TOML keys are the schema's, all of them.
        for f in FluidParams::FIELDS {
            assert!(text.contains(&format!("\n{} = ", f.name)), "{}", f.name);
        }
    }

    #[test]
    fn bad_choice_is_named() {
        let c = Config::parse("[fluid]\nshape=[4,4,4]\nviscosity=0.1\nnoise=\"pink\"\n").unwrap();
        let e = c.fluid_params().unwrap_err().to_string();
        let p =
            Config::parse("[fluid]\nshape=[4,4,4]\nviscosity=0.1\nprecision=\"f16\"\n").unwrap();
        let e2 = p.fluid_params().unwrap_err().to_string();
        assert!(
            e2.contains("fluid.precision = f16") && e2.contains("\"f32\""),
            "{e2}"
        );
        assert!(
            e.contains("fluid.noise = pink") && e.contains("uniform"),
            "{e}"
        );
    }
}
