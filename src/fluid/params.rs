//! Fluid parameters in the user's (MD) units, their validation, and the derived lattice-unit
//! constants the kernel uses.

use crate::error::{Error, Result};
use crate::lattice::d3q19::{mode_kind, ModeKind, B, CS2, Q};
use crate::rng::NoiseKind;
use crate::schema::{self, Choice, Field};
use crate::units::{self, LatticeUnits};

/// Relaxation of the kinetic ("ghost") modes 10–18.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GhostModes {
    /// γ = 0: ghosts relax fully every step (the seed's choice; the default).
    Zero,
    /// Two-relaxation-time "magic" choice: even ghosts with γ_s, odd ghosts from Λ = 3/16, which
    /// puts halfway bounce-back walls exactly halfway (Poiseuille exact) at the price of worse
    /// shear-wave dispersion (docs/physics.md §3).
    Trt,
}

impl Choice for GhostModes {
    const NAMES: &'static [(&'static str, Self)] =
        &[("zero", GhostModes::Zero), ("trt", GhostModes::Trt)];
}

impl GhostModes {
    /// Parse the user-facing name (`zero` or `trt`); errors name `key`.
    pub fn parse(name: &str, key: &str) -> Result<Self> {
        Self::parse_named(key, name)
    }

    /// The user-facing name.
    pub fn name(self) -> &'static str {
        self.named()
    }
}

/// How the fluid stores its populations (the arithmetic is f64 in both).
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Precision {
    /// f64 populations (the default).
    #[default]
    F64,
    /// f32 deviations from the rest equilibrium, δ_i = n_i − w_i ρ₀: half the memory and
    /// memory traffic (README, "Precision", for the accuracy).
    F32,
}

impl Choice for Precision {
    const NAMES: &'static [(&'static str, Self)] =
        &[("f64", Precision::F64), ("f32", Precision::F32)];
}

impl Precision {
    /// Parse the user-facing name (`f64` or `f32`); errors name `key`.
    pub fn parse(name: &str, key: &str) -> Result<Self> {
        Self::parse_named(key, name)
    }

    /// The user-facing name.
    pub fn name(self) -> &'static str {
        self.named()
    }

    /// Bytes of one stored population.
    pub fn bytes(self) -> usize {
        match self {
            Precision::F64 => 8,
            Precision::F32 => 4,
        }
    }
}

/// The TRT magic parameter Λ = 3/16.
pub const TRT_MAGIC: f64 = 3.0 / 16.0;

/// Mach number above which flows are refused (the LB equilibrium is second order in u/c_s).
pub const MACH_REFUSE: f64 = 0.5;
/// Mach number above which a warning is given (compressibility error ~ Ma² ≳ 1 %).
pub const MACH_WARN: f64 = 0.1;

/// Boltzmann number √(k_BT/(ρ a³ c_s²)) above which a thermal fluid is refused: its node
/// densities go negative within a few steps (measurements in [`FluidParams::to_lattice`]).
pub const BOLTZMANN_REFUSE: f64 = 0.25;
/// Boltzmann number above which a warning is given (density fluctuations > 10 %).
pub const BOLTZMANN_WARN: f64 = 0.1;

/// Everything that defines a fluid, in MD units. Construct with struct update syntax from
/// [`FluidParams::default`] (or set keys as text with
/// [`Schema::set`](crate::schema::Schema::set): the keys of [`FluidParams::FIELDS`], the one
/// schema of TOML, Python and the C ABI) and pass to
/// `Fluid::new`, which validates it.
#[derive(Clone, Debug, PartialEq)]
pub struct FluidParams {
    /// Number of nodes (nx, ny, nz); each at least 1.
    pub shape: [usize; 3],
    /// Lattice spacing a (length), > 0.
    pub agrid: f64,
    /// LB time step τ (time), > 0.
    pub tau: f64,
    /// Mass density ρ (mass / length³), > 0.
    pub density: f64,
    /// Dynamic shear viscosity η (mass / (length · time)), > 0.
    pub viscosity: f64,
    /// Dynamic bulk viscosity η_b; `None` means equal to `viscosity`.
    pub bulk_viscosity: Option<f64>,
    /// Thermal energy k_B T (energy), ≥ 0; 0 switches the fluctuations off.
    pub kt: f64,
    /// Key of the counter-based RNG; different seeds give independent runs.
    pub seed: u64,
    /// Uniform external force density (force / length³).
    pub force_density: [f64; 3],
    /// Relaxation of the ghost modes.
    pub ghost_modes: GhostModes,
    /// Distribution of the thermal noise.
    pub noise: NoiseKind,
    /// Storage precision of the populations.
    pub precision: Precision,
}

impl Default for FluidParams {
    /// A 16³ lattice in lattice units, ρ = 1, η = 1/6 (γ_s = 0), athermal.
    fn default() -> Self {
        FluidParams {
            shape: [16, 16, 16],
            agrid: 1.0,
            tau: 1.0,
            density: 1.0,
            viscosity: 1.0 / 6.0,
            bulk_viscosity: None,
            kt: 0.0,
            seed: 0,
            force_density: [0.0; 3],
            ghost_modes: GhostModes::Zero,
            noise: NoiseKind::Gaussian,
            precision: Precision::F64,
        }
    }
}

