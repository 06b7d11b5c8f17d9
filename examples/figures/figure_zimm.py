"""Zimm vs Rouse: centre-of-mass diffusion of bead-spring chains in the LB fluid (fix lb/fluct)
and with a Langevin thermostat of the same bead friction (fix langevin), against the chain
length N (issue 15; Ahlrichs & Dünweg, J. Chem. Phys. 111, 8225 (1999)).

System: Kremer-Grest chains (FENE k = 30, R0 = 1.5; WCA ε = σ = 1; m = 1; units lj) of
N = 10, 20, 30, 40 beads, several chains of each length in one periodic box (a dilute mixture:
the chains interact by WCA and, in LB, through the fluid), built in Python as random walks
without overlap and equilibrated with a Langevin thermostat first. The same equilibrated
configuration then runs (a) in the LB fluid (agrid 1, density 1, viscosity η = 2, kT = 1, bead
friction Γ = 5) and (b) with fix langevin at the effective bead friction
1/ζ = 1/Γ + 1/(g η a) (seed eq. 51 without the box term; g measured for these parameters by
fluctlb.effective_friction, README "Effective friction").

Measured: D per chain length from the slope of the centre-of-mass mean square displacement,
MSD(t) = 6 D t, fitted over lags T_FIT (beyond the fluid's box time L²/(4π²ν) and the chains'
ballistic regime), averaged over the chains of one N; errors from B time blocks (the D of
each block is the chain-averaged slope within it; standard error of the B block values).

LB chains are measured relative to the fluid frame: fluid + atoms momentum is conserved, so the
fluid's mean velocity is U = (P0 − M_p V_p)/M_f (M_p V_p the momentum of all atoms), whose
displacement X_f(t) = (P0 t − M_p ΔR_p(t))/M_f is subtracted from each chain's (R_p the
centre of mass of all atoms). The periodic Oseen tensor behind the 1/L term has no k = 0 mode,
i.e. it is the motion relative to the mean fluid velocity; the lab-frame D is printed too
(smaller by about 2 m_chain/M_f).

Predictions:
  Rouse (Langevin): D_R = kT/(N ζ) exactly (the centre of mass of a chain with internal
    forces and independent bead frictions; inter-chain WCA aside).
  Kirkwood (LB): D_K = kT/(N ζ) + kT/(6πηN²) Σ_{i≠j}<1/r_ij> − 2.837 kT/(6πηL)
    (Dünweg & Ladd 2009 eq. 150; the box term per chain as seed eq. 53), <1/r_ij> measured
    on the LB chains. It is the short-time (preaveraged) value; the long-time D lies a few %
    below (Liu & Dünweg, J. Chem. Phys. 118, 8061 (2003)).
Exponents: a weighted fit of log D against log N (LB raw, LB with the box term added back,
Kirkwood, Langevin); Zimm's asymptote is −ν = −0.588, Rouse's −1.

    QUICK=1 .venv/bin/python examples/figures/figure_zimm.py   # smoke run, about a minute
    .venv/bin/python examples/figures/figure_zimm.py           # full run
"""

import math
import os
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
import common

NAME = "zimm"
KT, RHO, ETA, GAMMA, DT, AGRID = 1.0, 1.0, 2.0, 5.0, 0.01, 1.0
HASIMOTO = 2.837297  # seed eq. 53
BOND = 0.97  # the FENE + WCA bond length of Kremer-Grest chains

TAU = 0.05  # LB step = 5 MD steps: lattice ν = η τ/(ρ a²) = 0.1, Γτ/(ρa³) = 0.25
SAMPLE = 100  # MD steps between centre-of-mass samples (1 time unit)
if common.quick():
    LENGTHS, COPIES, BOX = (10, 20, 30), 2, 16
    EQUIL, DISCARD, STEPS_LB, STEPS_LV, SNAP, BLOCKS = (
        20000,
        5000,
        60000,
        120000,
        1000,
        4,
    )
