"""fix lb/fluct in the pip LAMMPS (lammps[mpi]==2025.7.22.4.0) with the plugin of `make plugin`:
same trajectory as the native MD, momentum conservation, temperature, a FENE polymer, errors."""

import os
import re
import subprocess
import sys
from pathlib import Path

import fluctlb
import numpy as np
import pytest
from _hosts import import_or_skip, skip_unless

fl = import_or_skip("fluctlb.lammps")
VENV_BIN = Path(sys.executable).parent

skip_unless(
    os.path.exists(os.path.join(fl.plugin_dir(), fl.PLUGIN_NAME)),
    "the LAMMPS plugin is not built (make plugin)",
)


def new_lammps():
    return fl.lammps(cmdargs=["-log", "none", "-screen", "none", "-nocite"])


def ideal_gas(lmp, x, v, box, dt, lbfix, mass=1.0):
    """Atoms with given positions and velocities, no pair forces, fix nve + `lbfix`."""
    lmp.commands_string(
        f"""
        units lj
        atom_style atomic
        atom_modify map array
        region b block 0 {box} 0 {box} 0 {box}
        create_box 1 b
        mass 1 {mass}
        pair_style zero 1.0
        pair_coeff * *
        timestep {dt}
        """
    )
    n = len(x)
    lmp.create_atoms(
        n, list(range(1, n + 1)), [1] * n, x.ravel().tolist(), v.ravel().tolist()
    )
    lmp.commands_string(
        f"""
        fix nve all nve
        fix lb all lb/fluct {lbfix}
        compute T all temp
        compute_modify T extra/dof 0
        thermo_style custom step c_T f_lb[1] f_lb[5] f_lb[6] f_lb[7]
        """
    )


def by_tag(lmp, name):
    n = lmp.extract_global("nlocal")
    tag = np.array(lmp.numpy.extract_atom("id"))[:n]
    a = np.array(lmp.numpy.extract_atom(name))[:n]
    return a[np.argsort(tag)]


@pytest.mark.parametrize("k", [1, 2])
def test_same_trajectory_as_native_md(k):
    """Ideal gas through fix lb/fluct + fix nve vs fluctlb.System with the same seed, Γ, dt, τ:
    the same engine calls in the same order, so positions agree to round-off (1e-9; the
    particle order handed to the engine and the box wrapping differ only in the last bits)."""
    box, n, dt, seed = 6, 40, 0.01, 11
    rng = np.random.default_rng(5)
    x = rng.uniform(0, box, (n, 3))
    v = rng.normal(0, 1, (n, 3))
    tau = k * dt
    lmp = new_lammps()
    ideal_gas(
        lmp,
        x,
        v,
        box,
        dt,
        f"agrid 1.0 tau {tau} density 1.0 viscosity 2.0 kT 1.0 friction 5.0 seed {seed}",
    )
    lmp.command("run 150")
    lmp.command("run 150")  # a second run: setup must not double-count the coupling
    fluid = fluctlb.Fluid(
        (box,) * 3, tau=tau, density=1.0, viscosity=2.0, kT=1.0, seed=seed
    )
    s = fluctlb.System(fluid, dt=dt, friction=5.0, seed=seed)
    s.add_particles(x, velocities=v, masses=1.0)
    s.run(300)
    d = (by_tag(lmp, "x") - s.positions + box / 2) % box - box / 2
    assert np.abs(d).max() < 1e-9
    assert np.abs(by_tag(lmp, "v") - s.velocities).max() < 1e-9
    p_lmp = [lmp.extract_fix("lb", 0, 1, i) for i in (4, 5, 6)]
    assert np.allclose(p_lmp, s.total_momentum(), atol=1e-9)
    lmp.close()


@pytest.mark.parametrize("k", [1, 2])
def test_momentum_and_temperature(k):
    """Fluid + atom momentum constant to round-off (1e-10 against √(N m kT) ≈ 22); atom kT from
    the full-step velocities at the end of a step equals kT. 500 atoms, 300 samples 40 steps
    apart (> 5 velocity relaxation times m/Γ = 0.2 = 20 steps): one sample has relative SE
    √(2/3N) = 3.7 %, the mean ≈ 0.2 %; tolerance 4 block SE (≈ 0.8 %), inside the issue's 2 %."""
    box, n, dt = 8, 500, 0.01
    rng = np.random.default_rng(9)
    x = rng.uniform(0, box, (n, 3))
    v = rng.normal(0, 1, (n, 3))
    v -= v.mean(axis=0)
    lmp = new_lammps()
    ideal_gas(
        lmp,
        x,
        v,
        box,
        dt,
        f"agrid 1.0 tau {k * dt} density 1.0 viscosity 2.0 kT 1.0 friction 5.0 seed 3",
    )
    lmp.command("run 0")
    p0 = np.array([lmp.extract_fix("lb", 0, 1, i) for i in (4, 5, 6)])
    lmp.command("run 1000")  # equilibrate
    temps, fluid_kt, drift = [], [], 0.0
    for _ in range(300):
        lmp.command("run 40 pre no post no")
        temps.append(temperature(lmp))
        fluid_kt.append(lmp.extract_fix("lb", 0, 1, 0))
        p = np.array([lmp.extract_fix("lb", 0, 1, i) for i in (4, 5, 6)])
        drift = max(drift, np.abs(p - p0).max())
    assert drift < 1e-10
    mean, se = fluctlb_block_stats(np.array(temps))
    print(f"k={k}: kT = {mean:.4f} ± {se:.4f} (1.0), momentum drift {drift:.1e}")
    assert abs(mean - 1.0) < 4 * se
    assert abs(mean - 1.0) < 0.02
    # The fluid's kT (global vector element 1): 512 nodes, SE of one snapshot √(2/1536) = 3.6 %.
    fmean, fse = fluctlb_block_stats(np.array(fluid_kt))
    print(f"fluid kT = {fmean:.4f} ± {fse:.4f}")
    assert abs(fmean - 1.0) < 4 * fse
    lmp.close()


