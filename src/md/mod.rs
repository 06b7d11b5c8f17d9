//! Native molecular dynamics driving the coupled fluid: particles as a structure of arrays,
//! velocity Verlet with the solvent forces between the two half kicks (docs/physics.md §7).
//!
//! One MD step: v ← v + Δt/2m·F; x ← x + Δt v (periodic wrap, unwrapped copy kept for the
//! MSD); F ← F_conservative + F_external + F_solvent(x, v(t+Δt/2)); v ← v + Δt/2m·F; with the
//! lattice Boltzmann solvent the coupling counts the step and advances the fluid every
//! k = τ/Δt steps. The Langevin solvent (F = −Γv + ξ, no hydrodynamics, same noise keys) is
//! the comparison users ask for (Rouse vs Zimm).
//!
//! A [`System`] made with [`System::coupled`] does not own its fluid: the caller passes it to
//! each call (`step_in`, `run_in`, `total_momentum_in`, `save_in`, `load_in`), as the Python
//! `System` does with its `Fluid`. [`System::new`] keeps the fluid inside, the convenience of
//! the CLI and of small Rust programs (`step`, `run`, ...).

mod checkpoint;
pub mod forces;
pub mod observables;
mod setup;

use crate::coupling::{conserved_momentum, Coupling, CouplingParams, Integrator, Particles};
use crate::error::{Error, Result};
use crate::fluid::Fluid;
use crate::rng::{self, NoiseKind, Stream};
use forces::{min_image, BondKind, CellList, PairPotential};

/// What the particles are immersed in.
// One per System: the size of the variants does not matter.
#[allow(clippy::large_enum_variant)]
pub enum Solvent {
    /// The fluctuating lattice Boltzmann fluid (owned by the system or passed to each call)
    /// and its coupling.
    Lattice { coupling: Coupling },
    /// Langevin friction and noise without hydrodynamic interactions.
    Langevin {
        friction: f64,
        kt: f64,
        seed: u64,
        noise: NoiseKind,
        dt: f64,
        step: u64,
    },
}

/// Particles, their interactions and their solvent, advanced together.
pub struct System {
    pub solvent: Solvent,
    /// The fluid of a system made by [`System::new`] (`None`: passed to each call).
    fluid: Option<Box<Fluid>>,
    /// The parameters of the fluid the coupling was made for (the one to pass).
    fluid_params: Option<crate::fluid::FluidParams>,
    /// Axes with fluid walls, as the fluid last seen had them.
    walled: [bool; 3],
    box_l: [f64; 3],
    dt: f64,
    pub ids: Vec<u64>,
    pub types: Vec<usize>,
    pub mass: Vec<f64>,
    /// Positions wrapped into the box.
    pub positions: Vec<[f64; 3]>,
    /// Positions without periodic wrapping (for the MSD).
    pub unwrapped: Vec<[f64; 3]>,
    pub velocities: Vec<[f64; 3]>,
    /// Conservative + external force of the last step (the solvent force is kept apart).
    pub forces: Vec<[f64; 3]>,
    /// Constant external force per particle (added to the per-type one).
    pub external: Vec<[f64; 3]>,
    /// Constant external force per type.
    pub type_force: Vec<[f64; 3]>,
    pub pair: Option<PairPotential>,
    pub bonds: Vec<(usize, usize, BondKind)>,
    solvent_forces: Vec<[f64; 3]>,
    cells: CellList,
    steps: u64,
    /// Momentum taken up by the reflecting walls (see [`System::wall_momentum`]).
    wall_momentum: [f64; 3],
}

impl System {
    /// Particles in the lattice Boltzmann `fluid`, coupled with `params`; the system keeps the
    /// fluid ([`System::fluid`]).
    pub fn new(fluid: Fluid, params: CouplingParams) -> Result<Self> {
        let mut s = Self::coupled(&fluid, params)?;
        s.fluid = Some(Box::new(fluid));
        Ok(s)
    }

