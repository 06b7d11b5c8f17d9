//! Observables of the fluid, in MD units unless said otherwise. All use the pre-collision
//! populations n(x, t) and the hydrodynamic velocity u = (j + f/2)/ρ with f the force of the
//! coming step (docs/physics.md §4: reported momentum includes +f/2).
//!
//! Fields are returned in C order with shape (nx, ny, nz[, ...]) — x slowest — as numpy users
//! expect; solid nodes report density 0 and velocity 0.

use super::collision::{collide, stress_equilibrium};
use super::modes::to_modes;
use super::Fluid;
use crate::lattice::d3q19::{B, C, CS2, Q};

/// Per-mode fluctuation statistics in lattice units (see [`Fluid::mode_variances`]).
#[derive(Clone, Debug)]
pub struct ModeVariances {
    /// ⟨δm_k²⟩ over fluid nodes, δm_k = m_k − m_k^eq(ρ, u); entries 0..3 are zero.
    pub measured: [f64; Q],
    /// The equilibrium prediction μ ρ b_k (DSL07), μ = k_BT/c_s², ρ the mean node density.
    pub expected: [f64; Q],
}

/// One fluid node seen by an observable: coordinates, populations and force of the next step.
pub struct NodeView {
    pub xyz: [usize; 3],
    pub n: [f64; Q],
    pub force: [f64; 3],
}

impl NodeView {
    /// Density ρ and hydrodynamic momentum j + f/2, lattice units.
    pub fn rho_j(&self) -> (f64, [f64; 3]) {
        let m = to_modes(&self.n);
        (
            m[0],
            [
                m[1] + 0.5 * self.force[0],
                m[2] + 0.5 * self.force[1],
                m[3] + 0.5 * self.force[2],
            ],
        )
    }
}

impl Fluid {
    /// Visit every fluid node (x fastest) with its pre-collision populations.
    pub fn for_each_fluid_node(&self, mut visit: impl FnMut(&NodeView)) {
        let [nx, ny, nz] = self.sub.block.shape;
        let mut buf = vec![0.0; Q * nx];
        for z in 0..nz {
            for y in 0..ny {
                self.gather_row(&self.f, y, z, &mut buf);
                for x in 0..nx {
                    if self.walls.is_solid(self.sub.block.node(x, y, z)) {
                        continue;
                    }
                    let view = NodeView {
                        xyz: [x, y, z],
                        n: std::array::from_fn(|i| buf[i * nx + x]),
                        force: self.node_force(x, y, z),
                    };
                    visit(&view);
                }
            }
        }
    }

    /// Number of fluid (non-solid) nodes.
    pub fn fluid_nodes(&self) -> usize {
        self.sub.block.len() - self.walls.solid.iter().filter(|&&s| s).count()
    }

    /// Total fluid mass Σρ a³.
    pub fn total_mass(&self) -> f64 {
        let mut s = 0.0;
        self.for_each_fluid_node(|v| s += v.n.iter().sum::<f64>());
        s
    }

    /// Total fluid momentum Σ(j + f/2), MD units.
    pub fn total_momentum(&self) -> [f64; 3] {
        let mut p = [0.0; 3];
        self.for_each_fluid_node(|v| {
            let (_, j) = v.rho_j();
            for a in 0..3 {
                p[a] += j[a];
            }
        });
        p.map(|x| self.lp.units.momentum_from_lattice(x))
    }

    fn out_index(&self, xyz: [usize; 3]) -> usize {
        let [_, ny, nz] = self.sub.block.shape;
        (xyz[0] * ny + xyz[1]) * nz + xyz[2]
    }

    /// Mass density field, shape (nx, ny, nz).
    pub fn density_field(&self) -> Vec<f64> {
        let mut out = vec![0.0; self.sub.block.len()];
        let u = self.lp.units;
        self.for_each_fluid_node(|v| {
            out[self.out_index(v.xyz)] = u.density_from_lattice(v.n.iter().sum());
        });
        out
    }

    /// Hydrodynamic velocity field u = (j + f/2)/ρ, shape (nx, ny, nz, 3).
    pub fn velocity_field(&self) -> Vec<f64> {
        let mut out = vec![0.0; 3 * self.sub.block.len()];
        let u = self.lp.units;
        self.for_each_fluid_node(|v| {
            let (rho, j) = v.rho_j();
            let k = 3 * self.out_index(v.xyz);
            for a in 0..3 {
                out[k + a] = u.velocity_from_lattice(j[a] / rho);
            }
        });
        out
    }

    /// Physical pressure tensor (momentum flux) of one node, lattice units: the average of the
    /// pre-collision second moment and the deterministic post-collision one, i.e.
    /// Π^eq + ½(1 + γ)(Π^neq + ½(uf + fu)) with Π^eq = ρc_s² I + ρuu, u = (j + f/2)/ρ, γ_s on
    /// the traceless part and γ_b on the trace (Guo forcing; as ESPResSo). In a flow its
    /// deviatoric part is the viscous stress −ρν(∂u + ∂uᵀ) (bulk part with ν_b).
    pub fn node_pressure_tensor(&self, v: &NodeView) -> [[f64; 3]; 3] {
        let post = collide(&v.n, v.force, &self.rel, None).0;
        let (a, b) = (second_moment(&v.n), second_moment(&post));
        std::array::from_fn(|i| std::array::from_fn(|j| 0.5 * (a[i][j] + b[i][j])))
    }

