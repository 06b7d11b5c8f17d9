//! Coupling driven by a host MD code (LAMMPS, OpenMM) that asks for forces by step number.
//!
//! Hosts evaluate forces more often than once per step (LAMMPS `setup` at every `run`, OpenMM
//! reporters and `getState(getEnergy=True)`). [`HostCoupling::forces`] keys every call by the
//! host's step number: the first call at a step computes the forces and spreads −FΔt onto the
//! fluid; every further call at the same step returns the same forces with no side effect;
//! a call at the next step first closes the previous MD step ([`Coupling::end_step`], which
//! advances the fluid every k = τ/Δt MD steps) unless the host closed it already with
//! [`HostCoupling::end_step`]. The fluid thus takes momentum and steps exactly
//! once per MD step, and the particle noise, keyed by (seed, MD step, particle id), is the same
//! however often the host asks.

use std::collections::HashMap;

use super::{Coupling, CouplingParams, Particles};
use crate::comm;
use crate::error::{Error, Result};
use crate::fluid::Fluid;

/// Tag of the exchange of the last forces over the ranks of a split fluid (and tag + 1).
const LAST_FORCES_TAG: u32 = 330;

/// The step bookkeeping of a host coupling.
pub(crate) struct HostState {
    pub k: u64,
    pub md_step: u64,
    pub substep: u64,
    pub last_step: Option<u64>,
    pub closed: bool,
    pub ids: Vec<u64>,
    pub forces: Vec<[f64; 3]>,
}

/// How the host integrates its particles: it decides how much of the last coupling kick FΔt
/// the velocities a host reports still lack, while the fluid already holds its −FΔt
/// (docs/physics.md §4, §7). The host says it once; the engine does the bookkeeping.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub enum Integrator {
    /// Velocity Verlet (LAMMPS, the native MD), observed after a full step: half the kick of
    /// the last forces is owed (the first half kick of the next step).
    #[default]
    VelocityVerlet,
    /// Leapfrog (OpenMM's `VerletIntegrator`): the velocities of host step n are v(n−½), and
    /// the whole kick of the forces of step n is owed once they were computed, none before.
    Leapfrog,
}

impl Integrator {
    /// Part of the last kick FΔt not yet in the velocities of host step `step` (`None`: not
    /// known), the last forces having been computed at host step `last`.
    pub fn owed_kick(self, step: Option<u64>, last: Option<u64>) -> f64 {
        match self {
            Integrator::VelocityVerlet => 0.5,
            Integrator::Leapfrog if step.is_some() && step == last => 1.0,
            Integrator::Leapfrog => 0.0,
        }
    }
}

/// The conserved total momentum (MD units): the fluid's Σ(j + f/2) plus half the momentum
/// queued for its next step (docs/physics.md §4), then each of `particles` (m v, or m v plus
/// its owed kick), then each of `owed` (the owed part of a coupling kick, owed·Δt·F), summed
/// in that order. The one implementation of the bookkeeping, for every host and the native MD.
pub fn conserved_momentum(
    fluid: Option<&Fluid>,
    particles: impl IntoIterator<Item = [f64; 3]>,
    owed: impl IntoIterator<Item = [f64; 3]>,
) -> [f64; 3] {
    let mut p = [0.0; 3];
    if let Some(fl) = fluid {
        let (pf, pending) = (fl.total_momentum(), fl.pending_momentum());
        p = std::array::from_fn(|a| pf[a] + 0.5 * pending[a]);
    }
    for q in particles.into_iter().chain(owed) {
        for a in 0..3 {
            p[a] += q[a];
        }
    }
    p
}

/// A [`Coupling`] with the step bookkeeping of a host MD code.
#[derive(Clone, Debug)]
pub struct HostCoupling {
    coupling: Coupling,
    /// The host's integrator (how much of the last kick its velocities lack).
    integrator: Integrator,
    /// Host step of the last force computation.
    last_step: Option<u64>,
    /// Whether that MD step was closed already ([`HostCoupling::end_step`]).
    closed: bool,
    /// The host step of the next forces after a renumbering ([`HostCoupling::continue_at`]).
    renumbered: Option<u64>,
    /// Particle ids and forces of that computation (MD units).
    ids: Vec<u64>,
    forces: Vec<[f64; 3]>,
}

impl HostCoupling {
    /// Validate `params` against `fluid` (see [`Coupling::new`]).
    pub fn new(fluid: &Fluid, params: CouplingParams) -> Result<Self> {
        Ok(HostCoupling {
            coupling: Coupling::new(fluid, params)?,
            integrator: Integrator::default(),
            last_step: None,
            closed: false,
            renumbered: None,
            ids: Vec::new(),
            forces: Vec::new(),
        })
    }

    pub fn coupling(&self) -> &Coupling {
        &self.coupling
    }

    /// The host's integrator, for [`HostCoupling::total_momentum`].
    pub fn integrator(&self) -> Integrator {
        self.integrator
    }

