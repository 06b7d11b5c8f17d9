"""Smoke tests of the founding text's figures (issue 15; make figure-1 ... figure-4,
figure-zimm): each script's QUICK=1 run (a small system, about a minute) writes figure.png,
points.csv and summary.json with finite numbers. No physics is asserted: QUICK statistics resolve
nothing (the full runs' comparison with the predictions is in README.md, "Reproducing the founding
results")."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _hosts import import_or_skip, skip_unless

fl = import_or_skip("fluctlb.lammps")
skip_unless(
    os.path.exists(os.path.join(fl.plugin_dir(), fl.PLUGIN_NAME)),
    "the LAMMPS plugin is not built (make plugin)",
)

FIGURES = Path(__file__).parents[2] / "examples" / "figures"


def quick_run(tmp_path, name):
    """Run figure_<name>.py with QUICK=1 into tmp_path; its (CSV column names, points, summary)."""
    env = dict(os.environ, QUICK="1", FIGURES_OUT=str(tmp_path), OMP_NUM_THREADS="1")
    res = subprocess.run(
        [sys.executable, str(FIGURES / f"figure_{name}.py")],
        check=False,
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    d = tmp_path / f"figure-{name}"
    assert (d / "figure.png").stat().st_size > 10000
    lines = [
        x for x in (d / "points.csv").read_text().splitlines() if not x.startswith("#")
    ]
    names = lines[0].split(",")
    data = np.loadtxt(lines[1:], delimiter=",", ndmin=2)
    assert len(data) >= 2 and data.shape[1] == len(names)
    summary = json.loads((d / "summary.json").read_text())
    assert summary["quick"] is True and summary["rows"]
    for row in summary["rows"]:
        assert np.isfinite(row["value"]), row
    return names, data


@pytest.mark.parametrize("name", ["1", "2", "3", "4"])
def test_quick_run_writes_finite_points(tmp_path, name):
    names, data = quick_run(tmp_path, name)
    for n, col in zip(names, data.T, strict=True):
        # nan only where a prediction is undefined (Fig. 1: the tail at t = 0); never inf
        assert not np.isinf(col).any() and np.isfinite(col).sum() >= len(col) - 1, n


def test_quick_zimm_has_both_fluids_and_positive_d(tmp_path):
    names, data = quick_run(tmp_path, "zimm")
    # two fluids (weak and strong hydrodynamic interaction) x N = 10, 20, 30
    assert data.shape[0] == 6 and np.isfinite(data).all()
    for col in ("D_lb", "D_langevin", "D_kirkwood", "D_rouse"):
        assert (data[:, names.index(col)] > 0).all(), col
