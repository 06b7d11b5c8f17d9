"""The raspberry colloid of Figs. 1 and 2 (Lobaskin & Dünweg, NJP 6, 54 (2004); seed section 7):
N beads on a sphere of radius R_SHELL (a Fibonacci spiral, as examples/lammps/raspberry_temperature.py),
one rigid body (`fix rigid single`), every bead coupled to the fluid by `fix lb/fluct`; the fluid
inside the shell is there and couples through the beads.

Units: LJ with a = agrid = 1, rho = 1, tau = dt = 0.01, kT = 1; lattice viscosity
nu tau/a^2 = 0.1 (eta = 10). Beads: 1 per a^2 (113 beads at R_SHELL = 3), per-bead
Gamma tau/(rho a^3) = 0.12 (max per-node load 0.135, below the 0.15 of README "Dense
raspberries"), Gamma dt/m = 0.25 (bead mass 0.48, body mass M_b = 54.2).

The shell is permeable: the beads' bare friction N Gamma = 1356 is only 2.4 times the Stokes
friction 6 pi eta R_SHELL of a solid sphere, so the body's drag is roughly the two in series
and its hydrodynamic radius (measured by the balanced drag) is about 2.3 a, not 3 a. At
nu = 1/6 and Gamma tau/(rho a^3) = 0.1 (load 0.11) it was 1.7 a; more friction per node than
0.15 makes the body run cold (README, "Dense raspberries"), a smaller viscosity makes every
hydrodynamic time longer.

The body's centre-of-mass velocity, angular velocity and unwrapped centre come from LAMMPS group
functions (vcm, omega, xcm) written every step by `fix ave/time`.
"""

import os
import sys
import tempfile

import numpy as np

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "lammps"))
from raspberry_temperature import fibonacci_sphere, node_load

R_SHELL = 3.0
BEADS_PER_A2 = 1.0
LOAD = 0.12  # per-bead Gamma tau/(rho a^3)
GAMMA_DT_OVER_M = 0.25
TAU = DT = 0.01
RHO = 1.0
NU = 0.1 / TAU  # kinematic viscosity, a^2 per time unit
ETA = RHO * NU
KT = 1.0
CENTRE_OFFSET = np.array([0.13, 0.29, 0.41])  # off the grid's symmetry points
COLUMNS = (
    "vx",
    "vy",
    "vz",
    "wx",
    "wy",
    "wz",
    "x",
    "y",
    "z",
    "kt_fluid",
    "px",
    "py",
    "pz",
)


def beads():
    """Number of beads, bead friction Gamma and bead mass."""
    n = round(BEADS_PER_A2 * 4 * np.pi * R_SHELL**2)
    gamma = LOAD * RHO / TAU
    return n, gamma, gamma * DT / GAMMA_DT_OVER_M


def body_mass():
    n, _, m = beads()
    return n * m


def inertia():
    """Moment of inertia of the shell about its centre, (1/3) trace of the tensor (the spiral is
    isotropic to < 1 %): 2/3 M_b R^2."""
    return 2.0 / 3.0 * body_mass() * R_SHELL**2


def positions(box):
    n, _, _ = beads()
    return fibonacci_sphere(n, R_SHELL, np.full(3, box / 2) + CENTRE_OFFSET)


def load_at_start(box):
    """(max, mean) per-node load and gain of the starting placement (see raspberry_temperature)."""
    return node_load(positions(box), LOAD, box=box)


def shear_time(box):
    """L^2 / (4 pi^2 nu): the decay time of the slowest shear mode of the periodic box (the
    finite-box cut-off of the long-time tail), in time units."""
    return box**2 / (4 * np.pi**2 * NU)


def run(
    box, steps, kt=KT, seed=1, kick=None, force=None, torque=None, equil=0, threads=1
):
    """One LAMMPS run of the raspberry in a box^3 fluid: `equil` steps, then `steps` steps with
    every step's body vcm, omega, unwrapped xcm, fluid kT and fluid momentum (COLUMNS) returned
    as an array (row 0 is the state at the start of the sampled run).

    kick: body velocity (3 values) set at t = 0 (with kt = 0: the deterministic kicked decay).
    force: constant force (3 values) on the body, with -force/L^3 per volume on the fluid
    (Hasimoto's balanced drag; total momentum stays zero).
    torque: constant torque T along z on the body, as bead forces T (-y', x', 0)/sum(x'^2 + y'^2)
    (primes: from the body's centre; no net force)."""
    import fluctlb.lammps as fl

    n, gamma, mass = beads()
    x = positions(box)
    extra = ""
    if force is not None:
        fd = -np.asarray(force, dtype=float) / box**3
        extra = f" force_density {fd[0]:.12g} {fd[1]:.12g} {fd[2]:.12g}"
    tmp = tempfile.TemporaryDirectory()
    out = os.path.join(tmp.name, "samples.txt")
    lmp = fl.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    lmp.commands_string(
        f"""
        units lj
        atom_style atomic
        atom_modify map array
        region b block 0 {box} 0 {box} 0 {box}
        create_box 1 b
        mass 1 {mass}
        pair_style zero 1.0
        pair_coeff * *
        neigh_modify exclude type 1 1
        timestep {DT}
        """
    )
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, x.ravel().tolist())
    init = (
        f"velocity colloid create {kt} {seed} dist gaussian mom yes rot no"
        if kt > 0
        else "velocity colloid set 0 0 0"
    )
    lmp.commands_string(
        f"""
        group colloid type 1
        {init}
        fix body colloid rigid single
        fix lb colloid lb/fluct agrid 1.0 tau {TAU} density {RHO} viscosity {ETA} kT {kt} \
            friction {gamma} seed {seed} threads {threads}{extra}
        variable vx equal vcm(colloid,x)
        variable vy equal vcm(colloid,y)
        variable vz equal vcm(colloid,z)
        variable wx equal omega(colloid,x)
        variable wy equal omega(colloid,y)
        variable wz equal omega(colloid,z)
        variable xx equal xcm(colloid,x)
        variable xy equal xcm(colloid,y)
        variable xz equal xcm(colloid,z)
        thermo 0
        """
    )
    if force is not None:
        f = np.asarray(force, dtype=float) / n
        lmp.command(f"fix push colloid addforce {f[0]:.12g} {f[1]:.12g} {f[2]:.12g}")
    if torque is not None:
        c = x.mean(axis=0)
        s = ((x[:, 0] - c[0]) ** 2 + (x[:, 1] - c[1]) ** 2).sum()
        lmp.commands_string(
            f"""
            variable tfx atom -{torque / s:.12g}*(y-xcm(colloid,y))
            variable tfy atom {torque / s:.12g}*(x-xcm(colloid,x))
            fix twist colloid addforce v_tfx v_tfy 0.0
            """
        )
    if equil:
        lmp.command(f"run {equil}")
    if kick is not None:
        # a rigid translation of every bead; fix rigid takes the body velocity from the atoms
        lmp.command(
            f"velocity colloid set {kick[0]} {kick[1]} {kick[2]} sum no units box"
        )
    lmp.commands_string(
        f"""
        fix samp colloid ave/time 1 1 1 v_vx v_vy v_vz v_wx v_wy v_wz v_xx v_xy v_xz \
            f_lb[1] f_lb[2] f_lb[3] f_lb[4] file {out} format " %.12g"
        run {steps}
        """
    )
    lmp.close()
    data = np.loadtxt(out)[:, 1:]
    tmp.cleanup()
    return data
