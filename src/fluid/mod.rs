//! The fluctuating D3Q19 fluid: state, the fused stream–collide step, walls and initial states.
//!
//! Storage: post-collision populations n*(x, t−1) as a structure of arrays of x-rows, the 19
//! direction rows of one (y, z) side by side: index ((z·ny + y)·19 + i)·sx + XPAD + x, where a
//! stored row of sx ≥ nx + XPAD + 1 values (whole cache lines of a cache-line-aligned grid)
//! holds the nodes at XPAD..XPAD + nx and their periodic images in the x ghosts XPAD − 1 and
//! XPAD + nx, refreshed as each row is written. A fluid split over subdomains stores one ghost
//! row per plane and one ghost plane on each split axis as well (y and z above count from
//! them), and its x ghosts hold the x neighbour's values (`halo.rs`). A step writes one
//! contiguous block per row and reads nine neighbouring blocks, few enough streams for the
//! hardware prefetchers. A step pulls
//! n_i(x, t) = n*_i(x − c_i, t−1) row by row: rows away from walls read their sources in place
//! (the x ghosts make every direction one plain offset load: no gathers, no wrap, no copies),
//! rows next to a wall or solid are gathered into a buffer and their bounced links patched from
//! a precomputed table; the row is collided a batch of nodes at a time and written to the other
//! grid. z-planes are independent, so rayon splits them over threads; the random numbers depend
//! only on (seed, step, global node), so the result is bitwise the same for any
//! split. Traffic: 19 doubles read + 19 written = 304 B per node update.
//!
//! Precision ([`Precision`]): an f64 grid stores n_i; an f32 grid stores δ_i = n_i − w_i ρ₀
//! ([`simd::Store`]), 152 B per node update. The kernels are monomorphised per storage type
//! (no per-load branch); an f32 grid is collided in f32 arithmetic on δ (twice the lanes per
//! register: `collision::collide_from` with ρ₀, the f32 batches of [`simd::Batch`]), noise
//! and forces rounded to f32 per value; the row statistics stay f64. Rows next to walls are
//! gathered in the storage type (δ for f32).

pub mod boundaries;
pub mod collision;
mod force;
mod halo;
pub mod modes;
pub mod observables;
mod overlap;
pub mod params;
pub mod simd;
mod state;
mod velocities;

use rayon::prelude::*;

use crate::comm::{self, Serial, Transport};
use crate::error::{Error, Result};
use crate::lattice::d3q19::{C, CS2, OPP, Q, W};
use crate::lattice::subdomain::Subdomain;
use crate::lattice::{memory, Block};
use crate::rng::{self, Stream};
use boundaries::{Face, LinkTable, Source, Walls};
use collision::{Relaxation, NOISY};
pub use force::ForceField;
pub use params::{FluidParams, GhostModes, LatticeParams, Precision};
use simd::{Batch, KernelVariant, Real, Store, LANES};
pub(crate) use state::FluidState;
pub(crate) use velocities::LentVelocities;
use velocities::{VelocityScratch, VelocitySource};

/// A fluctuating lattice Boltzmann fluid on one block (subdomain) of a periodic lattice.
pub struct Fluid {
    params: FluidParams,
    lp: LatticeParams,
    rel: Relaxation,
    /// The block this fluid owns and its neighbours (the whole lattice unless split).
    sub: Subdomain,
    /// Ghost layers per axis: 1 where the lattice is split (neighbours' boundary populations,
    /// see `halo`), 0 where the block owns the whole periodic axis (its wrap).
    halo: [usize; 3],
    /// Stored rows per z-plane (ny and the y ghost rows).
    rows_s: usize,
    /// How this subdomain talks to the others ([`Serial`] for one block).
    comm: Box<dyn Transport>,
    /// Whether the ghost layers hold the neighbours' current populations.
    ghosts: halo::Ghosts,
    /// Stored indices of ghosts written since the last exchange (returned to their owners).
    ghost_writes: std::collections::HashSet<usize>,
    /// Post-collision populations of the last step (layout in the module docs).
    f: Grid,
    /// The other grid, written by the next step.
    f_next: Grid,
    /// Stride of one direction row: [`XPAD`] + nx + ghost, rounded up to a cache line.
    sx: usize,
    /// Extra per-node force for the next step (lattice momentum) over the block and its ghost
    /// layer (the step reads the owned nodes); allocated on first use (particle coupling),
    /// cleared by every step.
    force_field: Option<ForceField>,
    walls: Walls,
    links: LinkTable,
    /// A velocity buffer lent to the next step ([`Fluid::lend_velocities`]).
    velocity_out: LentVelocities,
    /// Changes whenever the populations change ([`Fluid::version`]).
    version: u64,
    /// The per-node forces applied by the last step that had any (same layout as
    /// `force_field`; [`Fluid::applied_force`]).
    last_force_field: Option<ForceField>,
    /// Momentum (lattice units) the walls and solids have received since the fluid was made:
    /// by bounce-back, and from particles coupled next to them (the boundary corners of the
    /// coupling stencil). Fluid + particles + this is conserved.
    boundary_momentum: [f64; 3],
    steps_done: u64,
    pool: Option<rayon::ThreadPool>,
    warnings: Vec<String>,
    stability: StabilityMonitor,
    /// Compiled version of the row kernel, chosen at creation (see [`simd::KernelVariant`]).
    kernel: KernelVariant,
    /// Whether the step writes its grid with streaming stores (see [`streaming_stores`]).
    stream_stores: bool,
    /// Overlap the ghost exchange of a split fluid with its interior update (`overlap`);
    /// [`OVERLAP_ENV`]`=0` turns it off, to measure what it saves.
    overlap: bool,
}

/// A new [`Fluid::version`]: one counter for every fluid of the process, so that a value is
/// never taken twice.
fn next_version() -> u64 {
    static VERSION: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(1);
    VERSION.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
}

/// Offset of node x = 0 in a stored direction row; the periodic images (ghosts) of x = nx − 1
/// and x = 0 sit at XPAD − 1 and XPAD + nx. Four values, so that with a row stride that is a
/// multiple of four every batch of four nodes starts on 32 bytes (aligned vector stores).
pub(crate) const XPAD: usize = 4;

/// A grid of populations in its storage precision (see [`simd::Store`]).
enum Grid {
    F64(memory::AlignedBuf<f64>),
    F32(memory::AlignedBuf<f32>),
}

impl Default for Grid {
    fn default() -> Self {
        Grid::F64(Default::default())
    }
}

impl Grid {
    /// Population n at storage index k, whose rest value w_i ρ₀ is `rest`.
    #[inline]
    fn get(&self, k: usize, rest: f64) -> f64 {
        match self {
            Grid::F64(g) => g[k],
            Grid::F32(g) => f32::get(g[k], rest),
        }
    }

    /// Store population n at storage index k.
    #[inline]
    fn set(&mut self, k: usize, n: f64, rest: f64) {
        match self {
            Grid::F64(g) => g[k] = n,
            Grid::F32(g) => g[k] = f32::put(n, rest),
        }
    }

    /// The stored value at k exactly, as f64 (n, or δ for f32), for checkpoints.
    fn raw(&self, k: usize) -> f64 {
        match self {
            Grid::F64(g) => g[k],
            Grid::F32(g) => g[k] as f64,
        }
    }

    /// Set the stored value at k from [`Grid::raw`].
    fn set_raw(&mut self, k: usize, v: f64) {
        match self {
            Grid::F64(g) => g[k] = v,
            Grid::F32(g) => g[k] = v as f32,
        }
    }
}

/// Scratch space for one row, reused across rows of a thread.
struct RowScratch<S: Store> {
    /// Gathered stored values of a row next to a wall (direction-major, nx each).
    n: Vec<S>,
    noise: Vec<f64>,
    zero_force: Vec<f64>,
    diag: Vec<f64>,
    /// The collided row, written to the grid in one streaming pass (cache-line aligned).
    out: memory::AlignedBuf<S>,
}

impl<S: Store> RowScratch<S> {
    fn new(nx: usize, sx: usize) -> Self {
        RowScratch {
            n: vec![S::put(0.0, 0.0); Q * nx],
            noise: vec![0.0; NOISY * nx],
            zero_force: vec![0.0; 3 * nx],
            diag: vec![0.0; 2 * nx],
            out: memory::try_aligned(
                Q * sx,
                S::put(0.0, 0.0),
                "nx",
                &nx.to_string(),
                "a row buffer",
            )
            .expect("a row buffer is small"),
        }
    }
}

/// `[f(i₀), f(i₁), …]` as an array literal, so that the values stay in registers (an index
/// loop over a stack array defeats that).
macro_rules! indexed {
    ($f:expr; $($i:literal)*) => {
        [$($f($i)),*]
    };
}

/// [`indexed!`] over the 19 directions.
macro_rules! per_direction {
    ($f:expr) => {
        indexed!($f; 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18)
    };
}

/// [`indexed!`] over the NOISY = 15 thermalised modes.
macro_rules! per_noisy_mode {
    ($f:expr) => {
        indexed!($f; 0 1 2 3 4 5 6 7 8 9 10 11 12 13 14)
    };
}

/// Extremes and sums seen in one step, for the stability check (lattice units).
#[derive(Clone, Copy, Debug)]
struct StepStats {
    min_rho: f64,
    max_u2: f64,
    /// Largest node kinetic energy ρu² (twice the energy).
    max_e: f64,
    /// Σ ρu² over the nodes.
    sum_e: f64,
    finite: bool,
    /// Momentum the walls and solids received by bounce-back in this step (lattice units).
    wall: [f64; 3],
}

