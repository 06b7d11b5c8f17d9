"""Charged raspberry colloids with their counterions in fix lb/fluct (seed section 7, Figs. 3-4):
the system figure_3.py and figure_4.py share.

Model (the seed's raspberry, Lobaskin & Duenweg NJP 6, 54 (2004)): a centre bead of charge +Z and
N_S neutral surface beads on a sphere of radius R (Fibonacci spiral) move as one rigid body
(fix rigid/small, one molecule per colloid); Z monovalent counterions (charge -1) move freely
(fix nve). Only the surface beads and the ions are coupled to the fluid (the seed couples the
surface only). WCA between everything (sigma = 1), ion-centre WCA at sigma = R + 0.5, colloid
centres at 2R + 1. Electrostatics by pppm with `dielectric 1/l_B` (kT = 1, e = 1, coulomb
constant 1 in lj units: l_B = 1/(eps_r kT), seed eq. 57).

A run writes two time series every `every` steps (LAMMPS fix ave/time, one value per sample):
the colloids' centre-of-mass velocities (per molecule, compute vcm/chunk) and the charge current
J = sum_i q_i v_i of the whole box; plus the fluid + particle momentum f_lb[5..7] (pppm does not
conserve momentum exactly).
"""

import os
import tempfile

import numpy as np
from common import autocorrelation, block_mean, cross_correlation

# The seed's units (Duenweg et al. JPCM 20, 404214 (2008)): sigma = ion size = agrid, kT = 1.
L_B = 1.3  # Bjerrum length in sigma
KT = 1.0
RHO = 1.0
ETA = 1.0  # lattice nu = eta tau/(rho a^2) = 0.05
DT = 0.01
TAU = 0.05  # one LB step every 5 MD steps; Boltzmann number sqrt(kT tau^2/(rho c_s^2)) = 0.087
RADIUS = 2.0  # surface-bead sphere
N_SURF = 50  # 1.0 bead per a^2
GAMMA_SURF = 2.0  # Gamma tau/(rho a^3) = 0.1 per bead (max node load ~0.12, below 0.15)
GAMMA_ION = 4.0  # Gamma tau/(rho a^3) = 0.2
MASS = 1.0
COUL_CUT = (
    10.0  # real-space part long, so the pppm mesh is small (kspace ~1/4 of a step)
)
PPPM_ACC = 1e-4
WCA = 2 ** (1 / 6)


def fibonacci_sphere(n, radius):
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5**0.5) * k
    s = np.sqrt(1.0 - z * z)
    return radius * np.column_stack([s * np.cos(phi), s * np.sin(phi), z])


def place(n_col, box, z, rng):
    """Colloid centres (>= 2R + 3 apart, periodic) and ions (>= R + 1 from every centre,
    >= 0.9 from each other)."""

    def pdist(a, b):
        d = a - b
        d -= box * np.round(d / box)
        return np.sqrt((d * d).sum(-1))

    centres = []
    while len(centres) < n_col:
        c = rng.uniform(0, box, 3)
        if all(pdist(c, o) > 2 * RADIUS + 3 for o in centres):
            centres.append(c)
    centres = np.array(centres)
    ions = []
    while len(ions) < n_col * z:
        p = rng.uniform(0, box, 3)
        if pdist(centres, p).min() > RADIUS + 1.2 and all(
            pdist(p, q) > 0.9 for q in ions
        ):
            ions.append(p)
    return centres, np.array(ions).reshape(-1, 3)


