"""Regression velocity (eq 32 with the squared denominator)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha.conditioning.regression import (StreamingRegression, regression_block, regression_state,
                                         regression_velocity)


@given(slope=st.floats(-1.0, 1.0), icpt=st.floats(-0.3, 0.3), window=st.integers(2, 120))
@settings(max_examples=30, deadline=None)
def test_exact_on_lines(slope, icpt, window):
    dt = 1e-3
    x = icpt + slope * dt * np.arange(300)
    v = regression_velocity(x, dt, window)
    np.testing.assert_allclose(v[1:], slope, atol=1e-9)
    reg = StreamingRegression(window, dt)
    vs = np.array([reg.update(xi) for xi in x])
    np.testing.assert_allclose(vs[1:], slope, atol=1e-9)


def test_matches_numpy_polyfit_on_random_data():
    rng = np.random.default_rng(1)
    x = np.cumsum(rng.standard_normal(400)) * 1e-4
    v = regression_velocity(x, 1e-3, 100)
    for i in (1, 5, 99, 100, 250, 399):
        lo = max(0, i - 99)
        t = np.arange(lo, i + 1) * 1e-3
        assert v[i] == pytest.approx(np.polyfit(t, x[lo:i + 1], 1)[0], rel=1e-9, abs=1e-12)


def test_streaming_equals_offline_over_long_run():
    rng = np.random.default_rng(2)
    x = 0.2 + np.cumsum(rng.standard_normal(20000)) * 3e-5
    x = np.round(x / 3e-5) * 3e-5  # encoder-like quantised positions
    reg = StreamingRegression(100, 1e-3)
    vs = np.array([reg.update(xi) for xi in x])
    np.testing.assert_allclose(vs, regression_velocity(x, 1e-3, 100), rtol=0, atol=1e-10)


def test_block_equals_steps():
    # The denoiser pushes blocks of any length; each must give the per-sample slopes exactly.
    rng = np.random.default_rng(3)
    x = 0.2 + np.cumsum(rng.standard_normal(700)) * 3e-5
    reg = StreamingRegression(100, 1e-3)
    per_sample = np.array([reg.update(xi) for xi in x])
    buf, state = regression_state(100)
    blocks = []
    for lo, hi in ((0, 1), (1, 11), (11, 250), (250, 700)):
        out = np.empty(hi - lo)
        regression_block(buf, state, x[lo:hi], 1e-3, out)
        blocks.append(out)
    np.testing.assert_array_equal(np.concatenate(blocks), per_sample)


def test_delay_and_reset():
    reg = StreamingRegression(100, 1e-3)
    assert reg.delay == pytest.approx(0.0495)
    for k in range(10):
        reg.update(k * 1.0)
    reg.reset()
    assert reg.update(5.0) == 0.0
    with pytest.raises(ValueError):
        StreamingRegression(1, 1e-3)
