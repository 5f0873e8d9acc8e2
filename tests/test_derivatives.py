"""Acceleration and jerk estimators (Savitzky-Golay), streaming and offline."""

import numpy as np
import pytest

from eha.conditioning.derivatives import (
    DerivativeConfig,
    SavitzkyGolayDerivative,
    acceleration,
    frequency_response,
    jerk,
    savgol_derivative,
    savgol_weights,
)

DT = 1e-3
T = np.arange(3000) * DT
CUBIC = (0.1, -0.3, 0.8, 1.7)  # a0 + a1 t + a2 t^2 + a3 t^3


def cubic(t):
    a0, a1, a2, a3 = CUBIC
    return a0 + a1 * t + a2 * t**2 + a3 * t**3


def cubic_d(t, k):
    a0, a1, a2, a3 = CUBIC
    return {2: 2 * a2 + 6 * a3 * t, 3: 6 * a3 * np.ones_like(t)}[k]


@pytest.mark.parametrize("deriv", [2, 3])
@pytest.mark.parametrize("delay", [None, 0, 10])
def test_streaming_exact_on_cubics(deriv, delay):
    est = SavitzkyGolayDerivative(deriv, DT, window=51, polyorder=3, delay=delay)
    y = est.process(cubic(T))
    d = est.delay
    ready = slice(50, None)
    # tolerance: round-off of positions ~50 m times weights ~1e6 (jerk, 51 samples)
    np.testing.assert_allclose(y[ready], cubic_d(T - d * DT, deriv)[ready], rtol=1e-4, atol=1e-4)


@pytest.mark.parametrize("deriv", [2, 3])
def test_offline_exact_on_cubics_including_edges(deriv):
    np.testing.assert_allclose(
        savgol_derivative(cubic(T), DT, deriv, 51, 3), cubic_d(T, deriv), rtol=1e-6, atol=1e-6
    )


@pytest.mark.parametrize("deriv,f", [(2, 0.5), (2, 2.0), (3, 1.0), (3, 4.0)])
def test_sine_amplitude_and_phase(deriv, f):
    """Estimate vs analytic delayed derivative; the error is the filter's
    own response (frequency_response), and small in the pass band."""
    w = 2 * np.pi * f
    x = 0.01 * np.sin(w * T)
    est = SavitzkyGolayDerivative(deriv)  # defaults: 101 samples, cubic, centred
    y = est.process(x)[200:]
    t = T[200:] - est.delay * DT
    # analytic: d^k/dt^k sin = w^k sin(w t + k pi / 2)
    basis = np.column_stack([np.sin(w * t + deriv * np.pi / 2), np.cos(w * t + deriv * np.pi / 2)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    amp = np.hypot(*coef) / (0.01 * w**deriv)
    phase = np.arctan2(coef[1], coef[0])
    h = frequency_response(est.weights, f, DT, deriv, est.delay)[0]
    assert amp == pytest.approx(abs(h), rel=1e-6)
    assert abs(phase) < 1e-6  # linear phase: the delay is exactly est.delay
    assert abs(h) > 0.9  # amplitude within 10 % up to 4 Hz


def test_streaming_equals_offline_in_interior():
    rng = np.random.default_rng(0)
    x = np.cumsum(np.cumsum(rng.standard_normal(2000))) * 1e-6
    for deriv in (2, 3):
        est = SavitzkyGolayDerivative(deriv)
        y = est.process(x)
        off = savgol_derivative(x, DT, deriv)
        d = est.delay
        np.testing.assert_allclose(y[100 + d :], off[100 : len(x) - d], rtol=1e-8, atol=1e-9 * np.abs(off).max())
    np.testing.assert_allclose(acceleration(x), savgol_derivative(x, DT, 2))
    np.testing.assert_allclose(jerk(x), savgol_derivative(x, DT, 3))


def test_step_equals_process_and_channels():
    # One kernel for every block length: any split of the stream gives the same bits.
    rng = np.random.default_rng(1)
    x = rng.standard_normal((400, 3))
    a = SavitzkyGolayDerivative(3, window=31)
    per_sample = np.array([a.step(row) for row in x[:150]])
    rest = np.vstack([a.process(x[i:i + 10]) for i in range(150, 400, 10)])
    b = SavitzkyGolayDerivative(3, window=31)
    whole = b.process(x)
    np.testing.assert_array_equal(np.vstack([per_sample, rest]), whole)
    single = SavitzkyGolayDerivative(3, window=31).process(x[:, 1])
    np.testing.assert_array_equal(whole[:, 1], single)
    # process then step continues correctly
    c = SavitzkyGolayDerivative(3, window=31)
    c.process(x[:200])
    tail = np.array([c.step(row) for row in x[200:]])
    np.testing.assert_array_equal(tail, whole[200:])
    # and equals the FIR over the padded history (the first sample repeated before the start)
    padded = np.concatenate([np.repeat(x[:1, 1], 30), x[:, 1]])
    direct = np.array([b.weights @ padded[k:k + 31] for k in range(400)])
    np.testing.assert_allclose(whole[:, 1], direct, rtol=1e-12, atol=1e-9)


def test_warmup_and_reset():
    est = SavitzkyGolayDerivative(2, window=21)
    assert float(est.step(5.0)) == pytest.approx(0.0, abs=1e-6)  # padded with the first sample
    assert not est.ready
    est.process(np.full(25, 5.0))
    assert est.ready
    est.reset()
    assert not est.ready
    assert est.process(np.zeros(0)).shape == (0,)


def test_noise_gain_monte_carlo():
    rng = np.random.default_rng(2)
    for deriv in (2, 3):
        est = SavitzkyGolayDerivative(deriv)
        y = est.process(rng.standard_normal(60000))[200:]
        assert np.std(y) == pytest.approx(est.noise_gain, rel=0.03)


def test_quantised_encoder_jerk_noise():
    """0.03 mm encoder steps on a smooth cubic: the jerk error stays at the
    quantisation noise level predicted by the noise gain."""
    q = 0.03e-3
    x = np.round(cubic(T) * 1e-2 / q) * q  # small, slow motion: many steps
    est = SavitzkyGolayDerivative(3)
    err = est.process(x)[200:] - cubic_d(T, 3)[200:] * 1e-2
    assert np.std(err) < 1.5 * est.noise_gain * q / np.sqrt(12)


def test_validation():
    with pytest.raises(ValueError):
        DerivativeConfig(deriv=1)  # velocity is eq 32 (regression.py)
    with pytest.raises(ValueError):
        SavitzkyGolayDerivative(3, polyorder=2)
    with pytest.raises(ValueError):
        SavitzkyGolayDerivative(2, window=11, delay=11)
    with pytest.raises(ValueError, match="odd"):
        savgol_derivative(np.zeros(200), DT, 2, window=100)
    with pytest.raises(ValueError, match="at least"):
        savgol_derivative(np.zeros(50), DT, 2)
    w = savgol_weights(2, DT, 11, 2)
    assert w.shape == (11,)
    assert w.sum() == pytest.approx(0.0, abs=1e-6)  # a constant has no acceleration