    /// Particles to be coupled with `params` to `fluid`, which the caller keeps and passes to
    /// every call that needs it (`step_in`, `run_in`, ...; another fluid is refused).
    pub fn coupled(fluid: &Fluid, params: CouplingParams) -> Result<Self> {
        let coupling = Coupling::new(fluid, params)?;
        let p = fluid.params();
        let box_l = std::array::from_fn(|a| p.shape[a] as f64 * p.agrid);
        let dt = coupling.params().dt;
        let mut s = Self::empty(Solvent::Lattice { coupling }, box_l, dt);
        s.fluid_params = Some(p.clone());
        s.walled = Self::walled_axes(Some(fluid));
        Ok(s)
    }

    /// Particles under Langevin friction Γ and noise at k_BT, no hydrodynamics, in a periodic
    /// box of edges `box_l`.
    pub fn langevin(box_l: [f64; 3], dt: f64, friction: f64, kt: f64, seed: u64) -> Result<Self> {
        for (a, &l) in box_l.iter().enumerate() {
            if !(l.is_finite() && l > 0.0) {
                return Err(Error::param(
                    format!("box[{a}]"),
                    l,
                    "must be a finite number > 0",
                ));
            }
        }
        if !(dt.is_finite() && dt > 0.0) {
            return Err(Error::param("dt", dt, "must be a finite number > 0"));
        }
        if !(friction.is_finite() && friction > 0.0) {
            return Err(Error::param(
                "friction",
                friction,
                "must be a finite number > 0",
            ));
        }
        if !(kt.is_finite() && kt >= 0.0) {
            return Err(Error::param("kT", kt, "must be a finite number >= 0"));
        }
        Ok(Self::empty(
            Solvent::Langevin {
                friction,
                kt,
                seed,
                noise: NoiseKind::Gaussian,
                dt,
                step: 0,
            },
            box_l,
            dt,
        ))
    }

    fn empty(solvent: Solvent, box_l: [f64; 3], dt: f64) -> Self {
        System {
            solvent,
            fluid: None,
            fluid_params: None,
            walled: [false; 3],
            box_l,
            dt,
            ids: Vec::new(),
            types: Vec::new(),
            mass: Vec::new(),
            positions: Vec::new(),
            unwrapped: Vec::new(),
            velocities: Vec::new(),
            forces: Vec::new(),
            external: Vec::new(),
            type_force: Vec::new(),
            pair: None,
            bonds: Vec::new(),
            solvent_forces: Vec::new(),
            cells: CellList::default(),
            steps: 0,
            wall_momentum: [0.0; 3],
        }
    }

    /// The fluid of a system made by [`System::new`] (`None` for one made by
    /// [`System::coupled`] and for the Langevin solvent).
    pub fn fluid(&self) -> Option<&Fluid> {
        self.fluid.as_deref()
    }

    /// Mutable access to the fluid the system keeps, if any.
    pub fn fluid_mut(&mut self) -> Option<&mut Fluid> {
        self.fluid.as_deref_mut()
    }

    /// Run `op` with the fluid this system keeps (`None` for the Langevin solvent); a system
    /// of [`System::coupled`] is told to take its fluid as an argument.
    pub(super) fn with_own<R>(
        &mut self,
        what: &str,
        op: impl FnOnce(&mut Self, Option<&mut Fluid>) -> Result<R>,
    ) -> Result<R> {
        match (&self.solvent, self.fluid.take()) {
            (Solvent::Lattice { .. }, None) => Err(Error::param(
                what,
                "a System made by System::coupled",
                format!("takes its fluid as an argument: call {what}_in(fluid, ...)"),
            )),
            (_, Some(mut f)) => {
                self.walled = Self::walled_axes(Some(&f));
                let r = op(self, Some(&mut f));
                self.fluid = Some(f);
                r
            }
            (Solvent::Langevin { .. }, None) => op(self, None),
        }
    }