def write_data(path, box, z, centres, ions, rng):
    """LAMMPS data file, atom_style full: types 1 centre, 2 surface, 3 ion; molecule k per
    colloid, 0 for ions."""
    lines = []
    aid = 0
    for m, c in enumerate(centres, start=1):
        aid += 1
        lines.append(f"{aid} {m} 1 {z:.1f} {c[0]:.6f} {c[1]:.6f} {c[2]:.6f}")
        # a random orientation per colloid, so the beads do not sit alike on the grid
        q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
        for p in fibonacci_sphere(N_SURF, RADIUS) @ q.T + c:
            aid += 1
            lines.append(f"{aid} {m} 2 0.0 {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}")
    for p in ions:
        aid += 1
        lines.append(f"{aid} 0 3 -1.0 {p[0]:.6f} {p[1]:.6f} {p[2]:.6f}")
    head = (
        f"charged raspberries\n\n{aid} atoms\n3 atom types\n\n"
        f"0 {box} xlo xhi\n0 {box} ylo yhi\n0 {box} zlo zhi\n\n"
        "Masses\n\n"
        + "".join(f"{t} {MASS}\n" for t in (1, 2, 3))
        + "\nAtoms # full\n\n"
    )
    with open(path, "w") as f:
        f.write(head + "\n".join(lines) + "\n")


def run(
    box,
    n_col,
    z,
    field,
    steps,
    equil,
    every=5,
    seed=1,
    threads=1,
    log=None,
):
    """One run: relax `equil` steps, then sample `steps` steps every `every`.

    Returns dict(vcm (T, n_col, 3), current (T, 3), momentum (T, 3), t (T,), seconds, info).
    """
    import time

    import fluctlb.lammps as fl

    t0 = time.time()
    rng = np.random.default_rng(seed)
    centres, ions = place(n_col, box, z, rng)
    tmp = tempfile.TemporaryDirectory()
    data = os.path.join(tmp.name, "in.data")
    write_data(data, box, z, centres, ions, rng)
    f_v = os.path.join(tmp.name, "vcm.txt")
    f_j = os.path.join(tmp.name, "j.txt")
    args = ["-log", log or "none", "-screen", "none", "-nocite"]
    lmp = fl.lammps(cmdargs=args)
    sig_ci, sig_cc = RADIUS + 0.5, 2 * RADIUS + 1
    lmp.commands_string(
        f"""
        units lj
        atom_style full
        boundary p p p
        read_data {data}
        group centre type 1
        group colloid type 1 2
        group surface type 2
        group ions type 3
        group coupled type 2 3
        pair_style lj/cut/coul/long {WCA} {COUL_CUT}
        pair_coeff * * 1.0 1.0
        pair_coeff 1 3 1.0 {sig_ci} {sig_ci * WCA}
        pair_coeff 1 1 1.0 {sig_cc} {sig_cc * WCA}
        pair_modify shift yes
        neigh_modify exclude molecule/intra colloid one 5000 page 100000
        kspace_style pppm {PPPM_ACC}
        dielectric {1.0 / (L_B * KT)}
        timestep {DT}
        velocity ions create {KT} {seed} dist gaussian mom yes
        fix body colloid rigid/small molecule
        fix move ions nve
        fix lb coupled lb/fluct agrid 1.0 tau {TAU} density {RHO} viscosity {ETA} kT {KT} friction {GAMMA_ION} friction_type 2 {GAMMA_SURF} seed {seed} threads {threads}
        fix field all efield {field} 0.0 0.0
        thermo_style custom step temp f_lb[1] f_lb[5] f_lb[6] f_lb[7]
        thermo 0
        run {equil}
        compute cm colloid chunk/atom molecule
        compute vcm colloid vcm/chunk cm
        variable jx atom q*vx
        variable jy atom q*vy
        variable jz atom q*vz
        compute J all reduce sum v_jx v_jy v_jz
        fix sv colloid ave/time {every} 1 {every} c_vcm[1] c_vcm[2] c_vcm[3] mode vector file {f_v}
        fix sj all ave/time {every} 1 {every} c_J[1] c_J[2] c_J[3] f_lb[5] f_lb[6] f_lb[7] file {f_j}
        run {steps}
        """
    )
    kt_fluid = lmp.extract_fix("lb", 0, 1, 0)
    lmp.close()
    j = np.loadtxt(f_j)
    vcm = read_vector_file(f_v, n_col)
    tmp.cleanup()
    n = min(len(j), len(vcm))
    return {
        "t": j[:n, 0] * DT,
        "current": j[:n, 1:4],
        "momentum": j[:n, 4:7],
        "vcm": vcm[:n],
        "kt_fluid": kt_fluid,
        "seconds": time.time() - t0,
    }