impl StepStats {
    const START: StepStats = StepStats {
        min_rho: f64::INFINITY,
        max_u2: 0.0,
        max_e: 0.0,
        sum_e: 0.0,
        finite: true,
        wall: [0.0; 3],
    };
    /// Merge `o` into `self`; sums depend on the order, so callers merge in plane order.
    fn merge(self, o: StepStats) -> StepStats {
        StepStats {
            min_rho: self.min_rho.min(o.min_rho),
            max_u2: self.max_u2.max(o.max_u2),
            max_e: self.max_e.max(o.max_e),
            sum_e: self.sum_e + o.sum_e,
            finite: self.finite && o.finite,
            wall: std::array::from_fn(|a| self.wall[a] + o.wall[a]),
        }
    }
}

/// Steps over which a steadily growing peak kinetic energy counts as a divergence.
const GROWTH_WINDOW: usize = 8;
/// Growth of the peak kinetic energy over [`GROWTH_WINDOW`] steps that counts as divergence.
const GROWTH_FACTOR: f64 = 8.0;
/// A node with ρu² above ρ̄c_s² + this many k_BT is no thermal fluctuation: for a Gaussian
/// momentum ρu²/k_BT is χ² with 3 degrees of freedom, P(χ²₃ > 100) ≈ 2e-21 per node and step.
const THERMAL_BOUND: f64 = 100.0;

/// What the stability check remembers between steps: the peak ρu² of the last steps.
#[derive(Clone, Debug, Default)]
struct StabilityMonitor {
    peaks: std::collections::VecDeque<f64>,
}

/// The state of one node as a step collided it, for error messages.
#[derive(Clone, Copy, Debug)]
struct NodeReport {
    xyz: [usize; 3],
    rho: f64,
    u: [f64; 3],
}

impl NodeReport {
    fn speed(&self) -> f64 {
        (self.u[0] * self.u[0] + self.u[1] * self.u[1] + self.u[2] * self.u[2]).sqrt()
    }
}

impl std::fmt::Display for NodeReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let [x, y, z] = self.xyz;
        let [ux, uy, uz] = self.u;
        write!(
            f,
            "node ({x}, {y}, {z}) (density {:.3e}, velocity ({ux:.3e}, {uy:.3e}, {uz:.3e}))",
            self.rho
        )
    }
}

/// The nodes a failed stability check points at.
#[derive(Clone, Copy, Debug, Default)]
struct Culprits {
    /// First node (x fastest) whose density or velocity is not finite.
    non_finite: Option<NodeReport>,
    lowest_density: Option<NodeReport>,
    fastest: Option<NodeReport>,
}

impl Fluid {
    /// A fluid at rest with uniform density, periodic in all directions.
    pub fn new(params: FluidParams) -> Result<Self> {
        let sub = Subdomain::whole(params.shape)?;
        Self::new_subdomain(params, sub, Box::new(Serial))
    }

    /// The part `sub` of a fluid of global shape `params.shape` split into subdomains, one per
    /// rank of `comm` (rank `sub.rank`). Every rank makes its own with the same parameters; from
    /// then on the steps (and [`Fluid::set_solid`], [`Fluid::set_equilibrium`], node velocities)
    /// are collective. The run is bitwise that of one block: the random numbers are keyed by
    /// the global node, walls lie on the global box faces.
    pub fn new_subdomain(
        params: FluidParams,
        sub: Subdomain,
        comm: Box<dyn Transport>,
    ) -> Result<Self> {
        if sub.block.global != params.shape {
            return Err(Error::param(
                "subdomain",
                format!("{:?}", sub.block.global),
                format!("must be part of the fluid's shape {:?}", params.shape),
            ));
        }
        let ranks: usize = sub.parts.iter().product();
        if comm.size() != ranks || comm.rank() != sub.rank {
            return Err(Error::param(
                "communicator",
                format!("rank {} of {}", comm.rank(), comm.size()),
                format!("must be rank {} of {ranks} (the subdomains)", sub.rank),
            ));
        }
        let block = sub.block.clone();
        let halo: [usize; 3] = std::array::from_fn(|a| usize::from(sub.split(a)));
        let (lp, mut warnings) = params.to_lattice()?;
        let rel = Relaxation::new(&lp);
        let kernel = KernelVariant::from_env()?;
        // Two grids of Q populations per node (and the x ghosts), allocated fallibly: a legal
        // but huge shape is an error.
        let [nx, ny, nz] = block.shape;
        let bytes = params.precision.bytes();
        // Rows of whole cache lines.
        let per_line = 64 / bytes;
        let sx = (XPAD + nx + 1).div_ceil(per_line) * per_line;
        // Stored rows per plane and planes, ghosts included.
        let (rows_s, planes_s) = (ny + 2 * halo[1], nz + 2 * halo[2]);
        let len = Q * sx * rows_s * planes_s;
        let shape = format!("{:?}", block.shape);
        let what = format!(
            "the populations ({} nodes x {} B and x ghosts)",
            block.len(),
            2 * Q * bytes
        );
        memory::check_bytes("shape", &shape, 2 * bytes as u128 * len as u128, &what)?;
        let grid = "one grid of populations";
        let (f, f_next) = match params.precision {
            Precision::F64 => {
                let mut f = memory::try_aligned(len, 0.0, "shape", &shape, grid)?;
                // Rest state: n*_i = w_i ρ in every x-row of every direction (ghosts included).
                for (b, chunk) in f.chunks_exact_mut(sx).enumerate() {
                    chunk.fill(W[b % Q] * lp.rho);
                }
                let mut f_next = memory::try_aligned(len, 0.0, "shape", &shape, grid)?;
                f_next.copy_from_slice(&f);
                (Grid::F64(f), Grid::F64(f_next))
            }
            // Rest state: δ = 0.
            Precision::F32 => (
                Grid::F32(memory::try_aligned(len, 0.0f32, "shape", &shape, grid)?),
                Grid::F32(memory::try_aligned(len, 0.0f32, "shape", &shape, grid)?),
            ),
        };
        let walls = Walls::default();
        let links = walls.build_links(&sub, lp.rho);
        let mut fluid = Fluid {
            params,
            lp,
            rel,
            sub,
            halo,
            rows_s,
            comm,
            // The rest state everywhere, ghosts included.
            ghosts: halo::Ghosts::Fresh,
            ghost_writes: Default::default(),
            f_next,
            f,
            sx,
            force_field: None,
            walls,
            links,
            velocity_out: LentVelocities::None,
            version: next_version(),
            last_force_field: None,
            boundary_momentum: [0.0; 3],
            steps_done: 0,
            pool: None,
            warnings: Vec::new(),
            stability: StabilityMonitor::default(),
            kernel,
            stream_stores: streaming_stores(len * bytes),
            overlap: overlap_from_env()?,
        };
        warnings.extend(fluid.check_flow()?);
        fluid.warnings = warnings;
        Ok(fluid)
    }

    /// The parameters the fluid was built with (MD units).
    pub fn params(&self) -> &FluidParams {
        &self.params
    }

    /// Derived lattice-unit constants.
    pub fn lattice(&self) -> &LatticeParams {
        &self.lp
    }

    /// The block this fluid covers.
    pub fn block(&self) -> &Block {
        &self.sub.block
    }

    /// The subdomain this fluid covers (the whole lattice unless split).
    pub fn subdomain(&self) -> &Subdomain {
        &self.sub
    }

    /// How this subdomain talks to the others (the coupling uses it too).
    pub(crate) fn comm(&self) -> &dyn Transport {
        &*self.comm
    }

    /// Shape (nx, ny, nz).
    pub fn shape(&self) -> [usize; 3] {
        self.sub.block.shape
    }

    /// Number of LB steps done so far.
    pub fn steps_done(&self) -> u64 {
        self.steps_done
    }

    /// Warnings about parameters that work but lose accuracy.
    pub fn warnings(&self) -> &[String] {
        &self.warnings
    }

    /// The solid geometry.
    pub fn walls(&self) -> &Walls {
        &self.walls
    }

    /// The compiled kernel variant the steps run.
    pub fn kernel(&self) -> KernelVariant {
        self.kernel
    }

    /// Run the steps with kernel variant `k` (for tests and benchmarks: all variants give
    /// bitwise the same result); refused if this CPU lacks it.
    #[doc(hidden)]
    pub fn set_kernel(&mut self, k: KernelVariant) -> Result<()> {
        self.kernel = KernelVariant::parse(k.name(), "kernel")?;
        Ok(())
    }

    /// Whether a split fluid overlaps its ghost exchange with the update of its interior
    /// (docs/physics.md §9; on by default, [`OVERLAP_ENV`]`=0` turns it off for new fluids).
    /// The populations are bitwise the same either way; off, the exchange follows the step.
    pub fn set_overlap(&mut self, on: bool) {
        self.overlap = on;
    }

    /// Run steps on a private pool of `threads` threads (0 = rayon's global pool).
    pub fn set_threads(&mut self, threads: usize) -> Result<()> {
        self.pool = if threads == 0 {
            None
        } else {
            Some(
                rayon::ThreadPoolBuilder::new()
                    .num_threads(threads)
                    .build()
                    .map_err(|e| Error::param("threads", threads, format!("{e}")))?,
            )
        };
        Ok(())
    }