def temperature(lmp):
    """Kinetic temperature Σ m v² / 3N of the full-step velocities at the end of a step (m = 1)."""
    v = by_tag(lmp, "v")
    return (v**2).sum() / (3 * len(v))


def fluctlb_block_stats(a, blocks=10):
    """Mean and its standard error from `blocks` block means (blocks longer than correlations)."""
    m = a[: len(a) // blocks * blocks].reshape(blocks, -1).mean(axis=1)
    return a.mean(), m.std(ddof=1) / np.sqrt(blocks)


POLYMER_DATA = """fene chain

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

Bonds

{bonds}
"""


def polymer_lammps(tmp_path, n, box, lbfix=None, langevin=None, seed=3):
    """A FENE + WCA bead-spring chain (Kremer–Grest) in LAMMPS, coupled by `lbfix` or
    thermostatted by `fix langevin` with damping `langevin`."""
    atoms = "\n".join(
        f"{i + 1} 1 1 {2.0 + 0.97 * i * 0.5:.6f} {box / 2 + 0.84 * (i % 2):.6f} {box / 2}"
        for i in range(n)
    )
    bonds = "\n".join(f"{i + 1} 1 {i + 1} {i + 2}" for i in range(n - 1))
    data = tmp_path / "chain.data"
    data.write_text(
        POLYMER_DATA.format(n=n, nb=n - 1, box=box, atoms=atoms, bonds=bonds)
    )
    lmp = new_lammps()
    lmp.commands_string(
        f"""
        units lj
        atom_style bond
        read_data {data}
        bond_style fene
        bond_coeff 1 30.0 1.5 1.0 1.0
        special_bonds fene
        pair_style lj/cut 1.122462048309373
        pair_coeff * * 1.0 1.0
        pair_modify shift yes
        timestep 0.01
        velocity all create 1.0 {seed} dist gaussian
        fix nve all nve
        """
    )
    if lbfix:
        lmp.command(f"fix lb all lb/fluct {lbfix}")
    if langevin:
        lmp.command(f"fix lang all langevin 1.0 1.0 {langevin} {seed}")
    lmp.commands_string(
        "compute T all temp\ncompute_modify T extra/dof 0\nthermo_style custom step c_T"
    )
    return lmp


def test_fene_polymer_stable_at_kt(tmp_path):
    """A 30-bead FENE/WCA chain coupled through fix lb/fluct stays bonded and its temperature
    is kT: 400 samples 25 steps apart; one sample SE √(2/90) = 15 %, the mean ≈ 0.8 %; tolerance
    4 block SE."""
    lmp = polymer_lammps(
        tmp_path,
        30,
        16,
        lbfix="agrid 1.0 tau 0.01 density 1.0 viscosity 2.0 kT 1.0 friction 5.0 seed 4",
    )
    lmp.command("run 2000")
    temps = []
    for _ in range(400):
        lmp.command("run 25 pre no post no")
        temps.append(temperature(lmp))
    x = by_tag(lmp, "x")
    bl = np.linalg.norm((np.diff(x, axis=0) + 8) % 16 - 8, axis=1)
    assert bl.max() < 1.5  # FENE maximum extension
    mean, se = fluctlb_block_stats(np.array(temps))
    print(f"polymer kT = {mean:.4f} ± {se:.4f}")
    assert abs(mean - 1.0) < 4 * se
    lmp.close()


BASE = "agrid 1.0 tau 0.01 density 1.0 viscosity 2.0 kT 1.0 friction 5.0 seed 1"


@pytest.mark.parametrize(
    "args, message",
    [
        (
            "agrid 1.0 tau 0.01 density 1.0 viscosity 2.0 kT 1.0 friction 5.0",
            "missing required keyword seed",
        ),
        (
            BASE.replace("viscosity 2.0", "viscosity abc"),
            "viscosity expects a number, got 'abc'",
        ),
        (BASE.replace("viscosity 2.0", "viscosity -1"), "viscosity = -1"),
        (BASE.replace("density 1.0", "density 0"), "density = 0"),
        (BASE.replace("kT 1.0", "kT -1"), "kT = -1"),
        (
            BASE.replace("agrid 1.0", "agrid 0.7"),
            "box length along x = 6: must be a whole number of agrid = 0.7",
        ),
        (BASE.replace("tau 0.01", "tau 0.015"), "tau/dt = 1.5 must be a whole number"),
        (
            BASE.replace("friction 5.0", "friction 500"),
            "friction*tau/(density*agrid^3) = 5.000 > 2",
        ),
        (
            BASE.replace("seed 1", "seed -3"),
            "seed expects a whole number >= 0, got '-3'",
        ),
        (BASE + " ghost nine", "ghost must be zero or trt, got 'nine'"),
        (BASE + " noise pink", "noise must be gaussian or uniform, got 'pink'"),
        (BASE + " wall zlo", "a wall along z needs a non-periodic z boundary"),
        (BASE + " force_density 1 2", "force_density needs 3 value(s)"),
        (BASE + " colour blue", "unknown keyword 'colour'"),
        (BASE + " output 0 f.csv", "output N must be >= 1, got '0'"),
    ],
)
def test_bad_arguments(args, message):
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\ntimestep 0.01"
    )
    with pytest.raises(Exception, match=_re(message)):
        lmp.command(f"fix lb all lb/fluct {args}")
    lmp.close()


def _re(s):
    return re.escape(s)


