"""Tuning: eq-61 objective, envelope penalty, result file, resume, offline search."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from eha.conditioning.derivatives import jerk
from eha.control.gains import preset
from eha.tuning.objective import (
    CASES,
    LOWER,
    PARAM_ORDER,
    UPPER,
    LoopTraces,
    ObjectiveConfig,
    SafetyLimits,
    SimObjective,
    Weights,
    evaluate,
    params_from_vector,
    parse_target,
    score_run,
    vector_from_params,
)
from eha.tuning.offline import tune_offline
from eha.tuning.results import best_params, load_result, runs_table, save_result

RATE = 1000.0
STEP = ObjectiveConfig(profile="step-0.05")


def traces(ref, v, x=None, u=None, p=None) -> LoopTraces:
    n = len(ref)
    z = np.zeros(n)
    return LoopTraces(rate_hz=RATE, reference=np.asarray(ref, float), v_est=np.asarray(v, float),
                      x_meas=z if x is None else np.asarray(x, float), u=z if u is None else np.asarray(u, float),
                      p_a=z + 1e6 if p is None else np.asarray(p, float), p_b=z + 1e6)


def test_cases_and_bounds_are_table_5_1():
    assert {k: (w.w_e, w.w_j) for k, w in CASES.items()} == {1: (1, 0.1111), 2: (1.5, 0.1111), 3: (1, 0.2111)}
    assert PARAM_ORDER == ("kp", "ki", "kd", "mu", "lam")
    assert LOWER == (0.1, 0.1, 0.1, 0.01, 0.01) and UPPER == (200, 200, 200, 1, 1)


def test_vector_round_trip_in_parameter_order():
    p = preset("healthy")
    assert list(vector_from_params(p)) == [4.5, 81.5, 0.1, 0.9187, 0.9835]
    assert params_from_vector(vector_from_params(p)) == p
    with pytest.raises(ValueError):
        params_from_vector([1, 2, 3])


def test_targets():
    assert parse_target("healthy") == 0.0 and parse_target("leakage:7") == 7.0
    assert parse_target("leakage:3.2") == 3.2
    for bad in ("leak:7", "leakage:", "faulty"):
        with pytest.raises(ValueError):
            ObjectiveConfig(target=bad)


def test_zero_error_run_leaves_only_the_jerk_term():
    t = np.arange(2000) / RATE
    x = 0.01 * t ** 3  # jerk 0.06 m/s^3 everywhere (a cubic is fitted exactly)
    ref = 0.03 * t ** 2
    s = score_run(traces(ref, ref, x=x), CASES[3])
    assert s.ok and s.rmse == 0.0
    assert s.jerk_rms == pytest.approx(0.06, rel=1e-6)  # round-off of the fit
    assert s.of == pytest.approx(0.2111 * s.jerk_rms, rel=1e-12)


@settings(max_examples=30, deadline=None)
@given(st.floats(0.0, 0.05), st.floats(0.0, 3.0), st.floats(0.0, 3.0))
def test_of_is_the_weighted_sum(err, w_e, w_j):
    n = 500
    ref = np.full(n, 0.05)
    x = np.cumsum(np.full(n, 0.05 - err)) / RATE
    s = score_run(traces(ref, ref - err, x=x), Weights(w_e=w_e, w_j=w_j))
    assert s.ok
    assert s.rmse == pytest.approx(err, abs=1e-15)
    assert s.of == pytest.approx(w_e * s.rmse + w_j * s.jerk_rms, rel=1e-12, abs=1e-15)
    assert s.jerk_rms == pytest.approx(float(np.sqrt(np.mean(jerk(x, 1 / RATE) ** 2))))


@pytest.mark.parametrize("field,value,rule", [
    ("v", 0.3, "velocity"), ("p", 7e6, "pressure"), ("v", np.nan, "non-finite"), ("e", 0.2, "error"),
])
def test_violations_are_penalised_finite_and_above_every_accepted_run(field, value, rule):
    n = 2000
    ref = np.full(n, 0.05)
    v = ref.copy()
    p = np.full(n, 1e6)
    if field == "v":
        v[1500:] = value
    elif field == "p":
        p[1500:] = value
    else:
        v[1500:] = ref[1500:] - value
    lim = SafetyLimits()
    s = score_run(traces(ref, v, p=p), CASES[3], lim)
    assert not s.ok and rule in s.reason and np.isfinite(s.of)
    assert s.of == pytest.approx(lim.of_cap * (2 - 1500 / n))
    # An earlier violation ranks worse.
    v2, p2 = v.copy(), p.copy()
    (v2 if field != "p" else p2)[500:] = (v if field != "p" else p)[1500]
    assert score_run(traces(ref, v2, p=p2), CASES[3], lim).of > s.of


def test_persistent_saturation_fails_also_as_chatter():
    n = 3000
    ref = np.full(n, 0.05)
    u = np.where(np.arange(n) % 2 == 0, 6.4, -6.4)  # bang-bang between the limits
    u[:1000] = 1.0
    s = score_run(traces(ref, ref, u=u), CASES[3])
    assert not s.ok and "saturated" in s.reason
    u[1000:] = np.where(np.arange(n - 1000) % 4 == 0, 6.4, 1.0)  # 25 % of the time: allowed
    assert score_run(traces(ref, ref, u=u), CASES[3]).ok


def test_of_cap_turns_a_huge_stable_cost_into_the_penalty():
    n = 500
    ref = np.zeros(n)
    lim = SafetyLimits(of_cap=1e-3)
    s = score_run(traces(ref, ref + 0.01), CASES[1], lim)
    assert not s.ok and s.of >= lim.of_cap


def test_simulated_objective_penalises_a_chattering_corner_and_scores_the_thesis_gains():
    f = SimObjective(ObjectiveConfig())  # dig-and-dump: the upper corner chatters between +-6.4 V
    bad = f(np.array(UPPER, dtype=float))
    good = f(vector_from_params(preset("healthy")))
    assert STEP.limits.of_cap <= bad <= 2 * STEP.limits.of_cap
    # The box centre (Kp = Ki = Kd = 100) is stable on this plant and scores as an accepted run.
    centre = f((np.array(LOWER) + np.array(UPPER)) / 2)
    assert good < centre < STEP.limits.of_cap
    assert 0 < good < 0.1
    # Deterministic for a seed; the leakage target changes the plant.
    assert f(vector_from_params(preset("healthy"))) == good
    leak = evaluate(ObjectiveConfig(target="leakage:7"), preset("healthy"))
    assert leak.ok and leak.of != good


def small(**kw):
    return tune_offline(STEP, restarts=2, max_iter=8, **kw)


@pytest.fixture(scope="module")
def reference_run():
    return small()


def test_offline_search_records_every_evaluation(reference_run):
    r = reference_run
    assert r.done and r.stop_reason == "max_restarts"
    assert len(r.evaluations) == r.state.nfev and len(r.state.runs) == 2
    p, of = best_params(r)
    assert of == min(e[-1] for e in r.evaluations) == r.state.f_best
    assert evaluate(STEP, p).of == pytest.approx(of, rel=1e-12)


def test_result_file_round_trip(reference_run, tmp_path):
    path = tmp_path / "r.json"
    save_result(path, reference_run)
    assert load_result(path) == reference_run
    assert not (tmp_path / "r.json.tmp").exists()


@pytest.mark.parametrize("how", ["callback", "budget"])
def test_resume_equals_uninterrupted(reference_run, tmp_path, how):
    if how == "callback":
        calls = []
        part = small(on_checkpoint=lambda p: calls.append(p) or len(calls) == 5)
    else:
        part = small(max_fev=17)
    assert not part.done and 0 < len(part.evaluations) < reference_run.state.nfev
    path = tmp_path / "part.json"
    save_result(path, part)
    whole = small(resume=load_result(path))
    assert whole.evaluations == reference_run.evaluations
    assert whole.state == reference_run.state and whole.stop_reason == reference_run.stop_reason


def test_checkpoint_snapshot_is_consistent(reference_run):
    seen = []
    small(on_checkpoint=lambda p: seen.append(p.result()) and None)
    assert seen and all(len(s.evaluations) == s.state.nfev for s in seen)
    assert seen[-1].evaluations == reference_run.evaluations[:seen[-1].state.nfev]


def test_parallel_equals_serial(reference_run):
    assert small(workers=2).evaluations == reference_run.evaluations


def test_runs_table_lists_runs_and_best(reference_run):
    text = runs_table(reference_run)
    lines = text.splitlines()
    assert "case 3" in lines[0] and lines[1].split() == ["run", "Kp", "Ki", "Kd", "mu", "lam", "OF", "evals", "stop"]
    assert [ln.split()[0] for ln in lines[2:]] == ["1", "2", "best"]
    assert f"{reference_run.state.f_best:.5g}" in lines[-1]


def test_resume_refuses_mode_mismatch(reference_run):
    online = reference_run.model_copy(update={"mode": "online"})
    with pytest.raises(ValueError):
        small(resume=online)


# -- online objective against a fake rig link (no Zenoh) -------------------------------------
from eha.messages import Ack, ControlStatus  # noqa: E402
from eha.tuning.objective import simulate  # noqa: E402
from eha.tuning.online import OnlineObjective, OnlineSettings  # noqa: E402


class FakeLink:
    """Answers commands like the controller; a run publishes the statuses of a simulated run."""

    def __init__(self, tr: LoopTraces, trips: int = 0, notes: int = 0):
        self.tr, self.trips, self.notes = tr, trips, notes
        self.items: list[ControlStatus] = [self.status(0, "idle", 0.0, 0.0)]
        self.commands: list[tuple[str, dict]] = []
        self.trip_log: list[str] = []

    def status(self, k, mode, ref, v, done=False, p=1e6):
        return ControlStatus(source="fake", seq=len(self.items) if hasattr(self, "items") else 0, t=k / RATE,
                             mode=mode, reference=ref, velocity=v, error=ref - v, u=0.0, sol_y=False, sol_z=False,
                             p_a=p, p_b=p, x=0.0, done=done)

    def command(self, domain, verb, args=None):
        self.commands.append((verb, dict(args or {})))
        if verb == "run":
            tr = self.tr
            for k in range(tr.reference.size):
                self.items.append(ControlStatus(
                    source="fake", seq=len(self.items), t=k / RATE, mode="reference", reference=tr.reference[k],
                    velocity=tr.v_est[k], error=tr.reference[k] - tr.v_est[k], u=tr.u[k], sol_y=False,
                    sol_z=False, p_a=tr.p_a[k], p_b=tr.p_b[k], x=tr.x_meas[k]))
            done = self.status(0, "idle", 0.0, 0.0, done=True)
            if self.notes:  # the controller ended the run itself (guard trip)
                self.notes -= 1
                done = done.model_copy(update={"note": "actuator guard tripped: command timeout"})
            self.items.append(done)
            self.items.append(self.status(0, "idle", 0.0, 0.0))
            if self.trips:
                self.trips -= 1
                self.trip_log.append("command timeout")
            return Ack(ok=True, service="fake", state={"duration_s": tr.reference.size / RATE})
        return Ack(ok=True, service="fake")

    def mark(self):
        return len(self.items)

    def statuses(self, since):
        return self.items[since:]

    def actuator_mark(self):
        return len(self.trip_log)

    def actuator_trips(self, since, t0, t1):
        assert t0 <= t1
        return self.trip_log[since:]


FAST = OnlineSettings(settle_s=0.0, poll_s=0.001, trial_gains=False)  # plain gains; trials: test below
RETURNING = ObjectiveConfig(profile="dig-and-dump")


def test_online_experiment_scores_like_the_offline_objective():
    tr = simulate(RETURNING, preset("healthy"))
    link = FakeLink(tr)
    obj = OnlineObjective(link, RETURNING, FAST)
    of = obj(vector_from_params(preset("healthy")))
    assert of == pytest.approx(score_run(tr, RETURNING.weights, RETURNING.limits).of, rel=1e-12)
    verbs = [v for v, _ in link.commands]
    assert verbs == ["gains", "run"]
    assert link.commands[0][1] == {"set": "healthy", **preset("healthy").model_dump()}


def test_online_experiment_aborts_on_a_violation_and_stops_the_run():
    tr = simulate(RETURNING, preset("healthy"))
    v = tr.v_est.copy()
    v[5000:] = 0.4
    link = FakeLink(LoopTraces(**{**tr.__dict__, "v_est": v}))
    s = OnlineObjective(link, RETURNING, FAST).experiment(preset("healthy"))
    assert not s.ok and "aborted" in s.reason and RETURNING.limits.of_cap <= s.of <= 2 * RETURNING.limits.of_cap
    assert ("stop", {}) in link.commands


def test_online_experiment_repeats_a_run_the_actuator_guard_tripped():
    from eha.tuning.online import ExperimentAborted

    tr = simulate(RETURNING, preset("healthy"))
    link = FakeLink(tr, trips=1)
    OnlineObjective(link, RETURNING, FAST).experiment(preset("healthy"))
    assert [v for v, _ in link.commands].count("run") == 2
    link = FakeLink(tr, notes=2)
    s = OnlineObjective(link, RETURNING, FAST).experiment(preset("healthy"))
    assert s.ok and [v for v, _ in link.commands].count("run") == 3
    link = FakeLink(tr, trips=5)
    with pytest.raises(ExperimentAborted, match="guard"):
        OnlineObjective(link, RETURNING, FAST).experiment(preset("healthy"))


def test_online_refuses_a_profile_that_drifts_and_a_trial_lease_is_sent():
    with pytest.raises(ValueError, match="net"):
        OnlineObjective(FakeLink(None), ObjectiveConfig(profile="step-0.05"), FAST)
    tr = simulate(RETURNING, preset("healthy"))
    link = FakeLink(tr)
    OnlineObjective(link, RETURNING, FAST.model_copy(update={"trial_gains": True}), owner="eha/x/alive/tuner"
                    ).experiment(preset("healthy"))
    args = link.commands[0][1]
    assert args["trial"] is True and args["owner"] == "eha/x/alive/tuner" and args["lease_s"] > 18.0


def test_trial_gains_without_an_owner_are_refused():
    with pytest.raises(ValueError, match="owner"):
        OnlineObjective(FakeLink(None), RETURNING, FAST.model_copy(update={"trial_gains": True}))


def _first(tr: LoopTraces, n: int) -> LoopTraces:
    return LoopTraces(**{k: (v[:n] if isinstance(v, np.ndarray) else v) for k, v in tr.__dict__.items()})


class TrickleLink(FakeLink):
    """A slow lock-step rig: the run's statuses keep coming, one per poll."""

    def statuses(self, since):
        return self.items[since:since + 1]