    /// Make `face` a no-slip wall moving with `velocity` (MD units, tangential). The opposite
    /// face of the same axis becomes a wall at rest unless it is given its own velocity.
    pub fn add_wall(&mut self, face: Face, velocity: [f64; 3]) -> Result<()> {
        let a = face.axis();
        if velocity[a] != 0.0 || velocity.iter().any(|v| !v.is_finite()) {
            return Err(Error::param(
                format!("wall {} velocity", face.name()),
                format!("{velocity:?}"),
                "must be finite and tangential to the wall (zero normal component)",
            ));
        }
        let u = self.lp.units;
        self.walls.faces[face as usize] = Some(velocity.map(|v| u.velocity_to_lattice(v)));
        self.rebuild_geometry()
    }

    /// Mark solid nodes (`mask[node]` with the local linear index x + nx (y + ny z)); their
    /// surfaces are stationary halfway bounce-back walls. An empty mask removes all solids.
    pub fn set_solid(&mut self, mask: Vec<bool>) -> Result<()> {
        let len = if !mask.is_empty() && mask.len() != self.sub.block.len() {
            Err(Error::param(
                "solid mask length",
                mask.len(),
                format!("must equal the number of nodes {}", self.sub.block.len()),
            ))
        } else {
            Ok(())
        };
        // Of a split fluid: every rank fails if one does, and the fluid is all solid only if
        // every block is.
        let own = match mask.is_empty() {
            true => self.sub.block.len(),
            false => mask.iter().filter(|&&s| !s).count(),
        };
        let mut fluid_nodes = [own as f64];
        if self.sub.is_split() {
            comm::agree(&*self.comm, len)?;
            self.comm.all_reduce(&mut fluid_nodes, comm::Reduce::Sum)?;
        } else {
            len?;
        }
        if !mask.is_empty() && fluid_nodes[0] == 0.0 {
            return Err(Error::param(
                "solid mask",
                "all nodes solid",
                "needs at least one fluid node",
            ));
        }
        // Nodes that turn solid lose their fluid; nodes that turn fluid start from the near-rest
        // populations solid nodes carry (rest equilibrium plus one step of noise).
        self.walls.solid = mask;
        // The neighbours' solid nodes next to this block, for the links that cross into them.
        self.walls.ghost_solid = halo::ghost_mask(&self.sub, &*self.comm, &self.walls.solid)?;
        self.rebuild_geometry()
    }

    fn rebuild_geometry(&mut self) -> Result<()> {
        self.version = next_version();
        self.links = self.walls.build_links(&self.sub, self.lp.rho);
        let w = self.check_flow()?;
        self.warnings.extend(w);
        Ok(())
    }

    /// Mach-number checks of the flows the set-up drives: moving walls, and the Poiseuille flow
    /// u_max = f H²/(8 ρ ν) that a body force drives between walls a distance H apart.
    fn check_flow(&self) -> Result<Vec<String>> {
        let mut warnings = Vec::new();
        let cs = CS2.sqrt();
        let mut report = |what: String, ma: f64| -> Result<()> {
            if ma > params::MACH_REFUSE {
                Err(Error::param(
                    what,
                    format!("Mach number {ma:.3}"),
                    format!("flows must stay below Mach {}", params::MACH_REFUSE),
                ))
            } else {
                if ma > params::MACH_WARN {
                    warnings.push(format!(
                        "{what}: Mach number {ma:.3} > {}: compressibility errors ~ Ma^2",
                        params::MACH_WARN
                    ));
                }
                Ok(())
            }
        };
        for face in Face::ALL {
            if let Some(u) = self.walls.faces[face as usize] {
                let s = (u[0] * u[0] + u[1] * u[1] + u[2] * u[2]).sqrt();
                report(format!("wall {} velocity", face.name()), s / cs)?;
            }
        }
        let f = self.lp.force;
        let fmag = (f[0] * f[0] + f[1] * f[1] + f[2] * f[2]).sqrt();
        if fmag > 0.0 {
            let mut bounded = !self.walls.solid.is_empty();
            for a in 0..3 {
                if self.walls.walled(a) {
                    let h = self.sub.block.global[a] as f64;
                    let f_perp = (fmag * fmag - f[a] * f[a]).max(0.0).sqrt();
                    let u_max = f_perp * h * h / (8.0 * self.lp.rho * self.lp.nu);
                    report("force_density".to_string(), u_max / cs)?;
                    bounded |= f[a] == 0.0;
                }
            }
            if !bounded {
                warnings.push(
                    "force_density with no wall or solid to balance it accelerates the fluid \
                     without bound; the run stops when the flow reaches Mach 1"
                        .to_string(),
                );
            }
        }
        Ok(warnings)
    }

    /// Stored values per z-plane (its y ghost rows included).
    #[inline]
    fn plane_len(&self) -> usize {
        Q * self.sx * self.rows_s
    }

    /// Storage index of population i of local node (x, y, z) (layout in the module docs).
    #[inline]
    fn idx(&self, x: usize, y: usize, z: usize, i: usize) -> usize {
        let [_, hy, hz] = self.halo;
        (((z + hz) * self.rows_s + y + hy) * Q + i) * self.sx + XPAD + x
    }

    /// Storage index of population i of local node `p`, which may lie one node outside the
    /// block along a split axis (a ghost).
    #[inline]
    fn idx_at(&self, p: [isize; 3], i: usize) -> usize {
        let [_, hy, hz] = self.halo.map(|h| h as isize);
        let (rows, sx) = (self.rows_s as isize, self.sx as isize);
        ((((p[2] + hz) * rows + p[1] + hy) * Q as isize + i as isize) * sx + XPAD as isize + p[0])
            as usize
    }

    /// Write population i of local node `p` (possibly a ghost, see [`Fluid::idx_at`]) of the
    /// current grid, and its periodic image if the block owns the x axis.
    fn set_f(&mut self, p: [isize; 3], i: usize, v: f64) {
        let k = self.idx_at(p, i);
        let n = self.sub.block.shape.map(|n| n as isize);
        // The node and, on an owned x axis, its periodic images.
        let nx = n[0] as usize;
        let own_x = self.halo[0] == 0;
        let at = [
            Some(k),
            (own_x && p[0] == n[0] - 1).then(|| k - nx),
            (own_x && p[0] == 0).then(|| k + nx),
        ];
        let at = at.into_iter().flatten();
        let rest = self.rest(i);
        for k in at.clone() {
            self.f.set(k, v, rest);
        }
        if self.sub.is_split() {
            // Another subdomain's population (a ghost) is handed to it, and the neighbours'
            // copies of ours are refreshed, before the next step reads them (`halo`).
            let ghost = (0..3).any(|a| p[a] < 0 || p[a] >= n[a]);
            if ghost {
                self.ghost_writes.extend(at);
            }
            self.ghosts = self.ghosts.max(if ghost {
                halo::Ghosts::Written
            } else {
                halo::Ghosts::Stale
            });
        }
    }

    /// The rest population w_i ρ₀ of direction i (lattice units).
    #[inline]
    fn rest(&self, i: usize) -> f64 {
        W[i] * self.lp.rho
    }

    /// Set the x ghosts of every direction row of `grid` to the periodic images.
    fn fill_ghosts(&self, grid: &mut Grid) {
        let (nx, sx) = (self.sub.block.shape[0], self.sx);
        match grid {
            Grid::F64(g) => g.chunks_exact_mut(sx).for_each(|r| fill_row_ghosts(r, nx)),
            Grid::F32(g) => g.chunks_exact_mut(sx).for_each(|r| fill_row_ghosts(r, nx)),
        }
    }

    /// The storage precision of the populations.
    pub fn precision(&self) -> Precision {
        self.params.precision
    }

    /// Pre-collision populations n_i(x, t) of local node (x, y, z).
    pub fn populations_at(&self, x: usize, y: usize, z: usize) -> [f64; Q] {
        let mut n = [0.0; Q];
        for (i, v) in n.iter_mut().enumerate() {
            *v = match self.walls.source(&self.sub, [x, y, z], i, self.lp.rho) {
                Source::Node(s) => self.f.get(self.idx_at(s, i), self.rest(i)),
                Source::Bounce(d) => self.f.get(self.idx(x, y, z, OPP[i]), self.rest(OPP[i])) + d,
            };
        }
        n
    }

    /// Set the pre-collision populations n_i(x, t) of local fluid node (x, y, z) (lattice
    /// units, mass per node). Writing to a solid node is refused.
    pub fn set_populations_at(&mut self, x: usize, y: usize, z: usize, n: &[f64; Q]) -> Result<()> {
        self.version = next_version();
        let node = self.sub.block.node(x, y, z);
        if self.walls.is_solid(node) {
            return Err(Error::param(
                "node",
                format!("({x}, {y}, {z})"),
                "is solid; only fluid nodes hold populations",
            ));
        }
        for (i, &v) in n.iter().enumerate() {
            match self.walls.source(&self.sub, [x, y, z], i, self.lp.rho) {
                Source::Node(s) => self.set_f(s, i, v),
                Source::Bounce(d) => self.set_f([x, y, z].map(|c| c as isize), OPP[i], v - d),
            }
        }
        Ok(())
    }

