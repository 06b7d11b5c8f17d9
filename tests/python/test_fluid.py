"""The Python bindings: API behaviour and the engine's physics checks in short form, so the
bindings are proven to pass the right data."""

import subprocess
from pathlib import Path

import fluctlb
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

ROOT = Path(__file__).resolve().parents[2]


def test_shapes_dtypes_and_tables():
    f = fluctlb.Fluid((6, 5, 4), kT=1e-4, seed=1)
    assert f.shape == (6, 5, 4)
    assert f.density.shape == (6, 5, 4) and f.density.dtype == np.float64
    assert f.velocity.shape == (6, 5, 4, 3)
    assert f.pressure_tensor.shape == (6, 5, 4, 3, 3)
    assert f.populations.shape == (6, 5, 4, 19)
    c, w = fluctlb.D3Q19_VELOCITIES, fluctlb.D3Q19_WEIGHTS
    assert c.shape == (19, 3) and w.shape == (19,)
    assert abs(w.sum() - 1) < 1e-15 and np.allclose((w[:, None] * c).sum(0), 0)
    # populations sum to the density, their first moment to the momentum (no force)
    n = f.populations
    assert np.allclose(n.sum(-1), f.density, rtol=0, atol=1e-14)
    f.step(3)
    assert f.steps_done == 3


def test_populations_round_trip_and_errors():
    f = fluctlb.Fluid((4, 4, 4))
    n = f.populations.copy()
    n[1, 2, 3, 7] += 0.01
    f.populations = n
    assert np.array_equal(f.populations, n)
    with pytest.raises(ValueError, match=r"populations = shape \[4, 4, 19\]"):
        f.populations = np.zeros((4, 4, 19))


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"viscosity": -1.0}, "viscosity = -1"),
        ({"kT": -1.0}, "kT = -1"),
        ({"agrid": 0.0}, "agrid = 0"),
        ({"ghost_modes": "mrt"}, "ghost_modes = mrt"),
        ({"noise": "pink"}, "noise = pink"),
        ({"shape": (4, 0, 4)}, r"shape\[y\] = 0"),
    ],
)
def test_bad_parameters_raise_parameter_error(kwargs, message):
    shape = kwargs.pop("shape", (4, 4, 4))
    with pytest.raises(fluctlb.ParameterError, match=message) as e:
        fluctlb.Fluid(shape, **kwargs)
    assert isinstance(e.value, ValueError) and isinstance(e.value, fluctlb.FluctlbError)


def test_unstable_run_names_the_step():
    f = fluctlb.Fluid((4, 4, 4), force_density=(0.05, 0, 0))
    with pytest.raises(fluctlb.UnstableError, match="speed of sound") as e:
        f.step(100)
    assert 10 <= e.value.step <= 12


def test_walls_and_solids():
    f = fluctlb.Fluid((4, 4, 8), force_density=(1e-6, 0, 0))
    f.add_wall("zlo")
    mask = np.zeros((4, 4, 8), dtype=bool)
    mask[0, 0, 3] = True
    f.set_solid(mask)
    m0 = f.total_mass()
    f.step(50)
    assert abs(f.total_mass() / m0 - 1) < 1e-12
    with pytest.raises(ValueError, match="face = top"):
        f.add_wall("top")
    with pytest.raises(ValueError, match="mask = shape"):
        f.set_solid(np.zeros((4, 4, 4), dtype=bool))


def test_equipartition_short():
    """<j²> = ρkT(1−1/N) per component; 100 snapshots of 12³ nodes give a relative standard
    error ≈ √(2/(3·1728·100)) ≈ 0.2 % (more with time correlation); tolerance 2 %."""
    f = fluctlb.Fluid((12, 12, 12), viscosity=0.25, kT=1e-4, seed=4)
    f.step(200)
    vals = []
    for _ in range(100):
        f.step(4)
        vals.append((f.density[..., None] * f.velocity**2).mean())
    n = 12**3
    assert abs(np.mean(vals) / (1e-4 * (1 - 1 / n)) - 1) < 0.02


def test_coupling_momentum_and_temperature():
    """Fluid + particle momentum conserved to round-off (k = 2); particle kT within 3 %
    (300 particles, 60 snapshots: SE ≈ 0.7 %)."""
    f = fluctlb.Fluid((10, 10, 10), kT=1e-3, viscosity=0.25, seed=2)
    c = fluctlb.Coupling(f, friction=0.1, dt=0.5, seed=3)
    assert c.steps_per_lb == 2
    rng = np.random.default_rng(1)
    x = rng.uniform(0, 10, (300, 3))
    v = np.zeros((300, 3))
    ids = np.arange(300, dtype=np.uint64)
    m, dt = 1.0, 0.5
    force = np.zeros((300, 3))
    p0 = None
    temps = []
    for step in range(3000):
        v += 0.5 * dt * force / m
        x = (x + dt * v) % 10.0
        force = c.forces(x, v, ids=ids)
        v += 0.5 * dt * force / m
        c.end_step()
        # conserved: Σmv + the owed half kick + fluid momentum with all queued momentum
        p = (
            m * v.sum(0)
            + 0.5 * dt * force.sum(0)
            + np.array(f.total_momentum())
            + 0.5 * np.array(f.pending_momentum())
        )
        if p0 is None:
            p0 = p
        if step >= 1000 and step % 30 == 0:
            temps.append(m * (v**2).mean())
    assert np.abs(p - p0).max() < 1e-10
    assert abs(np.mean(temps) / 1e-3 - 1) < 0.03


