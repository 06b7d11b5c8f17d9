"""Fig. 1 of the seed (Lobaskin & Dünweg, NJP 6, 54 (2004)): the normalised velocity
autocorrelation function of a raspberry colloid's centre of mass in thermal equilibrium, and the
deterministic decay V(t)/V(0) of the same colloid kicked at t = 0 in a fluid at rest with kT = 0
(fluid and particles); linear response says the two coincide.

The colloid: examples/figures/raspberry.py (113 beads on a shell of radius 3 a, rigid, coupled by
fix lb/fluct; nu tau/a^2 = 0.1, tau = dt = 0.01, kT = 1, M_b = 54.2 the beads' mass).

Normalisation of the tail. The long-time tail of one Cartesian component is
<V_x(t)V_x(0)> = (2/3)(kT/rho)[4 pi (D + nu) t]^(-3/2) = (kT/12 rho)[pi (D + nu) t]^(-3/2)
(the transverse 2/3 of the momentum diffusing away, Alder & Wainwright); the VACF of the seed is
<V(t).V(0)>/<V.V>(0) with <V.V>(0) = 3 kT/M_b (equipartition of the beads' centre of mass; the
fluid inside the shell is not part of M_b), so the normalised tail is
(M_b/12 rho)[pi (D + nu) t]^(-3/2). In a periodic box of side L the momentum spreads over the
discrete modes k = 2 pi n/L, n != 0 (total momentum is conserved, so k = 0 is missing):
C(t)/C(0) = (2/3)(M_b/rho L^3) sum_{k != 0} exp(-(D + nu) k^2 t), which is the tail for
t << t_L = L^2/(4 pi^2 nu) and decays as exp(-t/t_L) after it: the finite-box cut-off. Exact
equipartition with zero total momentum gives <V.V>(0) = (3 kT/M_b)(1 - M_b/(M_b + rho L^3)).

The kick gives the whole system the momentum M_b V0 (the body then drifts with the fluid at
f V0, f = M_b/(M_b + rho L^3)), while the equilibrium ensemble has zero total momentum: the
kicked curve is shown in the centre-of-mass frame, (V(t)/V0 - f)/(1 - f).

Runs: equilibrium in an L_EQ^3 box (VACF over every time origin; errors from 10 block means),
kicks at kT = 0 with the thermal speed sqrt(3 kT/M_b) and a tenth of it (linearity) in the same
box, and one in a box twice as large (the tail before its later cut-off).

    .venv/bin/python examples/figures/figure_1.py            # full run
    QUICK=1 .venv/bin/python examples/figures/figure_1.py    # smoke run, about a minute
"""

import os
import sys

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

sys.path.insert(0, os.path.dirname(__file__))
import common
import raspberry as rb

if common.quick():
    L_EQ, L_BIG, STEPS, BLOCKS = 16, 24, 20000, 5
else:
    L_EQ, L_BIG, STEPS, BLOCKS = 24, 48, 150000, 10


def finite_box(t, box, d):
    """C(t)/C(0) of the periodic box: (2/3)(M_b/rho L^3) sum_{k != 0} exp(-(D + nu) k^2 t)."""
    n = np.fft.fftfreq(box, 1.0 / box)
    k2 = (2 * np.pi / box) ** 2 * (n[:, None, None] ** 2 + n[None, :, None] ** 2 + n**2)
    k2 = np.sort(k2.ravel())[1:]  # without k = 0
    s = np.array([np.exp(-(d + rb.NU) * k2 * tt).sum() for tt in np.atleast_1d(t)])
    return 2.0 / 3.0 * rb.body_mass() / (rb.RHO * box**3) * s


def infinite_tail(t, d):
    """(M_b/12 rho)[pi (D + nu) t]^(-3/2): the normalised long-time tail."""
    return rb.body_mass() / (12 * rb.RHO) * (np.pi * (d + rb.NU) * t) ** -1.5


def log_bins(lags):
    """Lag windows [lo, hi) growing by ~12 % from lag 1 (lag 0 alone first)."""
    edges = np.unique(np.round(np.geomspace(1, lags, 80)).astype(int))
    return [(0, 1)] + list(zip(edges[:-1], edges[1:], strict=True))


def binned(c, bins):
    return np.array([c[lo:hi].mean() for lo, hi in bins])