@pytest.mark.parametrize(
    "extra, message",
    [
        # Keys the fix does not know by name go to the engine, which names key and value.
        (
            " precision f16",
            "invalid parameter precision = f16: precision must be f64 or f32, got 'f16'",
        ),
        (" bulk_viscosity x", "bulk_viscosity expects a number or none, got 'x'"),
        (" threads many", "threads expects a whole number >= 0, got 'many'"),
        (" colour blue", "unknown keyword 'colour'; the keywords are shape, agrid"),
        (" shape 6 6 6", "shape is not a keyword of the fix"),
    ],
)
def test_engine_names_bad_keywords(extra, message):
    """The fix forwards its physics keywords to the engine's parameter builder."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\ntimestep 0.01"
    )
    with pytest.raises(Exception, match=_re(message)):
        lmp.command(f"fix lb all lb/fluct {BASE}{extra}")
    lmp.close()


def test_forwarded_keyword_reaches_the_engine():
    """`precision f32`, a key only the engine knows, makes an f32 fluid (mass conserved to its
    round-off, a run)."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\ntimestep 0.01\n"
        "create_atoms 1 random 10 1 NULL\nfix nve all nve\n"
        f"fix lb all lb/fluct {BASE} precision f32 bulk_viscosity none\nrun 20"
    )
    mass = lmp.extract_fix("lb", 0, 1, 7)
    assert abs(mass / 216 - 1) < 1e-5
    lmp.close()


SETUP = (
    "units lj\n{pre}region b {region}\ncreate_box 1 b\nmass 1 1.0\n"
    "create_atoms 1 random 10 1 NULL\ntimestep 0.01\n"
)


@pytest.mark.parametrize(
    "pre, region, commands, message",
    [
        (
            "",
            "block 0 6 0 6 0 6",
            ["fix nve all nve", f"fix lb all lb/fluct {BASE}", "run 10"]
            + ["change_box all x final 0 8 remap", "run 10"],
            "changed from (0 0 0)-(6 6 6) when the fluid was made to (0 0 0)-(8 6 6)",
        ),
        (
            "",
            "block 0 6 0 6 0 6",
            ["fix nve all nve", f"fix lb all lb/fluct {BASE}"]
            + ["fix d all deform 1 x final 0 8", "run 10"],
            "cannot be used with fix d (style deform), which changes the box size or shape",
        ),
        (
            "",
            "block 0 6 0 6 0 6",
            [f"fix lb all lb/fluct {BASE}", "fix n all npt temp 1 1 1 iso 1 1 1"]
            + ["run 10"],
            "cannot be used with fix n (style npt), which changes the box size or shape",
        ),
        (
            "boundary p p s\n",
            "block 0 6 0 6 0 6",
            [f"fix lb all lb/fluct {BASE} wall zlo wall zhi"],
            "boundary z lo is shrink-wrapped ('s')",
        ),
        (
            "boundary p m p\n",
            "block 0 6 0 6 0 6",
            [f"fix lb all lb/fluct {BASE} wall ylo wall yhi"],
            "boundary y lo is shrink-wrapped ('m')",
        ),
        (
            "",
            "prism 0 6 0 6 0 6 1 0 0",
            [f"fix lb all lb/fluct {BASE}"],
            "needs an orthogonal box, got a triclinic one (xy 1 xz 0 yz 0)",
        ),
        (
            "",
            "block 0 6 0 6 0 6",
            ["fix nve all nve", f"fix lb all lb/fluct {BASE}", "run 10"]
            + ["change_box all triclinic", "run 10"],
            "needs an orthogonal box, got a triclinic one",
        ),
        (
            "dimension 2\n",
            "block 0 6 0 6 -0.5 0.5",
            [f"fix lb all lb/fluct {BASE}"],
            "needs a 3d simulation (dimension 3), got dimension 2",
        ),
        (
            "",
            "block 0 6 0 6 0 6",
            ["group half id 1:5", f"fix lb all lb/fluct {BASE}"]
            + [f"fix lb2 half lb/fluct {BASE}", "run 10"],
            "fixes lb and lb2 are both lb/fluct; use one fix lb/fluct (one fluid)",
        ),
        (
            "boundary p p f\n",
            "block 0 6 0 6 0 6",
            [f"fix lb all lb/fluct {BASE} wall zlo wall zhi wall zlo velocity 0.1 0 0"],
            "wall zlo given twice: give each face once",
        ),
    ],
    ids=[
        "change_box",
        "deform",
        "npt",
        "shrink_s",
        "shrink_m",
        "prism",
        "change_box_triclinic",
        "dimension2",
        "two_fixes",
        "wall_twice",
    ],
)
def test_box_changes_and_misuse_refused(pre, region, commands, message):
    """What the grid made at creation cannot follow (box changes, triclinic, 2d, shrink-wrap),
    and two fluids or two walls on one face, are LAMMPS errors (not a run on the old grid)."""
    lmp = new_lammps()
    lmp.commands_string(SETUP.format(pre=pre, region=region))
    for c in commands[:-1]:
        lmp.command(c)
    with pytest.raises(Exception, match=_re(message)):
        lmp.command(commands[-1])
    lmp.close()


def test_new_fix_after_change_box_and_fix_balance_run():
    """The way out the change_box message names (unfix, define the fix again) runs; fix balance
    (sub-domains only, the box stays) is accepted."""
    lmp = new_lammps()
    lmp.commands_string(SETUP.format(pre="", region="block 0 6 0 6 0 6"))
    lmp.commands_string(f"fix nve all nve\nfix lb all lb/fluct {BASE}\nrun 10")
    lmp.commands_string("unfix lb\nchange_box all x final 0 8 remap")
    lmp.commands_string(
        f"fix lb all lb/fluct {BASE}\nfix bal all balance 5 1.1 shift x 5 1.1\nrun 10"
    )
    assert lmp.extract_global("ntimestep") == 20
    lmp.close()