    /// Set every fluid node to the equilibrium of density ρ(x) and hydrodynamic velocity u(x)
    /// (MD units), given per node by `field(x, y, z) -> (density, velocity)`. The stored
    /// momentum is ρu − f/2, so that the reported velocity (j + f/2)/ρ is u (docs/physics.md §4).
    pub fn set_equilibrium<F>(&mut self, field: F) -> Result<()>
    where
        F: Fn(usize, usize, usize) -> (f64, [f64; 3]),
    {
        let r = self.set_equilibrium_here(field);
        if !self.sub.is_split() {
            return r;
        }
        // Every rank fails if one does; populations written into ghosts go to their owners.
        comm::agree(&*self.comm, r)?;
        self.refresh_ghosts()
    }

    /// [`Fluid::set_equilibrium`] of this block's nodes.
    fn set_equilibrium_here<F>(&mut self, field: F) -> Result<()>
    where
        F: Fn(usize, usize, usize) -> (f64, [f64; 3]),
    {
        let [nx, ny, nz] = self.sub.block.shape;
        let u = self.lp.units;
        for z in 0..nz {
            for y in 0..ny {
                for x in 0..nx {
                    if self.walls.is_solid(self.sub.block.node(x, y, z)) {
                        continue;
                    }
                    let (rho, vel) = field(x, y, z);
                    if !(rho.is_finite() && rho > 0.0) || vel.iter().any(|v| !v.is_finite()) {
                        return Err(Error::param(
                            format!("initial state at node ({x}, {y}, {z})"),
                            format!("density {rho}, velocity {vel:?}"),
                            "density must be > 0 and velocity finite",
                        ));
                    }
                    let rho_l = u.density_to_lattice(rho);
                    let ul = vel.map(|v| u.velocity_to_lattice(v));
                    let f = self.node_force(x, y, z);
                    let n = equilibrium_with_force(rho_l, ul, f);
                    self.set_populations_at(x, y, z, &n)?;
                }
            }
        }
        Ok(())
    }

    /// Force (lattice momentum) that node (x, y, z) receives in the next step.
    #[inline]
    pub(crate) fn node_force(&self, x: usize, y: usize, z: usize) -> [f64; 3] {
        let mut f = self.lp.force;
        if let Some(ff) = &self.force_field {
            for (fa, g) in f.iter_mut().zip(ff.at(x, y, z)) {
                *fa += g;
            }
        }
        f
    }

    /// A zero per-node force field over the block and its ghost layer.
    pub(crate) fn zero_force_field(&self) -> ForceField {
        ForceField::zeros(self.sub.block.shape, self.halo)
    }

    /// Add a force (MD units) to node (x, y, z) for the next step only; the particle coupling
    /// spreads its forces this way. Cleared by [`Fluid::step`].
    pub fn add_node_force(&mut self, x: usize, y: usize, z: usize, force: [f64; 3]) {
        let zero = self.force_field.is_none().then(|| self.zero_force_field());
        let u = self.lp.units;
        let ff = self
            .force_field
            .get_or_insert_with(|| zero.expect("made if none"));
        ff.add(x, y, z, force.map(|fa| u.force_to_lattice(fa)));
    }

    /// Total momentum (MD units) queued for the next step by [`Fluid::add_node_force`]; half of
    /// it is already counted in [`Fluid::total_momentum`] (docs/physics.md §4).
    pub fn pending_momentum(&self) -> [f64; 3] {
        let mut p = [0.0; 3];
        if let Some(ff) = &self.force_field {
            // The owned nodes, in storage order.
            let [nx, ny, nz] = self.sub.block.shape;
            for z in 0..nz {
                for (a, pa) in p.iter_mut().enumerate() {
                    for y in 0..ny {
                        let r = ff.row(y, z, a);
                        for v in &ff.as_slice()[r..r + nx] {
                            *pa += v;
                        }
                    }
                }
            }
        }
        p.map(|v| self.lp.units.momentum_from_lattice(v))
    }

    /// Momentum (MD units) the walls and solid nodes have taken up since the fluid was made
    /// (or loaded): by bounce-back of the fluid, and the share of the coupling forces that the
    /// stencil puts on boundary corners. Fluid + particles + this is conserved to round-off.
    pub fn boundary_momentum(&self) -> [f64; 3] {
        self.boundary_momentum
            .map(|v| self.lp.units.momentum_from_lattice(v))
    }

    /// Count momentum (lattice units) handed to the walls by the particle coupling.
    pub(crate) fn add_boundary_momentum(&mut self, p: [f64; 3]) {
        for a in 0..3 {
            self.boundary_momentum[a] += p[a];
        }
    }

    /// Momentum (MD units) queued for node (x, y, z) in the next step.
    pub fn pending_momentum_at(&self, x: usize, y: usize, z: usize) -> [f64; 3] {
        let f = self.node_force(x, y, z);
        std::array::from_fn(|a| self.lp.units.momentum_from_lattice(f[a] - self.lp.force[a]))
    }

    /// Advance by one LB step. On an instability the step is done but an [`Error::Unstable`]
    /// names the step, the cause and the node. Instabilities are: a non-finite density or
    /// velocity, a density ≤ 0, and a node faster than the speed of sound c_s whose speed is
    /// not thermal. Without noise every supersonic node counts; with noise a supersonic node
    /// counts only if (a) the mean kinetic energy beyond the thermal 3k_BT per node is
    /// supersonic (a deterministic flow above Mach 1), (b) its ρu² exceeds ρ̄c_s² +
    /// 100 k_BT (no thermal fluctuation: ρu²/k_BT is χ²₃), or (c) the peak ρu² grew in each of
    /// the last 8 steps, by 8× in all (a growing mode; thermal peaks are stationary).
    ///
    /// Given a velocity buffer (the particle coupling lends one after each full velocity pass,
    /// [`crate::coupling::NodeVelocities::lend`]), this step also computes most of the
    /// velocities of the populations it writes, while those are in cache: each thread steps one
    /// slab of planes and computes the velocities of the planes inside it once their neighbours
    /// are written; the lender's next pass does the slabs' first and last planes. Same values.
    pub fn step(&mut self) -> Result<()> {
        self.refresh_ghosts()?;
        // Not with x or y ghosts: those of the new grid are filled after the step.
        let fuse =
            matches!(self.velocity_out, LentVelocities::Lent { .. }) && self.halo[..2] == [0, 0];
        // A split fluid overlaps its exchange with the interior (`overlap`), unless the step
        // computes the lender's velocities (z splits only): then the fused pass saves more.
        let (stats, fused) = if self.sub.is_split() && !fuse && self.overlap {
            let stats = self.step_overlapped()?;
            std::mem::swap(&mut self.f, &mut self.f_next);
            self.ghosts = halo::Ghosts::Fresh;
            self.ghost_writes.clear();
            (stats, None)
        } else {
            let (stats, fused) = match self.pool.take() {
                Some(pool) => {
                    let s = pool.install(|| self.step_kernel(fuse));
                    self.pool = Some(pool);
                    s
                }
                None => self.step_kernel(fuse),
            };
            std::mem::swap(&mut self.f, &mut self.f_next);
            // The neighbours' new boundary populations, for the next step and the velocities.
            self.exchange_ghosts(false)?;
            (stats, fused)
        };
        let stats = self.reduce_stats(stats)?;
        self.version = next_version();
        if let Some((owner, u, slab)) = fused {
            let version = self.version;
            self.velocity_out = LentVelocities::Filled {
                owner,
                u,
                version,
                slab,
            };
        }
        self.add_boundary_momentum(stats.wall);
        if let Some(ff) = self.force_field.take() {
            let mut old = match self.last_force_field.replace(ff) {
                Some(old) => old,
                None => self.zero_force_field(),
            };
            old.clear();
            self.force_field = Some(old);
        }
        let step = self.steps_done;
        self.steps_done += 1;
        match self.stability_check(&stats) {
            None => Ok(()),
            Some(reason) => Err(Error::Unstable {
                step,
                reason: format!("LB step {step}: {reason}"),
            }),
        }
    }

