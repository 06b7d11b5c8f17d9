//! Point particles coupled to the fluid by friction and noise (Ahlrichs & Dünweg 1999; seed
//! eqs. 8–13; docs/physics.md §7).
//!
//! F_i = −Γ_i (v_i − u(r_i)) + ξ_i, ⟨ξ_iα ξ_jβ⟩ = 2 k_BT Γ_i δ_ij δ_αβ / Δt, with u(r) the
//! trilinear interpolation of the node velocities, and −F_i Δt spread back onto the same eight
//! nodes with the same weights, so total momentum is conserved to round-off.
//!
//! Conventions (documented here, where they are implemented):
//! * **Particle velocity**: the caller passes the velocity the particle has when the force is
//!   computed. In velocity Verlet that is v(t+Δt/2) with x(t+Δt) — what LAMMPS's `post_force`
//!   and OpenMM's leapfrog `VerletIntegrator` see. Temperatures are then measured with the
//!   full-step velocities v(t+Δt) = v(t+Δt/2) + Δt/2·F/m (half-step ones run hot by
//!   1/(1 − ΓΔt/2m)).
//! * **Fluid velocity**: every particle of an MD step sees u = (j + (f_body + f_last)/2)/ρ of
//!   the current LB populations, where f_last is the coupling force density applied in the last
//!   LB step, standing in for the coming step's (not yet known) force in u = (j + f/2)/ρ. The
//!   coupling forces queued during this LB step are not seen, so the result does not depend on
//!   the order of the particles and forces computed twice in one step agree. Measured: with
//!   f_last the particle temperature is kT within 0.2 % at Γτ/(ρa³) = 0.1 for k = 1, 2, 5;
//!   without it, 1.7 % hot (`tests/coupling.rs`).
//! * **Time steps**: one LB step every k = τ/Δt MD steps (k a whole number, refused
//!   otherwise). The fluid receives the momentum −F Δt of every MD step, accumulated until the
//!   next LB step; the noise is sized by the MD time step Δt.
//! * **Noise** is keyed by (seed, MD step, particle id), independent of the particle order.

pub mod effective;
pub mod host;
pub mod interpolation;
mod kernel;
mod params;
mod split;
pub mod velocities;

use std::sync::Mutex;

use rayon::prelude::*;

use crate::comm;
use crate::error::{Error, Result};
use crate::fluid::boundaries::Walls;
use crate::fluid::simd::KernelVariant;
use crate::fluid::Fluid;
use crate::lattice::{Block, MAX_NODES};
use crate::rng::NoiseKind;
pub use effective::{effective_friction, EffectiveFriction, FrictionScan};
pub use host::{conserved_momentum, HostCoupling, Integrator};
use interpolation::{interpolate, stencil, Stencil};
use kernel::{Also, Buckets, Ctx, Spread};
pub use params::SolventParams;
pub use velocities::NodeVelocities;

/// Γτ/(ρa³) above which the explicit coupling is refused (it diverges near 2 for a particle
/// on a node, where Σ w² = 1).
pub const FRICTION_REFUSE: f64 = 2.0;
/// Γτ/(ρa³) above which a warning says that the particle temperature will be off.
pub const FRICTION_WARN: f64 = 0.3;

/// ΓΔt/m at and above which a particle's explicit velocity update v ← v (1 − ΓΔt/m) + … is
/// unstable (|1 − ΓΔt/m| ≥ 1).
pub const VELOCITY_UPDATE_REFUSE: f64 = 2.0;

/// ΓΔt/m of a particle of mass `mass` with friction Γ at MD step `dt`, and whether its velocity
/// update is stable (below [`VELOCITY_UPDATE_REFUSE`]; a NaN ratio is not). The one check every
/// host applies (native MD, LAMMPS, OpenMM).
pub fn velocity_update(friction: f64, dt: f64, mass: f64) -> (f64, bool) {
    let r = friction * dt / mass;
    (r, r < VELOCITY_UPDATE_REFUSE)
}

