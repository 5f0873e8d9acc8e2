"""Online FOPID tuning: each evaluation of eq 61 is one experiment on a running controller.

For every candidate of the MNM search the tuner, over Zenoh,

1. pushes the candidate as the ``healthy`` FOPID set (``control/cmd/gains``
   ``{set: healthy, kp, ki, kd, mu, lam}``; with ``trial_gains`` also
   ``trial: true, lease_s, owner`` for a controller wired to
   :class:`eha.tuning.trial.TrialGains`);
2. starts the profile (``control/cmd/run {profile, mode: reference}``);
3. records ``control/status`` with a callback that only stores the payload
   bytes (Zenoh drops samples for slow subscribers), decoding them in the
   tuner's thread while it waits;
4. aborts the run (``control/cmd/stop``) as soon as a decoded sample leaves
   the :class:`~eha.tuning.objective.SafetyLimits` (``|velocity|``, chamber
   pressure, ``|error|``), scoring it with the failed-run penalty;
5. scores the completed run with :func:`eha.tuning.objective.score_run`, the
   same function as the offline tuner (velocity error of the controller's
   estimate, Savitzky-Golay jerk of the measured position).

Before the first experiment the tuner reads the controller's gains and
controller kind (from the gains acknowledgement) and switches the controller
to ``fopid``.  Whatever ends the search -- its end, an abort, an exception,
Ctrl-C -- a ``finally`` stops a running experiment and restores those gains
and that kind (or applies the best gains when asked to).  A killed tuner
cannot run its ``finally``: that case needs the controller-side lease
(:mod:`eha.tuning.trial`).

This module does I/O (it is the tuner's client side); the numerics it calls
are the pure functions of :mod:`eha.tuning.objective`.
"""

from __future__ import annotations

import os
import threading
import time
from typing import Any, Callable

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from eha.client import request
from eha.codec import Decoder
from eha.control.catalog import resolve_profile
from eha.control.gains import FOPIDParams
from eha.keys import Keys
from eha.messages import Ack, ActuatorState, ControlStatus
from eha.tuning.objective import LoopTraces, ObjectiveConfig, Score, params_from_vector, score_run
from eha.tuning.offline import Progress, initial_result, run_search
from eha.tuning.results import TuningResult, best_params

__all__ = ["OnlineSettings", "ExperimentAborted", "RigLink", "OnlineObjective", "net_displacement", "tune_online"]


class OnlineSettings(BaseModel):
    """How the online tuner talks to the controller."""

    model_config = ConfigDict(extra="forbid")

    command_timeout_s: float = Field(5.0, gt=0.0, description="wait for a command acknowledgement")
    run_timeout_s: float = Field(30.0, gt=0.0, description="a run is given up after this long without a new "
                                 "status (wall clock), or this far beyond the profile's duration (its own clock)")
    settle_s: float = Field(0.2, ge=0.0, description="pause between experiments")
    trial_gains: bool = Field(True, description="push candidates as controller-side trials with a lease "
                              "(reverted by the controller if the tuner dies); false: plain gain changes")
    lease_margin_s: float = Field(10.0, gt=0.0, description="trial lease beyond the profile duration")
    retries: int = Field(2, ge=0, description="repeats of an experiment the actuator guard tripped")
    poll_s: float = Field(0.02, gt=0.0, description="interval of the safety check while a run lasts")
    rest_velocity: float = Field(0.005, gt=0.0, description="|velocity| below which the rod is at rest, m/s")
    rest_timeout_s: float = Field(10.0, gt=0.0, description="wait for rest before an experiment")
    max_net_displacement: float = Field(
        0.005, gt=0.0, description="largest net rod travel of the profile, m (experiments must not drift)")


class ExperimentAborted(RuntimeError):
    """The system did not take part in an experiment (refused command, no end of run)."""