    /// The cause of an instability seen in the step just done (see [`Fluid::step`]), if any.
    fn stability_check(&mut self, st: &StepStats) -> Option<String> {
        let peaks = &mut self.stability.peaks;
        if peaks.len() > GROWTH_WINDOW {
            peaks.pop_front();
        }
        peaks.push_back(st.max_e);
        let peaks = &self.stability.peaks;
        let cs = CS2.sqrt();
        if !st.finite || st.min_rho.is_nan() {
            let c = self.culprits();
            return Some(match (c.non_finite, c.fastest) {
                (Some(n), _) => {
                    let what = if !n.rho.is_finite() {
                        "the density became non-finite"
                    } else if n.u.iter().any(|v| !v.is_finite()) {
                        "the velocity became non-finite"
                    } else {
                        "the velocity overflowed"
                    };
                    format!("{what} at {n}")
                }
                // Every node finite but the sums overflowed.
                (None, Some(n)) => format!(
                    "the kinetic energy overflowed: fastest {n}, speed {:.3e} (lattice units)",
                    n.speed()
                ),
                (None, None) => "the populations became non-finite".to_string(),
            });
        }
        if st.min_rho <= 0.0 {
            let c = self.culprits();
            let n = c.lowest_density.expect("fluid has nodes");
            return Some(format!(
                "the density became non-positive at {n} (mean density {:.3e}, lattice units)",
                self.lp.rho
            ));
        }
        if st.max_u2 <= CS2 {
            return None;
        }
        let (kt, rho) = (self.lp.kt, self.lp.rho);
        let fastest = || {
            let n = self.culprits().fastest.expect("fluid has nodes");
            format!(
                "fastest {n}, speed {:.3} (lattice units) > speed of sound {cs:.3}",
                n.speed()
            )
        };
        if kt == 0.0 {
            return Some(format!(
                "flow faster than the speed of sound: {}",
                fastest()
            ));
        }
        let nodes: usize = self.sub.block.global.iter().product();
        let mean_e = st.sum_e / nodes as f64;
        if mean_e - 3.0 * kt > rho * CS2 {
            return Some(format!(
                "the mean flow is supersonic: the kinetic energy beyond the thermal 3kT per \
                 node gives a flow speed {:.3} (lattice units) > speed of sound {cs:.3}; {}",
                ((mean_e - 3.0 * kt) / rho).sqrt(),
                fastest()
            ));
        }
        if st.max_e > rho * CS2 + THERMAL_BOUND * kt {
            return Some(format!(
                "a node is faster than any thermal fluctuation (density * speed^2 = {:.3e} > \
                 mean density * c_s^2 + {THERMAL_BOUND} kT = {:.3e}): {}",
                st.max_e,
                rho * CS2 + THERMAL_BOUND * kt,
                fastest()
            ));
        }
        let grows = peaks.len() > GROWTH_WINDOW
            && peaks.iter().zip(peaks.iter().skip(1)).all(|(a, b)| b > a)
            && st.max_e > GROWTH_FACTOR * peaks[0];
        if grows {
            return Some(format!(
                "a growing instability: the peak density * speed^2 grew in each of the last \
                 {GROWTH_WINDOW} steps, {:.1} times in all; {}",
                st.max_e / peaks[0],
                fastest()
            ));
        }
        None
    }

    /// The nodes behind a failed stability check of the step just done, over the whole lattice:
    /// of a split fluid every rank names the same nodes (collective; every rank fails the same
    /// check, the verdict being reduced).
    fn culprits(&self) -> Culprits {
        let local = self.local_culprits();
        if !self.sub.is_split() {
            return local;
        }
        // A failing transport leaves this rank's own culprits.
        halo::reduce_culprits(&*self.comm, &self.sub.block, local).unwrap_or(local)
    }

    /// [`Fluid::culprits`] of this block, re-read from the populations that step collided (slow;
    /// only on failure).
    fn local_culprits(&self) -> Culprits {
        let [nx, ny, nz] = self.sub.block.shape;
        let mut buf = vec![0.0; Q * nx];
        let mut c = Culprits::default();
        let (mut lo, mut hi) = (f64::INFINITY, -1.0);
        for z in 0..nz {
            for y in 0..ny {
                self.gather_row(&self.f_next, y, z, &mut buf);
                for x in 0..nx {
                    let n: [f64; Q] = std::array::from_fn(|i| buf[i * nx + x]);
                    let m = modes::to_modes(&n);
                    let f = |a: usize| {
                        self.lp.force[a]
                            + self
                                .last_force_field
                                .as_ref()
                                .map_or(0.0, |ff| ff.at(x, y, z)[a])
                    };
                    let rho = m[0];
                    let u = std::array::from_fn(|a| (m[1 + a] + 0.5 * f(a)) / rho);
                    let o = self.sub.block.offset;
                    let r = NodeReport {
                        xyz: [x + o[0], y + o[1], z + o[2]],
                        rho,
                        u,
                    };
                    let u2 = u[0] * u[0] + u[1] * u[1] + u[2] * u[2];
                    if c.non_finite.is_none() && !(rho.is_finite() && u2.is_finite()) {
                        c.non_finite = Some(r);
                    }
                    if rho < lo {
                        lo = rho;
                        c.lowest_density = Some(r);
                    }
                    if u2 > hi {
                        hi = u2;
                        c.fastest = Some(r);
                    }
                }
            }
        }
        c
    }

    /// Advance by `n` steps, stopping at the first error.
    pub fn run(&mut self, n: u64) -> Result<()> {
        for _ in 0..n {
            self.step()?;
        }
        Ok(())
    }

    /// Gather the pre-collision populations of row (y, z) into `buf` (direction-major, nx per
    /// direction): periodic pull, then bounced links patched, solid nodes set to rest.
    fn gather_row(&self, src: &Grid, y: usize, z: usize, buf: &mut [f64]) {
        match src {
            Grid::F64(g) => self.gather_row_in((g, 0), y, z, buf),
            Grid::F32(g) => self.gather_row_in((g, 0), y, z, buf),
        }
    }

    /// [`Fluid::gather_row`] from a grid of storage type S, or the part of one: `(src, base)`
    /// holds the stored values from index `base` of the grid on.
    fn gather_row_in<S: Store>(
        &self,
        (src, base): (&[S], usize),
        y: usize,
        z: usize,
        buf: &mut [f64],
    ) {
        let [nx, ny, _] = self.sub.block.shape;
        let row = y + ny * z;
        let st = self.source_row_starts(y, z);
        for i in 0..Q {
            // The x ghosts hold the periodic images (or the x neighbour's populations): one
            // plain copy per direction.
            let s0 = (st[i] + XPAD)
                .wrapping_sub(C[i][0] as usize)
                .wrapping_sub(base);
            S::get_row(
                &src[s0..s0 + nx],
                self.rest(i),
                &mut buf[i * nx..(i + 1) * nx],
            );
        }
        for l in self.links.row_links(row) {
            let (x, i) = (l.x as usize, l.i as usize);
            let k = self.idx(x, y, z, OPP[i]) - base;
            buf[i * nx + x] = S::get(src[k], self.rest(OPP[i])) + l.delta;
        }
        for &x in self.links.row_solids(row) {
            for i in 0..Q {
                buf[i * nx + x as usize] = W[i] * self.lp.rho;
            }
        }
    }

    /// The kernel's inputs of row (y, z) in the storage type, as [`Fluid::gather_row_in`]
    /// (bounced links [`Store::bounce`], solid nodes at rest).
    fn gather_row_stored<S: Store>(&self, src: &[S], y: usize, z: usize, buf: &mut [S]) {
        let [nx, ny, _] = self.sub.block.shape;
        let row = y + ny * z;
        let st = self.source_row_starts(y, z);
        for i in 0..Q {
            let s0 = (st[i] + XPAD).wrapping_sub(C[i][0] as usize);
            buf[i * nx..(i + 1) * nx].copy_from_slice(&src[s0..s0 + nx]);
        }
        for l in self.links.row_links(row) {
            let (x, i) = (l.x as usize, l.i as usize);
            buf[i * nx + x] = S::bounce(src[self.idx(x, y, z, OPP[i])], l.delta);
        }
        for &x in self.links.row_solids(row) {
            for i in 0..Q {
                buf[i * nx + x as usize] = S::put(W[i] * self.lp.rho, self.rest(i));
            }
        }
    }

    /// Unit-variance noise of row (y, z) for this step: NOISY numbers per node, mode-major.
    ///
    /// # Safety
    /// With `AVX512`, the CPU must support AVX-512F/DQ (see [`rng::sixteen_x8_on`]).
    #[inline(always)]
    unsafe fn fill_noise<const AVX512: bool>(&self, y: usize, z: usize, noise: &mut [f64]) {
        let nx = self.sub.block.shape[0];
        let g0 = self.sub.block.global_index(0, y, z);
        let (kind, seed, step) = (self.params.noise, self.params.seed, self.steps_done);
        let full = nx - nx % LANES;
        for x in (0..full).step_by(LANES) {
            // SAFETY: forwarded from the caller.
            unsafe {
                rng::sixteen_x8_on::<AVX512>(
                    kind,
                    (seed, Stream::Fluid, step),
                    g0 + x as u64,
                    NOISY,
                    &mut noise[x..],
                    nx,
                )
            };
        }
        for x in full..nx {
            let r = rng::sixteen(kind, seed, Stream::Fluid, step, g0 + x as u64);
            for k in 0..NOISY {
                noise[k * nx + x] = r[k];
            }
        }
    }

    /// Stored row (y ghosts included) or plane (z ghosts included) of the source coordinate
    /// i − d along `axis` of local row or plane i: a ghost on a split axis, the periodic wrap
    /// on a wholly owned one.
    #[inline(always)]
    fn source_layer(&self, axis: usize, i: usize, d: i32) -> usize {
        if self.halo[axis] == 1 {
            (i + 1).wrapping_sub(d as usize)
        } else {
            self.sub.block.wrap(axis, i, -d)
        }
    }

    /// Start of the stored source row (ghosts included) of direction i for row (y, z).
    #[inline]
    fn source_row_start(&self, i: usize, y: usize, z: usize) -> usize {
        let [_, cy, cz] = C[i];
        let ys = self.source_layer(1, y, cy);
        let zs = self.source_layer(2, z, cz);
        ((zs * self.rows_s + ys) * Q + i) * self.sx
    }

    /// [`Fluid::source_row_start`] of every direction, the wraps worked out once.
    #[inline(always)]
    fn source_row_starts(&self, y: usize, z: usize) -> [usize; Q] {
        // Source row and plane of c_y = −1, 0, 1 (and the same in z).
        let ys = [-1, 0, 1].map(|c| self.source_layer(1, y, c));
        let zs = [-1, 0, 1].map(|c| self.source_layer(2, z, c));
        per_direction!(|i: usize| {
            let [_, cy, cz] = C[i];
            ((zs[(cz + 1) as usize] * self.rows_s + ys[(cy + 1) as usize]) * Q + i) * self.sx
        })
    }

