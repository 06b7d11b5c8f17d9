//! The per-particle work of [`super::Coupling::forces`] and the deposit of −FΔt onto the fluid.
//!
//! Particles are independent until the deposit: their stencils, interpolated velocities, noise
//! and forces are computed in parallel, in chunks of [`CHUNK`], by one source compiled for the
//! fluid's kernel variant (with AVX2/FMA the noise's fused multiply-adds and the floors are
//! single instructions instead of libm calls; same IEEE operations, so the same bits). The
//! noise is drawn [`LANES`] particles at a time ([`rng::three_lanes`], bitwise [`rng::three`]).
//!
//! The deposit is independent of the particle order and the thread count, bitwise: every node
//! receives its contributions in increasing particle id (the order of the particles passed,
//! for the default ids = index), each particle's in corner order. The coupled particles are
//! listed, per z-plane of the nodes, in id order: each segment of the particles in id order
//! lists its own by counting sort (in parallel), and plane k's list is the concatenation of
//! the segments' lists for k. Node plane k is then written by one task.

use rayon::prelude::*;

use super::interpolation::{axes, periodic_axis, stencil_of_axes, Stencil};
use super::split::SplitMap;
use super::Particles;
use crate::fluid::boundaries::Walls;
use crate::fluid::simd::KernelVariant;
use crate::fluid::ForceField;
use crate::lattice::Block;
use crate::rng::{self, NoiseKind, Stream};

/// Particles per parallel task.
const CHUNK: usize = 256;
/// Particles whose noise is drawn at once (SIMD lanes).
const LANES: usize = 8;

/// One particle's stencil and the momentum it gives the fluid.
#[derive(Clone, Copy, Debug, Default)]
pub(super) struct Spread {
    /// Offsets y·nx + x within a z-plane of the corners c & 3 (corner c: x from bit 0, y from
    /// bit 1, z from bit 2, as in [`super::interpolation::stencil`]).
    xy: [usize; 4],
    /// z of the lower (c < 4) and upper corners.
    z: [usize; 2],
    /// Weights of the fluid corners (0 for boundary corners).
    weights: [f64; 8],
    /// Summed weight of the boundary corners and their Σ w·u_b (lattice units).
    boundary_weight: f64,
    boundary_velocity: [f64; 3],
    /// −FΔt, lattice momentum.
    m: [f64; 3],
    coupled: bool,
}

impl Spread {
    /// The stencil `st` of a block whose rows hold `nx` nodes.
    #[inline(always)]
    pub(super) fn set(&mut self, st: &Stencil, nx: usize) {
        self.xy = std::array::from_fn(|c| st.coords[c][1] * nx + st.coords[c][0]);
        self.z = [st.coords[0][2], st.coords[4][2]];
        self.weights = st.weights;
        self.boundary_weight = st.boundary_weight;
        self.boundary_velocity = st.boundary_velocity;
    }

    /// Add the boundary corners' share of −FΔt to `to_walls`.
    #[inline]
    pub(super) fn add_boundary_share(&self, to_walls: &mut [f64; 3]) {
        if self.coupled && self.boundary_weight != 0.0 {
            for (t, m) in to_walls.iter_mut().zip(self.m) {
                *t += self.boundary_weight * m;
            }
        }
    }

    /// Local linear index of corner c.
    #[inline(always)]
    fn node(&self, c: usize, plane: usize) -> usize {
        self.z[c >> 2] * plane + self.xy[c & 3]
    }
}

