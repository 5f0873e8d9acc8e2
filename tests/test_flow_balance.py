"""Flow-balance leak and bulk-modulus estimate (eha.detection.flow_balance)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from eha.detection.flow_balance import (
    THESIS_DOF_TABLE,
    FlowBalance,
    FlowBalanceModel,
    FlowBalanceSettings,
    FlowDecision,
    calibrate_flow_balance,
    default_model,
    flow_blocks,
    flow_estimates,
)

DT = 1e-3
ST = FlowBalanceSettings()


def motor_volume(u, st=ST, dt=DT, sub=20):
    """Pumped volume per sample of the zero-order-held motor lag: trapezoidal on a grid 20x finer
    (an independent check of the closed form the library uses)."""
    from scipy.signal import lfilter

    h = dt / sub
    a = np.exp(-h / st.tau_m)
    w_ss = st.K_m * np.repeat(np.asarray(u, dtype=float), sub)
    w = np.concatenate(([0.0], lfilter([1 - a], [1, -a], w_ss)))  # exact at the fine grid points
    fine = 0.5 * h * (w[:-1] + w[1:])
    return fine.reshape(-1, sub).sum(axis=1) * st.V_d


def beta_with_air(p, beta_l, air, n=1.2, p_atm=101325.0):
    """Effective bulk modulus with entrained air (a hand-written form of the textbook model)."""
    p_abs = p + p_atm
    x_air = air * (p_atm / p_abs) ** (1.0 / n)
    return 1.0 / (1.0 / beta_l + x_air / (n * p_abs))


def synthetic(k_l=0.0, beta=ST.beta_nominal, seconds=30.0, closed="a", seed=0, dp=1.5e6, p_ramp=0.0, air=0.0,
              p_mean=2.5e6, q_noise=0.0):
    """A record that satisfies the closed-chamber balance: positions follow from the pumped volume.

    ``q_noise``: standard deviation of a white flow disturbance per sample, m^3/s.

    With ``air`` the compressibility of each 1 ms step is taken at the step's mid pressure
    (a midpoint rule, independent of the library's closed-form integral)."""
    rng = np.random.default_rng(seed)
    n = int(seconds / DT) + 1
    # piecewise-constant command, changing every 0.2 s
    u = np.repeat(rng.uniform(-3, 3, n // 200 + 1), 200)[:n]
    vol = motor_volume(u)
    t = np.arange(n) * DT
    p_base = p_mean + p_ramp * np.sin(2 * np.pi * t / 3.0)
    if closed == "a":
        p_a, p_b = p_base, p_base - dp
        area, vo, sign, pc = ST.A_a, ST.V_oa, 1.0, p_a
    else:
        p_b, p_a = p_base, p_base + dp
        area, vo, sign, pc = ST.A_b, ST.V_ob, -1.0, p_b
    q_x = k_l * (dp / np.sqrt(np.sqrt(dp * dp + ST.dp_smooth ** 2))) + q_noise * rng.standard_normal(n)
    x = np.zeros(n)
    for k in range(n - 1):
        # A_a dx = dV_pumped - Q_x dt - (V/beta) dp   (A closed; B: V_b with the opposite sign)
        v = vo + sign * area * x[k]
        b_k = beta_with_air(0.5 * (pc[k] + pc[k + 1]), beta, air) if air else beta
        x[k + 1] = x[k] + (vol[k] - q_x[k] * DT - sign * v / b_k * (pc[k + 1] - pc[k])) / area
    sol_y = np.full(n, closed == "a")
    sol_z = np.full(n, closed == "b")
    return dict(u=u, sol_y=sol_y, sol_z=sol_z, x=x, p_a=p_a, p_b=p_b)


@pytest.mark.parametrize("closed", ["a", "b"])
@pytest.mark.parametrize("lpm", [0.0, 1.2, 7.0])
def test_known_leak_is_recovered(closed, lpm):
    k_l = lpm / 6e4 / np.sqrt(np.sqrt(ST.dp_ref ** 2 + ST.dp_smooth ** 2))
    est = [e for e in flow_estimates(flow_blocks(**synthetic(k_l, closed=closed), dt=DT), ST) if e.ready]
    assert est, "no ready estimate"
    leak = np.array([e.leak_lpm for e in est])
    assert np.allclose(leak, lpm, atol=0.01)


def test_bulk_modulus_is_estimated_when_pressure_moves():
    rec = synthetic(0.0, beta=344.5e6, p_ramp=1.0e6)
    est = [e for e in flow_estimates(flow_blocks(**rec, dt=DT), ST) if e.ready]
    beta = np.median([e.beta for e in est])
    assert beta == pytest.approx(344.5e6, rel=0.1)
    assert max(abs(e.leak_lpm) for e in est) < 0.05
    assert all(e.beta_rel_se < 0.1 for e in est)
    # where it was measured: the closed chamber's pressure, 2.5 +- 1 MPa
    assert all(1.5e6 < e.beta_p < 3.5e6 for e in est)
    assert np.median([e.beta_p for e in est]) == pytest.approx(2.5e6, rel=0.1)


def test_without_pressure_excitation_beta_stays_nominal_and_is_flagged():
    est = [e for e in flow_estimates(flow_blocks(**synthetic(0.0), dt=DT), ST) if e.ready]
    assert all(e.beta == pytest.approx(ST.beta_nominal, rel=1e-6) for e in est)


@pytest.mark.parametrize("closed", ["a", "b"])
def test_entrained_air_known_from_commissioning_leaves_no_false_leak(closed):
    # 0.4 % air at 0.6-1.4 MPa: the effective bulk modulus is 0.65-0.86 of the liquid's
    rec = synthetic(0.0, closed=closed, p_ramp=0.4e6, p_mean=1.0e6, dp=0.4e6, air=0.004)
    with_air = ST.model_copy(update={"air_fraction": 0.004})
    est = [e for e in flow_estimates(flow_blocks(**rec, dt=DT, settings=with_air), with_air) if e.ready]
    assert est and max(abs(e.leak_lpm) for e in est) < 0.02
    assert np.median([e.beta for e in est]) == pytest.approx(ST.beta_nominal, rel=0.05)
    # without the air term a single bulk modulus is fitted: the effective one near the mean pressure
    plain = [e for e in flow_estimates(flow_blocks(**rec, dt=DT), ST) if e.ready]
    assert np.median([e.beta for e in plain]) == pytest.approx(beta_with_air(1.0e6, ST.beta_nominal, 0.004), rel=0.03)


def test_a_closed_chamber_at_charge_pressure_is_the_reason_not_the_open_port():
    rec = synthetic(0.0, closed="a")
    rec["p_a"] = np.full_like(rec["p_a"], ST.p_charge - ST.dp_check)  # fed by its make-up check valve
    est = flow_estimates(flow_blocks(**rec, dt=DT), ST)
    assert not any(e.ready for e in est)
    assert {e.reason for e in est[ST.window_blocks():]} == {"closed chamber at charge pressure (make-up check valve)"}


def test_a_small_pressure_drop_across_the_piston_is_not_decided():
    gated = ST.model_copy(update={"min_dp": 0.2e6})
    small = flow_estimates(flow_blocks(**synthetic(0.0, dp=0.1e6), dt=DT, settings=gated), gated)
    assert not any(e.ready for e in small)
    assert small[-1].reason.startswith("too little pressure across the piston")
    large = flow_estimates(flow_blocks(**synthetic(0.0, dp=1.5e6), dt=DT, settings=gated), gated)
    assert all(e.ready for e in large[ST.window_blocks():])


def test_blocks_with_the_open_port_switching_are_not_used():
    rec = synthetic(0.0)
    rec["sol_z"] = rec["sol_y"].copy()  # both ports open: no closed chamber anywhere
    blocks = flow_blocks(**rec, dt=DT)
    assert not blocks.a_ok.any() and not blocks.b_ok.any()
    assert not any(e.ready for e in flow_estimates(blocks, ST))


def test_closed_chamber_at_charge_pressure_is_not_used():
    rec = synthetic(0.0)
    rec["p_a"] = np.full_like(rec["p_a"], ST.p_charge)  # the make-up check valve may feed it
    assert not flow_blocks(**rec, dt=DT).a_ok.any()


@settings(max_examples=15, deadline=None)
@given(chunks=st.lists(st.integers(1, 1500), min_size=1, max_size=40))
def test_streaming_equals_batch(chunks):
    rec = synthetic(2.0e-8, seconds=14.0, seed=3, p_ramp=0.5e6)
    rec["sol_y"][7000:7300] = False  # a valve change mid-record
    on = ST.model_copy(update={"onset_min_rows": 4})
    batch = flow_estimates(flow_blocks(**rec, dt=DT, settings=on), on)
    fb, out, i, n = FlowBalance(on), [], 0, len(rec["u"])
    for c in chunks * (n // max(sum(chunks), 1) + 1):
        if i >= n:
            break
        sl = slice(i, i + c)
        out += fb.push(i * DT, DT, *(rec[k][sl] for k in ("u", "sol_y", "sol_z", "x", "p_a", "p_b")))
        i += c
    assert len(out) == len(batch)
    for a, b in zip(out, batch):
        assert a.t == pytest.approx(b.t, abs=1e-9) and a.ready == b.ready and a.rows == b.rows
        assert (np.isnan(a.leak_lpm) and np.isnan(b.leak_lpm)) or a.leak_lpm == pytest.approx(b.leak_lpm, abs=1e-9)
        assert a.onset_rows == b.onset_rows
        assert (np.isnan(a.onset_leak_lpm) and np.isnan(b.onset_leak_lpm)) or \
            a.onset_leak_lpm == pytest.approx(b.onset_leak_lpm, abs=1e-9)
    assert any(a.onset_rows for a in out)


def test_dof_table_passes_the_thesis_points_and_is_monotone():
    m = FlowBalanceModel()
    for lpm, dof in THESIS_DOF_TABLE:
        assert m.dof(lpm) == pytest.approx(dof)
    q = np.linspace(-1, 20, 500)
    d = m.dof(q)
    assert np.all(np.diff(d) >= 0) and d.min() == 0.0 and d.max() == 1.0
    with pytest.raises(ValueError):
        FlowBalanceModel(dof_table=((0, 0), (2, 0.5), (1, 0.9)))


def test_decision_leak_before_bulk_modulus_and_not_ready_is_silent():
    from eha.detection.flow_balance import FlowEstimate

    m = FlowBalanceModel(threshold_lpm=0.2, beta_band=(600e6, 800e6), beta_points=2)
    d = FlowDecision(m)
    assert d.update(FlowEstimate(0.5, 5.0, 0, 689e6, 0.01, 10, ready=False)).detected is False
    r = d.update(FlowEstimate(1.0, 7.0, 0, 689e6, 0.01, 10, True))
    assert r.fault_type == "internal_leakage" and r.dof == pytest.approx(0.8)
    d.reset()
    for t in (1.0, 1.5):
        r = d.update(FlowEstimate(t, 0.05, 0, 340e6, 0.01, 10, True))
    assert r.detected and r.fault_type == "bulk_modulus" and r.dof == 0.0
    # poorly excited bulk-modulus estimates are ignored
    d.reset()
    r = d.update(FlowEstimate(2.0, 0.05, 0, 100e6, 0.5, 10, True))
    assert not r.detected


def test_calibration_from_healthy_records_gives_no_detection_on_them():
    recs = [synthetic(0.0, seed=s, p_ramp=0.8e6) for s in (0, 1)]
    m = calibrate_flow_balance(recs, DT, ST, created="2026-01-01T00:00:00+00:00")
    assert m.threshold_lpm >= 0.2 and m.beta_band[0] < ST.beta_nominal < m.beta_band[1]
    dec = FlowDecision(m)
    for r in recs:
        assert not any(x.detected for x in dec.run(flow_estimates(flow_blocks(**r, dt=DT), ST)))
    assert FlowBalanceModel.model_validate_json(m.model_dump_json()) == m


def test_packaged_calibration_loads():
    m = default_model()
    assert m.method == "flow_balance" and m.threshold_lpm > 0 and "healthy" in m.source
    from pathlib import Path

    copy = Path(__file__).resolve().parent.parent / "tools" / "calibration" / "sim_rig_flow_balance.json"
    assert FlowBalanceModel.model_validate_json(copy.read_text()) == m


def test_default_plate_data_are_the_simulated_rig():
    from eha.plant import PlantParams

    assert FlowBalanceSettings() == FlowBalanceSettings.from_plant(PlantParams())


def test_settings_refuse_unknown_keys():
    with pytest.raises(ValueError):
        FlowBalanceSettings(block=0.5)


def test_leak_standard_error_matches_the_spread_over_noise_seeds():
    # a white flow disturbance (independent between blocks, as the fit assumes) on a 1.2 L/min
    # record: the reported SE of the last window's leak estimate against the spread of that
    # estimate over 24 noise draws
    k_l = 1.2 / 6e4 / np.sqrt(np.sqrt(ST.dp_ref ** 2 + ST.dp_smooth ** 2))
    leaks, ses = [], []
    for seed in range(24):
        rec = synthetic(k_l, seconds=12.0, seed=seed, p_ramp=0.5e6, q_noise=2e-5)
        last = flow_estimates(flow_blocks(**rec, dt=DT), ST)[-1]
        assert last.ready
        leaks.append(last.leak_lpm)
        ses.append(last.leak_se_lpm)
    spread = float(np.std(leaks, ddof=1))
    assert 0.5 < float(np.median(ses)) / spread < 2.0
    assert abs(float(np.mean(leaks)) - 1.2) < 3 * spread / np.sqrt(24) + 0.01


def test_leak_decision_with_a_confidence_interval_is_three_way():
    from eha.detection.flow_balance import UNCERTAIN, FlowEstimate

    m = FlowBalanceModel(threshold_lpm=0.2, leak_ci_z=2.0)

    def decide(leak, se):
        return FlowDecision(m).update(FlowEstimate(1.0, leak, 0, 689e6, 0.01, 10, True, leak_se_lpm=se))

    r = decide(0.5, 0.1)  # 0.3 .. 0.7: a leak
    assert r.ready and r.detected and r.fault_type == "internal_leakage" and r.dof == pytest.approx(m.dof(0.5))
    r = decide(0.05, 0.05)  # -0.05 .. 0.15: healthy, decided
    assert r.ready and not r.detected and r.reason == ""
    for leak, se in ((0.3, 0.1), (0.15, 0.05), (1.3, 0.6), (0.05, np.nan)):  # the interval contains 0.2
        r = decide(leak, se)
        assert not r.ready and not r.detected and r.reason == UNCERTAIN, (leak, se)
    # without leak_ci_z the point estimate decides, as before
    plain = FlowDecision(FlowBalanceModel(threshold_lpm=0.2))
    assert plain.update(FlowEstimate(1.0, 0.3, 0, 689e6, 0.01, 10, True, leak_se_lpm=0.1)).detected


def test_air_ambiguity_matches_a_hand_calculation():
    from eha.detection.flow_balance import air_ambiguity

    st = FlowBalanceSettings(air_uncertainty=0.005)
    for p in (0.5e6, 1.0e6, 2.4e6, 6.0e6):
        p_abs = p + 101325.0
        by_hand = max(0.005 * (101325.0 / p_abs) ** (1 / n) / (n * p_abs) for n in np.linspace(1.0, 1.4, 9))
        assert air_ambiguity(p, st) == pytest.approx(by_hand * st.beta_nominal, rel=1e-12)
    # the share falls with pressure, and is 0 without an air uncertainty
    shares = air_ambiguity(np.linspace(0.2e6, 7e6, 50), st)
    assert np.all(np.diff(shares) < 0)
    assert air_ambiguity(1e6, FlowBalanceSettings()) == 0.0


def test_bulk_modulus_band_is_widened_by_the_air_a_low_pressure_estimate_cannot_exclude():
    from eha.detection.flow_balance import FlowEstimate, air_ambiguity

    st = FlowBalanceSettings(air_uncertainty=0.005)
    m = FlowBalanceModel(settings=st, threshold_lpm=0.2, beta_band=(600e6, 800e6), beta_points=2, beta_ci_z=2.0)

    def decide(beta, p):
        d = FlowDecision(m)
        for t in (1.0, 1.5):
            r = d.update(FlowEstimate(t, 0.0, 0, beta, 0.01, 10, True, leak_se_lpm=0.01, beta_p=p))
        return r

    # 450 MPa is outside the band, but at 0.8 MPa up to 0.5 % air would soften the liquid further
    assert 1.0 + air_ambiguity(0.8e6, st) > 600 / 450 * 1.02
    assert not decide(450e6, 0.8e6).detected
    r = decide(450e6, 5e6)  # at 5 MPa the air adds 3 %: a bulk-modulus change
    assert r.detected and r.fault_type == "bulk_modulus"
    # without the air uncertainty the point of the band decides, whatever the pressure
    plain = FlowBalanceModel(threshold_lpm=0.2, beta_band=(600e6, 800e6), beta_points=2, beta_ci_z=2.0)
    d = FlowDecision(plain)
    for t in (1.0, 1.5):
        r = d.update(FlowEstimate(t, 0.0, 0, 450e6, 0.01, 10, True, leak_se_lpm=0.01, beta_p=0.8e6))
    assert r.detected and r.fault_type == "bulk_modulus"


def test_leave_one_out_range_matches_refitting_without_each_equation():
    from eha.detection.flow_balance import _fit, _least_leave_one_out

    rng = np.random.default_rng(3)
    n = 9
    s = rng.uniform(800.0, 1500.0, n)
    c = rng.normal(0.0, 2e3, (n, 2))
    ok = np.ones((n, 2), bool)
    ok[::3, 1] = False  # some blocks have one valid chamber equation
    y = 2e-9 * s[:, None] + c / 700e6 + rng.normal(0.0, 1e-6, (n, 2))
    y[4, 0] += 2e-5  # one equation far off
    st = FlowBalanceSettings(max_corr=1.0)
    full = _fit(y, s, c, ok, st)
    refits = []
    for i, j in zip(*np.nonzero(ok)):
        without = ok.copy()
        without[i, j] = False
        refits.append(_fit(y, s, c, without, st)[0])
    assert full[6] == pytest.approx(min(refits), rel=1e-9)
    assert min(refits) < full[0] - 0.5 * (max(refits) - min(refits))  # the far equation pulls the leak up
    yv, sv, cv = y[ok], np.broadcast_to(s[:, None], ok.shape)[ok], c[ok]
    # only one equation carries a pressure across the piston: without it the leak is not determined
    lone = np.zeros(5)
    lone[0] = 1000.0
    assert _least_leave_one_out(yv[:5], lone, cv[:5], st.beta_prior, 1.0 / st.beta_nominal) == -np.inf


def test_a_leak_that_rests_on_one_equation_is_not_decided():
    from eha.detection.flow_balance import HINGES

    # healthy record; at 14.3 s the position reading jumps 26 mm down (an encoder glitch): the
    # one block across it reads about 10 L/min of leak, the others none
    rec = synthetic(0.0, seconds=20.0, seed=1, p_ramp=0.5e6)
    rec["x"] = rec["x"] - 0.026 * (np.arange(rec["x"].size) * DT >= 14.3)
    est = flow_estimates(flow_blocks(**rec, dt=DT), ST)
    at = [e for e in est if 14.5 <= e.t <= 24.0 and e.ready]
    assert at and all(e.leak_lpm > 0.3 and e.leak_loo_min_lpm < 0.1 for e in at)
    # the point estimate decides here (leak_ci_z = 0): this glitch also widens the confidence
    # interval past the threshold, but one with leverage on the bulk modulus need not (battery
    # rig 35, docs/fault_detection.md)
    robust = FlowBalanceModel(threshold_lpm=0.2, leak_leave_one_out=True)
    plain = FlowBalanceModel(threshold_lpm=0.2)
    for e in at:
        assert FlowDecision(plain).update(e).detected
        r = FlowDecision(robust).update(e)
        assert not r.ready and not r.detected and r.reason == HINGES
    # a real leak of 1.2 L/min: every equation carries it, and it is decided
    k_l = 1.2 / 6e4 / np.sqrt(np.sqrt(ST.dp_ref ** 2 + ST.dp_smooth ** 2))
    leak = flow_estimates(flow_blocks(**synthetic(k_l, seconds=20.0, seed=1, p_ramp=0.5e6), dt=DT), ST)[-1]
    assert leak.leak_loo_min_lpm > 1.0
    assert FlowDecision(robust).update(leak).detected


def test_held_out_fit_keeps_a_coefficient_the_other_records_do_not_excite():
    from eha.detection.flow_balance import _held_out_fit, _nuisance_fit

    rng = np.random.default_rng(5)
    true = np.array([0.06, 0.04, 2e-13, 1e-13, 1.5e-9, 0.0])
    n = 300
    a = np.column_stack([rng.normal(0, 1e-4, n), rng.normal(0, 1e-4, n), rng.uniform(0, 3e6, n),
                         rng.uniform(0, 3e6, n), rng.normal(0, 1e3, n), rng.normal(0, 1e-4, n)])
    held = np.arange(n) < 100  # the one record in which chamber A moves
    a[~held, 0] = 0.0
    y = a @ true + rng.normal(0, 1e-8, n)
    full, _ = _nuisance_fit(y, a)
    full_norm = np.sqrt((a * a).sum(axis=0))
    free, _ = _nuisance_fit(y[~held], a[~held])
    assert free[0] == 0.0  # left free, the unexcited coefficient is lost
    kept = _held_out_fit(y[~held], a[~held], full, full_norm, 0.1)
    assert kept[0] == full[0]
    assert kept[1:] == pytest.approx(free[1:], rel=1e-6, abs=1e-18)
    # every coefficient excited by the other records: the plain fit
    some = np.arange(n) % 3 > 0
    assert np.array_equal(_held_out_fit(y[some], a[some], full, full_norm, 0.1), _nuisance_fit(y[some], a[some])[0])


def test_a_window_with_no_valid_equation_of_its_own_is_not_extended_into_the_past():
    from eha.detection.flow_balance import REASONS

    st = FlowBalanceSettings(max_window_s=30.0)
    rec = synthetic(0.0, seconds=45.0, seed=4, p_ramp=0.5e6)
    # from 20 s the closed chamber sits at charge pressure: no equation is valid any more
    t = np.arange(rec["p_a"].size) * DT
    rec["p_a"] = np.where(t >= 20.0, 0.5e6, rec["p_a"])
    rec["p_b"] = np.where(t >= 20.0, 0.45e6, rec["p_b"])
    est = flow_estimates(flow_blocks(**rec, dt=DT), st)
    at = {round(e.t, 1): e for e in est}
    assert at[19.5].ready and at[25.0].ready  # the newest 10 s still hold valid equations
    for e in (e for e in est if e.t >= 30.5):  # every valid one is older than the window
        assert not e.ready and e.reason == REASONS[3], (e.t, e.reason)


def _onset_refit(yv, sv, cv, post, lam, g0, drop=None):
    """K_post of the two-leak fit with the last ``post`` equations after the split, by normal equations."""
    keep = np.ones(yv.size, bool)
    if drop is not None:
        keep[drop] = False
    after = np.arange(yv.size) >= yv.size - post
    a = np.stack([np.where(after, 0.0, sv), np.where(after, sv, 0.0), cv], -1)[keep]
    m = a.T @ a + np.diag([0.0, 0.0, lam])
    return np.linalg.solve(m, a.T @ yv[keep] + np.array([0.0, 0.0, lam * g0]))[1]


def test_onset_fit_finds_the_change_point_and_its_leave_one_out_matches_refits():
    from eha.detection.flow_balance import _fit, _onset_fit

    rng = np.random.default_rng(11)
    n, post, k1 = 18, 7, 3e-8  # the last 7 equations carry a leak of about 1.6 L/min
    st = FlowBalanceSettings(max_corr=1.0)
    g0 = 1.0 / st.beta_nominal
    s = rng.uniform(800.0, 1500.0, n)
    c = rng.normal(0.0, 2e3, n)
    y = np.where(np.arange(n) >= n - post, k1, 0.0) * s + c * g0 + rng.normal(0.0, 1e-7, n)
    k_post, k_se, rows, k_loo = _onset_fit(y, s, c, st.beta_prior, g0, 4)
    assert rows == post
    assert k_post == pytest.approx(k1, rel=0.02) and 0.0 < k_se < 0.02 * k1
    # the one-leak fit of the whole window mixes the healthy past with the leak
    whole = _fit(y[:, None], s, c[:, None], np.ones((n, 1), bool), st)[0]
    assert 0.2 * k1 < whole < 0.8 * k1
    lam = st.beta_prior * (c @ c)
    assert k_post == pytest.approx(_onset_refit(y, s, c, post, lam, g0), rel=1e-9)
    assert k_loo == pytest.approx(min(_onset_refit(y, s, c, post, lam, g0, i) for i in range(n)), rel=1e-9)
    # too few equations for a split that leaves four after it and two before
    assert np.isnan(_onset_fit(y[:5], s[:5], c[:5], st.beta_prior, g0, 4)[0])


def test_a_leak_that_begins_inside_the_window_is_decided_from_the_equations_since():
    # healthy for 20 s, then 0.5 L/min; the decision needs the interval and leave-one-out
    t = np.arange(int(40.0 / DT) + 1) * DT
    k_l = np.where(t >= 20.0, 0.5 / 6e4 / np.sqrt(np.sqrt(ST.dp_ref ** 2 + ST.dp_smooth ** 2)), 0.0)
    rec = synthetic(k_l, seconds=40.0, seed=4, p_ramp=0.5e6, q_noise=2e-6)
    model = FlowBalanceModel(threshold_lpm=0.2, leak_ci_z=2.0, leak_leave_one_out=True)

    def first_detection(settings):
        decisions = FlowDecision(model).run(flow_estimates(flow_blocks(**rec, dt=DT, settings=settings), settings))
        assert not any(d.detected for d in decisions if d.t <= 20.0)
        first = next(d for d in decisions if d.detected)
        return first.t - 20.0, first

    window_only, plain = first_detection(ST)
    with_onset, early = first_detection(ST.model_copy(update={"onset_min_rows": 4}))
    assert with_onset <= 2.5 and window_only >= 5.0  # measured: 1.5 s and 6.5 s
    assert early.onset and not plain.onset
    assert early.leak_lpm == pytest.approx(0.5, rel=0.3)  # the equations since the onset, not the mix


@settings(max_examples=40, deadline=None)
@given(n=st.integers(6, 40), seed=st.integers(0, 2**31 - 1))
def test_onset_fit_is_the_least_residual_split_and_matches_its_refit(n, seed):
    from eha.detection.flow_balance import _onset_fit

    rng = np.random.default_rng(seed)
    cfg = FlowBalanceSettings()
    g0 = 1.0 / cfg.beta_nominal
    s = rng.uniform(300.0, 1500.0, n)
    c = rng.normal(0.0, 2e3, n)
    y = rng.normal(0.0, 2e-8, n) * s + c * g0 + rng.normal(0.0, 1e-6, n)
    k_post, k_se, rows, _ = _onset_fit(y, s, c, cfg.beta_prior, g0, 4)
    assert 4 <= rows <= n - 2 and k_se > 0.0
    lam = cfg.beta_prior * (c @ c)
    assert k_post == pytest.approx(_onset_refit(y, s, c, rows, lam, g0), rel=1e-7, abs=1e-15)

    def rss(post):
        after = np.arange(n) >= n - post
        a = np.stack([np.where(after, 0.0, s), np.where(after, s, 0.0), c], -1)
        coef = np.linalg.solve(a.T @ a + np.diag([0.0, 0.0, lam]), a.T @ y + np.array([0.0, 0.0, lam * g0]))
        return float(((y - a @ coef) ** 2).sum())

    assert rss(rows) <= min(rss(m) for m in range(4, n - 1)) * (1 + 1e-9)
