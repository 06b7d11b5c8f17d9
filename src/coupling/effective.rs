//! The effective friction of a point particle: what a user needs to predict D = kT/Γ_eff.
//!
//! The coupled particle's mobility is the bare one plus the fluid's (AD99; D09 eq. 51):
//! 1/Γ_eff(L) = 1/Γ + 1/(g η a) − 2.837297/(6πηL), with g a number of order 10 that depends on
//! the lattice viscosity, Γτ/(ρa³), τ/Δt and, for a point particle, on where in the lattice cell
//! the particle sits (trilinear weights: larger mobility at a cell centre than on a node line).
//! [`effective_friction`] measures g for the user's parameters: a particle pinned at a position
//! r and moving with a small prescribed velocity v through an athermal periodic box of L³ nodes,
//! the momentum it gives the fluid taken back uniformly each MD step (a periodic array of
//! Stokeslets with a compensating background, the setting of Hasimoto's correction). In the
//! steady state F = −v/μ(r); μ(r) is averaged over a grid of positions in the unit cell
//! (uniform, so the average is that a freely diffusing particle samples), corrected to the
//! infinite box with Hasimoto's term, and turned into g.

use rayon::prelude::*;

use super::{Coupling, CouplingParams, Particles};
use crate::analysis::HASIMOTO;
use crate::error::{Error, Result};
use crate::fluid::{Fluid, FluidParams};

/// How [`effective_friction`] samples.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FrictionScan {
    /// Edge of the periodic measurement box in nodes (≥ 4; g is independent of it to ~1 %
    /// once the Hasimoto term is taken out, `tests/friction.rs`).
    pub box_nodes: usize,
    /// Positions per axis in the unit cell, at offsets (k + ½)/n (n³ positions, ≥ 1).
    pub per_axis: usize,
}

impl Default for FrictionScan {
    fn default() -> Self {
        FrictionScan {
            box_nodes: 8,
            per_axis: 4,
        }
    }
}

/// The result of [`effective_friction`], MD units.
#[derive(Clone, Debug, PartialEq)]
pub struct EffectiveFriction {
    /// g of the position-averaged mobility ⟨μ⟩ (what diffusion sees).
    pub g_mean: f64,
    /// g at the positions of highest and lowest mobility sampled.
    pub g_min: f64,
    pub g_max: f64,
    /// Relative spread (standard deviation / mean) of the mobility over the positions.
    pub mobility_spread: f64,
    /// Γ_eff in an infinite box, 1/(1/Γ + 1/(g_mean η a)).
    pub gamma_eff: f64,
    /// The bare friction Γ and the dynamic viscosity η it was measured with.
    pub friction: f64,
    pub viscosity: f64,
    pub agrid: f64,
    /// Mobility of every sampled position (offsets in units of a, mobility in the infinite box).
    pub samples: Vec<([f64; 3], f64)>,
}

impl EffectiveFriction {
    /// Γ_eff in a periodic box of edge `box_l` (MD length): 1/Γ_eff(L) = 1/Γ_eff − 2.837/(6πηL).
    pub fn gamma_eff_in_box(&self, box_l: f64) -> f64 {
        1.0 / (1.0 / self.gamma_eff
            - HASIMOTO / (6.0 * std::f64::consts::PI * self.viscosity * box_l))
    }

    /// g of a mobility (infinite box).
    fn g_of(&self, mobility: f64) -> f64 {
        1.0 / (self.viscosity * self.agrid * (mobility - 1.0 / self.friction))
    }
}

