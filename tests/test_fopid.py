"""FOPID: discretisation, PID limit, exact integrator, anti-windup, bumpless changes."""

import numba
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha.control.fopid import FOPID, fopid_step
from eha.control.gains import FOPIDParams, preset

# First-order stand-in for the velocity loop: v' = (K u - v)/tau, with the
# motor time constant of the thesis (1/3 s) and ~0.01 (m/s)/V, so that
# 0.05 m/s needs 5 V.
PLANT_K = 0.01
PLANT_TAU = 1.0 / 3.0


@numba.njit(cache=True)
def _closed_loop(par, sos_f, sos_d, state, ref, fs, k, tau):
    """Exact (ZOH) first-order plant driven by the compiled FOPID kernel."""
    a = np.exp(-1.0 / (fs * tau))
    y = 0.0
    ys = np.empty(ref.shape[0])
    us = np.empty(ref.shape[0])
    for n in range(ref.shape[0]):
        u = fopid_step(par, sos_f, sos_d, state, ref[n] - y, ref[n])
        y = a * y + (1.0 - a) * k * u
        ys[n] = y
        us[n] = u
    return ys, us


def _run(ctrl, ref, k=PLANT_K, tau=PLANT_TAU):
    par, sos_f, sos_d = ctrl.kernel_data
    return _closed_loop(par, sos_f, sos_d, ctrl.state_vector, ref, ctrl.rate_hz, k, tau)


@pytest.mark.parametrize("name", ["healthy", "faulty", "pid"])
@pytest.mark.parametrize("fs", [1000.0, 100.0])
def test_discrete_matches_continuous_controller(name, fs):
    c = FOPID(preset(name), fs)
    w = np.geomspace(c.band.wb, c.band.wh, 300)
    r = c.frequency_response(w) / c.continuous_response(w)
    assert np.max(np.abs(20 * np.log10(np.abs(r)))) < 0.05
    assert np.max(np.abs(np.degrees(np.angle(r)))) < 0.25


@pytest.mark.parametrize("fs", [1000.0, 100.0])
def test_integer_orders_reduce_to_pid(fs):
    # lam = mu = 1: Kp + Ki/s + Kd w_h (s + w_b)/(s + w_h), i.e. eq 34 with the
    # derivative filtered at w_h.  Against the ideal PID the difference is
    # that filter: between 10 w_b and w_h/10 within 0.1 dB and 0.7 deg
    # (measured 0.063 dB, 0.58 deg at 1 kHz), and the discretisation error
    # only once the filter is accounted for.
    c = FOPID(preset("pid"), fs)
    kp, ki, kd = 4.0, 80.0, 0.1
    wb, wh = c.band.wb, c.band.wh
    w = np.geomspace(10 * wb, wh / 10, 300)
    s = 1j * w
    h = c.frequency_response(w)
    ideal = kp + ki / s + kd * s
    r = h / ideal
    assert np.max(np.abs(20 * np.log10(np.abs(r)))) < 0.1
    assert np.max(np.abs(np.degrees(np.angle(r)))) < 0.7
    filtered = kp + ki / s + kd * wh * (s + wb) / (s + wh)
    np.testing.assert_allclose(h, filtered, rtol=2e-3)


def test_integer_orders_time_domain_matches_pid():
    fs = 1000.0
    c = FOPID(preset("pid"), fs, u_limit=1e9)
    t = np.arange(int(10 * fs)) / fs
    e = 0.05 * np.sin(t) + 0.02 * np.sin(3 * t)
    u = np.array([c.step(ti, 1 / fs, ei) for ti, ei in zip(t, e)])
    integral = 0.05 * (1 - np.cos(t)) + 0.02 * (1 - np.cos(3 * t)) / 3
    de = 0.05 * np.cos(t) + 0.06 * np.cos(3 * t)
    ideal = 4 * e + 80 * integral + 0.1 * de
    # after the derivative filter's start-up (time constant 1/w_h = 3 ms)
    late = t > 0.05
    assert np.max(np.abs(u - ideal)[late]) < 0.01 * np.max(np.abs(ideal))