class RigLink:
    """Commands and the ``control/status`` stream of one rig, over a Zenoh session."""

    def __init__(self, session: Any, keys: Keys, settings: OnlineSettings) -> None:
        self.session, self.keys, self.settings = session, keys, settings
        self._payloads: list[bytes] = []
        self._actuator: list[bytes] = []
        self._decoder = Decoder()
        # Callbacks only store bytes (list.append is atomic under the GIL): decoding happens later.
        self._subs = [session.declare_subscriber(keys.control_status, self._on_status),
                      session.declare_subscriber(keys.actuator_state, self._on_actuator)]

    def _on_status(self, sample) -> None:
        self._payloads.append(sample.payload.to_bytes())

    def _on_actuator(self, sample) -> None:
        self._actuator.append(sample.payload.to_bytes())

    def command(self, domain: str, verb: str, args: dict | None = None) -> Ack:
        return request(self.session, self.keys.command(domain, verb), args,
                       timeout=self.settings.command_timeout_s)

    def mark(self) -> int:
        """Position in the status stream (messages after it belong to what follows)."""
        return len(self._payloads)

    def statuses(self, since: int) -> list[ControlStatus]:
        out = []
        for p in self._payloads[since:len(self._payloads)]:
            msg = self._decoder.decode(self.keys.control_status, ControlStatus, p)
            if msg is not None:
                out.append(msg)
        return out

    def actuator_mark(self) -> int:
        return len(self._actuator)

    def actuator_trips(self, since: int, t0: float, t1: float) -> list[str]:
        """Reasons of the guard trips on ``actuator/state`` after ``since`` with ``t0 <= t <= t1``.

        The window is the run's: after the run the controller disarms, and
        what the guard reports then is no part of the experiment.
        """
        out = []
        for p in self._actuator[since:len(self._actuator)]:
            msg = self._decoder.decode(self.keys.actuator_state, ActuatorState, p)
            if msg is not None and msg.tripped and t0 <= msg.t <= t1:
                out.append(msg.reason or "tripped")
        return out

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()


def net_displacement(profile, rate_hz: float) -> float:
    """Net rod travel commanded by a velocity profile, m."""
    _, v = profile.sample(rate_hz)
    return float(np.sum(v) / rate_hz)


def _traces(items: list[ControlStatus], rate_hz: float) -> LoopTraces:
    col = {f: np.array([getattr(s, f) for s in items], dtype=float)
           for f in ("reference", "velocity", "x", "u", "p_a", "p_b")}
    return LoopTraces(rate_hz=rate_hz, reference=col["reference"], v_est=col["velocity"], x_meas=col["x"],
                      u=col["u"], p_a=col["p_a"], p_b=col["p_b"])


