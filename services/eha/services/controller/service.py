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
"""

from __future__ import annotations

import logging
import secrets
import threading
from typing import Literal

from pydantic import Field

from eha.client import request
from eha.control.catalog import resolve_profile
from eha.control.gains import FOPIDParams
from eha.control.loop import CLOSED_LOOP_MODES, MODES, LoopSettings, VelocityLoop, warm_up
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
from eha.service import Service, service_main
from eha.settings import ServiceSettings
from eha.tuning.trial import TrialGains, TrialRefused

log = logging.getLogger(__name__)


class ControllerSettings(ServiceSettings):
    loop: LoopSettings = Field(default_factory=LoopSettings)
    pressure_source: Literal["raw", "denoised"] = Field(
        default="raw", description="pressures for the valve logic: raw samples or the denoiser's output"
    )
    status_every: int = Field(default=1, ge=1, description="publish control/status every n samples")
    default_mode: Literal["reference", "input"] = "reference"


class ControllerService(Service):
    """Velocity controller with fuzzy fault-tolerant arbitration."""

    name = "controller"

    def __init__(self, settings: ControllerSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self._lock = threading.Lock()
        # Serialises arm/disarm requests: a disarm sent after a finished run must not
        # overtake the arm of the next run (it would freeze the new run's actuator).
        self._actuator_lock = threading.Lock()
        self._run_epoch = 0
        # This instance's arm nonce: the guard accepts only commands that echo it (eha.safety).
        self._nonce = secrets.token_hex(8)
        self.loop: VelocityLoop | None = None
        self.profile = None
        self.profile_name = ""
        self._mode = "idle"
        self._engaging = False
        self._joystick = 0.0
        self._t_start: float | None = None
        self._last_seq: int | None = None
        self._seq = 0
        self._dof = 0.0
        self._detected = False
        self._denoised: tuple[float, float] | None = None
        self._was_latched = False
        self._trip_note = ""
        # Online tuning: candidate gains are trials that revert unless confirmed.
        self._trial = TrialGains(settings.loop.healthy)
        self._trial_owners: dict[str, object] = {}
        self._t_now = 0.0

    def setup(self) -> None:
        warm_up()
        # The loop acts on the newest sample only: a backlog would only add delay.
        self.subscribe_latest(self.keys.sensor_raw, SensorSample, self._on_sample)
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
    def _on_dof(self, msg: FaultStatus) -> None:
        with self._lock:
            self._dof, self._detected = msg.dof, msg.detected

    def _on_actuator_state(self, msg: ActuatorState) -> None:
        # A tripped guard ignores every further command: end the run rather than
        # pretend to control a machine that is held in its safe state.
        if msg.tripped:
            with self._lock:
                if self._t_start is not None and msg.t >= self._t_start and not self._trip_note:
                    self._trip_note = f"actuator guard tripped: {msg.reason}"
                    self.count("runs_ended_by_guard_trip")

    def _on_denoised(self, msg: DenoisedSample) -> None:
        with self._lock:
            self._denoised = (msg.p_a, msg.p_b)

    def _on_joystick(self, msg: JoystickSample) -> None:
        with self._lock:
            self._joystick = msg.value

    def _on_sample(self, msg: SensorSample) -> None:
        with self._lock:
            if self._last_seq is not None and msg.seq <= self._last_seq:
                self.decoder.reject(self.keys.sensor_raw, f"seq {msg.seq} not after {self._last_seq}")
                return
            if self._last_seq is not None and msg.seq != self._last_seq + 1:
                self.count("sequence_gaps")
            self._last_seq = msg.seq
            if self.loop is None or abs(self.loop.dt - msg.dt) > 1e-9:
                self.loop = VelocityLoop(self.cfg.loop, 1.0 / msg.dt)
            loop = self.loop
            self._t_now = msg.t
            self._apply_healthy(self._trial.tick(msg.t))
            if self._engaging and self._t_start is None:
                self._t_start = msg.t
            # Engaged from the first sample after the actuator was armed; samples queued
            # before that belong to no run and leave the loop idle (tracking 0 V).
            engaged = self._t_start is not None and msg.t >= self._t_start
            command, done = 0.0, False
            if engaged and self.profile is not None and self._mode in ("input", "reference"):
                t_run = msg.t - self._t_start
                done = t_run >= self.profile.duration
                command = float(self.profile(t_run)) if not done else 0.0
            note = ""
            if engaged and self._trip_note:
                done, note, command = True, self._trip_note, 0.0
            mode = self._mode if engaged and not done else "idle"
            if loop.mode != mode:
                loop.set_mode(mode)
            p_a, p_b = (self._denoised if self._denoised is not None else (msg.p_a, msg.p_b))
            out = loop.step(msg.t, msg.dt, msg.x, p_a, p_b, command=command, joystick=self._joystick,
                            dof=self._dof, detected=self._detected)
            latched_now = out.latched and not self._was_latched
            self._was_latched = out.latched
            epoch = self._run_epoch
            if done:
                self._t_start = None
                self._mode = "idle"
                self._apply_healthy(self._trial.run_ended(msg.t))
            seq = self._seq
            self._seq += 1
        if engaged:
            u, y, z = (0.0, False, False) if done else (out.u, out.sol_y, out.sol_z)
            self.publish(self.keys.actuator_command, ActuatorCommand(
                source=self.instance, seq=seq, t=msg.t, u=u, sol_y=y, sol_z=z, reply_to=msg.seq,
                nonce=self._nonce))
        if engaged or seq % self.cfg.status_every == 0:
            self.publish(self.keys.control_status, ControlStatus(
                source=self.instance, seq=seq, t=msg.t, mode=mode, profile=self.profile_name,
                reference=out.reference, velocity=out.velocity, error=out.error, u_h=out.u_h, u_f=out.u_f,
                weights=out.weights, u=out.u, sol_y=out.sol_y, sol_z=out.sol_z, p_a=p_a, p_b=p_b, x=msg.x,
                dof_set=out.dof_set, latched=out.latched, done=done, note=note))
        if done:
            threading.Thread(target=self._disarm, args=("profile finished", epoch), daemon=True).start()
        if latched_now:
            self.count("dof_latched")
            threading.Thread(target=self._detector, args=("dormant",), daemon=True).start()

    # -- side effects on other services (off the sample thread) ---------------------
    def _disarm(self, reason: str, epoch: int | None = None) -> None:
        """Disarm the actuator; with ``epoch``, only if no run was engaged since then."""
        with self._actuator_lock:
            if epoch is not None and epoch != self._run_epoch:
                self.count("stale_disarm_skipped")
                return
            try:
                request(self.session, self.keys.command("actuator", "disarm"), {"reason": reason}, timeout=2.0)
            except (TimeoutError, RuntimeError) as exc:
                log.warning("disarm after run failed: %s", exc)

    def _detector(self, verb: str) -> None:
        try:
            request(self.session, self.keys.command("fault", verb), timeout=2.0)
        except (TimeoutError, RuntimeError) as exc:
            self.count(f"detector_{verb}_failed")
            log.info("fault detector did not answer %s: %s", verb, exc)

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
        with self._actuator_lock:
            with self._lock:
                self._run_epoch += 1
            try:
                ack = request(self.session, self.keys.command("actuator", "arm"), {"nonce": self._nonce}, timeout=3.0)
            except (TimeoutError, RuntimeError) as exc:
                ack = self.ack(False, str(exc))
        with self._lock:
            self._engaging = False
            if not ack.ok:
                self._t_start, self._mode = None, "idle"
                return ack
            self._trial.run_started(self._t_now)
            # The sample published at arming time is the run's zero; the run starts after it.
            self._t_start = float(ack.state.get("t", 0.0)) + 1e-9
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
            self._apply_healthy(self._trial.run_ended(self._t_now))
        self._disarm("stopped by request")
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
                # Values not named keep their current setting.
                current = getattr(self.loop.settings, which).model_dump()
                model = PIDGains if which == "pid" else FOPIDParams
                try:
                    params = model(**{**current, **values})
                except ValueError as exc:  # pydantic.ValidationError included
                    return self.ack(False, f"invalid {which} parameters: {exc}")
                if which == "healthy":
                    try:
                        params = (self._trial.begin(self._t_now, params, lease_s, owner) if trial
                                  else self._trial.set_good(params))
                    except TrialRefused as exc:
                        return self.ack(False, str(exc))
                    if trial:
                        self._watch_owner(owner)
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

    def _watch_owner(self, owner: str) -> None:
        """Revert the owner's trial when its liveliness token disappears (a killed tuner)."""
        if owner in self._trial_owners:
            return

        import zenoh

        def on_token(sample) -> None:
            if sample.kind == zenoh.SampleKind.DELETE:
                with self._lock:
                    self._apply_healthy(self._trial.owner_lost(owner))

        self._trial_owners[owner] = self.session.liveliness().declare_subscriber(owner, on_token)
        self._declared.append(self._trial_owners[owner])

    def _cmd_maintenance(self, req: Request):
        with self._lock:
            if self.loop is not None:
                self.loop.maintenance_done()
            self._was_latched = False
            # The detector's last pre-repair indication must not count towards a new latch.
            self._dof, self._detected = 0.0, False
        self._detector("activate")
        return self.ack(True, "DoF_set latch cleared; fault detection re-activated")

    def safe_state(self) -> None:
        with self._lock:
            running = self._t_start is not None
            self._t_start = None
        if running:
            self._disarm("controller stopping")


def main(argv: list[str] | None = None) -> int:
    return service_main(ControllerService, ControllerSettings, argv)