@pytest.mark.parametrize("name", ["healthy", "faulty", "pid"])
def test_zero_steady_state_error_with_exact_integrator(name):
    fs = 100.0
    c = FOPID(preset(name), fs)
    ref = np.full(int(400 * fs), 0.05)
    y, u = _run(c, ref)
    p = preset(name)
    # A direct Oustaloup s^-lam would leave e_ss = r / (1 + K C(0)) with the
    # finite DC gain C(0) = Kp + Ki w_b^-lam + Kd w_b^mu.
    wb = c.band.wb
    c0 = p.kp + p.ki * wb**-p.lam + p.kd * wb**p.mu
    e_direct = 0.05 / (1 + PLANT_K * c0)
    e_end = abs(0.05 - y[-1])
    assert e_end < 1e-6 < e_direct
    assert e_end < 1e-3 * e_direct
    assert abs(u[-1] - 0.05 / PLANT_K) < 1e-3


def test_fractional_error_tail_follows_t_power_minus_lam():
    # Loop gain ~ K Ki s^-lam at low frequency: a step error decays like
    # r t^-lam / (K Ki Gamma(1 - lam)) between the loop bandwidth and 1/w_b.
    from math import gamma

    fs = 100.0
    p = preset("faulty")
    c = FOPID(p, fs)
    y, _ = _run(c, np.full(int(30 * fs), 0.05))
    t = 30.0
    predicted = 0.05 * t**-p.lam / (PLANT_K * p.ki * gamma(1 - p.lam))
    assert abs(0.05 - y[-1]) == pytest.approx(predicted, rel=0.25)


def test_anti_windup_limits_overshoot_after_saturation():
    # 0.062 m/s needs 6.2 V of the 6.4 V range: the integrator saturates the
    # output on the way up; a slow plant makes the windup visible.
    fs = 1000.0
    ref = np.full(int(20 * fs), 0.062)
    over = {}
    sat = {}
    for aw in ("conditional", "none"):
        c = FOPID(preset("healthy"), fs, anti_windup=aw)
        y, u = _run(c, ref, tau=1.0)
        over[aw] = y.max() - 0.062
        sat[aw] = np.mean(np.abs(u) >= 6.4 - 1e-12) / fs * ref.size
        assert np.max(np.abs(u)) <= 6.4
    assert sat["none"] > 2.0  # seconds at the clamp without anti-windup
    assert over["conditional"] < 0.5 * over["none"]


def test_output_clamp_and_custom_limit():
    c = FOPID(preset("faulty"), 1000.0, u_limit=5.0)
    assert c.step(0.0, 1e-3, 1.0) == 5.0
    assert c.step(0.0, 1e-3, -10.0) == -5.0


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(-1.0, 1.0), min_size=1, max_size=200), st.sampled_from(["healthy", "faulty"]))
def test_output_always_within_limit(errors, name):
    c = FOPID(preset(name), 1000.0)
    for e in errors:
        assert abs(c.step(0.0, 1e-3, e)) <= 6.4


def _drive(c, n=3000, seed=0):
    rng = np.random.default_rng(seed)
    e = 0.01 * np.cumsum(rng.standard_normal(n)) / np.sqrt(n) + 0.02
    for ei in e:
        c.step(0.0, c.dt, ei)
    return e[-1]


@pytest.mark.parametrize("de", [0.0, 0.003, -0.01])
def test_bumpless_change_bound_is_exact(de):
    fs = 1000.0
    c = FOPID(preset("healthy"), fs)
    e_last = _drive(c)
    u_last = c.state.u_last
    new = preset("faulty")
    c.set_params(new)
    assert c.state.u_last == u_last
    u_next = c.step(0.0, c.dt, e_last + de)
    kd_d0, f0 = c.feedthrough
    v_eq = c.band.wb ** (1 - new.lam) * e_last
    predicted = (new.kp + kd_d0 + new.ki * c.dt * f0 / 2) * de + new.ki * c.dt * v_eq
    assert u_next - u_last == pytest.approx(predicted, rel=1e-9, abs=1e-12)
    if de == 0.0:
        # constant error: one ordinary integration step, well below 1 mV
        assert abs(u_next - u_last) < 1e-3


