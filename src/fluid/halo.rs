//! The ghost layers of a split fluid (docs/physics.md §6): the pull n_i(x) = n*_i(x − c_i)
//! of a node on the block's face reads the neighbour's populations, kept in one ghost row
//! (y), plane (z) or column (x) per split axis.
//!
//! Exchange, after every step: along x, then y, then z, each rank sends its boundary layer's
//! populations of the five directions that cross the face to the neighbour's ghost layer; the
//! y and z layers include the ghosts filled before, so edge and corner sources travel in two
//! or three hops with face neighbours only. The reverse exchange (z, y, x) returns populations
//! written into ghosts (`set_populations_at` stores n_i(x) at the source node x − c_i, which
//! may be the neighbour's) to their owners, only those written (a flag per value): the
//! owner writes the others itself (bounce-back next to a wall or solid stores at the source).
//! An axis that is not split keeps its periodic wrap inside the block (no copies).

use super::{Culprits, Fluid, Grid, NodeReport, StepStats, XPAD};
use crate::comm::{as_bytes, as_bytes_mut, fill_halo, Pending, Reduce, Transport};
use crate::error::Result;
use crate::lattice::d3q19::{C, Q};
use crate::lattice::memory::Pod;
use crate::lattice::subdomain::Subdomain;
use crate::lattice::Block;

/// What the ghost layers hold, in increasing need of an exchange.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord)]
pub(super) enum Ghosts {
    /// The neighbours' current populations.
    Fresh,
    /// Owned populations changed since the last exchange.
    Stale,
    /// Populations were also written into ghosts: they go back to their owners first.
    Written,
}

/// One face's exchange: stored index ranges (start, len) sent and received, the peers, the tag.
struct Face {
    send: Vec<(usize, usize)>,
    recv: Vec<(usize, usize)>,
    to: usize,
    from: usize,
    tag: u32,
}

/// The forward exchange of one axis under way (both faces): where the received values go, and
/// the transfers.
pub(super) struct AxisExchange {
    pending: Vec<(Vec<(usize, usize)>, Pending)>,
}

/// Tags of the solid mask's halo.
const MASK_TAG: u32 = 100;

/// Message tag of axis `a`, direction sign `c`, forward or reverse.
fn tag(a: usize, c: i32, reverse: bool) -> u32 {
    (2 * a + usize::from(c > 0) + 6 * usize::from(reverse)) as u32
}

/// The directions crossing a face of `axis` with c_axis = `c`.
fn crossing(axis: usize, c: i32) -> impl Iterator<Item = usize> {
    (0..Q).filter(move |&i| C[i][axis] == c)
}

impl Fluid {
    /// Make the ghosts current before a step or a velocity pass: the reverse exchange if any
    /// rank wrote into its ghosts, the forward one if any rank's populations changed.
    /// Collective; nothing to do for an undivided lattice.
    pub(crate) fn refresh_ghosts(&mut self) -> Result<()> {
        if !self.sub.is_split() {
            return Ok(());
        }
        let mut need = [self.ghosts as u8 as f64];
        self.comm.all_reduce(&mut need, Reduce::Max)?;
        if need[0] >= Ghosts::Written as u8 as f64 {
            self.exchange_ghosts(true)?;
        }
        if need[0] >= Ghosts::Stale as u8 as f64 {
            self.exchange_ghosts(false)?;
        }
        Ok(())
    }

    /// The forward (`reverse = false`) or reverse ghost exchange of the current grid.
    pub(super) fn exchange_ghosts(&mut self, reverse: bool) -> Result<()> {
        if !self.sub.is_split() {
            return Ok(());
        }
        let mut f = std::mem::take(&mut self.f);
        let r = match &mut f {
            Grid::F64(g) => self.exchange_in(g, reverse),
            Grid::F32(g) => self.exchange_in(g, reverse),
        };
        self.f = f;
        r?;
        self.ghosts = Ghosts::Fresh;
        Ok(())
    }

