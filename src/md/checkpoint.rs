//! Checkpoints of a native MD system: the fluid's state plus the particles' and the coupling's
//! (`io::state` serialises them). The force field, bonds and external forces are configuration:
//! a run is rebuilt the same way (same particles, types and masses), then the state loaded, and
//! continues bitwise.

use std::path::Path;

use super::{Solvent, System};
use crate::error::{Error, Result};
use crate::fluid::Fluid;
use crate::io::state::{self, ParticleRecord};

/// The coupling of a lattice solvent, or the error for a Langevin one.
fn lattice_only(what: &str) -> Error {
    Error::param(
        what,
        "a System with the Langevin solvent",
        "checkpoints hold a lattice-Boltzmann fluid; a Langevin system's state is its particle \
         arrays (positions, velocities), which the caller can save itself",
    )
}

impl System {
    /// Write the state of the system (fluid, coupling counters, particles) to `path`,
    /// atomically: a kill or an error during the save leaves a previous file as it was.
    pub fn save(&self, path: &Path) -> Result<()> {
        match (&self.solvent, self.fluid()) {
            (Solvent::Langevin { .. }, _) => Err(lattice_only("System.save")),
            (_, Some(fluid)) => self.save_with(fluid, path),
            (_, None) => Err(Error::param(
                "save",
                "a System made by System::coupled",
                "takes its fluid as an argument: call save_in(fluid, path)",
            )),
        }
    }

    /// [`System::save`] of a system of [`System::coupled`], with its fluid.
    pub fn save_in(&self, fluid: &Fluid, path: &Path) -> Result<()> {
        if let Solvent::Langevin { .. } = self.solvent {
            return Err(lattice_only("System.save"));
        }
        self.check_passed("save", fluid)?;
        self.save_with(fluid, path)
    }

    fn save_with(&self, fluid: &Fluid, path: &Path) -> Result<()> {
        let Solvent::Lattice { coupling } = &self.solvent else {
            return Err(lattice_only("System.save"));
        };
        let (md_step, substep) = coupling.counters();
        let rec = ParticleRecord {
            k: coupling.steps_per_lb(),
            md_step,
            substep,
            steps: self.steps,
            wall_momentum: self.wall_momentum,
            ids: self.ids.clone(),
            types: self.types.iter().map(|&t| t as u64).collect(),
            mass: self.mass.clone(),
            positions: self.positions.clone(),
            unwrapped: self.unwrapped.clone(),
            velocities: self.velocities.clone(),
            forces: self.forces.clone(),
            solvent_forces: self.solvent_forces.clone(),
        };
        state::save_particles(path, fluid, &rec)
    }

    /// Restore a state of [`System::save`] into this system, which must have been built the
    /// same way: the fluid with the same parameters, walls and mask, the same τ/Δt, and the
    /// same particles (ids, types and masses). Refused, with nothing changed, otherwise, or if
    /// the file is damaged.
    pub fn load(&mut self, path: &Path) -> Result<()> {
        if let Solvent::Langevin { .. } = self.solvent {
            return Err(lattice_only("System.load"));
        }
        self.with_own("load", |s, f| match f {
            Some(f) => s.load_with(f, path),
            None => Err(lattice_only("System.load")),
        })
    }

    /// [`System::load`] of a system of [`System::coupled`], into its fluid.
    pub fn load_in(&mut self, fluid: &mut Fluid, path: &Path) -> Result<()> {
        if let Solvent::Langevin { .. } = self.solvent {
            return Err(lattice_only("System.load"));
        }
        self.check_passed("load", fluid)?;
        self.load_with(fluid, path)
    }

    fn load_with(&mut self, fluid: &mut Fluid, path: &Path) -> Result<()> {
        let (ids, types, mass) = (&self.ids, &self.types, &self.mass);
        let Solvent::Lattice { coupling } = &mut self.solvent else {
            return Err(lattice_only("System.load"));
        };
        let k = coupling.steps_per_lb();
        let fits = |r: &ParticleRecord| {
            if r.k != k {
                return Err(format!("tau/dt = {}, this run has {k}", r.k));
            }
            if r.ids.len() != ids.len() {
                return Err(format!(
                    "{} particles, this system has {}",
                    r.ids.len(),
                    ids.len()
                ));
            }
            for i in 0..ids.len() {
                let (t, m) = (types[i] as u64, mass[i]);
                if (r.ids[i], r.types[i], r.mass[i].to_bits()) != (ids[i], t, m.to_bits()) {
                    return Err(format!(
                        "particle {i} with id {}, type {}, mass {}; this system's has id {}, \
                         type {t}, mass {m}",
                        r.ids[i], r.types[i], r.mass[i], ids[i]
                    ));
                }
            }
            Ok(())
        };
        let r = state::load_particles(path, fluid, fits)?;
        coupling.set_counters(r.md_step, r.substep);
        self.steps = r.steps;
        self.wall_momentum = r.wall_momentum;
        // Into the existing arrays (same lengths, checked): numpy views of them stay valid.
        self.positions.copy_from_slice(&r.positions);
        self.unwrapped.copy_from_slice(&r.unwrapped);
        self.velocities.copy_from_slice(&r.velocities);
        self.forces.copy_from_slice(&r.forces);
        self.solvent_forces.copy_from_slice(&r.solvent_forces);
        Ok(())
    }
}