def main():
    rep = common.Report("figure-1")
    out = common.outdir("figure-1")
    m_b = rb.body_mass()
    load = rb.load_at_start(L_EQ)
    print(
        f"raspberry: {rb.beads()[0]} beads, R_shell = {rb.R_SHELL} a, M_b = {m_b:.1f}, max node "
        f"load {load[0]:.3f}; nu tau/a^2 = {rb.NU * rb.TAU}, tau = dt = {rb.DT}, kT = {rb.KT}; "
        f"equilibrium L = {L_EQ}, {STEPS} steps; kicks in L = {L_EQ} and {L_BIG}",
        flush=True,
    )
    lags = int(4 * rb.shear_time(L_EQ) / rb.DT) + 1
    bins = log_bins(lags)
    tb = np.array([rb.DT * 0.5 * (lo + hi - 1) for lo, hi in bins])  # window centres

    # equilibrium: per-block VACF (3 components summed), binned, normalised by the mean C(0)
    equil = max(2000, int(20 * rb.shear_time(L_EQ) / rb.DT))
    d = rb.run(L_EQ, STEPS, kt=rb.KT, seed=5, equil=1000 if common.quick() else equil)
    blocks = np.array(
        [
            binned(common.autocorrelation(b[:, 0:3], lags), bins)
            for b in np.array_split(d, BLOCKS)
        ]
    )
    c_mean, c_err = common.block_mean(blocks, BLOCKS)
    c0 = c_mean[0]
    eq, eq_err = c_mean / c0, c_err / c0
    full = common.autocorrelation(d[:, 0:3], lags)
    d_s = np.trapezoid(full) * rb.DT / 3  # eq. 52, for D + nu
    rep.add("D_S (eq. 52, this box)", d_s, note=f"L = {L_EQ}; D + nu uses it")
    mom = 1 - m_b / (m_b + rb.RHO * L_EQ**3)
    rep.add(
        "C(0) M_b/(3 kT)",
        c0 * m_b / (3 * rb.KT),
        c_err[0] * m_b / (3 * rb.KT),
        mom,
        "equipartition, zero total momentum",
    )

    # kicks: V(t).V(0)/V(0)^2 at kT = 0
    v_th = np.sqrt(3 * rb.KT / m_b)
    kicks = {}
    for name, box, v0 in (
        ("kick", L_EQ, v_th),
        ("kick/10", L_EQ, 0.1 * v_th),
        (f"kick L={L_BIG}", L_BIG, v_th),
    ):
        n = int(4 * rb.shear_time(box) / rb.DT) + 1
        k = rb.run(box, n - 1, kt=0.0, kick=(v0, 0.0, 0.0))
        # The kick gives the system the momentum M_b V0, which ends as a uniform drift
        # f V0, f = M_b/(M_b + rho L^3); the equilibrium ensemble has zero total momentum, so
        # the linear response is the kick seen from the centre-of-mass frame (Galilean shift).
        f = m_b / (m_b + rb.RHO * box**3)
        kicks[name] = (k[:, 0] / v0 - f) / (1 - f)
    kb = binned(kicks["kick"], bins)
    kb10 = binned(kicks["kick/10"], bins)
    rep.add(
        "kick linearity: max |V/V0 - (V/V0 at V0/10)|",
        np.abs(kicks["kick"] - kicks["kick/10"]).max(),
        note=f"V0 = {v_th:.3f} (thermal) and {0.1 * v_th:.4f}",
    )

    # linear response: equilibrium against kick, bin by bin, within the block errors
    z = (eq - kb) / eq_err
    ok = tb > 0
    rep.add(
        "equilibrium - kick: chi^2 per bin",
        float(np.mean(z[ok] ** 2)),
        predicted=1.0,
        note=f"{ok.sum()} log bins to 4 t_L; max |z| = {np.abs(z[ok]).max():.2f}",
    )

    # tail against the prediction, in windows after the fluid inside the shell has joined
    t_start = rb.R_SHELL**2 / rb.NU  # momentum has crossed the shell
    for name, box, t, c, e in (
        ("equilibrium", L_EQ, tb, eq, eq_err),
        ("kick", L_EQ, tb, kb, None),
        (f"kick L={L_BIG}", L_BIG, rb.DT * np.arange(len(kicks[f"kick L={L_BIG}"])),
         kicks[f"kick L={L_BIG}"], None),
    ):  # fmt: skip
        tl = rb.shear_time(box)
        win = np.flatnonzero((t >= t_start) & (t <= 2 * tl))
        win = win[:: max(1, len(win) // 200)]  # the lattice sum is costly at L = 64
        pred = finite_box(t[win], box, d_s)
        if e is None:
            ratio, err = np.mean(c[win] / pred), None
        else:
            w = pred**2 / e[win] ** 2
            ratio = np.sum(w * c[win] / pred) / w.sum()
            err = 1 / np.sqrt(w.sum())
        rep.add(
            f"tail / finite-box prediction, {name}",
            ratio,
            err,
            1.0,
            f"mean over t = {t_start:.2f} .. {2 * tl:.2f} (R_shell^2/nu .. 2 t_L)",
        )
    big = kicks[f"kick L={L_BIG}"]
    tt = rb.DT * np.arange(len(big))
    win = (tt >= t_start) & (tt <= max(0.3 * rb.shear_time(L_BIG), 3 * t_start))
    slope = np.polyfit(np.log(tt[win]), np.log(big[win]), 1)[0]
    rep.add(
        f"log-log slope, kick L={L_BIG}",
        slope,
        predicted=-1.5,
        note="t_start .. 0.3 t_L",
    )

    # the tail well after the shell's fluid has joined (3 R_shell^2/nu) and before the cut-off
    win = np.flatnonzero((tt >= 3 * t_start) & (tt <= rb.shear_time(L_BIG)))[::10]
    if len(win):
        rep.add(
            f"tail / finite-box prediction, kick L={L_BIG}, late window",
            np.mean(big[win] / finite_box(tt[win], L_BIG, d_s)),
            predicted=1.0,
            note=f"t = {3 * t_start:.2f} .. {rb.shear_time(L_BIG):.2f} (3 R_shell^2/nu .. t_L)",
        )
    bins_big = log_bins(len(big))
    common.write_csv(
        out / "kick_big.csv",
        {
            "t": [rb.DT * 0.5 * (lo + hi - 1) for lo, hi in bins_big],
            "kick": binned(big, bins_big),
            "finite_box": finite_box(
                [rb.DT * 0.5 * (lo + hi - 1) for lo, hi in bins_big], L_BIG, d_s
            ),
        },
        comment=f"figure-1: kicked decay V(t)/V(0) (centre-of-mass frame) at L = {L_BIG}, log bins",
    )

    tail_inf = infinite_tail(tb[1:], d_s)
    common.write_csv(
        out / "points.csv",
        {
            "t": tb,
            "vacf_eq": eq,
            "vacf_eq_err": eq_err,
            "kick": kb,
            "kick_small": kb10,
            "tail_infinite": np.concatenate([[np.nan], tail_inf]),
            "finite_box": finite_box(tb, L_EQ, d_s),
        },
        comment=(
            f"figure-1: normalised VACF of the raspberry (L = {L_EQ}, {STEPS} steps, errors from "
            f"{BLOCKS} block means, log bins of lags) and the kicked decay V(t)/V(0) at kT = 0\n"
            f"tail_infinite = (M_b/12 rho)[pi (D+nu) t]^-1.5, M_b = {m_b:.3f}, D = {d_s:.5g}, "
            f"nu = {rb.NU}; finite_box = (2/3)(M_b/rho L^3) sum_(k!=0) exp(-(D+nu) k^2 t)"
        ),
    )

    fig, ax = plt.subplots(figsize=(5.5, 4.2))
    pos = eq > 0
    ax.errorbar(tb[pos], eq[pos], eq_err[pos], fmt="o", ms=3, color="C0", lw=0.8,
                label=f"equilibrium, L = {L_EQ}")  # fmt: skip
    t1 = rb.DT * np.arange(len(kicks["kick"]))
    ax.plot(t1[1:], kicks["kick"][1:], "-", color="C1", label=f"kick, L = {L_EQ}")
    ax.plot(t1[1:], kicks["kick/10"][1:], ":", color="k", lw=1, label="kick / 10")
    ax.plot(tt[1:], big[1:], "-", color="C2", label=f"kick, L = {L_BIG}")
    tl = np.geomspace(0.1, tt[-1], 60)
    ax.plot(tl, infinite_tail(tl, d_s), "--", color="0.3",
            label=r"$\frac{M_b}{12\rho}[\pi(D+\nu)t]^{-3/2}$")  # fmt: skip
    for box, col in ((L_EQ, "C1"), (L_BIG, "C2")):
        tf = np.geomspace(0.1, 4 * rb.shear_time(box), 50)
        ax.plot(tf, finite_box(tf, box, d_s), "-.", color=col, lw=0.8)
        ax.axvline(rb.shear_time(box), color=col, lw=0.5, ls=":")
    ax.plot([], [], "-.", color="0.5", lw=0.8, label=r"periodic box $\sum_{k\neq0}$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_ylim(1e-4, 1.3)
    ax.set_xlim(rb.DT * 0.8, tt[-1])
    ax.set_xlabel(r"$t$  (LJ time; $\tau$ = 0.01)")
    ax.set_ylabel(
        r"$\langle V(t)\cdot V(0)\rangle / \langle V^2\rangle$,   $V(t)/V(0)$"
    )
    ax.set_title(
        "raspberry VACF (dotted verticals: $t_L = L^2/4\\pi^2\\nu$)", fontsize=9
    )
    ax.legend(fontsize=7, loc="lower left")
    fig.tight_layout()
    fig.savefig(out / "figure.png", dpi=150)
    rep.save(out)
    return 0 if np.isfinite(eq).all() and np.isfinite(kb).all() else 1


if __name__ == "__main__":
    sys.exit(main())