def test_non_bumpless_switch_would_jump():
    # Reference for the bound above: a fresh faulty controller fed the same
    # error history ends at a different output.
    fs = 1000.0
    a = FOPID(preset("healthy"), fs)
    b = FOPID(preset("faulty"), fs)
    e_last = _drive(a)
    _drive(b)
    a.set_params(preset("faulty"))
    jump_bumpless = abs(a.step(0.0, a.dt, e_last) - a.state.u_last)
    assert jump_bumpless < 1e-3
    assert abs(b.state.u_last - a.state.u_last) > 0.1


def test_bumpless_from_saturation_keeps_applied_output():
    c = FOPID(preset("healthy"), 1000.0)
    for _ in range(500):
        c.step(0.0, 1e-3, 1.0)
    assert c.state.u_last == 6.4
    c.set_params(preset("pid"))
    assert c.step(0.0, 1e-3, 1.0) == 6.4


def test_reset_and_state_snapshot():
    c = FOPID(preset("healthy"), 1000.0, order=3)
    for _ in range(10):
        c.step(0.0, 1e-3, 0.01)
    s = c.state
    assert s.frac_states.shape == s.deriv_states.shape == (7,)
    assert s.e_last == 0.01 and s.integral > 0
    s.frac_states[:] = 99.0  # a copy: the controller is unaffected
    assert not np.any(c.state.frac_states == 99.0)
    c.reset()
    assert c.state.integral == 0.0 and not c.state.deriv_states.any()
    first = FOPID(preset("healthy"), 1000.0, order=3).step(0.0, 1e-3, 0.02)
    assert c.step(0.0, 1e-3, 0.02) == first


def test_python_wrapper_and_kernel_agree():
    fs = 1000.0
    ref = 0.05 * (np.arange(2000) > 100)
    a = FOPID(preset("faulty"), fs)
    y_kernel, u_kernel = _run(a, ref)
    b = FOPID(preset("faulty"), fs)
    y = 0.0
    alpha = np.exp(-1.0 / (fs * PLANT_TAU))
    for n in range(ref.size):
        u = b.step(n / fs, 1 / fs, ref[n] - y)
        y = alpha * y + (1 - alpha) * PLANT_K * u
        assert u == u_kernel[n]


def test_invalid_construction_and_dt():
    p = preset("healthy")
    with pytest.raises(ValueError):
        FOPID(p, 100.0, band=(0.01, 400.0))  # above Nyquist (314 rad/s)
    with pytest.raises(ValueError):
        FOPID(p, 0.0)
    with pytest.raises(ValueError):
        FOPID(p, 1000.0, u_limit=-1.0)
    with pytest.raises(ValueError):
        FOPID(p, 1000.0, anti_windup="clamp")
    c = FOPID(p, 1000.0, band=(0.1, 200.0), order=4)
    assert (c.band.wb, c.band.wh, c.band.order) == (0.1, 200.0, 4)
    with pytest.raises(ValueError):
        c.step(0.0, 1e-2, 0.1)


def test_params_validation():
    with pytest.raises(ValueError):
        FOPIDParams(kp=0.0, ki=1.0, kd=1.0, mu=0.5, lam=0.5)
    with pytest.raises(ValueError):
        FOPIDParams(kp=1.0, ki=1.0, kd=1.0, mu=1.2, lam=0.5)
    with pytest.raises(ValueError):
        FOPIDParams(kp=1.0, ki=1.0, kd=1.0, mu=0.5, lam=0.001)
    with pytest.raises(ValueError):
        FOPIDParams(kp=1.0, ki=float("inf"), kd=1.0, mu=0.5, lam=0.5)
    with pytest.raises(ValueError):
        FOPIDParams(kp=1.0, ki=1.0, kd=1.0, mu=0.5, lam=0.5, extra=1)