class SilentLink(FakeLink):
    """A controller that acknowledges the run and then falls silent."""

    def command(self, domain, verb, args=None):
        ack = super().command(domain, verb, args)
        if verb == "run":
            del self.items[len(self.items) - self.tr.reference.size - 2:]
        return ack


class RunawayLink(FakeLink):
    """A controller that announces a 0.05 s run and goes on engaged past it, never done."""

    def command(self, domain, verb, args=None):
        ack = super().command(domain, verb, args)
        if verb == "run":
            del self.items[-2]  # the done status
            ack = ack.model_copy(update={"state": {"duration_s": 0.05}})
        return ack


class LostDoneLink(FakeLink):
    """The run's done status never arrives (a dropped sample); the idle ones after it do."""

    def command(self, domain, verb, args=None):
        ack = super().command(domain, verb, args)
        if verb == "run":
            del self.items[-2]
            self.items[-1] = self.status(self.tr.reference.size, "idle", 0.0, 0.0)
        return ack


def test_a_run_whose_done_status_was_lost_ends_at_the_next_idle_status():
    tr = _first(simulate(RETURNING, preset("healthy")), 200)
    patient = FAST.model_copy(update={"run_timeout_s": 0.02})
    of = OnlineObjective(LostDoneLink(tr), RETURNING, patient)(vector_from_params(preset("healthy")))
    assert of == pytest.approx(score_run(tr, RETURNING.weights, RETURNING.limits).of, rel=1e-12)


def test_a_run_is_given_up_only_when_the_controller_falls_silent_or_overruns_its_own_time():
    from eha.tuning.online import ExperimentAborted

    tr = _first(simulate(RETURNING, preset("healthy")), 200)  # 0.2 s of the run
    patient = FAST.model_copy(update={"run_timeout_s": 0.02, "poll_s": 0.002})
    # 200 statuses at one per 2 ms poll take over 0.4 s, twice the run's time plus the timeout:
    # a fixed wall-clock deadline gave up such a run; it is scored like the offline one.
    of = OnlineObjective(TrickleLink(tr), RETURNING, patient)(vector_from_params(preset("healthy")))
    assert of == pytest.approx(score_run(tr, RETURNING.weights, RETURNING.limits).of, rel=1e-12)
    with pytest.raises(ExperimentAborted, match="no control status"):
        OnlineObjective(SilentLink(tr), RETURNING, patient).experiment(preset("healthy"))
    with pytest.raises(ExperimentAborted, match="of its own time"):
        OnlineObjective(RunawayLink(tr), RETURNING, patient).experiment(preset("healthy"))