class OnlineObjective:
    """``x -> OF`` by one experiment on the rig per call (not picklable: one process)."""

    def __init__(self, link: RigLink, config: ObjectiveConfig, settings: OnlineSettings,
                 owner: str = "", stop: threading.Event | None = None) -> None:
        self.link, self.config, self.settings, self.owner = link, config, settings, owner
        self.stop = stop or threading.Event()
        self.scores: list[Score] = []
        self.running = False
        if settings.trial_gains and not owner:
            raise ValueError("trial gains need an owner (a liveliness key the controller can watch)")
        profile = resolve_profile(config.profile)
        self.duration = float(profile.duration)
        travel = net_displacement(profile, config.rate_hz)
        if abs(travel) > settings.max_net_displacement:
            raise ValueError(
                f"profile {config.profile!r} moves the rod {travel * 1e3:+.1f} mm net: repeated experiments "
                "would walk into an end stop; use one that returns (e.g. dig-and-dump)")

    def __call__(self, x) -> float:
        s = self.experiment(params_from_vector(x))
        self.scores.append(s)
        return s.of

    def push(self, params: FOPIDParams, duration: float) -> None:
        args = {"set": "healthy", **params.model_dump()}
        if self.settings.trial_gains:
            args.update(trial=True, lease_s=duration + self.settings.lease_margin_s, owner=self.owner)
        ack = self.link.command("control", "gains", args)
        if not ack.ok:
            raise ExperimentAborted(f"controller refused gains: {ack.message}")

    def wait_rest(self) -> None:
        """Wait until the rod is at rest in a safe state; refuse to start an experiment otherwise.

        An aborted run can leave pressure trapped in a chamber (valves shut,
        motor stopped): starting the next candidate then would charge it with
        the previous one's violation, and on a rig it is not safe.
        """
        lim = self.config.limits
        deadline = time.monotonic() + self.settings.rest_timeout_s
        last = None
        while time.monotonic() < deadline:
            new = self.link.statuses(max(0, self.link.mark() - 5))
            if new:
                last = new[-1]
                if abs(last.velocity) < self.settings.rest_velocity and max(last.p_a, last.p_b) <= lim.p_max:
                    return
            if self.stop.wait(self.settings.poll_s):
                raise KeyboardInterrupt("tuning stopped")
        if last is None:
            raise ExperimentAborted("no control/status from the controller")
        raise ExperimentAborted(
            f"system not at rest and safe before the experiment: velocity {last.velocity:+.4f} m/s, "
            f"p_a {last.p_a / 1e6:.2f} MPa, p_b {last.p_b / 1e6:.2f} MPa")

    def experiment(self, params: FOPIDParams) -> Score:
        """Run the profile with ``params`` and score it (penalty if aborted for safety).

        A run during which the actuator's command guard tripped (the
        controller's commands did not reach the plant; reported on
        ``actuator/state``, or as the ``note`` of the run's last
        ``control/status``) says nothing about the candidate: it is repeated
        up to ``settings.retries`` times, then the tuning stops with
        :class:`ExperimentAborted`.
        """
        for attempt in range(self.settings.retries + 1):
            mark = self.link.actuator_mark()
            score, ended_early, (t0, t1) = self._experiment(params)
            trips = [ended_early] if ended_early else self.link.actuator_trips(mark, t0, t1)
            if not trips:
                return score
        raise ExperimentAborted(f"actuator guard tripped in {attempt + 1} runs: {trips[0]}")

    def _experiment(self, params: FOPIDParams) -> tuple[Score | None, str, tuple[float, float]]:
        """One run: ``(score, "", window)``, or ``(None, note, window)`` if the controller ended it
        early itself; ``window`` is the time span of the run's status samples."""
        if self.stop.is_set():
            raise KeyboardInterrupt("tuning stopped")
        lim = self.config.limits
        self.wait_rest()
        self.push(params, self.duration)
        start = self.link.mark()
        ack = self.link.command("control", "run", {"profile": self.config.profile, "mode": "reference"})
        if not ack.ok:
            raise ExperimentAborted(f"controller refused the run: {ack.message}")
        self.running = True
        duration = float(ack.state.get("duration_s", self.duration))
        n_expected = max(1, int(round(duration * self.config.rate_hz)))
        # Given up when the controller falls silent, or runs on past the profile in its own time: a
        # fixed wall-clock deadline failed a lock-step run on a busy machine that was only slow
        # (its statuses kept coming).
        patience = self.settings.run_timeout_s
        silent_since = time.monotonic()
        first_t: float | None = None  # sample time of the first status after the run command
        run: list[ControlStatus] = []
        checked = start
        try:
            while True:
                if self.stop.wait(self.settings.poll_s):
                    raise KeyboardInterrupt("tuning stopped")
                new = self.link.statuses(checked)
                checked += len(new)
                first_new = len(run)
                run += [s for s in new if s.mode != "idle" or s.done]
                bad = _violation(run, lim, first_new)  # the earlier samples were checked before
                if bad is not None:
                    self.link.command("control", "stop")
                    self.running = False
                    k, rule = bad
                    return Score(of=lim.of_cap * (2.0 - min(k, n_expected - 1) / n_expected), rmse=float("nan"),
                                 jerk_rms=float("nan"), ok=False, reason=f"aborted: {rule} at sample {k}"), "", \
                        (run[0].t, run[-1].t)
                # Ended by itself: its done status, or, if that one was lost (control/status may drop
                # samples on a busy machine), an idle status after the run's last engaged one.
                if any(s.done for s in new) or (run and any(s.mode == "idle" and s.t > run[-1].t for s in new)):
                    self.running = False  # nothing to stop
                    break
                now = time.monotonic()
                if new:
                    silent_since = now
                    first_t = new[0].t if first_t is None else first_t
                    if max(x.t for x in new) - first_t > duration + patience:
                        raise ExperimentAborted(f"run did not end within {duration + patience:g} s of its own time")
                elif now - silent_since > patience + (duration if not run else 0.0):
                    raise ExperimentAborted(f"no control status for {now - silent_since:.0f} s: the run did not end")
        finally:
            if self.running:
                self.running = False
                try:
                    self.link.command("control", "stop")
                except Exception:  # the caller's restore reports the link failure
                    pass
        note = next((getattr(s, "note", "") for s in run if s.done), "")
        window = (run[0].t, run[-1].t) if run else (0.0, -1.0)
        run = [s for s in run if not s.done]
        if note:
            # The controller ended the run (e.g. its actuator guard tripped): not the candidate's doing.
            return None, note, window
        if len(run) < 101:
            raise ExperimentAborted(f"only {len(run)} status samples received for the run")
        time.sleep(self.settings.settle_s)
        return score_run(_traces(run, self.config.rate_hz), self.config.weights, lim), "", window