    fn exchange_in<T: Pod + Default>(&mut self, g: &mut [T], reverse: bool) -> Result<()> {
        if reverse {
            for a in self.split_axes().into_iter().rev() {
                for c in [1, -1] {
                    self.exchange_back(g, a, c)?;
                }
            }
        } else {
            for a in self.split_axes() {
                let x = self.start_axis(g, a)?;
                self.finish_axis(g, x)?;
            }
        }
        self.ghost_writes.clear();
        Ok(())
    }

    /// The split axes, in the order of the forward exchange (x, y, z).
    pub(super) fn split_axes(&self) -> Vec<usize> {
        (0..3).filter(|&a| self.sub.split(a)).collect()
    }

    /// Start the forward exchange across both faces of `axis` (see [`Fluid::exchange_face`]):
    /// the boundary layers of `g` are packed now, so `g` may change before the finish except
    /// in its ghost layers of `axis`, which [`Fluid::finish_axis`] fills.
    pub(super) fn start_axis<T: Pod>(&self, g: &[T], axis: usize) -> Result<AxisExchange> {
        let mut pending = Vec::with_capacity(2);
        for c in [1, -1] {
            let f = self.face(axis, c, false);
            let size = std::mem::size_of::<T>();
            let mut pack = Vec::with_capacity(f.send.iter().map(|&(_, l)| l).sum::<usize>() * size);
            for &(s, l) in &f.send {
                pack.extend_from_slice(as_bytes(&g[s..s + l]));
            }
            let len = f.recv.iter().map(|&(_, l)| l).sum::<usize>() * size;
            let p = self.comm.start_sendrecv(pack, f.to, len, f.from, f.tag)?;
            pending.push((f.recv, p));
        }
        Ok(AxisExchange { pending })
    }

    /// Wait for the exchange of [`Fluid::start_axis`] and fill the ghost layers of `g`.
    pub(super) fn finish_axis<T: Pod>(&self, g: &mut [T], x: AxisExchange) -> Result<()> {
        for (recv, p) in x.pending {
            let got = self.comm.finish_sendrecv(p)?;
            let mut k = 0;
            for (s, l) in recv {
                let b = l * std::mem::size_of::<T>();
                as_bytes_mut(&mut g[s..s + l]).copy_from_slice(&got[k..k + b]);
                k += b;
            }
        }
        Ok(())
    }

    /// Whether stored index k is a ghost (outside the owned nodes of the grid).
    fn is_ghost(&self, k: usize) -> bool {
        let [nx, ny, nz] = self.sub.block.shape;
        let [_, hy, hz] = self.halo;
        let (xs, row) = (k % self.sx, k / self.sx);
        let (ys, zs) = ((row / Q) % self.rows_s, row / Q / self.rows_s);
        !((XPAD..XPAD + nx).contains(&xs)
            && (hy..hy + ny).contains(&ys)
            && (hz..hz + nz).contains(&zs))
    }

    /// Stored index ranges (start, len) of layer `at` (stored coordinate) along `axis`, for
    /// the directions crossing with c_axis = `c`: along x single values, whole stored rows
    /// (x ghosts included) along y and z. The other axes span the owned nodes, plus the
    /// ghosts of the axes exchanged before this one.
    fn layer(&self, axis: usize, at: usize, c: i32) -> Vec<(usize, usize)> {
        let [_, hy, hz] = self.halo;
        let [_, ny, nz] = self.sub.block.shape;
        let (rows, sx) = (self.rows_s, self.sx);
        let owned = |h: usize, n: usize| h..h + n;
        let mut out = Vec::new();
        let at_row =
            |out: &mut Vec<(usize, usize)>, zs: usize, ys: usize, len: usize, x0: usize| {
                for i in crossing(axis, c) {
                    out.push((((zs * rows + ys) * Q + i) * sx + x0, len));
                }
            };
        match axis {
            0 => {
                for zs in owned(hz, nz) {
                    for ys in owned(hy, ny) {
                        at_row(&mut out, zs, ys, 1, at);
                    }
                }
            }
            1 => {
                for zs in owned(hz, nz) {
                    at_row(&mut out, zs, at, sx, 0);
                }
            }
            _ => {
                for ys in 0..rows {
                    at_row(&mut out, at, ys, sx, 0);
                }
            }
        }
        out
    }

