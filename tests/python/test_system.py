"""fluctlb.System from Python: zero-copy read-only particle views, conservation, temperature,
polymers, and Ctrl-C."""

import signal
import subprocess
import sys
import time

import fluctlb
import numpy as np
import pytest


def tracers(n=200, kT=1e-3, seed=1):
    f = fluctlb.Fluid((10, 10, 10), viscosity=0.25, kT=kT, seed=seed)
    s = fluctlb.System(f, dt=0.5, friction=0.1, seed=seed + 1)
    x = np.random.default_rng(seed).uniform(0, 10, (n, 3))
    s.add_particles(x, masses=1.0)
    return f, s


def test_views_are_zero_copy_read_only_and_live():
    f, s = tracers(50)
    a, b = s.positions, s.positions
    assert a.shape == (50, 3) and a.dtype == np.float64
    assert np.shares_memory(a, b)
    assert not a.flags.writeable
    with pytest.raises(ValueError):
        a[0, 0] = 1.0
    before = a.copy()
    s.run(4)
    assert not np.array_equal(a, before)  # the view shows the live state
    with pytest.raises(ValueError, match="add all particles before taking numpy views"):
        s.add_particles(np.zeros((1, 3)))
    assert len(s) == 50 and s.fluid is f
    assert np.allclose(s.unwrapped % 10.0, s.positions)


def test_momentum_and_temperature_through_system():
    """Σ momentum of fluid + particles conserved to round-off; particle kT within 3 % (SE ≈ 1 %)."""
    _f, s = tracers(200)
    p0 = np.array(s.total_momentum())
    s.run(1000)
    assert np.abs(np.array(s.total_momentum()) - p0).max() < 1e-10
    t = []
    for _ in range(50):
        s.run(40)
        t.append(s.particle_temperature())
    assert abs(np.mean(t) / 1e-3 - 1) < 0.03


def test_polymer_runs_stably():
    f = fluctlb.Fluid((12, 12, 12), tau=0.01, viscosity=1 / 6 / 0.01, kT=1.0, seed=3)
    s = fluctlb.System(f, dt=0.01, friction=5.0, seed=4)
    x = np.array([[3.0 + 0.485 * i, 6.0 + 0.84 * (i % 2), 6.0] for i in range(16)])
    s.add_particles(x)
    s.add_bonds(np.array([[i, i + 1] for i in range(15)]), kind="fene", k=30.0, r0=1.5)
    s.set_pair(epsilon=1.0, sigma=1.0)
    s.run(2000, progress=False)
    assert np.isfinite(s.positions).all()
    with pytest.raises(ValueError, match="kind = spring"):
        s.add_bonds(np.array([[0, 1]]), kind="spring")


def test_ctrl_c_interrupts_a_long_step():
    code = "import fluctlb\nf = fluctlb.Fluid((32, 32, 32))\nprint('ready', flush=True)\nf.step(10**9)\n"
    p = subprocess.Popen(
        [sys.executable, "-c", code],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    assert p.stdout.readline().strip() == "ready"
    time.sleep(0.5)
    p.send_signal(signal.SIGINT)
    _out, err = p.communicate(timeout=30)
    assert "KeyboardInterrupt" in err


def test_bad_system_parameters_leave_the_fluid_intact():
    f = fluctlb.Fluid((6, 6, 6))
    with pytest.raises(fluctlb.ParameterError, match="dt = 0.3"):
        fluctlb.System(f, dt=0.3, friction=0.1)
    with pytest.raises(fluctlb.ParameterError, match="friction = 9"):
        fluctlb.System(f, dt=1.0, friction=9.0)
    assert f.shape == (6, 6, 6)


def test_checkpoint_continues_bitwise_and_refuses_other_systems(tmp_path):
    """System.save / load: a system rebuilt the same way continues bitwise (dt = 0.5, tau = 1:
    15 MD steps leave an LB step half done); views taken before the load show the loaded
    state; another particle count, a fluid-only or a damaged file is refused, changing
    nothing."""
    path = tmp_path / "run.state"
    f1, s1 = tracers(60)
    s1.run(15)
    s1.save(path)
    at_save = s1.positions.copy()
    s1.run(20)
    want = (s1.positions.copy(), s1.velocities.copy(), f1.populations.copy())

    f2, s2 = tracers(60)
    view = s2.positions
    s2.load(path)
    assert np.array_equal(
        view, at_save
    )  # the view taken before the load shows its state
    s2.run(20)
    assert np.array_equal(s2.positions, want[0])
    assert np.array_equal(s2.velocities, want[1])
    assert np.array_equal(f2.populations, want[2])
    assert s2.total_momentum() == s1.total_momentum()

    _f3, s3 = tracers(59)
    before = s3.positions.copy()
    with pytest.raises(
        fluctlb.ParameterError, match="60 particles, this system has 59"
    ):
        s3.load(path)
    assert np.array_equal(s3.positions, before)
    fluid_only = tmp_path / "fluid.state"
    f1.save(fluid_only)
    with pytest.raises(fluctlb.ParameterError, match="holds no particle state"):
        s2.load(fluid_only)
    damaged = bytearray(path.read_bytes())
    damaged[200] ^= 1
    (tmp_path / "bad.state").write_bytes(bytes(damaged))
    with pytest.raises(fluctlb.ParameterError, match="corrupted: checksum"):
        s2.load(tmp_path / "bad.state")
    assert np.array_equal(s2.positions, want[0])
