"""Log-log plot of the tracer VACF written by `fluctlb run examples/tracers.toml` (vacf.csv),
with the hydrodynamic long-time tail (kT/12rho)[pi (D + nu) t]^(-3/2) (D09 Fig. 1)."""

import sys
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def main(out: Path) -> None:
    d = np.genfromtxt(out / "vacf.csv", delimiter=",", names=True)
    lag, c, se, tail = d["lag"], d["vacf"], d["stderr"], d["tail_theory"]
    keep = lag > 0
    fig, ax = plt.subplots(figsize=(6, 4.5))
    pos = keep & (c > 0)
    ax.errorbar(
        lag[pos], c[pos], yerr=se[pos], fmt="o", ms=3, label="tracer VACF per component"
    )
    ax.plot(lag[keep], tail[keep], "k--", label=r"$(k_BT/12\rho)[\pi(D+\nu)t]^{-3/2}$")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("t (MD time)")
    ax.set_ylabel(r"$\langle v_\alpha(t) v_\alpha(0)\rangle$")
    ax.set_ylim(max(1e-4 * c[0], 1e-12), 2 * c[0])
    ax.set_xlim(0.8, min(lag.max(), 300.0))
    ax.legend()
    ax.set_title("fluctlb: tracers in a fluctuating LB fluid")
    fig.tight_layout()
    fig.savefig(out / "vacf.png", dpi=120)
    print(f"wrote {out / 'vacf.png'}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "out/flagship"))
