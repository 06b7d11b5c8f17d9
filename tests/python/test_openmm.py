"""fluctlb.openmm.LBForce with the real openmm==8.6.1 wheel (Reference and CPU platforms): same
trajectory as the native MD, momentum conservation with reporters, temperature, a polymer,
checkpoints, and bad input."""

import os
import re

import fluctlb
import numpy as np
import pytest

openmm = pytest.importorskip("openmm")
from fluctlb.openmm import KB, LBForce, library_path
from openmm import app, unit

if not os.path.exists(library_path()):
    pytest.skip(
        "the compiled OpenMM force is not built (make openmm-force)",
        allow_module_level=True,
    )

# Water-like LB in OpenMM units: agrid 0.5 nm, tau 0.01 ps (5 steps of 2 fs), rho 600 amu/nm^3,
# eta 600 amu/(nm ps) (1 mPa s); Gamma tau/(rho a^3) = 750 * 0.01 / 75 = 0.1.
LB = {
    "agrid": 0.5,
    "tau": 0.01,
    "density": 600.0,
    "viscosity": 600.0,
    "temperature": 300.0,
    "friction": 750.0,
}
DT, MASS = 0.002, 100.0


def gas_system(n, box, **kw):
    s = openmm.System()
    for _ in range(n):
        s.addParticle(MASS)
    s.setDefaultPeriodicBoxVectors(
        openmm.Vec3(box, 0, 0), openmm.Vec3(0, box, 0), openmm.Vec3(0, 0, box)
    )
    f = LBForce(**{**LB, **kw})
    s.addForce(f)
    return s, f


def context(system, platform="Reference"):
    integ = openmm.VerletIntegrator(DT)
    return openmm.Context(
        system, integ, openmm.Platform.getPlatformByName(platform)
    ), integ


