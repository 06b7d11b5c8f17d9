"""A bead-spring polymer in a fluctuating lattice Boltzmann solvent, run by OpenMM.

30 beads (100 amu) joined by harmonic bonds (0.3 nm) with WCA repulsion (σ = 0.3 nm, ε = kT),
in a water-like LB fluid (ρ = 600 amu/nm³, η = 600 amu/(nm·ps) = 1 mPa·s, 300 K) in a 6 nm box.
The LB fluid is the thermostat (plain VerletIntegrator). Prints the radius of gyration and the
centre-of-mass diffusion coefficient, with progress from a reporter, and compares D with the
Kirkwood estimate kT/(Nζ) + kT/(6πηN²) Σ<1/r_ij> − 2.837 kT/(6πηL).

    .venv/bin/python examples/openmm/polymer_in_lb.py [--steps 50000] [--platform CPU]
"""

import argparse
import math
import sys

import fluctlb
import numpy as np
import openmm
from fluctlb.openmm import KB, LBForce
from openmm import app, unit

N, BOX, SIGMA, MASS, T = 30, 6.0, 0.3, 100.0, 300.0
ETA, RHO, AGRID, TAU, GAMMA, DT = 600.0, 600.0, 0.5, 0.01, 750.0, 0.002


def build():
    kt = KB * T
    s = openmm.System()
    for _ in range(N):
        s.addParticle(MASS)
    s.setDefaultPeriodicBoxVectors(
        openmm.Vec3(BOX, 0, 0), openmm.Vec3(0, BOX, 0), openmm.Vec3(0, 0, BOX)
    )
    bonds = openmm.HarmonicBondForce()
    bonds.setUsesPeriodicBoundaryConditions(True)
    for i in range(N - 1):
        bonds.addBond(i, i + 1, SIGMA, 30 * kt / SIGMA**2)
    s.addForce(bonds)
    wca = openmm.CustomNonbondedForce(f"4*{kt}*((s/r)^12-(s/r)^6)+{kt}; s={SIGMA}")
    wca.setNonbondedMethod(openmm.CustomNonbondedForce.CutoffPeriodic)
    wca.setCutoffDistance(SIGMA * 2 ** (1 / 6))
    for _ in range(N):
        wca.addParticle([])
    wca.createExclusionsFromBonds([(i, i + 1) for i in range(N - 1)], 1)
    s.addForce(wca)
    lb = LBForce(
        agrid=AGRID * unit.nanometer,
        tau=TAU * unit.picosecond,
        density=RHO * unit.amu / unit.nanometer**3,
        viscosity=ETA * unit.amu / (unit.nanometer * unit.picosecond),
        temperature=T * unit.kelvin,
        friction=GAMMA * unit.amu / unit.picosecond,
        seed=11,
    )
    s.addForce(lb)
    return s, lb


def random_walk(rng):
    """A self-avoiding random walk of N beads, bond SIGMA, no two beads closer than SIGMA."""
    x = [np.full(3, BOX / 2)]
    while len(x) < N:
        step = rng.normal(size=3)
        trial = x[-1] + SIGMA * step / np.linalg.norm(step)
        if all(np.linalg.norm(trial - y) >= 0.99 * SIGMA for y in x[:-1]):
            x.append(trial)
    return np.array(x)


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=50000)
    ap.add_argument("--platform", default="CPU")
    a = ap.parse_args()
    system, lb = build()
    sim = app.Simulation(
        app.Topology(),
        system,
        openmm.VerletIntegrator(DT * unit.picosecond),
        openmm.Platform.getPlatformByName(a.platform),
    )
    sim.context.setPositions(random_walk(np.random.default_rng(3)))
    sim.context.setVelocitiesToTemperature(T * unit.kelvin, 1)
    sim.reporters.append(
        app.StateDataReporter(
            sys.stdout,
            max(a.steps // 10, 1),
            step=True,
            temperature=True,
            progress=True,
            remainingTime=True,
            speed=True,
            totalSteps=a.steps + a.steps // 10,
            separator="  ",
        )
    )
    sim.step(a.steps // 10)  # equilibrate
    p0 = np.array(lb.total_momentum(sim.context))
    every = 50
    com, rg, inv_r = [], [], []
    for _ in range(a.steps // every):
        sim.step(every)
        p = sim.context.getState(getPositions=True).getPositions(asNumpy=True)
        p = np.asarray(p.value_in_unit(unit.nanometer))
        com.append(p.mean(axis=0))
        rg.append(np.sqrt(((p - p.mean(axis=0)) ** 2).sum(axis=1).mean()))
        r = np.linalg.norm(p[:, None] - p[None], axis=2)
        inv_r.append((1 / r[~np.eye(N, dtype=bool)]).sum())
    com = np.array(com)
    t = np.arange(len(com)) * every * DT
    lags = np.arange(1, len(com) // 10)
    msd = np.array([((com[k:] - com[:-k]) ** 2).sum(axis=1).mean() for k in lags])
    d = np.polyfit(t[lags], msd, 1)[0] / 6
    kt = KB * T
    # g for these parameters (position-averaged over the lattice cell), not a fixed 8.6.
    g = fluctlb.effective_friction(
        GAMMA, agrid=AGRID, tau=TAU, density=RHO, viscosity=ETA, dt=DT
    )["g"]
    zeta = 1 / (1 / GAMMA + 1 / (g * ETA * AGRID))
    kirkwood = (
        kt / (N * zeta)
        + kt / (6 * math.pi * ETA * N**2) * np.mean(inv_r)
        - 2.837297 * kt / (6 * math.pi * ETA * BOX)
    )
    print(
        f"radius of gyration: {np.mean(rg):.3f} ± {np.std(rg) / np.sqrt(len(rg) / 20):.3f} nm"
    )
    print(
        f"centre-of-mass D: {d:.3e} nm^2/ps (Kirkwood estimate {kirkwood:.3e}, "
        f"Rouse kT/(N zeta) {kt / (N * zeta):.3e})"
    )
    drift = np.abs(np.array(lb.total_momentum(sim.context)) - p0).max()
    print(
        f"fluid + polymer momentum change over the run: {drift:.1e} amu nm/ps (round-off)"
    )


if __name__ == "__main__":
    main()
