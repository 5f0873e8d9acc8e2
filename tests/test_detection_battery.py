"""Battery on truth-model rigs (smallest configuration) and the flow balance's self-calibration."""

import numpy as np
import pytest

from eha.detection.battery import (
    COMMISSION_CLASSES,
    COMMISSION_SEED0,
    NOISE_SEED0,
    PLANT_SEED0,
    CaseResult,
    CaseSpec,
    battery_cases,
    commission_rig,
    latch_case,
    report,
    run_case,
    simulate_case,
    summarise,
    tables,
    true_leak,
)
from eha.detection.flow_balance import (
    AIR_FRACTION_MAX,
    CommissioningError,
    FlowBalance,
    FlowBalanceSettings,
    commission,
    default_model,
    flow_blocks,
    flow_estimates,
)
from eha.plant.truth import sample_truth
from eha.sim.closed_loop import T_PA_MEAS, T_PB_MEAS, T_SOL_Y, T_SOL_Z, T_U, T_X_MEAS


def _record(spec):
    tr, _ = simulate_case(spec)
    return dict(u=tr[:, T_U], sol_y=tr[:, T_SOL_Y] > 0.5, sol_z=tr[:, T_SOL_Z] > 0.5, x=tr[:, T_X_MEAS],
                p_a=tr[:, T_PA_MEAS], p_b=tr[:, T_PB_MEAS])


def test_battery_smallest_configuration():
    cases = [CaseSpec(0, "four-pulse", 0, "none", 0.0, 0.0, 30.0, NOISE_SEED0),
             CaseSpec(0, "four-pulse", 0, "leak", 7.0, 10.0, 40.0, NOISE_SEED0 + 1)]
    res = [run_case(c) for c in cases]
    s = summarise(res)
    assert s["healthy"]["hours"] == pytest.approx(30.0 / 3600.0)
    assert s["faults"]["leak 7"]["detected"] > 0.9
    assert s["faults"]["leak 7"]["misattributed"] == 0
    assert 0.0 < s["classes"]["four-pulse"]["decidable"] <= 1.0
    # every undecidable decision says why
    assert all(r for c in res for r in c.reason[~c.ready])
    assert "| four-pulse |" in tables(s)
    # the latch closes once, 20 s of indication after the first detection, at the estimate's DoF
    latch = s["faults"]["leak 7"]["latch"]["thesis"]
    assert latch["latched"] == 1 and 20.0 <= latch["delay_median"] < 30.0 and abs(latch["ratio_median"]) < 0.25
    assert "| leak 7 | track | 1 of 1 |" in tables(s)


def test_decidable_fraction_is_counted_after_the_start_up_window():
    t = np.arange(1, 41) * 0.5  # 20 s of decisions, one per block
    ready = t >= 10.0  # the start-up window (10 s) cannot decide; after it, all but 5 blocks
    ready[-5:] = False
    empty = np.zeros(t.size)
    r = CaseResult(CaseSpec(0, "idle", 0, "none", 0.0, 0.0, 20.0, 0), 0.0, t, ready, np.zeros(t.size, bool),
                   np.full(t.size, "none"), empty, empty, empty, np.where(ready, "", "warming up"))
    c = summarise([r], startup_s=10.0)["classes"]["idle"]
    assert c["decisions"] == 21 and c["decidable"] == pytest.approx(16 / 21)
    assert c["decidable_with_startup"] == pytest.approx(16 / 40)


def _leak_case(kind, t, dof, ready, onset=10.0):
    detected = ready & (dof > 0)
    return CaseResult(CaseSpec(0, "dig-and-dump", 0, kind, 7.0, onset, float(t[-1]) + 0.5, 0), 200.0, t, ready,
                      detected, np.where(detected, "internal_leakage", "none"), dof * 9.0, np.full(t.size, 7e8), dof,
                      np.where(ready, "", "closed chamber at charge pressure (make-up check valve)"))


