//! Small statistics and measurement helpers shared by the CLI, the examples and the physics
//! tests: shear-wave projection, least-squares fits, block-averaged standard errors.

use crate::fluid::{Fluid, FluidParams};

/// Least-squares straight line y = a + b x; returns (a, b).
pub fn linear_fit(x: &[f64], y: &[f64]) -> (f64, f64) {
    assert_eq!(x.len(), y.len());
    let n = x.len() as f64;
    let mx = x.iter().sum::<f64>() / n;
    let my = y.iter().sum::<f64>() / n;
    let sxy: f64 = x.iter().zip(y).map(|(a, b)| (a - mx) * (b - my)).sum();
    let sxx: f64 = x.iter().map(|a| (a - mx) * (a - mx)).sum();
    let b = sxy / sxx;
    (my - b * mx, b)
}

/// Mean and its standard error from `blocks` equal blocks of a correlated series (the blocks
/// must be longer than the correlation time; the error of the error is ~ 1/√(2·blocks)).
pub fn block_mean_stderr(series: &[f64], blocks: usize) -> (f64, f64) {
    assert!(blocks >= 2 && series.len() >= blocks);
    let len = series.len() / blocks;
    let means: Vec<f64> = (0..blocks)
        .map(|b| series[b * len..(b + 1) * len].iter().sum::<f64>() / len as f64)
        .collect();
    let m = means.iter().sum::<f64>() / blocks as f64;
    let var = means.iter().map(|v| (v - m) * (v - m)).sum::<f64>() / (blocks - 1) as f64;
    (m, (var / blocks as f64).sqrt())
}

/// Initial velocity of a transverse shear wave: u_x(z) = amplitude · sin(2π mode (z+½)/nz)
/// (MD velocity units), density uniform.
pub fn set_shear_wave(fluid: &mut Fluid, amplitude: f64, mode: usize) -> crate::Result<()> {
    let nz = fluid.shape()[2] as f64;
    let rho = fluid.params().density;
    let k = std::f64::consts::TAU * mode as f64 / nz;
    fluid.set_equilibrium(|_, _, z| (rho, [amplitude * (k * (z as f64 + 0.5)).sin(), 0.0, 0.0]))
}

/// Amplitude of the shear wave of [`set_shear_wave`]: (2/N) Σ u_x sin(k (z+½)) over nodes.
pub fn shear_wave_amplitude(fluid: &Fluid, mode: usize) -> f64 {
    let nz = fluid.shape()[2] as f64;
    let k = std::f64::consts::TAU * mode as f64 / nz;
    let units = fluid.lattice().units;
    let mut s = 0.0;
    let mut n = 0usize;
    fluid.for_each_fluid_node(|v| {
        let (rho, j) = v.rho_j();
        s += j[0] / rho * (k * (v.xyz[2] as f64 + 0.5)).sin();
        n += 1;
    });
    units.velocity_from_lattice(2.0 * s / n as f64)
}

/// Kinematic viscosity from a decaying shear wave, A(t) = A₀ exp(−ν k² t) (DL09 §5.3):
/// least-squares slope of ln A over the samples (t, A) with A > 0; k = 2π mode/(nz a).
pub fn viscosity_from_decay(times: &[f64], amps: &[f64], k: f64) -> f64 {
    let (t, l): (Vec<f64>, Vec<f64>) = times
        .iter()
        .zip(amps)
        .filter(|(_, &a)| a > 0.0)
        .map(|(&t, &a)| (t, a.ln()))
        .unzip();
    let (_, slope) = linear_fit(&t, &l);
    -slope / (k * k)
}

/// Kinematic viscosity (MD units) measured from a shear wave of `mode` along z in a fluid of
/// `params` (k_BT = 0 for a clean fit): amplitude 10⁻³ (MD velocity units), 1.5 e-folds of the
/// input ν, fitted by [`viscosity_from_decay`] after the first 20 steps, in which the
/// non-equilibrium stress builds up from the equilibrium start (DL09 §5.3).
pub fn shear_wave_decay_viscosity(params: FluidParams, mode: usize) -> crate::Result<f64> {
    let mut fl = Fluid::new(params)?;
    set_shear_wave(&mut fl, 1e-3, mode)?;
    let nz = fl.shape()[2] as f64;
    let (nu, units) = (fl.lattice().nu, fl.lattice().units);
    let k_lattice = std::f64::consts::TAU * mode as f64 / nz;
    let steps = (1.5 / (nu * k_lattice * k_lattice)) as u64;
    let (mut t, mut a) = (Vec::new(), Vec::new());
    for s in 1..=steps {
        fl.step()?;
        if s >= 20 {
            t.push(s as f64 * units.tau);
            a.push(shear_wave_amplitude(&fl, mode));
        }
    }
    let k = k_lattice / units.agrid;
    Ok(viscosity_from_decay(&t, &a, k))
}

/// Steady Poiseuille flow driven by the body force of `params` along x between the halfway
/// bounce-back wall at z = 0 (≡ z = H = nz a in the periodic box) and itself: started from the
/// exact profile u(z) = f z (H − z)/(2η) and run 40 e-folds of the slowest mode (ν π² t / H²).
/// Returns the measured u_x at the node heights z = (k + ½) a, k = 0..nz, and the exact one
/// there (MD units; the velocity at x = y = 0).
pub fn poiseuille_profile(params: FluidParams) -> crate::Result<(Vec<f64>, Vec<f64>)> {
    let (f, eta, a) = (params.force_density[0], params.viscosity, params.agrid);
    let mut fl = Fluid::new(params)?;
    fl.add_wall(crate::fluid::boundaries::Face::ZLo, [0.0; 3])?;
    let nz = fl.shape()[2];
    let h = nz as f64 * a;
    let exact = |z: f64| f * z * (h - z) / (2.0 * eta);
    let rho = fl.params().density;
    fl.set_equilibrium(|_, _, z| (rho, [exact((z as f64 + 0.5) * a), 0.0, 0.0]))?;
    let nu = fl.lattice().nu;
    let steps = (40.0 * (nz * nz) as f64 / (nu * std::f64::consts::PI.powi(2))) as u64;
    fl.run(steps)?;
    let v = fl.velocity_field();
    // Layout (nx, ny, nz, 3): node (0, 0, z) is at 3z.
    let u = (0..nz).map(|z| v[3 * z]).collect();
    let want = (0..nz).map(|z| exact((z as f64 + 0.5) * a)).collect();
    Ok((u, want))
}

