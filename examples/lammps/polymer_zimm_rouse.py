"""Zimm vs Rouse: the centre-of-mass diffusion of a 20-bead chain in LB solvent (fix lb/fluct)
against the same chain with Langevin friction (fix langevin, no hydrodynamic interactions).

Both use the same bead friction: the effective friction of a point particle in the LB fluid,
1/ζ = 1/Γ + 1/(g η a) with g measured for these parameters by fluctlb.effective_friction
(position-averaged over the lattice cell; README, "Effective friction"). Rouse predicts
D = kT/(N ζ); hydrodynamics add the Kirkwood term (Dünweg & Ladd 2009, eq. 150; D09 eq. 51 for
the periodic box):
    D_K = kT/(N ζ) + kT/(6π η N²) Σ_{i≠j} <1/r_ij> − 2.837 kT/(6π η L).
Run from a shell with the venv active: python examples/lammps/polymer_zimm_rouse.py [--steps N]
"""

import argparse
import math
import subprocess
import sys
from pathlib import Path

import fluctlb
import numpy as np

HERE = Path(__file__).resolve().parent
N, L, KT, ETA, GAMMA, DT = 20, 16.0, 1.0, 2.0, 5.0, 0.01
# The fluid of in.polymer: agrid 1, tau 0.01, density 1, viscosity 2.
G = fluctlb.effective_friction(
    GAMMA, agrid=1.0, tau=0.01, density=1.0, viscosity=ETA, dt=DT
)["g"]
ZETA = 1.0 / (1.0 / GAMMA + 1.0 / (G * ETA * 1.0))


def run(thermostat, steps, workdir):
    lmp = Path(sys.executable).parent / "lmp"
    cmd = [
        str(lmp),
        "-in",
        str(HERE / "in.polymer"),
        "-log",
        "none",
        "-screen",
        "none",
        "-var",
        "thermostat",
        thermostat,
        "-var",
        "steps",
        str(steps),
        "-var",
        "damp",
        f"{1.0 / ZETA:.6f}",
        "-var",
        "dir",
        str(HERE),
    ]
    subprocess.run(cmd, cwd=workdir, check=True)


def diffusion(path, blocks=5):
    """D from the slope of the centre-of-mass MSD = 6 D t (lags up to 1/10 of a block), in
    `blocks` blocks of the run: mean and standard error of the block values."""
    d = np.loadtxt(path)
    t, r = d[:, 0] * DT, d[:, 1:4]
    m = len(t) // blocks
    ds = []
    for b in range(blocks):
        tb, rb = t[b * m : (b + 1) * m], r[b * m : (b + 1) * m]
        lags = np.arange(1, m // 10)
        msd = np.array([((rb[k:] - rb[:-k]) ** 2).sum(axis=1).mean() for k in lags])
        ds.append(np.polyfit(tb[lags] - tb[0], msd, 1)[0] / 6.0)
    return np.mean(ds), np.std(ds, ddof=1) / np.sqrt(blocks)


def mean_inverse_distance(path):
    frames, xyz = [], []
    for line in Path(path).read_text().splitlines():
        parts = line.split()
        if len(parts) == 4 and parts[0].isdigit():
            xyz.append([float(p) for p in parts[1:]])
            if len(xyz) == N:
                frames.append(np.array(xyz))
                xyz = []
    s = []
    for x in frames[len(frames) // 5 :]:
        r = np.linalg.norm(x[:, None, :] - x[None, :, :], axis=2)
        s.append((1.0 / r[~np.eye(N, dtype=bool)]).sum())
    return float(np.mean(s))


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--steps", type=int, default=200000)
    ap.add_argument("--workdir", default="out/lammps_polymer")
    a = ap.parse_args()
    w = Path(a.workdir)
    w.mkdir(parents=True, exist_ok=True)
    run("lb", a.steps, w)
    run("langevin", 5 * a.steps, w)  # no fluid: cheap, so longer for a smaller error
    (d_lb, e_lb), (d_rouse, e_rouse) = (
        diffusion(w / "com_lb.dat"),
        diffusion(w / "com_langevin.dat"),
    )
    rouse = KT / (N * ZETA)
    kirkwood = (
        rouse
        + KT / (6 * math.pi * ETA * N**2) * mean_inverse_distance(w / "pos_lb.dump")
        - 2.837297 * KT / (6 * math.pi * ETA * L)
    )
    print(f"bead friction zeta = {ZETA:.3f} (Gamma = {GAMMA}, g = {G:.2f} measured)")
    print(
        f"Langevin (Rouse): D = {d_rouse:.3e} ± {e_rouse:.1e}   Rouse kT/(N zeta) = {rouse:.3e}"
    )
    print(
        f"LB (Zimm):        D = {d_lb:.3e} ± {e_lb:.1e}   Kirkwood estimate = {kirkwood:.3e}"
    )
    print(
        f"D_LB / D_Rouse = {d_lb / d_rouse:.2f}: hydrodynamic interactions speed the chain up"
    )


if __name__ == "__main__":
    main()