/// The most loaded node of [`Coupling::node_load`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NodeLoad {
    /// max over nodes of Σ_i w_ic Γ_i τ/(ρa³).
    pub max: f64,
    /// That node's global (x, y, z) index; its centre is at (index + ½)·agrid.
    pub node: [usize; 3],
    /// Particles with a non-zero weight on it.
    pub particles: usize,
}

/// Parameters of the coupling, MD units.
#[derive(Clone, Debug, PartialEq)]
pub struct CouplingParams {
    /// Bare friction Γ (mass / time), > 0; per-particle values may override it.
    pub friction: f64,
    /// MD time step Δt; τ/Δt must be a whole number ≥ 1.
    pub dt: f64,
    /// k_BT of the particle noise; `None` takes the fluid's.
    pub kt: Option<f64>,
    /// RNG key of the particle noise.
    pub seed: u64,
    /// Distribution of the particle noise.
    pub noise: NoiseKind,
}

impl Default for CouplingParams {
    fn default() -> Self {
        CouplingParams {
            friction: 1.0,
            dt: 1.0,
            kt: None,
            seed: 0,
            noise: NoiseKind::Gaussian,
        }
    }
}

/// Borrowed particle data for one force evaluation (MD units).
#[derive(Clone, Copy, Debug)]
pub struct Particles<'a> {
    pub positions: &'a [[f64; 3]],
    pub velocities: &'a [[f64; 3]],
    /// Particle ids, the key of their noise (default: the index); each below 2⁴⁰.
    pub ids: Option<&'a [u64]>,
    /// Per-particle friction Γ_i (default: the coupling's).
    pub friction: Option<&'a [f64]>,
    /// Which particles couple (default: all); uncoupled ones get zero force.
    pub coupled: Option<&'a [bool]>,
}

/// Below 8·(particles) = this fraction of the nodes, node velocities are computed only at the
/// stencil nodes (measured at 32³ on 2 cores: 0.2 vs 0.4–0.5 ms at 10³ particles, 0.3 vs 0.5
/// ms at 2·10³; equal at 3·10³).
const SPARSE_VELOCITIES: f64 = 0.5;

/// The coupling state: step bookkeeping and the derived constants.
#[derive(Debug)]
pub struct Coupling {
    params: CouplingParams,
    kt: f64,
    /// MD steps per LB step.
    k: u64,
    /// MD steps done since the last LB step.
    substep: u64,
    /// MD steps done in total (the noise key).
    md_step: u64,
    /// τ/a: MD momentum → lattice momentum.
    p_to_lattice: f64,
    /// a/τ: lattice velocity → MD velocity.
    u_from_lattice: f64,
    /// a: MD length → lattice length.
    agrid: f64,
    rho_node: f64,
    tau: f64,
    warnings: Vec<String>,
    /// Per-call scratch (no allocation per step once grown).
    scratch: Mutex<Scratch>,
}

/// Scratch of [`Coupling::forces`].
#[derive(Debug, Default)]
struct Scratch {
    /// The stencils, used by interpolation and spreading, and the list of their nodes.
    spread: Vec<Spread>,
    needed: Vec<usize>,
    /// The planes of each particle's stencil (`kernel::Ctx::forces`).
    planes: Vec<[usize; 2]>,
    /// The particle ids last checked for duplicates, and their indices in increasing id.
    checked_ids: Vec<u64>,
    by_id: Vec<usize>,
    /// The deposit's buckets.
    buckets: Buckets,
    /// Of a split fluid: the node velocities of the block and its ghost layer.
    halo_velocities: Vec<[f64; 3]>,
    /// The node velocities of the fluid's block.
    velocities: NodeVelocities,
}

impl Clone for Coupling {
    fn clone(&self) -> Self {
        Coupling {
            params: self.params.clone(),
            kt: self.kt,
            k: self.k,
            substep: self.substep,
            md_step: self.md_step,
            p_to_lattice: self.p_to_lattice,
            u_from_lattice: self.u_from_lattice,
            agrid: self.agrid,
            rho_node: self.rho_node,
            tau: self.tau,
            warnings: self.warnings.clone(),
            scratch: Mutex::default(),
        }
    }
}

