//! A particle system built from the `[particles]` section of a run configuration
//! (`fluctlb run`): the configuration types live in `io::config`, which knows no MD.

use crate::error::{Error, Result};
use crate::io::config::ParticlesSection;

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