def test_warnings_one_line_each(tmp_path):
    """Every warning of the fix is a LAMMPS "WARNING:" line: a wall on one face (the other is a
    wall at rest too) and the engine's warnings, one line each (here three: lattice viscosity
    0.005 < 0.01, Boltzmann number 0.17 > 0.1, friction*tau/(density*agrid^3) = 0.5 > 0.3)."""
    rc, out = run_lmp(
        tmp_path,
        "units lj\nboundary p p f\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 10 1 NULL\ntimestep 0.01\nfix nve all nve\n"
        "fix w all wall/reflect zlo EDGE zhi EDGE\n"
        "fix lb all lb/fluct agrid 1.0 tau 0.1 density 1.0 viscosity 0.05 kT 1.0 "
        "friction 5.0 seed 1 wall zlo\nrun 20\n",
    )
    assert rc == 0, out
    lines = out.splitlines()
    # (The one info line, the fluid's thread count, is not a warning.)
    ours = [
        i
        for i, t in enumerate(lines)
        if "Fix lb/fluct" in t and "Fix lb/fluct: the fluid runs on" not in t
    ]
    assert all(lines[i].startswith("WARNING: Fix lb/fluct: ") for i in ours), lines
    # The engine's lines have no continuation lines without the prefix.
    text = "\n".join(lines)
    for part in ["Boltzmann number", "lattice kinematic viscosity", "friction*tau"]:
        (line,) = [t for t in lines if part in t]
        assert line.startswith("WARNING: Fix lb/fluct: "), text
    assert (
        "WARNING: Fix lb/fluct: wall zlo without wall zhi: the fluid's zhi face is a wall "
        "at rest too" in text
    )
    assert "Loop time" in out


def test_timestep_after_fix_and_change_during_run():
    """A `timestep` after the fix rebuilds the fluid before the first step; a change after the
    fluid started is refused."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 10 1 NULL\nfix nve all nve\n"
        f"fix lb all lb/fluct {BASE.replace('tau 0.01', 'tau 0.02')}\ntimestep 0.01\nrun 10"
    )
    lmp.command("timestep 0.005")
    with pytest.raises(
        Exception, match="timestep changed from 0.01 to 0.005 after the fluid"
    ):
        lmp.command("run 10")
    lmp.close()


def test_walls_and_output(tmp_path):
    """A channel with walls at zlo/zhi (boundary p p f) runs; the output file gets a line every
    N steps holding the fix's global vector (the walls take momentum: no conservation here)."""
    out = tmp_path / "lb.csv"
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nboundary p p f\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 20 1 NULL\nvelocity all create 1.0 2\nfix nve all nve\n"
        "fix w all wall/reflect zlo EDGE zhi EDGE\ntimestep 0.01\n"
        f"fix lb all lb/fluct {BASE} wall zlo wall zhi output 10 {out}\nrun 100"
    )
    last = [lmp.extract_fix("lb", 0, 1, i) for i in range(8)]
    lmp.close()
    rows = np.loadtxt(out, delimiter=",", skiprows=1)
    assert rows.shape == (10, 9) and rows[-1, 0] == 100
    assert np.allclose(rows[-1, 1:], last, rtol=1e-15, atol=0)