def test_the_battery_latch_follows_a_growing_leak_only_under_the_track_rule():
    t = np.arange(200) * 0.5
    dof = np.where(t >= 10.0, np.clip((t - 10.0) / 80.0, 0.0, 1.0) * 0.8, 0.0)  # 0 -> 0.8 over 80 s
    ready = np.ones(t.size, bool)
    ready[(t >= 20.0) & (t < 25.0)] = False  # 5 s the detector cannot see: not a break in the indication
    case = _leak_case("growing", t, dof, ready)
    t_thesis, dof_thesis = latch_case(case, 20.0, "thesis")
    t_track, dof_track = latch_case(case, 20.0, "track")
    assert t_thesis == t_track == pytest.approx(10.5 + 20.0)  # the first indication at 10.5 s, held 20 s
    assert dof_thesis == pytest.approx(dof[t == 30.0][0])  # the thesis keeps what it latched
    assert dof_track > 0.6  # the track rule followed the leak (0.8 at the end), one hold behind
    healthy = _leak_case("growing", t, np.zeros(t.size), ready)
    assert latch_case(healthy, 20.0, "track") == (pytest.approx(np.nan, nan_ok=True), 0.0)


def test_the_reasons_of_the_undecidable_decisions_are_shares_of_the_class():
    t = np.arange(1, 41) * 0.5
    reason = np.full(t.size, "", dtype=object)
    reason[20:26] = "closed chamber at charge pressure (make-up check valve)"  # 6 of the 21 after start-up
    reason[26:28] = "no pressure excitation"
    reason[:19] = "warming up"  # the start-up window: not counted
    ready = reason == ""
    empty = np.zeros(t.size)
    r = CaseResult(CaseSpec(0, "idle", 0, "none", 0.0, 0.0, 20.0, 0), 0.0, t, ready, np.zeros(t.size, bool),
                   np.full(t.size, "none"), empty, empty, empty, reason.astype(str))
    s = summarise([r], startup_s=10.0)
    assert s["classes"]["idle"]["why_not"] == [
        ("closed chamber at charge pressure (make-up check valve)", pytest.approx(6 / 21)),
        ("no pressure excitation", pytest.approx(2 / 21))]
    assert "| 28.6 % closed chamber at charge pressure; 9.5 % no pressure excitation |" in tables(s)


def test_a_development_set_shares_no_rig_and_no_seed_with_the_reported_battery():
    reported = battery_cases(50, 10.0)
    dev = battery_cases(12, 1.0, first_plant=1000)
    assert {c.plant for c in reported} == set(range(50)) and {c.plant for c in dev} == set(range(1000, 1012))
    assert not {c.noise_seed for c in reported} & {c.noise_seed for c in dev}
    assert battery_cases(3, 0.1) == battery_cases(3, 0.1, first_plant=0)


def test_a_rig_refused_at_commissioning_counts_as_undecidable_not_as_absent():
    spec = CaseSpec(0, "four-pulse", 0, "none", 0.0, 0.0, 20.0, NOISE_SEED0)
    res = run_case(spec, models={"packaged": default_model(), "commissioned": None})
    refused = res["commissioned"]
    assert refused.t.size == res["packaged"].t.size > 0
    assert not refused.ready.any() and set(refused.reason) == {"not commissioned (commissioning refused)"}
    assert summarise([refused])["classes"]["four-pulse"]["decidable"] == 0.0


def test_the_report_names_the_rigs_without_a_bulk_modulus_band():
    t = np.arange(1, 81) * 0.5
    z = np.zeros(t.size)

    def beta_case(plant, detected):
        return CaseResult(CaseSpec(plant, "sine", 0, "beta", 1378e6, 10.0, 40.0, 0), 0.0, t, np.ones(t.size, bool),
                          np.full(t.size, detected), np.full(t.size, "bulk_modulus" if detected else "none"), z, z, z,
                          np.full(t.size, ""))

    results = {"commissioned": [beta_case(0, True), beta_case(1, False)], "packaged": []}
    text = report(results, {0: (True, "fitted", True), 1: (True, "fitted", False)}, 2, 0.0)
    assert "bulk-modulus band identified on 1 of the 2 accepted rigs" in text and "(rigs 1)" in text
    assert "1.378e+09 Pa: 1 cases, 100.0 % detected" in text  # rig 1 left out
    assert "| beta 1.378e+09 | 2 | 50.0 % |" in text  # the table keeps both


