"""fix lb/fluct on several LAMMPS MPI ranks (issue 14): the fluid split like LAMMPS's brick of
sub-domains. A WCA fluid with a FENE chain between z walls (`fix wall/reflect`, fluid walls
zlo zhi), tau/dt = 2, run by the wheel's `lmp` under its `mpiexec` (oversubscribed) on 1, 2 and
4 ranks and the processor grids `* * *`, `4 1 1`, `1 2 2`: the same fluid kT and total
momentum every thermo step and the same atom positions after 500 steps (two runs, so the
second run's setup finds the forces of atoms that changed rank), momentum along the periodic
x and y conserved; a restart written on 2 ranks continues on 1 and 4. What the split fluid
cannot follow is refused with a clear message.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from _hosts import import_or_skip, skip_unless

fl = import_or_skip("fluctlb.lammps")
VENV_BIN = Path(sys.executable).parent
LMP, MPIEXEC = VENV_BIN / "lmp", VENV_BIN / "mpiexec"
skip_unless(
    os.path.exists(os.path.join(fl.plugin_dir(), fl.PLUGIN_NAME)),
    "the LAMMPS plugin is not built (make plugin)",
)
skip_unless(LMP.exists() and MPIEXEC.exists(), "no lmp / mpiexec in the venv")

BOX, CHAIN = 8.0, 12

DATA = """WCA fluid and a FENE chain

{n} atoms
{nb} bonds
1 atom types
1 bond types

0 {box} xlo xhi
0 {box} ylo yhi
0 {box} zlo zhi

Masses

1 1.0

Atoms # bond

{atoms}

Velocities

{velocities}

Bonds

{bonds}
"""


def data_file(path):
    """A 12-bead chain along x through the centre and solvent beads on a 1.6 grid away from
    it; Maxwell velocities at kT = 1 with zero total momentum."""
    chain = [(2.0 + 0.485 * i, BOX / 2 + 0.84 * (i % 2), BOX / 2) for i in range(CHAIN)]
    grid = [
        (0.8 + 1.6 * i, 0.8 + 1.6 * j, 0.8 + 1.6 * k)
        for i in range(5)
        for j in range(5)
        for k in range(5)
    ]
    solvent = [
        g for g in grid if min(np.linalg.norm(np.subtract(g, c)) for c in chain) > 1.1
    ]
    x = chain + solvent
    n = len(x)
    v = np.random.default_rng(4).normal(0, 1, (n, 3))
    v -= v.mean(axis=0)
    mol = [1] * CHAIN + [2 + i for i in range(len(solvent))]
    atoms = "\n".join(
        f"{i + 1} {mol[i]} 1 {r[0]:.6f} {r[1]:.6f} {r[2]:.6f}" for i, r in enumerate(x)
    )
    vel = "\n".join(
        f"{i + 1} {float(u[0])!r} {float(u[1])!r} {float(u[2])!r}"
        for i, u in enumerate(v)
    )
    bonds = "\n".join(f"{i + 1} 1 {i + 1} {i + 2}" for i in range(CHAIN - 1))
    path.write_text(
        DATA.format(
            n=n, nb=CHAIN - 1, box=BOX, atoms=atoms, velocities=vel, bonds=bonds
        )
    )
    return n


FIXES = """fix nve all nve
fix lb all lb/fluct agrid 1.0 tau 0.02 density 1.0 viscosity 2.0 kT 1.0 friction 5.0 seed 7 wall zlo wall zhi
fix w all wall/reflect zlo EDGE zhi EDGE
thermo 25
thermo_style custom step f_lb[1] f_lb[5] f_lb[6] f_lb[7] f_lb[12] f_lb[13] f_lb[14]
thermo_modify format float %.17g norm no
"""


def script(data, grid, tail):
    return f"""
