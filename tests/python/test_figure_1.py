"""Smoke test of examples/figures/figure_1.py (make figure-1): the QUICK=1 run (a raspberry in a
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

SCRIPT = Path(__file__).parents[2] / "examples" / "figures" / "figure_1.py"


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
    d = tmp_path / "figure-1"
    assert (d / "figure.png").stat().st_size > 10000
    data = np.genfromtxt(d / "points.csv", delimiter=",", names=True, comments="#")
    assert len(data) >= 2
    for name in data.dtype.names:
        col = data[name]
        assert np.isfinite(col[~np.isnan(col)]).all(), name
    summary = json.loads((d / "summary.json").read_text())
    assert summary["quick"] is True and summary["rows"]
    for row in summary["rows"]:
        assert np.isfinite(row["value"]), row
