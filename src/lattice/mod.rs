//! The grid: a block of a global periodic lattice, its indexing and periodic wrap.
//!
//! Nodes sit at (i + ½)·a (docs/physics.md §1), so halfway bounce-back walls on the box faces lie at
//! integer multiples of a. A [`Block`] knows its place in the global lattice (`offset`), so the
//! random numbers, which are keyed by the *global* node index, do not change when the lattice is
//! split over subdomains ([`subdomain`]). On an axis the block owns whole, its periodic wrap
//! plays the part of the halo exchange.

pub mod d3q19;
pub mod memory;
pub mod subdomain;

use crate::error::{Error, Result};

/// Largest global node count: the RNG counter holds 40 bits of node index (see `rng`).
pub const MAX_NODES: u64 = 1 << 40;

/// One block of the global lattice.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Block {
    /// Shape of the whole lattice (nx, ny, nz).
    pub global: [usize; 3],
    /// Position of this block's first node in the global lattice.
    pub offset: [usize; 3],
    /// Shape of this block.
    pub shape: [usize; 3],
}

/// The node counts of a box of lengths `box_l` with spacing `agrid`: each length must be a
/// whole number (≥ 1) of `agrid`, to 1e-9 relative (hosts give the grid by their box).
pub fn grid_shape(box_l: [f64; 3], agrid: f64) -> Result<[usize; 3]> {
    if !(agrid.is_finite() && agrid > 0.0) {
        return Err(Error::param("agrid", agrid, "must be a finite number > 0"));
    }
    let mut shape = [0; 3];
    for a in 0..3 {
        let n = box_l[a] / agrid;
        if !(n.is_finite() && n.round() >= 1.0 && (n - n.round()).abs() <= 1e-9 * n) {
            return Err(Error::param(
                format!("box length along {}", ["x", "y", "z"][a]),
                box_l[a],
                format!("must be a whole number of agrid = {agrid} (ratio {n})"),
            ));
        }
        shape[a] = n.round() as usize;
    }
    Ok(shape)
}

impl Block {
    /// A single block that covers the whole periodic lattice of the given shape.
    pub fn whole(shape: [usize; 3]) -> Result<Self> {
        for (axis, &n) in ["x", "y", "z"].iter().zip(shape.iter()) {
            if n == 0 {
                return Err(Error::param(
                    format!("shape[{axis}]"),
                    n,
                    "must be at least 1 node",
                ));
            }
        }
        let total = shape.iter().map(|&n| n as u128).product::<u128>();
        if total > MAX_NODES as u128 {
            return Err(Error::param(
                "shape",
                format!("{shape:?}"),
                format!("at most {MAX_NODES} nodes in total"),
            ));
        }
        Ok(Block {
            global: shape,
            offset: [0; 3],
            shape,
        })
    }

    /// Number of nodes in this block.
    pub fn len(&self) -> usize {
        self.shape[0] * self.shape[1] * self.shape[2]
    }

    /// True when the block has no nodes (never for a constructed block).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// Number of x-rows (one per (y, z)).
    pub fn rows(&self) -> usize {
        self.shape[1] * self.shape[2]
    }

    /// Local linear node index, x fastest.
    #[inline]
    pub fn node(&self, x: usize, y: usize, z: usize) -> usize {
        x + self.shape[0] * (y + self.shape[1] * z)
    }

    /// Local coordinates of a local linear node index.
    #[inline]
    pub fn coords(&self, n: usize) -> [usize; 3] {
        let [nx, ny, _] = self.shape;
        [n % nx, (n / nx) % ny, n / (nx * ny)]
    }

    /// Global linear index (x fastest) of local node (x, y, z): the RNG key.
    #[inline]
    pub fn global_index(&self, x: usize, y: usize, z: usize) -> u64 {
        let [gx, gy, _] = self.global;
        let [ox, oy, oz] = self.offset;
        (x + ox) as u64 + gx as u64 * ((y + oy) as u64 + gy as u64 * (z + oz) as u64)
    }

    /// Periodic wrap of a coordinate displaced by `d` ∈ {−1, 0, 1} along `axis` (the only
    /// displacements of D3Q19; no division in this hot path).
    #[inline]
    pub fn wrap(&self, axis: usize, i: usize, d: i32) -> usize {
        debug_assert!((-1..=1).contains(&d) && i < self.shape[axis]);
        let n = self.shape[axis];
        match d {
            -1 if i == 0 => n - 1,
            -1 => i - 1,
            1 if i + 1 == n => 0,
            1 => i + 1,
            _ => i,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn indexing_round_trip() {
        let b = Block::whole([3, 4, 5]).unwrap();
        for n in 0..b.len() {
            let [x, y, z] = b.coords(n);
            assert_eq!(b.node(x, y, z), n);
            assert_eq!(b.global_index(x, y, z), n as u64);
        }
        assert_eq!(b.wrap(0, 0, -1), 2);
        assert_eq!(b.wrap(2, 4, 1), 0);
    }

    #[test]
    fn zero_extent_refused() {
        let e = Block::whole([4, 0, 4]).unwrap_err().to_string();
        assert!(e.contains("shape[y] = 0"), "{e}");
    }
}
