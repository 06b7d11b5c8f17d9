"""Fig. 2 of the seed (Lobaskin & Dünweg, NJP 6, 54 (2004)): translational and rotational
diffusion coefficients D_S and D_R of a raspberry colloid against the inverse box size 1/L,
normalised by kT/(6 pi eta R) and kT/(8 pi eta R^3).

The colloid: examples/figures/raspberry.py (113 beads on a shell of radius 3 a, rigid, coupled by
fix lb/fluct; lattice nu = 1/6, tau = dt = 0.01, kT = 1).

Hydrodynamic radius R, one definition for both coefficients: the balanced drag at kT = 0 in the
largest box L_R (a constant force F on the body, -F/L^3 per volume on the fluid, Hasimoto's
periodic array): the steady velocity relative to the fluid's mean, V_rel = F mu(L), with
Hasimoto's series (J. Fluid Mech. 5, 317 (1959)) 6 pi eta R mu = 1 - 2.837 x + 4.19 x^3 - 27.4 x^6,
x = R/L, solved for R. The same drag in every box gives R(L) (a check of the series) and the
linear-response prediction of the Green-Kubo D_S in that box, kT mu_lab / (1 + M_b/M_f): the
total momentum is zero, so V_rel = V_lab (1 + M_b/M_f), and the perturbation's flux is
V (1 + M_b/M_f) (M_b the beads' mass, M_f the fluid's).

Measured in thermal equilibrium, per box: D_S = (1/3) int <V(t).V(0)> dt (eq. 52) and from the
slope of the MSD, D_R = (1/3) int <w(t).w(0)> dt (eq. 54), both integrated to t_max = 4 t_L
(t_L = L^2/(4 pi^2 nu), the slowest shear mode's decay time: the area left is ~ (6R/(pi L)) e^-4 < 0.3 % of D); MSD slope between t_max/2 and t_max. Errors: 10 block means (common.block_mean).
Predictions: eq. 53, D_S = kT/(6 pi eta R) - 2.837 kT/(6 pi eta L) (normalised slope -2.837 R);
D_R with a fitted straight line (as the seed), and the periodic rotlet sum's
D_R = kT/(8 pi eta R_r^3) (1 - (4 pi/3)(R_r/L)^3) (the k = 0 term of the rotlet's vorticity),
with R_r the body's rotational radius from a steady rotation under a torque at kT = 0 (shown,
not used to normalise: the permeable shell has R_r > R).

    .venv/bin/python examples/figures/figure_2.py            # full run
    QUICK=1 .venv/bin/python examples/figures/figure_2.py    # smoke run, about a minute
"""

import os
import sys
import time

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import common
import raspberry as rb

if common.quick():
    BOXES = {12: 8000, 16: 8000}  # box: sampled steps
    L_R, BLOCKS, SHORT = 16, 4, True
else:
    BOXES = {12: 300000, 16: 300000, 20: 200000, 24: 150000}
    L_R, BLOCKS, SHORT = 32, 10, False
FORCE = 30.0  # drag force on the body (V ~ 0.05 a/time, Reynolds number V R/nu ~ 0.01)
TORQUE = 100.0  # torque for the rotational drag (surface speed ~ 0.05 a/time)


def hasimoto(x):
    """6 pi eta R mu(L) of a simple cubic array of spheres, x = R/L (Hasimoto 1959)."""
    return 1 - 2.837 * x + 4.19 * x**3 - 27.4 * x**6


def bisect(f, lo, hi):
    """The root of a function that falls through zero on [lo, hi]."""
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if f(mid) > 0 else (lo, mid)
    return 0.5 * (lo + hi)


