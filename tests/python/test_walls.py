"""The coupling next to walls, seen from Python (issue 10.1 and 10.4).

The example of the issue: a Couette channel along x (wall xlo at rest, xhi moving with
U = 0.01 along z), 3000 steps, then resting particles feel F = friction * u(x). Before, the
stencil wrapped across the walls (u/U = 0.59 at x = 9.9, 0.41 at x = 0.1); now u/U = x/L up to
the fluid's own compressibility error ~3e-7 (tolerance 2e-6, see tests/walls.rs).
"""

import fluctlb
import numpy as np
import pytest


def couette(u_wall=0.01):
    f = fluctlb.Fluid((10, 4, 4), viscosity=1 / 6, ghost_modes="trt")
    f.add_wall("xlo")
    f.add_wall("xhi", (0.0, 0.0, u_wall))
    f.step(3000)
    return f


def test_couette_seen_by_particles_up_to_the_walls():
    f = couette()
    c = fluctlb.Coupling(f, friction=0.1, dt=1.0)
    x = np.array([9.5, 9.9, 10.0, 0.1, 0.0, 5.0])
    pos = np.column_stack([x, np.full_like(x, 1.3), np.full_like(x, 2.1)])
    u = c.fluid_velocity(pos)
    forces = c.forces(pos, np.zeros_like(pos))
    np.testing.assert_allclose(forces[:, 2] / 0.1 / 0.01, x / 10, atol=2e-6)
    np.testing.assert_allclose(u[:, 2], forces[:, 2] / 0.1, rtol=0, atol=1e-15)


def test_fluid_velocity_is_what_the_force_uses():
    # A thermal fluid with a coupled step behind it: Fluid.velocity and the coupling's view
    # differ (the coupling uses the last step's force, Fluid.velocity the coming one), and
    # F = -friction (v - u(r)) holds with u from Coupling.fluid_velocity (noise off: kT = 0).
    f = fluctlb.Fluid((6, 6, 6), kT=1e-3, seed=3)
    c = fluctlb.Coupling(f, friction=0.5, dt=1.0, kT=0.0)
    rng = np.random.default_rng(1)
    pos = rng.uniform(0, 6, (20, 3))
    vel = rng.normal(0, 0.03, (20, 3))
    for _ in range(3):
        c.forces(pos, vel)
        c.end_step()
    u = c.fluid_velocity(pos)
    forces = c.forces(pos, vel)
    np.testing.assert_allclose(forces, -0.5 * (vel - u), rtol=0, atol=1e-15)


def test_particles_beyond_a_wall_are_refused():
    f = couette()
    c = fluctlb.Coupling(f, friction=0.1, dt=1.0)
    with pytest.raises(fluctlb.ParameterError, match=r"particle 0 position x = 10.5"):
        c.forces(np.array([[10.5, 1.0, 1.0]]), np.zeros((1, 3)))


def test_boundary_momentum_closes_the_balance():
    f = couette()
    p0 = np.add(f.total_momentum(), f.boundary_momentum())
    f.step(50)
    p1 = np.add(f.total_momentum(), f.boundary_momentum())
    np.testing.assert_allclose(p1, p0, rtol=0, atol=1e-12)
    assert abs(f.boundary_momentum()[2]) > 0