else:
    LENGTHS, COPIES, BOX = (10, 20, 30, 40), 4, 32
    EQUIL, DISCARD, STEPS_LB, STEPS_LV, SNAP, BLOCKS = (
        50000,
        10000,
        1000000,
        2000000,
        2000,
        8,
    )
# The fluid's slowest shear mode in the box decays in τ_1 = L²/(4π²ν); the chain's centre-of-mass
# velocity correlation (its hydrodynamic tail) lasts as long, so the MSD is fitted from 3 τ_1 on,
# where the unfinished tail (box_tail) is below 1 % of D.
TAU_1 = BOX**2 / (4 * math.pi**2 * ETA / RHO)
T_FIT = (3 * TAU_1, 9 * TAU_1)


def build_chains(lengths, box, rng, bond=BOND, rmin=1.0, tries=200):
    """Random walks of fixed bond length without overlap: every bead at least rmin from every
    bead placed before it (minimum image), its own chain's bonded neighbour excepted. Returns a
    list of (n, 3) arrays of unwrapped positions."""
    placed = np.zeros((0, 3))
    chains = []
    for n in lengths:
        for _ in range(tries):
            x = [rng.uniform(0, box, 3)]
            ok = True
            for _k in range(1, n):
                for _t in range(tries):
                    u = rng.normal(size=3)
                    y = x[-1] + bond * u / np.linalg.norm(u)
                    d = (
                        np.vstack([placed] + x[:-1]) - y
                    )  # the bonded neighbour x[-1] excepted
                    if len(d) == 0:
                        break
                    d -= box * np.round(d / box)
                    if (d * d).sum(axis=1).min() >= rmin * rmin:
                        break
                else:
                    ok = False
                    break
                x.append(y)
            if ok:
                break
        else:
            raise RuntimeError(
                f"build_chains: no room for a chain of {n} in a box of {box}"
            )
        chains.append(np.array(x))
        placed = np.vstack([placed, chains[-1]])
    return chains


def write_data(path, chains, box):
    """A LAMMPS data file (atom_style bond: id mol type x y z ix iy iz), bonds along each chain."""
    atoms, bonds, i = [], [], 0
    for mol, x in enumerate(chains, start=1):
        for k, r in enumerate(x):
            i += 1
            img = np.floor(r / box).astype(int)
            w = r - img * box
            atoms.append(
                f"{i} {mol} 1 {w[0]:.6f} {w[1]:.6f} {w[2]:.6f} {img[0]} {img[1]} {img[2]}"
            )
            if k:
                bonds.append(f"{len(bonds) + 1} 1 {i - 1} {i}")
    head = [
        "chains for figure_zimm.py",
        "",
        f"{len(atoms)} atoms",
        f"{len(bonds)} bonds",
        "1 atom types",
        "1 bond types",
        f"0 {box} xlo xhi",
        f"0 {box} ylo yhi",
        f"0 {box} zlo zhi",
        "",
        "Masses",
        "",
        "1 1.0",
        "",
        "Atoms # bond",
        "",
    ]
    Path(path).write_text("\n".join(head + atoms + ["", "Bonds", ""] + bonds) + "\n")


def start_lammps(data, box, seed):
    """LAMMPS with the chains of `data`: FENE + WCA (Kremer-Grest), nve, dt = DT."""
    import fluctlb.lammps as fl

    lmp = fl.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
    lmp.commands_string(
        f"""
        units lj
        atom_style bond
        boundary p p p
        read_data {data}
        bond_style fene
        bond_coeff 1 30.0 1.5 1.0 1.0
        special_bonds fene
        pair_style lj/cut 1.122462048309373
        pair_coeff * * 1.0 1.0
        pair_modify shift yes
        comm_modify cutoff 2.0
        neighbor 0.4 bin
        neigh_modify every 1 delay 0 check yes
        timestep {DT}
        fix nve all nve
        """
    )
    return lmp


