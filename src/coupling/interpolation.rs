//! Trilinear interpolation of the fluid velocity at a particle and its adjoint, the spreading
//! of a force onto the same eight nodes with the same weights (AD99; D09 eqs. 8–13;
//! docs/physics.md §7). Using one set of weights for both is what makes the coupling conserve
//! momentum and satisfy the fluctuation–dissipation theorem.
//!
//! Next to a boundary the stencil stays linear and adjoint (docs/physics.md, "Coupling next to
//! walls"): on an axis with walls, a particle between a wall (at 0 or L) and the first node
//! (at ½a or L − ½a) interpolates between the wall plane, which moves with the wall, and that
//! node: weights 1 − 2d and 2d at a distance d·a from the wall, so a Couette profile is
//! reproduced exactly up to the wall. A corner of the stencil on a wall plane, or on a solid
//! node, is a *boundary corner*: it contributes its weight times the boundary velocity (the
//! face's, the mean of the faces' on an edge, zero for a solid node) to u, and the same weight
//! of the spread momentum goes to the boundary, not to the fluid.

use crate::fluid::boundaries::Walls;
use crate::lattice::Block;

/// The eight nodes around a position and their weights (Σ w + boundary weight = 1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Stencil {
    /// Local linear node indices (of a boundary corner: a valid node, with weight 0).
    pub nodes: [usize; 8],
    /// Their (x, y, z) coordinates.
    pub coords: [[usize; 3]; 8],
    /// Weights of the fluid corners (0 for boundary corners).
    pub weights: [f64; 8],
    /// Summed weight of the boundary corners.
    pub boundary_weight: f64,
    /// Σ over boundary corners of weight × boundary velocity (lattice units).
    pub boundary_velocity: [f64; 3],
}

/// One axis of a stencil: the lower and upper points, each a node index or a wall plane.
#[derive(Clone, Copy)]
pub(super) struct Axis {
    pub node: [usize; 2],
    pub weight: [f64; 2],
    /// Which point is a wall plane: Some(face side 0 = lo, 1 = hi).
    pub wall: [Option<usize>; 2],
}

#[inline(always)]
fn axis(r: f64, n: usize, walled: bool) -> Axis {
    let s = r - 0.5;
    if walled {
        // r ∈ [0, n] (the caller refuses positions beyond the walls; clamp round-off).
        let r = r.clamp(0.0, n as f64);
        if r < 0.5 {
            return Axis {
                node: [0, 0],
                weight: [1.0 - 2.0 * r, 2.0 * r],
                wall: [Some(0), None],
            };
        }
        if r > n as f64 - 0.5 {
            let d = n as f64 - r;
            return Axis {
                node: [n - 1, n - 1],
                weight: [2.0 * d, 1.0 - 2.0 * d],
                wall: [None, Some(1)],
            };
        }
        let f = (r - 0.5).floor();
        let d = r - 0.5 - f;
        let i0 = (f as usize).min(n.saturating_sub(2));
        let d = if f as usize > i0 { 1.0 } else { d };
        return Axis {
            node: [i0, (i0 + 1).min(n - 1)],
            weight: [1.0 - d, d],
            wall: [None, None],
        };
    }
    let (node, weight) = periodic_axis(s, n);
    Axis {
        node,
        weight,
        wall: [None, None],
    }
}

/// The nodes and weights of a periodic axis of n nodes, `s` = r − ½ (lattice units).
#[inline(always)]
pub(super) fn periodic_axis(s: f64, n: usize) -> ([usize; 2], [f64; 2]) {
    let f = s.floor();
    let d = s - f;
    // The remainder only for positions outside the box (an integer division otherwise).
    let fi = f as i64;
    let i0 = if (0..n as i64).contains(&fi) {
        fi as usize
    } else {
        fi.rem_euclid(n as i64) as usize
    };
    ([i0, if i0 + 1 == n { 0 } else { i0 + 1 }], [1.0 - d, d])
}

/// Stencil of position `r` given in lattice units (r/a). Periodic axes wrap positions anywhere
/// on the real line; on an axis with walls `r` must lie between them (the coupling checks it;
/// round-off beyond is clamped). `walls.faces` are lattice velocities. The caller checks
/// finiteness.
#[inline(always)]
pub fn stencil(block: &Block, walls: &Walls, r: [f64; 3]) -> Stencil {
    stencil_of_axes(block, walls, &axes(block, walls, r))
}

/// The three axes of the stencil of `r` (see [`stencil`]).
#[inline(always)]
pub(super) fn axes(block: &Block, walls: &Walls, r: [f64; 3]) -> [Axis; 3] {
    // Written out: a `from_fn` or closure here is not inlined into the coupling's AVX2 kernel
    // (whose floor would then be a libm call).
    let [nx, ny, nz] = block.shape;
    [
        axis(r[0], nx, walls.walled(0)),
        axis(r[1], ny, walls.walled(1)),
        axis(r[2], nz, walls.walled(2)),
    ]
}