    /// The fluid passed to a `*_in` call, checked: a system of [`System::coupled`] with a
    /// lattice solvent, and the fluid it was made for.
    pub(super) fn check_passed(&self, what: &str, fluid: &Fluid) -> Result<()> {
        if self.fluid.is_some() {
            return Err(Error::param(
                format!("{what}_in"),
                "a System made by System::new",
                format!("keeps its own fluid: call {what}(...)"),
            ));
        }
        match &self.fluid_params {
            None => Err(Error::param(
                format!("{what}_in"),
                "a System with the Langevin solvent",
                format!("has no fluid: call {what}(...)"),
            )),
            Some(p) if p != fluid.params() => Err(Error::param(
                format!("{what}_in fluid"),
                format!("{:?}", fluid.params()),
                format!("must be the fluid the system was made for ({p:?})"),
            )),
            Some(_) => Ok(()),
        }
    }

    /// [`System::check_passed`], then `op` with the fluid (walls as it has them now).
    fn with_passed<R>(
        &mut self,
        what: &str,
        fluid: &mut Fluid,
        op: impl FnOnce(&mut Self, Option<&mut Fluid>) -> Result<R>,
    ) -> Result<R> {
        self.check_passed(what, fluid)?;
        self.walled = Self::walled_axes(Some(fluid));
        op(self, Some(fluid))
    }

    fn friction(&self) -> f64 {
        match &self.solvent {
            Solvent::Lattice { coupling, .. } => coupling.params().friction,
            Solvent::Langevin { friction, .. } => *friction,
        }
    }

    /// Box edges in MD units.
    pub fn box_lengths(&self) -> [f64; 3] {
        self.box_l
    }
    /// MD time step.
    pub fn dt(&self) -> f64 {
        self.dt
    }
    /// MD steps done.
    pub fn steps_done(&self) -> u64 {
        self.steps
    }
    /// Number of particles.
    pub fn len(&self) -> usize {
        self.positions.len()
    }
    pub fn is_empty(&self) -> bool {
        self.positions.is_empty()
    }

    /// Add one particle of type `ty`; its id is its index. Returns the index.
    pub fn add_particle(
        &mut self,
        ty: usize,
        mass: f64,
        position: [f64; 3],
        velocity: [f64; 3],
    ) -> Result<usize> {
        let i = self.positions.len();
        self.check_particle(i, mass, position, velocity)?;
        Ok(self.push_particle(ty, mass, position, velocity))
    }

    /// Add particles of type `ty` and mass `mass` (velocities: one per position); all are
    /// checked before any is added, so an error leaves the system as it was.
    pub fn add_particles(
        &mut self,
        ty: usize,
        mass: f64,
        positions: &[[f64; 3]],
        velocities: &[[f64; 3]],
    ) -> Result<Vec<usize>> {
        if velocities.len() != positions.len() {
            return Err(Error::param(
                "velocities",
                format!("length {}", velocities.len()),
                format!("must equal the number of positions {}", positions.len()),
            ));
        }
        let n0 = self.positions.len();
        for (k, (r, v)) in positions.iter().zip(velocities).enumerate() {
            self.check_particle(n0 + k, mass, *r, *v)?;
        }
        Ok(positions
            .iter()
            .zip(velocities)
            .map(|(r, v)| self.push_particle(ty, mass, *r, *v))
            .collect())
    }

    /// The checks of [`System::add_particle`] for particle index `i`.
    fn check_particle(
        &self,
        i: usize,
        mass: f64,
        position: [f64; 3],
        velocity: [f64; 3],
    ) -> Result<()> {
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
        let walled = self.walled;
        for a in (0..3).filter(|&a| walled[a]) {
            let l = self.box_l[a];
            if !(0.0..=l).contains(&position[a]) {
                let axis = ["x", "y", "z"][a];
                return Err(Error::param(
                    format!("particle {i} position {axis}"),
                    position[a],
                    format!("must lie between the walls, 0 <= {axis} <= {l}"),
                ));
            }
        }
        let (r, stable) = crate::coupling::velocity_update(self.friction(), self.dt, mass);
        if !stable {
            return Err(Error::param(
                format!("mass[{i}]"),
                mass,
                format!(
                    "friction*dt/mass = {r:.3} must be below 2 (the particle update is unstable)"
                ),
            ));
        }
        Ok(())
    }