def box_tail(t, box=BOX):
    """What the MSD slope at lag t still lacks of D: the tail of the centre-of-mass velocity
    correlation carried by the box's shear modes, ∫_t^∞ C(s) ds with
    C(s) = (2kT/(3ρL³)) Σ_{k≠0} exp(−νk²s) (transverse modes of the periodic box, ν the kinematic
    viscosity; the point-particle tail, valid for t ≫ R_g²/ν)."""
    n = np.fft.fftfreq(box, 1.0 / box)
    k2 = (2 * np.pi / box) ** 2 * (
        n[:, None, None] ** 2 + n[None, :, None] ** 2 + n[None, None, :] ** 2
    )
    k2 = k2[k2 > 0]
    nu = ETA / RHO
    return float(2 * KT / (3 * RHO * box**3) * np.sum(np.exp(-nu * k2 * t) / (nu * k2)))


def effective_friction():
    """(g, ζ): 1/ζ = 1/Γ + 1/(g η a), the bead friction in the infinite fluid (seed eq. 51
    without the box term), g measured by the engine for these parameters (cell average)."""
    import fluctlb

    g = fluctlb.effective_friction(
        GAMMA, agrid=AGRID, tau=TAU, density=RHO, viscosity=ETA, dt=DT
    )["g"]
    return g, 1.0 / (1.0 / GAMMA + 1.0 / (g * ETA * AGRID))


def equilibrate(chains, workdir, seed):
    """The random-walk chains relaxed with fix langevin at ζ = 1 (EQUIL steps: several Rouse
    times ζN²b²/(3π²kT) of the longest chain), written with velocities and zero total momentum:
    the common start of both production runs."""
    write_data(workdir / "start.data", chains, BOX)
    lmp = start_lammps(workdir / "start.data", BOX, seed)
    lmp.commands_string(
        f"""
        velocity all create {KT} {seed} dist gaussian mom yes
        fix eq all langevin {KT} {KT} 1.0 {seed + 1}
        run {EQUIL}
        unfix eq
        velocity all zero linear
        write_data {workdir / "equilibrated.data"} nocoeff
        """
    )
    lmp.close()
    return workdir / "equilibrated.data"


def production(data, thermostat, steps, zeta, workdir, seed):
    """One production run from `data`: each chain's centre of mass (unwrapped, compute
    com/chunk) and the all-atom centre of mass every SAMPLE steps (for LB with the fluid's
    momentum, the conserved total momentum and the fluid mass, f_lb[2..8]), the unwrapped
    positions every SNAP steps, the atoms' temperature."""
    lmp = start_lammps(data, BOX, seed)
    if thermostat == "lb":
        lmp.command(
            f"fix lb all lb/fluct agrid {AGRID} tau {TAU} density {RHO} viscosity {ETA} "
            f"kT {KT} friction {GAMMA} seed {seed}"
        )
        extra = " f_lb[2] f_lb[3] f_lb[4] f_lb[5] f_lb[6] f_lb[7] f_lb[8]"
    else:
        # damp = m/ζ: the same bead friction, no hydrodynamic interactions (Rouse)
        lmp.command(f"fix lv all langevin {KT} {KT} {1.0 / zeta:.8f} {seed}")
        extra = ""
    w, t = workdir, thermostat
    lmp.commands_string(
        f"""
        compute mol all chunk/atom molecule
        compute cc all com/chunk mol
        compute call all com
        compute t all temp
        fix occ all ave/time {SAMPLE} 1 {SAMPLE} c_cc[*] mode vector file {w / f"cc_{t}.dat"}
        fix oall all ave/time {SAMPLE} 1 {SAMPLE} c_call[*]{extra} file {w / f"all_{t}.dat"}
        fix otemp all ave/time 10 {SNAP // 10} {SNAP} c_t file {w / f"temp_{t}.dat"}
        dump snap all custom {SNAP} {w / f"snap_{t}.dump"} id mol xu yu zu
        dump_modify snap sort id
        run {steps}
        """
    )
    lmp.close()