# -- gain sets ------------------------------------------------------------


def test_presets_are_the_thesis_tables():
    from eha.control.gains import PRESETS

    assert PRESETS["healthy"].model_dump() == dict(kp=4.5, ki=81.5, kd=0.1, mu=0.9187, lam=0.9835)
    assert PRESETS["faulty"].model_dump() == dict(kp=10.0, ki=370.0, kd=4.0, mu=0.9, lam=0.7)
    assert PRESETS["pid"].model_dump() == dict(kp=4.0, ki=80.0, kd=0.1, mu=1.0, lam=1.0)
    with pytest.raises(KeyError, match="unknown preset"):
        preset("severe")


def test_gain_set_json_round_trip_and_toml(tmp_path):
    from eha.control.gains import GainSet, load_gain_set, save_gain_set

    gs = GainSet(sets={"a": preset("healthy"), "b": preset("faulty")}, meta={"cost": 0.201})
    path = tmp_path / "gains.json"
    save_gain_set(path, gs)
    assert load_gain_set(path) == gs
    toml = tmp_path / "gains.toml"
    toml.write_text("[meta]\nsource = 'hand'\n[sets.x]\nkp = 1.0\nki = 2.0\nkd = 0.5\nmu = 0.8\nlam = 0.9\n")
    loaded = load_gain_set(toml)
    assert loaded.sets["x"] == FOPIDParams(kp=1.0, ki=2.0, kd=0.5, mu=0.8, lam=0.9)
    assert loaded.meta == {"source": "hand"}


def test_gain_set_rejects_bad_files(tmp_path):
    from pydantic import ValidationError

    from eha.control.gains import GainSet, load_gain_set, save_gain_set

    bad = tmp_path / "bad.json"
    bad.write_text('{"sets": {"x": {"kp": 1, "ki": 1, "kd": 1, "mu": 0.5, "lam": 2.0}}}')
    with pytest.raises(ValidationError):
        load_gain_set(bad)
    typo = tmp_path / "typo.json"
    typo.write_text('{"sets": {"x": {"kp": 1, "ki": 1, "kd": 1, "mu": 0.5, "lam": 0.5}}, "sest": {}}')
    with pytest.raises(ValidationError):
        load_gain_set(typo)
    with pytest.raises(ValueError):
        load_gain_set(tmp_path / "gains.yaml")
    with pytest.raises(ValueError):
        save_gain_set(tmp_path / "g.toml", GainSet(sets={"a": preset("pid")}))
    with pytest.raises(ValidationError):
        GainSet(sets={})


@pytest.mark.parametrize("fs, tol", [(1000.0, 1e-3), (100.0, 5e-3)])
def test_integer_orders_match_classic_pid_module(fs, tol):
    # eq 34 PID of eha.control.pid (backward Euler) with its derivative on the
    # error, filtered at Tf = 1/w_h like the mu = 1 Oustaloup limit: the two
    # differ by the discretisation (Tustin vs backward Euler), O(dt).
    from eha.control.pid import PID, PIDGains

    c = FOPID(preset("pid"), fs, u_limit=1e9)
    pid = PID(PIDGains(kp=4.0, ki=80.0, kd=0.1, u_limit=1e9, tf=1.0 / c.band.wh, derivative_on="error"))
    t = np.arange(int(10 * fs)) / fs
    e = 0.05 * np.sin(t) + 0.02 * np.sin(3 * t) + 0.01 * np.sin(20 * t)
    u_fo = np.array([c.step(ti, 1 / fs, ei) for ti, ei in zip(t, e)])
    u_pid = np.array([pid.step(ti, 1 / fs, ei, 0.0) for ti, ei in zip(t, e)])
    late = t > 0.1  # the PID suppresses the first-sample derivative kick
    assert np.max(np.abs(u_fo - u_pid)[late]) < tol * np.max(np.abs(u_pid))


