"""Controller service: one velocity-loop step per sensor sample, event-driven.

The loop is driven by the sample stream, not by a timer: each
:class:`~eha.messages.SensorSample` on ``sensor/raw`` yields one
:class:`~eha.messages.ActuatorCommand` answering it (``reply_to`` = its seq)
and one :class:`~eha.messages.ControlStatus`. Latest Degree of Fault from
``fault/dof`` feeds the DoF_set latch of the fault-tolerant arbiter.

Commands (``eha/<rig>/control/cmd/<verb>``): ``run`` {profile, mode} arms the
actuator and starts a profile; ``stop``; ``mode`` {mode}; ``profile``
{profile}; ``gains`` {set: pid|healthy|faulty|controller, ...};
``maintenance`` (clears the latch, re-activates the detector).

Robustness (docs/robustness.md): every sample passes the per-source sanity
checks of :mod:`eha.sanity` first (a seq jump is a restart of the source, an
impossible sample is rejected and the last output held for at most
``hold_s``); a trip or disarm is believed only from the actuator that
acknowledged the arm; a fault status counts only while its detector is alive
and recent; requests to other services go through one :class:`~eha.outbox.Outbox`
per target (one worker thread, one pending request per purpose); a run starts
with reset integrators and its output ramped from 0 V.
"""

from __future__ import annotations

import logging
import secrets
import threading
from concurrent.futures import TimeoutError as FutureTimeout
from typing import Literal

from pydantic import Field

from eha.client import request
from eha.control.catalog import resolve_profile
from eha.control.gains import FOPIDParams
from eha.control.loop import CLOSED_LOOP_MODES, MODES, LoopSettings, VelocityLoop, warm_up
from eha.control.ramp import OutputRamp
from eha.control.pid import PIDGains
from eha.messages import (
    ActuatorCommand,
    ActuatorState,
    ControlStatus,
    DenoisedSample,
    FaultStatus,
    JoystickSample,
    Request,
    SensorSample,
)
from eha.outbox import Outbox
from eha.sanity import FreshStatus, Plausibility, SampleLimits, SequenceSettings, SourceSequence
from eha.service import Service, service_main
from eha.settings import ServiceSettings
from eha.tuning.trial import TrialGains, TrialRefused

log = logging.getLogger(__name__)
#: How many vanished liveliness keys the controller remembers (see ControllerService._gone_keys).
GONE_KEYS_KEPT = 256


class ControllerSettings(ServiceSettings):
    loop: LoopSettings = Field(default_factory=LoopSettings)
    pressure_source: Literal["raw", "denoised"] = Field(
        default="raw", description="pressures for the valve logic: raw samples or the denoiser's output"
    )
    status_every: int = Field(default=1, ge=1, description="publish control/status every n samples")
    default_mode: Literal["reference", "input"] = "reference"
    sequence: SequenceSettings = Field(default_factory=SequenceSettings)
    limits: SampleLimits = Field(default_factory=SampleLimits)
    hold_s: float = Field(default=0.05, ge=0, description="longest the last output is repeated for rejected "
                                                          "samples [s] (the guard's default timeout)")
    fault_max_age_s: float = Field(default=2.0, gt=0, description="a fault status older than this (sample "
                                                                  "clock) feeds nothing [s]")
    ramp_s: float = Field(default=0.2, ge=0, description="the motor command rises from 0 V to the limit "
                                                         "over this time after arming [s]")
    request_timeout_s: float = Field(default=2.0, gt=0, description="timeout of every request to another "
                                                                    "service [s]")


