"""Seed Fig. 4: reduced electrophoretic mobility mu_red = 6 pi eta l_B mu (seed eqs. 55-57) of a
single charged raspberry colloid with its Z counterions, against Z, from the field response at
eE = 0.1 and 0.2 and from the Green-Kubo integral at zero field (seed eq. 58).

    make figure-4            # full run
    make figure-4 QUICK=1    # smoke run, about a minute (numbers printed, not asserted)

The model and its parameters: electrophoresis.py (l_B = 1.3 sigma, eta = 1, R = 2, 50 surface
beads, box 16^3). Field runs: colloid drift v_x after a relaxation, mu = v/(eE), 10 block means.
Green-Kubo: kT mu = (1/3) int_0^t_c <J(0) . v_0(t)> dt, J = sum_i z_i v_i, the running integral
from 10 blocks (each its own correlation), read at the cut-off t_c = CUTOFF (its plateau: the
plot shows the running integral). Prediction (Duenweg et al. JPCM 20, 404214 (2008)): the field
values at small eE equal the Green-Kubo value (linear response); mu_red rises with Z and
saturates below the bare value Z D_0/kT (counterion condensation); at eE = 0.2 the response may
be nonlinear (larger than linear, charge-cloud stripping).
"""

import matplotlib

matplotlib.use("Agg")
import electrophoresis as ep
import matplotlib.pyplot as plt
import numpy as np
from common import Report, outdir, quick, write_csv

BOX = 16
FIELDS = (0.1, 0.2)
# CUTOFF: the Green-Kubo cut-off t_c (time units), on the plateau of the running integral
if quick():
    ZS, STEPS, GK_STEPS, EQUIL, CUTOFF = (5, 20), 8000, 12000, 2000, 4.0
else:
    ZS, STEPS, GK_STEPS, EQUIL, CUTOFF = (5, 10, 20, 40), 160000, 300000, 10000, 20.0
BLOCKS = 10


def main():
    rep = Report("figure-4")
    d = outdir("figure-4")
    print(
        f"box {BOX}^3, l_B = {ep.L_B}, eta = {ep.ETA}, R = {ep.RADIUS}, {ep.N_SURF} surface "
        f"beads, phi = {ep.volume_fraction(1, BOX):.4f}; field runs {STEPS} steps, GK {GK_STEPS} "
        f"steps after {EQUIL}; t_c = {CUTOFF}",
        flush=True,
    )
    rows = {k: [] for k in ("Z", "gk", "gk_err", "bare", "bare_err")}
    for e in FIELDS:
        rows[f"field_{e}"], rows[f"field_{e}_err"] = [], []
    curves, drifts = {}, []
    for i, z in enumerate(ZS):
        rows["Z"].append(z)
        r = ep.run(BOX, 1, z, 0.0, GK_STEPS, EQUIL, seed=11 + i)
        t, gk, gk_se, self_, self_se = ep.green_kubo(r, 2 * CUTOFF, BLOCKS)
        k = round(CUTOFF / (t[1] - t[0]))
        curves[z] = (t, ep.mu_red(gk), ep.mu_red(gk_se))
        mu, mu_se = ep.mu_red(gk[k]), ep.mu_red(gk_se[k])
        bare, bare_se = ep.mu_red(z * self_[k]), ep.mu_red(z * self_se[k])
        rows["gk"].append(mu), rows["gk_err"].append(mu_se)
        rows["bare"].append(bare), rows["bare_err"].append(bare_se)
        drifts.append(ep.momentum_drift(r)[0][0])
        rep.add(f"Z={z} GK mu_red", mu, mu_se, note=f"{r['seconds']:.0f} s")
        rep.add(f"Z={z} bare Z D_0 mu_red (no ions)", bare, bare_se)
        for e in FIELDS:
            r = ep.run(BOX, 1, z, e, STEPS, EQUIL, seed=21 + i + int(100 * e))
            v, v_se = ep.drift(r, BLOCKS)
            m, m_se = ep.mu_red(v / e), ep.mu_red(v_se / e)
            rows[f"field_{e}"].append(m), rows[f"field_{e}_err"].append(m_se)
            drifts.append(ep.momentum_drift(r)[0][0])
            rep.add(
                f"Z={z} eE={e} mu_red",
                m,
                m_se,
                predicted=mu,
                note=f"GK; {(m - mu) / np.hypot(m_se, mu_se):+.1f} sigma; {r['seconds']:.0f} s",
            )
    rep.add(
        "max |fluid+particle momentum drift| along x (per time unit)",
        float(np.max(np.abs(drifts))),
    )
    write_csv(
        d / "points.csv",
        rows,
        comment=(
            "seed Fig. 4: mu_red = 6 pi eta l_B v/(eE) against Z; gk = Green-Kubo (eq. 58) at "
            f"t_c = {CUTOFF}; bare = Z D_0 (no ion correlation); errors: {BLOCKS}-block SE"
        ),
    )
    t = next(iter(curves.values()))[0]
    running = {"t": t}
    for z, (_, m, se) in curves.items():
        running[f"gk_Z{z}"], running[f"gk_Z{z}_err"] = m, se
    write_csv(
        d / "gk_running.csv",
        running,
        comment="running Green-Kubo mu_red against the cut-off t (10-block mean and SE)",
    )
    plot(rows, curves, d)
    rep.save(d)


def plot(rows, curves, d):
    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    z = np.array(rows["Z"])
    a.errorbar(z, rows["gk"], rows["gk_err"], fmt="o-", label="Green-Kubo (eq. 58)")
    for e, m in zip(FIELDS, ("s", "^")):
        a.errorbar(
            z + 0.5 * (e - 0.15) * 10,
            rows[f"field_{e}"],
            rows[f"field_{e}_err"],
            fmt=m,
            label=f"field eE = {e}",
        )
    a.errorbar(
        z,
        rows["bare"],
        rows["bare_err"],
        fmt="k--",
        alpha=0.5,
        label="Z D$_0$ (no ions)",
    )
    a.set_xlabel("Z")
    a.set_ylabel(r"$\mu_{red} = 6\pi\eta l_B \mu$")
    a.set_ylim(bottom=0)
    a.legend(fontsize=8)
    a.set_title("seed Fig. 4: mobility vs colloid charge")
    for zz, (t, m, se) in curves.items():
        b.plot(t, m, label=f"Z = {zz}")
        b.fill_between(t, m - se, m + se, alpha=0.2)
    b.axvline(CUTOFF, color="k", ls=":", label="cut-off")
    b.set_xlabel("t (cut-off of the integral)")
    b.set_ylabel(r"running Green-Kubo $\mu_{red}$")
    b.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(d / "figure.png", dpi=120)


if __name__ == "__main__":
    main()