units lj
atom_style bond
boundary p p f
processors {grid}
read_data {data}
bond_style fene
bond_coeff 1 30.0 1.5 1.0 1.0
special_bonds fene
pair_style lj/cut 1.122462048309373
pair_modify shift yes
pair_coeff 1 1 1.0 1.0
neighbor 0.3 bin
comm_modify cutoff 2.0
timestep 0.01
{FIXES}{tail}
"""


def lmp(tmp_path, ranks, grid, tail, name, timeout=60, text=None):
    """`mpiexec -n ranks lmp` on the script (or on the input `text`); (return code, log
    text)."""
    data = tmp_path / "system.data"
    if not data.exists():
        data_file(data)
    inp = tmp_path / f"{name}.in"
    inp.write_text(text if text is not None else script(data, grid, tail))
    log = tmp_path / f"{name}.log"
    r = subprocess.run(
        [
            str(MPIEXEC),
            "-n",
            str(ranks),
            str(LMP),
            "-in",
            str(inp),
            "-log",
            str(log),
            "-screen",
            "none",
            "-nocite",
        ],
        check=False,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    text = log.read_text() if log.exists() else ""
    return r.returncode, text + r.stdout + r.stderr


def thermo(text):
    """The thermo rows (step, fluid kT, total px, py, pz, wall px, py, pz) of every run."""
    rows = []
    for block in re.findall(
        r"^\s*Step .*?\n(.*?)^Loop time", text, re.DOTALL | re.MULTILINE
    ):
        rows += [
            [float(v) for v in line.split()] for line in block.strip().splitlines()
        ]
    return np.array(rows)


RUN = """run 250
run 250
write_dump all custom pos.txt id x y z modify sort id format float %.17g
"""


def positions(tmp_path, name):
    lines = (tmp_path / "pos.txt").read_text().splitlines()
    start = (
        lines.index(next(line for line in lines if line.startswith("ITEM: ATOMS"))) + 1
    )
    a = np.array([[float(v) for v in line.split()] for line in lines[start:]])
    (tmp_path / "pos.txt").rename(tmp_path / f"{name}.pos")
    return a[np.argsort(a[:, 0]), 1:]


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The run on 1 rank and on 2 and 4 ranks with several processor grids."""
    tmp = tmp_path_factory.mktemp("lmp_mpi")
    out = {}
    for ranks, grid in [
        (1, "* * *"),
        (2, "* * *"),
        (4, "* * *"),
        (4, "4 1 1"),
        (4, "1 2 2"),
    ]:
        name = f"n{ranks}_" + grid.replace("*", "a").replace(" ", "")
        rc, text = lmp(tmp, ranks, grid, RUN, name)
        assert rc == 0, f"{ranks} ranks, processors {grid}:\n{text[-3000:]}"
        out[(ranks, grid)] = (thermo(text), positions(tmp, name), text)
    return out


def test_runs_on_the_requested_grids(runs):
    for (ranks, grid), (_, _, text) in runs.items():
        got = [
            int(v)
            for v in re.search(
                r"(\d+) by (\d+) by (\d+) MPI processor grid", text
            ).groups()
        ]
        assert np.prod(got) == ranks
        if "*" not in grid:
            assert got == [int(v) for v in grid.split()]


@pytest.mark.parametrize(
    "case", [(2, "* * *"), (4, "* * *"), (4, "4 1 1"), (4, "1 2 2")]
)
def test_same_fluid_and_atoms_on_any_rank_count(runs, case):
    """Fluid kT (1e-12) and total and wall momentum (1e-10, of magnitude up to ~60) equal to
    round-off every thermo step (wall z momentum 1e-8); positions after 500 steps within 1e-9
    sigma. The coupling is
    bitwise that of one rank for the same atoms; LAMMPS's own pair and bond sums change order
    with the ranks (last bits), which the chaotic dynamics amplify: measured at most 1.5e-12
    in momentum and 1e-12 in kT after 500 steps."""
    t1, x1, _ = runs[(1, "* * *")]
    tk, xk, _ = runs[case]
    assert t1.shape == tk.shape and len(t1) == 22  # 2 runs x 11 thermo rows
    assert np.array_equal(t1[:, 0], tk[:, 0])
    assert np.abs(tk[:, 1] - t1[:, 1]).max() < 1e-12
    assert np.abs(tk[:, 2:7] - t1[:, 2:7]).max() < 1e-10
    # The walls' z momentum sums the normal bounce-back of every wall node and step (~1e6
    # terms of either sign, summed per rank, then over ranks): round-off ~1e-16 * 1e6.
    assert np.abs(tk[:, 7] - t1[:, 7]).max() < 1e-8
    assert np.abs(xk - x1).max() < 1e-9


@pytest.mark.parametrize(
    "case", [(1, "* * *"), (2, "* * *"), (4, "* * *"), (4, "4 1 1"), (4, "1 2 2")]
)
def test_momentum_conserved_on_every_rank_count(runs, case):
    """Fluid + atoms + walls momentum along x and y constant to 1e-10 (against sqrt(N m kT) ~ 11
    and wall momenta up to ~60); along z fix wall/reflect flips atom velocities, untracked."""
    t, _, _ = runs[case]
    conserved = t[:, 2:4] + t[:, 5:7]
    assert np.abs(t[-1, 5:7]).max() > 1.0  # the walls did take momentum
    assert np.abs(conserved - conserved[0]).max() < 1e-10
    # The fluid is warm: its kT within 5 SE of 1 (512 nodes, one snapshot SE sqrt(2/1536)).
    assert abs(t[-1, 1] - 1.0) < 5 * np.sqrt(2 / 1536)