/// Whole numbers: the seed's range, for messages.
const SEED_RANGE: &str = "at most 18446744073709551615 = 2^64 - 1";

impl FluidParams {
    /// The keys of a fluid, their text forms and what they mean (`Default` gives the values).
    pub const FIELDS: &'static [Field<FluidParams>] = &[
        Field {
            name: "shape",
            alias: None,
            help: "nodes along x, y, z: 3 whole numbers >= 1",
            set: |p, k, v| {
                p.shape = schema::whole3(k, v)?;
                Ok(())
            },
            get: |p| schema::text3(&p.shape),
        },
        Field {
            name: "agrid",
            alias: None,
            help: "lattice spacing a (length), a number > 0",
            set: |p, k, v| {
                p.agrid = schema::number(k, v)?;
                Ok(())
            },
            get: |p| schema::text(p.agrid),
        },
        Field {
            name: "tau",
            alias: None,
            help: "LB time step (time), a number > 0",
            set: |p, k, v| {
                p.tau = schema::number(k, v)?;
                Ok(())
            },
            get: |p| schema::text(p.tau),
        },
        Field {
            name: "density",
            alias: None,
            help: "mass density (mass/length^3), a number > 0",
            set: |p, k, v| {
                p.density = schema::number(k, v)?;
                Ok(())
            },
            get: |p| schema::text(p.density),
        },
        Field {
            name: "viscosity",
            alias: None,
            help: "dynamic shear viscosity (mass/(length time)), a number > 0",
            set: |p, k, v| {
                p.viscosity = schema::number(k, v)?;
                Ok(())
            },
            get: |p| schema::text(p.viscosity),
        },
        Field {
            name: "bulk_viscosity",
            alias: None,
            help: "dynamic bulk viscosity, a number > 0, or none (= viscosity)",
            set: |p, k, v| {
                p.bulk_viscosity = schema::optional_number(k, v)?;
                Ok(())
            },
            get: |p| schema::text_optional(p.bulk_viscosity),
        },
        Field {
            name: "kT",
            alias: None,
            help: "thermal energy k_B T, a number >= 0 (0: athermal)",
            set: |p, k, v| {
                p.kt = schema::number(k, v)?;
                Ok(())
            },
            get: |p| schema::text(p.kt),
        },
        Field {
            name: "seed",
            alias: None,
            help: "RNG key, a whole number in 0 ..= 2^64 - 1",
            set: |p, k, v| {
                p.seed = schema::whole(k, v, SEED_RANGE)?;
                Ok(())
            },
            get: |p| p.seed.to_string(),
        },
        Field {
            name: "force_density",
            alias: None,
            help: "uniform external force density (force/length^3), 3 numbers",
            set: |p, k, v| {
                p.force_density = schema::vector3(k, v)?;
                Ok(())
            },
            get: |p| schema::text3(&p.force_density),
        },
        Field {
            name: "ghost_modes",
            alias: Some("ghost"),
            help: "ghost-mode relaxation, zero or trt",
            set: |p, k, v| {
                p.ghost_modes = GhostModes::parse_named(k, v)?;
                Ok(())
            },
            get: |p| p.ghost_modes.name().into(),
        },
        Field {
            name: "noise",
            alias: None,
            help: "noise distribution, gaussian or uniform",
            set: |p, k, v| {
                p.noise = NoiseKind::parse_named(k, v)?;
                Ok(())
            },
            get: |p| p.noise.name().into(),
        },
        Field {
            name: "precision",
            alias: None,
            help: "population storage, f64 or f32 (arithmetic stays f64)",
            set: |p, k, v| {
                p.precision = Precision::parse_named(k, v)?;
                Ok(())
            },
            get: |p| p.precision.name().into(),
        },
    ];
}

schema::table_schema!(FluidParams);

/// Constants of the collision in lattice units, derived once from [`FluidParams`].
#[derive(Clone, Debug)]
pub struct LatticeParams {
    pub units: LatticeUnits,
    /// Mean density per node ρ_L = ρ a³.
    pub rho: f64,
    /// Kinematic shear and bulk viscosity in lattice units.
    pub nu: f64,
    pub nu_bulk: f64,
    /// k_B T in lattice units.
    pub kt: f64,
    /// Relaxation parameter γ_k of every mode (0 for the conserved ones, never used).
    pub gamma: [f64; Q],
    /// Noise amplitude per √ρ: √(μ b_k (1 − γ_k²)) with μ = k_B T / c_s² (DSL07; docs/physics.md §5).
    pub noise_amp: [f64; Q],
    /// Uniform body force, lattice momentum per node per step.
    pub force: [f64; 3],
}

fn positive(name: &str, v: f64) -> Result<f64> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(Error::param(name, v, "must be a finite number > 0"))
    }
}

