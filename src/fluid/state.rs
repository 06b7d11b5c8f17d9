//! The fluid's dynamic state in a layout-independent form (global node order), taken and
//! restored for checkpoints; the checkpoint format (`io::state`) only serialises it.

use super::{Fluid, ForceField};
use crate::lattice::d3q19::Q;
use crate::lattice::Block;

/// The dynamic state of a fluid, as saved and restored in checkpoints; arrays in
/// global node order x + nx (y + ny z), node-major.
pub(crate) struct FluidState {
    pub shape: [usize; 3],
    pub steps: u64,
    pub boundary_momentum: [f64; 3],
    pub populations: Vec<f64>,
    pub force_field: Option<Vec<f64>>,
    pub last_force_field: Option<Vec<f64>>,
}

impl Fluid {
    /// The dynamic state, node-major in global node order
    /// x + nx (y + ny z): 19 post-collision populations per node, 3 force components per node.
    pub(crate) fn state(&self) -> FluidState {
        let [nx, ny, nz] = self.sub.block.shape;
        let nodes = nx * ny * nz;
        let mut populations = vec![0.0; Q * nodes];
        // The stored values exactly: n for f64, δ for f32 (so that a restart is bitwise).
        for row in 0..ny * nz {
            for i in 0..Q {
                let s = self.idx(0, row % ny, row / ny, i);
                for x in 0..nx {
                    populations[(row * nx + x) * Q + i] = self.f.raw(s + x);
                }
            }
        }
        let fields = |ff: &Option<ForceField>| {
            ff.as_ref().map(|ff| {
                let mut out = vec![0.0; 3 * nodes];
                for z in 0..nz {
                    for a in 0..3 {
                        for y in 0..ny {
                            for x in 0..nx {
                                out[((z * ny + y) * nx + x) * 3 + a] =
                                    ff.as_slice()[ff.index(x, y, z, a)];
                            }
                        }
                    }
                }
                out
            })
        };
        FluidState {
            shape: self.sub.block.shape,
            steps: self.steps_done,
            boundary_momentum: self.boundary_momentum,
            populations,
            force_field: fields(&self.force_field),
            last_force_field: fields(&self.last_force_field),
        }
    }

    /// Restore a state taken by [`Fluid::state`] from a fluid of the same shape.
    pub(crate) fn set_state(&mut self, s: FluidState) {
        debug_assert_eq!(s.shape, self.sub.block.shape);
        let [nx, ny, nz] = self.sub.block.shape;
        let mut f = std::mem::take(&mut self.f);
        for row in 0..ny * nz {
            for i in 0..Q {
                let k = self.idx(0, row % ny, row / ny, i);
                for x in 0..nx {
                    f.set_raw(k + x, s.populations[(row * nx + x) * Q + i]);
                }
            }
        }
        self.fill_ghosts(&mut f);
        self.f = f;
        let fields = |ff: Option<Vec<f64>>| {
            ff.map(|ff| {
                let mut out = self.zero_force_field();
                for z in 0..nz {
                    for a in 0..3 {
                        for y in 0..ny {
                            for x in 0..nx {
                                let k = out.index(x, y, z, a);
                                out.as_mut_slice()[k] = ff[((z * ny + y) * nx + x) * 3 + a];
                            }
                        }
                    }
                }
                out
            })
        };
        let (ff, last) = (fields(s.force_field), fields(s.last_force_field));
        self.force_field = ff;
        self.last_force_field = last;
        self.steps_done = s.steps;
        self.boundary_momentum = s.boundary_momentum;
        self.version = super::next_version();
        if self.sub.is_split() {
            // The ghosts hold the old neighbours' values, and any written into them before are
            // void: the next step or velocity pass exchanges the new ones (forward only).
            self.ghost_writes.clear();
            self.ghosts = super::halo::Ghosts::Stale;
        }
    }
}

/// The (offset in the global array, offset in the block's array) of each x-row of `block`, in
/// units of nodes.
fn rows(block: &Block) -> impl Iterator<Item = (usize, usize)> + '_ {
    let [bx, by, bz] = block.shape;
    let [gx, gy, _] = block.global;
    let [ox, oy, oz] = block.offset;
    (0..bz).flat_map(move |z| {
        (0..by).map(move |y| (((z + oz) * gy + y + oy) * gx + ox, (z * by + y) * bx))
    })
}

impl FluidState {
    /// The state of a whole lattice of shape `global` with no node filled in yet (zeros).
    pub(crate) fn empty(global: [usize; 3], steps: u64, boundary_momentum: [f64; 3]) -> Self {
        FluidState {
            shape: global,
            steps,
            boundary_momentum,
            populations: vec![0.0; Q * global.iter().product::<usize>()],
            force_field: None,
            last_force_field: None,
        }
    }

    /// The part of this state of the whole lattice (shape `block.global`) on `block`, in the
    /// block's node order; `steps` and `boundary_momentum` are the caller's to set.
    pub(crate) fn cut(&self, block: &Block) -> FluidState {
        debug_assert_eq!(self.shape, block.global);
        let bx = block.shape[0];
        let cut = |v: &[f64], per: usize| {
            let mut out = vec![0.0; per * block.len()];
            for (g, l) in rows(block) {
                out[per * l..per * (l + bx)].copy_from_slice(&v[per * g..per * (g + bx)]);
            }
            out
        };
        FluidState {
            shape: block.shape,
            steps: self.steps,
            boundary_momentum: [0.0; 3],
            populations: cut(&self.populations, Q),
            force_field: self.force_field.as_deref().map(|f| cut(f, 3)),
            last_force_field: self.last_force_field.as_deref().map(|f| cut(f, 3)),
        }
    }

    /// Copy `part`, the state of `block`, into this state of the whole lattice; a force field
    /// that only some blocks have is zero on the others (as on an undivided lattice).
    pub(crate) fn paste(&mut self, block: &Block, part: &FluidState) {
        debug_assert_eq!((self.shape, part.shape), (block.global, block.shape));
        let (bx, nodes) = (block.shape[0], self.populations.len() / Q);
        let paste = |into: &mut [f64], v: &[f64], per: usize| {
            for (g, l) in rows(block) {
                into[per * g..per * (g + bx)].copy_from_slice(&v[per * l..per * (l + bx)]);
            }
        };
        paste(&mut self.populations, &part.populations, Q);
        for (into, v) in [
            (&mut self.force_field, &part.force_field),
            (&mut self.last_force_field, &part.last_force_field),
        ] {
            if let Some(v) = v {
                paste(into.get_or_insert_with(|| vec![0.0; 3 * nodes]), v, 3);
            }
        }
    }
}
