//! The node velocities the particle coupling interpolates, and their cache (docs/physics.md §7):
//! u = (j + (f_body + f_last)/2)/ρ of the fluid's populations, f_last the per-node force the
//! fluid applied in its last step ([`Fluid::applied_force`]). The hydrodynamic velocity proper,
//! (j + f/2)/ρ, needs the force of the *coming* step, which the particles are still computing;
//! the last one predicts it. Every particle of an MD step sees the same fluid, whatever the
//! order in which the particles are coupled. (Measured in `tests/coupling.rs`: without the
//! f_last term the particle temperature runs 1.7 % hot at Γτ/(ρa³) = 0.1; with it, within
//! 0.2 %.)
//!
//! The values are computed once per LB step ([`Fluid::version`] tells when they are stale):
//! for all nodes in one pass, most of which the fluid's step does itself while its populations
//! are in cache if it was lent the buffer ([`NodeVelocities::lend`]), or for few particles only
//! at their stencil nodes. The values are bitwise the same whichever way they were computed.

use std::sync::atomic::{AtomicU64, Ordering};

use rayon::prelude::*;

use crate::fluid::{Fluid, LentVelocities};

/// The coupling's node velocities of one fluid (lattice units, 0 on solid nodes), cached.
#[derive(Debug, Default)]
pub struct NodeVelocities {
    /// This cache's name when it lends its buffer to a fluid (0: not yet named).
    id: u64,
    u: Vec<[f64; 3]>,
    /// The fluid version for which `u` holds every node.
    full: u64,
    /// The planes a step filled in the lent buffer: (version, planes per slab).
    fused: Option<(u64, usize)>,
    /// Of the single-node path: the version for which node k's entry holds.
    stamp: Vec<u64>,
    todo: Vec<usize>,
    vals: Vec<[f64; 3]>,
}

impl Clone for NodeVelocities {
    /// An empty cache (a clone computes its own).
    fn clone(&self) -> Self {
        NodeVelocities::default()
    }
}

impl NodeVelocities {
    pub fn new() -> Self {
        NodeVelocities::default()
    }

    /// The velocities of every local node of `fluid` (its block, x fastest).
    pub fn all(&mut self, fluid: &mut Fluid) -> &[[f64; 3]] {
        self.reclaim(fluid);
        let v = fluid.version();
        if self.full != v {
            // The planes the last step computed already, if it did.
            let skip = self.fused.filter(|&(e, _)| e == v).map(|(_, slab)| slab);
            fluid.velocities_into(fluid.applied_force(), skip, &mut self.u);
            self.full = v;
        }
        &self.u
    }

    /// The velocities at the local nodes `nodes` (each computed once, however often listed);
    /// entries of other nodes may be stale. For few particles, whose stencils cover few nodes.
    pub fn at(&mut self, fluid: &mut Fluid, nodes: &[usize]) -> &[[f64; 3]] {
        self.reclaim(fluid);
        let v = fluid.version();
        if self.full != v {
            let len = fluid.block().len();
            self.u.resize(len, [0.0; 3]);
            self.stamp.resize(len, 0);
            self.todo.clear();
            for &k in nodes {
                if self.stamp[k] != v {
                    self.stamp[k] = v;
                    self.todo.push(k);
                }
            }
            let fl: &Fluid = fluid;
            let g = fl.applied_force();
            let (todo, vals) = (&self.todo, &mut self.vals);
            fl.in_pool(|| {
                todo.par_iter()
                    .with_min_len(64)
                    .map(|&k| fl.velocity_at(k, g))
                    .collect_into_vec(vals)
            });
            for (&k, u) in self.todo.iter().zip(&self.vals) {
                self.u[k] = *u;
            }
        }
        &self.u
    }

    /// The values last computed (empty before any).
    pub fn values(&self) -> &[[f64; 3]] {
        &self.u
    }

    /// Lend the buffer to `fluid`'s next step if it holds all of the current velocities (the
    /// coupling will want the next ones too): the step computes most of them
    /// ([`Fluid::step`]). The next call takes it back.
    pub fn lend(&mut self, fluid: &mut Fluid) {
        if self.full == fluid.version() && !self.u.is_empty() {
            if self.id == 0 {
                static NEXT: AtomicU64 = AtomicU64::new(1);
                self.id = NEXT.fetch_add(1, Ordering::Relaxed);
            }
            fluid.lend_velocities(self.id, std::mem::take(&mut self.u));
        }
    }

    /// Take back the buffer lent to `fluid`, if it still has it.
    fn reclaim(&mut self, fluid: &mut Fluid) {
        if self.id == 0 {
            return;
        }
        match fluid.take_velocities(self.id) {
            LentVelocities::None => {}
            LentVelocities::Lent { u, .. } => self.u = u,
            LentVelocities::Filled {
                u, version, slab, ..
            } => {
                self.u = u;
                self.fused = Some((version, slab));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::fluid::FluidParams;

    /// A step lent the buffer fills the planes inside its slabs (the fused pass runs), and the
    /// values equal those of a cache that never lends.
    #[test]
    fn a_lent_buffer_comes_back_filled_with_the_same_values() {
        let params = FluidParams {
            shape: [8, 6, 12],
            kt: 1e-4,
            force_density: [1e-5, 0.0, 0.0],
            ..Default::default()
        };
        let (mut a, mut b) = (
            Fluid::new(params.clone()).unwrap(),
            Fluid::new(params).unwrap(),
        );
        a.set_threads(2).unwrap();
        let (mut lender, mut plain) = (NodeVelocities::new(), NodeVelocities::new());
        for _ in 0..3 {
            lender.all(&mut a);
            lender.lend(&mut a);
            a.step().unwrap();
            b.step().unwrap();
            // Taken back by hand, to look: 12 planes over 2 threads, slabs of 6.
            let LentVelocities::Filled {
                u, version, slab, ..
            } = a.take_velocities(lender.id)
            else {
                panic!("the step did not fill the lent buffer");
            };
            assert_eq!((version, slab), (a.version(), 6));
            (lender.u, lender.fused) = (u, Some((version, slab)));
            assert_eq!(lender.all(&mut a), plain.all(&mut b));
        }
    }
}
