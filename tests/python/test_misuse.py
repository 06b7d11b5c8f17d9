"""Misuse of the Python surface (issue 10): array layouts, read-only fields, validate-then-write,
two threads, Ctrl-C latency, out-of-range integers, two couplings on one fluid."""

import _thread
import threading
import time

import fluctlb
import numpy as np
import pytest
from _hosts import import_or_skip


def particles(n=6, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(0, 4, (n, 3)), rng.uniform(-0.1, 0.1, (n, 3))


# --- any memory layout (item 6) ---


@pytest.mark.parametrize(
    "layout",
    [
        np.asfortranarray,
        lambda a: np.repeat(a, 2, axis=0)[::2],  # strided view
        lambda a: np.ascontiguousarray(a[::-1])[::-1],  # negative strides
    ],
)
def test_coupling_forces_read_any_layout(layout):
    x, v = particles()
    c = fluctlb.Coupling(fluctlb.Fluid((4, 4, 4)), friction=0.5, dt=1.0)
    ref = c.forces(x, v)
    assert not layout(x).flags.c_contiguous
    c2 = fluctlb.Coupling(fluctlb.Fluid((4, 4, 4)), friction=0.5, dt=1.0)
    assert np.array_equal(c2.forces(layout(x), layout(v)), ref)
    ids = np.repeat(np.arange(6, dtype=np.uint64), 2)[::2]
    g = np.repeat(np.full(6, 0.5), 2)[::2]
    assert np.array_equal(c2.forces(x, v, ids=ids, friction=g), ref)


def test_system_and_fluid_read_any_layout():
    x, v = particles()
    s = fluctlb.System(fluctlb.Fluid((4, 4, 4)), dt=1.0, friction=0.1)
    s.add_particles(np.asfortranarray(x), velocities=np.repeat(v, 2, axis=0)[::2])
    assert np.array_equal(s.positions, x) and np.array_equal(s.velocities, v)
    f = fluctlb.Fluid((4, 3, 2))
    n = f.populations.copy()
    n[1, 2, 0, 5] += 0.01
    f.populations = np.asfortranarray(n)
    assert np.array_equal(f.populations, n)


# --- read-only fields (item 7) ---


def test_fields_are_read_only_and_assignment_works():
    f = fluctlb.Fluid((4, 4, 4))
    for name in ("density", "velocity", "pressure_tensor", "populations"):
        a = getattr(f, name)
        assert not a.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            a[0, 0, 0] = 2.0
    n = f.populations.copy()
    n[0, 0, 0, 0] += 0.1
    f.populations = n
    assert abs(f.density[0, 0, 0] - 1.1) < 1e-12


# --- an error leaves the object as it was (item 8) ---


def test_bad_populations_write_nothing():
    f = fluctlb.Fluid((8, 8, 8))
    before = f.populations
    n = before.copy()
    n[0, 0, 0, 0] += 0.1
    n[7, 7, 7, 18] = np.nan  # the last value of the last of 512 nodes
    with pytest.raises(fluctlb.ParameterError, match=r"non-finite at \(7, 7, 7\)"):
        f.populations = n
    assert np.array_equal(f.populations, before)


def test_bad_particles_and_bonds_add_nothing():
    def system():
        s = fluctlb.System(fluctlb.Fluid((6, 6, 6)), dt=0.5, friction=0.1)
        s.add_particles(np.array([[1.0, 1, 1], [2.2, 1, 1], [4.0, 4, 4]]))
        return s

    s = system()
    x = np.array([[3.0, 3, 3], [np.nan, 0, 0]])
    with pytest.raises(fluctlb.ParameterError, match="particle 4 .* must be finite"):
        s.add_particles(x)
    assert len(s) == 3
    with pytest.raises(fluctlb.ParameterError, match=r"bond = \(1, 99\)"):
        s.add_bonds(np.array([[0, 1], [1, 99]]))
    ref = system()
    s.run(20)
    ref.run(20)
    # a bond (0, 1) left behind would pull the pair together
    assert np.array_equal(s.positions, ref.positions)


# --- two threads (item 11) ---


def busy_while(target, probes, timeout=20.0):
    """Run `target` in a thread; return the exceptions of the first probe call made while it
    holds the object (BusyError expected), one per probe."""
    t = threading.Thread(target=target)
    t.start()
    end = time.time() + timeout
    seen = None
    while seen is None and time.time() < end and t.is_alive():
        try:
            probes[0]()
        except BaseException as e:  # noqa: BLE001 (a PanicException is a BaseException)
            seen = [e]
            for p in probes[1:]:
                try:
                    p()
                    seen.append(None)
                except BaseException as e2:  # noqa: BLE001
                    seen.append(e2)
    t.join()
    return seen


def test_a_fluid_stepped_in_a_thread_is_busy_not_a_panic():
    f = fluctlb.Fluid((24, 24, 24))
    seen = busy_while(
        lambda: f.step(1000),
        [
            lambda: f.density,
            f.total_mass,
            lambda: fluctlb.Coupling(f, friction=0.5, dt=1.0),
        ],
    )
    assert seen is not None, "the step thread finished before the main thread got in"
    for e in seen:
        assert isinstance(e, fluctlb.BusyError), repr(e)
        assert "Fluid is in use by another thread" in str(e)
    assert f.steps_done == 1000


def test_coupling_and_system_on_a_busy_fluid():
    f = fluctlb.Fluid((24, 24, 24))
    c = fluctlb.Coupling(f, friction=0.5, dt=1.0)
    x, v = particles()
    seen = busy_while(lambda: f.step(1000), [lambda: c.forces(x, v), c.end_step])
    assert seen is not None
    assert all(isinstance(e, fluctlb.BusyError) for e in seen), seen
    g = fluctlb.Fluid((24, 24, 24))
    s = fluctlb.System(g, dt=1.0, friction=0.1)
    s.add_particles(x)
    seen = busy_while(
        lambda: s.run(1000), [lambda: s.positions, lambda: len(s), g.total_mass]
    )
    assert seen is not None
    assert all(isinstance(e, fluctlb.BusyError) for e in seen), seen
    assert "System is in use" in str(seen[0])


# --- Ctrl-C by wall time (item 13) ---


@pytest.mark.parametrize("what", ["fluid", "system"])
def test_ctrl_c_is_seen_within_a_second_on_48_cubed(what):
    """A 48³ LB step takes a few ms here: checking every 1000 MD steps took seconds."""
    f = fluctlb.Fluid((48, 48, 48))
    if what == "system":
        s = fluctlb.System(f, dt=1.0, friction=0.1)
        s.add_particles(np.full((1, 3), 1.0))
        run = s.run
    else:
        run = f.step
    timer = threading.Timer(0.3, _thread.interrupt_main)
    t0 = time.time()
    timer.start()
    with pytest.raises(KeyboardInterrupt):
        run(10**9)
    timer.join()
    assert time.time() - t0 - 0.3 < 1.0


# --- integers out of range name the parameter (item 15) ---


@pytest.mark.parametrize(
    "make, message",
    [
        (lambda: fluctlb.Fluid((4, 4, 4), seed=-1), r"seed = -1: .*2\^64 - 1"),
        (lambda: fluctlb.Fluid((4, 4, 4), seed=2**64), r"seed = 18446744073709551616"),
        (lambda: fluctlb.Fluid((4, 4, 4), seed="a"), r"seed = a"),
        (lambda: fluctlb.Fluid((4, 4, 4), threads=-1), r"threads = -1: .*0: all cores"),
        (
            lambda: fluctlb.Coupling(fluctlb.Fluid((4, 4, 4)), 0.5, 1.0, seed=-1),
            r"seed = -1",
        ),
        (
            lambda: fluctlb.System(fluctlb.Fluid((4, 4, 4)), 1.0, 0.1, seed=-1),
            r"seed = -1",
        ),
    ],
)
def test_out_of_range_integers_are_parameter_errors(make, message):
    with pytest.raises(fluctlb.ParameterError, match=message):
        make()


def test_lbforce_seed_and_temperature_errors_name_the_parameter():
    openmm_mod = import_or_skip("fluctlb.openmm")
    lb = {
        "agrid": 0.5,
        "tau": 0.01,
        "density": 602.2,
        "viscosity": 602.2,
        "friction": 750.0,
    }
    err = openmm_mod.LBForceParameterError
    with pytest.raises(err, match="seed = -1"):
        openmm_mod.LBForce(**lb, temperature=300, seed=-1)
    with pytest.raises(err, match="threads = -1"):
        openmm_mod.LBForce(**lb, temperature=300, threads=-1)
    with pytest.raises(err, match=r"temperature = -1: .*kelvin") as e:
        openmm_mod.LBForce(**lb, temperature=-1)
    assert "kT" not in str(e.value)


# --- one coupling per fluid (item 9) ---


def test_second_coupling_or_system_on_a_fluid_is_refused():
    f = fluctlb.Fluid((4, 4, 4))
    c = fluctlb.Coupling(f, friction=0.5, dt=1.0)
    with pytest.raises(
        fluctlb.ParameterError, match="fluid = already coupled to a Coupling"
    ):
        fluctlb.Coupling(f, friction=0.5, dt=1.0)
    with pytest.raises(fluctlb.ParameterError, match="already coupled to a Coupling"):
        fluctlb.System(f, dt=1.0, friction=0.1)
    del c  # freed: the fluid may be coupled again
    s = fluctlb.System(f, dt=1.0, friction=0.1)
    with pytest.raises(fluctlb.ParameterError, match="already coupled to a System"):
        fluctlb.Coupling(f, friction=0.5, dt=1.0)
    del s
    fluctlb.Coupling(f, friction=0.5, dt=1.0)
    # a refused System (bad dt) does not leave the fluid marked
    g = fluctlb.Fluid((4, 4, 4))
    with pytest.raises(fluctlb.ParameterError, match="dt = 0.3"):
        fluctlb.System(g, dt=0.3, friction=0.1)
    fluctlb.System(g, dt=1.0, friction=0.1)