fn check_friction(name: &str, g: f64, tau: f64, rho_node: f64) -> Result<Option<String>> {
    if !(g.is_finite() && g > 0.0) {
        return Err(Error::param(name, g, "must be a finite number > 0"));
    }
    let r = g * tau / rho_node;
    if r > FRICTION_REFUSE {
        return Err(Error::param(
            name,
            g,
            format!(
                "friction*tau/(density*agrid^3) = {r:.3} > {FRICTION_REFUSE}: the explicit \
                 coupling is unstable; use a smaller friction or tau"
            ),
        ));
    }
    Ok((r > FRICTION_WARN).then(|| {
        format!(
            "{name}: friction*tau/(density*agrid^3) = {r:.3} > {FRICTION_WARN}: the particle \
             temperature will deviate from kT"
        )
    }))
}

/// Particles per task of the input scan.
const SCAN: usize = 1024;

/// Whether particles `range` pass the checks of [`Coupling::forces`]: finite positions and
/// velocities, between the walls (`walled`: the box length of each axis with walls), ids below
/// [`MAX_NODES`], frictions finite, > 0 and with Γτ/(ρa³) ≤ [`FRICTION_REFUSE`] (the same
/// expressions as the checks that name the error). Without early exits, so that the loops
/// vectorise.
fn scan_ok(
    p: &Particles,
    range: std::ops::Range<usize>,
    (tau, rho_node): (f64, f64),
    walled: [Option<f64>; 3],
) -> bool {
    let finite = |x: f64| x.abs() < f64::INFINITY;
    // x·0 is ±0 for a finite x and NaN otherwise: summed in 8 lanes (a loop that vectorises),
    // all lanes are 0 iff every value is finite.
    let mut acc = [0.0f64; 8];
    for xs in [&p.positions[range.clone()], &p.velocities[range.clone()]] {
        let mut blocks = xs.as_flattened().chunks_exact(8);
        for b in &mut blocks {
            for (a, x) in acc.iter_mut().zip(b) {
                *a += x * 0.0;
            }
        }
        for (a, x) in acc.iter_mut().zip(blocks.remainder()) {
            *a += x * 0.0;
        }
    }
    let mut ok = acc.iter().all(|&a| a == 0.0);
    for (a, l) in walled.iter().enumerate() {
        if let Some(l) = *l {
            for r in &p.positions[range.clone()] {
                ok &= (0.0 <= r[a]) & (r[a] <= l);
            }
        }
    }
    if let Some(ids) = p.ids {
        for &id in &ids[range.clone()] {
            ok &= id < MAX_NODES;
        }
    }
    if let Some(g) = p.friction {
        for &g in &g[range] {
            ok &= finite(g) & (g > 0.0) & (g * tau / rho_node <= FRICTION_REFUSE);
        }
    }
    ok
}

/// Refuse `what` on a fluid split over subdomains (it needs the whole lattice).
fn not_split(fluid: &Fluid, what: &str) -> Result<()> {
    let sub = fluid.subdomain();
    if sub.is_split() {
        return Err(Error::param(
            what,
            format!("a fluid split into {:?} subdomains", sub.parts),
            "is not supported yet: use an undivided fluid",
        ));
    }
    Ok(())
}

/// Particle ids key the noise: two equal ids would get the same noise. Checked when the ids
/// differ from the last ones checked (a comparison per call otherwise), which also orders them
/// for the deposit (`sc.by_id`).
fn check_unique_ids(sc: &mut Scratch, ids: &[u64]) -> Result<()> {
    if sc.checked_ids.as_slice() == ids {
        return Ok(());
    }
    sc.checked_ids.clear();
    let order = &mut sc.by_id;
    order.clear();
    order.extend(0..ids.len());
    order.sort_unstable_by_key(|&i| ids[i]);
    if let Some(w) = order.windows(2).find(|w| ids[w[0]] == ids[w[1]]) {
        let id = ids[w[0]];
        let first = ids.iter().position(|&x| x == id).unwrap_or(0);
        let second = ids.iter().rposition(|&x| x == id).unwrap_or(0);
        return Err(Error::param(
            format!("ids[{second}]"),
            id,
            format!("must be unique: ids[{first}] is {id} too (ids key the particle noise)"),
        ));
    }
    sc.checked_ids.extend_from_slice(ids);
    Ok(())
}