def test_forces_checks_arrays():
    f = fluctlb.Fluid((4, 4, 4))
    c = fluctlb.Coupling(f, friction=0.5, dt=1.0)
    with pytest.raises(ValueError, match=r"positions = shape \[5, 2\]"):
        c.forces(np.zeros((5, 2)), np.zeros((5, 2)))
    with pytest.raises(ValueError, match="velocities = length 4"):
        c.forces(np.zeros((5, 3)), np.zeros((4, 3)))
    with pytest.raises(ValueError, match="must be finite"):
        c.forces(np.full((1, 3), np.nan), np.zeros((1, 3)))
    with pytest.raises(
        TypeError,
        match=r"positions must be a float64 .* shape \(2, 3\) and dtype float32",
    ):
        c.forces(np.zeros((2, 3), dtype=np.float32), np.zeros((2, 3)))
    with pytest.raises(TypeError, match="velocities must be a float64 .* got list"):
        c.forces(np.zeros((2, 3)), [[0, 0, 0], [0, 0, 0]])


@settings(max_examples=40, deadline=None)
@given(
    st.lists(
        st.tuples(
            *[st.floats(-20, 20, allow_nan=False)] * 3,
            *[st.floats(-1, 1, allow_nan=False)] * 3,
        ),
        min_size=1,
        max_size=20,
    )
)
def test_forces_property_momentum_goes_to_the_fluid(rows):
    """For any particles (anywhere, periodic images included) at kT = 0: F = −Γ(v − u) with the
    fluid at rest, and the fluid receives exactly −ΣF·dt."""
    a = np.array(rows, dtype=np.float64)
    x, v = np.ascontiguousarray(a[:, :3]), np.ascontiguousarray(a[:, 3:])
    f = fluctlb.Fluid((5, 4, 3))
    c = fluctlb.Coupling(f, friction=0.7, dt=1.0)
    force = c.forces(x, v)
    assert force.shape == x.shape
    assert np.allclose(force, -0.7 * v, atol=1e-15)
    # total_momentum counts half of the pending force
    assert np.allclose(np.array(f.total_momentum()), -0.5 * force.sum(0), atol=1e-14)


def test_python_and_cli_give_bitwise_the_same_fluid(tmp_path):
    cfg = tmp_path / "c.toml"
    cfg.write_text(
        '[fluid]\nshape = [8, 6, 4]\nviscosity = 0.2\nkT = 1e-4\nseed = 9\nnoise = "uniform"\n'
        "[run]\nsteps = 25\noutput_every = 25\n"
    )
    out = tmp_path / "o"
    subprocess.run(
        [
            str(ROOT / "target/release/fluctlb"),
            "run",
            str(cfg),
            "--out",
            str(out),
            "--quiet",
        ],
        check=True,
        capture_output=True,
    )
    cli = np.load(out / "fields" / "velocity_00000025.npy")
    f = fluctlb.Fluid((8, 6, 4), viscosity=0.2, kT=1e-4, seed=9, noise="uniform")
    f.step(25)
    assert np.array_equal(f.velocity, cli)


def test_pressure_tensor_is_the_viscous_stress():
    # Couette flow, lattice nu = 0.3: P_xz = -eta U/H; the raw moment is (nu + 1/6)/nu larger.
    nu, h, uw = 0.3, 8, 0.01
    f = fluctlb.Fluid((4, 1, h), viscosity=nu)
    f.add_wall("zhi", (uw, 0.0, 0.0))
    f.step(3000)
    p, raw = f.pressure_tensor[..., 0, 2], f.pressure_tensor_raw[..., 0, 2]
    assert np.allclose(p, -nu * uw / h, rtol=1e-4, atol=0)
    assert np.allclose(raw, p * (nu + 1 / 6) / nu, rtol=1e-4, atol=0)