    /// Say which integrator the host runs (velocity Verlet unless told). Once forces were
    /// computed it can no longer change: the owed kick of those forces depends on it.
    pub fn set_integrator(&mut self, kind: Integrator) -> Result<()> {
        if self.last_step.is_some() && kind != self.integrator {
            return Err(Error::param(
                "integrator",
                format!("{kind:?}"),
                format!(
                    "must stay {:?} once forces were computed (set it once, before the first \
                     step)",
                    self.integrator
                ),
            ));
        }
        self.integrator = kind;
        Ok(())
    }

    /// The host step that [`HostCoupling::next_forces`] computes: the one after the last
    /// force computation, 0 before the first.
    pub fn next_step(&self) -> Result<u64> {
        if let Some(r) = self.renumbered {
            return Ok(r);
        }
        match self.last_step {
            None => Ok(0),
            Some(l) => l.checked_add(1).ok_or_else(|| {
                Error::param("step", l, "the step counter is exhausted (2^64 steps)")
            }),
        }
    }

    /// Coupling forces of the next MD step, counted by the engine (hosts whose every force
    /// call is a new step, LAMMPS's `post_force`): [`HostCoupling::forces`] at
    /// [`HostCoupling::next_step`].
    pub fn next_forces(
        &mut self,
        fluid: &mut Fluid,
        p: Particles,
        out: &mut [[f64; 3]],
    ) -> Result<()> {
        let step = self.next_step()?;
        self.forces(fluid, step, p, out)
    }

    /// Host step of the last force computation (`None` before the first).
    pub fn last_step(&self) -> Option<u64> {
        self.last_step
    }

    /// MD steps closed so far (each moved the fluid's clock by Δt).
    pub fn md_steps(&self) -> u64 {
        self.coupling.md_step()
    }

    /// Coupling forces at host step `step` into `out` (MD units); `p.ids` is required (it keys
    /// the noise and the reuse of forces). `step` must be the step of the last call (forces
    /// returned again, no side effect, matched by id; an id not seen then gets zero) or the one
    /// after it (a new MD step).
    pub fn forces(
        &mut self,
        fluid: &mut Fluid,
        step: u64,
        p: Particles,
        out: &mut [[f64; 3]],
    ) -> Result<()> {
        let Some(ids) = p.ids else {
            return Err(Error::param(
                "ids",
                "None",
                "a host coupling needs particle ids",
            ));
        };
        let next = self.next_step()?;
        match self.last_step {
            Some(last) if last == step && self.renumbered.is_none() => {
                return self.last_forces_in(fluid, ids, out)
            }
            Some(_) if step == next && !self.closed => {
                self.coupling.end_step(fluid)?;
            }
            Some(_) if step == next => {}
            Some(last) => {
                let repeat = match self.renumbered {
                    None => format!("{last} (the last step, forces repeated) or "),
                    Some(_) => String::new(),
                };
                return Err(Error::param(
                    "step",
                    step,
                    format!(
                        "must be {repeat}{next} (the next MD step); the fluid cannot go back \
                         or skip steps"
                    ),
                ));
            }
            None => {}
        }
        self.coupling.forces(fluid, p, out)?;
        self.renumbered = None;
        self.last_step = Some(step);
        self.closed = false;
        self.ids.clear();
        self.ids.extend_from_slice(ids);
        self.forces.clear();
        self.forces.extend_from_slice(out);
        Ok(())
    }

    /// Renumber the host's steps: the next forces are at host step `step` (a host whose step
    /// count was reset, the same fluid going on); that call closes the last MD step as the
    /// next step would. Nothing before the first forces (the first call may be at any step).
    pub fn continue_at(&mut self, step: u64) {
        if self.last_step.is_some() {
            self.renumbered = Some(step);
        }
    }

    /// Close the MD step of the last force computation now (a host with an end-of-step hook,
    /// LAMMPS, calls it, so the fluid is up to date when it is observed); without it the next
    /// step's [`HostCoupling::forces`] closes it. Returns whether the fluid took an LB step;
    /// a second call, or one before any forces, does nothing.
    pub fn end_step(&mut self, fluid: &mut Fluid) -> Result<bool> {
        if self.last_step.is_none() || self.closed {
            return Ok(false);
        }
        self.closed = true;
        self.coupling.end_step(fluid)
    }

    fn repeat(&self, ids: &[u64], out: &mut [[f64; 3]]) -> Result<()> {
        if out.len() != ids.len() {
            return Err(Error::param(
                "forces",
                format!("length {}", out.len()),
                format!("must equal the number of ids {}", ids.len()),
            ));
        }
        if ids == self.ids.as_slice() {
            out.copy_from_slice(&self.forces);
            return Ok(());
        }
        // The host reordered its particles (LAMMPS sorting, migration): match by id.
        let by_id: HashMap<u64, [f64; 3]> = self
            .ids
            .iter()
            .copied()
            .zip(self.forces.iter().copied())
            .collect();
        for (o, id) in out.iter_mut().zip(ids) {
            *o = by_id.get(id).copied().unwrap_or([0.0; 3]);
        }
        Ok(())
    }

