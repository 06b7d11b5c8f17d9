//! The fluid's hydrodynamic velocity under a given per-node force g, u = (j + (f_body + g)/2)/ρ
//! of the pulled populations (Guo forcing, docs/physics.md §4): the observable the particle
//! coupling interpolates (which g it takes is the coupling's rule, `coupling::velocities`).
//!
//! The full pass reads every population once, row by row like the step (rows away from walls
//! in place, the ±x directions through the x ghosts that hold the periodic images, rows next to a wall
//! or solid gathered), and sums ρ and j over the 19 directions a batch of x-consecutive nodes at
//! a time (vector adds, no gathers). Every variant performs the same IEEE operations in the same
//! order: ρ = Σ_i n_i and j = Σ_i c_i n_i in direction order (a term with c_iα = 0 adds an exact
//! zero and is skipped; ±n_i adds exactly c_iα n_i), so the values are bitwise the same for any
//! variant, any thread count, and the single-node form. A step given a buffer
//! ([`Fluid::lend_velocities`]) computes the planes inside its slabs itself, from the grid it is
//! writing, with g the force it applied ([`Fluid::step`]); the caller's pass then does the rest.

use rayon::prelude::*;

#[cfg(target_arch = "x86_64")]
use super::simd::Lanes256;
use super::simd::{KernelVariant, LaneVec, Lanes, Real, Store, LANES};
use super::{Fluid, ForceField, Grid, XPAD};
use crate::lattice::d3q19::{C, OPP, Q};

/// Row scratch of the velocity pass, one per thread.
pub(super) struct VelocityScratch {
    /// Gathered populations of a row next to a wall (direction-major, nx each).
    n: Vec<f64>,
}

impl VelocityScratch {
    pub(super) fn new(nx: usize) -> Self {
        VelocityScratch {
            n: vec![0.0; Q * nx],
        }
    }
}

/// What a velocity pass reads: the stored populations `f` of a grid from index `base` on (at
/// least those of the planes computed and their neighbours), the per-node force `last` of the
/// step that wrote them, and whether to ask for each next row ahead (`prefetch`; not worth
/// it when the step has just written them).
#[derive(Clone, Copy)]
pub(super) struct VelocitySource<'a, S> {
    pub(super) f: &'a [S],
    pub(super) base: usize,
    pub(super) last: Option<&'a ForceField>,
    pub(super) prefetch: bool,
}

impl<'a, S> VelocitySource<'a, S> {
    /// A whole grid, read after the step.
    fn grid(f: &'a [S], last: Option<&'a ForceField>) -> Self {
        VelocitySource {
            f,
            base: 0,
            last,
            prefetch: true,
        }
    }
}

/// A velocity buffer lent to the fluid's steps ([`Fluid::lend_velocities`]).
#[derive(Default)]
pub(crate) enum LentVelocities {
    #[default]
    None,
    /// No step since: the values are as the lender left them.
    Lent { owner: u64, u: Vec<[f64; 3]> },
    /// A step filled the planes inside its slabs of `slab` planes with the velocities of the
    /// populations of `version`; the other planes hold what they held.
    Filled {
        owner: u64,
        u: Vec<[f64; 3]>,
        version: u64,
        slab: usize,
    },
}

/// Whether plane z lies inside a slab of `slab` planes (not its first or last plane): a step
/// given a buffer computes those ([`Fluid::step`]).
fn inside_slab(z: usize, slab: usize, nz: usize) -> bool {
    let z0 = z - z % slab;
    z > z0 && z + 1 < (z0 + slab).min(nz)
}

/// ρ and j_x, j_y, j_z of the nodes from x (one batch `L`): n_i = rows[i][x + off[i]..].
#[inline(always)]
fn moments<L: Real>(
    rows: &[&[f64]; Q],
    off: &[usize; Q],
    x: usize,
    load: impl Fn(&[f64], usize) -> L,
) -> [L; 4] {
    let mut m = [L::splat(0.0); 4];
    macro_rules! dir {
        ($($i:literal)*) => {$({
            const CI: [i32; 3] = C[$i];
            let n = load(rows[$i], x + off[$i]);
            m[0] = m[0] + n;
            for a in 0..3 {
                if CI[a] == 1 {
                    m[1 + a] = m[1 + a] + n;
                } else if CI[a] == -1 {
                    m[1 + a] = m[1 + a] - n;
                }
            }
        })*};
    }
    dir!(0 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18);
    m
}

