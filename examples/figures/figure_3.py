"""Seed Fig. 3: reduced electrophoretic mobility mu_red = 6 pi eta l_B mu (seed eqs. 55-57) against
the inverse box size 1/L at constant colloid volume fraction and ion concentration: one charged
raspberry with its Z counterions in L = 16, then n colloids with theirs in larger boxes,
n / L^3 = 1 / 16^3 within a few % (up to 8 colloids in 32^3, as the seed).

    make figure-3            # full run
    make figure-3 QUICK=1    # smoke run, about a minute (numbers printed, not asserted)

The model: electrophoresis.py (l_B = 1.3 sigma, eta = 1, R = 2, 50 surface beads, fix
rigid/small), Z = 20, field eE = 0.2 along x. Measured: the colloids' mean drift v_x after a
relaxation, mu = v/(eE), 10 block means. The steps per box are chosen so that every point has
about the same number of colloid-time units (n * steps), hence about the same error.

Prediction (seed section 7): no finite-size effect, since the field exerts no net force on the
neutral box and the flows of the two opposite currents cancel in leading order; a sedimenting
colloid instead has the 1/L effect of eq. 53, mu(L) = mu_inf (1 - 2.837 R_h/L), drawn for
contrast with R_h = R (electrophoresis.R_H).
"""

import matplotlib

matplotlib.use("Agg")
import electrophoresis as ep
import matplotlib.pyplot as plt
import numpy as np
from common import Report, outdir, quick, write_csv

Z = 20
FIELD = 0.2
# (L, colloids): n / L^3 against 1/16^3: 1, 0.977, 0.990 (3 in 23^3), 1.008 (6 in 29^3), 1
if quick():
    BOXES, COLLOID_STEPS, EQUIL_TIME = [(16, 1), (20, 2)], 12000, 20.0
else:
    BOXES, COLLOID_STEPS, EQUIL_TIME = (
        [(16, 1), (20, 2), (23, 3), (29, 6), (32, 8)],
        320000,
        100.0,
    )
BLOCKS = 10


def main():
    rep = Report("figure-3")
    d = outdir("figure-3")
    print(
        f"Z = {Z}, eE = {FIELD}, l_B = {ep.L_B}, eta = {ep.ETA}, R = {ep.RADIUS}, "
        f"{ep.N_SURF} surface beads; colloid-steps per box {COLLOID_STEPS}, relaxation "
        f"{EQUIL_TIME} time units",
        flush=True,
    )
    rows = {k: [] for k in ("L", "inv_L", "colloids", "phi", "mu_red", "mu_red_err")}
    drifts = []
    for i, (box, n) in enumerate(BOXES):
        steps = COLLOID_STEPS // n
        r = ep.run(box, n, Z, FIELD, steps, int(EQUIL_TIME / ep.DT), seed=31 + i)
        v, v_se = ep.drift(r, BLOCKS)
        m, m_se = ep.mu_red(v / FIELD), ep.mu_red(v_se / FIELD)
        phi = ep.volume_fraction(n, box)
        for k, x in zip(rows, (box, 1 / box, n, phi, m, m_se)):
            rows[k].append(x)
        slope, _ = ep.momentum_drift(r)
        drifts.append(slope[0])
        rep.add(
            f"L={box} ({n} colloids, phi={phi:.4f}) mu_red",
            m,
            m_se,
            note=f"{steps} steps, {r['seconds']:.0f} s, fluid kT {r['kt_fluid']:.3f}",
        )
    mu, se = np.array(rows["mu_red"]), np.array(rows["mu_red_err"])
    w = 1 / se**2
    mean, mean_se = (w * mu).sum() / w.sum(), w.sum() ** -0.5
    chi2 = (((mu - mean) / se) ** 2).sum()
    rep.add(
        "weighted mean mu_red",
        mean,
        mean_se,
        note=f"chi2 = {chi2:.1f} for {len(mu) - 1} dof",
    )
    inv_l = np.array(rows["inv_L"])
    (slope, icept), cov = np.polyfit(inv_l, mu, 1, w=1 / se, cov="unscaled")
    rep.add("slope d mu_red / d(1/L)", slope, np.sqrt(cov[0, 0]), predicted=0.0)
    rep.add("intercept mu_red(1/L -> 0)", icept, np.sqrt(cov[1, 1]))
    # the eq. 53 contrast (electrophoresis.R_H)
    rel = 2.837 * ep.R_H * inv_l[0]
    rep.add(
        "eq. 53-like change 16 -> infinity, were it a sedimentation (for contrast)",
        rel * mean,
        note=f"{100 * rel:.0f} % of mu_red",
    )
    rep.add(
        "max |fluid+particle momentum drift| along x (per time unit)",
        float(np.max(np.abs(drifts))),
    )
    write_csv(
        d / "points.csv",
        rows,
        comment=(
            f"seed Fig. 3: mu_red = 6 pi eta l_B v/(eE), Z = {Z}, eE = {FIELD}, n colloids in L^3; "
            f"errors: {BLOCKS}-block SE of the colloid-mean drift"
        ),
    )
    plot(rows, mean, mean_se, d)
    rep.save(d)


def plot(rows, mean, mean_se, d):
    fig, a = plt.subplots(figsize=(5.5, 4))
    x = np.array(rows["inv_L"])
    a.errorbar(
        x, rows["mu_red"], rows["mu_red_err"], fmt="o", label=f"field eE = {FIELD}"
    )
    for xi, yi, n in zip(x, rows["mu_red"], rows["colloids"]):
        a.annotate(
            f"{n}", (xi, yi), textcoords="offset points", xytext=(6, 6), fontsize=8
        )
    xx = np.linspace(0, x.max() * 1.1, 50)
    a.axhline(mean, color="C1", label="prediction: no 1/L effect (mean)")
    a.axhspan(mean - mean_se, mean + mean_se, color="C1", alpha=0.2)
    mu_inf = mean / (1 - 2.837 * ep.R_H * x.mean())
    a.plot(
        xx,
        mu_inf * (1 - 2.837 * ep.R_H * xx),
        "k--",
        alpha=0.5,
        label="1/L effect of eq. 53 (sedimentation), for contrast",
    )
    a.set_xlim(0, xx.max())
    a.set_ylim(bottom=0)
    a.set_xlabel("1/L")
    a.set_ylabel(r"$\mu_{red} = 6\pi\eta l_B \mu$")
    a.set_title(f"seed Fig. 3: Z = {Z}, numbers = colloids in the box")
    a.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(d / "figure.png", dpi=120)


if __name__ == "__main__":
    main()