def rotational_drag(box):
    """Steady rotation at kT = 0 under a torque: (mu_r, the rotational radius R_r from
    mu_r = (1 - (4 pi/3)(R_r/L)^3) / (8 pi eta R_r^3))."""
    steps = int(12 * rb.shear_time(box) / rb.DT) + 500
    if SHORT:
        steps = min(steps, 1500)
    d = rb.run(box, steps, kt=0.0, torque=TORQUE)
    mu_r = d[-200:, 5].mean() / TORQUE
    rr = bisect(
        lambda r: (
            (1 - 4 * np.pi / 3 * (r / box) ** 3) / (8 * np.pi * rb.ETA * r**3) - mu_r
        ),
        0.3,
        box / 3,
    )
    return {"mu_r": mu_r, "R_r": rr}


def drag(box):
    """Steady drag at kT = 0: (mu_lab, mu_rel, R from Hasimoto's series)."""
    steps = int(12 * rb.shear_time(box) / rb.DT) + 500
    if SHORT:
        steps = min(steps, 1500)
    d = rb.run(box, steps, kt=0.0, force=(FORCE, 0.0, 0.0))
    tail = d[-200:]
    v_lab = tail[:, 0].mean()
    u_fluid = tail[:, 10].mean() / (rb.RHO * box**3)
    v_rel = v_lab - u_fluid
    drift = abs(d[-200:-100, 0].mean() - d[-100:, 0].mean()) / v_lab
    mu_lab, mu_rel = v_lab / FORCE, v_rel / FORCE
    r = bisect(
        lambda r: hasimoto(r / box) / (6 * np.pi * rb.ETA * r) - mu_rel, 0.3, box / 3
    )
    mom = tail[:, 10].mean() + rb.body_mass() * v_lab
    return dict(
        mu_lab=mu_lab,
        mu_rel=mu_rel,
        R=r,
        drift=drift,
        p_total=mom,
        **rotational_drag(box),
    )


def equilibrium(box, steps, seed):
    """D_S (VACF, MSD), D_R and the body's and fluid's kT, each (mean, block SE)."""
    equil = max(2000, int(20 * rb.shear_time(box) / rb.DT))
    if SHORT:
        equil = 1000
    d = rb.run(box, steps, kt=rb.KT, seed=seed, equil=equil)
    lags = int(4 * rb.shear_time(box) / rb.DT) + 1
    l1 = lags // 2
    m_b, m_f = rb.body_mass(), rb.RHO * box**3
    per_block = []
    for blk in np.array_split(d, BLOCKS):
        cv = common.autocorrelation(blk[:, 0:3], lags)
        cw = common.autocorrelation(blk[:, 3:6], lags)
        ms = common.msd(blk[:, 6:9], lags)
        per_block.append(
            [
                np.trapezoid(cv) * rb.DT / 3,  # eq. 52
                (ms[lags - 1] - ms[l1]) / (6 * (lags - 1 - l1) * rb.DT),
                np.trapezoid(cw) * rb.DT / 3,  # eq. 54
                m_b * cv[0] / 3 / (1 - m_b / (m_b + m_f)),
                rb.inertia() * cw[0] / 3,
                blk[:, 9].mean(),
            ]
        )
    mean, se = common.block_mean(np.array(per_block), BLOCKS)
    keys = ("DS_vacf", "DS_msd", "DR", "kT_trans", "kT_rot", "kT_fluid")
    return {k: (mean[i], se[i]) for i, k in enumerate(keys)}