/// u = (j + (f_body + f_last)/2)/ρ of the nodes from x (one batch `L`).
#[inline(always)]
fn batch_velocity<L: Real>(
    m: [L; 4],
    body: [f64; 3],
    last: Option<[&[f64]; 3]>,
    x: usize,
    load: impl Fn(&[f64], usize) -> L,
) -> [L; 3] {
    let inv = m[0].recip();
    std::array::from_fn(|a| {
        let f = L::splat(body[a]) + last.map_or(L::splat(0.0), |l| load(l[a], x));
        (m[1 + a] + f * 0.5) * inv
    })
}

/// The velocities of one row into `out` (nx nodes), batches of `L` then single nodes.
#[inline(always)]
fn row_velocities<L: LaneVec>(
    rows: &[&[f64]; Q],
    off: &[usize; Q],
    body: [f64; 3],
    last: Option<[&[f64]; 3]>,
    out: &mut [[f64; 3]],
) {
    let nx = out.len();
    // Each direction's nx values, offset applied: slices of known length, so that the loads
    // of the batches need no bounds checks.
    let rows: [&[f64]; Q] = std::array::from_fn(|i| &rows[i][off[i]..off[i] + nx]);
    let (rows, off) = (&rows, &[0; Q]);
    let w = L::WIDTH;
    let full = nx - nx % w;
    for x in (0..full).step_by(w) {
        let m = moments::<L>(rows, off, x, L::load);
        let u = batch_velocity::<L>(m, body, last, x, L::load);
        let mut b = [[0.0; LANES]; 3];
        for a in 0..3 {
            u[a].store(&mut b[a], 0);
        }
        for (l, o) in out[x..x + w].iter_mut().enumerate() {
            *o = [b[0][l], b[1][l], b[2][l]];
        }
    }
    let one = |s: &[f64], at: usize| s[at];
    for x in full..nx {
        let m = moments::<f64>(rows, off, x, one);
        out[x] = batch_velocity::<f64>(m, body, last, x, one);
    }
}