    /// Inputs of a row with no wall link: n_i(x) = rows[i][x + off[i]], read in place from
    /// the stored rows (the x ghosts hold the periodic images): every batch is one plain load.
    fn plain_rows<'g, S: Store>(
        &self,
        f: &'g [S],
        y: usize,
        z: usize,
    ) -> ([&'g [S]; Q], [usize; Q]) {
        let sx = self.sx;
        let st = self.source_row_starts(y, z);
        let rows = per_direction!(|i: usize| &f[st[i]..st[i] + sx]);
        (rows, C.map(|c| (XPAD as i32 - c[0]) as usize))
    }

    /// The step's kernel on the current thread pool; with `fuse`, also the node velocities
    /// of the new populations inside slabs of planes, one slab per thread, into the lent
    /// buffer (returned with its owner and the planes per slab; `None` if the slabs are too
    /// thin to have an inside: the buffer stays lent, untouched).
    #[allow(clippy::type_complexity)]
    fn step_kernel(&mut self, fuse: bool) -> (StepStats, Option<(u64, Vec<[f64; 3]>, usize)>) {
        let [_, _, nz] = self.sub.block.shape;
        let slab = Some(nz.div_ceil(rayon::current_num_threads())).filter(|&s| fuse && s >= 3);
        let mut v = match (slab, std::mem::take(&mut self.velocity_out)) {
            (Some(_), LentVelocities::Lent { owner, mut u }) => {
                u.resize(self.sub.block.len(), [0.0; 3]);
                Some((owner, u))
            }
            (_, other) => {
                self.velocity_out = other;
                None
            }
        };
        let vel = slab.zip(v.as_mut().map(|(_, u)| u.as_mut_slice()));
        let mut next = std::mem::take(&mut self.f_next);
        let stats = match (&self.f, &mut next) {
            (Grid::F64(f), Grid::F64(n)) => self.step_rows(f, n, vel),
            (Grid::F32(f), Grid::F32(n)) => self.step_rows(f, n, vel),
            _ => unreachable!("both grids have the fluid's precision"),
        };
        self.f_next = next;
        (
            stats,
            v.zip(slab).map(|((owner, u), slab)| (owner, u, slab)),
        )
    }

    /// One step from grid `f` into grid `next`, both of storage type S. With `vel = (slab,
    /// v)`, the planes are stepped in slabs of `slab` consecutive planes, one task each, and
    /// each task computes the node velocities ([`Fluid::velocities_into`]) of the planes
    /// inside its slab into `v` once their source planes (the plane and its two neighbours,
    /// all in the slab) are written, while they are in cache; the slabs' first and last
    /// planes are left to [`Fluid::velocities_into`].
    fn step_rows<S: Store>(
        &self,
        f: &[S],
        next: &mut [S],
        vel: Option<(usize, &mut [[f64; 3]])>,
    ) -> StepStats {
        let [nx, ny, nz] = self.sub.block.shape;
        let sx = self.sx;
        let plane = self.plane_len();
        let thermal = self.lp.kt > 0.0;
        let this = self;
        // The owned planes (the z ghosts, if any, are filled by the exchange).
        let hz = self.halo[2];
        let next = &mut next[hz * plane..(hz + nz) * plane];
        let stats: Vec<StepStats> = match vel {
            None => next
                .par_chunks_mut(plane)
                .enumerate()
                .map_init(
                    || RowScratch::<S>::new(nx, sx),
                    |scratch, (z, out)| {
                        this.step_plane(f, z, out, scratch, thermal, this.stream_stores)
                    },
                )
                .collect(),
            Some((slab, v)) => {
                // The force of this step is the velocities' f_last (see `step`).
                let last = this.force_field.as_ref().or(this.last_force_field.as_ref());
                let per_slab: Vec<Vec<StepStats>> = next
                    .par_chunks_mut(slab * plane)
                    .zip(v.par_chunks_mut(slab * nx * ny))
                    .enumerate()
                    .map_init(
                        || (RowScratch::<S>::new(nx, sx), VelocityScratch::new(nx)),
                        |(scratch, vs), (k, (out, v))| {
                            let z0 = k * slab;
                            let planes = out.len() / plane;
                            let mut st = Vec::with_capacity(planes);
                            for dz in 0..planes {
                                let o = &mut out[dz * plane..(dz + 1) * plane];
                                // Plain stores: the velocities read the plane back at once.
                                st.push(this.step_plane(f, z0 + dz, o, scratch, thermal, false));
                                if dz >= 2 {
                                    let u = &mut v[(dz - 1) * nx * ny..dz * nx * ny];
                                    let src = VelocitySource {
                                        f: &out[..],
                                        base: (z0 + hz) * plane,
                                        last,
                                        prefetch: false,
                                    };
                                    this.velocity_plane_in(src, z0 + dz - 1, vs, u);
                                }
                            }
                            st
                        },
                    )
                    .collect();
                per_slab.into_iter().flatten().collect()
            }
        };
        // In plane order, so that the sums are the same for any thread count.
        stats.into_iter().fold(StepStats::START, StepStats::merge)
    }

    /// Step plane z of grid `f` into `out` (that plane of the next grid), with streaming
    /// stores if `stream`.
    #[inline(always)]
    fn step_plane<S: Store>(
        &self,
        f: &[S],
        z: usize,
        out: &mut [S],
        scratch: &mut RowScratch<S>,
        thermal: bool,
        stream: bool,
    ) -> StepStats {
        let (ny, sx) = (self.sub.block.shape[1], self.sx);
        let mut st = StepStats::START;
        for y in 0..ny {
            st = st.merge(self.step_row(f, [y, z], out, scratch, thermal, stream));
            let row_out = &scratch.out;
            self.count_links(&mut st, y + ny * z, |x, i| row_out[i * sx + XPAD + x]);
        }
        st
    }

    /// Bounce-back in the coming stream: n*_opp leaves towards the wall and comes back as
    /// n_i = n*_opp + δ, so the fluid gains c_i (2 n*_opp + δ) and the wall the opposite
    /// (counted now, into `st`, link by link; the reported fluid momentum is that of the coming
    /// pre-collision populations). `stored(x, i)`: the new stored value of the row's node x.
    #[inline(always)]
    fn count_links<S: Store>(
        &self,
        st: &mut StepStats,
        row: usize,
        stored: impl Fn(usize, usize) -> S,
    ) {
        for l in self.links.row_links(row) {
            let (x, i) = (l.x as usize, l.i as usize);
            let q = 2.0 * S::get(stored(x, OPP[i]), self.rest(OPP[i])) + l.delta;
            for a in 0..3 {
                st.wall[a] -= C[i][a] as f64 * q;
            }
        }
    }

    /// Step row (y, z) of grid `f` into `out` (plane z of the next grid), the new row also
    /// left in `scratch.out`; the extremes of the row (its wall momentum is counted by
    /// [`Fluid::count_links`]). The x ghosts of the row get the periodic images if the block
    /// owns the x axis; on a split x axis they are left to the exchange, which may already
    /// have filled them (`step_overlapped`).
    #[inline(always)]
    fn step_row<S: Store>(
        &self,
        f: &[S],
        [y, z]: [usize; 2],
        out: &mut [S],
        scratch: &mut RowScratch<S>,
        thermal: bool,
        stream: bool,
    ) -> StepStats {
        let [nx, ny, _] = self.sub.block.shape;
        let sx = self.sx;
        let this = self;
        let row = y + ny * z;
        let plain = this.links.row_links(row).is_empty() && this.links.row_solids(row).is_empty();
        let RowScratch {
            n,
            noise,
            zero_force,
            diag,
            out: obuf,
        } = scratch;
        let frow: [&[f64]; 3] = match &this.force_field {
            Some(ff) => std::array::from_fn(|a| {
                let o = ff.row(y, z, a);
                &ff.as_slice()[o..o + nx]
            }),
            None => std::array::from_fn(|a| &zero_force[a * nx..(a + 1) * nx]),
        };
        let yo = y + this.halo[1];
        let dst = &mut out[yo * Q * sx..(yo + 1) * Q * sx];
        // Plain rows without streaming stores collide straight into the grid (the row buffer
        // has the grid row's layout); the others through the row buffer: patched rows are read
        // back by `count_links`, streamed ones leave it in one sequential pass.
        let direct = plain && !stream;
        let st = if plain {
            let (rows, off) = this.plain_rows(f, y, z);
            let mut rowio = RowIo {
                rows,
                off,
                noise,
                force: frow,
                ahead: this.rows_ahead(f, y, z),
            };
            let row_out = if direct { &mut dst[..] } else { &mut obuf[..] };
            row_kernel(this, thermal, [y, z], &mut rowio, row_out, diag)
        } else {
            this.gather_row_stored(f, y, z, n);
            let b = &*n;
            let mut rowio = RowIo {
                rows: per_direction!(|i: usize| &b[i * nx..(i + 1) * nx]),
                off: [0; Q],
                noise,
                force: frow,
                ahead: this.rows_ahead(f, y, z),
            };
            row_kernel(this, thermal, [y, z], &mut rowio, obuf, diag)
        };
        if direct {
            if this.halo[0] == 0 {
                for r in dst.chunks_exact_mut(sx) {
                    fill_row_ghosts(r, nx);
                }
            }
        } else if this.halo[0] == 1 {
            for (d, r) in dst.chunks_exact_mut(sx).zip(obuf.chunks_exact(sx)) {
                d[XPAD..XPAD + nx].copy_from_slice(&r[XPAD..XPAD + nx]);
            }
        } else {
            for r in obuf.chunks_exact_mut(sx) {
                fill_row_ghosts(r, nx);
            }
            if stream {
                stream_copy(dst, obuf, this.kernel);
            } else {
                dst.copy_from_slice(obuf);
            }
        }
        st
    }

    /// The stored source rows of the row after (y, z), if any: the kernel prefetches them
    /// while it computes this one, one cache line per direction and batch.
    #[inline(always)]
    fn rows_ahead<'g, S: Store>(&self, f: &'g [S], y: usize, z: usize) -> Option<[&'g [S]; Q]> {
        (y + 1 < self.sub.block.shape[1]).then(|| {
            let st = self.source_row_starts(y + 1, z);
            per_direction!(|i: usize| &f[st[i]..st[i] + self.sx])
        })
    }
}