def read_rows(path, width):
    """The numeric rows of `width` fields of a LAMMPS ave/time or dump file."""
    rows = [
        ln.split()
        for ln in Path(path).read_text().splitlines()
        if ln and not ln.startswith(("#", "ITEM")) and len(ln.split()) == width
    ]
    return np.array(rows, dtype=float)


def load_run(workdir, t, nchains, natoms):
    """Arrays of one run: time, chain centres of mass (T, chains, 3), the all-atom rows, the
    snapshots (S, atoms, 3) with their molecule ids, the temperatures."""
    cc = read_rows(workdir / f"cc_{t}.dat", 4)[:, 1:].reshape(-1, nchains, 3)
    allr = read_rows(workdir / f"all_{t}.dat", 11 if t == "lb" else 4)
    snap = read_rows(workdir / f"snap_{t}.dump", 5)
    mol = snap[:natoms, 1].astype(int)
    snap = snap[:, 2:].reshape(-1, natoms, 3)
    temp = read_rows(workdir / f"temp_{t}.dat", 2)[:, 1]
    n = min(len(cc), len(allr))
    return allr[:n, 0] * DT, cc[:n], allr[:n], snap, mol, temp


def fluid_frame(com, allr, natoms):
    """Chain displacements relative to the fluid's mean motion: with P0 the conserved total
    momentum (f_lb[5..7]), M_f the fluid mass (f_lb[8]) and R_p the all-atom centre of mass,
    the fluid's mean displacement is X_f(t) = (P0 t − M_p (R_p(t) − R_p(0)))/M_f."""
    t = allr[:, 0] * DT
    p0, mf = allr[:, 7:10].mean(axis=0), allr[:, 10].mean()
    xf = (
        p0[None, :] * (t - t[0])[:, None] - natoms * (allr[:, 1:4] - allr[0, 1:4])
    ) / mf
    return com - xf[:, None, :], p0, mf


def msd(x, lags):
    """Mean square displacement of x (T, ..., 3) at the given lags (in samples), averaged over
    every time origin and over the middle axes."""
    return np.array([((x[k:] - x[:-k]) ** 2).sum(axis=-1).mean() for k in lags])


def slope_d(x, lags, dt):
    """D from a straight-line fit MSD = 6 D t + c over `lags` (samples of dt)."""
    return np.polyfit(lags * dt, msd(x, lags), 1)[0] / 6.0


def diffusion(com, groups, dt):
    """Per chain length: the chain-averaged D of each of BLOCKS time blocks (fit over T_FIT),
    the block mean and its standard error."""
    lags = np.arange(round(T_FIT[0] / dt), round(T_FIT[1] / dt) + 1)
    m = len(com) // BLOCKS
    out = {}
    for n, idx in groups.items():
        b = [
            np.mean([slope_d(com[k * m : (k + 1) * m, c], lags, dt) for c in idx])
            for k in range(BLOCKS)
        ]
        out[n] = (np.mean(b), np.std(b, ddof=1) / np.sqrt(BLOCKS), np.array(b))
    return out


def chain_shape(snap, groups, starts):
    """Per chain length: <R_g²> and Σ_{i≠j}<1/r_ij> (averaged over snapshots and chains), from
    unwrapped positions (a chain never wraps onto itself)."""
    out = {}
    for n, idx in groups.items():
        rg2, inv = [], []
        for c in idx:
            x = snap[:, starts[c] : starts[c] + n]
            rg2.append(((x - x.mean(axis=1, keepdims=True)) ** 2).sum(axis=2).mean())
            r = np.linalg.norm(x[:, :, None, :] - x[:, None, :, :], axis=3)
            off = ~np.eye(n, dtype=bool)
            inv.append((1.0 / r[:, off]).sum(axis=1).mean())
        out[n] = (float(np.mean(rg2)), float(np.mean(inv)))
    return out