def read_vector_file(path, rows):
    """fix ave/time mode vector file: a 'step rows' line then `rows` lines 'i v1 v2 v3'."""
    out = []
    with open(path) as f:
        for line in f:
            if line.startswith("#"):
                continue
            parts = line.split()
            if len(parts) == 2:
                block = [next(f).split()[1:4] for _ in range(int(parts[1]))]
                out.append(np.array(block, dtype=float))
    return np.array(out)


def mu_red(mobility):
    """Reduced mobility mu_red = 6 pi eta l_B mu (seed eq. 56), mu = v/(eE), e = 1."""
    return 6 * np.pi * ETA * L_B * mobility


def volume_fraction(n_col, box):
    """Colloid volume fraction with the ion-excluded radius R + 0.5 (the centre's WCA)."""
    return n_col * 4 / 3 * np.pi * (RADIUS + 0.5) ** 3 / box**3


def drift(r, blocks=10):
    """Colloid drift velocity along the field (x): the mean over colloids per sample, then
    block means (`blocks` blocks) and their standard error."""
    return block_mean(r["vcm"][:, :, 0].mean(axis=1), blocks)


def green_kubo(r, cutoff, blocks=10, every_dt=None):
    """Seed eq. 58 for colloid 0 (one colloid in the box): kT mu = (1/3) sum_i z_i int_0^t_c
    <v_i(0) . v_0(t)> dt = (1/3) int <J(0) . v_0(t)> dt, J = sum_i q_i v_i the charge current
    (the colloid included). The two orders <J(0) v_0(t)> and <v_0(0) J(t)> are equal in
    equilibrium (time reversal, both odd) and averaged. The series is cut into `blocks` blocks;
    each block gives its own running integral; returns (t, mean running integral / kT,
    its standard error, and the same for the self term Z int <v_0 v_0>/3 alone)."""
    dt = r["t"][1] - r["t"][0]
    lags = round(cutoff / dt) + 1
    v0 = r["vcm"][:, 0, :]
    j = r["current"]
    n = len(v0) // blocks
    runs, selfs = [], []
    for b in range(blocks):
        s = slice(b * n, (b + 1) * n)
        c = 0.5 * (
            cross_correlation(j[s], v0[s], lags) + cross_correlation(v0[s], j[s], lags)
        )
        runs.append(cumulative_trapezoid(c, dt) / 3 / KT)
        selfs.append(cumulative_trapezoid(autocorrelation(v0[s], lags), dt) / 3)
    runs, selfs = np.array(runs), np.array(selfs)
    t = np.arange(lags) * dt
    se = np.sqrt(blocks)
    return (
        t,
        runs.mean(0),
        runs.std(0, ddof=1) / se,
        selfs.mean(0),
        selfs.std(0, ddof=1) / se,
    )


def cumulative_trapezoid(y, dx):
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * dx)])


def momentum_drift(r):
    """Least-squares slope of the fluid + particle momentum f_lb[5..7] against time (per time
    unit), and its range over the run."""
    t, p = r["t"], r["momentum"]
    slope = np.polyfit(t - t[0], p, 1)[0]
    return slope, p.max(axis=0) - p.min(axis=0)


# Hydrodynamic radius for the eq. 53 contrast line of figure 3 only: the bead-sphere radius (the
# zero-field run at Z = 20 in 16^3 gives D_0 = 0.024 at t = 20, i.e. R_h ~ 1.6-2 after the
# 2.837/L correction: the sparse raspberry is a little smaller than its bead sphere).
R_H = RADIUS