impl Coupling {
    /// Validate the parameters against the fluid they couple to.
    pub fn new(fluid: &Fluid, params: CouplingParams) -> Result<Self> {
        let fp = fluid.params();
        let lp = fluid.lattice();
        if !(params.dt.is_finite() && params.dt > 0.0) {
            return Err(Error::param("dt", params.dt, "must be a finite number > 0"));
        }
        let ratio = fp.tau / params.dt;
        let k = ratio.round();
        if k < 1.0 || (ratio - k).abs() > 1e-9 * ratio {
            return Err(Error::param(
                "dt",
                params.dt,
                format!(
                    "tau/dt = {ratio} must be a whole number >= 1 (tau = {})",
                    fp.tau
                ),
            ));
        }
        // The stencils store node offsets within a z-plane, and plane indices, in 32 bits (of
        // the block and its ghost layer).
        let [nx, ny, nz] = fluid.block().shape.map(|n| n as u128 + 2);
        if nx * ny > u32::MAX as u128 || nz > u32::MAX as u128 {
            return Err(Error::param(
                "shape",
                format!("{:?}", fluid.block().shape),
                "the particle coupling needs fewer than 2^32 - 2 nodes per z-plane (nx + 2)(ny + 2) \
                 and along z",
            ));
        }
        let kt = params.kt.unwrap_or(fp.kt);
        if !(kt.is_finite() && kt >= 0.0) {
            return Err(Error::param("kT", kt, "must be a finite number >= 0"));
        }
        let rho_node = lp.rho; // mass per node, ρ a³
        let mut warnings = Vec::new();
        warnings.extend(check_friction(
            "friction",
            params.friction,
            fp.tau,
            rho_node,
        )?);
        Ok(Coupling {
            kt,
            k: k as u64,
            substep: 0,
            md_step: 0,
            p_to_lattice: fp.tau / fp.agrid,
            u_from_lattice: fp.agrid / fp.tau,
            agrid: fp.agrid,
            rho_node,
            tau: fp.tau,
            warnings,
            params,
            scratch: Mutex::default(),
        })
    }

    pub fn params(&self) -> &CouplingParams {
        &self.params
    }
    /// MD steps per LB step, k = τ/Δt.
    pub fn steps_per_lb(&self) -> u64 {
        self.k
    }
    /// MD steps completed (by [`Coupling::end_step`]).
    pub fn md_step(&self) -> u64 {
        self.md_step
    }
    /// Warnings about parameters that work but lose accuracy.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// Coupling forces of this MD step into `out` (MD units, overwritten), and their opposite
    /// times Δt spread onto the fluid. No allocation; particle arrays are borrowed. On an error
    /// the fluid is untouched and `out` may be partly written.
    pub fn forces(&self, fluid: &mut Fluid, p: Particles, out: &mut [[f64; 3]]) -> Result<()> {
        let n = p.positions.len();
        let len_ok = |name: &str, l: usize| {
            if l == n {
                Ok(())
            } else {
                Err(Error::param(
                    name,
                    format!("length {l}"),
                    format!("must equal the number of positions {n}"),
                ))
            }
        };
        len_ok("velocities", p.velocities.len())?;
        len_ok("forces", out.len())?;
        if let Some(ids) = p.ids {
            len_ok("ids", ids.len())?;
        }
        if let Some(g) = p.friction {
            len_ok("friction", g.len())?;
        }
        if let Some(c) = p.coupled {
            len_ok("coupled", c.len())?;
        }
        let mut guard = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let sc = &mut *guard;
        if fluid.subdomain().is_split() {
            // Every rank fails if one does (no rank waits for a failed one).
            let checked = self
                .validate(fluid, p, sc)
                .and_then(|()| split::ids_given(&p));
            comm::agree(fluid.comm(), checked)?;
            return self.forces_split(fluid, p, out, sc);
        }
        self.forces_whole(fluid, p, out, sc, false)
    }