    /// The exchange across the faces of `axis` for the directions with c_axis = `c`: forward,
    /// the boundary layer they leave from goes to the ghost layer of the neighbour they enter;
    /// reverse, the ghost layer goes back to the boundary layer it was copied from.
    fn face(&self, axis: usize, c: i32, reverse: bool) -> Face {
        let n = self.sub.block.shape[axis];
        let h = self.halo[axis];
        // Stored coordinates: x counts from the row start (node 0 at XPAD), y and z from
        // the first ghost layer.
        let (first, last, lo_ghost, hi_ghost) = if axis == 0 {
            (XPAD, XPAD + n - 1, XPAD - 1, XPAD + n)
        } else {
            (h, h + n - 1, 0, h + n)
        };
        // Directions with c > 0 leave through the high face (from the last layer into the high
        // neighbour's low ghost layer); c < 0 through the low face.
        let [lo, hi] = self.sub.neighbours[axis];
        let (boundary, ghost, to, from) = if c > 0 {
            (last, lo_ghost, hi, lo)
        } else {
            (first, hi_ghost, lo, hi)
        };
        let (send_at, recv_at, to, from) = if reverse {
            (ghost, boundary, from, to)
        } else {
            (boundary, ghost, to, from)
        };
        Face {
            send: self.layer(axis, send_at, c),
            recv: self.layer(axis, recv_at, c),
            to,
            from,
            tag: tag(axis, c, reverse),
        }
    }

    /// The reverse exchange across one face (see [`Fluid::face`]): only the values the
    /// neighbour wrote; a value that lands in a ghost of this block travels on in the next
    /// reverse phase.
    fn exchange_back<T: Pod + Default>(&mut self, g: &mut [T], axis: usize, c: i32) -> Result<()> {
        let Face {
            send,
            recv,
            to,
            from,
            tag,
        } = self.face(axis, c, true);
        let pack: Vec<T> = send
            .iter()
            .flat_map(|&(s, l)| g[s..s + l].iter().copied())
            .collect();
        let mut got = vec![T::default(); recv.iter().map(|&(_, l)| l).sum()];
        self.comm
            .sendrecv(as_bytes(&pack), to, as_bytes_mut(&mut got), from, tag)?;
        let written: Vec<u8> = send
            .iter()
            .flat_map(|&(s, l)| s..s + l)
            .map(|k| u8::from(self.ghost_writes.contains(&k)))
            .collect();
        let mut flags = vec![0u8; got.len()];
        self.comm
            .sendrecv(&written, to, &mut flags, from, tag + 12)?;
        let dst = recv.iter().flat_map(|&(s, l)| s..s + l);
        for ((k, v), w) in dst.zip(got).zip(flags) {
            if w != 0 {
                g[k] = v;
                if self.is_ghost(k) {
                    self.ghost_writes.insert(k);
                }
            }
        }
        Ok(())
    }

    /// The stability statistics of the whole lattice: the extremes and sums of every
    /// subdomain's step (sums in rank order), so that every rank reaches the same verdict.
    pub(super) fn reduce_stats(&self, st: StepStats) -> Result<StepStats> {
        if !self.sub.is_split() {
            return Ok(st);
        }
        let bad = !st.finite || st.min_rho.is_nan();
        let mut ext = [-st.min_rho, st.max_u2, st.max_e, f64::from(u8::from(bad))];
        self.comm.all_reduce(&mut ext, Reduce::Max)?;
        let mut sum = [st.sum_e];
        self.comm.all_reduce(&mut sum, Reduce::Sum)?;
        Ok(StepStats {
            min_rho: -ext[0],
            max_u2: ext[1],
            max_e: ext[2],
            sum_e: sum[0],
            finite: ext[3] == 0.0,
            wall: st.wall,
        })
    }
}

