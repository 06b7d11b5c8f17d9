//! # fluctlb — a fluctuating lattice Boltzmann solvent for molecular dynamics
//!
//! The fluid half of the coupled MD–LB method of Ahlrichs & Dünweg (J. Chem. Phys. 111, 8225,
//! 1999), with the thermal fluctuations of Dünweg, Schiller & Ladd (Phys. Rev. E 76, 036704,
//! 2007) as reviewed by Dünweg & Ladd (Adv. Polym. Sci. 221, 89, 2009; "DL09"):
//!
//! * D3Q19 populations n_i on a simple cubic lattice, nodes at (i + ½)a;
//! * collision in a weighted-orthogonal mode basis: mass and momentum conserved, stress modes
//!   relaxed with γ_b, γ_s from the bulk and shear viscosity (ν = (1+γ_s)/(6(1−γ_s))), ghost
//!   modes relaxed with 0 or the TRT "magic" rates;
//! * every non-conserved mode thermalised with √(μ ρ b_k (1 − γ_k²)) r_k, μ = k_BT/c_s², so
//!   the collision obeys detailed balance (DSL07);
//! * second-order forcing with u = (j + f/2)/ρ; halfway bounce-back walls, moving walls;
//! * counter-based (Philox) noise keyed by (seed, step, global node): bitwise reproducible for
//!   any thread count.
//!
//! ```
//! use fluctlb::{Face, Fluid, FluidParams};
//!
//! // A thermal channel: 16 × 8 × 12 nodes, walls at z = 0 and z = 12 a.
//! let mut fluid = Fluid::new(FluidParams {
//!     shape: [16, 8, 12],
//!     viscosity: 1.0 / 6.0,
//!     kt: 1e-4,
//!     seed: 7,
//!     ..Default::default()
//! })?;
//! fluid.add_wall(Face::ZLo, [0.0; 3])?;
//! let mass = fluid.total_mass();
//! fluid.run(20)?;
//! assert!((fluid.total_mass() / mass - 1.0).abs() < 1e-12);
//! # Ok::<(), fluctlb::Error>(())
//! ```
//!
//! Modules, one per physical concept:
//! [`lattice`] (grid, D3Q19 tables), [`rng`], [`units`], [`fluid`] (parameters, modes,
//! collision, walls, observables), [`coupling`] (particle–fluid friction and noise), [`md`]
//! (native velocity-Verlet MD), [`io`] (configuration and output files), [`analysis`]
//! (fits and error bars used by tests and the CLI), [`bench`](mod@bench) (MLUPS and copy bandwidth).

pub mod analysis;
pub mod bench;
pub mod capi;
pub mod comm;
pub mod coupling;
pub mod error;
pub mod fluid;
pub mod io;
pub mod lattice;
pub mod md;
#[cfg(feature = "python")]
pub mod python;
pub mod rng;
pub mod schema;
pub mod units;

pub use coupling::{Coupling, CouplingParams, Particles};
pub use error::{Error, Result};
pub use fluid::boundaries::Face;
pub use fluid::{Fluid, FluidParams, GhostModes, Precision};
pub use md::System;
pub use rng::NoiseKind;
pub use schema::Schema;