def main():
    rep = common.Report("figure-2")
    out = common.outdir("figure-2")
    n, gamma, mass = rb.beads()
    load = rb.load_at_start(32)
    print(
        f"raspberry: {n} beads on R_shell = {rb.R_SHELL} a, Gamma tau/(rho a^3) = {rb.LOAD}, "
        f"Gamma dt/m = {rb.GAMMA_DT_OVER_M}, M_b = {rb.body_mass():.1f}; max node load "
        f"{load[0]:.3f} (gain {load[2]:.3f}); nu tau/a^2 = {rb.NU * rb.TAU:.4f}, eta = {rb.ETA:.3f}, "
        f"tau = dt = {rb.DT}, kT = {rb.KT}; boxes {list(BOXES)}, R from the drag at L = {L_R}",
        flush=True,
    )
    t0 = time.time()
    ref = drag(L_R)
    radius = ref["R"]
    rep.add("hydrodynamic radius R (drag, Hasimoto)", radius, note=f"L = {L_R}, a = 1")
    rep.add(
        "rotational radius R_r (torque, not used)",
        ref["R_r"],
        note="D_R/D_R0 at 1/L -> 0 should read (R/R_r)^3 = "
        f"{(radius / ref['R_r']) ** 3:.3f}",
    )
    ds0 = rb.KT / (6 * np.pi * rb.ETA * radius)
    dr0 = rb.KT / (8 * np.pi * rb.ETA * radius**3)
    print(
        f"drag at L = {L_R}: {time.time() - t0:.0f} s, drift {ref['drift']:.1e}",
        flush=True,
    )
    rows = []
    for i, (box, steps) in enumerate(BOXES.items()):
        t1 = time.time()
        dr = drag(box) if box != L_R else ref
        eq = equilibrium(box, steps, seed=11 + i)
        eps = rb.body_mass() / (rb.RHO * box**3)
        rows.append(dict(L=box, steps=steps, drag=dr, eps=eps, **eq))
        print(
            f"L = {box}: {steps} steps, {time.time() - t1:.0f} s; R(L) from the drag "
            f"{dr['R']:.3f}, R_r(L) {dr['R_r']:.3f}; kT body trans {eq['kT_trans'][0]:.4f} ± {eq['kT_trans'][1]:.4f}, "
            f"rot {eq['kT_rot'][0]:.4f} ± {eq['kT_rot'][1]:.4f}, fluid {eq['kT_fluid'][0]:.4f}",
            flush=True,
        )
    inv = np.array([1 / r["L"] for r in rows])

    def col(k, norm):
        return np.array([r[k][0] for r in rows]) / norm, np.array(
            [r[k][1] for r in rows]
        ) / norm

    sv, sv_e = col("DS_vacf", ds0)
    sm, sm_e = col("DS_msd", ds0)
    rr, rr_e = col("DR", dr0)
    eq53 = 1 - 2.837 * radius * inv
    einstein = (
        np.array([rb.KT * r["drag"]["mu_lab"] / (1 + r["eps"]) for r in rows]) / ds0
    )
    r_rot = ref["R_r"]

    def rotlet(x):
        """D_R/(kT/8 pi eta R^3) of a body with rotational radius R_r: (R/R_r)^3 (1 - phi)."""
        return (radius / r_rot) ** 3 * (1 - 4 * np.pi / 3 * (r_rot * x) ** 3)

    rot_pred = rotlet(inv)
    rot_einstein = np.array([rb.KT * r["drag"]["mu_r"] for r in rows]) / dr0
    for j, r in enumerate(rows):
        L = r["L"]
        rep.add(f"D_S/D0 VACF L={L}", sv[j], sv_e[j], eq53[j], "eq. 53")
        rep.add(
            f"D_S/D0 MSD  L={L}", sm[j], sm_e[j], einstein[j], "drag: kT mu_lab/(1+eps)"
        )
        rep.add(
            f"D_R/D_R0    L={L}", rr[j], rr_e[j], rot_einstein[j], "torque: kT mu_r"
        )

    def line(y, e):
        """Weighted straight-line fit y = a + b/L: (a, b, their errors)."""
        w = 1 / np.maximum(e, 1e-12) ** 2
        A = np.column_stack([np.ones_like(inv), inv])
        cov = np.linalg.inv(A.T @ (A * w[:, None]))
        p = cov @ (A.T @ (w * y))
        return p[0], p[1], np.sqrt(cov[0, 0]), np.sqrt(cov[1, 1])

    fits = {}
    for name, y, e in (
        ("D_S VACF", sv, sv_e),
        ("D_S MSD", sm, sm_e),
        ("D_R", rr, rr_e),
    ):
        a, b, ea, eb = line(y, e)
        fits[name] = (a, b, ea, eb)
        pa, pb = (
            (1.0, -2.837 * radius) if name != "D_R" else ((radius / r_rot) ** 3, 0.0)
        )
        rep.add(f"{name} fit intercept", a, ea, pa)
        rep.add(
            f"{name} fit slope (x 1/L)", b, eb, pb, "eq. 53: -2.837 R" if pb else ""
        )

    common.write_csv(
        out / "points.csv",
        {
            "L": [r["L"] for r in rows],
            "inv_L": inv,
            "DS_vacf_norm": sv,
            "DS_vacf_err": sv_e,
            "DS_msd_norm": sm,
            "DS_msd_err": sm_e,
            "DR_norm": rr,
            "DR_err": rr_e,
            "DS_eq53": eq53,
            "DS_drag_einstein": einstein,
            "DR_rotlet": rot_pred,
            "DR_torque_einstein": rot_einstein,
            "R_drag_L": [r["drag"]["R"] for r in rows],
            "R_rot_L": [r["drag"]["R_r"] for r in rows],
            "kT_trans": [r["kT_trans"][0] for r in rows],
            "kT_trans_err": [r["kT_trans"][1] for r in rows],
            "kT_rot": [r["kT_rot"][0] for r in rows],
            "kT_rot_err": [r["kT_rot"][1] for r in rows],
            "kT_fluid": [r["kT_fluid"][0] for r in rows],
            "steps": [r["steps"] for r in rows],
        },
        comment=(
            f"figure-2: D_S/(kT/6 pi eta R), D_R/(kT/8 pi eta R^3), R = {radius:.4f} a from the "
            f"balanced drag at L = {L_R} (Hasimoto); errors: {BLOCKS} block means\n"
            f"eta = {rb.ETA:.4f}, kT = {rb.KT}, rho = {rb.RHO}, tau = dt = {rb.DT}, "
            f"{n} beads, Gamma = {gamma}, m = {mass}, R_shell = {rb.R_SHELL}"
        ),
    )

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    xs = np.linspace(0, inv.max() * 1.1, 50)
    ax.errorbar(inv, sv, sv_e, fmt="o", color="C0", label=r"$D_S$ (VACF, eq. 52)")
    ax.errorbar(
        inv * 1.01, sm, sm_e, fmt="s", mfc="none", color="C0", label=r"$D_S$ (MSD)"
    )
    ax.plot(inv, einstein, "x", color="k", label=r"$k_BT\mu$ (drag, this box)")
    ax.plot(xs, 1 - 2.837 * radius * xs, "-", color="C0", label="eq. 53")
    ax.plot(
        xs, hasimoto(radius * xs), ":", color="C0", lw=1, label=r"Hasimoto to $L^{-6}$"
    )
    ax.errorbar(inv, rr, rr_e, fmt="^", color="C3", label=r"$D_R$ (eq. 54)")
    a, b = fits["D_R"][:2]
    ax.plot(xs, a + b * xs, "-", color="C3", label=r"$D_R$ fit")
    ax.plot(
        inv,
        rot_einstein,
        "+",
        color="C3",
        ms=9,
        label=r"$k_BT\mu_r$ (torque, this box)",
    )
    ax.plot(xs, rotlet(xs), "--", color="C3", lw=1,
            label=r"$(R/R_r)^3[1-\frac{4\pi}{3}(R_r/L)^3]$, $R_r$ torque")  # fmt: skip
    ax.set_xlabel(r"$1/L$  ($a^{-1}$)")
    ax.set_ylabel(r"$D_S / (k_BT/6\pi\eta R)$,   $D_R / (k_BT/8\pi\eta R^3)$")
    ax.set_xlim(0, xs[-1])
    ax.set_title(f"raspberry, R = {radius:.2f} a (drag)", fontsize=9)
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(out / "figure.png", dpi=150)
    rep.save(out)
    return 0 if np.isfinite(np.concatenate([sv, sm, rr])).all() else 1


if __name__ == "__main__":
    sys.exit(main())