def _violation(run: list[ControlStatus], lim, start: int = 0) -> tuple[int, str] | None:
    """The first sample from ``run[start]`` on that leaves the limits, as ``(index, rule)``."""
    for k in range(start, len(run)):
        s = run[k]
        if abs(s.velocity) > lim.v_max:
            return k, f"|velocity| > {lim.v_max:g} m/s"
        if max(s.p_a, s.p_b) > lim.p_max:
            return k, f"pressure > {lim.p_max / 1e6:g} MPa"
        if abs(s.reference - s.velocity) > lim.e_max:
            return k, f"|error| > {lim.e_max:g} m/s"
    return None


def tune_online(
    session: Any,
    keys: Keys,
    config: ObjectiveConfig,
    *,
    restarts: int = 6,
    max_iter: int = 100,
    seed: int = 0,
    settings: OnlineSettings | None = None,
    owner: str = "",
    resume: TuningResult | None = None,
    apply_best: bool = False,
    max_fev: int | None = None,
    x0=None,
    stop: threading.Event | None = None,
    on_checkpoint: Callable[[Progress], bool | None] | None = None,
) -> TuningResult:
    """Tune the controller's ``healthy`` FOPID by experiments (Table 5.1 experiment: R 6, N_max 100).

    The controller's gains and controller kind in force before the call are
    restored when the call ends in any way, unless ``apply_best`` is true and
    the search produced a result, in which case the best gains stay applied.
    ``stop`` (an event) ends the search between or during experiments as
    Ctrl-C does (:class:`KeyboardInterrupt`).  ``x0`` starts the first run
    there (e.g. the offline result) instead of at the box centre.  With
    ``settings.trial_gains`` and no ``owner``, the candidates' owner is a
    liveliness token of this process (``alive/tune-<pid>``).
    """
    settings = settings or OnlineSettings()
    if resume is not None:
        if resume.mode != "online":
            raise ValueError("an offline result cannot be resumed online")
        template = resume.model_copy(update={"restarts": restarts, "max_iter": max_iter})
    else:
        template = initial_result(config, "online", restarts=restarts, max_iter=max_iter, seed=seed)
    token = None
    if settings.trial_gains and not owner:
        # No service owns this search (e.g. `eha tune --mode online`): this process's own
        # liveliness token is the owner, so the controller reverts a trial if it dies.
        owner = keys.alive(f"tune-{os.getpid()}")
        token = session.liveliness().declare_token(owner)
    link = RigLink(session, keys, settings)
    try:
        objective = OnlineObjective(link, template.objective, settings, owner, stop)
        before = link.command("control", "gains", {"set": "healthy"})  # no values: reports the settings
        if not before.ok:
            raise ExperimentAborted(f"controller refused: {before.message}")
        saved_gains = FOPIDParams(**before.state["healthy"])
        saved_kind = str(before.state["controller"])
        result: TuningResult | None = None
        try:
            ack = link.command("control", "gains", {"set": "controller", "kind": "fopid"})
            if not ack.ok:
                raise ExperimentAborted(f"controller refused kind fopid: {ack.message}")
            result = run_search(objective, template, max_fev=max_fev, x0=x0, on_checkpoint=on_checkpoint)
        finally:
            keep = apply_best and result is not None and bool(result.evaluations)
            final = best_params(result)[0] if keep else saved_gains
            link.command("control", "gains", {"set": "healthy", **final.model_dump()})
            if not keep:
                link.command("control", "gains", {"set": "controller", "kind": saved_kind})
        return result
    finally:
        link.close()
        if token is not None:
            token.undeclare()
