//! The per-particle work of [`super::Coupling::forces`] and the deposit of −FΔt onto the fluid.
//!
//! Particles are independent until the deposit: their stencils, interpolated velocities, noise
//! and forces are computed in parallel, in chunks of [`CHUNK`], by one source compiled for the
//! fluid's kernel variant (with AVX2/FMA the noise's fused multiply-adds and the floors are
//! single instructions instead of libm calls; same IEEE operations, so the same bits). The
//! noise is drawn [`LANES`] particles at a time ([`rng::three_lanes`], bitwise [`rng::three`]).
//! On a periodic fluid the AVX-512 variant also computes the stencils, interpolation and forces
//! eight particles at a time in vector lanes ([`periodic_x8_avx512`], the same IEEE operations
//! in the same order).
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
///
/// Two cache lines (the deposit reads both for each plane of a particle): the node offsets
/// fit 32 bits ([`super::Coupling::new`] refuses larger planes), and the boundary corners'
/// Σ w·u_b shares the field of −FΔt, which the force computed from it replaces.
#[derive(Clone, Copy, Debug, Default)]
#[repr(C, align(64))]
pub(super) struct Spread {
    /// Weights of the fluid corners (0 for boundary corners).
    weights: [f64; 8],
    /// Before the force ([`Ctx::force_of`]): Σ w·u_b of the boundary corners (lattice units);
    /// after it, −FΔt (lattice momentum).
    m: [f64; 3],
    /// Summed weight of the boundary corners.
    boundary_weight: f64,
    /// Offsets y·nx + x within a z-plane of the corners c & 3 (corner c: x from bit 0, y from
    /// bit 1, z from bit 2, as in [`super::interpolation::stencil`]).
    xy: [u32; 4],
    /// z of the lower (c < 4) and upper corners.
    z: [u32; 2],
    coupled: bool,
}

const _: () = assert!(std::mem::size_of::<Spread>() == 128);

/// A node offset or plane index as stored in a [`Spread`] (below 2³², checked by
/// [`super::Coupling::new`]).
#[inline(always)]
fn narrow(k: usize) -> u32 {
    debug_assert!(k <= u32::MAX as usize);
    k as u32
}

impl Spread {
    /// The stencil `st` of a block whose rows hold `nx` nodes.
    #[inline(always)]
    pub(super) fn set(&mut self, st: &Stencil, nx: usize) {
        self.xy = std::array::from_fn(|c| narrow(st.coords[c][1] * nx + st.coords[c][0]));
        self.z = [narrow(st.coords[0][2]), narrow(st.coords[4][2])];
        self.weights = st.weights;
        self.boundary_weight = st.boundary_weight;
        self.m = st.boundary_velocity;
    }

