"""fluctlb.openmm.LBForce with the real openmm==8.6.1 wheel (Reference and CPU platforms): same
trajectory as the native MD, momentum conservation with reporters, temperature, a polymer,
checkpoints, and bad input."""

import json
import os
import pickle
import re
import subprocess
import sys
import warnings

import fluctlb
import numpy as np
import pytest
from _hosts import import_or_skip, skip_unless

openmm = import_or_skip("openmm")
from fluctlb.openmm import (
    KB,
    LBCheckpointReporter,
    LBForce,
    LBForceWarning,
    centipoise,
    library_path,
)
from openmm import app, unit

skip_unless(
    os.path.exists(library_path()),
    "the compiled OpenMM force is not built (make openmm-force)",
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


# --- issue 11, items 6-11 ---------------------------------------------------------------


def test_refuses_cmmotion_andersen_and_two_lbforces():
    """What silently breaks momentum conservation or doubles the fluid is refused (item 7)."""
    s, _ = gas_system(5, 3.0)
    s.addForce(openmm.CMMotionRemover())
    msg = context_error(s)
    assert "CMMotionRemover" in msg and "removeCMMotion=False" in msg
    s, _ = gas_system(5, 3.0)
    s.addForce(openmm.AndersenThermostat(300, 1.0))
    assert "cannot be combined with an AndersenThermostat" in context_error(s)
    s, _ = gas_system(5, 3.0)
    s.addForce(LBForce(**LB))
    assert "the System has 2 LBForces" in context_error(s)


def test_step_size_change_refused():
    """setStepSize mid-run would change tau/dt and the temperature (item 9)."""
    s, _ = gas_system(5, 3.0)
    ctx, integ = context(s)
    ctx.setPositions(np.ones((5, 3)))
    integ.step(3)
    integ.setStepSize(0.001)
    with pytest.raises(
        openmm.OpenMMException, match="step size changed from 0.002 to 0.001"
    ):
        integ.step(1)
    integ.setStepSize(DT)  # back to the Context's: goes on
    integ.step(2)


def test_engine_warnings_reach_the_user():
    """Γτ/ρa³ = 3000·0.01/75 = 0.4 > 0.3 and lattice ν = 6·0.01/(600·0.25) = 4e-4 < 0.01
    are the engine's warnings; they come as LBForceWarning (item 11)."""
    with pytest.warns(LBForceWarning) as rec:
        LBForce(**{**LB, "friction": 3000.0, "viscosity": 6.0})
    text = " ".join(str(w.message) for w in rec)
    assert "friction*tau/(density*agrid^3) = 0.400" in text
    assert "lattice kinematic viscosity 0.0004" in text
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        LBForce(**LB)  # the test parameters warn about nothing


def test_default_box_refused():
    """No periodic box set: OpenMM's 2 nm default would silently make a 4^3 fluid (item 11)."""
    s = openmm.System()
    for _ in range(3):
        s.addParticle(MASS)
    s.addForce(LBForce(**LB))
    assert "OpenMM's default box (no periodic box set?)" in context_error(s)
    s = openmm.System()
    for _ in range(3):
        s.addParticle(MASS)
    f = LBForce(**LB, allow_default_box=True)
    s.addForce(f)
    _ctx, _ = context(s)
    assert f.fluid.shape == (4, 4, 4)


def test_light_particle_refused_up_front():
    """A 0.5 amu particle: Γ dt/m = 750·0.002/0.5 = 3 >= 2, refused at Context creation with
    the native MD's criterion instead of "flow speed exceeds the speed of sound" later."""
    s, _ = gas_system(3, 3.0)
    s.setParticleMass(1, 0.5)
    msg = context_error(s)
    assert "mass of particle 1 = 0.5 amu" in msg
    assert "friction*dt/mass = 750*0.002/0.5 = 3.000 must be below 2" in msg
    s, _ = gas_system(3, 3.0, particles=[0, 2])  # the light one is not coupled: fine
    s.setParticleMass(1, 0.5)
    context(s)


def test_si_units_converted():
    """OpenMM's amu is g/mol: 1 mPa·s = 602.214 amu/(nm ps), 1 g/cm³ = 602.214 amu/nm³."""
    na = 0.602214076  # N_A · 1e-24
    f = LBForce(
        **{
            **LB,
            "viscosity": 1e-3 * unit.pascal * unit.second,
            "density": 1.0 * unit.gram / unit.centimeter**3,
        }
    )
    assert f.spec["viscosity"] == pytest.approx(1000 * na, rel=1e-12)
    assert f.spec["density"] == pytest.approx(1000 * na, rel=1e-12)
    f = LBForce(**{**LB, "viscosity": 0.89 * centipoise})
    assert f.spec["viscosity"] == pytest.approx(890 * na, rel=1e-12)
    with pytest.raises(fluctlb.ParameterError, match="compatible with"):
        LBForce(**{**LB, "viscosity": 1.0 * unit.pascal})


def test_no_panic_text_at_exit():
    """An LBForce alive at interpreter exit (here: never added to a System) is destroyed
    after Python shut down; that printed a Rust panic (item 11)."""
    code = (
        "from fluctlb.openmm import LBForce\n"
        "f = LBForce(agrid=0.5, tau=0.01, density=600, viscosity=600, temperature=300,"
        " friction=750)\n"
    )
    r = subprocess.run(
        [sys.executable, "-c", code], check=False, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    assert "panicked" not in r.stderr and r.stderr.strip() == ""


def bonded_pair(r0=0.4):
    s = openmm.System()
    for _ in range(2):
        s.addParticle(MASS)
    s.setDefaultPeriodicBoxVectors(
        openmm.Vec3(3, 0, 0), openmm.Vec3(0, 3, 0), openmm.Vec3(0, 0, 3)
    )
    b = openmm.HarmonicBondForce()
    b.addBond(0, 1, r0, 1000.0)
    s.addForce(b)
    f = LBForce(**LB, seed=2)
    s.addForce(f)
    return s, f


def test_minimize_energy_ignores_the_coupling():
    """minimizeEnergy with an LBForce: the coupling (friction + noise, no potential) is off
    while it runs, so a bond ends at r0 = 0.400 nm (0.787 before: the noise of the first
    evaluation was repeated as a constant force). The MD afterwards is normal (item 6)."""
    s, f = bonded_pair()
    sim = app.Simulation(
        app.Topology(),
        s,
        openmm.VerletIntegrator(DT),
        openmm.Platform.getPlatformByName("Reference"),
    )
    sim.context.setPositions([[1.0, 1.0, 1.0], [1.8, 1.0, 1.0]])
    sim.minimizeEnergy(tolerance=1e-3)
    x = sim.context.getState(getPositions=True).getPositions(asNumpy=True)
    r = np.linalg.norm(np.diff(np.asarray(x.value_in_unit(unit.nanometer)), axis=0))
    assert abs(r - 0.4) < 1e-4
    assert f.host.last_step is None  # the engine was not called
    assert sim.context.getParameter(LBForce.ENABLED) == 1.0
    sim.step(10)
    assert f.host.md_steps == 9


def new_sim(system):
    return app.Simulation(
        app.Topology(),
        system,
        openmm.VerletIntegrator(DT),
        openmm.Platform.getPlatformByName("Reference"),
    )


def test_new_context_gets_a_fresh_fluid():
    """A new Simulation on the same System (the old one deleted) and reinitialize() start
    at step 0 with a fresh fluid: the same trajectory as the first run (same seed). This
    failed with "step = 0: must be 99 ..." (item 8)."""
    n, box = 10, 3.0
    s, f = gas_system(n, box, seed=6)
    x0 = np.random.default_rng(3).uniform(0, box, (n, 3))

    def run(sim):
        sim.context.setPositions(x0)
        sim.context.setVelocities(np.zeros((n, 3)))
        sim.step(100)
        return np.asarray(
            sim.context.getState(getPositions=True).getPositions(asNumpy=True)
        )

    sim = new_sim(s)
    first = run(sim)
    fluid1 = f.fluid
    del sim
    sim = new_sim(s)
    assert f.fluid is not fluid1
    assert np.abs(f.fluid.velocity).max() == 0.0  # fresh
    assert np.array_equal(run(sim), first)
    sim.context.reinitialize()
    assert sim.context.getStepCount() == 0
    assert np.array_equal(run(sim), first)


def test_step_jump_says_what_to_do_and_continue_at():
    """sim.currentStep = 0 in the same Context: refused with what to do; continue_at(0)
    renumbers and the fluid goes on (item 8)."""
    s, f = gas_system(5, 3.0)
    sim = new_sim(s)
    sim.context.setPositions(np.ones((5, 3)))
    sim.step(20)
    sim.currentStep = 0
    with pytest.raises(openmm.OpenMMException) as e:
        sim.step(1)
    msg = str(e.value)
    assert "the fluid is at step 19" in msg
    assert "force.load_state(path)" in msg and "force.continue_at(0)" in msg
    f.continue_at(0)
    sim.step(5)
    assert f.host.md_steps == 24 and f.host.last_step == 4
    f.reset()
    sim.currentStep = 100
    sim.step(2)
    assert f.host.md_steps == 1


def test_checkpoint_reporter_restart(tmp_path):
    """LBCheckpointReporter writes the fluid beside the OpenMM checkpoint; loading both (to
    an earlier step in the same Simulation, or in a new one) continues bitwise (item 8)."""
    n, box = 20, 3.0
    s, f = gas_system(n, box, seed=8)
    sim = new_sim(s)
    sim.context.setPositions(np.random.default_rng(5).uniform(0, box, (n, 3)))
    sim.context.setVelocitiesToTemperature(300, 1)
    chk = tmp_path / "run.chk"
    sim.reporters.append(LBCheckpointReporter(str(chk), 50, f))
    sim.reporters.append(
        app.StateDataReporter(
            str(tmp_path / "log.csv"), 25, step=True, potentialEnergy=True
        )
    )
    sim.step(100)
    sim.reporters.clear()
    assert os.path.exists(str(chk) + ".fluid")
    sim.step(60)
    want = np.asarray(
        sim.context.getState(getPositions=True).getPositions(asNumpy=True)
    )
    want_u = f.fluid.velocity.copy()
    # back to step 100 in the same Simulation
    f.load_checkpoint(sim, chk)
    assert sim.currentStep == 100
    sim.step(60)
    got = np.asarray(sim.context.getState(getPositions=True).getPositions(asNumpy=True))
    assert np.array_equal(got, want) and np.array_equal(f.fluid.velocity, want_u)
    # a new Simulation from the files alone
    s2, f2 = gas_system(n, box, seed=8)
    sim2 = new_sim(s2)
    f2.load_checkpoint(sim2, chk)
    sim2.step(60)
    got = np.asarray(
        sim2.context.getState(getPositions=True).getPositions(asNumpy=True)
    )
    assert np.array_equal(got, want)


def test_serialisation_carries_parameters(tmp_path):
    """XmlSerializer writes the parameters: deserialized, in this process or another (where
    another LBForce exists already), a System has its own LBForce with the same parameters
    and a fresh fluid; getForce(i) casts back; pickle works (item 10)."""
    s, f = gas_system(5, 3.0, seed=11, particles=[0, 1, 3])
    xml = openmm.XmlSerializer.serialize(s)
    assert "key=" not in xml and "agrid" in xml
    assert LBForce.cast(s.getForce(0)).fluid is f.fluid
    assert LBForce.cast(s.getForce(0)).spec == f.spec
    with pytest.raises(TypeError, match="is not a fluctlb.openmm.LBForce"):
        LBForce.cast(openmm.HarmonicBondForce())
    s2 = openmm.XmlSerializer.deserialize(xml)
    f2 = LBForce.cast(s2.getForce(0))
    assert f2.spec == f.spec and f2.host is not f.host
    ctx1, i1 = context(s)
    ctx2, i2 = context(s2)  # both at once: separate fluids
    for c, i in ((ctx1, i1), (ctx2, i2)):
        c.setPositions(np.ones((5, 3)))
        i.step(3)
    assert f.fluid is not f2.fluid
    p = pickle.loads(pickle.dumps(f))
    assert isinstance(p, LBForce) and p.spec == f.spec and p.fluid is None
    path = tmp_path / "system.xml"
    path.write_text(xml)
    code = f"""
import json, openmm
from fluctlb.openmm import LBForce
other = LBForce(agrid=1.0, tau=0.01, density=600, viscosity=600, temperature=350,
                friction=750)
s = openmm.XmlSerializer.deserialize(open({str(path)!r}).read())
f = LBForce.cast(s.getForce(0))
ctx = openmm.Context(s, openmm.VerletIntegrator(0.002),
                     openmm.Platform.getPlatformByName("Reference"))
ctx.setPositions([[1, 1, 1]] * 5)
ctx.getIntegrator().step(3)
print(json.dumps(f.spec), f.fluid.shape, f.host.md_steps)
"""
    r = subprocess.run(
        [sys.executable, "-c", code], check=False, capture_output=True, text=True
    )
    assert r.returncode == 0, r.stderr
    spec, rest = r.stdout.strip().split("} ")
    assert json.loads(spec + "}") == f.spec
    assert rest == "(6, 6, 6) 2"