impl FluidParams {
    /// Validate and derive the lattice-unit constants. Returns warnings (not errors) for
    /// parameters that work but give reduced accuracy.
    pub fn to_lattice(&self) -> Result<(LatticeParams, Vec<String>)> {
        let mut warnings = Vec::new();
        let agrid = positive("agrid", self.agrid)?;
        let tau = positive("tau", self.tau)?;
        let density = positive("density", self.density)?;
        let eta = positive("viscosity", self.viscosity)?;
        let eta_b = match self.bulk_viscosity {
            None => eta,
            Some(v) => positive("bulk_viscosity", v)?,
        };
        if !(self.kt.is_finite() && self.kt >= 0.0) {
            return Err(Error::param("kT", self.kt, "must be a finite number >= 0"));
        }
        for (a, &f) in self.force_density.iter().enumerate() {
            if !f.is_finite() {
                return Err(Error::param(
                    format!("force_density[{}]", ["x", "y", "z"][a]),
                    f,
                    "must be finite",
                ));
            }
        }
        let units = LatticeUnits { agrid, tau };
        let rho = units.density_to_lattice(density);
        let nu = units.kinematic_viscosity_to_lattice(eta / density);
        let nu_bulk = units.kinematic_viscosity_to_lattice(eta_b / density);
        let kt = units.energy_to_lattice(self.kt);

        let gs = units::gamma_shear(nu);
        let gb = units::gamma_bulk(nu_bulk);
        let (g_odd, g_even) = match self.ghost_modes {
            GhostModes::Zero => (0.0, 0.0),
            GhostModes::Trt => (units::gamma_odd_trt(nu, TRT_MAGIC), gs),
        };
        let named = [
            ("viscosity", eta, gs, nu),
            ("bulk_viscosity", eta_b, gb, nu_bulk),
        ];
        for (key, value, g, v) in named {
            // Mathematically inside (−1, 1) for every ν > 0; floating point reaches ±1 only for
            // absurd lattice viscosities. The lattice viscosity comes from four parameters, and
            // any of them can be the bad one: name the combination and each value.
            if !(g > -1.0 && g < 1.0) {
                return Err(Error::param(
                    format!("{key}*tau/(density*agrid^2)"),
                    format!("{v:e}"),
                    format!(
                        "this lattice kinematic viscosity gives the relaxation parameter {g}, \
                         which must lie in (-1, 1); check {key} = {value:e}, tau = {tau:e}, \
                         density = {density:e}, agrid = {agrid:e}"
                    ),
                ));
            }
        }
        if !(g_odd > -1.0 && g_odd < 1.0) {
            return Err(Error::param(
                "ghost_modes",
                format!("trt (gamma_odd = {g_odd})"),
                "the relaxation parameter must lie in (-1, 1)",
            ));
        }
        if !(0.01..=10.0).contains(&nu) {
            warnings.push(format!(
                "lattice kinematic viscosity {nu:.4} (viscosity*tau/(density*agrid^2)) is outside \
                 [0.01, 10]: gamma_s = {gs:.4} is close to -1 or 1 and the fluid is badly resolved"
            ));
        }
        // Relative density fluctuation per node √(kT/(ρ c_s²)) = Bo (D09 eq. 21). Thermal runs
        // end when a rare node reaches density ≤ 0; measured on 16³ (ν = 0.12 and 1/6, 6 seeds):
        // Bo 0.16 runs 3000 steps, 0.18 mostly, 0.2 diverges after 90–1600 steps, 0.25 after
        // 3–21 (8³: 6–92), 0.3 after 1–3. Refused where even small boxes last only a few steps.
        let bo = (kt / (rho * CS2)).sqrt();
        if bo > BOLTZMANN_REFUSE {
            return Err(Error::param(
                "kT",
                self.kt,
                format!(
                    "thermal density fluctuations per node would be {:.0} % (Boltzmann number \
                     sqrt(kT tau^2 / (density agrid^5 c_s^2)) = {bo:.3} > {BOLTZMANN_REFUSE}): \
                     node densities go negative within a few steps",
                    100.0 * bo
                ),
            ));
        } else if bo > BOLTZMANN_WARN {
            warnings.push(format!(
                "Boltzmann number {bo:.3} > {BOLTZMANN_WARN}: node densities fluctuate by more \
                 than 10 %; above 0.15 a rare node can reach density <= 0 and stop the run \
                 (16^3 nodes: at 0.18 after ~10^4 steps, at 0.2 after a few hundred)"
            ));
        }

        let mut gamma = [0.0; Q];
        let mut noise_amp = [0.0; Q];
        let mu = kt / CS2;
        for k in 4..Q {
            gamma[k] = match mode_kind(k) {
                ModeKind::Bulk => gb,
                ModeKind::Shear => gs,
                ModeKind::OddGhost => g_odd,
                ModeKind::EvenGhost => g_even,
                ModeKind::Conserved => unreachable!(),
            };
            noise_amp[k] = (mu * B[k] * (1.0 - gamma[k] * gamma[k])).sqrt();
        }
        let force = self
            .force_density
            .map(|f| units.force_density_to_lattice(f));
        Ok((
            LatticeParams {
                units,
                rho,
                nu,
                nu_bulk,
                kt,
                gamma,
                noise_amp,
                force,
            },
            warnings,
        ))
    }
}