class ControllerService(Service):
    """Velocity controller with fuzzy fault-tolerant arbitration."""

    name = "controller"
    loop_hops = ("received", "woken", "decoded", "computed", "commanded")
    # The robustness counters of docs/robustness.md.
    counter_names = ("runs", "source_restarts", "restarts_held", "sequence_gaps", "position_rebased",
                     "implausible_samples", "held_outputs", "rejected_unanswered", "actuator_state_foreign_source",
                     "runs_ended_by_guard_trip", "runs_ended_by_outside_disarm", "runs_ended_by_actuator_restart",
                     "dof_latched", "dof_set_raised", "dof_set_lowered", "fault_status_unusable", "trial_reverts")

    def __init__(self, settings: ControllerSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self._lock = threading.Lock()
        # Arm and disarm go through one worker in submission order: a disarm sent after a
        # finished run must not overtake the arm of the next run (it would freeze it).
        self._actuator_out: Outbox | None = None
        self._detector_out: Outbox | None = None
        self._run_epoch = 0
        # This instance's arm nonce: the guard accepts only commands that echo it (eha.safety).
        self._nonce = secrets.token_hex(8)
        self._sequence = SourceSequence(settings.sequence)
        self._plausible = Plausibility(settings.limits)
        self._fault = FreshStatus(settings.fault_max_age_s)
        self._fault_note = ""
        self._alive: set[str] = set()
        self._ramp = OutputRamp(settings.ramp_s, settings.loop.u_limit)
        # The actuator that acknowledged the arm: only its samples and states count in a run.
        self._actuator: str | None = None
        self._armed_t: float | None = None
        self._held: tuple[float, float, bool, bool] | None = None  # (t, u, sol_y, sol_z) last answered
        self._ramp_pending = False
        self.loop: VelocityLoop | None = None
        self.profile = None
        self.profile_name = ""
        self._mode = "idle"
        self._engaging = False
        self._joystick = 0.0
        self._t_start: float | None = None
        self._seq = 0
        self._denoised: tuple[float, float] | None = None
        self._was_latched = False
        self._dof_set = 0.0
        self._trip_note = ""
        # Online tuning: candidate gains are trials that revert unless confirmed.
        self._trial = TrialGains(settings.loop.healthy)
        # Liveliness keys seen to go away, the newest GONE_KEYS_KEPT in order: a trial whose owner is
        # already gone is refused (its token can vanish while its gains request is still on the way).
        # Bounded: every `eha tune --mode online` is an owner of its own; the trial's lease covers
        # an owner forgotten long ago.
        self._gone_keys: dict[str, None] = {}
        self._t_now = 0.0

    def setup(self) -> None:
        warm_up()
        self._actuator_out = Outbox(f"{self.name}:actuator-requests")
        self._detector_out = Outbox(f"{self.name}:detector-requests")
        self._watch_alive()
        # The loop acts on the newest sample only: a backlog would only add delay.
        self.subscribe_latest(self.keys.sensor_raw, SensorSample, self._on_sample,
                              hops=("received", "decoded", lambda msg: msg.seq))
        self.subscribe(self.keys.fault_dof, FaultStatus, self._on_dof)
        self.subscribe(self.keys.joystick, JoystickSample, self._on_joystick)
        self.subscribe(self.keys.actuator_state, ActuatorState, self._on_actuator_state)
        if self.cfg.pressure_source == "denoised":
            self.subscribe(self.keys.sensor_denoised, DenoisedSample, self._on_denoised)
        self.command("control", "run", self._cmd_run)
        self.command("control", "stop", self._cmd_stop)
        self.command("control", "mode", self._cmd_mode)
        self.command("control", "profile", self._cmd_profile)
        self.command("control", "gains", self._cmd_gains)
        self.command("control", "maintenance", self._cmd_maintenance)

    # -- inputs -------------------------------------------------------------------
    def _watch_alive(self) -> None:
        """Track which services are alive (liveliness), for the freshness of the fault status."""
        import zenoh

        def on_token(sample) -> None:
            key = str(sample.key_expr)
            name = self.keys.service_of_alive_key(key)
            with self._lock:
                if sample.kind == zenoh.SampleKind.DELETE:
                    self._alive.discard(name)
                    self._gone_keys.pop(key, None)
                    self._gone_keys[key] = None
                    if len(self._gone_keys) > GONE_KEYS_KEPT:
                        del self._gone_keys[next(iter(self._gone_keys))]
                    # A trial's owner is a liveliness key of this rig: a killed tuner reverts it.
                    self._apply_healthy(self._trial.owner_lost(key))
                else:
                    self._alive.add(name)
                    self._gone_keys.pop(key, None)
                self._fault.set_alive(self._fault.value is not None and self._fault.value.source in self._alive)

        self._declared.append(self.session.liveliness().declare_subscriber(self.keys.alive_all, on_token,
                                                                           history=True))

    def _on_dof(self, msg: FaultStatus) -> None:
        with self._lock:
            self._fault.update(self._t_now, msg)
            self._fault.set_alive(msg.source in self._alive)

    def _on_actuator_state(self, msg: ActuatorState) -> None:
        # A tripped guard ignores every further command: end the run rather than
        # pretend to control a machine that is held in its safe state. Only the actuator
        # that acknowledged this run's arm is believed, and only after the arm.
        with self._lock:
            if self._t_start is None or self._trip_note:
                return
            if msg.source != self._actuator:
                self.count("actuator_state_foreign_source")
                return
            if self._armed_t is None or msg.t <= self._armed_t:
                return
            if msg.tripped:
                self._trip_note = f"actuator guard tripped: {msg.reason}"
                self.count("runs_ended_by_guard_trip")
            elif not msg.armed:
                self._trip_note = f"actuator disarmed outside the controller: {msg.reason}"
                self.count("runs_ended_by_outside_disarm")

    def _on_denoised(self, msg: DenoisedSample) -> None:
        with self._lock:
            self._denoised = (msg.p_a, msg.p_b)

    def _on_joystick(self, msg: JoystickSample) -> None:
        with self._lock:
            self._joystick = msg.value

    def _sane(self, msg: SensorSample) -> bool:
        """Per-source sequence and physics checks (caller holds the lock); False: do not step."""
        key = self.keys.sensor_raw
        running = self._t_start is not None or self._engaging
        if running and self._actuator is not None and msg.source != self._actuator:
            self.decoder.reject(key, f"sample of {msg.source!r} during a run of {self._actuator!r}")
            return False
        verdict = self._sequence.check(msg.source, msg.seq, msg.t, msg.dt)
        if verdict == "duplicate":
            self.decoder.reject(key, f"seq {msg.seq} repeated")
            return False
        if verdict == "restart":
            self.count("source_restarts")
            log.warning("%s: %s restarted (seq %d, t %.3f s): velocity window reset",
                        self.instance, msg.source, msg.seq, msg.t)
            self._plausible.restart()
            if self.loop is not None:
                self.loop.restart_measurement()
            if self._t_start is not None:
                # Its time base is not the run's: held, never fed to the profile clock (one sample
                # with a wild seq and t would otherwise end the run). A real restart of the
                # actuator shows in the samples that follow (see _on_sample).
                self.count("restarts_held")
                return False
        elif verdict == "gap":
            self.count("sequence_gaps")
        accepted, reason = self._plausible.check(msg.seq, msg.dt, msg.p_a, msg.p_b, msg.x)
        if reason == "rebased":
            self.count("position_rebased")
            if self.loop is not None:
                self.loop.restart_measurement()
        if accepted:
            return True
        self.count("implausible_samples")
        self.count(f"implausible:{reason}")
        return False

    def _hold(self, msg: SensorSample) -> None:
        """Answer a rejected sample with the last output, for at most ``hold_s`` (caller holds the lock)."""
        held = self._held
        if self._t_start is None or held is None or not 0.0 <= msg.t - held[0] <= self.cfg.hold_s:
            self.count("rejected_unanswered")  # the guard's watchdog takes over
            return None
        self.count("held_outputs")
        return ActuatorCommand(source=self.instance, seq=self._next_seq(), t=msg.t, u=held[1], sol_y=held[2],
                               sol_z=held[3], reply_to=msg.seq, nonce=self._nonce)

    def _next_seq(self) -> int:
        seq = self._seq
        self._seq += 1
        return seq

    def _on_sample(self, msg: SensorSample) -> None:
        with self._lock:
            if not self._sane(msg):
                held = self._hold(msg)
                if held is None:
                    return
            else:
                held = None
        if held is not None:
            self.publish(self.keys.actuator_command, held)
            return
        with self._lock:
            if self.loop is None or abs(self.loop.dt - msg.dt) > 1e-9:
                self.loop = VelocityLoop(self.cfg.loop, 1.0 / msg.dt)
            loop = self.loop
            self._t_now = msg.t
            self._apply_healthy(self._trial.tick(msg.t))
            if self._engaging and self._t_start is None:
                self._t_start = msg.t
            if self._t_start is not None and not self._engaging and msg.t < self._t_start - 1.0 \
                    and not self._trip_note:
                self._trip_note = "actuator restarted: its sample clock is before the run's start"
                self.count("runs_ended_by_actuator_restart")
            # Engaged from the first sample after the actuator was armed; samples queued
            # before that belong to no run and leave the loop idle (tracking 0 V).
            engaged = self._t_start is not None and msg.t >= self._t_start
            # A sample from before the run's zero handled after the arm acknowledgement (the one
            # published at arming time, when the acknowledgement overtook it) belongs to no run; an
            # idle status for it would fall between the run's provisional statuses and its first
            # engaged one, and read as the run's end.
            before_run_zero = self._t_start is not None and not engaged and not self._trip_note
            if engaged and self._ramp_pending:
                self._ramp.start(msg.t)
                self._ramp_pending = False
            command, done = 0.0, False
            if engaged and self.profile is not None and self._mode in ("input", "reference"):
                t_run = msg.t - self._t_start
                done = t_run >= self.profile.duration
                command = float(self.profile(t_run)) if not done else 0.0
            note = ""
            ended_abnormally = engaged and bool(self._trip_note)
            if ended_abnormally:
                done, note, command = True, self._trip_note, 0.0
            mode = self._mode if engaged and not done else "idle"
            if loop.mode != mode:
                loop.set_mode(mode)
            p_a, p_b = (self._denoised if self._denoised is not None else (msg.p_a, msg.p_b))
            fault = self._fault.get(msg.t)
            if not note:
                note = self._fault_state_note(msg.t)
            out = loop.step(msg.t, msg.dt, msg.x, p_a, p_b, command=command, joystick=self._joystick,
                            dof=fault.dof if fault is not None else 0.0,
                            detected=fault.detected if fault is not None else False,
                            # a dead or stale detector is "no indication" (clears the hold), never "cannot see"
                            decidable=fault.decidable if fault is not None else True)
            if self.hops is not None:
                self.hops.mark("computed", msg.seq)
            latched_now = out.latched and not self._was_latched
            moved = out.dof_set - self._dof_set if out.latched and not latched_now else 0.0
            self._was_latched = out.latched
            self._dof_set = out.dof_set
            epoch = self._run_epoch
            if done:
                self._t_start = None
                self._mode = "idle"
                self._held = None
                self._apply_healthy(self._trial.run_ended(msg.t))
                if ended_abnormally:
                    # What the loop wound up against a machine held safe must not return on re-arm.
                    loop.reset()
            seq = self._next_seq()
            u, y, z = (0.0, False, False) if done else (self._ramp.limit(msg.t, out.u), out.sol_y, out.sol_z)
            if engaged and not done:
                self._held = (msg.t, u, y, z)
        if engaged:
            command = ActuatorCommand(source=self.instance, seq=seq, t=msg.t, u=u, sol_y=y, sol_z=z,
                                      reply_to=msg.seq, nonce=self._nonce)
            if self.hops is not None:
                self.hops.mark("commanded", msg.seq)
            self.publish(self.keys.actuator_command, command)
        if engaged or (seq % self.cfg.status_every == 0 and not before_run_zero):
            self.publish(self.keys.control_status, ControlStatus(
                source=self.instance, seq=seq, t=msg.t, mode=mode, profile=self.profile_name,
                reference=out.reference, velocity=out.velocity, error=out.error, u_h=out.u_h, u_f=out.u_f,
                weights=out.weights, u=u if engaged else out.u, sol_y=out.sol_y, sol_z=out.sol_z, p_a=p_a,
                p_b=p_b, x=msg.x, dof_set=out.dof_set, latched=out.latched, done=done, note=note))
        if done:
            self._actuator_request("disarm", {"reason": note or "profile finished"}, epoch)
        if latched_now:
            self.count("dof_latched")
            # The thesis's latch holds DoF_set and lets the detector sleep; one that tracks
            # the severity (latch_severity = "track") needs the detector's indications.
            if loop.latch.state.detector_dormant:
                self._detector_request("dormant")
        if moved > 0.0:
            self.count("dof_set_raised")
        elif moved < 0.0:
            self.count("dof_set_lowered")

    def _fault_state_note(self, t: float) -> str:
        """A note when a detector that reported before is now dead or silent (caller holds the lock)."""
        reason = self._fault.reason(t) if self._fault.value is not None else ""
        if reason and not self._fault_note:
            self.count("fault_status_unusable")
            log.warning("%s: %s: the DoF_set latch gets no indication", self.instance, reason)
        self._fault_note = reason
        return f"{reason}: latch fed nothing" if reason else ""

    # -- side effects on other services (one worker per target, off the sample thread) --
    def _actuator_request(self, verb: str, args: dict | None = None, epoch: int | None = None):
        """Submit ``actuator/cmd/<verb>``; with ``epoch``, sent only if no run was engaged since."""

        def send():
            if epoch is not None and epoch != self._run_epoch:
                self.count(f"stale_{verb}_skipped")
                return None
            try:
                return request(self.session, self.keys.command("actuator", verb), args,
                               timeout=self.cfg.request_timeout_s)
            except (TimeoutError, RuntimeError) as exc:
                self.count(f"actuator_{verb}_failed")
                log.warning("%s: actuator %s failed: %s", self.instance, verb, exc)
                return self.ack(False, str(exc))

        return self._actuator_out.submit(verb, send)

    def _detector_request(self, verb: str):
        def send():
            try:
                return request(self.session, self.keys.command("fault", verb), timeout=self.cfg.request_timeout_s)
            except (TimeoutError, RuntimeError) as exc:
                self.count(f"detector_{verb}_failed")
                log.info("fault detector did not answer %s: %s", verb, exc)
                return self.ack(False, str(exc))

        # dormant and activate are one purpose: the latest intent wins.
        return self._detector_out.submit("mode", send)

    def _wait(self, future, what: str):
        """The Ack of a submitted request, or a refusal once twice the request timeout has passed."""
        try:
            return future.result(timeout=2 * self.cfg.request_timeout_s + 1.0) or self.ack(False, f"{what} skipped")
        except FutureTimeout:
            return self.ack(False, f"{what}: no answer in time")
        except RuntimeError as exc:
            return self.ack(False, f"{what}: {exc}")

    # -- commands -----------------------------------------------------------------
    def _engage(self, mode: str, profile, name: str):
        """Arm the actuator side and engage ``mode`` from the next sample on."""
        with self._lock:
            self.profile, self.profile_name = profile, name
            self._mode = mode
            # Samples can overtake the arm acknowledgement: until it arrives, engage
            # provisionally from the next sample, so that none goes unanswered (in
            # lock-step an unanswered sample trips the guard).
            self._t_start = None
            self._engaging = True
            self._trip_note = ""
            self._armed_t = None
            self._held = None
            self._ramp_pending = True  # from the run's first engaged sample, provisional or not
            self._run_epoch += 1
            epoch = self._run_epoch
        ack = self._wait(self._actuator_request("arm", {"nonce": self._nonce}, epoch=epoch), "arm")
        with self._lock:
            self._engaging = False
            if not ack.ok or epoch != self._run_epoch:
                self._t_start, self._mode = None, "idle"
                if ack.ok:  # a newer engage or a stop came first: this arm must not run
                    return self.ack(False, "superseded by a newer command")
                return ack
            self._trial.run_started(self._t_now)
            self._actuator = ack.service
            self._armed_t = float(ack.state.get("t", 0.0))
            # The sample published at arming time is the run's zero; the run starts after it.
            self._t_start = self._armed_t + 1e-9
            self.count("runs")
        return ack

    def _cmd_run(self, req: Request):
        spec = str(req.args.get("profile", "dig-and-dump"))
        mode = str(req.args.get("mode", self.cfg.default_mode))
        if mode not in ("input", "reference"):
            return self.ack(False, "a profile runs in 'input' or 'reference' mode")
        try:
            profile = resolve_profile(spec)
        except ValueError as exc:
            return self.ack(False, str(exc))
        ack = self._engage(mode, profile, spec)
        if not ack.ok:
            return self.ack(False, f"actuator refused to arm: {ack.message}")
        return self.ack(True, f"running {spec!r} in {mode} mode", duration_s=float(profile.duration))

    def _cmd_stop(self, req: Request):
        with self._lock:
            self._t_start = None
            self._mode = "idle"
            self._held = None
            self._run_epoch += 1  # an arm still waiting in the outbox is void
            self._apply_healthy(self._trial.run_ended(self._t_now))
        ack = self._wait(self._actuator_request("disarm", {"reason": "stopped by request"}), "disarm")
        if not ack.ok:
            return self.ack(False, f"stopped; the actuator did not confirm the disarm: {ack.message}")
        return self.ack(True, "stopped; actuator disarmed")

    def _cmd_mode(self, req: Request):
        mode = str(req.args.get("mode", ""))
        if mode not in MODES:
            return self.ack(False, f"unknown mode {mode!r}; one of {', '.join(MODES)}")
        if mode == "idle":
            return self._cmd_stop(req)
        with self._lock:
            engaged = self._t_start is not None
            if engaged:
                # Switching mid-run is bumpless: the loop tracks the applied output.
                self._mode = mode
        if not engaged:
            profile = self.profile if mode in ("input", "reference") else None
            if mode in ("input", "reference") and profile is None:
                return self.ack(False, f"{mode} mode needs a profile: `eha profile NAME` or `eha run`")
            ack = self._engage(mode, profile, self.profile_name if profile else "")
            if not ack.ok:
                return self.ack(False, f"actuator refused to arm: {ack.message}")
        return self.ack(True, f"mode {mode}", closed_loop=mode in CLOSED_LOOP_MODES)

    def _cmd_profile(self, req: Request):
        spec = str(req.args.get("profile", ""))
        try:
            profile = resolve_profile(spec)
        except ValueError as exc:
            return self.ack(False, str(exc))
        with self._lock:
            self.profile, self.profile_name = profile, spec
        return self.ack(True, f"profile {spec!r} ({profile.duration:.1f} s)")

    def _cmd_gains(self, req: Request):
        which = req.args.get("set")
        values = {k: v for k, v in req.args.items() if k != "set"}
        if which not in ("pid", "healthy", "faulty", "controller"):
            return self.ack(False, "set must be pid, healthy, faulty or controller")
        with self._lock:
            if self.loop is None:
                self.loop = VelocityLoop(self.cfg.loop, 1000.0)
            if which == "controller":
                kind = values.get("kind")
                if kind not in ("pid", "fopid", "ftc"):
                    return self.ack(False, "controller kind must be pid, fopid or ftc")
                self.loop.set_controller(kind)
            elif which == "healthy" and values.get("confirm"):
                try:
                    self._trial.confirm(self._t_now, str(values.get("owner", "")))
                except TrialRefused as exc:
                    return self.ack(False, str(exc))
            else:
                trial = bool(values.pop("trial", False))
                lease_s = float(values.pop("lease_s", 0.0))
                owner = str(values.pop("owner", ""))
                if not values and not trial:
                    # Nothing to set: a read. Applying the current set would make a running
                    # trial's candidate the good set (set_good), so a poll of the gains while a
                    # killed tuner's owner token is still on its way would keep the candidate.
                    return self.ack(True, f"{which} unchanged", trial=self._trial.trial is not None,
                                    **self.loop.settings.model_dump(mode="json"))
                # Values not named keep their current setting.
                current = getattr(self.loop.settings, which).model_dump()
                model = PIDGains if which == "pid" else FOPIDParams
                try:
                    params = model(**{**current, **values})
                except ValueError as exc:  # pydantic.ValidationError included
                    return self.ack(False, f"invalid {which} parameters: {exc}")
                if which == "healthy":
                    if trial:
                        try:
                            self.keys.service_of_alive_key(owner)
                        except ValueError as exc:
                            return self.ack(False, f"a trial's owner must be a liveliness key: {exc}")
                        if owner in self._gone_keys:
                            return self.ack(False, f"the trial's owner {owner!r} is gone")
                    try:
                        params = (self._trial.begin(self._t_now, params, lease_s, owner) if trial
                                  else self._trial.set_good(params))
                    except TrialRefused as exc:
                        return self.ack(False, str(exc))
                elif trial:
                    return self.ack(False, "trial gains are supported for the healthy set only")
                self.loop.set_gains(**{which: params})
            self.cfg = self.cfg.model_copy(update={"loop": self.loop.settings})
            trial_active = self._trial.trial is not None
        return self.ack(True, f"{which} updated", trial=trial_active, **self.loop.settings.model_dump(mode="json"))

    # -- trial gains (online tuning) -------------------------------------------------
    def _apply_healthy(self, params: FOPIDParams | None) -> None:
        """Apply a set returned by the trial state machine (caller holds the lock)."""
        if params is not None and self.loop is not None:
            self.loop.set_gains(healthy=params)
            self.cfg = self.cfg.model_copy(update={"loop": self.loop.settings})
            self.count("trial_reverts")
            log.info("healthy gains reverted to the last good set: %s", self._trial.last_revert)

    def _cmd_maintenance(self, req: Request):
        with self._lock:
            if self.loop is not None:
                self.loop.maintenance_done()
            self._was_latched = False
            self._dof_set = 0.0
            # The detector's last pre-repair indication must not count towards a new latch.
            self._fault.clear()
        ack = self._wait(self._detector_request("activate"), "activate")
        if not ack.ok:
            return self.ack(True, f"DoF_set latch cleared; the detector did not confirm: {ack.message}")
        return self.ack(True, "DoF_set latch cleared; fault detection re-activated")

    def status(self):
        st = super().status()
        with self._lock:
            extra = {f"sanity_{k}": v for k, v in self._sequence.counters.items()}
            extra.update({f"fault_{k}": v for k, v in self._fault.counters.items()})
        for name, box in (("actuator", self._actuator_out), ("detector", self._detector_out)):
            if box is not None:
                extra.update({f"outbox_{name}_{k}": v for k, v in box.counters.items()})
                extra[f"outbox_{name}_pending"] = box.pending()
        return st.model_copy(update={"counters": {**st.counters, **extra}})

    def safe_state(self) -> None:
        with self._lock:
            running = self._t_start is not None or self._engaging
            self._t_start = None
            self._run_epoch += 1
        if running and self._actuator_out is not None:
            self._wait(self._actuator_request("disarm", {"reason": "controller stopping"}), "disarm")
        for box in (self._actuator_out, self._detector_out):
            if box is not None:
                box.close(timeout=self.cfg.request_timeout_s + 1.0)


def main(argv: list[str] | None = None) -> int:
    return service_main(ControllerService, ControllerSettings, argv)
