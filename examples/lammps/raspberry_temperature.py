"""Temperature of a rigid raspberry colloid coupled to the fluid by fix lb/fluct, against the
coupling density (issue 11, item 3).

N surface beads on a sphere of radius R = 2 a (a Fibonacci spiral, a = agrid = 1), one rigid body
(`fix rigid single`), every bead coupled (`fix lb/fluct`, kT = 1). Measured: the body's
translational kT = M<V^2>/3 (`compute ke/rigid`) and rotational kT = <w.I.w>/3
(`compute erotate/rigid`), block means and standard errors, and the fluid kT (f_lb[1]).

Expected values. Rotation: kT. Translation: the fluid + body momentum is conserved (zero here),
so the body shares its momentum with the fluid's mass M_f = rho L^3 and
M<V^2>/3 = kT (1 - M/(M + M_f)) (equipartition under a fixed total momentum); the table gives
kT_trans divided by that factor, so both columns should read 1.

Control parameter: the per-node load sum_i w_i(node) Gamma_i tau/(rho a^3) (w_i the trilinear
weights of bead i, nodes at (j + 1/2) a, as the engine's stencil): its maximum and its mean over
the nodes touched at the start, and the gain lambda (largest eigenvalue of the node-node
coupling matrix, see node_load) averaged over 64 random placements of the body.

Every run has the same bead Gamma dt/m (0.25 unless --gamma-dt-over-m; m = Gamma dt / that), so
the particle side of the discretisation is the same everywhere and only the load changes.
Results and discussion: README.md ("Dense raspberries") and docs/physics.md.

    .venv/bin/python examples/lammps/raspberry_temperature.py          # the scan, ~14 min on 2 cores
    .venv/bin/python examples/lammps/raspberry_temperature.py --quick  # smoke run, ~10 s
"""

import argparse
import json
import os
import sys
import tempfile
import time

import numpy as np

BOX = 16  # fluid 16^3 nodes, agrid 1
RADIUS = 2.0
DT = 0.01
TAU = 0.01
RHO = 1.0
ETA = 10.0  # lattice viscosity eta tau/(rho a^2) = 0.1
GAMMA_DT_OVER_M = 0.25

# (surface beads per a^2, Gamma tau/(rho a^3)): density scan at 0.145, friction scan at 4.8,
# and cross points with about the same load from a different mix.
FULL = [
    (0.5, 0.145),
    (1.0, 0.145),
    (2.0, 0.145),
    (4.8, 0.145),
    (4.8, 0.05),
    (4.8, 0.25),
    (4.8, 0.4),
    (2.0, 0.4),
    (1.0, 0.4),
    (0.5, 0.4),
    (1.0, 0.05),
]
QUICK = [(0.5, 0.145), (4.8, 0.145)]


def fibonacci_sphere(n, radius, centre):
    """n nearly evenly spaced points on a sphere (golden-angle spiral)."""
    k = np.arange(n) + 0.5
    z = 1.0 - 2.0 * k / n
    phi = np.pi * (1.0 + 5**0.5) * k
    s = np.sqrt(1.0 - z * z)
    return centre + radius * np.column_stack([s * np.cos(phi), s * np.sin(phi), z])


def node_load(x, load_per_bead, box=BOX):
    """Per-node load sum_i w_i Gamma_i tau/(rho a^3) on a periodic box^3 grid with nodes at
    (j + 1/2) a (the engine's stencil): (max, mean over the nodes with weight, lambda), with
    lambda the largest eigenvalue of G = (tau/rho a^3) W Gamma W^T (W_ni the weight of bead i at
    node n): the gain of the explicit node-bead relaxation per step. G's row sums are the node
    loads (sum_n W_ni = 1), so lambda <= max load (a lone bead on a node: both = Gamma tau/rho a^3)."""
    s = x - 0.5
    i0 = np.floor(s).astype(int)
    d = s - i0
    nodes, weights = [], []
    for cx in (0, 1):
        for cy in (0, 1):
            for cz in (0, 1):
                weights.append(
                    (d[:, 0] if cx else 1 - d[:, 0])
                    * (d[:, 1] if cy else 1 - d[:, 1])
                    * (d[:, 2] if cz else 1 - d[:, 2])
                )
                idx = (i0 + [cx, cy, cz]) % box
                nodes.append((idx[:, 0] * box + idx[:, 1]) * box + idx[:, 2])
    nodes, weights = np.concatenate(nodes), np.concatenate(weights)
    touched, row = np.unique(nodes, return_inverse=True)
    w = np.zeros((len(touched), len(x)))
    np.add.at(w, (row, np.tile(np.arange(len(x)), 8)), weights)
    load = w.sum(axis=1) * load_per_bead
    lam = np.linalg.eigvalsh(load_per_bead * w @ w.T).max()
    return load.max(), load.mean(), lam


