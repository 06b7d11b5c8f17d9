//! Native molecular dynamics driving the coupled fluid: particles as a structure of arrays,
//! velocity Verlet with the LB coupling between the two half kicks (physics.md §7).
//!
//! One MD step: v ← v + Δt/2m·F; x ← x + Δt v (periodic wrap); F ← F_ext + F_coupling(x,
//! v(t+Δt/2)); v ← v + Δt/2m·F; the coupling counts the step and advances the fluid every
//! k = τ/Δt steps. Pair forces, bonds and thermostats without hydrodynamics come next.

use crate::coupling::{Coupling, CouplingParams, Particles};
use crate::error::{Error, Result};
use crate::fluid::Fluid;

/// A fluid, its coupling and the particles, advanced together.
pub struct System {
    pub fluid: Fluid,
    pub coupling: Coupling,
    /// Box edges (MD units): the fluid's shape times `agrid`.
    box_l: [f64; 3],
    pub ids: Vec<u64>,
    pub mass: Vec<f64>,
    pub positions: Vec<[f64; 3]>,
    pub velocities: Vec<[f64; 3]>,
    /// Total force of the last step (external + coupling).
    pub forces: Vec<[f64; 3]>,
    /// Constant external force per particle.
    pub external: Vec<[f64; 3]>,
    /// Coupling force of the last step.
    coupling_forces: Vec<[f64; 3]>,
}

impl System {
    /// An empty system on `fluid` coupled with `params`.
    pub fn new(fluid: Fluid, params: CouplingParams) -> Result<Self> {
        let coupling = Coupling::new(&fluid, params)?;
        let p = fluid.params();
        let box_l = std::array::from_fn(|a| p.shape[a] as f64 * p.agrid);
        Ok(System {
            fluid,
            coupling,
            box_l,
            ids: Vec::new(),
            mass: Vec::new(),
            positions: Vec::new(),
            velocities: Vec::new(),
            forces: Vec::new(),
            external: Vec::new(),
            coupling_forces: Vec::new(),
        })
    }

    /// Box edges in MD units.
    pub fn box_lengths(&self) -> [f64; 3] {
        self.box_l
    }

    /// MD time step.
    pub fn dt(&self) -> f64 {
        self.coupling.params().dt
    }

    /// Add one particle; its id is its index.
    pub fn add_particle(
        &mut self,
        mass: f64,
        position: [f64; 3],
        velocity: [f64; 3],
    ) -> Result<usize> {
        let i = self.positions.len();
        if !(mass.is_finite() && mass > 0.0) {
            return Err(Error::param(
                format!("mass[{i}]"),
                mass,
                "must be a finite number > 0",
            ));
        }
        if position
            .iter()
            .chain(velocity.iter())
            .any(|x| !x.is_finite())
        {
            return Err(Error::param(
                format!("particle {i}"),
                format!("position {position:?}, velocity {velocity:?}"),
                "must be finite",
            ));
        }
        let dt = self.dt();
        let g = self.coupling.params().friction;
        if g * dt / mass >= 2.0 {
            return Err(Error::param(
                format!("mass[{i}]"),
                mass,
                format!(
                    "friction*dt/mass = {:.3} must be below 2 (the particle update is unstable)",
                    g * dt / mass
                ),
            ));
        }
        self.ids.push(i as u64);
        self.mass.push(mass);
        self.positions.push(self.wrap(position));
        self.velocities.push(velocity);
        self.forces.push([0.0; 3]);
        self.external.push([0.0; 3]);
        self.coupling_forces.push([0.0; 3]);
        Ok(i)
    }

    fn wrap(&self, r: [f64; 3]) -> [f64; 3] {
        std::array::from_fn(|a| r[a].rem_euclid(self.box_l[a]))
    }

    /// One velocity-Verlet MD step with the coupling between the half kicks.
    pub fn step(&mut self) -> Result<()> {
        let dt = self.dt();
        for i in 0..self.positions.len() {
            let h = 0.5 * dt / self.mass[i];
            for a in 0..3 {
                self.velocities[i][a] += h * self.forces[i][a];
                let x = self.positions[i][a] + dt * self.velocities[i][a];
                self.positions[i][a] = x.rem_euclid(self.box_l[a]);
            }
        }
        self.coupling.forces(
            &mut self.fluid,
            Particles {
                positions: &self.positions,
                velocities: &self.velocities,
                ids: Some(&self.ids),
                friction: None,
                coupled: None,
            },
            &mut self.coupling_forces,
        )?;
        for i in 0..self.positions.len() {
            let h = 0.5 * dt / self.mass[i];
            for a in 0..3 {
                self.forces[i][a] = self.external[i][a] + self.coupling_forces[i][a];
                self.velocities[i][a] += h * self.forces[i][a];
            }
        }
        self.coupling.end_step(&mut self.fluid)?;
        Ok(())
    }

    /// `n` MD steps.
    pub fn run(&mut self, n: u64) -> Result<()> {
        for _ in 0..n {
            self.step()?;
        }
        Ok(())
    }

    /// Kinetic temperature of the particles from the full-step velocities, Σ m v² / (3N).
    pub fn particle_temperature(&self) -> f64 {
        let s: f64 = self
            .velocities
            .iter()
            .zip(&self.mass)
            .map(|(v, m)| m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
            .sum();
        s / (3.0 * self.positions.len() as f64)
    }

    /// Conserved total momentum of particles and fluid (MD units). Velocity Verlet hands each
    /// coupling force to the particle in two half kicks, one of them still owed at the end of a
    /// step: P = Σ m v + Σ F_c Δt/2 + (fluid j + all queued coupling momentum).
    pub fn total_momentum(&self) -> [f64; 3] {
        let dt = self.dt();
        let mut p = self.fluid.total_momentum();
        let pending = self.fluid.pending_momentum();
        for a in 0..3 {
            p[a] += 0.5 * pending[a];
        }
        for i in 0..self.positions.len() {
            for a in 0..3 {
                p[a] +=
                    self.mass[i] * self.velocities[i][a] + 0.5 * dt * self.coupling_forces[i][a];
            }
        }
        p
    }
}
