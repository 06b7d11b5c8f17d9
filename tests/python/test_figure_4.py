"""Smoke test of examples/figures/figure_4.py (seed Fig. 4, make figure-4): the QUICK=1 run
(about a minute, LAMMPS + fix lb/fluct + pppm) writes the PNG, the CSV and summary.json with
finite numbers. A smoke test only: QUICK runs are far too short to resolve the mobility, so no
physics is asserted here (the full run's comparison is printed by the script and in README.md)."""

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

SCRIPT = Path(__file__).parents[2] / "examples" / "figures" / "figure_4.py"


def test_quick_run_writes_finite_results(tmp_path):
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
    d = tmp_path / "figure-4"
    assert (d / "figure.png").stat().st_size > 0
    lines = [
        x for x in (d / "points.csv").read_text().splitlines() if not x.startswith("#")
    ]
    names = lines[0].split(",")
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    assert data.shape[0] >= 2 and data.shape[1] == len(names)
    assert np.isfinite(data).all(), names
    summary = json.loads((d / "summary.json").read_text())
    assert summary["quick"] is True
    for row in summary["rows"]:
        assert np.isfinite(row["value"]), row