/// Whether a step that writes a grid of `grid_bytes` does so with streaming (non-temporal)
/// stores ([`stream_copy`]): only if the two grids (read and written) do not fit in one
/// instance of the last-level cache, and never in a step that computes the node velocities
/// ([`Fluid::step`]), which reads its output back at once. Streaming stores save the read
/// for ownership of the lines written but leave them in DRAM, where the next reader (the next
/// step, the velocity pass) has to fetch them. Measured on a 2-core Zen 3 (32 MiB L3, 6.2 MB
/// per grid at 32³, 45 MB at 64³; ms per step, best of 30 alternating segments on a loaded
/// machine): 32³, 1 thread, step alone 4.52 streaming vs 4.36 plain, the velocity pass after
/// it 0.98 vs 0.75; 64³, step alone 32.7 vs 34.3 (1 thread), 17.0 vs 20.4 (2 threads).
fn streaming_stores(grid_bytes: usize) -> bool {
    memory::last_level_cache_bytes().is_none_or(|llc| 2 * grid_bytes > llc)
}

/// Copy `src` to `dst` (same length; rows of an aligned grid are 64-byte aligned and whole
/// lines) with streaming stores: one sequential write stream, no read for ownership of the
/// lines written (304 instead of 456 B of memory traffic per node update). One cache line per
/// iteration, with the widest vectors of the kernel variant (bit patterns only: no
/// arithmetic on them); SSE2 if the buffers are not 64-byte aligned.
#[inline(always)]
fn stream_copy<T: memory::Pod>(dst: &mut [T], src: &[T], kernel: KernelVariant) {
    assert_eq!(dst.len(), src.len());
    let bytes = std::mem::size_of_val(dst);
    #[cfg(target_arch = "x86_64")]
    {
        let aligned = |p: *const f64, a: usize| (p as usize).is_multiple_of(a);
        let (d, s) = (dst.as_mut_ptr() as *mut f64, src.as_ptr() as *const f64);
        if bytes.is_multiple_of(64) && aligned(d, 64) && aligned(s, 64) {
            // SAFETY: both buffers hold `bytes` (a multiple of 64) bytes, 64-byte aligned;
            // the variant is one this CPU supports (`Fluid::kernel`).
            unsafe {
                match kernel {
                    KernelVariant::Avx512 => stream_lines_avx512(d, s, bytes / 64),
                    KernelVariant::Avx2 => stream_lines_avx2(d, s, bytes / 64),
                    KernelVariant::Portable => stream_lines_sse2(d, s, bytes / 64),
                }
            }
            return;
        }
        if bytes.is_multiple_of(64) && aligned(d, 16) && aligned(s, 16) {
            // SAFETY: as above, 16-byte aligned (all SSE2 needs).
            unsafe { stream_lines_sse2(d, s, bytes / 64) };
            return;
        }
    }
    let _ = kernel;
    dst.copy_from_slice(src);
}

/// Stream `lines` 64-byte lines from `s` to `d` with SSE2.
///
/// # Safety
/// Both hold `lines` lines, 16-byte aligned.
#[cfg(target_arch = "x86_64")]
#[inline(always)]
unsafe fn stream_lines_sse2(d: *mut f64, s: *const f64, lines: usize) {
    use std::arch::x86_64::{_mm_load_pd, _mm_sfence, _mm_stream_pd};
    for k in (0..8 * lines).step_by(8) {
        // SAFETY: k + 8 <= 8 lines values; 16-byte aligned (the caller).
        unsafe {
            for h in [0, 2, 4, 6] {
                _mm_stream_pd(d.add(k + h), _mm_load_pd(s.add(k + h)));
            }
        }
    }
    // SAFETY: SSE is part of x86-64. Orders the streaming stores before later ones.
    unsafe { _mm_sfence() };
}

/// [`stream_lines_sse2`] with AVX.
///
/// # Safety
/// Both hold `lines` lines, 32-byte aligned; the CPU supports AVX2.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn stream_lines_avx2(d: *mut f64, s: *const f64, lines: usize) {
    use std::arch::x86_64::{_mm256_load_pd, _mm256_stream_pd, _mm_sfence};
    for k in (0..8 * lines).step_by(8) {
        // SAFETY: as in `stream_lines_sse2`, 32-byte aligned.
        unsafe {
            _mm256_stream_pd(d.add(k), _mm256_load_pd(s.add(k)));
            _mm256_stream_pd(d.add(k + 4), _mm256_load_pd(s.add(k + 4)));
        }
    }
    _mm_sfence();
}

/// [`stream_lines_sse2`] with AVX-512, one store per line.
///
/// # Safety
/// Both hold `lines` lines, 64-byte aligned; the CPU supports AVX-512F.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f")]
unsafe fn stream_lines_avx512(d: *mut f64, s: *const f64, lines: usize) {
    use std::arch::x86_64::{_mm512_load_pd, _mm512_stream_pd, _mm_sfence};
    for k in (0..8 * lines).step_by(8) {
        // SAFETY: as in `stream_lines_sse2`, 64-byte aligned.
        unsafe { _mm512_stream_pd(d.add(k), _mm512_load_pd(s.add(k))) };
    }
    _mm_sfence();
}

/// Environment variable that turns off the overlap of a split fluid's ghost exchange with its
/// interior update (`0`; `1` or unset: on), for benchmarks (`make bench-mpi`).
pub const OVERLAP_ENV: &str = "FLUCTLB_OVERLAP";

/// The overlap switch of a new fluid from [`OVERLAP_ENV`].
fn overlap_from_env() -> Result<bool> {
    match std::env::var(OVERLAP_ENV).as_deref() {
        Err(_) | Ok("") | Ok("1") => Ok(true),
        Ok("0") => Ok(false),
        Ok(v) => Err(Error::param(
            OVERLAP_ENV,
            v,
            "0 (off) or 1 (on, the default)",
        )),
    }
}

/// Set the x ghosts of one stored direction row to the periodic images of x = nx − 1 and 0.
#[inline(always)]
fn fill_row_ghosts<T: Copy>(r: &mut [T], nx: usize) {
    r[XPAD - 1] = r[XPAD + nx - 1];
    r[XPAD + nx] = r[XPAD];
}

/// Ask the cache hierarchy for the 64-byte line at the start of `r`.
#[inline(always)]
fn prefetch_line<T>(r: &[T]) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: a prefetch is a hint; it never faults.
    unsafe {
        std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
            r.as_ptr() as *const i8
        )
    };
}

/// Ask the cache hierarchy for a row ahead of use (one hint per 64-byte line).
#[inline(always)]
fn prefetch_row<T>(r: &[T]) {
    #[cfg(target_arch = "x86_64")]
    for chunk in r.chunks(64 / std::mem::size_of::<T>()) {
        // SAFETY: a prefetch is a hint; it never faults and the pointer is in bounds.
        unsafe {
            std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                chunk.as_ptr() as *const i8
            )
        };
    }
}