/// Everything the per-particle work reads (MD units unless said).
pub(super) struct Ctx<'a> {
    pub block: &'a Block,
    pub walls: &'a Walls,
    pub p: Particles<'a>,
    pub agrid: f64,
    /// a/τ and τ/a.
    pub u_scale: f64,
    pub p_scale: f64,
    pub dt: f64,
    pub kt: f64,
    /// Γ of particles without their own.
    pub friction: f64,
    pub noise: NoiseKind,
    pub seed: u64,
    pub md_step: u64,
    pub kernel: KernelVariant,
    /// No walls and no solid nodes.
    pub periodic: bool,
    /// [`noise_amplitude`] of `friction`.
    pub amplitude: f64,
    /// Of a split fluid: `block` and `walls` are its block and ghost layer, the stencils those
    /// of the undivided lattice ([`SplitMap`]).
    pub split: Option<&'a SplitMap>,
}

/// √(2 k_BT Γ/Δt), the amplitude of the noise ξ.
#[inline(always)]
pub(super) fn noise_amplitude(kt: f64, g: f64, dt: f64) -> f64 {
    (2.0 * kt * g / dt).sqrt()
}

impl Ctx<'_> {
    #[inline(always)]
    fn coupled(&self, i: usize) -> bool {
        self.p.coupled.is_none_or(|c| c[i])
    }

    /// The stencil of particle i.
    #[inline(always)]
    fn stencil_of(&self, i: usize, sp: &mut Spread) {
        sp.coupled = self.coupled(i);
        if !sp.coupled {
            return;
        }
        let (r, a) = (self.p.positions[i], self.agrid);
        let [nx, ny, nz] = self.block.shape;
        if let Some(m) = self.split {
            m.stencil(self.walls, [r[0] / a, r[1] / a, r[2] / a], sp);
            return;
        }
        if self.periodic {
            // No walls, no solids: `axes` and `stencil_of_axes` without their boundary tests.
            let (x, wx) = periodic_axis(r[0] / a - 0.5, nx);
            let (y, wy) = periodic_axis(r[1] / a - 0.5, ny);
            let (z, wz) = periodic_axis(r[2] / a - 0.5, nz);
            for c in 0..8 {
                sp.weights[c] = wx[c & 1] * wy[(c >> 1) & 1] * wz[c >> 2];
            }
            for c in 0..4 {
                sp.xy[c] = y[c >> 1] * nx + x[c & 1];
            }
            sp.z = z;
            sp.boundary_weight = 0.0;
            sp.boundary_velocity = [0.0; 3];
            return;
        }
        let ax = axes(self.block, self.walls, [r[0] / a, r[1] / a, r[2] / a]);
        if self.walls.solid.is_empty() && ax.iter().all(|x| x.wall == [None, None]) {
            // Eight fluid corners: what `stencil_of_axes` computes, without its boundary tests.
            for c in 0..8 {
                sp.weights[c] =
                    ax[0].weight[c & 1] * ax[1].weight[(c >> 1) & 1] * ax[2].weight[c >> 2];
            }
            for c in 0..4 {
                sp.xy[c] = ax[1].node[c >> 1] * nx + ax[0].node[c & 1];
            }
            sp.z = ax[2].node;
            sp.boundary_weight = 0.0;
            sp.boundary_velocity = [0.0; 3];
        } else {
            sp.set(&stencil_of_axes(self.block, self.walls, &ax), nx);
        }
    }

    /// F = −Γ(v − u(r)) + ξ of particle i (stencil in `sp`, unit noise `z`) into `o`, and −FΔt
    /// into `sp.m`.
    #[inline(always)]
    fn force_of(
        &self,
        i: usize,
        sp: &mut Spread,
        u_nodes: &[[f64; 3]],
        z: [f64; 3],
        o: &mut [f64; 3],
    ) {
        if !sp.coupled {
            *o = [0.0; 3];
            return;
        }
        let plane = self.block.shape[0] * self.block.shape[1];
        // u(r) = Σ_c w_c u_c + the boundary corners' share (interpolation::interpolate).
        let mut u = [0.0; 3];
        for c in 0..8 {
            let v = u_nodes[sp.node(c, plane)];
            for k in 0..3 {
                u[k] += sp.weights[c] * v[k];
            }
        }
        let u: [f64; 3] = std::array::from_fn(|k| u[k] + sp.boundary_velocity[k]);
        let g = self.p.friction.map_or(self.friction, |f| f[i]);
        let xi = if self.kt > 0.0 {
            let amp = if self.p.friction.is_some() {
                noise_amplitude(self.kt, g, self.dt)
            } else {
                self.amplitude
            };
            z.map(|z| amp * z)
        } else {
            [0.0; 3]
        };
        let v = self.p.velocities[i];
        *o = std::array::from_fn(|c| -g * (v[c] - self.u_scale * u[c]) + xi[c]);
        sp.m = o.map(|f| -f * self.dt * self.p_scale);
    }

    /// Particles i0.. of one chunk: stencils (and their nodes into `o.nodes`, if not empty) if
    /// `S`, forces (and the planes of the deposit) if `F`. Returns whether a coupled particle
    /// of the chunk has boundary corners (if `F`).
    #[inline(always)]
    fn chunk<const S: bool, const F: bool>(
        &self,
        i0: usize,
        o: ChunkOut,
        u_nodes: &[[f64; 3]],
    ) -> bool {
        let plane = self.block.shape[0] * self.block.shape[1];
        if S {
            for (j, s) in o.spread.iter_mut().enumerate() {
                self.stencil_of(i0 + j, s);
            }
            for (s, nodes) in o.spread.iter().zip(o.nodes.chunks_exact_mut(8)) {
                // Uncoupled particles ask for node 0 (harmless: a valid node).
                for (c, k) in nodes.iter_mut().enumerate() {
                    *k = if s.coupled { s.node(c, plane) } else { 0 };
                }
            }
        }
        let mut walls = false;
        if F {
            let groups = o.spread.chunks_mut(LANES).zip(o.forces.chunks_mut(LANES));
            for (g, (sg, fg)) in groups.enumerate() {
                let i = i0 + g * LANES;
                let z = if self.kt > 0.0 {
                    self.noise_of(i, sg.len())
                } else {
                    [[0.0; LANES]; 3]
                };
                for (l, (s, f)) in sg.iter_mut().zip(fg).enumerate() {
                    self.force_of(i + l, s, u_nodes, [z[0][l], z[1][l], z[2][l]], f);
                }
            }
            for (s, pl) in o.spread.iter().zip(o.planes.iter_mut()) {
                *pl = if s.coupled { s.z } else { [UNCOUPLED; 2] };
                walls |= s.coupled & (s.boundary_weight != 0.0);
            }
        }
        walls
    }

    /// The unit noise of particles i0 .. i0 + len (len ≤ [`LANES`]) at once: `[k][l]` is
    /// [`rng::three`]'s number k for particle i0 + l's id, bitwise.
    #[inline(always)]
    fn noise_of(&self, i0: usize, len: usize) -> [[f64; LANES]; 3] {
        // Lanes past the end draw for a valid id and are dropped.
        let id: [u64; LANES] = std::array::from_fn(|l| {
            let i = i0 + l.min(len - 1);
            self.p.ids.map_or(i as u64, |ids| ids[i])
        });
        rng::three_lanes(self.noise, (self.seed, Stream::Particle, self.md_step), &id)
    }

    /// [`Ctx::chunk`] compiled for the fluid's kernel variant.
    fn run_chunk<const S: bool, const F: bool>(
        &self,
        i0: usize,
        o: ChunkOut,
        u_nodes: &[[f64; 3]],
    ) -> bool {
        match self.kernel {
            #[cfg(target_arch = "x86_64")]
            KernelVariant::Avx2 | KernelVariant::Avx512 => {
                // SAFETY: a fluid's kernel variant is one this CPU supports (checked when set),
                // and both x86-64 variants include AVX2 and FMA.
                unsafe { chunk_avx2::<S, F>(self, i0, o, u_nodes) }
            }
            _ => chunk_portable::<S, F>(self, i0, o, u_nodes),
        }
    }

    /// The stencils of all particles, and their nodes into `nodes` (8 per particle, node 0 for
    /// uncoupled ones), in parallel.
    pub fn stencils(&self, spread: &mut [Spread], nodes: &mut [usize]) {
        let tasks = spread
            .par_chunks_mut(CHUNK)
            .zip(nodes.par_chunks_mut(8 * CHUNK));
        tasks.enumerate().for_each(|(k, (spread, nodes))| {
            let o = ChunkOut {
                spread,
                nodes,
                forces: &mut [],
                planes: &mut [],
            };
            self.run_chunk::<true, false>(k * CHUNK, o, &[]);
        });
    }

    /// The forces of all particles into `out`, computing their stencils first if `with_stencils`
    /// (else [`Ctx::stencils`] did), from the node velocities `u_nodes`, and the planes of the
    /// deposit into `planes` (in parallel). Returns whether any coupled particle has boundary
    /// corners.
    pub fn forces(
        &self,
        spread: &mut [Spread],
        out: &mut [[f64; 3]],
        planes: &mut [[usize; 2]],
        u_nodes: &[[f64; 3]],
        with_stencils: bool,
    ) -> bool {
        let tasks = out.par_chunks_mut(CHUNK).zip(spread.par_chunks_mut(CHUNK));
        let tasks = tasks.zip(planes.par_chunks_mut(CHUNK));
        tasks
            .enumerate()
            .map(|(k, ((forces, spread), planes))| {
                let o = ChunkOut {
                    spread,
                    nodes: &mut [],
                    forces,
                    planes,
                };
                if with_stencils {
                    self.run_chunk::<true, true>(k * CHUNK, o, u_nodes)
                } else {
                    self.run_chunk::<false, true>(k * CHUNK, o, u_nodes)
                }
            })
            .reduce(|| false, |a, b| a | b)
    }
}