    /// The checks of [`Coupling::forces`] that need no other rank, in their order.
    fn validate(&self, fluid: &Fluid, p: Particles, sc: &mut Scratch) -> Result<()> {
        let n = p.positions.len();
        // Validate everything before touching the fluid: an error leaves no half-spread force.
        // One parallel scan finds the first bad particle and whether any lies beyond a wall;
        // the errors are then those of the checks in this order.
        let (tau, rho_node) = (self.tau, self.rho_node);
        let bad = |i: usize| {
            let (r, v) = (p.positions[i], p.velocities[i]);
            let g_ok = |g: f64| g.is_finite() && g > 0.0 && g * tau / rho_node <= FRICTION_REFUSE;
            r.iter().chain(v.iter()).any(|x| !x.is_finite())
                || p.ids.is_some_and(|ids| ids[i] >= MAX_NODES)
                || p.friction.is_some_and(|g| !g_ok(g[i]))
        };
        let walled = self.walled(fluid);
        let (first_bad, beyond_walls) = fluid.in_pool(|| {
            (0..n.div_ceil(SCAN))
                .into_par_iter()
                .map(|c| {
                    let range = c * SCAN..((c + 1) * SCAN).min(n);
                    if scan_ok(&p, range.clone(), (tau, rho_node), walled) {
                        (None, false)
                    } else {
                        (range.clone().find(|&i| bad(i)), true)
                    }
                })
                .reduce(
                    || (None, false),
                    |(a, wa), (b, wb)| {
                        let first = match (a, b) {
                            (Some(a), Some(b)) => Some(a.min(b)),
                            (a, b) => a.or(b),
                        };
                        (first, wa | wb)
                    },
                )
        });
        if let Some(i) = first_bad {
            let (r, v) = (p.positions[i], p.velocities[i]);
            if r.iter().chain(v.iter()).any(|x| !x.is_finite()) {
                return Err(Error::param(
                    format!("particle {i}"),
                    format!("position {r:?}, velocity {v:?}"),
                    "positions and velocities must be finite",
                ));
            }
            if let Some(ids) = p.ids {
                if ids[i] >= MAX_NODES {
                    return Err(Error::param(
                        format!("ids[{i}]"),
                        ids[i],
                        format!("must be below {MAX_NODES}"),
                    ));
                }
            }
            if let Some(g) = p.friction {
                check_friction(&format!("friction[{i}]"), g[i], tau, rho_node)?;
            }
        }
        if beyond_walls {
            self.check_inside_walls(fluid, p.positions)?;
        }
        if let Some(ids) = p.ids {
            check_unique_ids(sc, ids)?;
        }
        Ok(())
    }

    /// The box length of each axis with walls (the particles must lie between them).
    fn walled(&self, fluid: &Fluid) -> [Option<f64>; 3] {
        let walls = fluid.walls();
        let shape = fluid.block().global;
        std::array::from_fn(|a| walls.walled(a).then(|| shape[a] as f64 * self.agrid))
    }