def block_stats(a, blocks=10):
    m = a[: len(a) // blocks * blocks].reshape(blocks, -1).mean(axis=1)
    return a.mean(), m.std(ddof=1) / np.sqrt(blocks)


def test_same_trajectory_as_native_md():
    """Leapfrog with the force at x(n), v(n−½) is velocity Verlet shifted by half a step: with
    x_OpenMM(0) = x0 + v0·dt and v_OpenMM(−½) = v0, x_OpenMM(s) = x_native(s + 1) for an ideal
    gas, with the same seed, Γ, dt, tau. Agreement to 1e-9 nm (round-off: the Reference
    integrator recomputes v from the position change)."""
    n, box, seed, steps = 30, 3.0, 5, 200
    rng = np.random.default_rng(2)
    x0 = rng.uniform(0, box, (n, 3))
    v0 = rng.normal(0, np.sqrt(KB * 300 / MASS), (n, 3))
    s, force = gas_system(n, box, seed=seed)
    ctx, integ = context(s)
    ctx.setPositions(x0 + v0 * DT)
    ctx.setVelocities(v0)
    integ.step(steps)
    x_omm = (
        ctx.getState(getPositions=True)
        .getPositions(asNumpy=True)
        .value_in_unit(unit.nanometer)
    )
    fluid = fluctlb.Fluid(
        (6, 6, 6),
        agrid=0.5,
        tau=0.01,
        density=600.0,
        viscosity=600.0,
        kT=KB * 300,
        seed=seed,
    )
    native = fluctlb.System(fluid, dt=DT, friction=750.0, seed=seed)
    native.add_particles(x0, velocities=v0, masses=MASS)
    native.run(steps + 1)
    d = (np.asarray(x_omm) - native.positions + box / 2) % box - box / 2
    assert np.abs(d).max() < 1e-9
    assert (
        force.host.md_steps == steps - 1
    )  # the last MD step closes at the next evaluation


@pytest.mark.parametrize("platform", ["Reference", "CPU"])
def test_momentum_with_reporters_and_temperature(platform, tmp_path):
    """Reporters and getState(getEnergy=True) every step must not double-count: fluid +
    particle momentum stays constant to 1e-9 of √(N m kT) ≈ 270 amu nm/ps (round-off; the CPU
    platform integrates Verlet and adds this force in double precision too). The kinetic
    temperature from OpenMM's kinetic energy (full-step velocities) equals T: 300 particles,
    200 samples 150 steps apart (> 2 velocity relaxation times m/Γ = 67 steps); one sample
    has SE √(2/900) = 4.7 %, the mean ≈ 0.35 %; tolerance 4 block SE, and the issue's 2 %."""
    n, box = 300, 4.0
    s, force = gas_system(n, box, seed=9)
    integ = openmm.VerletIntegrator(DT)
    sim = app.Simulation(
        app.Topology(), s, integ, openmm.Platform.getPlatformByName(platform)
    )
    rng = np.random.default_rng(4)
    sim.context.setPositions(rng.uniform(0, box, (n, 3)))
    sim.context.setVelocitiesToTemperature(300 * unit.kelvin, 3)
    p0 = np.array(force.total_momentum(sim.context))
    sim.reporters.append(
        app.StateDataReporter(
            str(tmp_path / "log.csv"), 1, step=True, kineticEnergy=True
        )
    )
    drift = 0.0
    for _ in range(300):
        sim.step(1)
        sim.context.getState(getEnergy=True)
        sim.context.getState(getEnergy=True, getForces=True)
        drift = max(
            drift, np.abs(np.array(force.total_momentum(sim.context)) - p0).max()
        )
    scale = np.sqrt(n * MASS * KB * 300)
    print(f"{platform}: momentum drift {drift:.2e} (scale {scale:.0f})")
    assert drift < 1e-9 * scale
    assert force.host.md_steps == 300  # one MD step per step, however often forces ran
    sim.reporters.clear()
    sim.step(1000)
    temps = []
    for _ in range(200):
        sim.step(150)
        ke = sim.context.getState(getEnergy=True).getKineticEnergy()
        temps.append(2 * ke.value_in_unit(unit.kilojoule_per_mole) / (3 * n * KB))
    mean, se = block_stats(np.array(temps))
    print(f"{platform}: T = {mean:.2f} ± {se:.2f} K (300)")
    assert abs(mean / 300 - 1) < 4 * se / 300
    assert abs(mean / 300 - 1) < 0.02


def test_polymer_stable_at_temperature():
    """A 20-bead chain, HarmonicBondForce + WCA (CustomNonbondedForce), coupled through the
    force: bonds stay near their length and T is 300 K within 4 block SE (400 samples 100 steps
    apart; one sample SE √(2/60) = 18 %, the mean ≈ 1 %; Reference platform: deterministic)."""
    n, box, sigma, eps = 20, 7.0, 0.3, KB * 300
    s = openmm.System()
    for _ in range(n):
        s.addParticle(MASS)
    s.setDefaultPeriodicBoxVectors(
        openmm.Vec3(box, 0, 0), openmm.Vec3(0, box, 0), openmm.Vec3(0, 0, box)
    )
    bonds = openmm.HarmonicBondForce()
    for i in range(n - 1):
        bonds.addBond(i, i + 1, 0.3, 30 * eps / sigma**2)
    bonds.setUsesPeriodicBoundaryConditions(True)
    s.addForce(bonds)
    wca = openmm.CustomNonbondedForce(
        "4*eps*((sig/r)^12-(sig/r)^6)+eps; sig=0.3; eps=2.494"
    )
    wca.setNonbondedMethod(openmm.CustomNonbondedForce.CutoffPeriodic)
    wca.setCutoffDistance(sigma * 2 ** (1 / 6))
    for _ in range(n):
        wca.addParticle([])
    wca.createExclusionsFromBonds([(i, i + 1) for i in range(n - 1)], 1)
    s.addForce(wca)
    force = LBForce(**LB, seed=4)
    s.addForce(force)
    ctx, integ = context(s)
    x = np.array([[0.5 + 0.29 * i, 3.0 + 0.05 * (i % 2), 3.0] for i in range(n)])
    ctx.setPositions(x)
    ctx.setVelocitiesToTemperature(300, 1)
    integ.step(2000)
    temps = []
    for _ in range(400):
        integ.step(100)
        ke = ctx.getState(getEnergy=True).getKineticEnergy()
        temps.append(2 * ke.value_in_unit(unit.kilojoule_per_mole) / (3 * n * KB))
    pos = (
        ctx.getState(getPositions=True)
        .getPositions(asNumpy=True)
        .value_in_unit(unit.nanometer)
    )
    bl = np.linalg.norm(np.diff(np.asarray(pos), axis=0), axis=1)
    assert bl.max() < 0.5
    mean, se = block_stats(np.array(temps))
    print(f"polymer T = {mean:.1f} ± {se:.1f} K")
    assert abs(mean - 300) < 4 * se


def test_checkpoint_continues_bitwise(tmp_path):
    """Simulation.saveCheckpoint + force.save_state, then loadCheckpoint + load_state in a new
    Simulation: the continued run is bitwise the original one."""
    n, box = 40, 3.0

    def make():
        s, force = gas_system(n, box, seed=3)
        sim = app.Simulation(
            app.Topology(),
            s,
            openmm.VerletIntegrator(DT),
            openmm.Platform.getPlatformByName("Reference"),
        )
        return sim, force

    sim, force = make()
    sim.context.setPositions(np.random.default_rng(1).uniform(0, box, (n, 3)))
    sim.context.setVelocitiesToTemperature(300, 2)
    sim.step(103)
    sim.saveCheckpoint(str(tmp_path / "run.chk"))
    force.save_state(tmp_path / "fluid.state")
    sim.step(100)
    want = sim.context.getState(getPositions=True).getPositions(asNumpy=True)
    want_u = force.fluid.velocity.copy()

    sim2, force2 = make()
    sim2.loadCheckpoint(str(tmp_path / "run.chk"))
    force2.load_state(tmp_path / "fluid.state")
    sim2.step(100)
    got = sim2.context.getState(getPositions=True).getPositions(asNumpy=True)
    assert np.array_equal(np.asarray(got), np.asarray(want))
    assert np.array_equal(force2.fluid.velocity, want_u)


def test_selection_and_per_particle_friction():
    """Only the selected particles feel the fluid; the others keep their velocity exactly."""
    n, box = 10, 3.0
    s, _force = gas_system(
        n, box, seed=1, particles=[0, 2, 4], particle_friction=[750.0, 500.0, 250.0]
    )
    ctx, integ = context(s)
    ctx.setPositions(np.random.default_rng(0).uniform(0, box, (n, 3)))
    v0 = np.full((n, 3), 0.1)
    ctx.setVelocities(v0)
    integ.step(20)
    v = (
        ctx.getState(getVelocities=True)
        .getVelocities(asNumpy=True)
        .value_in_unit(unit.nanometer / unit.picosecond)
    )
    v = np.asarray(v)
    others = [1, 3, 5, 6, 7, 8, 9]
    assert np.allclose(v[others], 0.1, rtol=0, atol=1e-12)
    assert np.abs(v[[0, 2, 4]] - 0.1).min() > 1e-6


@pytest.mark.parametrize(
    "kw, message",
    [
        ({"viscosity": -1.0}, "viscosity = -1"),
        ({"density": 0.0}, "density = 0"),
        ({"friction": 1e6}, "friction*tau/(density*agrid^3)"),
        (
            {"temperature": -5.0},
            "temperature = -5.0: must be a finite number >= 0 (kelvin)",
        ),
        ({"seed": -1}, "seed = -1"),
        (
            {"agrid": 1.0 * unit.kelvin},
            "agrid = 1.0 K: must be in units compatible with nanometer",
        ),
        ({"tau": "soon"}, "tau = 'soon': must be a number"),
        ({"particles": [0, 0]}, "particles = 0: each particle index at most once"),
        (
            {"particles": [0], "particle_friction": [1.0, 2.0]},
            "must match particles (length 1)",
        ),
        (
            {"particle_friction": [-1.0]},
            "friction[0] = -1: must be a finite number > 0",
        ),
        ({"ghost_modes": "purple"}, "ghost_modes"),
    ],
)
def test_bad_parameters(kw, message):
    """Each bad argument is named with its value and range, as a fluctlb.ParameterError that
    is also an openmm.OpenMMException."""
    with pytest.raises(fluctlb.ParameterError, match=re.escape(message)) as e:
        LBForce(**{**LB, **kw})
    assert isinstance(e.value, openmm.OpenMMException)


def test_unit_quantities_accepted():
    f = LBForce(
        agrid=5 * unit.angstrom,
        tau=10 * unit.femtosecond,
        density=600 * unit.amu / unit.nanometer**3,
        viscosity=600 * unit.amu / (unit.nanometer * unit.picosecond),
        temperature=300 * unit.kelvin,
        friction=750 * unit.amu / unit.picosecond,
    )
    assert f.fluid is None  # built with the Context


def context_error(system, integ=None):
    integ = integ or openmm.VerletIntegrator(DT)
    with pytest.raises(openmm.OpenMMException) as e:
        openmm.Context(system, integ, openmm.Platform.getPlatformByName("Reference"))
    return str(e.value)


def test_context_refusals():
    s, _ = gas_system(5, 3.2)
    assert "whole number of agrid = 0.5" in context_error(s)
    s, _ = gas_system(5, 3.0)
    assert "tau/dt" in context_error(s, openmm.VerletIntegrator(0.003))
    s, _ = gas_system(5, 3.0)
    assert "needs openmm.VerletIntegrator" in context_error(
        s, openmm.LangevinMiddleIntegrator(300, 1, DT)
    )
    s, _ = gas_system(5, 3.0)
    s.addForce(openmm.MonteCarloBarostat(1.0, 300))
    assert "cannot be combined with a barostat" in context_error(s)
    s, _ = gas_system(5, 3.0)
    s.setDefaultPeriodicBoxVectors(
        openmm.Vec3(3, 0, 0), openmm.Vec3(0.5, 3, 0), openmm.Vec3(0, 0, 3)
    )
    assert "rectangular periodic box" in context_error(s)
    s, _ = gas_system(5, 3.0)
    ctx, _ = context(s)
    assert "one LBForce drives one Context at a time" in context_error(s)
    del ctx
    ctx2, integ = context(s)  # the first Context is gone: a new one may attach
    ctx2.setPositions(np.ones((5, 3)))
    integ.step(2)
