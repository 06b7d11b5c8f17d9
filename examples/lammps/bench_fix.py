"""Cost of fix lb/fluct per MD step: LAMMPS alone (fix langevin as thermostat), LAMMPS + fix
lb/fluct, the engine alone (fluctlb.System, the native MD with the same fluid, pair forces and
coupling), and the fluid alone.

Each figure is the best of three timed segments. A WCA fluid of N atoms (10³, 10⁴) in a 32³ box, agrid 1, dt = tau = 0.01, 2 threads where the
engine uses them. Prints steps/s of each and the ratios. Run: `make bench-lammps`.
"""

import argparse
import time

import fluctlb
import fluctlb.lammps as fl
import numpy as np

LB = "agrid 1.0 tau 0.01 density 1.0 viscosity 2.0 kT 1.0 friction 5.0 seed 1 threads {t}"


def lammps_system(n, lbfix):
    lmp = fl.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    lmp.commands_string(
        f"""
        units lj
        atom_style atomic
        region b block 0 32 0 32 0 32
        create_box 1 b
        create_atoms 1 random {n} 7 NULL overlap 1.0 maxtry 100
        mass 1 1.0
        velocity all create 1.0 3 dist gaussian
        pair_style lj/cut 1.122462048309373
        pair_coeff * * 1.0 1.0
        pair_modify shift yes
        neighbor 0.3 bin
        timestep 0.01
        fix nve all nve
        """
    )
    if lbfix:
        lmp.command(f"fix lb all lb/fluct {lbfix}")
    else:
        lmp.command("fix lang all langevin 1.0 1.0 0.2 5")
    return lmp


def best_of(run, steps, segments=3):
    """Steps/s of the fastest of `segments` timed segments (the machine is shared)."""
    rates = []
    for _ in range(segments):
        t = time.perf_counter()
        run(steps)
        rates.append(steps / (time.perf_counter() - t))
    return max(rates)


def time_lammps(lmp, steps):
    lmp.command("run 50")
    return best_of(lambda n: lmp.command(f"run {n} pre no post no"), steps)


def time_native(x, threads, steps):
    fluid = fluctlb.Fluid(
        (32, 32, 32), tau=0.01, viscosity=2.0, kT=1.0, seed=1, threads=threads
    )
    s = fluctlb.System(fluid, dt=0.01, friction=5.0, seed=1)
    s.add_particles(x)
    s.set_pair(epsilon=1.0, sigma=1.0)
    s.run(50)
    return best_of(s.run, steps)


def time_fluid(threads, steps):
    fluid = fluctlb.Fluid(
        (32, 32, 32), tau=0.01, viscosity=2.0, kT=1.0, seed=1, threads=threads
    )
    fluid.step(20)
    return best_of(fluid.step, steps)


def main():
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--threads", type=int, default=2)
    a = ap.parse_args()
    fluid = time_fluid(a.threads, a.steps)
    print(f"fluid alone (32^3, one LB step per MD step): {fluid:.0f} steps/s")
    print(
        f"{'atoms':>6} {'LAMMPS+langevin':>16} {'LAMMPS+lb/fluct':>16} {'engine alone':>13}"
        "  (steps/s)  LAMMPS/fix  engine/fix  fix ms/step"
    )
    for n in (1000, 10000):
        lmp = lammps_system(n, None)
        alone = time_lammps(lmp, a.steps)
        lmp.close()
        lmp = lammps_system(n, LB.format(t=a.threads))
        x = np.array(lmp.numpy.extract_atom("x"))[: lmp.extract_global("nlocal")].copy()
        with_fix = time_lammps(lmp, a.steps)
        lmp.close()
        native = time_native(x, a.threads, a.steps)
        print(
            f"{n:>6} {alone:>16.0f} {with_fix:>16.0f} {native:>13.0f}"
            f"  {'':9} {alone / with_fix:>10.2f}x {native / with_fix:>10.2f}x"
            f"  {1e3 * (1 / with_fix - 1 / alone):>11.3f}"
        )


if __name__ == "__main__":
    main()
