//! The set-up of the split-fluid tests (`tests/subdomains.rs`, `tests/checkpoint_split.rs`):
//! a non-cubic box, its parameters and a solid sphere cut by the subdomain faces.

use fluctlb::{FluidParams, GhostModes, NoiseKind, Precision};

pub const SHAPE: [usize; 3] = [12, 10, 9];

/// Noise, a body force, TRT ghost modes, a viscosity off the default.
pub fn params(precision: Precision) -> FluidParams {
    FluidParams {
        shape: SHAPE,
        viscosity: 0.13,
        kt: 1e-4,
        seed: 17,
        force_density: [2e-5, -1e-5, 0.0],
        ghost_modes: GhostModes::Trt,
        noise: NoiseKind::Gaussian,
        precision,
        ..Default::default()
    }
}

/// Solid sphere of radius 2.6 nodes near a corner of the middle parts, cut by the faces of
/// the 2×1×1 and 3×2×2 splits.
pub fn solid(g: [usize; 3]) -> bool {
    let c = [5.2, 4.6, 4.1];
    let d2: f64 = (0..3).map(|a| (g[a] as f64 - c[a]).powi(2)).sum();
    d2 < 2.6 * 2.6
}

/// The mask of [`solid`] on the nodes of block `b` (its local node order).
pub fn solid_mask(b: &fluctlb::lattice::Block) -> Vec<bool> {
    let mut mask = vec![false; b.len()];
    for z in 0..b.shape[2] {
        for y in 0..b.shape[1] {
            for x in 0..b.shape[0] {
                mask[b.node(x, y, z)] = solid([x + b.offset[0], y + b.offset[1], z + b.offset[2]]);
            }
        }
    }
    mask
}