def test_two_ranks_slab_without_nodes_refused(tmp_path):
    """With mpiexec -n 2 the fluid is split like the sub-domains (tests/python/test_lammps_mpi.py);
    a sub-domain that holds no node centre (1 node along x over 2 slabs) is refused at creation
    with a clear message, on every rank."""
    script = tmp_path / "in.two"
    script.write_text(
        "units lj\nprocessors 2 1 1\nregion b block 0 1 0 6 0 6\ncreate_box 1 b\n"
        f"mass 1 1.0\ntimestep 0.01\nfix lb all lb/fluct {BASE}\n"
    )
    r = subprocess.run(
        [
            str(VENV_BIN / "mpiexec"),
            "-n",
            "2",
            str(VENV_BIN / "lmp"),
            "-in",
            str(script),
            "-log",
            "none",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    out = r.stdout + r.stderr
    assert r.returncode != 0
    assert "the 2 processor slabs along x (1 nodes of agrid 1)" in out, out
    assert (
        "parts = 2: must be 1 to the 1 nodes (each slab holds a node centre)" in out
    ), out


def test_lmp_finds_plugin_without_plugin_load(tmp_path):
    """`lmp -in` (the wheel's wrapper) loads the plugin from the lammps.plugins entry point."""
    rc, out = run_lmp(
        tmp_path,
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 10 1 NULL\ntimestep 0.01\nfix nve all nve\n"
        f"fix lb all lb/fluct {BASE}\nrun 20\n",
    )
    assert rc == 0, out
    assert "Loop time" in out


EXAMPLES = Path(__file__).resolve().parents[2] / "examples" / "lammps"


@pytest.mark.parametrize(
    "script, variables",
    [
        ("in.polymer", ["thermostat", "lb"]),
        ("in.polymer", ["thermostat", "langevin"]),
        ("in.colloid_pppm", []),
    ],
)
def test_examples_run(tmp_path, script, variables):
    """The example inputs run a few hundred steps (smoke test; the physics runs are long)."""
    r = subprocess.run(
        [str(VENV_BIN / "lmp"), "-in", str(EXAMPLES / script), "-log", "none"]
        + ["-var", "steps", "200", "-var", "dir", str(EXAMPLES)]
        + (["-var", *variables] if variables else []),
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
        check=False,
    )
    assert r.returncode == 0, r.stdout[-2000:] + r.stderr[-2000:]
    assert "Loop time" in r.stdout


def test_plugin_load_line(tmp_path):
    """`plugin load PATH` works too: the wheel's lmp binary without the entry-point wrapper
    (so LAMMPS_PLUGIN_PATH is unset) and libmpi found through LD_LIBRARY_PATH."""
    from importlib import metadata

    import lammps

    binary = Path(lammps.__file__).parent / "lmp"
    mpi_dir = (
        next(f for f in metadata.files("mpich") if f.name == "libmpi.so.12")
        .locate()
        .parent
    )
    script = tmp_path / "in.load"
    script.write_text(
        f"plugin load {fl.plugin_path()}\n"
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 10 1 NULL\ntimestep 0.01\nfix nve all nve\n"
        f"fix lb all lb/fluct {BASE}\nrun 20\n"
    )
    env = {k: v for k, v in os.environ.items() if k != "LAMMPS_PLUGIN_PATH"}
    env["LD_LIBRARY_PATH"] = str(mpi_dir)
    r = subprocess.run(
        [str(binary), "-in", str(script), "-log", "none"],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env=env,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    assert "Loading plugin: fluctuating lattice Boltzmann solvent" in r.stdout
    assert "Loop time" in r.stdout


def test_restart_continues_the_run(tmp_path):
    """write_restart stores the fluid and coupling state with the fix; read_restart + the same
    fix + run continues the original run (to round-off: the restarted atoms may be handed to
    the engine in another order, which changes the order of the spreading sums)."""
    box, n, dt = 6, 40, 0.01
    rng = np.random.default_rng(3)
    x, v = rng.uniform(0, box, (n, 3)), rng.normal(0, 1, (n, 3))
    fix = "agrid 1.0 tau 0.02 density 1.0 viscosity 2.0 kT 1.0 friction 5.0 seed 8"
    lmp = new_lammps()
    ideal_gas(lmp, x, v, box, dt, fix)
    lmp.command("run 101")  # odd: the restart falls between two LB steps
    lmp.command(f"write_restart {tmp_path / 'run.restart'}")
    lmp.command("run 100")
    want = by_tag(lmp, "x")
    want_p = [lmp.extract_fix("lb", 0, 1, i) for i in range(7)]
    lmp.close()

    lmp = new_lammps()
    lmp.commands_string(
        f"""
        read_restart {tmp_path / "run.restart"}
        pair_style zero 1.0
        pair_coeff * *
        fix nve all nve
        fix lb all lb/fluct {fix}
        run 100
        """
    )
    got = by_tag(lmp, "x")
    got_p = [lmp.extract_fix("lb", 0, 1, i) for i in range(7)]
    lmp.close()
    assert np.abs((got - want + box / 2) % box - box / 2).max() < 1e-10
    assert np.allclose(got_p, want_p, rtol=1e-9, atol=1e-10)


def test_friction_per_type():
    """friction_type gives atoms of a type their own Γ: a heavily damped type slows down more
    (deterministic check at kT = 0 from the same start), and bad values are refused."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 2 b\nmass * 1.0\n"
        "create_atoms 1 single 1.5 1.5 1.5\ncreate_atoms 2 single 4.5 4.5 4.5\n"
        "velocity all set 1.0 0.0 0.0\ntimestep 0.01\nfix nve all nve\n"
        "fix lb all lb/fluct agrid 1.0 tau 0.01 density 1.0 viscosity 2.0 kT 0.0 friction 1.0 "
        "seed 1 friction_type 2 20.0\nrun 10"
    )
    v = by_tag(lmp, "v")
    assert v[1, 0] < v[0, 0] < 1.0
    with pytest.raises(
        Exception, match=re.escape("friction_type type must be 1..2, got '3'")
    ):
        lmp.command(f"fix bad all lb/fluct {BASE} friction_type 3 1.0")
    with pytest.raises(
        Exception, match=re.escape("friction[1] = -2: must be a finite number > 0")
    ):
        lmp.command(f"fix bad all lb/fluct {BASE} friction_type 1 -2")
    with pytest.raises(
        Exception, match=re.escape("friction[2] = 500: friction*tau/(density")
    ):
        lmp.command(f"fix bad all lb/fluct {BASE} friction_type 2 500")
    lmp.close()


# Four atoms as one rigid body (ids 1-4, group body) and ten free ones (group free).
RIGID_BODY = (
    "units lj\natom_style atomic\natom_modify map array\n"
    "region b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
    "create_atoms 1 single 2.0 2.0 2.0\ncreate_atoms 1 single 2.8 2.0 2.0\n"
    "create_atoms 1 single 2.0 2.8 2.0\ncreate_atoms 1 single 2.0 2.0 2.8\n"
    "group body id 1:4\ncreate_atoms 1 random 10 4 NULL\ngroup free id 5:14\n"
    "pair_style zero 1.0\npair_coeff * *\nvelocity all create 1.0 5\ntimestep 0.01\n"
)


@pytest.mark.parametrize("rigid_first", [True, False])
def test_fix_rigid_in_either_order(rigid_first):
    """A rigid body (fix rigid) coupled through the fix: the run, including the half kick
    handed back at the start of the second `run`, does not depend on the order of the fixes
    (the forces go back in setup_pre_force, before fix rigid sums them); compared with the
    other order to round-off."""

    def run(first):
        lmp = new_lammps()
        lmp.commands_string(RIGID_BODY + "fix nve free nve\n")
        rigid = "fix body body rigid single"
        lb = f"fix lb all lb/fluct {BASE}"
        for c in [rigid, lb] if first else [lb, rigid]:
            lmp.command(c)
        lmp.command("run 50")
        lmp.command("run 50")
        x = by_tag(lmp, "x")
        lmp.close()
        return x

    a, b = run(rigid_first), run(not rigid_first)
    assert np.abs((a - b + 3) % 6 - 3).max() < 1e-10


def test_units_real_temperature_and_momentum():
    """`units real` (g/mol, Å, fs, kcal/mol): the fix converts kT with mvv2e and forces with
    ftm2v. Water-like fluid: agrid 2 Å, tau 10 fs (5 steps of 2 fs), density 0.6022 g/mol/Å³
    (1 g/cm³), viscosity 0.06022 (g/mol)/(Å fs) (1 mPa s), friction 0.048 (g/mol)/fs
    (Γτ/ρa³ = 0.1). LAMMPS's own temp compute must read 300 K (wrong conversions would be off by
    factors of ~2400): 300 atoms of 100 g/mol, 300 samples 100 steps apart (m/Γ ≈ 1000 steps,
    so neighbouring samples are correlated; the block SE, ≈ 0.8 %, accounts for it); one sample
    SE √(2/900) = 4.7 %; tolerance 4 block SE and 2 %. Momentum conserved to 1e-10 of
    √(N m kT/mvv2e)."""
    n, box = 300, 16.0
    rng = np.random.default_rng(6)
    x = rng.uniform(0, box, (n, 3))
    lmp = new_lammps()
    lmp.commands_string(
        f"""
        units real
        atom_style atomic
        atom_modify map array
        region b block 0 {box} 0 {box} 0 {box}
        create_box 1 b
        mass 1 100.0
        pair_style zero 3.0
        pair_coeff * *
        timestep 2.0
        """
    )
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, x.ravel().tolist())
    lmp.commands_string(
        """
        velocity all create 300.0 7 dist gaussian
        fix nve all nve
        fix lb all lb/fluct agrid 2.0 tau 10.0 density 0.6022 viscosity 0.06022 kT 0.596161 friction 0.048 seed 2
        compute T all temp
        compute_modify T extra/dof 0
        thermo_style custom step c_T
        """
    )
    lmp.command("run 0")
    p0 = np.array([lmp.extract_fix("lb", 0, 1, i) for i in (4, 5, 6)])
    lmp.command("run 3000")
    temps, drift = [], 0.0
    for _ in range(300):
        lmp.command("run 100 pre no post no")
        temps.append(lmp.numpy.extract_compute("T", 0, 0))
        p = np.array([lmp.extract_fix("lb", 0, 1, i) for i in (4, 5, 6)])
        drift = max(drift, np.abs(p - p0).max())
    mean, se = fluctlb_block_stats(np.array(temps))
    scale = np.sqrt(n * 100.0 * 0.596161 / 2390.057)
    print(
        f"units real: T = {mean:.2f} ± {se:.2f} K (300), momentum drift {drift:.1e} ({scale:.2f})"
    )
    assert drift < 1e-10 * scale
    assert abs(mean - 300) < 4 * se
    assert abs(mean / 300 - 1) < 0.02
    lmp.close()


def run_lmp(tmp_path, text, env=None, args=()):
    """`lmp -in` on `text`; returns (returncode, stdout + stderr)."""
    script = tmp_path / "in.test"
    script.write_text(text)
    r = subprocess.run(
        [str(VENV_BIN / "lmp"), "-in", str(script), "-log", "none", *args],
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
        env=env,
    )
    return r.returncode, r.stdout + r.stderr


def test_mass_stability_refused_at_init():
    """friction*dt/mass >= 2 is refused at init() per atom type, naming type, mass, friction,
    dt and the ratio (it used to end as lost atoms or a supersonic flow steps later)."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 2 b\nmass 1 1.0\nmass 2 0.02\n"
        "create_atoms 1 random 5 1 NULL\ncreate_atoms 2 random 5 2 NULL\ntimestep 0.01\n"
        f"fix nve all nve\nfix lb all lb/fluct {BASE}"
    )
    with pytest.raises(
        Exception,
        match=_re(
            "atom type 2 (mass 0.02) has friction*dt/mass = 5 * 0.01 / 0.02 = 2.5, must be "
            "below 2"
        ),
    ):
        lmp.command("run 10")
    lmp.close()
    # Per-type friction counts: type 1 (friction 5, mass 0.5) passes, type 2 (190) not.
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 2 b\nmass * 0.5\n"
        "create_atoms 1 random 5 1 NULL\ncreate_atoms 2 random 5 2 NULL\ntimestep 0.01\n"
        "fix nve all nve\nfix lb all lb/fluct agrid 1.0 tau 0.01 density 1.0 viscosity 2.0 "
        "kT 1.0 friction 5.0 seed 1 friction_type 2 190"
    )
    with pytest.raises(
        Exception,
        match=_re(
            "atom type 2 (mass 0.5) has friction*dt/mass = 190 * 0.01 / 0.5 = 3.8"
        ),
    ):
        lmp.command("run 10")
    lmp.close()


