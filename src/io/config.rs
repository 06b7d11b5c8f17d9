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
use crate::fluid::{FluidParams, GhostModes, Precision};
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
    #[serde(default = "f64_name")]
    pub precision: String,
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
fn f64_name() -> String {
    "f64".into()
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
            precision: Precision::parse(&f.precision, "fluid.precision")?,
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

/// Rough bytes per particle of a [`crate::System`] and its coupling (positions, velocities,
/// forces, stencils).
const BYTES_PER_PARTICLE: u128 = 256;

/// A user-given particle count: at least 1, and one whose arrays fit in memory.
fn check_count(name: &str, n: usize) -> Result<()> {
    if n == 0 {
        return Err(Error::param(
            name,
            0,
            "must be >= 1 (leave out [particles] for a run without particles)",
        ));
    }
    if n as u64 > crate::lattice::MAX_NODES {
        return Err(Error::param(
            name,
            n,
            format!("at most {} particles", crate::lattice::MAX_NODES),
        ));
    }
    crate::lattice::memory::check_bytes(
        name,
        &n.to_string(),
        n as u128 * BYTES_PER_PARTICLE,
        "the particles",
    )
}

impl ParticlesSection {
    /// Build the particle system on `fluid` (or, for `solvent = "langevin"`, in a box of the
    /// fluid's size without it). Errors name the `particles.` key.
    pub fn build(&self, fluid: crate::Fluid) -> Result<crate::System> {
        use crate::md::forces::{BondKind, PairPotential};
        use crate::rng::{block, open01, Stream};
        let fp = fluid.params().clone();
        let box_l: [f64; 3] = std::array::from_fn(|a| fp.shape[a] as f64 * fp.agrid);
        let mut s = match self.solvent.as_str() {
            "lb" => crate::System::new(
                fluid,
                crate::CouplingParams {
                    friction: self.friction,
                    dt: self.dt,
                    kt: None,
                    seed: self.seed,
                    noise: fp.noise,
                },
            ),
            "langevin" => crate::System::langevin(box_l, self.dt, self.friction, fp.kt, self.seed),
            other => Err(Error::param(
                "solvent",
                other,
                "one of \"lb\", \"langevin\"",
            )),
        }
        .map_err(|e| e.in_section("particles"))?;
        if matches!(self.kind.as_str(), "tracers" | "polymer") {
            check_count("particles.n", self.n)?;
        }
        let uniform =
            |i: u64, j: u32| open01(block(self.seed, Stream::Particle, u64::MAX >> 30, i, j)[0]);
        let add = |s: &mut crate::System, r: [f64; 3], v: [f64; 3]| {
            s.add_particle(0, self.mass, r, v)
                .map_err(|e| e.in_section("particles"))
        };
        match self.kind.as_str() {
            "tracers" => {
                for i in 0..self.n as u64 {
                    add(
                        &mut s,
                        std::array::from_fn(|a| uniform(i, a as u32) * box_l[a]),
                        [0.0; 3],
                    )?;
                }
            }
            "single" => {
                let r = self.position.unwrap_or(box_l.map(|l| 0.5 * l));
                add(&mut s, r, self.velocity)?;
            }
            "polymer" => {
                // Self-avoiding random walk with fixed bond length, centred in the box.
                let b = self.bond_length;
                let mut r = box_l.map(|l| 0.5 * l);
                let mut placed: Vec<[f64; 3]> = Vec::new();
                for i in 0..self.n as u64 {
                    if i > 0 {
                        let mut tries = 0u32;
                        loop {
                            let (u, w) =
                                (2.0 * uniform(i, 2 * tries) - 1.0, uniform(i, 2 * tries + 1));
                            let phi = std::f64::consts::TAU * w;
                            let st = (1.0 - u * u).sqrt();
                            let c = [
                                r[0] + b * st * phi.cos(),
                                r[1] + b * st * phi.sin(),
                                r[2] + b * u,
                            ];
                            let clear = placed.iter().all(|p| {
                                (0..3).map(|k| (p[k] - c[k]).powi(2)).sum::<f64>()
                                    > (0.9 * self.sigma).powi(2)
                            });
                            tries += 1;
                            if clear || tries > 60 {
                                r = c;
                                break;
                            }
                        }
                    }
                    placed.push(r);
                    add(&mut s, r, [0.0; 3])?;
                }
                let kind = match self.bond.as_deref().unwrap_or("fene") {
                    "fene" => BondKind::Fene {
                        k: self.bond_k.unwrap_or(30.0),
                        r0: self.bond_r0.unwrap_or(1.5),
                    },
                    "harmonic" => BondKind::Harmonic {
                        k: self.bond_k.unwrap_or(100.0),
                        r0: self.bond_r0.unwrap_or(b),
                    },
                    other => {
                        return Err(Error::param(
                            "particles.bond",
                            other,
                            "one of \"fene\", \"harmonic\"",
                        ))
                    }
                };
                for i in 1..self.n {
                    s.add_bond(i - 1, i, kind)
                        .map_err(|e| e.in_section("particles"))?;
                }
            }
            "xyz" => {
                let path = self.file.as_deref().ok_or_else(|| {
                    Error::param("particles.file", "missing", "kind = \"xyz\" needs a file")
                })?;
                let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
                    path: path.to_string(),
                    source,
                })?;
                let mut lines = text.lines();
                let n: usize = lines
                    .next()
                    .and_then(|l| l.trim().parse().ok())
                    .ok_or_else(|| {
                        Error::Config(format!("{path}: first line must be the particle count"))
                    })?;
                if n == 0 {
                    return Err(Error::Config(format!(
                        "{path}: holds 0 particles; a run with particles needs at least 1"
                    )));
                }
                check_count(&format!("particle count in {path}"), n)?;
                lines.next();
                for (k, line) in lines.take(n).enumerate() {
                    let f: Vec<&str> = line.split_whitespace().collect();
                    let xyz: Vec<f64> = f
                        .iter()
                        .skip(1)
                        .take(3)
                        .filter_map(|v| v.parse().ok())
                        .collect();
                    if xyz.len() != 3 {
                        return Err(Error::Config(format!(
                            "{path}: line {} must be \"TYPE x y z\"",
                            k + 3
                        )));
                    }
                    add(&mut s, [xyz[0], xyz[1], xyz[2]], [0.0; 3])?;
                }
                if s.len() != n {
                    return Err(Error::Config(format!(
                        "{path}: expected {n} particles, found {}",
                        s.len()
                    )));
                }
            }
            other => {
                return Err(Error::param(
                    "particles.kind",
                    other,
                    "one of \"tracers\", \"polymer\", \"single\", \"xyz\"",
                ))
            }
        }
        if self.wca.unwrap_or(self.kind == "polymer") {
            s.set_pair(PairPotential::wca(self.epsilon, self.sigma))
                .map_err(|e| e.in_section("particles"))?;
        }
        for e in s.external.iter_mut() {
            *e = self.force;
        }
        Ok(s)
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
