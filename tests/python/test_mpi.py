"""A fluid split over MPI ranks through mpi4py (issue 14, phase 1): `Fluid(comm=...)` on 1, 2, 3
and 4 ranks (oversubscribed) and several decompositions runs bitwise as one process; Fluid +
Coupling too; bad input or an instability on one rank is reported by every rank alike, no hang;
a checkpoint saved on 2 ranks continues bitwise on 1 and 4.

Each case runs tests/python/_mpi_worker.py under the venv's `mpiexec` (the mpich wheel's, the
libmpi that mpi4py loads) with a timeout; the reference is the same set-up in this process,
without a communicator.
"""

import json
import os
import subprocess
import sys
from pathlib import Path

import fluctlb
import numpy as np
import pytest

HERE = Path(__file__).parent
sys.path.insert(0, str(HERE))
import _mpi_worker as worker

MPIEXEC = Path(sys.executable).parent / "mpiexec"


def mpirun(ranks, case, out, timeout=90):
    """Run the worker's `case` on `ranks` ranks; a hang fails the test (timeout)."""
    cmd = [str(MPIEXEC), "-n", str(ranks), sys.executable, str(HERE / "_mpi_worker.py")]
    r = subprocess.run(
        [*cmd, case, str(out)],
        check=False,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert r.returncode == 0, f"mpiexec -n {ranks} {case}:\n{r.stdout}\n{r.stderr}"


@pytest.fixture(scope="module")
def reference():
    f = worker.setup()
    f.step(worker.STEPS)
    totals = [f.total_mass(), *f.total_momentum(), f.kinetic_temperature()]
    return f.populations, np.array(totals)


def test_mpi4py_uses_the_mpich_wheel():
    code = "from mpi4py import MPI; print(MPI.Get_library_version())"
    r = subprocess.run(
        [str(MPIEXEC), "-n", "1", sys.executable, "-c", code],
        check=False,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "MPICH Version:      5.0.2" in r.stdout, r.stdout + r.stderr


@pytest.mark.parametrize("ranks", [1, 2, 3, 4])
def test_split_fluid_is_bitwise_one_process(ranks, reference, tmp_path):
    mpirun(ranks, "fluid", tmp_path)
    got = np.load(tmp_path / "fluid.npz")
    pops, totals = reference
    names = [k[5:] for k in got.files if k.startswith("pops_")]
    assert len(names) == len(worker.DECOMPOSITIONS[ranks])
    for name in names:
        assert np.array_equal(got[f"pops_{name}"], pops), f"{ranks} ranks, parts {name}"
        # Totals of the whole lattice: the same sums in another order, so equal to round-off
        # (~1e-16 relative per term over 1080 nodes; mass ~1e3, momentum ~1e-2 or 0).
        np.testing.assert_allclose(
            got[f"totals_{name}"], totals, rtol=1e-12, atol=1e-14
        )


@pytest.mark.parametrize("ranks", [1, 2, 4])
def test_coupling_on_split_fluid_is_bitwise_one_process(ranks, tmp_path):
    mpirun(ranks, "coupling", tmp_path)
    got = np.load(tmp_path / "coupling.npz")
    ids, forces, f = worker.coupled_run()
    assert np.array_equal(got["ids"], ids)
    assert np.any(forces != 0)
    assert np.array_equal(got["forces"], forces)
    assert np.array_equal(got["pops"], f.populations)


def test_checkpoint_saved_on_two_ranks_continues_on_one_and_four(tmp_path):
    # The collective save writes the file of the undivided fluid (global node order); loaded
    # on any rank count the run continues bitwise as one process that never stopped.
    f = worker.setup()
    f.step(worker.SAVE_AT + worker.MORE)
    mpirun(2, "save", tmp_path)
    for ranks in (1, 4):
        mpirun(ranks, "load", tmp_path)
        got = np.load(tmp_path / f"loaded{ranks}.npz")
        assert got["steps"] == worker.SAVE_AT
        assert np.array_equal(got["pops"], f.populations), f"loaded on {ranks} ranks"
    # And in this process without MPI, from the same file.
    g = worker.setup()
    g.load(tmp_path / "split.ckpt")
    g.step(worker.MORE)
    assert np.array_equal(g.populations, f.populations)


def test_failure_on_one_rank_is_reported_by_every_rank(tmp_path):
    ranks = 3
    mpirun(ranks, "failures", tmp_path, timeout=60)
    got = [
        json.loads((tmp_path / f"failures.{r}.json").read_text()) for r in range(ranks)
    ]
    whole = got[0].pop("unstable_whole")
    for r, g in enumerate(got):
        assert g == got[0], f"rank {r} differs from rank 0"
    g = got[0]
    assert g["mask"][0] == "ParameterError" and "shape [3, 3, 3]" in g["mask"][1]
    assert "face = top" in g["wall"][1]
    assert 'field = "speed"' in g["gather"][1]
    assert "decomposition = [2, 2, 2]" in g["decomposition"][1]
    assert "differ between ranks" in g["shape"][1]
    assert "native System runs on one rank" in g["system"][1]
    assert g["unstable"] == whole and "node (9, 7, 2)" in whole[1]
    assert g["steps_done"] == 1


def test_comm_and_decomposition_are_checked_without_mpi():
    with pytest.raises(fluctlb.ParameterError, match=r"decomposition = \[2, 1, 1\]"):
        fluctlb.Fluid((4, 4, 4), decomposition=(2, 1, 1))
    with pytest.raises(TypeError, match="mpi4py communicator"):
        fluctlb.Fluid((4, 4, 4), comm=object())
    f = fluctlb.Fluid((4, 5, 6), decomposition=(1, 1, 1))
    assert (f.local_shape, f.local_offset, f.decomposition) == (
        (4, 5, 6),
        (0, 0, 0),
        (1, 1, 1),
    )
    assert np.array_equal(f.gather("density"), f.density)
    assert f.transport_stats() is None
    with pytest.raises(fluctlb.ParameterError, match="root = 1"):
        f.gather("density", root=1)
