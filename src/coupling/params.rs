//! The keys of [`CouplingParams`] and of a whole solvent ([`SolventParams`]: fluid, coupling
//! and threads, the C ABI's parameter builder) in the one schema (`crate::schema`).

use super::CouplingParams;
use crate::error::Result;
use crate::fluid::FluidParams;
use crate::rng::NoiseKind;
use crate::schema::{self, Choice, Field, Schema, Threads};

impl CouplingParams {
    /// The keys of a coupling (`Default` gives the values).
    pub const FIELDS: &'static [Field<CouplingParams>] = &[
        Field {
            name: "friction",
            alias: None,
            help: "bare friction Gamma (mass/time), a number > 0",
            set: |p, k, v| {
                p.friction = schema::number(k, v)?;
                Ok(())
            },
            get: |p| schema::text(p.friction),
        },
        Field {
            name: "dt",
            alias: None,
            help: "MD time step, a number > 0 with tau/dt a whole number",
            set: |p, k, v| {
                p.dt = schema::number(k, v)?;
                Ok(())
            },
            get: |p| schema::text(p.dt),
        },
        Field {
            name: "kT",
            alias: None,
            help: "k_B T of the particle noise, a number >= 0, or none (the fluid's)",
            set: |p, k, v| {
                p.kt = schema::optional_number(k, v)?;
                Ok(())
            },
            get: |p| schema::text_optional(p.kt),
        },
        Field {
            name: "seed",
            alias: None,
            help: "RNG key of the particle noise, a whole number in 0 ..= 2^64 - 1",
            set: |p, k, v| {
                p.seed = schema::whole(k, v, "at most 18446744073709551615 = 2^64 - 1")?;
                Ok(())
            },
            get: |p| p.seed.to_string(),
        },
        Field {
            name: "noise",
            alias: None,
            help: "particle noise distribution, gaussian or uniform",
            set: |p, k, v| {
                p.noise = NoiseKind::parse_named(k, v)?;
                Ok(())
            },
            get: |p| p.noise.name().into(),
        },
    ];
}

schema::table_schema!(CouplingParams);

/// The coupling keys a solvent takes on their own; its kT, seed and noise are the fluid's.
const SOLVENT_COUPLING_KEYS: [&str; 2] = ["friction", "dt"];

/// Everything that makes a solvent (a fluid with its host coupling): the keys of
/// [`FluidParams`], `friction` and `dt` of [`CouplingParams`] (the particle noise takes the
/// fluid's kT, seed and noise), and `threads`.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SolventParams {
    pub fluid: FluidParams,
    coupling: CouplingParams,
    pub threads: usize,
}

impl SolventParams {
    /// The coupling parameters: `friction` and `dt` as set, kT, seed and noise the fluid's.
    pub fn coupling(&self) -> CouplingParams {
        CouplingParams {
            kt: None,
            seed: self.fluid.seed,
            noise: self.fluid.noise,
            ..self.coupling.clone()
        }
    }
}

impl Schema for SolventParams {
    fn try_set(&mut self, key: &str, value: &str) -> Option<Result<()>> {
        if let Some(r) = self.fluid.try_set(key, value) {
            return Some(r);
        }
        if SOLVENT_COUPLING_KEYS.contains(&key) {
            return self.coupling.try_set(key, value);
        }
        let mut t = Threads(self.threads);
        let r = t.try_set(key, value)?;
        self.threads = t.0;
        Some(r)
    }
    fn try_get(&self, key: &str) -> Option<String> {
        self.fluid
            .try_get(key)
            .or_else(|| {
                SOLVENT_COUPLING_KEYS
                    .contains(&key)
                    .then(|| self.coupling.try_get(key))
                    .flatten()
            })
            .or_else(|| Threads(self.threads).try_get(key))
    }
    fn keys() -> Vec<&'static str> {
        let mut k = FluidParams::keys();
        k.extend(SOLVENT_COUPLING_KEYS);
        k.extend(Threads::keys());
        k
    }
}