/// What one chunk of particles writes.
pub(super) struct ChunkOut<'b> {
    spread: &'b mut [Spread],
    /// 8 stencil nodes per particle (or empty).
    nodes: &'b mut [usize],
    forces: &'b mut [[f64; 3]],
    /// `Spread::z` of the coupled particles, [`UNCOUPLED`] for the others.
    planes: &'b mut [[usize; 2]],
}

/// The planes of an uncoupled particle.
const UNCOUPLED: usize = usize::MAX;

#[inline(never)]
fn chunk_portable<const S: bool, const F: bool>(
    ctx: &Ctx,
    i0: usize,
    o: ChunkOut,
    u_nodes: &[[f64; 3]],
) -> bool {
    ctx.chunk::<S, F>(i0, o, u_nodes)
}

/// # Safety
/// The CPU must support AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
unsafe fn chunk_avx2<const S: bool, const F: bool>(
    ctx: &Ctx,
    i0: usize,
    o: ChunkOut,
    u_nodes: &[[f64; 3]],
) -> bool {
    ctx.chunk::<S, F>(i0, o, u_nodes)
}

/// The coupled particles listed by the node planes their stencils touch (the plane of the
/// lower corners, and that of the upper ones where it differs), each list in increasing id.
/// Built in parallel over segments of the particles in id order: segment s lists, for each
/// plane, its particles touching that plane, so that plane k's list in id order is the
/// concatenation over segments of their lists for k.
#[derive(Debug, Default)]
pub(super) struct Buckets {
    /// Planes (nz) and particles per segment.
    nz: usize,
    seg: usize,
    /// Segment s's list for plane k is `items[s·2·seg ..][start .. ends[s·nz + k]]`, with start
    /// the end of plane k − 1 (0 for k = 0); each item an [`entry`].
    ends: Vec<usize>,
    items: Vec<usize>,
}