    fn push_particle(
        &mut self,
        ty: usize,
        mass: f64,
        position: [f64; 3],
        velocity: [f64; 3],
    ) -> usize {
        let i = self.positions.len();
        self.ids.push(i as u64);
        self.types.push(ty);
        self.mass.push(mass);
        let walled = self.walled;
        self.positions.push(std::array::from_fn(|a| {
            if walled[a] {
                return position[a]; // checked: 0 <= r <= L
            }
            position[a].rem_euclid(self.box_l[a])
        }));
        self.unwrapped.push(position);
        self.velocities.push(velocity);
        self.forces.push([0.0; 3]);
        self.external.push([0.0; 3]);
        self.solvent_forces.push([0.0; 3]);
        if self.type_force.len() <= ty {
            self.type_force.resize(ty + 1, [0.0; 3]);
        }
        i
    }

    /// Set the pair potential between all particles.
    pub fn set_pair(&mut self, p: PairPotential) -> Result<()> {
        p.validate()?;
        let lmin = self.box_l.iter().cloned().fold(f64::INFINITY, f64::min);
        if p.cutoff > 0.5 * lmin {
            return Err(Error::param(
                "pair.cutoff",
                p.cutoff,
                format!("must be at most half the smallest box edge {lmin}"),
            ));
        }
        self.pair = Some(p);
        Ok(())
    }

    /// Bond particles i and j.
    pub fn add_bond(&mut self, i: usize, j: usize, kind: BondKind) -> Result<()> {
        self.add_bonds(&[(i, j)], kind)
    }

    /// Bond each pair (i, j); all are checked before any is added.
    pub fn add_bonds(&mut self, pairs: &[(usize, usize)], kind: BondKind) -> Result<()> {
        kind.validate()?;
        let n = self.len();
        if let Some(&(i, j)) = pairs.iter().find(|&&(i, j)| i >= n || j >= n || i == j) {
            return Err(Error::param(
                "bond",
                format!("({i}, {j})"),
                format!("needs two different particles below {n}"),
            ));
        }
        self.bonds.extend(pairs.iter().map(|&(i, j)| (i, j, kind)));
        Ok(())
    }

    /// Axes with fluid walls (no periodic wrap there for the particles).
    fn walled_axes(fluid: Option<&Fluid>) -> [bool; 3] {
        fluid.map_or([false; 3], |f| std::array::from_fn(|a| f.walls().walled(a)))
    }

    /// Specular reflection at the walls of axis `a` (the planes 0 and L of the LB walls):
    /// a particle of particle `i` that moved to `x` beyond a wall is mirrored back and its
    /// velocity component reversed; the wall takes up the momentum 2 m v (counted in
    /// [`System::wall_momentum`]).
    fn reflect(&mut self, i: usize, a: usize, x: f64) -> Result<f64> {
        let l = self.box_l[a];
        let y = if x < 0.0 {
            -x
        } else if x > l {
            2.0 * l - x
        } else {
            return Ok(x);
        };
        if !(0.0..=l).contains(&y) {
            return Err(Error::Unstable {
                step: self.steps,
                reason: format!(
                    "MD step {}: particle {i} moved by more than the channel width {l} in one \
                     step (position {x:e} along axis {a})",
                    self.steps
                ),
            });
        }
        let v = self.velocities[i][a];
        self.wall_momentum[a] += 2.0 * self.mass[i] * v;
        self.velocities[i][a] = -v;
        self.unwrapped[i][a] += y - x;
        Ok(y)
    }

    /// Momentum (MD units) the reflecting walls have taken up from the particles.
    pub fn wall_momentum(&self) -> [f64; 3] {
        self.wall_momentum
    }

