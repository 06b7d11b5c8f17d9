//! Trilinear interpolation of the fluid velocity at a particle and its adjoint, the spreading
//! of a force onto the same eight nodes with the same weights (AD99; seed eqs. 8–13;
//! physics.md §7). Using one set of weights for both is what makes the coupling conserve
//! momentum and satisfy the fluctuation–dissipation theorem.

use crate::lattice::Block;

/// The eight nodes around a position and their weights (Σ w = 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stencil {
    /// Local linear node indices.
    pub nodes: [usize; 8],
    /// Their (x, y, z) coordinates.
    pub coords: [[usize; 3]; 8],
    pub weights: [f64; 8],
}

/// Stencil of position `r` given in lattice units (r/a) in a periodic block.
/// Nodes sit at (i + ½): s = r − ½, i₀ = ⌊s⌋, δ = s − i₀, weight (1−δ) or δ per axis.
/// Positions anywhere on the real line are wrapped; the caller checks finiteness.
#[inline]
pub fn stencil(block: &Block, r: [f64; 3]) -> Stencil {
    let mut lo = [0usize; 3];
    let mut hi = [0usize; 3];
    let mut d = [0.0; 3];
    for a in 0..3 {
        let n = block.shape[a];
        let s = r[a] - 0.5;
        let f = s.floor();
        d[a] = s - f;
        let i0 = (f as i64).rem_euclid(n as i64) as usize;
        lo[a] = i0;
        hi[a] = if i0 + 1 == n { 0 } else { i0 + 1 };
    }
    let mut nodes = [0; 8];
    let mut coords = [[0; 3]; 8];
    let mut weights = [0.0; 8];
    for c in 0..8 {
        let pick = |a: usize| (c >> a) & 1 == 1;
        let (x, wx) = if pick(0) {
            (hi[0], d[0])
        } else {
            (lo[0], 1.0 - d[0])
        };
        let (y, wy) = if pick(1) {
            (hi[1], d[1])
        } else {
            (lo[1], 1.0 - d[1])
        };
        let (z, wz) = if pick(2) {
            (hi[2], d[2])
        } else {
            (lo[2], 1.0 - d[2])
        };
        nodes[c] = block.node(x, y, z);
        coords[c] = [x, y, z];
        weights[c] = wx * wy * wz;
    }
    Stencil {
        nodes,
        coords,
        weights,
    }
}

/// Σ_c w_c `field[node_c]`: the interpolated value of a node field.
#[inline]
pub fn interpolate(st: &Stencil, field: &[[f64; 3]]) -> [f64; 3] {
    interpolate_nodes(&st.nodes, &st.weights, field)
}

/// [`interpolate`] from the nodes and weights of a stencil.
#[inline]
pub fn interpolate_nodes(nodes: &[usize; 8], weights: &[f64; 8], field: &[[f64; 3]]) -> [f64; 3] {
    let mut u = [0.0; 3];
    for c in 0..8 {
        let v = field[nodes[c]];
        for a in 0..3 {
            u[a] += weights[c] * v[a];
        }
    }
    u
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn weights_sum_to_one_and_reproduce_linear_fields() {
        let b = Block::whole([5, 4, 6]).unwrap();
        // A linear field in the interior is interpolated exactly.
        let field: Vec<[f64; 3]> = (0..b.len())
            .map(|n| {
                let [x, y, z] = b.coords(n);
                [x as f64 + 0.5, 2.0 * (y as f64 + 0.5), -(z as f64 + 0.5)]
            })
            .collect();
        for r in [[1.2, 2.9, 3.3], [0.5, 0.5, 0.5], [3.99, 1.01, 4.75]] {
            let st = stencil(&b, r);
            assert!((st.weights.iter().sum::<f64>() - 1.0).abs() < 1e-15);
            let u = interpolate(&st, &field);
            assert!((u[0] - r[0]).abs() < 1e-14 && (u[1] - 2.0 * r[1]).abs() < 1e-14);
            assert!((u[2] + r[2]).abs() < 1e-14);
        }
        // Across the periodic boundary: r = 0.2 mixes node 0 (weight 0.7) and node n−1 (0.3).
        let st = stencil(&b, [0.2, 1.5, 1.5]);
        let x_of = |n: usize| b.coords(n)[0];
        let w_last: f64 = (0..8)
            .filter(|&c| x_of(st.nodes[c]) == 4)
            .map(|c| st.weights[c])
            .sum();
        assert!((w_last - 0.3).abs() < 1e-15);
        // A node position puts all weight on that node.
        let st = stencil(&b, [2.5, 3.5, 5.5]);
        let c = st.weights.iter().position(|&w| w == 1.0).unwrap();
        assert_eq!(st.nodes[c], b.node(2, 3, 5));
    }
}
