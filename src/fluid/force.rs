//! A per-node force field: the lattice momentum each node receives in one LB step (the
//! Guo-forced collision, docs/physics.md §4), 3 components per node over a block and its
//! ghost layer. The particle coupling deposits into one ([`crate::Fluid`] queues it for the
//! next step); the fluid reports the one its last step applied.

use rayon::prelude::*;

/// A per-node vector field over a block of `shape` nodes and `halo` ghost layers per axis:
/// layout ((z·3 + α)·gy + y)·gx + x over the ghosted shape [gx, gy, gz] = shape + 2·halo, so
/// that one ghosted plane holds its x, y and z components one after the other.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct ForceField {
    ghosted: [usize; 3],
    halo: [usize; 3],
    data: Vec<f64>,
}

impl ForceField {
    /// Zero everywhere, ghosts included.
    pub(crate) fn zeros(shape: [usize; 3], halo: [usize; 3]) -> Self {
        let ghosted = std::array::from_fn(|a| shape[a] + 2 * halo[a]);
        ForceField {
            ghosted,
            halo,
            data: vec![0.0; 3 * ghosted.iter().product::<usize>()],
        }
    }

    /// The nodes it spans, ghosts included.
    pub fn ghosted_shape(&self) -> [usize; 3] {
        self.ghosted
    }

    /// Index of component a of the block's node (x, y, z) (ghosts at −1 and the shape).
    #[inline]
    pub(crate) fn index(&self, x: usize, y: usize, z: usize, a: usize) -> usize {
        self.row(y, z, a) + x
    }

    /// Index of component a of the block's node (0, y, z): a row of values along x.
    #[inline]
    pub(crate) fn row(&self, y: usize, z: usize, a: usize) -> usize {
        let [hx, hy, hz] = self.halo;
        let [gx, gy, _] = self.ghosted;
        (((z + hz) * 3 + a) * gy + y + hy) * gx + hx
    }

    /// The force on the block's node (x, y, z).
    #[inline]
    pub fn at(&self, x: usize, y: usize, z: usize) -> [f64; 3] {
        std::array::from_fn(|a| self.data[self.index(x, y, z, a)])
    }

    /// Add `f` to the block's node (x, y, z).
    #[inline]
    pub(crate) fn add(&mut self, x: usize, y: usize, z: usize, f: [f64; 3]) {
        for (a, fa) in f.into_iter().enumerate() {
            let k = self.index(x, y, z, a);
            self.data[k] += fa;
        }
    }

    /// All values in their layout.
    pub fn as_slice(&self) -> &[f64] {
        &self.data
    }

    pub(crate) fn as_mut_slice(&mut self) -> &mut [f64] {
        &mut self.data
    }

    /// The ghosted planes in parallel, each as its x, y and z components (one ghosted plane of
    /// gx·gy values each), with the plane's ghosted index.
    pub(crate) fn par_planes_mut(
        &mut self,
    ) -> impl IndexedParallelIterator<Item = (usize, [&mut [f64]; 3])> {
        let plane = self.ghosted[0] * self.ghosted[1];
        self.data
            .par_chunks_mut(3 * plane)
            .map(move |p| {
                let (fx, rest) = p.split_at_mut(plane);
                let (fy, fz) = rest.split_at_mut(plane);
                [fx, fy, fz]
            })
            .enumerate()
    }

    /// Zero everywhere, keeping the allocation.
    pub(crate) fn clear(&mut self) {
        self.data.fill(0.0);
    }
}
