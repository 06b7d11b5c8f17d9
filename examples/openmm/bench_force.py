"""Cost of fluctlb.openmm.LBForce per MD step on the CPU platform: OpenMM alone (the same WCA
particles, plain Verlet), OpenMM + LBForce, and the LB fluid alone (its steps per MD step).

N = 10³ and 10⁴ particles of 100 amu in a 16 nm box with agrid 0.5 nm (a 32³ fluid),
dt = 2 fs, tau = 10 fs (one LB step per 5 MD steps). Each figure is the best of three timed
segments. Run: `make bench-openmm`.
"""

import argparse
import time

import fluctlb
import numpy as np
import openmm
from fluctlb.openmm import KB, LBForce

BOX, SIGMA, DT = 16.0, 0.3, 0.002
LB = {
    "agrid": 0.5,
    "tau": 0.01,
    "density": 600.0,
    "viscosity": 600.0,
    "temperature": 300.0,
}


def system(n, lb):
    kt = KB * 300
    s = openmm.System()
    for _ in range(n):
        s.addParticle(100.0)
    s.setDefaultPeriodicBoxVectors(
        openmm.Vec3(BOX, 0, 0), openmm.Vec3(0, BOX, 0), openmm.Vec3(0, 0, BOX)
    )
    wca = openmm.CustomNonbondedForce(f"4*{kt}*((s/r)^12-(s/r)^6)+{kt}; s={SIGMA}")
    wca.setNonbondedMethod(openmm.CustomNonbondedForce.CutoffPeriodic)
    wca.setCutoffDistance(SIGMA * 2 ** (1 / 6))
    for _ in range(n):
        wca.addParticle([])
    s.addForce(wca)
    if lb:
        s.addForce(LBForce(**LB, friction=750.0, seed=1))
    return s


def best_of(run, steps, segments=3):
    """Steps/s of the fastest of `segments` timed segments (the machine is shared)."""
    rates = []
    for _ in range(segments):
        t = time.perf_counter()
        run(steps)
        rates.append(steps / (time.perf_counter() - t))
    return max(rates)


def lattice(n):
    m = int(np.ceil(n ** (1 / 3)))
    g = (np.arange(m) + 0.5) * BOX / m
    x = np.array(np.meshgrid(g, g, g)).reshape(3, -1).T[:n]
    return x


def steps_per_s(n, lb, steps):
    ctx = openmm.Context(
        system(n, lb),
        openmm.VerletIntegrator(DT),
        openmm.Platform.getPlatformByName("CPU"),
    )
    ctx.setPositions(lattice(n))
    ctx.setVelocitiesToTemperature(300, 1)
    integ = ctx.getIntegrator()
    integ.step(20)
    return best_of(integ.step, steps)


def fluid_steps_per_md_step(steps):
    kw = {k: v for k, v in LB.items() if k != "temperature"}
    f = fluctlb.Fluid((32, 32, 32), **kw, kT=KB * LB["temperature"])
    f.step(5)
    return 5 * best_of(f.step, steps)  # 5 MD steps per LB step


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=500)
    a = ap.parse_args()
    fluid = fluid_steps_per_md_step(a.steps // 5)
    print(f"LB fluid alone (32^3, every 5th MD step): {fluid:.0f} MD steps/s")
    print(
        f"{'particles':>9} {'OpenMM alone':>13} {'OpenMM+LBForce':>15}  (steps/s)  "
        "slowdown   LBForce ms/step   fluid ms/step"
    )
    for n in (1000, 10000):
        alone = steps_per_s(n, False, a.steps)
        with_lb = steps_per_s(n, True, a.steps)
        extra = 1e3 * (1 / with_lb - 1 / alone)
        print(
            f"{n:>9} {alone:>13.0f} {with_lb:>15.0f}  {'':9}  {alone / with_lb:>7.2f}x"
            f"   {extra:>15.3f}   {1e3 / fluid:>13.3f}"
        )


if __name__ == "__main__":
    main()