    fn tensor_field(&self, node: impl Fn(&NodeView) -> [[f64; 3]; 3]) -> Vec<f64> {
        let mut out = vec![0.0; 9 * self.sub.block.len()];
        let u = self.lp.units;
        self.for_each_fluid_node(|v| {
            let k = 9 * self.out_index(v.xyz);
            let p = node(v);
            for a in 0..3 {
                for b in 0..3 {
                    out[k + 3 * a + b] = u.stress_from_lattice(p[a][b]);
                }
            }
        });
        out
    }

    fn mean_tensor(&self, node: impl Fn(&NodeView) -> [[f64; 3]; 3]) -> [[f64; 3]; 3] {
        let mut s = [[0.0; 3]; 3];
        self.for_each_fluid_node(|v| {
            let p = node(v);
            for a in 0..3 {
                for b in 0..3 {
                    s[a][b] += p[a][b];
                }
            }
        });
        let n = self.fluid_nodes() as f64;
        let u = self.lp.units;
        s.map(|row| row.map(|x| u.stress_from_lattice(x / n)))
    }

    /// Physical pressure tensor ([`Fluid::node_pressure_tensor`]), shape (nx, ny, nz, 3, 3),
    /// MD units. At rest its equilibrium mean is (ρ c_s² + k_BT/a³) δ_αβ; in a shear flow
    /// its off-diagonal part is −η ∂u_α/∂x_β (η the dynamic viscosity).
    pub fn pressure_tensor_field(&self) -> Vec<f64> {
        self.tensor_field(|v| self.node_pressure_tensor(v))
    }

    /// Raw second moment Σ_i n_i c_iα c_iβ of the pre-collision populations, shape
    /// (nx, ny, nz, 3, 3), MD units (for Green–Kubo). Its equilibrium mean is also
    /// (ρ c_s² + k_BT/a³) δ_αβ, but in a flow its viscous part is the physical one times
    /// 2/(1 + γ) = (ν + 1/6)/ν (shear).
    pub fn pressure_tensor_raw_field(&self) -> Vec<f64> {
        self.tensor_field(|v| second_moment(&v.n))
    }

    /// Mean of the physical pressure tensor over fluid nodes, MD units.
    pub fn mean_pressure_tensor(&self) -> [[f64; 3]; 3] {
        self.mean_tensor(|v| self.node_pressure_tensor(v))
    }

    /// Mean of the raw second moment over fluid nodes, MD units.
    pub fn mean_pressure_tensor_raw(&self) -> [[f64; 3]; 3] {
        self.mean_tensor(|v| second_moment(&v.n))
    }

    /// Kinetic temperature of the fluid, ⟨ρ u²⟩ a³ / 3 over fluid nodes (energy, MD units).
    /// In equilibrium it equals k_BT (1 − 1/N) when the total momentum is fixed at zero.
    pub fn kinetic_temperature(&self) -> f64 {
        let mut s = 0.0;
        self.for_each_fluid_node(|v| {
            let (rho, j) = v.rho_j();
            s += (j[0] * j[0] + j[1] * j[1] + j[2] * j[2]) / rho;
        });
        self.lp
            .units
            .energy_from_lattice(s / (3.0 * self.fluid_nodes() as f64))
    }

    /// Thermal k_BT (MD units) from the nine ghost modes 10..18: c_s² Σ_k ⟨δm_k²⟩/(ρ Σ_k b_k),
    /// whose equilibrium variance is μρb_k (DSL07) and which a smooth flow does not excite, so
    /// a mean or laminar flow is not counted as heat (unlike [`Fluid::kinetic_temperature`]).
    pub fn thermal_kt(&self) -> f64 {
        let rho = self.total_mass() / self.fluid_nodes() as f64;
        let mv = self.mode_variances();
        let measured: f64 = mv.measured[10..].iter().sum();
        let b: f64 = B[10..].iter().sum();
        self.lp
            .units
            .energy_from_lattice(CS2 * measured / (rho * b))
    }

    /// Mean squared non-equilibrium part of every mode over fluid nodes, with the prediction
    /// ⟨δm_k²⟩ = μ ρ b_k (docs/physics.md §8), lattice units.
    pub fn mode_variances(&self) -> ModeVariances {
        let mut s = [0.0; Q];
        let mut rho_sum = 0.0;
        self.for_each_fluid_node(|v| {
            let m = to_modes(&v.n);
            let (rho, j) = v.rho_j();
            rho_sum += rho;
            let u = j.map(|x| x / rho);
            let eq = stress_equilibrium(rho, u);
            for k in 4..Q {
                let e = if k < 10 { eq[k - 4] } else { 0.0 };
                s[k] += (m[k] - e).powi(2);
            }
        });
        let n = self.fluid_nodes() as f64;
        let mu = self.lp.kt / CS2;
        let rho_mean = rho_sum / n;
        let mut expected = [0.0; Q];
        for k in 4..Q {
            expected[k] = mu * rho_mean * B[k];
        }
        ModeVariances {
            measured: s.map(|x| x / n),
            expected,
        }
    }
}

/// Σ_i n_i c_iα c_iβ, lattice units.
pub fn second_moment(n: &[f64; Q]) -> [[f64; 3]; 3] {
    let mut p = [[0.0; 3]; 3];
    for (i, &ni) in n.iter().enumerate() {
        for a in 0..3 {
            for b in 0..3 {
                p[a][b] += ni * (C[i][a] * C[i][b]) as f64;
            }
        }
    }
    p
}