def test_save_load_round_trip_and_refusals(tmp_path):
    """Fluid.save / Fluid.load: bitwise continuation; another kT or a damaged file is refused
    with the parameter or the fault named, changing nothing."""
    path = tmp_path / "fluid.state"
    f = fluctlb.Fluid((4, 3, 5), kT=1e-4, seed=3)
    f.step(3)
    f.save(path)
    g = fluctlb.Fluid((4, 3, 5), kT=1e-4, seed=3)
    g.load(str(path))
    assert g.steps_done == 3
    f.step(2)
    g.step(2)
    assert np.array_equal(f.populations, g.populations)
    h = fluctlb.Fluid((4, 3, 5), kT=2e-4, seed=3)
    with pytest.raises(fluctlb.ParameterError, match="checkpoint has kT = 0.0001"):
        h.load(path)
    data = bytearray(path.read_bytes())
    data[500] ^= 1
    path.write_bytes(bytes(data))
    with pytest.raises(fluctlb.ParameterError, match="corrupted: checksum"):
        h.load(path)
    path.write_bytes(bytes(data[:100]))
    with pytest.raises(fluctlb.FluctlbIOError, match="truncated"):
        h.load(path)
    assert h.steps_done == 0


# --- the one parameter schema (issue 13 item 4) ---


def _stub_defaults(cls_name):
    """Keyword defaults of `cls_name.__new__` as written in _native.pyi."""
    import ast

    tree = ast.parse((ROOT / "python/fluctlb/_native.pyi").read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ClassDef) and node.name == cls_name:
            new = next(f for f in node.body if getattr(f, "name", "") == "__new__")
            args = new.args
            return {
                a.arg: eval(compile(ast.Expression(d), "pyi", "eval"))
                for a, d in zip(args.kwonlyargs, args.kw_defaults)
            }
    raise AssertionError(cls_name)


def _as_text(v):
    """A stub default as the engine writes it (parameter_defaults)."""
    if v is None:
        return "none"
    if isinstance(v, tuple):
        return " ".join(_as_text(x) for x in v)
    if isinstance(v, float):
        return repr(v).removesuffix(".0") if v == int(v) else repr(v)
    return str(v)


def test_stub_defaults_are_the_engines():
    """Every keyword of Fluid, Coupling and System in the stub, with the engine's default: the
    stub documents the schema and cannot drift from it."""
    d = fluctlb._native.parameter_defaults()
    fluid = _stub_defaults("Fluid")
    assert set(fluid) == set(d["fluid"]) - {"shape"}
    for k, v in fluid.items():
        assert _as_text(v) == d["fluid"][k], k
    for cls in ("Coupling", "System"):
        kw = _stub_defaults(cls)
        assert set(kw) == set(d["coupling"]) - {"friction", "dt"}, cls
        for k, v in kw.items():
            assert _as_text(v) == d["coupling"][k], (cls, k)


def test_keywords_go_to_the_engine_parser():
    with pytest.raises(fluctlb.ParameterError, match="unknown keyword 'viscosty'") as e:
        fluctlb.Fluid((4, 4, 4), viscosty=0.1)
    for k in ("agrid", "viscosity", "precision", "threads"):
        assert k in str(e.value)
    with pytest.raises(fluctlb.ParameterError, match="unknown keyword 'friction'"):
        fluctlb.Fluid((4, 4, 4), friction=1.0)
    with pytest.raises(fluctlb.ParameterError, match="unknown keyword 'colour'"):
        fluctlb.Coupling(fluctlb.Fluid((4, 4, 4)), 0.5, 1.0, colour="blue")
    with pytest.raises(
        fluctlb.ParameterError, match="viscosity expects a number, got 'abc'"
    ):
        fluctlb.Fluid((4, 4, 4), viscosity="abc")
    with pytest.raises(
        fluctlb.ParameterError, match=r"force_density expects 3 numbers, got '1 2'"
    ):
        fluctlb.Fluid((4, 4, 4), force_density=(1, 2))
    with pytest.raises(fluctlb.ParameterError, match="seed = 1.5"):
        fluctlb.Fluid((4, 4, 4), seed=1.5)
    # numpy scalars and arrays, lists; the alias of the LAMMPS keyword
    f = fluctlb.Fluid(
        np.array([4, 4, 4]),
        viscosity=np.float32(0.25),
        seed=np.uint64(2**64 - 1),
        force_density=[0, 0, 1e-6],
        ghost="trt",
    )
    assert f.shape == (4, 4, 4)


def test_keywords_give_the_same_fluid_as_the_defaults():
    """Fluid(shape) and Fluid(shape, **every default written out) run bitwise alike."""
    d = fluctlb._native.parameter_defaults()["fluid"]
    kw = {k: v for k, v in d.items() if k != "shape"}  # the engine's own text
    a = fluctlb.Fluid((6, 5, 4), kT=1e-4, seed=3)
    b = fluctlb.Fluid((6, 5, 4), **{**kw, "kT": 1e-4, "seed": 3})
    a.step(5)
    b.step(5)
    assert np.array_equal(a.populations, b.populations)