    /// [`Coupling::forces`] on an undivided fluid: the checks of [`Coupling::validate`] (with
    /// all node velocities, in the parallel pass of the forces, chunk by chunk, and only if
    /// one fails the checks in their order), and the forces.
    fn forces_whole(
        &self,
        fluid: &mut Fluid,
        p: Particles,
        out: &mut [[f64; 3]],
        sc: &mut Scratch,
        checked: bool,
    ) -> Result<()> {
        let n = p.positions.len();
        sc.spread.resize(n, Spread::default());
        sc.planes.resize(n, [0; 2]);
        // Stencils, interpolation, noise and forces (order independent, so in parallel), from
        // the fluid velocity at the stencil nodes: all nodes in one pass, or for few particles
        // only those nodes (the same values either way).
        let dense = (8 * n) as f64 >= SPARSE_VELOCITIES * fluid.block().len() as f64;
        let (any_walls, filled) = if dense {
            sc.velocities.all(fluid);
            // Ids unique (and their order for the deposit) first; if not, the error of the
            // checks in their order.
            if let (Some(ids), false) = (p.ids, checked) {
                if check_unique_ids(sc, ids).is_err() {
                    self.validate(fluid, p, sc)?;
                }
            }
            let (tau, rho_node) = (self.tau, self.rho_node);
            let walled = self.walled(fluid);
            let ok = |r: std::ops::Range<usize>| scan_ok(&p, r, (tau, rho_node), walled);
            let check = (!checked).then_some(&ok as &(dyn Fn(_) -> bool + Sync));
            let nz = fluid.block().shape[2];
            let Scratch {
                spread,
                planes,
                buckets,
                velocities,
                by_id,
                ..
            } = &mut *sc;
            let u_nodes = velocities.values();
            let by_id = p.ids.map(|_| by_id.as_slice());
            let w = fluid.walls();
            if w.solid.is_empty() && w.ghost_solid.is_empty() {
                // Forces and deposit in one call of the thread pool: the fluid's geometry
                // copied (without solid masks, here or in the ghost layer, a few numbers).
                let (block, walls) = (fluid.block().clone(), fluid.walls().clone());
                let ctx = self.ctx_of(&block, &walls, fluid.kernel(), p);
                let done = fluid.with_pending_force_field(|ff| {
                    // With ids the deposit takes the particles in id order (its own buckets).
                    let b = p.ids.is_none().then_some((&mut *buckets, nz));
                    let also = Also { check, buckets: b };
                    let (w, filled) = ctx.forces(spread, out, planes, u_nodes, true, also);
                    let w = w?;
                    Some((
                        w,
                        kernel::deposit(spread, planes, (by_id, filled), w, buckets, ff),
                    ))
                });
                let Some((_, to_walls)) = done else {
                    // A bad particle: the error of the checks in order (`out` partly written).
                    self.validate(fluid, p, sc)?;
                    // (Not reached: scan_ok fails only where validate does.)
                    return self.forces_whole(fluid, p, out, sc, true);
                };
                if to_walls != [0.0; 3] {
                    fluid.add_boundary_momentum(to_walls);
                }
                // The next LB step computes most of the next velocities (Fluid::step).
                sc.velocities.lend(fluid);
                return Ok(());
            }
            let fl: &Fluid = fluid;
            let b = p.ids.is_none().then_some((&mut *buckets, nz));
            let ctx = self.ctx(fl, p);
            let also = Also { check, buckets: b };
            let (w, filled) = fl.in_pool(|| ctx.forces(spread, out, planes, u_nodes, true, also));
            let Some(w) = w else {
                self.validate(fluid, p, sc)?;
                return self.forces_whole(fluid, p, out, sc, true);
            };
            (w, filled)
        } else {
            if !checked {
                self.validate(fluid, p, sc)?;
            }
            let fl: &Fluid = fluid;
            sc.needed.resize(8 * n, 0);
            let (spread, needed) = (&mut sc.spread, &mut sc.needed);
            fl.in_pool(|| self.ctx(fl, p).stencils(spread, needed));
            sc.velocities.at(fluid, &sc.needed);
            let fl: &Fluid = fluid;
            let u_nodes = sc.velocities.values();
            let (spread, planes) = (&mut sc.spread, &mut sc.planes);
            let ctx = self.ctx(fl, p);
            let also = Also::default();
            let (w, _) = fl.in_pool(|| ctx.forces(spread, out, planes, u_nodes, false, also));
            (w.expect("no check"), false)
        };
        // −F Δt onto the same nodes with the same weights (lattice momentum), in an order
        // independent of the particle order and the thread count (kernel.rs); the boundary
        // corners' share goes to the walls (counted by the fluid).
        let by_id = p.ids.map(|_| sc.by_id.as_slice());
        let Scratch {
            spread,
            planes,
            buckets,
            ..
        } = sc;
        let to_walls = fluid.with_pending_force_field(|ff| {
            kernel::deposit(spread, planes, (by_id, filled), any_walls, buckets, ff)
        });
        if to_walls != [0.0; 3] {
            fluid.add_boundary_momentum(to_walls);
        }
        if dense {
            // The next LB step computes most of the next velocities (Fluid::step).
            sc.velocities.lend(fluid);
        }
        Ok(())
    }