/// Hasimoto's leading finite-size coefficient for a simple cubic array (D09 eq. 53).
pub const HASIMOTO: f64 = 2.837297;

/// Steady mobility v_rel/F of one particle dragged by a force `force` along x through the
/// athermal fluid `params` (its body force is replaced by the opposite of the drag, spread
/// uniformly, so the net force is zero). v_rel is the particle velocity relative to the mean
/// fluid velocity; the average runs over 12 + 12 relaxation times ν(2π/L)² of the slowest fluid
/// mode. The particle moves along a node line in y and z. Returns 1/Γ_eff(L).
pub fn drag_mobility(
    params: &crate::FluidParams,
    coupling: &crate::CouplingParams,
    mass: f64,
    force: f64,
) -> crate::Result<f64> {
    let [l, ly, lz] = params.shape;
    let a = params.agrid;
    let volume = (l * ly * lz) as f64 * a * a * a;
    let fp = crate::FluidParams {
        kt: 0.0,
        force_density: [-force / volume, 0.0, 0.0],
        ..params.clone()
    };
    let fluid = crate::Fluid::new(fp)?;
    let nu = fluid.lattice().nu;
    let mut s = crate::System::new(
        fluid,
        crate::CouplingParams {
            kt: Some(0.0),
            ..coupling.clone()
        },
    )?;
    s.add_particle(
        0,
        mass,
        [
            0.3 * a,
            (ly as f64 / 2.0 + 0.5) * a,
            (lz as f64 / 2.0 + 0.5) * a,
        ],
        [0.0; 3],
    )?;
    s.external[0] = [force, 0.0, 0.0];
    let lmax = l.max(ly).max(lz) as f64;
    let t_relax = 1.0 / (nu * (std::f64::consts::TAU / lmax).powi(2)); // LB steps
    let k = (params.tau / coupling.dt).round().max(1.0) as u64; // MD steps per LB step
    let n_eq = ((12.0 * t_relax) as u64 + 500) * k;
    let n_avg = ((12.0 * t_relax) as u64 + 1000) * k;
    s.run(n_eq)?;
    let mut sum = 0.0;
    for _ in 0..n_avg {
        s.step()?;
        let fl = s.fluid().expect("lattice solvent");
        let ubar = fl.total_momentum()[0] / fl.total_mass();
        sum += s.velocities[0][0] - ubar;
    }
    Ok(sum / n_avg as f64 / force)
}

/// g of 1/Γ_eff(L) = 1/Γ + 1/(g η a) − 2.837297/(6πηL) from a measured mobility (D09 eq. 51).
pub fn fitted_g(mobility: f64, friction: f64, eta: f64, agrid: f64, box_l: f64) -> f64 {
    let inv = mobility - 1.0 / friction + HASIMOTO / (6.0 * std::f64::consts::PI * eta * box_l);
    1.0 / (eta * agrid * inv)
}

/// VACF tail of a tracer per Cartesian component, (k_BT/12ρ)[π (D + ν) t]^(−3/2) (DL09;
/// ρ mass density, ν kinematic viscosity; all MD units).
pub fn vacf_tail(kt: f64, rho: f64, d: f64, nu: f64, t: f64) -> f64 {
    kt / (12.0 * rho) * (std::f64::consts::PI * (d + nu) * t).powf(-1.5)
}

/// Histogram of samples that should be standard normal: 24 bins of width ¼ over [−3, 3] plus
/// the two tails, and the χ² of the counts against the normal probabilities (25 degrees of
/// freedom for independent samples: mean 25, standard deviation √50).
#[derive(Clone, Debug, Default)]
pub struct NormalHistogram {
    counts: [u64; 26],
}

impl NormalHistogram {
    pub fn add(&mut self, z: f64) {
        let bin = if z < -3.0 {
            0
        } else if z >= 3.0 {
            25
        } else {
            (1 + ((z + 3.0) / 0.25) as usize).min(24)
        };
        self.counts[bin] += 1;
    }

    pub fn chi2(&self) -> f64 {
        let total: u64 = self.counts.iter().sum();
        let cdf = |z: f64| 0.5 * (1.0 + erf(z / std::f64::consts::SQRT_2));
        self.counts
            .iter()
            .enumerate()
            .map(|(b, &c)| {
                let p = match b {
                    0 => cdf(-3.0),
                    25 => 1.0 - cdf(3.0),
                    _ => cdf(-3.0 + 0.25 * b as f64) - cdf(-3.0 + 0.25 * (b - 1) as f64),
                };
                let e = p * total as f64;
                (c as f64 - e).powi(2) / e
            })
            .sum()
    }
}

/// Error function by its Maclaurin series, accurate to ~1e-15 for |x| ≤ 3 (the range used).
pub fn erf(x: f64) -> f64 {
    let (mut term, mut sum) = (x, x);
    for n in 1..100 {
        term *= -x * x / n as f64;
        sum += term / (2 * n + 1) as f64;
    }
    sum * 2.0 / std::f64::consts::PI.sqrt()
}