params_st = st.builds(
    FOPIDParams,
    kp=st.floats(0.1, 200.0),
    ki=st.floats(0.1, 400.0),
    kd=st.floats(0.1, 10.0),
    mu=st.floats(0.01, 1.0),
    lam=st.floats(0.01, 1.0),
)


@settings(max_examples=30, deadline=None)
@given(params_st, params_st, st.floats(-0.02, 0.02), st.integers(0, 2**16))
def test_bumpless_bound_for_random_parameters(old, new, de, seed):
    c = FOPID(old, 100.0)
    rng = np.random.default_rng(seed)
    for e in 0.005 * rng.standard_normal(200):
        c.step(0.0, c.dt, e)
    e_last, u_last = c.state.e_last, c.state.u_last
    c.set_params(new)
    u_next = c.step(0.0, c.dt, e_last + de)
    kd_d0, f0 = c.feedthrough
    v_eq = c.band.wb ** (1 - new.lam) * e_last
    predicted = u_last + (new.kp + kd_d0 + new.ki * c.dt * f0 / 2) * de + new.ki * c.dt * v_eq
    assert u_next == pytest.approx(float(np.clip(predicted, -6.4, 6.4)), rel=1e-9, abs=1e-9)


def test_derivative_on_measurement_removes_only_the_reference_kick():
    # From rest, a reference step r with the measurement at 0: c = 1 adds the
    # derivative's feed-through Kd d0 r to the first output, c = 0 nothing.
    r = 0.05
    on_error = FOPID(preset("faulty"), 1000.0)
    on_meas = FOPID(preset("faulty"), 1000.0, derivative_weight=0.0)
    kd_d0, _ = on_error.feedthrough
    u1 = on_error.step(0.0, 1e-3, r, r)
    u0 = on_meas.step(0.0, 1e-3, r, r)
    assert kd_d0 * r > 12.0  # the 0.05 m/s kick asks for twice the clamp
    assert u1 == 6.4
    assert u0 == pytest.approx(r * (on_meas.params.kp + on_meas.params.ki * 1e-3 * on_meas.feedthrough[1] / 2),
                               rel=1e-12)


@settings(max_examples=25, deadline=None)
@given(st.floats(0.0, 1.0), st.integers(0, 2**16))
def test_derivative_weight_does_not_change_the_response_to_the_measurement(c, seed):
    # With r = 0 the derivative input c r - y is -y = e for every weight.
    y = 0.01 * np.random.default_rng(seed).standard_normal(300)
    a = FOPID(preset("faulty"), 1000.0)
    b = FOPID(preset("faulty"), 1000.0, derivative_weight=c)
    ua = [a.step(0.0, 1e-3, -v, 0.0) for v in y]
    ub = [b.step(0.0, 1e-3, -v, 0.0) for v in y]
    np.testing.assert_array_equal(ua, ub)


@pytest.mark.parametrize("de", [0.0, 0.003])
def test_bumpless_change_with_derivative_on_measurement(de):
    # The derivative filter restarts at its equilibrium for e_last - r_last,
    # so the bound of set_params holds for a constant reference.
    c = FOPID(preset("healthy"), 1000.0, derivative_weight=0.0)
    rng = np.random.default_rng(5)
    r = 0.05
    for v in 0.05 + 0.004 * np.cumsum(rng.standard_normal(2000)) / 40:
        c.step(0.0, c.dt, r - v, r)
    e_last, u_last = c.state.e_last, c.state.u_last
    assert c.state.r_last == r
    new = preset("faulty")
    c.set_params(new)
    u_next = c.step(0.0, c.dt, e_last + de, r)
    kd_d0, f0 = c.feedthrough
    predicted = (new.kp + kd_d0 + new.ki * c.dt * f0 / 2) * de + new.ki * c.dt * c.band.wb ** (1 - new.lam) * e_last
    assert u_next - u_last == pytest.approx(predicted, rel=1e-9, abs=1e-12)


def test_derivative_weight_is_validated():
    with pytest.raises(ValueError, match="derivative_weight"):
        FOPID(preset("faulty"), 1000.0, derivative_weight=1.5)