def cluster(n, spread, friction, tmp=None):
    """`n` atoms of mass 100 within `spread` of the node centre (3.5, 3.5, 3.5)."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\natom_style atomic\nregion b block 0 8 0 8 0 8\ncreate_box 1 b\n"
        "mass 1 100.0\ntimestep 0.01\n"
    )
    rng = np.random.default_rng(1)
    x = 3.5 + rng.uniform(-spread, spread, (n, 3))
    lmp.create_atoms(n, list(range(1, n + 1)), [1] * n, x.ravel().tolist())
    lmp.commands_string(
        "fix nve all nve\nfix lb all lb/fluct agrid 1.0 tau 0.01 density 1.0 viscosity 1.0 "
        f"kT 1.0 friction {friction} seed 1"
    )
    return lmp


def test_node_load_refused_and_warned(tmp_path):
    """27 atoms on one node each pass Γτ/(ρa³) = 0.1 < 2, but the node's load
    Σ w Γτ/(ρa³) ≈ 2.7 > 2: refused at setup with the number and the node (it used to blow up:
    measured, heavy atoms on one node are unstable from a load of 1.8–1.95, README). A load
    between 0.15 (several atoms on the node) or 0.3 (one) and 2 runs with one WARNING."""
    lmp = cluster(27, 0.02, 10.0)
    with pytest.raises(Exception) as e:
        lmp.command("run 10")
    msg = str(e.value)
    m = re.search(
        r"(\d+) coupled atoms share the fluid node \(3 3 3\) at \(3.5 3.5 3.5\)", msg
    )
    assert m and int(m.group(1)) == 27, msg
    load = float(re.search(r"= ([0-9.]+) \(w_i: trilinear weights\) > 2", msg).group(1))
    assert 2.5 < load <= 2.7, msg
    lmp.close()
    # Eight atoms: load ≈ 0.8, a warning.
    atoms = "\n".join(
        f"create_atoms 1 single {3.5 + 0.01 * i} 3.5 3.5" for i in range(8)
    )
    rc, out = run_lmp(
        tmp_path,
        "units lj\nregion b block 0 8 0 8 0 8\ncreate_box 1 b\nmass 1 100.0\n"
        f"{atoms}\ntimestep 0.01\nfix nve all nve\n"
        "fix lb all lb/fluct agrid 1.0 tau 0.01 density 1.0 viscosity 1.0 kT 1.0 "
        "friction 10.0 seed 1\nrun 20\nrun 20\n",
    )
    assert rc == 0, out
    warn = [t for t in out.splitlines() if "share the fluid node" in t]
    assert len(warn) == 1 and warn[0].startswith("WARNING: Fix lb/fluct: 8 coupled"), (
        out
    )
    assert "> 0.15: temperatures near that node will deviate from kT" in warn[0]
    assert "runs cold" in warn[0]
    # Two atoms sharing a node at a load of 0.2: below the one-particle warning (0.3) but in
    # the regime where densely coupled bodies run cold (README, "Dense raspberries"): warned.
    rc, out = run_lmp(
        tmp_path,
        "units lj\nregion b block 0 8 0 8 0 8\ncreate_box 1 b\nmass 1 100.0\n"
        "create_atoms 1 single 3.5 3.5 3.5\ncreate_atoms 1 single 3.5 3.5 3.5\n"
        "timestep 0.01\nfix nve all nve\n"
        "fix lb all lb/fluct agrid 1.0 tau 0.01 density 1.0 viscosity 1.0 kT 1.0 "
        "friction 10.0 seed 1\nrun 20\n",
    )
    assert rc == 0, out
    assert (
        "WARNING: Fix lb/fluct: 2 coupled atoms share" in out and "runs cold" in out
    ), out


def test_thermal_kt_ignores_laminar_flow_and_fluid_mass():
    """f_ID[1] is the fluid's thermal kT from the ghost modes (engine fluid_stats): a Couette
    flow at kT = 0 (wall at 0.5) reads < 1e-6, where the kinetic ⟨ρu²⟩/3 it used to report
    counts the flow (here 0.026; the issue's 0.076). f_ID[8] is the fluid mass ρV = 360.
    The thermal reading at kT = 1 is checked in test_momentum_and_temperature."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nboundary p p f\nregion b block 0 6 0 6 0 10\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 10 1 NULL\ntimestep 0.01\nfix nve all nve\n"
        "fix w all wall/reflect zlo EDGE zhi EDGE\n"
        "fix lb all lb/fluct agrid 1.0 tau 0.01 density 1.0 viscosity 1.0 kT 0.0 "
        "friction 1.0 seed 1 wall zlo wall zhi velocity 0.5 0 0\nrun 3000"
    )
    px = lmp.extract_fix("lb", 0, 1, 1)
    assert px > 50  # the flow is there: mean u = px / 360 ≈ 0.24
    assert abs(lmp.extract_fix("lb", 0, 1, 0)) < 1e-6
    assert lmp.extract_fix("lb", 0, 1, 7) == pytest.approx(360.0, rel=1e-12)
    lmp.close()