/// Inputs of one row: stored values n_i(x) = rows[i][x + off[i]] (δ_i for f32), noise
/// (mode-major, filled by the kernel), force rows.
struct RowIo<'a, S> {
    rows: [&'a [S]; Q],
    off: [usize; Q],
    noise: &'a mut [f64],
    force: [&'a [f64]; 3],
    /// The source rows of the next row, to prefetch ([`Fluid::rows_ahead`]).
    ahead: Option<[&'a [S]; Q]>,
}

/// Noise and collision of row (y, z) with the fluid's kernel variant. The variants are one
/// source ([`row_body`]) compiled for different instruction sets, each with its batch type over
/// the storage type ([`Store`]); the x86-64 ones are entered only when the CPU has been checked
/// to support them ([`KernelVariant::parse`]).
fn row_kernel<S: Store>(
    fl: &Fluid,
    thermal: bool,
    yz: [usize; 2],
    io: &mut RowIo<S>,
    out: &mut [S],
    diag: &mut [f64],
) -> StepStats {
    match (fl.kernel, thermal) {
        #[cfg(target_arch = "x86_64")]
        // SAFETY: `fl.kernel` is only ever set to a variant this CPU supports.
        (KernelVariant::Avx512, true) => unsafe { row_avx512::<true, S>(fl, yz, io, out, diag) },
        #[cfg(target_arch = "x86_64")]
        (KernelVariant::Avx512, false) => unsafe { row_avx512::<false, S>(fl, yz, io, out, diag) },
        #[cfg(target_arch = "x86_64")]
        (KernelVariant::Avx2, true) => unsafe { row_avx2::<true, S>(fl, yz, io, out, diag) },
        #[cfg(target_arch = "x86_64")]
        (KernelVariant::Avx2, false) => unsafe { row_avx2::<false, S>(fl, yz, io, out, diag) },
        (_, true) => row_portable::<true, S>(fl, yz, io, out, diag),
        (_, false) => row_portable::<false, S>(fl, yz, io, out, diag),
    }
}

#[inline(never)]
fn row_portable<const THERMAL: bool, S: Store>(
    fl: &Fluid,
    yz: [usize; 2],
    io: &mut RowIo<S>,
    out: &mut [S],
    diag: &mut [f64],
) -> StepStats {
    // SAFETY: no optional instructions.
    unsafe { row_body::<THERMAL, false, S::Portable>(fl, yz, io, out, diag) }
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_avx2<const THERMAL: bool, S: Store>(
    fl: &Fluid,
    yz: [usize; 2],
    io: &mut RowIo<S>,
    out: &mut [S],
    diag: &mut [f64],
) -> StepStats {
    // SAFETY: no AVX-512.
    unsafe { row_body::<THERMAL, false, S::Avx2>(fl, yz, io, out, diag) }
}

/// # Safety
/// The CPU must support AVX-512F/DQ, AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
unsafe fn row_avx512<const THERMAL: bool, S: Store>(
    fl: &Fluid,
    yz: [usize; 2],
    io: &mut RowIo<S>,
    out: &mut [S],
    diag: &mut [f64],
) -> StepStats {
    // SAFETY: forwarded from the caller.
    unsafe { row_body::<THERMAL, true, S::Avx512>(fl, yz, io, out, diag) }
}

/// # Safety
/// With `AVX512`, the CPU must support AVX-512F/DQ.
#[inline(always)]
unsafe fn row_body<const THERMAL: bool, const AVX512: bool, L: Batch>(
    fl: &Fluid,
    [y, z]: [usize; 2],
    io: &mut RowIo<L::E>,
    out: &mut [L::E],
    diag: &mut [f64],
) -> StepStats {
    if THERMAL {
        // SAFETY: forwarded from the caller.
        unsafe { fl.fill_noise::<AVX512>(y, z, io.noise) };
    }
    collide_row::<THERMAL, L>(fl, io, out, diag)
}

/// The collision of one node in the arithmetic of storage `S` ([`Store::Scalar`]): stored
/// inputs `n`, force f = f_node + f_body (each rounded to the arithmetic's type, then summed),
/// unit noise `noise`; the stored results, ρ and u². The row kernel's batches compute the
/// same per lane, bitwise.
#[inline(always)]
fn collide_node<S: Store>(
    fl: &Fluid,
    n: &[S; Q],
    force: [f64; 3],
    noise: Option<&[f64; NOISY]>,
) -> ([S; Q], S::Scalar, S::Scalar) {
    type C<S> = <S as Store>::Scalar;
    let body = fl.lp.force;
    let rho0 = S::DELTA.then_some(fl.lp.rho);
    let n: [C<S>; Q] = n.map(S::scalar);
    let f: [C<S>; 3] = std::array::from_fn(|a| C::<S>::splat(force[a]) + C::<S>::splat(body[a]));
    let r = noise.map(|r| r.map(C::<S>::splat));
    let (post, rho, u2) = collision::collide_from(&n, rho0, f, &fl.rel, r.as_ref());
    (post.map(S::from_scalar), rho, u2)
}

/// Collide one row into `out` (19 stored rows of stride sx, direction-major); returns its extremes (solid
/// nodes included: they hold rest populations plus noise, so they never look unstable).
///
/// Nodes are collided `L::WIDTH` at a time with the generic collision on the batch type `L`,
/// which compiles to vector instructions, the remainder one node at a time
/// ([`collide_node`], the same arithmetic); ρ and u² go to f64 row buffers and are reduced
/// afterwards, in f64.
#[inline(always)]
fn collide_row<const THERMAL: bool, L: Batch>(
    fl: &Fluid,
    io: &RowIo<L::E>,
    out: &mut [L::E],
    diag: &mut [f64],
) -> StepStats {
    type S<L> = <L as Batch>::E;
    let (nx, sx) = (fl.sub.block.shape[0], fl.sx);
    let rel = fl.rel;
    let body = fl.lp.force;
    // ρ₀ for the collision of δ (f32 storage).
    let rho0 = S::<L>::DELTA.then_some(fl.lp.rho);
    let (rho_row, u2_row) = diag.split_at_mut(nx);
    // Full batches of L::WIDTH nodes, then the remainder one node at a time.
    let full = nx - nx % L::WIDTH;
    // Every batch below reads and writes in bounds (checked once here, not per load).
    assert!(io.rows.iter().zip(io.off).all(|(r, o)| r.len() >= o + nx));
    assert!(io.force.iter().all(|r| r.len() >= nx));
    assert!(!THERMAL || io.noise.len() >= NOISY * nx);
    assert!(out.len() >= (Q - 1) * sx + XPAD + nx && rho_row.len() >= nx && u2_row.len() >= nx);
    let src: [*const S<L>; Q] = per_direction!(|i: usize| io.rows[i][io.off[i]..].as_ptr());
    let frc: [*const f64; 3] = io.force.map(|r| r.as_ptr());
    let (noise, dst) = (io.noise.as_ptr(), out.as_mut_ptr());
    let (rho_p, u2_p) = (rho_row.as_mut_ptr(), u2_row.as_mut_ptr());
    let per_line = 64 / std::mem::size_of::<S<L>>();
    for x in (0..full).step_by(L::WIDTH) {
        if let Some(a) = &io.ahead {
            if x % per_line == 0 {
                for r in a {
                    prefetch_line(&r[x..]);
                }
            }
        }
        // SAFETY (the loads and stores of this batch): x + WIDTH ≤ full ≤ nx and the lengths
        // asserted above.
        let n: [L; Q] = per_direction!(|i: usize| unsafe { L::load_e(src[i].add(x)) });
        let f: [L; 3] =
            [0, 1, 2].map(|a| unsafe { L::load_f64(frc[a].add(x)) } + L::splat(body[a]));
        let (post, rho, u2) = if THERMAL {
            let r: [L; NOISY] =
                per_noisy_mode!(|k: usize| unsafe { L::load_f64(noise.add(k * nx + x)) });
            collision::collide_from(&n, rho0, f, &rel, Some(&r))
        } else {
            collision::collide_from(&n, rho0, f, &rel, None)
        };
        unsafe {
            rho.store_f64(rho_p.add(x));
            u2.store_f64(u2_p.add(x));
        }
        for (i, p) in post.into_iter().enumerate() {
            unsafe { p.store_e(dst.add(i * sx + XPAD + x)) };
        }
    }
    if let Some(a) = &io.ahead {
        for r in a {
            prefetch_row(&r[full - full % per_line..]);
        }
    }
    for x in full..nx {
        let n: [S<L>; Q] = per_direction!(|i: usize| io.rows[i][x + io.off[i]]);
        let f: [f64; 3] = std::array::from_fn(|a| io.force[a][x]);
        let r: Option<[f64; NOISY]> =
            THERMAL.then(|| std::array::from_fn(|k| io.noise[k * nx + x]));
        let (post, rho, u2) = collide_node::<S<L>>(fl, &n, f, r.as_ref());
        rho_row[x] = S::<L>::scalar_f64(rho);
        u2_row[x] = S::<L>::scalar_f64(u2);
        for (i, &o) in post.iter().enumerate() {
            out[i * sx + XPAD + x] = o;
        }
    }
    row_stats(rho_row, u2_row)
}

/// The extremes of a row from its ρ and u² values (Σρu² summed in x order).
#[inline(always)]
fn row_stats(rho: &[f64], u2: &[f64]) -> StepStats {
    let mut st = StepStats::START;
    let mut sum = 0.0;
    for (&r, &u) in rho.iter().zip(u2) {
        let e = r * u;
        // Comparisons rather than f64::min/max (which need NaN blends), the same values: a NaN
        // loses every comparison, so both keep the other value, and the sums flag it.
        st.min_rho = if r < st.min_rho { r } else { st.min_rho };
        st.max_u2 = if u > st.max_u2 { u } else { st.max_u2 };
        st.max_e = if e > st.max_e { e } else { st.max_e };
        st.sum_e += e;
        sum += r + u;
    }
    st.finite = sum.is_finite() && st.sum_e.is_finite();
    st
}

/// Populations of the equilibrium with density ρ and hydrodynamic velocity u under force f
/// (lattice units): modes ρ, ρu − f/2, the Euler stress of ρu, ghosts zero.
pub fn equilibrium_with_force(rho: f64, u: [f64; 3], f: [f64; 3]) -> [f64; Q] {
    let mut m = [0.0; Q];
    m[0] = rho;
    for a in 0..3 {
        m[1 + a] = rho * u[a] - 0.5 * f[a];
    }
    m[4..10].copy_from_slice(&collision::stress_equilibrium(rho, u));
    modes::from_modes(&m)
}
