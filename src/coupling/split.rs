//! The coupling of a fluid split over subdomains (`lattice::subdomain`), bitwise the coupling
//! of the undivided fluid for any split and any assignment of particles to ranks.
//!
//! Every rank passes the particles it holds (anywhere in the box; ids required, they key the
//! noise and order the deposit). Each particle is sent to every rank whose own nodes its
//! stencil touches; each such rank computes the particle's force from the node velocities of
//! its block and their one-node ghost layer (filled from the neighbours), the same numbers on
//! every rank, and spreads −FΔt onto its own nodes only, in increasing particle id like the
//! undivided deposit. Summing partial node sums across ranks instead would change the order of
//! the additions, and the result with the split. The rank owning the stencil's first corner
//! returns the force to the rank that passed the particle and counts the boundary corners'
//! momentum.

use super::interpolation::{axes, stencil_of_axes};
use super::kernel::{self, Spread};
use super::{Coupling, Particles, Scratch};
use crate::comm;
use crate::error::{Error, Result};
use crate::fluid::boundaries::Walls;
use crate::fluid::Fluid;
use crate::lattice::Block;

/// Tags of the particle and force messages, and of the velocity halo.
const PARTICLE_TAG: u32 = 300;
const FORCE_TAG: u32 = 302;
const VELOCITY_TAG: u32 = 310;

/// Words of a particle record: id, position, velocity, friction (NaN: the coupling's), index
/// at the rank that passed it, rank of the stencil's first corner.
const RECORD: usize = 10;

/// A split fluid needs the ids: they are global, indices are not.
pub(super) fn ids_given(p: &Particles) -> Result<()> {
    if p.ids.is_none() && !p.positions.is_empty() {
        return Err(Error::param(
            "ids",
            "not given",
            "are required with a fluid split over subdomains (the index of a particle differs \
             from rank to rank; ids key its noise)",
        ));
    }
    Ok(())
}

/// How a rank's block and its ghost layer sit in the global lattice.
pub(super) struct SplitMap {
    /// The whole lattice, for the stencil's axes.
    pub global: Block,
    /// The block and its ghost layer as a block of its own (offset unused).
    pub ext: Block,
    /// First node of the block in the global lattice, and the ghost depth per axis.
    offset: [usize; 3],
    halo: [usize; 3],
}

impl SplitMap {
    fn of(fluid: &Fluid) -> Self {
        let sub = fluid.subdomain();
        let b = &sub.block;
        let halo: [usize; 3] = std::array::from_fn(|a| usize::from(sub.split(a)));
        SplitMap {
            global: Block {
                global: b.global,
                offset: [0; 3],
                shape: b.global,
            },
            ext: Block {
                global: b.global,
                offset: [0; 3],
                shape: std::array::from_fn(|a| b.shape[a] + 2 * halo[a]),
            },
            offset: b.offset,
            halo,
        }
    }

    /// Index along `axis` in the block and ghost layer of global node `i` (which must lie there).
    #[inline]
    pub fn local(&self, axis: usize, i: usize) -> usize {
        let g = self.global.shape[axis];
        (i + g + self.halo[axis] - self.offset[axis]) % g
    }

    /// The stencil of position `r` (lattice units) into `sp`: the axes of the undivided
    /// lattice, the nodes in the block and ghost layer.
    #[inline]
    pub fn stencil(&self, walls: &Walls, r: [f64; 3], sp: &mut Spread) {
        let mut ax = axes(&self.global, walls, r);
        for (a, x) in ax.iter_mut().enumerate() {
            x.node = x.node.map(|i| self.local(a, i));
        }
        sp.set(&stencil_of_axes(&self.ext, walls, &ax), self.ext.shape[0]);
    }
}