RESTART_RUN = """run 250
write_restart r.bin
run 250
write_dump all custom pos.txt id x y z modify sort id format float %.17g
"""


def restart_script(grid):
    """The run of `script` continued from r.bin: the fix of the same ID restores its state."""
    return f"""
processors {grid}
read_restart r.bin
neighbor 0.3 bin
comm_modify cutoff 2.0
{FIXES}run 250
write_dump all custom pos.txt id x y z modify sort id format float %.17g
"""


def test_restart_written_on_two_ranks_continues_on_one_and_four(tmp_path):
    """write_restart on 2 ranks (the engine gathers the whole fluid and every atom's last
    coupling force), read_restart on 1 and on 4 ranks: the continuation is the uninterrupted
    run's, to the round-off that differing rank counts give (as in the runs above: LAMMPS's
    pair sums change order; measured ~1e-12 after 500 steps): fluid kT 1e-12, momenta 1e-10,
    positions 1e-9 sigma."""
    rc, text = lmp(tmp_path, 2, "* * *", RESTART_RUN, "written")
    assert rc == 0, text[-3000:]
    want_t, want_x = thermo(text)[-11:], positions(tmp_path, "written")
    for ranks in (1, 4):
        name = f"read{ranks}"
        rc, text = lmp(tmp_path, ranks, None, None, name, text=restart_script("* * *"))
        assert rc == 0, f"read on {ranks} ranks:\n{text[-3000:]}"
        got_t, got_x = thermo(text), positions(tmp_path, name)
        assert np.array_equal(got_t[:, 0], want_t[:, 0])
        assert np.abs(got_t[:, 1] - want_t[:, 1]).max() < 1e-12, ranks
        assert np.abs(got_t[:, 2:7] - want_t[:, 2:7]).max() < 1e-10, ranks
        assert np.abs(got_x - want_x).max() < 1e-9, ranks


@pytest.mark.parametrize(
    "tail, message",
    [
        ("comm_style tiled\nrun 10", "needs comm_style brick"),
        ("run 10\nbalance 1.0 x 0.4\nrun 10", "sub-domains changed"),
        ("fix b all balance 5 1.0 shift x 5 1.0\nrun 20", "sub-domains changed"),
    ],
)
def test_refused_on_several_ranks(tmp_path, tail, message):
    """What the fluid, split once like the sub-domains, cannot follow: a clear error on every
    rank, no hang (timeout)."""
    rc, text = lmp(tmp_path, 2, "2 1 1", tail, "refused", timeout=30)
    assert rc != 0
    assert message in text, text[-2000:]


UNSTABLE_WORKER = """
import sys
import fluctlb.lammps as fl
from mpi4py import MPI

rank = MPI.COMM_WORLD.Get_rank()
lmp = fl.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])
try:
    lmp.commands_string(open(sys.argv[1]).read())
    msg = "no error"
except Exception as e:
    msg = str(e)
open(f"rank{rank}.txt", "w").write(msg)
lmp.close()
"""


def test_instability_inside_one_rank_stops_every_rank_alike(tmp_path):
    """An LB instability that starts in rank 1's sub-domain only: the row of solvent atoms at
    x = 5.6, z = 7.2 (inside rank 1's half of the x-split 2 1 1 brick, away from the chain)
    kicked along y, so that they stay in that half and never meet, to 1000 sigma/tau: the
    nodes they drag pass the lattice speed of sound c_s = agrid/(tau sqrt 3) = 29 sigma/tau in
    the first LB step. Every rank stops in the same
    step with the same message, which names a node of rank 1 (x >= 4), and nothing hangs
    (timeout)."""
    data = tmp_path / "system.data"
    data_file(data)
    tail = (
        f"region hot block 5 7 0 8 6 8\ngroup inside region hot\ngroup chain id 1:{CHAIN}\n"
        "group hot subtract inside chain\nvelocity hot set 0 1000 0\nrun 200"
    )
    (tmp_path / "unstable.in").write_text(script(data, "2 1 1", tail))
    (tmp_path / "worker.py").write_text(UNSTABLE_WORKER)
    r = subprocess.run(
        [str(MPIEXEC), "-n", "2", sys.executable, "worker.py", "unstable.in"],
        check=False,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "OMP_NUM_THREADS": "1"},
    )
    assert r.returncode == 0, r.stdout + r.stderr
    msgs = [(tmp_path / f"rank{k}.txt").read_text() for k in range(2)]
    assert msgs[0] == msgs[1], msgs
    assert "LB step" in msgs[0], msgs[0]
    node = re.search(r"node \((\d+), (\d+), (\d+)\)", msgs[0])
    assert node and int(node.group(1)) >= 4, msgs[0]