def test_true_leak_schedules():
    t = np.array([0.0, 10.0, 14.9, 15.0, 160.0, 400.0])
    assert list(true_leak("intermittent", 7.0, 10.0, t)) == [0.0, 7.0, 7.0, 0.0, 0.0 if (150 // 5) % 2 else 7.0,
                                                             0.0 if (390 // 5) % 2 else 7.0]
    g = true_leak("growing", 7.0, 10.0, t)
    assert g[0] == 0.0 and g[-1] == 7.0 and g[4] == pytest.approx(7.0 * 150 / 300)


def test_commissioning_learns_the_rig_and_refuses_a_growing_leak():
    model, note = commission_rig(3)
    assert model is not None, note
    st, plate, truth = model.settings, FlowBalanceSettings(), sample_truth(PLANT_SEED0 + 3).plant
    # Hand calculation: the balance holds with each chamber's area scaled by true area over
    # plate area, divided by the pump's true-over-plate K_m V_d (both are +-5 % off plate data).
    pump = truth.K_m * truth.V_d / (plate.K_m * plate.V_d)
    assert st.A_a / plate.A_a == pytest.approx(truth.A_a / plate.A_a / pump, rel=0.01)
    assert st.A_b / plate.A_b == pytest.approx(truth.A_b / plate.A_b / pump, rel=0.01)
    assert st.K_m == plate.K_m and st.V_d == plate.V_d
    # gap flows run from high to low pressure: both terms >= 0, a healthy loss at 7 MPa
    lost_7mpa = (st.k_cross_lam + st.k_case) * 7e6 * 6e4
    assert st.k_cross_lam >= 0.0 and st.k_case >= 0.0 and 0.0 < lost_7mpa < 1.5
    assert st.max_window_s > st.window_s and st.onset_min_rows == 4
    assert "held out (leave one record out)" in model.source
    # decisions with their uncertainty: the leak's confidence interval, and the air the fit
    # cannot resolve (up to the plausible 0.5 %) around the bulk-modulus band
    assert model.leak_ci_z == 2.0 and model.beta_ci_z == 2.0
    assert st.air_uncertainty == AIR_FRACTION_MAX == 0.005
    # the same commissioning runs with a leak growing 0 -> 7 L/min over 300 s from their start
    # (up to 1.9 L/min at their end): refused, not absorbed into the healthy cross flow
    growing = [_record(CaseSpec(3, cls, j, "growing", 7.0, 0.0, 80.0, COMMISSION_SEED0 + 30 + j))
               for j, cls in enumerate(COMMISSION_CLASSES)]
    with pytest.raises(CommissioningError):
        commission(growing, 1e-3, FlowBalanceSettings())


def test_stream_equals_batch_with_commissioned_settings():
    rec = _record(CaseSpec(1, "joystick", 0, "leak", 1.2, 10.0, 40.0, 30_950))
    st = default_model().settings.model_copy(update=dict(max_window_s=30.0, k_cross_lam=3e-13, k_case=1e-13,
                                                         motor_zeta=0.9, max_corr=0.95))
    cols = (rec["u"], rec["sol_y"], rec["sol_z"], rec["x"], rec["p_a"], rec["p_b"])
    batch = flow_estimates(flow_blocks(*cols, 1e-3, st), st)
    fb = FlowBalance(st)
    stream = []
    rng = np.random.default_rng(0)
    i = 0
    while i < cols[0].size:
        n = int(rng.integers(1, 3000))
        stream += fb.push(i * 1e-3, 1e-3, *(c[i:i + n] for c in cols))
        i += n
    assert len(stream) == len(batch)
    for a, b in zip(stream, batch):
        assert a.ready == b.ready and a.reason == b.reason and a.rows == b.rows
        assert a.leak_lpm == pytest.approx(b.leak_lpm, rel=1e-9, abs=1e-12, nan_ok=True)