/// The solid flags of `sub` and its ghost layer (layout of `Walls::ghost_solid`) from every
/// rank's own `solid` mask (empty: no solid node); empty if the lattice is not split or no
/// rank has a solid node. Collective.
pub(super) fn ghost_mask(
    sub: &Subdomain,
    comm: &dyn Transport,
    solid: &[bool],
) -> Result<Vec<bool>> {
    if !sub.is_split() {
        return Ok(Vec::new());
    }
    let mut any = [f64::from(u8::from(solid.iter().any(|&s| s)))];
    comm.all_reduce(&mut any, Reduce::Max)?;
    if any[0] == 0.0 {
        return Ok(Vec::new());
    }
    let n = sub.block.shape;
    let h: [usize; 3] = std::array::from_fn(|a| usize::from(sub.split(a)));
    let e: [usize; 3] = std::array::from_fn(|a| n[a] + 2 * h[a]);
    let mut m = vec![0u8; e.iter().product()];
    for z in 0..n[2] {
        for y in 0..n[1] {
            for x in 0..n[0] {
                let own = sub.block.node(x, y, z);
                let k = x + h[0] + e[0] * (y + h[1] + e[1] * (z + h[2]));
                m[k] = u8::from(!solid.is_empty() && solid[own]);
            }
        }
    }
    fill_halo(sub, comm, &mut m, 1, MASK_TAG)?;
    Ok(m.into_iter().map(|v| v != 0).collect())
}

/// The culprits of the whole lattice from every rank's own (`local`): the first non-finite node
/// in global order, the lowest density, the fastest node (ties: the first in global order),
/// the same on every rank. Collective.
pub(super) fn reduce_culprits(
    comm: &dyn Transport,
    block: &Block,
    local: Culprits,
) -> Result<Culprits> {
    let index = |n: &NodeReport| {
        let [gx, gy, _] = block.global;
        (n.xyz[0] + gx * (n.xyz[1] + gy * n.xyz[2])) as f64
    };
    let u2 = |n: &NodeReport| n.u.iter().map(|v| v * v).sum::<f64>();
    // The report of the node with global index `at` (exact: every other rank adds zeros).
    let share = |n: Option<NodeReport>, at: f64| -> Result<Option<NodeReport>> {
        if at == f64::INFINITY {
            return Ok(None);
        }
        let mine = n.filter(|n| index(n) == at);
        let mut v = [0.0; 7];
        if let Some(n) = mine {
            v = [
                n.xyz[0] as f64,
                n.xyz[1] as f64,
                n.xyz[2] as f64,
                n.rho,
                n.u[0],
                n.u[1],
                n.u[2],
            ];
        }
        comm.all_reduce(&mut v, Reduce::Sum)?;
        Ok(Some(NodeReport {
            xyz: [v[0] as usize, v[1] as usize, v[2] as usize],
            rho: v[3],
            u: [v[4], v[5], v[6]],
        }))
    };
    // The first node, in global order, of those whose key is extreme (`best` by `op`).
    let pick = |n: Option<NodeReport>, key: &dyn Fn(&NodeReport) -> f64, op: Reduce| {
        let mut k = [n.as_ref().map_or(f64::NAN, key)];
        comm.all_reduce(&mut k, op)?;
        let mut at = [n
            .filter(|n| key(n) == k[0])
            .map_or(f64::INFINITY, |n| index(&n))];
        comm.all_reduce(&mut at, Reduce::Min)?;
        share(n, at[0])
    };
    let mut first = [local.non_finite.as_ref().map_or(f64::INFINITY, index)];
    comm.all_reduce(&mut first, Reduce::Min)?;
    Ok(Culprits {
        non_finite: share(local.non_finite, first[0])?,
        lowest_density: pick(local.lowest_density, &|n| n.rho, Reduce::Min)?,
        fastest: pick(local.fastest, &u2, Reduce::Max)?,
    })
}