    /// Box for minimum images and cells: walled axes get 3L, so that no pair or bond is
    /// wrapped across a wall (positions lie in [0, L] there).
    fn image_box(&self) -> [f64; 3] {
        let walled = self.walled;
        std::array::from_fn(|a| {
            if walled[a] {
                3.0 * self.box_l[a]
            } else {
                self.box_l[a]
            }
        })
    }

    /// Conservative + external forces at the current positions into `self.forces`.
    fn conservative_forces(&mut self) -> Result<()> {
        let n = self.len();
        for i in 0..n {
            let t = self.type_force[self.types[i]];
            self.forces[i] = std::array::from_fn(|a| self.external[i][a] + t[a]);
        }
        let image = self.image_box();
        if let Some(p) = self.pair {
            self.cells.build(&self.positions, image, p.cutoff);
            let forces = &mut self.forces;
            let mut overlap: Option<(usize, usize, f64)> = None;
            self.cells
                .for_each_pair(&self.positions, image, p.cutoff, |i, j, d, r2| {
                    if r2 < p.overlap_r2() && overlap.is_none_or(|o| r2 < o.2) {
                        overlap = Some((i.min(j), i.max(j), r2));
                    }
                    let s = p.force_over_r(r2);
                    for a in 0..3 {
                        forces[i][a] += s * d[a];
                        forces[j][a] -= s * d[a];
                    }
                });
            if let Some((i, j, r2)) = overlap {
                let r = r2.sqrt();
                return Err(if self.steps == 0 {
                    // Given positions: the set-up is at fault.
                    Error::param(
                        "positions",
                        format!("particles {i} and {j} at distance {r:.4e}"),
                        format!(
                            "overlap: pairs must start at least sigma/2 = {} apart",
                            0.5 * p.sigma
                        ),
                    )
                } else {
                    Error::Unstable {
                        step: self.steps,
                        reason: format!(
                            "MD step {}: particles {i} and {j} came within {r:.4e} \
                             (< sigma/2 = {}); use a smaller dt",
                            self.steps,
                            0.5 * p.sigma
                        ),
                    }
                });
            }
        }
        for &(i, j, kind) in &self.bonds {
            let d = min_image(self.positions[i], self.positions[j], image);
            let r2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
            let s = kind.force_over_r(r2).map_err(|r| Error::Unstable {
                step: self.steps,
                reason: format!(
                    "MD step {}: FENE bond ({i}, {j}) stretched to {r:.4}, beyond its maximum",
                    self.steps
                ),
            })?;
            for a in 0..3 {
                self.forces[i][a] += s * d[a];
                self.forces[j][a] -= s * d[a];
            }
        }
        Ok(())
    }

    /// One velocity-Verlet MD step with the solvent forces between the half kicks (a system of
    /// [`System::new`] or with the Langevin solvent).
    pub fn step(&mut self) -> Result<()> {
        self.with_own("step", |s, f| s.advance(f))
    }

    /// [`System::step`] of a system of [`System::coupled`], with its fluid.
    pub fn step_in(&mut self, fluid: &mut Fluid) -> Result<()> {
        self.with_passed("step", fluid, |s, f| s.advance(f))
    }