    /// Coupling force of the last computation on each particle of `ids` (zero for ids not
    /// coupled then, or before the first computation).
    pub fn last_forces(&self, ids: &[u64], out: &mut [[f64; 3]]) -> Result<()> {
        self.repeat(ids, out)
    }

    /// [`HostCoupling::last_forces`] on `fluid`: on a split fluid every rank's last forces,
    /// so that a particle finds its force whichever rank computed it (a host moves particles
    /// between ranks between two calls, LAMMPS between runs). Collective there.
    pub fn last_forces_in(&self, fluid: &Fluid, ids: &[u64], out: &mut [[f64; 3]]) -> Result<()> {
        if !fluid.subdomain().is_split() {
            return self.repeat(ids, out);
        }
        let len = if out.len() != ids.len() {
            Err(Error::param(
                "forces",
                format!("length {}", out.len()),
                format!("must equal the number of ids {}", ids.len()),
            ))
        } else {
            Ok(())
        };
        comm::agree(fluid.comm(), len)?;
        // Every rank's (id, force) records to every rank.
        let mine: Vec<f64> = self
            .ids
            .iter()
            .zip(&self.forces)
            .flat_map(|(&id, f)| [f64::from_bits(id), f[0], f[1], f[2]])
            .collect();
        let send = vec![comm::as_bytes(&mine).to_vec(); fluid.comm().size()];
        let got = fluid.comm().all_to_all(&send, LAST_FORCES_TAG)?;
        let mut by_id: HashMap<u64, [f64; 3]> = HashMap::new();
        for bytes in &got {
            let mut words = vec![0.0f64; bytes.len() / 8];
            comm::as_bytes_mut(&mut words).copy_from_slice(bytes);
            for w in words.chunks_exact(4) {
                by_id.insert(w[0].to_bits(), [w[1], w[2], w[3]]);
            }
        }
        for (o, id) in out.iter_mut().zip(ids) {
            *o = by_id.get(id).copied().unwrap_or([0.0; 3]);
        }
        Ok(())
    }

    pub(crate) fn state(&self) -> HostState {
        let (md_step, substep) = self.coupling.counters();
        HostState {
            k: self.coupling.steps_per_lb(),
            md_step,
            substep,
            last_step: self.last_step,
            closed: self.closed,
            ids: self.ids.clone(),
            forces: self.forces.clone(),
        }
    }

    /// Whether `s` can be restored into this coupling (its τ/Δt): the reason if not.
    pub(crate) fn fits(&self, s: &HostState) -> std::result::Result<(), String> {
        if s.k != self.coupling.steps_per_lb() {
            return Err(format!(
                "tau/dt = {}, this run has {}",
                s.k,
                self.coupling.steps_per_lb()
            ));
        }
        Ok(())
    }

    pub(crate) fn set_state(&mut self, s: HostState) -> std::result::Result<(), String> {
        self.fits(&s)?;
        self.coupling.set_counters(s.md_step, s.substep);
        self.last_step = s.last_step;
        self.renumbered = None;
        self.closed = s.closed;
        self.ids = s.ids;
        self.forces = s.forces;
        Ok(())
    }

    /// Conserved total momentum of fluid and particles (MD units). `velocities` and `masses`
    /// are those of all particles of the host, taken at host step `step` (the key of
    /// [`HostCoupling::forces`]; only leapfrog needs it, `None` counts as not computed yet).
    /// The part of the last coupling kick FΔt the particles have yet to receive, while the
    /// fluid already has its −FΔt, follows from the integrator ([`Integrator::owed_kick`]).
    pub fn total_momentum(
        &self,
        fluid: &Fluid,
        masses: &[f64],
        velocities: &[[f64; 3]],
        step: Option<u64>,
    ) -> Result<[f64; 3]> {
        if masses.len() != velocities.len() {
            return Err(Error::param(
                "masses",
                format!("length {}", masses.len()),
                format!("must equal the number of velocities {}", velocities.len()),
            ));
        }
        let owed_kick = self.integrator.owed_kick(step, self.last_step);
        let owed = (owed_kick != 0.0).then_some(owed_kick * self.coupling.params().dt);
        Ok(conserved_momentum(
            Some(fluid),
            masses
                .iter()
                .zip(velocities)
                .map(|(m, v)| [m * v[0], m * v[1], m * v[2]]),
            owed.into_iter().flat_map(|h| {
                self.forces
                    .iter()
                    .map(move |f| [h * f[0], h * f[1], h * f[2]])
            }),
        ))
    }

    /// The fluid's share of [`HostCoupling::total_momentum`]: Σ(j + f/2) plus half the
    /// momentum queued for its next step.
    pub fn fluid_momentum(&self, fluid: &Fluid) -> [f64; 3] {
        conserved_momentum(Some(fluid), [], [])
    }
}