def random_rotation(rng):
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    return np.array(
        [
            [a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
            [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
            [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d],
        ]
    )


def placement_average(n, load_per_bead, rng, samples=64):
    """node_load averaged over random orientations and offsets of the body."""
    body = fibonacci_sphere(n, RADIUS, np.zeros(3))
    out = []
    for _ in range(samples):
        x = body @ random_rotation(rng).T + BOX / 2 + rng.uniform(0, 1, 3)
        out.append(node_load(x, load_per_bead))
    return np.mean(out, axis=0)


def block_mean(series, blocks=20):
    """Mean and standard error from `blocks` block means (the samples are correlated)."""
    b = np.array_split(np.asarray(series), blocks)
    m = np.array([x.mean() for x in b])
    return m.mean(), m.std(ddof=1) / np.sqrt(blocks)


def run_case(
    density, load, steps, equil, every, seed, threads, gdm=GAMMA_DT_OVER_M, eta=ETA
):
    import fluctlb.lammps as fl

    n = round(density * 4 * np.pi * RADIUS**2)
    gamma = load * RHO / TAU  # agrid 1
    mass = gamma * DT / gdm
    centre = np.full(3, BOX / 2) + [0.13, 0.29, 0.41]  # off the grid's symmetry points
    x = fibonacci_sphere(n, RADIUS, centre)
    load_max, load_mean, lam = node_load(x, load)
    avg_max, avg_mean, avg_lam = placement_average(n, load, np.random.default_rng(seed))

    lbfix = (
        f"fix lb colloid lb/fluct agrid 1.0 tau {TAU} density {RHO} viscosity {eta} kT 1.0 "
        f"friction {gamma} seed {seed} threads {threads}"
    )
    tmp = tempfile.TemporaryDirectory()
    out = os.path.join(tmp.name, "samples.txt")
    lmp = fl.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    lmp.commands_string(
        f"""
        units lj
        atom_style atomic
        atom_modify map array
        region b block 0 {BOX} 0 {BOX} 0 {BOX}
        create_box 1 b
        mass 1 {mass}
        pair_style zero 1.0
        pair_coeff * *
        neigh_modify exclude type 1 1
        timestep {DT}
        """
    )
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, x.ravel().tolist())
    lmp.commands_string(
        f"""
        group colloid type 1
        velocity colloid create 1.0 {seed} dist gaussian mom yes rot no
        fix body colloid rigid single
        {lbfix}
        compute ke colloid ke/rigid body
        compute er colloid erotate/rigid body
        thermo 0
        run {equil}
        fix samp colloid ave/time {every} 1 {every} c_ke c_er f_lb[1] file {out}
        run {steps}
        """
    )
    lmp.close()
    data = np.loadtxt(out)
    tmp.cleanup()
    big_m = n * mass
    mom_factor = 1 - big_m / (big_m + RHO * BOX**3)
    kt_t = block_mean(2 * data[:, 1] / 3 / mom_factor)
    kt_r = block_mean(2 * data[:, 2] / 3)
    kt_f = block_mean(data[:, 3])
    return {
        "density": density,
        "nodes": n,
        "per_bead": load,
        "mass": mass,
        "load_max": load_max,
        "load_mean": load_mean,
        "avg_load_max": avg_max,
        "avg_load_mean": avg_mean,
        "gain": lam,
        "avg_gain": avg_lam,
        "kt_trans": kt_t,
        "kt_rot": kt_r,
        "kt_fluid": kt_f,
        "mom_factor": mom_factor,
    }


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--quick", action="store_true", help="smoke run (~10 s)")
    p.add_argument("--steps", type=int, help="production MD steps per case")
    p.add_argument("--threads", type=int, default=1, help="engine threads")
    p.add_argument("--seed", type=int, default=7)
    p.add_argument("--json", help="write the results here")
    p.add_argument(
        "--cases",
        help="DENSITY:LOAD,... (beads/a^2 : Gamma tau/rho a^3) instead of the scan",
    )
    p.add_argument("--gamma-dt-over-m", type=float, default=GAMMA_DT_OVER_M, dest="gdm")
    p.add_argument(
        "--viscosity", type=float, default=ETA, help="dynamic viscosity (LJ units)"
    )
    args = p.parse_args()
    quick = args.quick or os.environ.get("QUICK") == "1"
    cases = QUICK if quick else FULL
    if args.cases:
        cases = [tuple(float(v) for v in c.split(":")) for c in args.cases.split(",")]
    steps = args.steps or (3000 if quick else 120000)
    equil = 500 if quick else 5000
    rows = []
    print(
        f"box {BOX}^3, R = {RADIUS} a, tau = dt = {DT}, eta tau/(rho a^2) = {args.viscosity * TAU}, "
        f"Gamma dt/m = {args.gdm}, {steps} steps per case"
    )
    hdr = (
        f"{'beads/a^2':>9} {'N':>4} {'Gt/ra3':>7} {'load max':>8} {'mean':>6} "
        f"{'<max>':>6} {'gain':>6} {'kT_trans':>15} {'kT_rot':>15} {'kT_fluid':>15} {'s':>5}"
    )
    print(hdr, flush=True)
    for density, load in cases:
        t0 = time.time()
        try:
            r = run_case(
                density,
                load,
                steps,
                equil,
                10,
                args.seed,
                args.threads,
                gdm=args.gdm,
                eta=args.viscosity,
            )
        except Exception as e:  # noqa: BLE001 (an unstable case is a result too)
            print(f"{density:9.2f} {'':4} {load:7.3f} failed: {e}", flush=True)
            rows.append({"density": density, "per_bead": load, "error": str(e)})
            continue
        r["seconds"] = time.time() - t0
        rows.append(r)
        kt = "  ".join(
            f"{r[k][0]:.4f}±{r[k][1]:.4f}" for k in ("kt_trans", "kt_rot", "kt_fluid")
        )
        print(
            f"{density:9.2f} {r['nodes']:4d} {load:7.3f} {r['load_max']:8.3f} "
            f"{r['load_mean']:6.3f} {r['avg_load_max']:6.3f} {r['avg_gain']:6.3f} {kt} {r['seconds']:5.0f}",
            flush=True,
        )
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
    keys = ("kt_trans", "kt_rot", "kt_fluid")
    ok = all("error" not in r and np.isfinite([r[k] for k in keys]).all() for r in rows)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
