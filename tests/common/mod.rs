//! Set-ups shared by several integration tests (`mod common;` in each).

use fluctlb::fluid::boundaries::Face;
use fluctlb::fluid::simd::KernelVariant;
use fluctlb::{Fluid, FluidParams, NoiseKind, Precision};

/// A 19×10×9 fluid (nx = 19: full batches of 8 and of 4 nodes and a scalar remainder per row)
/// with noise `noise` at `kt`, a body force, node forces, a moving wall and solid nodes, after
/// `steps` steps with kernel `k` on `threads` threads (0: rayon's pool).
pub fn busy_fluid(
    precision: Precision,
    (noise, kt): (NoiseKind, f64),
    k: KernelVariant,
    threads: usize,
    steps: u64,
) -> Fluid {
    let shape = [19, 10, 9];
    let mut f = Fluid::new(FluidParams {
        shape,
        kt,
        noise,
        seed: 12345,
        viscosity: 0.13,
        bulk_viscosity: Some(0.3),
        force_density: [2e-5, -1e-5, 0.0],
        precision,
        ..Default::default()
    })
    .unwrap();
    f.set_kernel(k).unwrap();
    assert_eq!(f.kernel(), k);
    f.set_threads(threads).unwrap();
    f.add_wall(Face::ZLo, [0.02, 0.0, 0.0]).unwrap();
    let [nx, ny, nz] = shape;
    let mask = (0..nx * ny * nz)
        .map(|i| {
            let (x, y, z) = (i % nx, (i / nx) % ny, i / (nx * ny));
            (x + 2 * y + 3 * z) % 23 == 0 && z > 1
        })
        .collect();
    f.set_solid(mask).unwrap();
    for s in 0..steps {
        f.add_node_force(3, 4, 5, [1e-4, 2e-4 * s as f64, -1e-4]);
        f.add_node_force(18, 0, 8, [-3e-4, 0.0, 1e-4]);
        f.step().unwrap();
    }
    f
}