    /// One MD step with the fluid of a lattice solvent.
    fn advance(&mut self, mut fluid: Option<&mut Fluid>) -> Result<()> {
        let dt = self.dt;
        if self.steps == 0 {
            self.conservative_forces()?;
        }
        let walled = self.walled;
        for i in 0..self.len() {
            let h = 0.5 * dt / self.mass[i];
            for a in 0..3 {
                self.velocities[i][a] += h * (self.forces[i][a] + self.solvent_forces[i][a]);
                let dx = dt * self.velocities[i][a];
                self.unwrapped[i][a] += dx;
                let x = self.positions[i][a] + dx;
                self.positions[i][a] = if walled[a] {
                    self.reflect(i, a, x)?
                } else if (0.0..self.box_l[a]).contains(&x) {
                    x // rem_euclid's value, without its (software) fmod: most steps stay inside
                } else {
                    x.rem_euclid(self.box_l[a])
                };
            }
        }
        self.conservative_forces()?;
        match &mut self.solvent {
            Solvent::Lattice { coupling } => coupling.forces(
                lattice_fluid(&mut fluid)?,
                Particles {
                    positions: &self.positions,
                    velocities: &self.velocities,
                    ids: Some(&self.ids),
                    friction: None,
                    coupled: None,
                },
                &mut self.solvent_forces,
            )?,
            Solvent::Langevin {
                friction,
                kt,
                seed,
                noise,
                dt,
                step,
            } => {
                let amp = (2.0 * *kt * *friction / *dt).sqrt();
                for i in 0..self.positions.len() {
                    let xi = rng::three(*noise, *seed, Stream::Particle, *step, self.ids[i]);
                    self.solvent_forces[i] =
                        std::array::from_fn(|a| -*friction * self.velocities[i][a] + amp * xi[a]);
                }
            }
        }
        for i in 0..self.len() {
            let h = 0.5 * dt / self.mass[i];
            for a in 0..3 {
                self.velocities[i][a] += h * (self.forces[i][a] + self.solvent_forces[i][a]);
            }
        }
        match &mut self.solvent {
            Solvent::Lattice { coupling } => {
                coupling.end_step(lattice_fluid(&mut fluid)?)?;
            }
            Solvent::Langevin { step, .. } => *step += 1,
        }
        self.steps += 1;
        Ok(())
    }

    /// `n` MD steps.
    pub fn run(&mut self, n: u64) -> Result<()> {
        self.with_own("run", |s, mut f| {
            (0..n).try_for_each(|_| s.advance(f.as_deref_mut()))
        })
    }

    /// [`System::run`] of a system of [`System::coupled`], with its fluid.
    pub fn run_in(&mut self, fluid: &mut Fluid, n: u64) -> Result<()> {
        self.with_passed("run", fluid, |s, mut f| {
            (0..n).try_for_each(|_| s.advance(f.as_deref_mut()))
        })
    }

    /// Kinetic temperature of the particles from the full-step velocities, Σ m v² / (3N).
    pub fn particle_temperature(&self) -> f64 {
        let s: f64 = self
            .velocities
            .iter()
            .zip(&self.mass)
            .map(|(v, m)| m * (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]))
            .sum();
        s / (3.0 * self.len() as f64)
    }

    /// Total momentum of particles and fluid (MD units), conserved by the coupling: the
    /// coupling's bookkeeping ([`conserved_momentum`]) for velocity Verlet, which still owes
    /// each particle a half kick of its last solvent force at the end of a step.
    pub fn total_momentum(&self) -> [f64; 3] {
        self.momentum_with(self.fluid())
    }

    /// [`System::total_momentum`] of a system of [`System::coupled`], with its fluid.
    pub fn total_momentum_in(&self, fluid: &Fluid) -> Result<[f64; 3]> {
        self.check_passed("total_momentum", fluid)?;
        Ok(self.momentum_with(Some(fluid)))
    }

    fn momentum_with(&self, fluid: Option<&Fluid>) -> [f64; 3] {
        let h = Integrator::VelocityVerlet.owed_kick(None, None) * self.dt;
        conserved_momentum(
            fluid,
            (0..self.len()).map(|i| {
                let (m, v, f) = (self.mass[i], self.velocities[i], self.solvent_forces[i]);
                std::array::from_fn(|a| m * v[a] + h * f[a])
            }),
            [],
        )
    }
}

/// The fluid of a lattice solvent's step (always given: `with_own` and `with_passed` pass it).
fn lattice_fluid<'f>(fluid: &'f mut Option<&mut Fluid>) -> Result<&'f mut Fluid> {
    fluid
        .as_deref_mut()
        .ok_or_else(|| Error::Internal("a lattice solvent stepped without its fluid".into()))
}
