"""Smoke test of examples/figures/figure_2.py (make figure-2): the QUICK=1 run (a raspberry in a
small box, a few thousand steps) writes figure.png, points.csv and summary.json with finite
numbers. No physics is asserted: the QUICK statistics resolve nothing (the full run's
comparison is in README.md, "Reproducing the founding results")."""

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

SCRIPT = Path(__file__).parents[2] / "examples" / "figures" / "figure_2.py"


def test_quick_run_writes_finite_points(tmp_path):
    env = dict(os.environ, QUICK="1", FIGURES_OUT=str(tmp_path), OMP_NUM_THREADS="1")
    res = subprocess.run(
        [sys.executable, str(SCRIPT)],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    d = tmp_path / "figure-2"
    assert (d / "figure.png").stat().st_size > 10000
    lines = [
        x for x in (d / "points.csv").read_text().splitlines() if not x.startswith("#")
    ]
    names = lines[0].split(",")
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    assert len(data) >= 2 and data.shape[1] == len(names)
    for name, col in zip(names, data.T, strict=True):
        # nan only where a prediction is undefined (the tail at t = 0); never inf
        assert not np.isinf(col).any() and np.isfinite(col).sum() >= len(col) - 1, name
    summary = json.loads((d / "summary.json").read_text())
    assert summary["quick"] is True and summary["rows"]
    for row in summary["rows"]:
        assert np.isfinite(row["value"]), row