/// Which corners of a particle lie on a plane: the lower four, the upper four, or all eight
/// (lower and upper points on one plane: nz = 1, or next to a wall).
const LOWER: usize = 0;
const UPPER: usize = 1;
const BOTH: usize = 2;

/// An item of [`Buckets`]: particle index and which corners (the halves h0 .. h1, so that the
/// deposit needs no data-dependent branch).
#[inline(always)]
fn entry(i: usize, halves: usize) -> usize {
    4 * i + halves
}

/// (particle index, first half, end of halves) of an [`entry`].
#[inline(always)]
fn from_entry(e: usize) -> (usize, usize, usize) {
    let h0 = e & 1;
    (e >> 2, h0, h0 + 1 + ((e >> 1) & 1))
}

impl Buckets {
    /// Bucket the particles by their `planes` ([`Ctx::forces`]), taken in increasing id
    /// (`order`, `None`: the indices).
    fn fill(&mut self, nz: usize, planes: &[[usize; 2]], order: Option<&[usize]>) {
        let n = planes.len();
        // At least 4 particles per plane per segment, so the lists cost O(n) to walk.
        self.seg = (4 * nz).max(CHUNK).next_multiple_of(CHUNK);
        self.nz = nz;
        let segs = n.div_ceil(self.seg).max(1);
        self.ends.resize(segs * nz, 0);
        self.items.resize(segs * 2 * self.seg, 0);
        let seg = self.seg;
        let tasks = self
            .ends
            .par_chunks_mut(nz)
            .zip(self.items.par_chunks_mut(2 * seg));
        tasks.enumerate().for_each(|(t, (ends, items))| {
            let js = t * seg..((t + 1) * seg).min(n);
            let at = |j: usize| order.map_or(j, |o| o[j]);
            // Counting sort by plane: counts, starts, then the entries in id order.
            ends.fill(0);
            for j in js.clone() {
                let [z0, z1] = planes[at(j)];
                if z0 != UNCOUPLED {
                    ends[z0] += 1;
                    if z1 != z0 {
                        ends[z1] += 1;
                    }
                }
            }
            let mut sum = 0;
            for e in ends.iter_mut() {
                (*e, sum) = (sum, sum + *e);
            }
            for j in js {
                let i = at(j);
                let [z0, z1] = planes[i];
                if z0 != UNCOUPLED {
                    if z1 != z0 {
                        items[ends[z0]] = entry(i, LOWER);
                        ends[z0] += 1;
                        items[ends[z1]] = entry(i, UPPER);
                        ends[z1] += 1;
                    } else {
                        items[ends[z0]] = entry(i, BOTH);
                        ends[z0] += 1;
                    }
                }
            }
        });
    }