impl Coupling {
    /// [`Coupling::forces`] on a split fluid, once every rank's particles are checked.
    pub(super) fn forces_split(
        &self,
        fluid: &mut Fluid,
        p: Particles,
        out: &mut [[f64; 3]],
        sc: &mut Scratch,
    ) -> Result<()> {
        let map = SplitMap::of(fluid);
        let sub = fluid.subdomain().clone();
        let me = sub.rank;
        let a = self.agrid;
        let ids = p.ids.unwrap_or(&[]);
        // 1. Each coupled particle to the ranks its stencil touches.
        let mut send = vec![Vec::<u8>::new(); sub.parts.iter().product()];
        for (i, o) in out.iter_mut().enumerate() {
            *o = [0.0; 3];
            if !p.coupled.is_none_or(|c| c[i]) {
                continue;
            }
            let r = p.positions[i];
            let ax = axes(&map.global, fluid.walls(), r.map(|x| x / a));
            let ranks: [usize; 8] = std::array::from_fn(|c| {
                sub.rank_of(std::array::from_fn(|k| ax[k].node[(c >> k) & 1]))
            });
            let v = p.velocities[i];
            let g = p.friction.map_or(f64::NAN, |g| g[i]);
            let rec: [f64; RECORD] = [
                f64::from_bits(ids[i]),
                r[0],
                r[1],
                r[2],
                v[0],
                v[1],
                v[2],
                g,
                f64::from_bits(i as u64),
                f64::from_bits(ranks[0] as u64),
            ];
            let mut to = ranks;
            to.sort_unstable();
            for (k, &rk) in to.iter().enumerate() {
                if k == 0 || to[k - 1] != rk {
                    send[rk].extend_from_slice(comm::as_bytes(&rec));
                }
            }
        }
        let got = fluid.comm().all_to_all(&send, PARTICLE_TAG)?;
        // 2. The particles touching this block, in increasing id, with where they came from.
        let mut recs: Vec<([f64; RECORD], usize)> = Vec::new();
        for (from, bytes) in got.iter().enumerate() {
            let mut words = vec![0.0f64; bytes.len() / 8];
            comm::as_bytes_mut(&mut words).copy_from_slice(bytes);
            recs.extend(
                words
                    .chunks_exact(RECORD)
                    .map(|w| (std::array::from_fn(|k| w[k]), from)),
            );
        }
        recs.sort_unstable_by_key(|(w, _)| w[0].to_bits());
        let dup = recs
            .windows(2)
            .find(|w| w[0].0[0].to_bits() == w[1].0[0].to_bits());
        let unique = match dup {
            Some(w) => Err(Error::param(
                "ids",
                w[0].0[0].to_bits(),
                format!(
                    "must be unique over all ranks: ranks {} and {} both hold it",
                    w[0].1, w[1].1
                ),
            )),
            None => Ok(()),
        };
        comm::agree(fluid.comm(), unique)?;
        let n = recs.len();
        let col = |k: usize| -> Vec<[f64; 3]> {
            recs.iter()
                .map(|(w, _)| [w[k], w[k + 1], w[k + 2]])
                .collect()
        };
        let (pos, vel) = (col(1), col(4));
        let rid: Vec<u64> = recs.iter().map(|(w, _)| w[0].to_bits()).collect();
        let own_g = recs.iter().any(|(w, _)| !w[7].is_nan());
        let fr: Vec<f64> = recs
            .iter()
            .map(|(w, _)| {
                if w[7].is_nan() {
                    self.params.friction
                } else {
                    w[7]
                }
            })
            .collect();
        // 3. The node velocities of the block and its ghost layer.
        fluid.refresh_ghosts()?;
        let ext = map.ext.shape;
        let mut u = std::mem::take(&mut sc.halo_velocities);
        u.resize(ext.iter().product(), [0.0; 3]);
        let u_own = sc.velocities.all(fluid);
        let [nx, ny, nz] = sub.block.shape;
        let h = map.halo;
        for z in 0..nz {
            for y in 0..ny {
                let e = h[0] + ext[0] * (y + h[1] + ext[1] * (z + h[2]));
                u[e..e + nx].copy_from_slice(&u_own[nx * (y + ny * z)..][..nx]);
            }
        }
        comm::fill_halo(&sub, fluid.comm(), u.as_flattened_mut(), 3, VELOCITY_TAG)?;
        // 4. Their forces, as the undivided coupling computes them.
        let mut walls = fluid.walls().clone();
        walls.solid = std::mem::take(&mut walls.ghost_solid);
        let q = Particles {
            positions: &pos,
            velocities: &vel,
            ids: Some(&rid),
            friction: own_g.then_some(fr.as_slice()),
            coupled: None,
        };
        let mut ctx = self.ctx(fluid, q);
        ctx.block = &map.ext;
        ctx.walls = &walls;
        ctx.periodic = false;
        ctx.split = Some(&map);
        sc.spread.resize(n, Spread::default());
        sc.planes.resize(n, [0; 2]);
        let mut f = vec![[0.0; 3]; n];
        let (spread, planes) = (&mut sc.spread, &mut sc.planes);
        let (any_walls, _) =
            fluid.in_pool(|| ctx.forces(spread, &mut f, planes, &u, true, Default::default()));
        let any_walls = any_walls.expect("no check");
        sc.halo_velocities = u;
        // 5. −FΔt onto the own nodes (the ghosts' share is the neighbours'), in id order.
        // (The ghosts' entries of the force field are left to the next step to clear.)
        let (spread, planes, buckets) = (&sc.spread, &sc.planes, &mut sc.buckets);
        fluid.with_pending_force_field(|ff| {
            debug_assert_eq!(ff.ghosted_shape(), ext);
            kernel::deposit(spread, planes, (None, false), false, buckets, ff)
        });
        // The boundary corners' momentum, counted by the first corner's rank.
        if any_walls {
            let mut to_walls = [0.0; 3];
            for ((w, _), s) in recs.iter().zip(&sc.spread) {
                if w[9].to_bits() as usize == me {
                    s.add_boundary_share(&mut to_walls);
                }
            }
            fluid.add_boundary_momentum(to_walls);
        }
        sc.velocities.lend(fluid);
        // 6. The forces back to the ranks that passed the particles.
        let mut back = vec![Vec::<u8>::new(); send.len()];
        for (((w, from), fi), _) in recs.iter().zip(&f).zip(0..) {
            if w[9].to_bits() as usize == me {
                let msg = [w[8], fi[0], fi[1], fi[2]];
                back[*from].extend_from_slice(comm::as_bytes(&msg));
            }
        }
        for bytes in fluid.comm().all_to_all(&back, FORCE_TAG)? {
            let mut words = vec![0.0f64; bytes.len() / 8];
            comm::as_bytes_mut(&mut words).copy_from_slice(&bytes);
            for m in words.chunks_exact(4) {
                out[m[0].to_bits() as usize] = [m[1], m[2], m[3]];
            }
        }
        Ok(())
    }
}