def fit_exponent(n, d, e):
    """Weighted fit log D = a + x log N: the exponent x and its standard error (from the
    fit covariance with the given errors) and χ²/dof."""
    ln, y, s = np.log(n), np.log(d), np.asarray(e) / np.asarray(d)
    w = 1.0 / s**2
    a = np.vstack([np.ones_like(ln), ln]).T
    cov = np.linalg.inv(a.T @ (a * w[:, None]))
    coef = cov @ (a.T @ (w * y))
    chi2 = float((w * (y - a @ coef) ** 2).sum())
    return float(coef[1]), float(np.sqrt(cov[1, 1])), chi2 / max(len(n) - 2, 1), coef


def plot(path, res, lags_t, curves):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    n = np.array(LENGTHS, dtype=float)
    nn = np.geomspace(n[0] * 0.9, n[-1] * 1.1, 50)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.6))
    ax.errorbar(
        n, res["d_lb"], res["e_lb"], fmt="o", color="C0", label="LB (fix lb/fluct)"
    )
    ax.errorbar(
        n,
        res["d_lb_inf"],
        res["e_lb"],
        fmt="o",
        mfc="none",
        color="C0",
        label="LB + 2.837 kT/(6πηL)",
    )
    ax.plot(n, res["kirk"], "-", color="C0", label="Kirkwood $D_K$ (box L)")
    ax.plot(n, res["kirk_inf"], "--", color="C0", lw=1, label="Kirkwood, L = ∞")
    ax.errorbar(
        n,
        res["d_lv"],
        res["e_lv"],
        fmt="s",
        color="C3",
        label="Langevin (fix langevin)",
    )
    ax.plot(nn, KT / (nn * res["zeta"]), "-", color="C3", label="Rouse kT/(Nζ)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("N (beads per chain)")
    ax.set_ylabel("D (σ²/τ)")
    ax.set_title(
        f"centre-of-mass diffusion, L = {BOX}: slopes "
        f"{res['x_lb'][0]:.2f}±{res['x_lb'][1]:.2f} (LB), "
        f"{res['x_lv'][0]:.2f}±{res['x_lv'][1]:.2f} (Langevin)",
        fontsize=9,
    )
    ax.legend(fontsize=8)
    for k, (c_lb, c_lv) in enumerate(curves):
        ax_c = f"C{k}"
        bx.plot(
            lags_t, c_lb / res["kirk"][k], "-", color=ax_c, label=f"LB N = {LENGTHS[k]}"
        )
        bx.plot(
            lags_t, c_lv * n[k] * res["zeta"] / KT, ":", color=ax_c, label="Langevin"
        )
    tt = np.geomspace(lags_t[0], lags_t[-1], 60)
    bx.plot(
        tt,
        1 - np.array([box_tail(x) for x in tt]) / res["kirk"][-1],
        "k--",
        lw=0.8,
        label=f"1 − box tail/D_K, N = {LENGTHS[-1]}",
    )
    bx.axvspan(*T_FIT, color="0.9")
    bx.axhline(1.0, color="k", lw=0.8)
    bx.set_xscale("log")
    bx.xaxis.set_major_formatter(matplotlib.ticker.ScalarFormatter())
    bx.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    bx.set_xlabel("lag t (τ)")
    bx.set_ylabel("running D(t) = (1/6) dMSD/dt, over prediction")
    bx.set_title(
        "LB over Kirkwood (solid), Langevin over Rouse (dotted); fit window grey",
        fontsize=9,
    )
    bx.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main():
    rep = common.Report(NAME)
    out = common.outdir(NAME)
    g, zeta = effective_friction()
    lengths = [n for n in LENGTHS for _ in range(COPIES)]
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    natoms = int(sum(lengths))
    groups = {n: [c for c, m in enumerate(lengths) if m == n] for n in LENGTHS}
    print(
        f"{NAME}: {len(lengths)} chains (N = {LENGTHS}, {COPIES} each), {natoms} beads in "
        f"{BOX}³: c = {natoms / BOX**3:.4f} σ⁻³; g = {g:.2f}, ζ = {zeta:.3f}",
        flush=True,
    )
    chains = build_chains(lengths, BOX, np.random.default_rng(2024))
    with tempfile.TemporaryDirectory() as tmp:
        w = Path(os.environ.get("ZIMM_WORKDIR", tmp))
        w.mkdir(parents=True, exist_ok=True)
        data = equilibrate(chains, w, seed=11)
        production(data, "lb", STEPS_LB, zeta, w, seed=12)
        print(f"{NAME}: LB run done ({rep.name}, {STEPS_LB} steps)", flush=True)
        production(data, "langevin", STEPS_LV, zeta, w, seed=13)
        runs = {t: load_run(w, t, len(lengths), natoms) for t in ("lb", "langevin")}
    dt = SAMPLE * DT
    skip = DISCARD // SAMPLE
    _t_lb, com_lb, all_lb, snap_lb, _mol, temp_lb = runs["lb"]
    rel, p0, mf = fluid_frame(com_lb, all_lb, natoms)
    com_lb, rel = com_lb[skip:], rel[skip:]
    com_lv = runs["langevin"][1][skip:]
    d_rel, d_lab, d_lv = (diffusion(x, groups, dt) for x in (rel, com_lb, com_lv))
    shape_lb = chain_shape(snap_lb[len(snap_lb) // 10 :], groups, starts)
    shape_lv = chain_shape(
        runs["langevin"][3][len(runs["langevin"][3]) // 10 :], groups, starts
    )
    box_term = HASIMOTO * KT / (6 * math.pi * ETA * BOX)
    res = {"zeta": zeta}
    res["d_lb"] = np.array([d_rel[n][0] for n in LENGTHS])
    res["e_lb"] = np.array([d_rel[n][1] for n in LENGTHS])
    res["d_lb_inf"] = res["d_lb"] + box_term
    res["d_lv"] = np.array([d_lv[n][0] for n in LENGTHS])
    res["e_lv"] = np.array([d_lv[n][1] for n in LENGTHS])
    rouse = np.array([KT / (n * zeta) for n in LENGTHS])
    res["kirk_inf"] = np.array(
        [
            KT / (n * zeta) + KT / (6 * math.pi * ETA * n**2) * shape_lb[n][1]
            for n in LENGTHS
        ]
    )
    res["kirk"] = res["kirk_inf"] - box_term
    nn = np.array(LENGTHS, dtype=float)
    res["x_lb"] = fit_exponent(nn, res["d_lb"], res["e_lb"])
    res["x_lb_inf"] = fit_exponent(nn, res["d_lb_inf"], res["e_lb"])
    res["x_lv"] = fit_exponent(nn, res["d_lv"], res["e_lv"])
    x_k = fit_exponent(nn, res["kirk"], 0.01 * res["kirk"])
    x_ki = fit_exponent(nn, res["kirk_inf"], 0.01 * res["kirk_inf"])

    rep.add(
        "bead friction ζ (effective, L = ∞)", zeta, note=f"Γ = {GAMMA}, g = {g:.2f}"
    )
    tail = box_tail(T_FIT[0])
    rep.add(
        f"box-mode tail left at t = {T_FIT[0]:.1f} (fit {T_FIT[0]:.1f}..{T_FIT[1]:.1f})",
        tail,
        note=f"{tail / res['kirk'][-1]:.2%} of D_K(N = {LENGTHS[-1]})",
    )
    rep.add("LB atoms kT", float(np.mean(temp_lb[1:])), predicted=KT)
    rep.add(
        "total momentum |P0| (fluid + atoms)",
        float(np.linalg.norm(p0)),
        note=f"M_f = {mf:.0f}",
    )
    for k, n in enumerate(LENGTHS):
        rg = math.sqrt(shape_lb[n][0])
        rep.add(
            f"N = {n}: R_g (LB / Langevin)",
            rg,
            note=f"Langevin {math.sqrt(shape_lv[n][0]):.3f}; L/R_g = {BOX / rg:.1f}",
        )
        rep.add(
            f"N = {n}: D_LB (fluid frame)",
            d_rel[n][0],
            d_rel[n][1],
            res["kirk"][k],
            note=f"Kirkwood; ratio {d_rel[n][0] / res['kirk'][k]:.3f}; "
            f"lab frame {d_lab[n][0]:.4g} ± {d_lab[n][1]:.2g}",
        )
        rep.add(
            f"N = {n}: D_Langevin",
            d_lv[n][0],
            d_lv[n][1],
            rouse[k],
            note=f"Rouse; ratio {d_lv[n][0] / rouse[k]:.3f}",
        )
    rep.add(
        "exponent LB (box L)",
        res["x_lb"][0],
        res["x_lb"][1],
        x_k[0],
        note=f"Kirkwood's slope over these N; χ²/dof {res['x_lb'][2]:.2f}",
    )
    rep.add(
        "exponent LB + box term (L = ∞ estimate)",
        res["x_lb_inf"][0],
        res["x_lb_inf"][1],
        x_ki[0],
        note=f"Kirkwood L = ∞ slope; Zimm asymptote −0.588; χ²/dof {res['x_lb_inf'][2]:.2f}",
    )
    rep.add(
        "exponent Langevin",
        res["x_lv"][0],
        res["x_lv"][1],
        -1.0,
        note=f"Rouse; χ²/dof {res['x_lv'][2]:.2f}",
    )

    # running D(t) = (1/6) dMSD/dt between log-spaced lags (the VACF integral up to t)
    lags = np.unique(np.geomspace(1, 2 * T_FIT[1] / dt, 24).astype(int))
    mid = np.sqrt(lags[1:] * lags[:-1]) * dt
    curves = []
    for n in LENGTHS:
        c = []
        for x in (rel, com_lv):
            m = msd(x[:, groups[n]], lags)
            c.append(np.diff(m) / (6 * np.diff(lags) * dt))
        curves.append(c)
    plot(out / "figure.png", res, mid, curves)
    common.write_csv(
        out / "points.csv",
        {
            "N": nn,
            "chains": [COPIES] * len(LENGTHS),
            "Rg": [math.sqrt(shape_lb[n][0]) for n in LENGTHS],
            "sum_inv_rij": [shape_lb[n][1] for n in LENGTHS],
            "D_lb": res["d_lb"],
            "D_lb_err": res["e_lb"],
            "D_lb_lab": [d_lab[n][0] for n in LENGTHS],
            "D_lb_lab_err": [d_lab[n][1] for n in LENGTHS],
            "D_lb_plus_box": res["d_lb_inf"],
            "D_kirkwood": res["kirk"],
            "D_kirkwood_inf": res["kirk_inf"],
            "D_langevin": res["d_lv"],
            "D_langevin_err": res["e_lv"],
            "D_rouse": rouse,
        },
        comment=(
            f"figure_zimm: L = {BOX}, eta = {ETA}, Gamma = {GAMMA}, zeta = {zeta:.5f}, tau = {TAU}, "
            f"dt = {DT}\nD from MSD slope over t = {T_FIT}, {BLOCKS} time blocks, "
            f"LB {STEPS_LB} steps, Langevin {STEPS_LV} steps, first {DISCARD} discarded\n"
            f"box term 2.837 kT/(6 pi eta L) = {box_term:.6g}; D_lb in the fluid frame"
        ),
    )
    rep.save(out)


if __name__ == "__main__":
    main()