#[inline(never)]
fn row_velocities_portable(
    rows: &[&[f64]; Q],
    off: &[usize; Q],
    body: [f64; 3],
    last: Option<[&[f64]; 3]>,
    out: &mut [[f64; 3]],
) {
    row_velocities::<Lanes>(rows, off, body, last, out)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn row_velocities_avx2(
    rows: &[&[f64]; Q],
    off: &[usize; Q],
    body: [f64; 3],
    last: Option<[&[f64]; 3]>,
    out: &mut [[f64; 3]],
) {
    row_velocities::<Lanes256>(rows, off, body, last, out)
}

/// Ask the cache hierarchy for the stored rows starting at `starts` (`len` values each), one
/// hint per 64-byte line.
#[inline(always)]
fn prefetch_rows<T>(g: &[T], starts: &[usize; Q], len: usize) {
    #[cfg(target_arch = "x86_64")]
    {
        let per_line = 64 / std::mem::size_of::<T>();
        for &s in starts {
            let row = &g[s..s + len];
            let mut k = 0;
            while k < len {
                // SAFETY: a prefetch is a hint; it never faults, and k < len is in bounds.
                unsafe {
                    std::arch::x86_64::_mm_prefetch::<{ std::arch::x86_64::_MM_HINT_T0 }>(
                        row.as_ptr().add(k) as *const i8,
                    )
                };
                k += per_line;
            }
        }
    }
}

impl Fluid {
    /// Run `op` on the fluid's thread pool (the global one without [`Fluid::set_threads`]).
    pub(crate) fn in_pool<R: Send>(&self, op: impl FnOnce() -> R + Send) -> R {
        match &self.pool {
            Some(pool) => pool.install(op),
            None => op(),
        }
    }

    /// The per-node momentum (lattice units) queued for the next step, over the block and its
    /// ghost layer, allocated on first use, handed to `op` on the fluid's thread pool: the
    /// particle coupling adds to it.
    pub(crate) fn with_pending_force_field<R: Send>(
        &mut self,
        op: impl FnOnce(&mut ForceField) -> R + Send,
    ) -> R {
        let zero = self.force_field.is_none().then(|| self.zero_force_field());
        let ff = self
            .force_field
            .get_or_insert_with(|| zero.expect("made if none"));
        match &self.pool {
            Some(pool) => pool.install(|| op(ff)),
            None => op(ff),
        }
    }

    /// Changes whenever the populations change (a step, [`Fluid::set_populations_at`], a new
    /// solid mask, a restored state), and never takes a value twice in a process, whatever the
    /// fluid: a value computed from the populations stays valid while this is unchanged.
    pub fn version(&self) -> u64 {
        self.version
    }

    /// The per-node force (lattice momentum) that the last step with one applied (`None`
    /// before any): the particle coupling's predictor of the coming step's force.
    pub fn applied_force(&self) -> Option<&ForceField> {
        self.last_force_field.as_ref()
    }

    /// Lend `u` (a buffer of [`Block::len`](crate::lattice::Block::len) velocities, or one to
    /// be resized) to the next step, which fills the planes inside its slabs with the
    /// velocities of the populations it writes, g being the force it applies (the values of
    /// [`Fluid::velocities_into`] with [`Fluid::applied_force`] after that step). `owner`
    /// names the lender; only it gets the buffer back ([`Fluid::take_velocities`]).
    pub(crate) fn lend_velocities(&mut self, owner: u64, u: Vec<[f64; 3]>) {
        self.velocity_out = LentVelocities::Lent { owner, u };
    }

    /// The buffer `owner` lent, as the steps since left it ([`LentVelocities`]), if it is the
    /// last one lent.
    pub(crate) fn take_velocities(&mut self, owner: u64) -> LentVelocities {
        match &self.velocity_out {
            LentVelocities::Lent { owner: o, .. } | LentVelocities::Filled { owner: o, .. }
                if *o == owner =>
            {
                std::mem::take(&mut self.velocity_out)
            }
            _ => LentVelocities::None,
        }
    }

    /// u = (j + (f_body + g)/2)/ρ (lattice units; 0 on solid nodes) of every local node into
    /// `out` (resized to [`Block::len`](crate::lattice::Block::len)), g the per-node force
    /// `g` (none: 0), except the planes inside slabs of `skip` planes, which a step filled
    /// ([`LentVelocities::Filled`]).
    pub(crate) fn velocities_into(
        &self,
        g: Option<&ForceField>,
        skip: Option<usize>,
        out: &mut Vec<[f64; 3]>,
    ) {
        let [nx, ny, nz] = self.sub.block.shape;
        out.resize(self.sub.block.len(), [0.0; 3]);
        let fill = |s: &mut VelocityScratch, (z, plane): (usize, &mut [[f64; 3]])| match &self.f {
            Grid::F64(f) => self.velocity_plane_in(VelocitySource::grid(f, g), z, s, plane),
            Grid::F32(f) => self.velocity_plane_in(VelocitySource::grid(f, g), z, s, plane),
        };
        self.in_pool(|| {
            out.par_chunks_mut(nx * ny)
                .enumerate()
                .filter(|(z, _)| !skip.is_some_and(|slab| inside_slab(*z, slab, nz)))
                .for_each_init(|| VelocityScratch::new(nx), fill)
        });
    }

    /// The velocities of plane z into `out` (nx·ny nodes) from `src`.
    pub(super) fn velocity_plane_in<S: Store>(
        &self,
        src: VelocitySource<S>,
        z: usize,
        s: &mut VelocityScratch,
        out: &mut [[f64; 3]],
    ) {
        let nx = self.sub.block.shape[0];
        for (y, row) in out.chunks_exact_mut(nx).enumerate() {
            self.velocity_row_in(src, y, z, s, row);
        }
    }

    /// The velocities of row (y, z) into `out` (see [`Fluid::velocity_plane_in`]).
    #[inline(always)]
    fn velocity_row_in<S: Store>(
        &self,
        src: VelocitySource<S>,
        y: usize,
        z: usize,
        s: &mut VelocityScratch,
        out: &mut [[f64; 3]],
    ) {
        let VelocitySource {
            f,
            base,
            last,
            prefetch,
        } = src;
        let [nx, ny, _] = self.sub.block.shape;
        let row = y + ny * z;
        let solids = self.links.row_solids(row);
        let plain = self.links.row_links(row).is_empty() && solids.is_empty();
        let sx = self.sx;
        // Plain rows of an f64 grid are read in place (the x ghosts hold the periodic images),
        // as in the step; f32 rows are converted into the row buffer (same values).
        let (rows, off) = match S::as_f64(f) {
            Some(g) if plain => {
                let st = self.source_row_starts(y, z).map(|k| k - base);
                let rows = std::array::from_fn(|i| &g[st[i]..st[i] + sx]);
                (rows, C.map(|c| (XPAD as i32 - c[0]) as usize))
            }
            _ => {
                self.gather_row_in((f, base), y, z, &mut s.n);
                let b = &s.n;
                (std::array::from_fn(|i| &b[i * nx..(i + 1) * nx]), [0; Q])
            }
        };
        // Start the memory traffic of the next row while this one computes.
        if prefetch && y + 1 < ny {
            let st = self.source_row_starts(y + 1, z).map(|k| k - base);
            prefetch_rows(f, &st, sx);
        }
        let last = last.map(|ff| {
            std::array::from_fn(|a| {
                let b = ff.row(y, z, a);
                &ff.as_slice()[b..b + nx]
            })
        });
        let body = self.lp.force;
        match self.kernel {
            #[cfg(target_arch = "x86_64")]
            KernelVariant::Avx2 | KernelVariant::Avx512 => {
                // SAFETY: `self.kernel` is only ever a variant this CPU supports, and both
                // x86-64 variants imply AVX2 and FMA.
                unsafe { row_velocities_avx2(&rows, &off, body, last, out) }
            }
            _ => row_velocities_portable(&rows, &off, body, last, out),
        }
        for &x in solids {
            out[x as usize] = [0.0; 3];
        }
    }

    /// The velocity of [`Fluid::velocities_into`] of one local node k, with the same
    /// operations in the same order (so bitwise the same value).
    pub(crate) fn velocity_at(&self, k: usize, g: Option<&ForceField>) -> [f64; 3] {
        if self.walls.is_solid(k) {
            return [0.0; 3];
        }
        let [_, ny, _] = self.sub.block.shape;
        let [x, y, z] = self.sub.block.coords(k);
        let mut n = [0.0; Q];
        for (i, ni) in n.iter_mut().enumerate() {
            // The x ghosts hold the images of the row's ends (or the x neighbour's nodes).
            let at = (self.source_row_start(i, y, z) + XPAD + x).wrapping_sub(C[i][0] as usize);
            *ni = self.f.get(at, self.rest(i));
        }
        for l in self.links.row_links(y + ny * z) {
            if l.x as usize == x {
                let i = l.i as usize;
                n[i] = self.f.get(self.idx(x, y, z, OPP[i]), self.rest(OPP[i])) + l.delta;
            }
        }
        let (mut rho, mut j) = (0.0, [0.0; 3]);
        for i in 0..Q {
            let [cx, cy, cz] = C[i].map(f64::from);
            rho += n[i];
            j[0] += cx * n[i];
            j[1] += cy * n[i];
            j[2] += cz * n[i];
        }
        let body = self.lp.force;
        let last = |a: usize| g.map_or(0.0, |ff| ff.as_slice()[ff.index(x, y, z, a)]);
        let inv = 1.0 / rho;
        std::array::from_fn(|a| (j[a] + 0.5 * (body[a] + last(a))) * inv)
    }
}
