"""Smoke test of examples/lammps/raspberry_temperature.py (issue 11, item 3): the quick mode runs a
sparse and a dense rigid raspberry through fix rigid + fix lb/fluct and reports finite
temperatures and node loads. A smoke test only: 3000 steps resolve kT to about 5 %, so no
physics is checked here (the measured table is in README.md and docs/physics.md)."""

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

SCRIPT = Path(__file__).parents[2] / "examples" / "lammps" / "raspberry_temperature.py"


def test_quick_mode_gives_finite_numbers(tmp_path):
    out = tmp_path / "r.json"
    res = subprocess.run(
        [sys.executable, str(SCRIPT), "--quick", "--json", str(out)],
        check=False,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert res.returncode == 0, res.stdout + res.stderr
    rows = json.loads(out.read_text())
    assert [r["nodes"] for r in rows] == [25, 241]
    for r in rows:
        for k in ("kt_trans", "kt_rot", "kt_fluid"):
            mean, se = r[k]
            assert np.isfinite(mean) and np.isfinite(se) and se > 0, (k, r)
            assert 0.5 < mean < 1.5, (k, r)
        assert 0 < r["load_mean"] <= r["load_max"] < 2
    # the node load grows with the bead density at the same per-bead friction
    assert rows[1]["load_max"] > 4 * rows[0]["load_max"]