@pytest.mark.parametrize("energy_yes", [False, True])
def test_energy_tally(energy_yes):
    """The fix's scalar is the energy the coupling took from the atoms (fix langevin tally
    yes): in `ecouple` (econserve = etotal + ecouple conserved) or, with fix_modify energy yes,
    in pe (etotal conserved). kT = 0, moving atoms in a fluid at rest lose nearly all their
    kinetic energy; the tally is exact for the half-step kinetic energy, so the conserved sum
    changes only by the last half-kick term (< 1e-3 of ke(0) here)."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 30 1 NULL\nvelocity all create 1.0 3\ntimestep 0.01\n"
        "pair_style zero 1.0\npair_coeff * *\nfix nve all nve\n"
        "fix lb all lb/fluct agrid 1.0 tau 0.01 density 1.0 viscosity 1.0 kT 0.0 "
        "friction 2.0 seed 1\n"
        + ("fix_modify lb energy yes\n" if energy_yes else "")
        + "thermo_style custom step ke pe etotal ecouple econserve f_lb\n"
        + "thermo_modify norm no\nrun 0"
    )
    ke0 = lmp.get_thermo("ke")
    conserved = "etotal" if energy_yes else "econserve"
    c0 = lmp.get_thermo(conserved)
    lmp.command("run 500")
    ke, tally = lmp.get_thermo("ke"), lmp.extract_fix("lb", 0, 0)
    assert ke < 0.1 * ke0
    assert tally == pytest.approx(ke0 - ke, rel=1e-3)
    assert abs(lmp.get_thermo(conserved) - c0) < 1e-3 * ke0
    assert lmp.get_thermo("ecouple") == (0.0 if energy_yes else pytest.approx(tally))
    lmp.close()


def test_kt_as_temperature_message():
    """`kT 300` in units real (a temperature where an energy belongs) is refused with the
    value as written and the unit style, not the converted internal number."""
    lmp = new_lammps()
    lmp.commands_string(
        "units real\nregion b block 0 16 0 16 0 16\ncreate_box 1 b\nmass 1 100.0\n"
        "timestep 2.0"
    )
    with pytest.raises(Exception) as e:
        lmp.command(
            "fix lb all lb/fluct agrid 2.0 tau 10.0 density 0.6022 viscosity 0.06022 kT 300 "
            "friction 0.048 seed 2"
        )
    msg = str(e.value)
    assert "invalid parameter kT = 300 (units real: an energy in kcal/mol" in msg, msg
    assert "for T = 300 K use kT = 0.596" in msg, msg
    assert "Boltzmann number" in msg, msg
    lmp.close()


@pytest.mark.parametrize(
    "env, args, fix_extra, want",
    [
        ({"OMP_NUM_THREADS": "1"}, [], "", "1 thread(s) (LAMMPS's OpenMP"),
        ({"OMP_NUM_THREADS": "2"}, [], "", "2 thread(s) (LAMMPS's OpenMP"),
        ({"OMP_NUM_THREADS": "1"}, ["-pk", "omp", "2"], "", "2 thread(s) (LAMMPS's"),
        ({"OMP_NUM_THREADS": "2"}, [], " threads 1", "1 thread(s) (threads keyword)"),
    ],
    ids=["omp1", "omp2", "pk_omp2", "keyword"],
)
def test_threads_follow_lammps(tmp_path, env, args, fix_extra, want):
    """The fluid runs on LAMMPS's OpenMP threads per rank (OMP_NUM_THREADS, -pk omp N) unless
    `threads N` is given (it used to take every core whatever LAMMPS said); the fix says how
    many the engine runs on."""
    rc, out = run_lmp(
        tmp_path,
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 10 1 NULL\ntimestep 0.01\nfix nve all nve\n"
        f"fix lb all lb/fluct {BASE}{fix_extra}\nrun 10\n",
        env={**os.environ, **env},
        args=args,
    )
    assert rc == 0, out
    assert f"Fix lb/fluct: the fluid runs on {want}" in out, out


def test_force_density_warning_names_atom_balance(tmp_path):
    """A body force with no wall warns, and says that forces on coupled atoms may balance it
    (a tethered porous medium), as a single WARNING line."""
    rc, out = run_lmp(
        tmp_path,
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 10 1 NULL\ntimestep 0.01\nfix nve all nve\n"
        f"fix lb all lb/fluct {BASE} force_density 1e-4 0 0\nrun 10\n",
    )
    assert rc == 0, out
    (line,) = [t for t in out.splitlines() if "force_density with no wall" in t]
    assert line.startswith("WARNING: Fix lb/fluct: ")
    assert "unless forces on the coupled atoms balance it" in line


def test_group_temperature_counts_dof_like_compute_temp():
    """f_ID[9] is the coupled group's temperature with LAMMPS's own dof counting (an internal
    `compute temp` on the fix's group): 3N - 3, less the 4*3 - 6 = 6 that fix rigid removes
    from a 4-atom body. It must equal a user's `compute temp` on the same group to round-off,
    and differ from the naive Σmv²/(3N k_B) (here by the factor (3N - 3 - 6)/(3N))."""
    lmp = new_lammps()
    lmp.commands_string(
        RIGID_BODY
        + f"fix nve free nve\nfix body body rigid single\nfix lb all lb/fluct {BASE}\n"
        "compute t all temp\nthermo_style custom step c_t f_lb[9]\nrun 20"
    )
    t_fix = lmp.extract_fix("lb", 0, 1, 8)
    t_user = lmp.extract_compute("t", 0, 0)
    assert t_fix == pytest.approx(t_user, rel=1e-12)
    v = by_tag(lmp, "v")
    naive = (v**2).sum() / (3 * 14)
    assert t_fix == pytest.approx(naive * 42 / (42 - 3 - 6), rel=1e-9)
    lmp.close()


def test_effective_friction_keyword():
    """`effective_friction yes` runs the engine's measurement (README, "Effective friction")
    for the fix's parameters: f_ID[11] is g and f_ID[10] Γ_eff in this box, the same numbers
    as fluctlb.effective_friction (one computation, so to round-off); g at lattice ν = 2·0.01
    = 0.02 lies above the ν = 0.04 value 17.2 (g falls with ν)."""
    lmp = new_lammps()
    lmp.commands_string(
        "units lj\nregion b block 0 6 0 6 0 6\ncreate_box 1 b\nmass 1 1.0\n"
        "create_atoms 1 random 5 1 NULL\ntimestep 0.01\nfix nve all nve\n"
        f"fix lb all lb/fluct {BASE} effective_friction yes\nrun 0"
    )
    g, gamma_box = lmp.extract_fix("lb", 0, 1, 10), lmp.extract_fix("lb", 0, 1, 9)
    lmp.close()
    want = fluctlb.effective_friction(
        5.0, agrid=1.0, tau=0.01, density=1.0, viscosity=2.0, dt=0.01, box_l=6.0
    )
    assert g == pytest.approx(want["g"], rel=1e-12)
    assert gamma_box == pytest.approx(want["gamma_eff_box"], rel=1e-12)
    assert g > 17.2