    /// Segment t's particles touching plane k, in increasing id.
    #[inline(always)]
    fn plane(&self, t: usize, k: usize) -> &[usize] {
        let ends = &self.ends[t * self.nz..(t + 1) * self.nz];
        let start = if k == 0 { 0 } else { ends[k - 1] };
        &self.items[t * 2 * self.seg..][start..ends[k]]
    }

    fn segments(&self) -> usize {
        self.ends.len() / self.nz.max(1)
    }
}

/// Add the corners of halves h0 .. h1 of particle `s` (those on one node plane) to the x, y,
/// z components of the force field there (each `plane` long), corners in order.
#[inline(always)]
fn add_to_plane(
    s: &Spread,
    (h0, h1): (usize, usize),
    fx: &mut [f64],
    fy: &mut [f64],
    fz: &mut [f64],
) {
    for h in h0..h1 {
        // Row by row (corners 4h + 2r, 4h + 2r + 1); per node the corners' order.
        for r in 0..2 {
            let c = 4 * h + 2 * r;
            let (w0, w1) = (s.weights[c], s.weights[c + 1]);
            let (q0, q1) = (s.xy[2 * r], s.xy[2 * r + 1]);
            if q1 == q0 + 1 {
                // Two neighbouring nodes: one bounds check, and a pair of lanes.
                for (f, m) in [(&mut *fx, s.m[0]), (&mut *fy, s.m[1]), (&mut *fz, s.m[2])] {
                    let p = &mut f[q0..q0 + 2];
                    p[0] += w0 * m;
                    p[1] += w1 * m;
                }
            } else {
                for (w, q) in [(w0, q0), (w1, q1)] {
                    fx[q] += w * s.m[0];
                    fy[q] += w * s.m[1];
                    fz[q] += w * s.m[2];
                }
            }
        }
    }
}