/// [`stencil`] from its axes. Corner c takes the lower or upper point of axis a by bit a of c;
/// its weight is w_x·w_y·w_z in that order.
#[inline(always)]
pub(super) fn stencil_of_axes(block: &Block, walls: &Walls, ax: &[Axis; 3]) -> Stencil {
    let mut st = Stencil {
        nodes: [0; 8],
        coords: [[0; 3]; 8],
        weights: [0.0; 8],
        boundary_weight: 0.0,
        boundary_velocity: [0.0; 3],
    };
    for c in 0..8 {
        let pick = |a: usize| (c >> a) & 1;
        let xyz: [usize; 3] = std::array::from_fn(|a| ax[a].node[pick(a)]);
        let w = ax[0].weight[pick(0)] * ax[1].weight[pick(1)] * ax[2].weight[pick(2)];
        let node = block.node(xyz[0], xyz[1], xyz[2]);
        st.nodes[c] = node;
        st.coords[c] = xyz;
        // A corner on one or more wall planes moves with the mean of those faces' velocities.
        let (mut uw, mut planes) = ([0.0; 3], 0);
        for a in 0..3 {
            if let Some(side) = ax[a].wall[pick(a)] {
                let u = walls.faces[2 * a + side].unwrap_or([0.0; 3]);
                for b in 0..3 {
                    uw[b] += u[b];
                }
                planes += 1;
            }
        }
        if planes > 0 || walls.is_solid(node) {
            let k = if planes > 0 { 1.0 / planes as f64 } else { 0.0 };
            st.boundary_weight += w;
            for b in 0..3 {
                st.boundary_velocity[b] += w * k * uw[b];
            }
        } else {
            st.weights[c] = w;
        }
    }
    st
}

/// Σ_c w_c `field[node_c]` + the boundary corners' share: the interpolated value of a node
/// velocity field (lattice units).
#[inline]
pub fn interpolate(st: &Stencil, field: &[[f64; 3]]) -> [f64; 3] {
    let u = interpolate_nodes(&st.nodes, &st.weights, field);
    std::array::from_fn(|a| u[a] + st.boundary_velocity[a])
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
        let open = Walls::default();
        // A linear field in the interior is interpolated exactly.
        let field: Vec<[f64; 3]> = (0..b.len())
            .map(|n| {
                let [x, y, z] = b.coords(n);
                [x as f64 + 0.5, 2.0 * (y as f64 + 0.5), -(z as f64 + 0.5)]
            })
            .collect();
        for r in [[1.2, 2.9, 3.3], [0.5, 0.5, 0.5], [3.99, 1.01, 4.75]] {
            let st = stencil(&b, &open, r);
            assert!((st.weights.iter().sum::<f64>() - 1.0).abs() < 1e-15);
            let u = interpolate(&st, &field);
            assert!((u[0] - r[0]).abs() < 1e-14 && (u[1] - 2.0 * r[1]).abs() < 1e-14);
            assert!((u[2] + r[2]).abs() < 1e-14);
        }
        // Across the periodic boundary: r = 0.2 mixes node 0 (weight 0.7) and node n−1 (0.3).
        let st = stencil(&b, &open, [0.2, 1.5, 1.5]);
        let x_of = |n: usize| b.coords(n)[0];
        let w_last: f64 = (0..8)
            .filter(|&c| x_of(st.nodes[c]) == 4)
            .map(|c| st.weights[c])
            .sum();
        assert!((w_last - 0.3).abs() < 1e-15);
        // A node position puts all weight on that node.
        let st = stencil(&b, &open, [2.5, 3.5, 5.5]);
        let c = st.weights.iter().position(|&w| w == 1.0).unwrap();
        assert_eq!(st.nodes[c], b.node(2, 3, 5));
    }

    #[test]
    fn next_to_a_wall_the_stencil_ends_on_the_wall_plane() {
        // Walls at x = 0 (at rest) and x = 4 (moving with u_z = 0.01); a Couette field
        // u_z(x) = 0.01 x/4 at the nodes is reproduced exactly up to both walls.
        let b = Block::whole([4, 3, 3]).unwrap();
        let mut walls = Walls::default();
        walls.faces[0] = Some([0.0; 3]);
        walls.faces[1] = Some([0.0, 0.0, 0.01]);
        let field: Vec<[f64; 3]> = (0..b.len())
            .map(|n| [0.0, 0.0, 0.01 * (b.coords(n)[0] as f64 + 0.5) / 4.0])
            .collect();
        for x in [0.0, 0.1, 0.3, 0.5, 1.7, 3.5, 3.9, 4.0] {
            let st = stencil(&b, &walls, [x, 1.2, 2.9]);
            let total = st.weights.iter().sum::<f64>() + st.boundary_weight;
            assert!((total - 1.0).abs() < 1e-15, "x = {x}");
            let u = interpolate(&st, &field);
            assert!((u[2] - 0.01 * x / 4.0).abs() < 1e-16, "x = {x}: {}", u[2]);
            // No weight on the far side of the box.
            let far = if x < 2.0 { 3 } else { 0 };
            for c in 0..8 {
                assert!(st.coords[c][0] != far || st.weights[c] == 0.0, "x = {x}");
            }
        }
        // Solid nodes are boundary corners at rest.
        let mut walls = Walls {
            solid: vec![false; b.len()],
            ..Default::default()
        };
        walls.solid[b.node(1, 1, 1)] = true;
        let st = stencil(&b, &walls, [1.5, 1.5, 1.5]);
        assert_eq!(st.boundary_weight, 1.0);
        assert_eq!(st.weights, [0.0; 8]);
    }
}
