"""Smoke test of examples/figures/figure_zimm.py (make figure-zimm, issue 15): QUICK=1 runs short
chains (N = 10, 20, 30, two each) in 16³ LB boxes of two fluids (weak and strong hydrodynamic
interaction) and with fix langevin, and must write the PNG, the CSV and summary.json with finite
numbers. No physics is asserted: the quick run's few hundred τ resolve D to about 10-20 % (the
full run's numbers are in README.md)."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
from _hosts import import_or_skip, skip_unless

fl = import_or_skip("fluctlb.lammps")
skip_unless(
    os.path.exists(os.path.join(fl.plugin_dir(), fl.PLUGIN_NAME)),
    "the LAMMPS plugin is not built (make plugin)",
)

SCRIPT = Path(__file__).parents[2] / "examples" / "figures" / "figure_zimm.py"


def test_quick_run_writes_finite_results(tmp_path):
    env = dict(os.environ, QUICK="1", FIGURES_OUT=str(tmp_path), OMP_NUM_THREADS="1")
    res = subprocess.run(
        [sys.executable, str(SCRIPT)],
        env=env,
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    d = tmp_path / "figure-zimm"
    assert (d / "figure.png").stat().st_size > 0
    lines = [
        ln
        for ln in (d / "points.csv").read_text().splitlines()
        if not ln.startswith("#")
    ]
    names = lines[0].split(",")
    pts = np.array([[float(v) for v in ln.split(",")] for ln in lines[1:]])
    assert pts.shape == (
        6,
        len(names),
    )  # two fluids (weak and strong HI) x N = 10, 20, 30
    assert np.all(np.isfinite(pts))
    for col in ("D_lb", "D_langevin", "D_kirkwood", "D_rouse"):
        assert np.all(pts[:, names.index(col)] > 0), col
    summary = json.loads((d / "summary.json").read_text())
    assert summary["quick"] is True
    for row in summary["rows"]:
        assert np.isfinite(row["value"]), row