/// Measure g and its spread over the positions in a lattice cell for the fluid parameters
/// `fluid` (its shape, kT, force and seed are ignored) and the coupling `coupling` (friction Γ,
/// dt; noise off). Costs n³ short athermal runs of a box of `scan.box_nodes`³ nodes (about
/// 15 viscous relaxation times each; ~1 s at ν = 1/6 and the default scan on 2 cores).
pub fn effective_friction(
    fluid: &FluidParams,
    coupling: &CouplingParams,
    scan: FrictionScan,
) -> Result<EffectiveFriction> {
    let l = scan.box_nodes;
    if !(4..=64).contains(&l) {
        return Err(Error::param("box_nodes", l, "must be between 4 and 64"));
    }
    if !(1..=16).contains(&scan.per_axis) {
        return Err(Error::param(
            "per_axis",
            scan.per_axis,
            "must be between 1 and 16",
        ));
    }
    let fp = FluidParams {
        shape: [l; 3],
        kt: 0.0,
        force_density: [0.0; 3],
        ..fluid.clone()
    };
    let cp = CouplingParams {
        kt: Some(0.0),
        ..coupling.clone()
    };
    // Validate once (and get the lattice numbers) before the parallel runs.
    let probe = Fluid::new(fp.clone())?;
    Coupling::new(&probe, cp.clone())?;
    let n = scan.per_axis;
    let offsets: Vec<[f64; 3]> = (0..n * n * n)
        .map(|k| {
            let o = |i: usize| (i as f64 + 0.5) / n as f64;
            [o(k % n), o((k / n) % n), o(k / (n * n))]
        })
        .collect();
    let mobilities = offsets
        .par_iter()
        .map(|&d| mobility_at(&fp, &cp, d))
        .collect::<Result<Vec<f64>>>()?;
    let eta = fluid.viscosity;
    let hasimoto = HASIMOTO / (6.0 * std::f64::consts::PI * eta * l as f64 * fluid.agrid);
    let inf: Vec<f64> = mobilities.iter().map(|m| m + hasimoto).collect();
    let mean = inf.iter().sum::<f64>() / inf.len() as f64;
    let var = inf.iter().map(|m| (m - mean).powi(2)).sum::<f64>() / inf.len() as f64;
    let (lo, hi) = inf
        .iter()
        .fold((f64::INFINITY, 0.0f64), |(a, b), &m| (a.min(m), b.max(m)));
    let mut out = EffectiveFriction {
        g_mean: 0.0,
        g_min: 0.0,
        g_max: 0.0,
        mobility_spread: var.sqrt() / mean,
        gamma_eff: 1.0 / mean,
        friction: coupling.friction,
        viscosity: eta,
        agrid: fluid.agrid,
        samples: offsets.into_iter().zip(inf).collect(),
    };
    out.g_mean = out.g_of(mean);
    // High mobility = small g.
    out.g_min = out.g_of(hi);
    out.g_max = out.g_of(lo);
    Ok(out)
}

/// Steady mobility v/|F| (MD units, in the periodic box) of a particle pinned at offset `d`
/// (units of a) from a node, moving with a small velocity along x.
pub fn mobility_at(fp: &FluidParams, cp: &CouplingParams, d: [f64; 3]) -> Result<f64> {
    let mut fluid = Fluid::new(fp.clone())?;
    fluid.set_threads(1)?;
    let mut c = Coupling::new(&fluid, cp.clone())?;
    let a = fp.agrid;
    let l = fp.shape[0];
    let nodes = (l * l * l) as f64;
    // Nodes sit at (i + ½)a: offset d from node 2.
    let r = [d.map(|x| (2.5 + x) * a)];
    let v = [[1e-4 * a / fp.tau, 0.0, 0.0]]; // lattice speed 1e-4: linear response
    let k = c.steps_per_lb();
    let nu = fluid.lattice().nu;
    let t_relax = 1.0 / (nu * (std::f64::consts::TAU / l as f64).powi(2)); // LB steps
    let lb_steps = (15.0 * t_relax) as u64 + 200;
    let mut f = [[0.0; 3]];
    let mut last = f64::NAN;
    for step in 0..(4 * lb_steps * k) {
        c.forces(
            &mut fluid,
            Particles {
                positions: &r,
                velocities: &v,
                ids: None,
                friction: None,
                coupled: None,
            },
            &mut f,
        )?;
        // Give the fluid back +FΔt uniformly: its total momentum stays zero.
        let per_node = f[0].map(|x| x * cp.dt / fp.tau / nodes);
        for z in 0..l {
            for y in 0..l {
                for x in 0..l {
                    fluid.add_node_force(x, y, z, per_node);
                }
            }
        }
        c.end_step(&mut fluid)?;
        // Converged when the force changed by < 1e-7 over the last relaxation time.
        let t = step + 1;
        if t % (k * (t_relax as u64 + 1)) == 0 && t >= lb_steps * k {
            let now = f[0][0];
            if ((now - last) / now).abs() < 1e-7 {
                break;
            }
            last = now;
        }
    }
    Ok(-v[0][0] / f[0][0])
}