    /// What the per-particle work of [`Coupling::forces`] reads.
    fn ctx<'a>(&self, fl: &'a Fluid, p: Particles<'a>) -> Ctx<'a> {
        self.ctx_of(fl.block(), fl.walls(), fl.kernel(), p)
    }

    /// [`Coupling::ctx`] of a fluid's block, walls and kernel variant.
    fn ctx_of<'a>(
        &self,
        block: &'a Block,
        walls: &'a Walls,
        kernel: KernelVariant,
        p: Particles<'a>,
    ) -> Ctx<'a> {
        Ctx {
            block,
            walls,
            p,
            agrid: self.agrid,
            u_scale: self.u_from_lattice,
            p_scale: self.p_to_lattice,
            dt: self.params.dt,
            kt: self.kt,
            friction: self.params.friction,
            noise: self.params.noise,
            seed: self.params.seed,
            md_step: self.md_step,
            kernel,
            periodic: (0..3).all(|a| !walls.walled(a)) && walls.solid.is_empty(),
            amplitude: kernel::noise_amplitude(self.kt, self.params.friction, self.params.dt),
            split: None,
        }
    }

    /// The fluid velocity u(r) (MD units) that a particle at each of `positions` sees in this
    /// MD step, the u of F = −Γ(v − u(r)) + ξ: the interpolated node velocities
    /// (j + (f_body + f_last)/2)/ρ, with the wall velocity next to walls. It differs from
    /// [`Fluid::velocity_field`] (which uses the coming step's force, docs/physics.md §4).
    pub fn fluid_velocity(
        &self,
        fluid: &mut Fluid,
        positions: &[[f64; 3]],
    ) -> Result<Vec<[f64; 3]>> {
        not_split(fluid, "fluid_velocity")?;
        self.check_positions(fluid, positions)?;
        let block = fluid.block().clone();
        let a = self.agrid;
        let stencils: Vec<Stencil> = positions
            .iter()
            .map(|r| stencil(&block, fluid.walls(), [r[0] / a, r[1] / a, r[2] / a]))
            .collect();
        let mut guard = self.scratch.lock().unwrap_or_else(|e| e.into_inner());
        let u_nodes = guard.velocities.all(fluid);
        Ok(stencils
            .iter()
            .map(|st| interpolate(st, u_nodes).map(|u| u * self.u_from_lattice))
            .collect())
    }

    /// Positions finite and between the walls.
    fn check_positions(&self, fluid: &Fluid, positions: &[[f64; 3]]) -> Result<()> {
        if let Some(i) = positions
            .iter()
            .position(|r| r.iter().any(|x| !x.is_finite()))
        {
            return Err(Error::param(
                format!("positions[{i}]"),
                format!("{:?}", positions[i]),
                "must be finite",
            ));
        }
        self.check_inside_walls(fluid, positions)
    }

    /// On an axis with walls, particles must lie between them (0 ≤ r ≤ L).
    fn check_inside_walls(&self, fluid: &Fluid, positions: &[[f64; 3]]) -> Result<()> {
        let walls = fluid.walls();
        let shape = fluid.block().global;
        for a in (0..3).filter(|&a| walls.walled(a)) {
            let l = shape[a] as f64 * self.agrid;
            if let Some(i) = positions.iter().position(|r| !(0.0..=l).contains(&r[a])) {
                let axis = ["x", "y", "z"][a];
                return Err(Error::param(
                    format!("particle {i} position {axis}"),
                    positions[i][a],
                    format!(
                        "must lie between the walls, 0 <= {axis} <= {l} (confine the particles \
                         with a reflecting wall in the MD)"
                    ),
                ));
            }
        }
        Ok(())
    }

    /// Check per-particle frictions as [`Coupling::forces`] will (finite, > 0, Γτ/ρa³ ≤ 2).
    pub fn check_frictions(&self, friction: &[f64]) -> Result<()> {
        for (i, &g) in friction.iter().enumerate() {
            check_friction(&format!("friction[{i}]"), g, self.tau, self.rho_node)?;
        }
        Ok(())
    }

    /// The largest per-node coupling load L_c = Σ_i w_ic Γ_i τ/(ρa³) of particles at
    /// `positions` (MD units, as [`Coupling::forces`] takes them; `friction` per particle or
    /// the coupling's Γ). With all particles fixed, the explicit coupling relaxes the node
    /// velocities by the matrix (τ/ρa³) Σ_i Γ_i w_i w_iᵀ per LB step, which is unstable when an
    /// eigenvalue exceeds 2; L_c is its row sum, so max L_c bounds the largest eigenvalue
    /// (Gershgorin) and equals it for particles sharing one node. One particle on a node gives
    /// Γτ/(ρa³), the per-particle limit [`FRICTION_REFUSE`].
    pub fn node_load(
        &self,
        fluid: &Fluid,
        positions: &[[f64; 3]],
        friction: Option<&[f64]>,
    ) -> Result<NodeLoad> {
        if let Some(g) = friction {
            if g.len() != positions.len() {
                return Err(Error::param(
                    "friction",
                    format!("length {}", g.len()),
                    format!("must equal the number of positions {}", positions.len()),
                ));
            }
        }
        self.check_positions(fluid, positions)?;
        // A split fluid: the whole lattice (positions anywhere in the box) with its walls; its
        // solid nodes are known only block by block.
        let whole;
        let (block, walls) = if fluid.subdomain().is_split() {
            let w = fluid.walls();
            if w.solid.iter().any(|&s| s) || !w.ghost_solid.is_empty() {
                not_split(fluid, "node_load with solid nodes")?;
            }
            let g = fluid.block().global;
            whole = (
                crate::lattice::Block {
                    global: g,
                    offset: [0; 3],
                    shape: g,
                },
                crate::fluid::boundaries::Walls {
                    faces: w.faces,
                    solid: Vec::new(),
                    ghost_solid: Vec::new(),
                },
            );
            (&whole.0, &whole.1)
        } else {
            (fluid.block(), fluid.walls())
        };
        let a = self.agrid;
        let mut load = vec![0.0; block.len()];
        let mut count = vec![0u32; block.len()];
        for (i, r) in positions.iter().enumerate() {
            let g = friction.map_or(self.params.friction, |f| f[i]);
            let st = stencil(block, walls, [r[0] / a, r[1] / a, r[2] / a]);
            for c in 0..8 {
                if st.weights[c] > 0.0 {
                    load[st.nodes[c]] += st.weights[c] * g * self.tau / self.rho_node;
                    count[st.nodes[c]] += 1;
                }
            }
        }
        let (node, &max) = load
            .iter()
            .enumerate()
            .max_by(|x, y| x.1.total_cmp(y.1))
            .unwrap_or((0, &0.0));
        let xyz = block.coords(node);
        Ok(NodeLoad {
            max,
            node: std::array::from_fn(|k| xyz[k] + block.offset[k]),
            particles: count.get(node).map_or(0, |&c| c as usize),
        })
    }

    /// (MD steps done, MD steps since the last LB step): the state a checkpoint keeps.
    pub(crate) fn counters(&self) -> (u64, u64) {
        (self.md_step, self.substep)
    }

    pub(crate) fn set_counters(&mut self, md_step: u64, substep: u64) {
        self.md_step = md_step;
        self.substep = substep;
    }

    /// Close an MD step: after every k-th call the fluid advances one LB step (returns true).
    pub fn end_step(&mut self, fluid: &mut Fluid) -> Result<bool> {
        self.md_step += 1;
        self.substep += 1;
        if self.substep == self.k {
            self.substep = 0;
            fluid.step()?;
            Ok(true)
        } else {
            Ok(false)
        }
    }
}
