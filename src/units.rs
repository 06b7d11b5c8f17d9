//! MD units ↔ lattice units, and viscosity ↔ relaxation parameters. The only place where
//! unit conversions happen.
//!
//! Lattice units set a = τ_LB = 1 and keep the mass unit (docs/physics.md §1): position ÷ a,
//! time ÷ τ, velocity × τ/a, force × τ²/a, energy × τ²/a², mass density × a³.

/// The two scales that define lattice units: grid spacing `agrid` (a) and LB time step `tau` (τ).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LatticeUnits {
    pub agrid: f64,
    pub tau: f64,
}

impl LatticeUnits {
    /// Mass density: ρ_L = ρ a³ (mass per node).
    pub fn density_to_lattice(&self, rho: f64) -> f64 {
        rho * self.agrid.powi(3)
    }
    pub fn density_from_lattice(&self, rho_l: f64) -> f64 {
        rho_l / self.agrid.powi(3)
    }
    /// Kinematic viscosity: ν_L = (η/ρ) τ / a².
    pub fn kinematic_viscosity_to_lattice(&self, nu: f64) -> f64 {
        nu * self.tau / (self.agrid * self.agrid)
    }
    pub fn kinematic_viscosity_from_lattice(&self, nu_l: f64) -> f64 {
        nu_l * self.agrid * self.agrid / self.tau
    }
    /// Energy (kT): E_L = E τ²/a².
    pub fn energy_to_lattice(&self, e: f64) -> f64 {
        e * self.tau * self.tau / (self.agrid * self.agrid)
    }
    pub fn energy_from_lattice(&self, e_l: f64) -> f64 {
        e_l * self.agrid * self.agrid / (self.tau * self.tau)
    }
    /// Velocity: u_L = u τ/a.
    pub fn velocity_to_lattice(&self, u: f64) -> f64 {
        u * self.tau / self.agrid
    }
    pub fn velocity_from_lattice(&self, u_l: f64) -> f64 {
        u_l * self.agrid / self.tau
    }
    /// Momentum: p_L = p τ/a (mass unit unchanged).
    pub fn momentum_from_lattice(&self, p_l: f64) -> f64 {
        p_l * self.agrid / self.tau
    }
    /// Force density (force per volume) → momentum given to one node in one LB step, in lattice
    /// units: f a³ τ / (a/τ) = f a² τ².
    pub fn force_density_to_lattice(&self, f: f64) -> f64 {
        f * self.agrid * self.agrid * self.tau * self.tau
    }
    /// Force (on a particle or a node) → lattice momentum per LB step: F τ / (a/τ) = F τ²/a.
    pub fn force_to_lattice(&self, f: f64) -> f64 {
        f * self.tau * self.tau / self.agrid
    }
    pub fn force_from_lattice(&self, f_l: f64) -> f64 {
        f_l * self.agrid / (self.tau * self.tau)
    }
    /// Stress / pressure (momentum flux): Π_L = Π a τ².
    pub fn stress_from_lattice(&self, p_l: f64) -> f64 {
        p_l / (self.agrid * self.tau * self.tau)
    }
}

/// Shear relaxation parameter from the lattice kinematic viscosity (D09 eq. 49):
/// ν = (1+γ_s) / (6 (1−γ_s)) ⇔ γ_s = (6ν − 1)/(6ν + 1).
pub fn gamma_shear(nu_l: f64) -> f64 {
    (6.0 * nu_l - 1.0) / (6.0 * nu_l + 1.0)
}

/// Inverse of [`gamma_shear`].
pub fn nu_from_gamma_shear(g: f64) -> f64 {
    (1.0 + g) / (6.0 * (1.0 - g))
}

/// Bulk relaxation parameter from the lattice kinematic bulk viscosity (D09 eq. 50):
/// ν_b = (1+γ_b) / (9 (1−γ_b)) ⇔ γ_b = (9ν_b − 1)/(9ν_b + 1).
pub fn gamma_bulk(nub_l: f64) -> f64 {
    (9.0 * nub_l - 1.0) / (9.0 * nub_l + 1.0)
}

/// Inverse of [`gamma_bulk`].
pub fn nub_from_gamma_bulk(g: f64) -> f64 {
    (1.0 + g) / (9.0 * (1.0 - g))
}

/// Odd-ghost relaxation parameter of the two-relaxation-time "magic" choice: with relaxation
/// rates λ = 1 − γ, Λ = (1/λ_e − ½)(1/λ_o − ½) (Ginzburg, Verhaeghe & d'Humières 2008). With the
/// even rate λ_e = 1 − γ_s, 1/λ_e − ½ = 3ν and so 1/λ_o = ½ + Λ/(3ν).
pub fn gamma_odd_trt(nu_l: f64, magic: f64) -> f64 {
    1.0 - 1.0 / (0.5 + magic / (3.0 * nu_l))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn viscosity_round_trips() {
        for nu in [0.01, 1.0 / 6.0, 0.25, 3.0] {
            assert!((nu_from_gamma_shear(gamma_shear(nu)) - nu).abs() < 1e-14 * nu.max(1.0));
            assert!((nub_from_gamma_bulk(gamma_bulk(nu)) - nu).abs() < 1e-14 * nu.max(1.0));
        }
        // ν = 1/6 is BGK τ = 1: γ_s = 0.
        assert_eq!(gamma_shear(1.0 / 6.0), 0.0);
        // Λ = 3/16 at ν = 1/6: λ_e = 1, λ_o = 1/(½ + 3/8) = 8/7.
        assert!((gamma_odd_trt(1.0 / 6.0, 3.0 / 16.0) - (1.0 - 8.0 / 7.0)).abs() < 1e-15);
    }

    #[test]
    fn unit_conversions_are_consistent() {
        let u = LatticeUnits {
            agrid: 0.5,
            tau: 0.02,
        };
        // kT = m v²: energy and velocity scale consistently.
        let v = 3.0;
        assert!((u.energy_to_lattice(v * v) - u.velocity_to_lattice(v).powi(2)).abs() < 1e-12);
        // Force density times node volume is a force.
        assert!((u.force_density_to_lattice(2.0) - u.force_to_lattice(2.0 * 0.125)).abs() < 1e-15);
        assert!((u.velocity_from_lattice(u.velocity_to_lattice(1.7)) - 1.7).abs() < 1e-14);
    }
}