    /// The planes of the lower and upper corners.
    #[inline(always)]
    fn planes(&self) -> [usize; 2] {
        self.z.map(|z| z as usize)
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
        self.z[c >> 2] as usize * plane + self.xy[c & 3] as usize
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
                sp.xy[c] = narrow(y[c >> 1] * nx + x[c & 1]);
            }
            sp.z = z.map(narrow);
            sp.boundary_weight = 0.0;
            sp.m = [0.0; 3];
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
                sp.xy[c] = narrow(ax[1].node[c >> 1] * nx + ax[0].node[c & 1]);
            }
            sp.z = ax[2].node.map(narrow);
            sp.boundary_weight = 0.0;
            sp.m = [0.0; 3];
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
        let u: [f64; 3] = std::array::from_fn(|k| u[k] + sp.m[k]);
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
    ///
    /// # Safety
    /// With `X8`, the CPU must support AVX-512F/DQ, AVX2 and FMA.
    #[inline(always)]
    unsafe fn chunk<const S: bool, const F: bool, const X8: bool>(
        &self,
        i0: usize,
        o: ChunkOut,
        u_nodes: &[[f64; 3]],
    ) -> bool {
        #[cfg(target_arch = "x86_64")]
        if X8 && S && F && self.x8_fits(u_nodes) {
            // The common case eight particles at a time: no walls, no solids, all coupled.
            let groups = o.spread.chunks_mut(LANES).zip(o.forces.chunks_mut(LANES));
            for (g, ((sg, fg), pg)) in groups.zip(o.planes.chunks_mut(LANES)).enumerate() {
                let i = i0 + g * LANES;
                let z = if self.kt > 0.0 {
                    self.noise_of(i, sg.len())
                } else {
                    [[0.0; LANES]; 3]
                };
                // SAFETY: forwarded from the caller; `x8_fits` checked the node count.
                unsafe { periodic_x8_avx512(self, i, &z, u_nodes, sg, fg, pg) };
            }
            return false;
        }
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
                *pl = if s.coupled {
                    s.planes()
                } else {
                    [UNCOUPLED; 2]
                };
                walls |= s.coupled & (s.boundary_weight != 0.0);
            }
        }
        walls
    }

    /// Whether [`periodic_x8_avx512`] applies: a periodic undivided fluid without solids, every
    /// particle coupled, the velocities of all nodes, and 3·nodes below 2³¹ (i32 offsets).
    #[inline(always)]
    fn x8_fits(&self, u_nodes: &[[f64; 3]]) -> bool {
        let len = self.block.len();
        self.periodic
            && self.split.is_none()
            && self.p.coupled.is_none()
            && u_nodes.len() == len
            && 3 * len < 1 << 31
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
            // SAFETY (both): a fluid's kernel variant is one this CPU supports (checked when
            // set); the AVX2 variant includes AVX2 and FMA, the AVX-512 one AVX-512F/DQ too.
            #[cfg(target_arch = "x86_64")]
            KernelVariant::Avx2 => unsafe { chunk_avx2::<S, F>(self, i0, o, u_nodes) },
            #[cfg(target_arch = "x86_64")]
            KernelVariant::Avx512 => unsafe { chunk_avx512::<S, F>(self, i0, o, u_nodes) },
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
    /// corners, or `None` if `check` (of a chunk's particles) failed for a chunk, which is then
    /// left unwritten. With `buckets` (the particles taken in index order), also fills them for
    /// [`deposit`] chunk by chunk, if a segment is a chunk (the returned flag says whether).
    pub fn forces(
        &self,
        spread: &mut [Spread],
        out: &mut [[f64; 3]],
        planes: &mut [[usize; 2]],
        u_nodes: &[[f64; 3]],
        with_stencils: bool,
        Also { check, buckets }: Also,
    ) -> (Option<bool>, bool) {
        let run = |k: usize, o: ChunkOut| {
            let i0 = k * CHUNK;
            if check.is_some_and(|ok| !ok(i0..i0 + o.forces.len())) {
                return None;
            }
            Some(if with_stencils {
                self.run_chunk::<true, true>(i0, o, u_nodes)
            } else {
                self.run_chunk::<false, true>(i0, o, u_nodes)
            })
        };
        let join = |a: Option<bool>, b: Option<bool>| Some(a? | b?);
        let n = out.len();
        let tasks = out.par_chunks_mut(CHUNK).zip(spread.par_chunks_mut(CHUNK));
        let tasks = tasks.zip(planes.par_chunks_mut(CHUNK));
        if let Some((b, nz)) = buckets {
            if b.prepare(nz, n) {
                let lists = b
                    .ends
                    .par_chunks_mut(nz)
                    .zip(b.items.par_chunks_mut(2 * CHUNK));
                let walls = tasks
                    .zip(lists)
                    .enumerate()
                    .map(|(k, (((forces, spread), planes), (ends, items)))| {
                        let o = ChunkOut {
                            spread,
                            nodes: &mut [],
                            forces,
                            planes: &mut *planes,
                        };
                        let w = run(k, o)?;
                        let i0 = k * CHUNK;
                        fill_segment(ends, items, i0..i0 + planes.len(), |j| (j, planes[j - i0]));
                        Some(w)
                    })
                    .reduce(|| Some(false), join);
                return (walls, true);
            }
        }
        let walls = tasks
            .enumerate()
            .map(|(k, ((forces, spread), planes))| {
                let o = ChunkOut {
                    spread,
                    nodes: &mut [],
                    forces,
                    planes,
                };
                run(k, o)
            })
            .reduce(|| Some(false), join);
        (walls, false)
    }
}

