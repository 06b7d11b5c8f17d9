"""Fluid(precision=...) from Python (issue 12): f32 storage of n_i - w_i rho with f64 arithmetic.
The physics of f32 storage is tested in tests/precision.rs; here the keyword, the property, the
fields and the checkpoint refusal across precisions."""

import fluctlb
import numpy as np
import pytest


def test_f32_fluid_runs_and_matches_f64_closely(tmp_path):
    kw = {
        "shape": (8, 6, 5),
        "viscosity": 0.1,
        "kT": 1e-4,
        "seed": 7,
        "force_density": (1e-5, 0, 0),
    }
    f64 = fluctlb.Fluid(**kw)
    f32 = fluctlb.Fluid(**kw, precision="f32")
    assert (f64.precision, f32.precision) == ("f64", "f32")
    f64.step(50)
    f32.step(50)
    # The same noise, the storage rounded to 2^-24 of delta = n - w rho per step: the two runs
    # agree far below the thermal velocity sqrt(kT/rho) = 0.01 (bound 1e-6: 50 steps of
    # O(2^-24) relative rounding of delta ~ 1e-2).
    dv = np.abs(f32.velocity - f64.velocity).max()
    assert 0 < dv < 1e-6, dv
    # The mean momentum gained from the body force is the same (mass drift only at f32 round-off).
    assert np.allclose(
        f32.velocity[..., 0].mean(), f64.velocity[..., 0].mean(), rtol=1e-4
    )
    path = tmp_path / "f32.ckpt"
    f32.save(path)
    again = fluctlb.Fluid(**kw, precision="f32")
    again.load(path)
    assert np.array_equal(again.populations, f32.populations)
    with pytest.raises(fluctlb.ParameterError, match="precision"):
        fluctlb.Fluid(**kw).load(path)


def test_bad_precision_is_refused_by_name():
    with pytest.raises(fluctlb.ParameterError, match=r"precision = f16.*f64.*f32"):
        fluctlb.Fluid(shape=(4, 4, 4), precision="f16")