/// Add every coupled particle's −FΔt (`Spread::m`, lattice momentum) with its stencil weights to
/// the force field `ff` in the order of the module docs (the stencils' node indices count in
/// its ghosted shape); `planes` as [`Ctx::forces`] wrote them, `by_id` lists the particle
/// indices in increasing id (`None`: ids are the indices). Returns the boundary corners' share,
/// summed in id order, if `any_walls` (else there is none).
pub(super) fn deposit(
    spread: &[Spread],
    planes: &[[usize; 2]],
    by_id: Option<&[usize]>,
    any_walls: bool,
    buckets: &mut Buckets,
    ff: &mut ForceField,
) -> [f64; 3] {
    buckets.fill(ff.ghosted_shape()[2], planes, by_id);
    let buckets = &*buckets;
    ff.par_planes_mut().for_each(|(k, [fx, fy, fz])| {
        for t in 0..buckets.segments() {
            for &e in buckets.plane(t, k) {
                let (i, h0, h1) = from_entry(e);
                add_to_plane(&spread[i], (h0, h1), fx, fy, fz);
            }
        }
    });
    let mut to_walls = [0.0; 3];
    if any_walls {
        let mut wall_share = |s: &Spread| s.add_boundary_share(&mut to_walls);
        match by_id {
            Some(order) => order.iter().for_each(|&i| wall_share(&spread[i])),
            None => spread.iter().for_each(wall_share),
        }
    }
    to_walls
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A context in lattice units (a = τ = Δt = 1, Γ = 1), athermal, portable kernel.
    fn lattice_ctx<'a>(
        block: &'a Block,
        walls: &'a Walls,
        positions: &'a [[f64; 3]],
        velocities: &'a [[f64; 3]],
        ids: Option<&'a [u64]>,
    ) -> Ctx<'a> {
        Ctx {
            block,
            walls,
            p: Particles {
                positions,
                velocities,
                ids,
                friction: None,
                coupled: None,
            },
            agrid: 1.0,
            u_scale: 1.0,
            p_scale: 1.0,
            dt: 1.0,
            kt: 0.0,
            friction: 1.0,
            noise: NoiseKind::Gaussian,
            seed: 0,
            md_step: 0,
            kernel: KernelVariant::Portable,
            periodic: true,
            amplitude: 0.0,
            split: None,
        }
    }

    /// The stencil of a particle as `Coupling::forces` stores it equals `stencil`'s, bitwise,
    /// with and without walls and solids (the fast path for all-fluid corners included).
    #[test]
    fn stored_stencil_is_that_of_interpolation() {
        use super::super::interpolation::stencil;
        let block = Block::whole([7, 5, 6]).unwrap();
        let mut walled = Walls::default();
        walled.faces[4] = Some([0.01, 0.0, 0.0]);
        walled.faces[5] = Some([0.0; 3]);
        let mut solid = walled.clone();
        solid.solid = (0..block.len()).map(|k| k % 13 == 4).collect();
        let n = 3000;
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|i| {
                let f = |s: f64, l: f64| (i as f64 * s).fract() * l;
                // Some beyond the periodic box (wrapped) on x and y.
                [f(0.618, 9.0) - 1.0, f(0.377, 5.0), f(0.131, 6.0)]
            })
            .collect();
        let vel = vec![[0.0; 3]; n];
        for walls in [Walls::default(), walled, solid] {
            let ctx = Ctx {
                periodic: (0..3).all(|a| !walls.walled(a)) && walls.solid.is_empty(),
                ..lattice_ctx(&block, &walls, &pos, &vel, None)
            };
            for (i, r) in pos.iter().enumerate() {
                let mut sp = Spread::default();
                ctx.stencil_of(i, &mut sp);
                let st = stencil(&block, &walls, *r);
                let plane = block.shape[0] * block.shape[1];
                for c in 0..8 {
                    assert_eq!(sp.node(c, plane), st.nodes[c], "particle {i} corner {c}");
                }
                assert_eq!(sp.weights.map(f64::to_bits), st.weights.map(f64::to_bits));
                assert_eq!(sp.boundary_weight.to_bits(), st.boundary_weight.to_bits());
                assert_eq!(
                    sp.boundary_velocity.map(f64::to_bits),
                    st.boundary_velocity.map(f64::to_bits)
                );
            }
        }
    }

    /// The chunk's lane-wise noise is [`rng::three`] of each particle's id, bitwise: default
    /// and explicit ids (up to the 2^40 limit), chunks not a multiple of the lanes long, both
    /// kinds, as compiled portably and for AVX2.
    #[test]
    fn chunk_noise_is_that_of_rng_three() {
        #[inline(always)]
        fn noise_portable(ctx: &Ctx, i0: usize, z: &mut [[f64; 3]]) {
            for (g, zg) in z.chunks_mut(LANES).enumerate() {
                let w = ctx.noise_of(i0 + g * LANES, zg.len());
                for (l, zl) in zg.iter_mut().enumerate() {
                    *zl = [w[0][l], w[1][l], w[2][l]];
                }
            }
        }
        /// # Safety
        /// The CPU must support AVX2 and FMA.
        #[cfg(target_arch = "x86_64")]
        #[target_feature(enable = "avx2,fma")]
        unsafe fn noise_avx2(ctx: &Ctx, i0: usize, z: &mut [[f64; 3]]) {
            noise_portable(ctx, i0, z)
        }
        let block = Block::whole([4, 4, 4]).unwrap();
        let walls = Walls::default();
        let n = 2 * CHUNK + 13;
        let pos = vec![[0.0; 3]; n];
        let ids: Vec<u64> = (0..n as u64)
            .map(|i| (i.wrapping_mul(0x9E37_79B9_7F4A_7C15) >> 7) % (1 << 40))
            .chain([(1 << 40) - 1])
            .skip(1)
            .collect();
        for kind in [NoiseKind::Gaussian, NoiseKind::Uniform] {
            for ids in [None, Some(&ids[..])] {
                let ctx = Ctx {
                    kt: 1.0,
                    noise: kind,
                    seed: 0xDEAD_BEEF_0123,
                    md_step: (1 << 32) + 7,
                    amplitude: 1.0,
                    split: None,
                    ..lattice_ctx(&block, &walls, &pos, &pos, ids)
                };
                for (i0, len) in [(0, CHUNK), (CHUNK, CHUNK), (2 * CHUNK, 13), (5, 3)] {
                    let mut got = vec![vec![[0.0; 3]; len]];
                    noise_portable(&ctx, i0, &mut got[0]);
                    #[cfg(target_arch = "x86_64")]
                    if KernelVariant::Avx2.available() {
                        let mut z = vec![[0.0; 3]; len];
                        // SAFETY: checked just above.
                        unsafe { noise_avx2(&ctx, i0, &mut z) };
                        got.push(z);
                    }
                    for z in got {
                        for (j, zj) in z.iter().enumerate() {
                            let i = i0 + j;
                            let id = ids.map_or(i as u64, |ids| ids[i]);
                            let want =
                                rng::three(kind, ctx.seed, Stream::Particle, ctx.md_step, id);
                            assert_eq!(zj.map(f64::to_bits), want.map(f64::to_bits), "id {id}");
                        }
                    }
                }
            }
        }
    }
}