/// What [`Ctx::forces`] does besides the forces, in the same parallel pass.
#[derive(Default)]
pub(super) struct Also<'c> {
    /// The checks of a chunk's particles (a range of indices).
    pub check: Option<&'c (dyn Fn(std::ops::Range<usize>) -> bool + Sync)>,
    /// Buckets to fill (the particles taken in index order), and the number of planes.
    pub buckets: Option<(&'c mut Buckets, usize)>,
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
    // SAFETY: without X8 no optional instructions.
    unsafe { ctx.chunk::<S, F, false>(i0, o, u_nodes) }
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
    // SAFETY: without X8 no AVX-512.
    unsafe { ctx.chunk::<S, F, false>(i0, o, u_nodes) }
}

/// # Safety
/// The CPU must support AVX-512F/DQ, AVX2 and FMA.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
unsafe fn chunk_avx512<const S: bool, const F: bool>(
    ctx: &Ctx,
    i0: usize,
    o: ChunkOut,
    u_nodes: &[[f64; 3]],
) -> bool {
    // SAFETY: forwarded from the caller.
    unsafe { ctx.chunk::<S, F, true>(i0, o, u_nodes) }
}

/// [`Ctx::stencil_of`], [`Ctx::force_of`] and the planes of [`Ctx::chunk`] for the particles
/// i0 .. i0 + `sg.len()` (at most eight, lanes past the end repeat the last particle and are
/// dropped) of a periodic fluid ([`Ctx::x8_fits`]), unit noise `z`, in the lanes of 512-bit
/// vectors: the same IEEE operations in the same order (multiplies and adds unfused), hence
/// bitwise the same stencils, forces and −FΔt.
///
/// # Safety
/// The CPU must support AVX-512F/DQ and AVX2; `ctx.x8_fits(u_nodes)`.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx512f,avx512dq,avx2,fma")]
#[inline]
unsafe fn periodic_x8_avx512(
    ctx: &Ctx,
    i0: usize,
    z: &[[f64; LANES]; 3],
    u_nodes: &[[f64; 3]],
    sg: &mut [Spread],
    fg: &mut [[f64; 3]],
    pg: &mut [[usize; 2]],
) {
    use std::arch::x86_64::*;
    const L: usize = 8;
    let len = sg.len();
    debug_assert!(len <= L && fg.len() == len && pg.len() == len);
    // SAFETY: loads and stores of whole arrays of 8 (or 24) values (`fg` when it holds 8); the
    // masked loads read nodes below `u_nodes.len()` (each coordinate below its axis length,
    // x8_fits).
    unsafe {
        let idx = |v: [i64; 8]| _mm512_loadu_si512(v.as_ptr() as *const __m512i);
        // 8 particles' [f64; 3] as x, y and z vectors.
        let soa = |src: &[[f64; 3]]| -> [__m512d; 3] {
            let mut tmp = [[0.0f64; 3]; L];
            let s: &[[f64; 3]] = if len == L {
                &src[i0..i0 + L]
            } else {
                for (l, t) in tmp.iter_mut().enumerate() {
                    *t = src[i0 + l.min(len - 1)];
                }
                &tmp
            };
            let p = s.as_ptr() as *const f64;
            let (a, b, c) = (
                _mm512_loadu_pd(p),
                _mm512_loadu_pd(p.add(8)),
                _mm512_loadu_pd(p.add(16)),
            );
            let two = |i: [i64; 8], j: [i64; 8]| {
                _mm512_permutex2var_pd(_mm512_permutex2var_pd(a, idx(i), b), idx(j), c)
            };
            [
                two([0, 3, 6, 9, 12, 15, 0, 0], [0, 1, 2, 3, 4, 5, 10, 13]),
                two([1, 4, 7, 10, 13, 0, 0, 0], [0, 1, 2, 3, 4, 8, 11, 14]),
                two([2, 5, 8, 11, 14, 0, 0, 0], [0, 1, 2, 3, 4, 9, 12, 15]),
            ]
        };
        let set = _mm512_set1_pd;
        let n = ctx.block.shape.map(|n| n as i32);
        // periodic_axis per axis: lower and upper node (i32 lanes), weights 1 − d and d.
        let r = soa(ctx.p.positions);
        let (mut lo, mut hi) = ([_mm256_setzero_si256(); 3], [_mm256_setzero_si256(); 3]);
        let (mut w0, mut w1) = ([set(0.0); 3], [set(0.0); 3]);
        for a in 0..3 {
            let s = _mm512_sub_pd(_mm512_div_pd(r[a], set(ctx.agrid)), set(0.5));
            let f = _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(s);
            let d = _mm512_sub_pd(s, f);
            (w0[a], w1[a]) = (_mm512_sub_pd(set(1.0), d), d);
            // periodic_axis's `f as i64` where that lies in 0..n (beyond i32: 0x8000_0000).
            let mut fi = _mm512_cvttpd_epi32(f);
            let na = _mm256_set1_epi32(n[a]);
            let inside = _mm256_andnot_si256(
                _mm256_cmpgt_epi32(_mm256_setzero_si256(), fi),
                _mm256_cmpgt_epi32(na, fi),
            );
            if _mm256_movemask_epi8(inside) != -1 {
                // Positions outside the box (rare): periodic_axis's remainder.
                let mut fl = [0.0; L];
                _mm512_storeu_pd(fl.as_mut_ptr(), f);
                let i: [i32; L] = fl.map(|f| (f as i64).rem_euclid(n[a] as i64) as i32);
                fi = _mm256_loadu_si256(i.as_ptr() as *const __m256i);
            }
            lo[a] = fi;
            let up = _mm256_add_epi32(fi, _mm256_set1_epi32(1));
            hi[a] = _mm256_andnot_si256(_mm256_cmpeq_epi32(up, na), up);
        }
        // Corner c: x from bit 0, y from bit 1, z from bit 2; w = w_x·w_y·w_z in that order.
        let pick = |lo: &[__m256i; 3], hi: &[__m256i; 3], a: usize, bit: usize| {
            if bit == 0 {
                lo[a]
            } else {
                hi[a]
            }
        };
        let wsel = |a: usize, bit: usize| if bit == 0 { w0[a] } else { w1[a] };
        let mut w = [set(0.0); 8];
        let mut xy = [_mm256_setzero_si256(); 4];
        for q in 0..4 {
            let wxy = _mm512_mul_pd(wsel(0, q & 1), wsel(1, q >> 1));
            w[q] = _mm512_mul_pd(wxy, w0[2]);
            w[q + 4] = _mm512_mul_pd(wxy, w1[2]);
            let (x, y) = (pick(&lo, &hi, 0, q & 1), pick(&lo, &hi, 1, q >> 1));
            xy[q] = _mm256_add_epi32(_mm256_mullo_epi32(y, _mm256_set1_epi32(n[0])), x);
        }
        let plane = _mm256_set1_epi32(n[0] * n[1]);
        let zp = [
            _mm256_mullo_epi32(lo[2], plane),
            _mm256_mullo_epi32(hi[2], plane),
        ];
        // u(r) = Σ_c w_c u_c per particle, x, y and z in the lanes of a 256-bit vector (a
        // masked load per corner: faster than gathers), then + 0.0 (force_of's boundary
        // share: it turns −0 into +0).
        let base = u_nodes.as_ptr() as *const f64;
        let mut wl = [[0.0; L]; 8];
        let mut nodes = [[0i32; L]; 8];
        for c in 0..8 {
            _mm512_storeu_pd(wl[c].as_mut_ptr(), w[c]);
            let node = _mm256_add_epi32(zp[c >> 2], xy[c & 3]);
            let at = _mm256_add_epi32(node, _mm256_add_epi32(node, node));
            _mm256_storeu_si256(nodes[c].as_mut_ptr() as *mut __m256i, at);
        }
        let xyz = _mm256_setr_epi64x(-1, -1, -1, 0);
        let mut ul = [[0.0; 4]; L];
        for (l, ul) in ul.iter_mut().enumerate() {
            let mut acc = _mm256_setzero_pd();
            for c in 0..8 {
                let v = _mm256_maskload_pd(base.add(nodes[c][l] as usize), xyz);
                acc = _mm256_add_pd(acc, _mm256_mul_pd(_mm256_set1_pd(wl[c][l]), v));
            }
            _mm256_storeu_pd(ul.as_mut_ptr(), acc);
        }
        let u: [__m512d; 3] = std::array::from_fn(|k| {
            let uk: [f64; L] = std::array::from_fn(|l| ul[l][k]);
            _mm512_add_pd(_mm512_loadu_pd(uk.as_ptr()), set(0.0))
        });
        // F = −Γ(v − u_scale·u) + ξ and −FΔt·p_scale, as force_of.
        let (g, amp) = match ctx.p.friction {
            Some(fr) => {
                let g: [f64; L] = std::array::from_fn(|l| fr[i0 + l.min(len - 1)]);
                let g = _mm512_loadu_pd(g.as_ptr());
                let a = _mm512_div_pd(_mm512_mul_pd(set(2.0 * ctx.kt), g), set(ctx.dt));
                (g, _mm512_sqrt_pd(a))
            }
            None => (set(ctx.friction), set(ctx.amplitude)),
        };
        let neg = |x: __m512d| _mm512_xor_pd(x, set(-0.0));
        let v = soa(ctx.p.velocities);
        let mut o = [set(0.0); 3];
        let mut m = [set(0.0); 3];
        for k in 0..3 {
            let xi = if ctx.kt > 0.0 {
                _mm512_mul_pd(amp, _mm512_loadu_pd(z[k].as_ptr()))
            } else {
                set(0.0)
            };
            let du = _mm512_sub_pd(v[k], _mm512_mul_pd(set(ctx.u_scale), u[k]));
            o[k] = _mm512_add_pd(_mm512_mul_pd(neg(g), du), xi);
            m[k] = _mm512_mul_pd(_mm512_mul_pd(neg(o[k]), set(ctx.dt)), set(ctx.p_scale));
        }
        // The forces back to [f64; 3] per particle.
        let two = |i: [i64; 8], j: [i64; 8]| {
            _mm512_permutex2var_pd(_mm512_permutex2var_pd(o[0], idx(i), o[1]), idx(j), o[2])
        };
        let aos = [
            two([0, 8, 0, 1, 9, 0, 2, 10], [0, 1, 8, 3, 4, 9, 6, 7]),
            two([0, 3, 11, 0, 4, 12, 0, 5], [10, 1, 2, 11, 4, 5, 12, 7]),
            two([13, 0, 6, 14, 0, 7, 15, 0], [0, 13, 2, 3, 14, 5, 6, 15]),
        ];
        let mut tmp = [[0.0f64; 3]; L];
        // Straight into `fg` when it holds eight (no copy call).
        let p = if len == L {
            fg.as_mut_ptr()
        } else {
            tmp.as_mut_ptr()
        } as *mut f64;
        for (j, v) in aos.into_iter().enumerate() {
            _mm512_storeu_pd(p.add(8 * j), v);
        }
        if len < L {
            fg.copy_from_slice(&tmp[..len]);
        }
        // The stencils and −FΔt into the spreads, lane by lane.
        let mut ml = [[0.0; L]; 3];
        for (k, mk) in ml.iter_mut().enumerate() {
            _mm512_storeu_pd(mk.as_mut_ptr(), m[k]);
        }
        let mut xyl = [[0i32; L]; 4];
        for (q, x) in xyl.iter_mut().enumerate() {
            _mm256_storeu_si256(x.as_mut_ptr() as *mut __m256i, xy[q]);
        }
        let mut zl = [[0i32; L]; 2];
        for (h, x) in zl.iter_mut().enumerate() {
            _mm256_storeu_si256(x.as_mut_ptr() as *mut __m256i, [lo[2], hi[2]][h]);
        }
        for (l, (s, pl)) in sg.iter_mut().zip(pg.iter_mut()).enumerate() {
            s.xy = std::array::from_fn(|q| xyl[q][l] as u32);
            s.z = [zl[0][l] as u32, zl[1][l] as u32];
            s.weights = std::array::from_fn(|c| wl[c][l]);
            s.boundary_weight = 0.0;
            s.m = std::array::from_fn(|k| ml[k][l]);
            s.coupled = true;
            // From the lanes, not read back from `s` (a store-forwarding stall).
            *pl = [zl[0][l] as usize, zl[1][l] as usize];
        }
    }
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
    /// Size the buckets for `n` particles over `nz` planes; returns whether a segment is one
    /// [`CHUNK`] (then [`Ctx::forces`] can fill them, segment k with chunk k).
    fn prepare(&mut self, nz: usize, n: usize) -> bool {
        // At least 4 particles per plane per segment, so the lists cost O(n) to walk.
        self.seg = (4 * nz).max(CHUNK).next_multiple_of(CHUNK);
        self.nz = nz;
        let segs = n.div_ceil(self.seg).max(1);
        self.ends.resize(segs * nz, 0);
        self.items.resize(segs * 2 * self.seg, 0);
        self.seg == CHUNK && n > 0
    }

    /// Bucket the particles by their `planes` ([`Ctx::forces`]), taken in increasing id
    /// (`order`, `None`: the indices).
    fn fill(&mut self, nz: usize, planes: &[[usize; 2]], order: Option<&[usize]>) {
        let n = planes.len();
        self.prepare(nz, n);
        let seg = self.seg;
        let tasks = self
            .ends
            .par_chunks_mut(nz)
            .zip(self.items.par_chunks_mut(2 * seg));
        tasks.enumerate().for_each(|(t, (ends, items))| {
            let js = t * seg..((t + 1) * seg).min(n);
            fill_segment(ends, items, js, |j| {
                let i = order.map_or(j, |o| o[j]);
                (i, planes[i])
            });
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

/// One segment of [`Buckets`]: its lists `ends` and `items` of the particles js (positions in
/// id order), `at(j)` giving particle index and planes.
#[inline(always)]
fn fill_segment(
    ends: &mut [usize],
    items: &mut [usize],
    js: std::ops::Range<usize>,
    at: impl Fn(usize) -> (usize, [usize; 2]),
) {
    // Counting sort by plane: counts, starts, then the entries in id order.
    ends.fill(0);
    for j in js.clone() {
        let (_, [z0, z1]) = at(j);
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
        let (i, [z0, z1]) = at(j);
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
    // One length for the three, so that one bounds check covers them.
    let len = fx.len();
    let (fy, fz) = (&mut fy[..len], &mut fz[..len]);
    for h in h0..h1 {
        // Row by row (corners 4h + 2r, 4h + 2r + 1); per node the corners' order.
        for r in 0..2 {
            let c = 4 * h + 2 * r;
            let (q0, q1) = (s.xy[2 * r] as usize, s.xy[2 * r + 1] as usize);
            if q1 == q0 + 1 && q1 < len {
                // Two neighbouring nodes: a pair of lanes, f += w·m in each.
                let w = [s.weights[c], s.weights[c + 1]];
                for (f, m) in [(&mut *fx, s.m[0]), (&mut *fy, s.m[1]), (&mut *fz, s.m[2])] {
                    // SAFETY: q0 + 1 = q1 < len = f.len().
                    unsafe { add_pair(f.as_mut_ptr().add(q0), w, m) };
                }
            } else {
                for (w, q) in [(s.weights[c], q0), (s.weights[c + 1], q1)] {
                    fx[q] += w * s.m[0];
                    fy[q] += w * s.m[1];
                    fz[q] += w * s.m[2];
                }
            }
        }
    }
}

/// p[j] += w[j]·m for j = 0, 1 (SSE2 on x86-64: the same two multiplies and adds).
///
/// # Safety
/// p and p + 1 must be valid for reads and writes.
#[inline(always)]
unsafe fn add_pair(p: *mut f64, w: [f64; 2], m: f64) {
    #[cfg(target_arch = "x86_64")]
    // SAFETY: forwarded from the caller; SSE2 is in the x86-64 baseline.
    unsafe {
        use std::arch::x86_64::*;
        let v = _mm_add_pd(
            _mm_loadu_pd(p),
            _mm_mul_pd(_mm_loadu_pd(w.as_ptr()), _mm_set1_pd(m)),
        );
        _mm_storeu_pd(p, v);
    }
    #[cfg(not(target_arch = "x86_64"))]
    // SAFETY: forwarded from the caller.
    unsafe {
        *p += w[0] * m;
        *p.add(1) += w[1] * m;
    }
}

/// Items the deposit fetches its records ahead.
const PREFETCH: usize = 4;

/// Fetch the cache lines of `s` (a hint: no effect on results).
#[inline(always)]
fn prefetch(s: &Spread) {
    #[cfg(target_arch = "x86_64")]
    {
        use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};
        let p = s as *const Spread as *const i8;
        // SAFETY: a prefetch never faults; the addresses lie within `s`.
        unsafe {
            _mm_prefetch::<_MM_HINT_T0>(p);
            _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(64));
            _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(std::mem::size_of::<Spread>() - 1));
        }
    }
}

/// Add every coupled particle's −FΔt (`Spread::m`, lattice momentum) with its stencil weights to
/// the force field `ff` in the order of the module docs (the stencils' node indices count in
/// its ghosted shape); `planes` as [`Ctx::forces`] wrote them, `by_id` lists the particle
/// indices in increasing id (`None`: ids are the indices), `filled` whether [`Ctx::forces`]
/// filled the buckets already. Returns the boundary corners' share, summed in id order, if
/// `any_walls` (else there is none).
pub(super) fn deposit(
    spread: &[Spread],
    planes: &[[usize; 2]],
    (by_id, filled): (Option<&[usize]>, bool),
    any_walls: bool,
    buckets: &mut Buckets,
    ff: &mut ForceField,
) -> [f64; 3] {
    if !filled {
        buckets.fill(ff.ghosted_shape()[2], planes, by_id);
    }
    let buckets = &*buckets;
    let plane_of = |k: usize, [fx, fy, fz]: [&mut [f64]; 3]| {
        for t in 0..buckets.segments() {
            let list = buckets.plane(t, k);
            for (j, &e) in list.iter().enumerate() {
                if let Some(&a) = list.get(j + PREFETCH) {
                    prefetch(&spread[a >> 2]);
                }
                let (i, h0, h1) = from_entry(e);
                add_to_plane(&spread[i], (h0, h1), fx, fy, fz);
            }
        }
    };
    ff.par_planes_mut().for_each(|(k, f)| plane_of(k, f));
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
                    sp.m.map(f64::to_bits),
                    st.boundary_velocity.map(f64::to_bits)
                );
            }
        }
    }

    /// The AVX-512 lanes of a periodic fluid give bitwise the stencils, planes, forces and
    /// −FΔt of the scalar chunk: positions beyond the box on every side and on nodes, a
    /// partial group of lanes, default and per-particle friction, athermal and thermal.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn x8_lanes_equal_the_scalar_chunk() {
        if !KernelVariant::Avx512.available() {
            return;
        }
        let block = Block::whole([7, 5, 6]).unwrap();
        let walls = Walls::default();
        let n = CHUNK + 13;
        let f = |i: usize, s: f64| (i as f64 * s).fract();
        let (a, l) = (0.7, [7.0 * 0.7, 5.0 * 0.7, 6.0 * 0.7]);
        let pos: Vec<[f64; 3]> = (0..n)
            .map(|i| match i % 7 {
                // On a node, on the box faces, far outside (both signs).
                0 => [0.5 * a, 2.5 * a, l[2] - 0.5 * a],
                1 => [0.0, l[1], -0.0],
                2 => [-3.0 * l[0] - f(i, 0.3), 1e3 * l[1] + 0.1, -1e-17],
                _ => [f(i, 0.618) * l[0], f(i, 0.377) * l[1], f(i, 0.131) * l[2]],
            })
            .collect();
        let vel: Vec<[f64; 3]> = (0..n).map(|i| [f(i, 0.3) - 0.5, 1e-3, -0.0]).collect();
        let u: Vec<[f64; 3]> = (0..block.len())
            .map(|k| {
                [
                    f(k, 0.71) - 0.5,
                    1e-2 * f(k, 0.29),
                    if k % 3 == 0 { -0.0 } else { 0.1 },
                ]
            })
            .collect();
        let fr: Vec<f64> = (0..n).map(|i| 0.1 + f(i, 0.41)).collect();
        let ids: Vec<u64> = (0..n as u64).map(|i| (i * 7919) % 10007).collect();
        for (kt, friction, ids) in [
            (0.0, None, None),
            (1.5, None, Some(&ids[..])),
            (1.5, Some(&fr[..]), None),
        ] {
            let ctx = Ctx {
                p: Particles {
                    positions: &pos,
                    velocities: &vel,
                    ids,
                    friction,
                    coupled: None,
                },
                agrid: a,
                u_scale: 1.3,
                p_scale: 0.9,
                dt: 0.25,
                kt,
                friction: 0.6,
                amplitude: noise_amplitude(kt, 0.6, 0.25),
                ..lattice_ctx(&block, &walls, &pos, &vel, None)
            };
            for (i0, len) in [(0, CHUNK), (CHUNK, 13)] {
                let run = |x8: bool| {
                    let mut spread = vec![Spread::default(); len];
                    let mut forces = vec![[0.0; 3]; len];
                    let mut planes = vec![[0; 2]; len];
                    let o = ChunkOut {
                        spread: &mut spread,
                        nodes: &mut [],
                        forces: &mut forces,
                        planes: &mut planes,
                    };
                    // SAFETY: AVX-512 checked above.
                    unsafe {
                        if x8 {
                            chunk_avx512::<true, true>(&ctx, i0, o, &u)
                        } else {
                            chunk_portable::<true, true>(&ctx, i0, o, &u)
                        }
                    };
                    let bits = |x: &[f64]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                    let sp: Vec<_> = spread
                        .iter()
                        .map(|s| {
                            let w = [&s.weights[..], &s.m, &[s.boundary_weight]].concat();
                            (s.xy, s.z, s.coupled, bits(&w))
                        })
                        .collect();
                    (sp, bits(forces.as_flattened()), planes)
                };
                let (want, got) = (run(false), run(true));
                for j in 0..len {
                    assert_eq!(got.0[j], want.0[j], "spread of particle {}", i0 + j);
                }
                assert_eq!(got.1, want.1, "forces");
                assert_eq!(got.2, want.2, "planes");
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
