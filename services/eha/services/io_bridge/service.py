"""I/O bridge service: the real actuator side (Raspberry Pi) behind the same keys as the simulator.

Every sample period it reads both pressures and the encoder through
:mod:`eha.hardware`, publishes a :class:`~eha.messages.SensorSample` on
``sensor/raw`` (the simulator's fields and units: codes converted by the same
functions), and at the next deadline applies the newest
:class:`~eha.messages.ActuatorCommand` that passed the
:class:`~eha.safety.CommandGuard` (the command answering sample k acts over
the period after k, as in the simulator's real-time mode). It publishes
:class:`~eha.messages.ActuatorState` every ``state_every`` samples and answers
``actuator/cmd/arm`` and ``actuator/cmd/disarm``. Every ``block_rows`` samples
it publishes them again as one :class:`~eha.messages.SensorBlock` on
``sensor/block``, for the observers (:mod:`eha.blocks`), after the deadline's
write. Sample ``k`` carries what
was written to the outputs at the deadline after sample ``k - 1`` and the
guard state after that write (``applied_*``, ``armed``, ``tripped``; see
:class:`~eha.messages.SensorSample`).

Safety: the guard starts disarmed (motor 0 V, solenoids off) and trips,
latched until re-armed, when no valid command came for ``guard.timeout_s``.
Any hardware error (ADC timeout, clipped or open-wire reading, I2C failure,
GPIO failure) trips it as well, with the error as the reason; the failed
sample is not published (its ``seq`` is skipped, so consumers see the gap)
and arming is refused until a reading succeeds again. On exit, SIGTERM or
SIGINT, the outputs go to the safe state before the devices are released.

Time ``t`` is monotonic seconds since the service started.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Literal

from pydantic import Field, model_validator

from eha.blocks import BlockBuilder, BlockSettings
from eha.hardware import SAFE_OUTPUTS, HardwareError, Outputs, make_hardware
from eha.hardware.encoder import EncoderSettings
from eha.hardware.interface import (
    AdcSettings,
    FakeSettings,
    HardwareSettings,
    PwmSettings,
    SolenoidSettings,
)
from eha.hardware.motor import MotorStage
from eha.hardware.scaling import TransducerChain
from eha.messages import ActuatorCommand, ActuatorState, Request, SensorSample
from eha.pacing import Pacer, PacingSettings
from eha.safety import CommandGuard, GuardSettings
from eha.service import Service, service_main
from eha.settings import ServiceSettings
from eha.stats import LatencyStats

log = logging.getLogger(__name__)

SAMPLE_TIMES = 4096  # > 1 s at the highest rate: any answer to an older sample is stale


class IoBridgeSettings(ServiceSettings, PacingSettings, BlockSettings):
    hardware: Literal["fake", "pi"] = Field(
        default="fake", description="pi: the rig (smbus2 + lgpio); fake: register-level fakes (laptop, tests)"
    )
    rate_hz: float = Field(default=100.0, gt=0, le=3300, description="sample rate [Hz] (thesis main program: 100)")
    budget_fraction: float = Field(
        default=0.8, gt=0, le=1.0, description="share of the period the worst-case ADC bus time may take"
    )
    gpio_chip: int = Field(default=0, ge=0, description="/dev/gpiochip<n>")
    adc: AdcSettings = Field(default_factory=AdcSettings)
    transducer: TransducerChain = Field(default_factory=TransducerChain)
    encoder: EncoderSettings = Field(default_factory=EncoderSettings)
    solenoids: SolenoidSettings = Field(default_factory=SolenoidSettings)
    pwm: PwmSettings = Field(default_factory=PwmSettings)
    motor: MotorStage = Field(default_factory=MotorStage)
    fake: FakeSettings = Field(default_factory=FakeSettings)
    guard: GuardSettings = Field(default_factory=GuardSettings)
    state_every: int = Field(default=1, ge=1, description="publish actuator/state every n samples")
    overrun_slack_s: float = Field(default=0.05, gt=0, description="restart the schedule after a stall this long")

    def hardware_settings(self) -> HardwareSettings:
        return HardwareSettings(
            backend=self.hardware, gpio_chip=self.gpio_chip, adc=self.adc, transducer=self.transducer,
            encoder=self.encoder, solenoids=self.solenoids, pwm=self.pwm, motor=self.motor, fake=self.fake,
        )

    @model_validator(mode="after")
    def _feasible(self) -> IoBridgeSettings:
        self.hardware_settings().check_rate(self.rate_hz, self.budget_fraction)
        return self


class IoBridgeService(Service):
    """Raspberry Pi I/O bridge: pressure ADC, encoder, solenoids and motor PWM of the rig."""

    name = "io-bridge"

    def __init__(self, settings: IoBridgeSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self.dt = 1.0 / settings.rate_hz
        self.hw = make_hardware(settings.hardware_settings())
        self.guard = CommandGuard(settings.guard)
        self._lock = threading.Lock()
        self._t0 = time.perf_counter()
        self._seq = 0
        self._blocks = BlockBuilder(settings.block_rows)
        self._pending_blocks: tuple = ()
        self._t = 0.0
        self._arm_seq = -1
        self._last_reply_to = -1
        self._hw_fault = ""
        self._command_reply_to = None  # reply_to of the command the guard holds
        # Outputs of the last write and the guard state after it, reported by the next sample.
        self._applied = (0.0, False, False, None, False, False)
        self.latency = LatencyStats()
        self.read_time = LatencyStats()
        # (seq, t, when it was published) of the recent samples, by seq modulo the size: the guard
        # dates a command by the sample it answers (an answer to a sample no longer in it is far
        # older than any budget), and its latency is taken against that sample's publication, a
        # late command included (as the simulator does).
        self._sample_times: list[tuple[int, float, float]] = [(-1, 0.0, 0.0)] * SAMPLE_TIMES

    def now(self) -> float:
        return time.perf_counter() - self._t0

    # -- setup and commands ------------------------------------------------------
    def setup(self) -> None:
        try:
            self.hw.configure()
            self.hw.activate()
        except HardwareError as exc:
            log.error("%s: hardware does not start: %s", self.instance, exc)
            raise SystemExit(1) from exc
        # inline: a composed controller hands its command over in its own thread (the handler only
        # takes the guard's lock, never held across hardware I/O); the loop never waits on it.
        self.subscribe(self.keys.actuator_command, ActuatorCommand, self._on_command, inline=True)
        self.command("actuator", "arm", self._cmd_arm)
        self.command("actuator", "disarm", self._cmd_disarm)

    def _on_command(self, cmd: ActuatorCommand) -> None:
        received = time.perf_counter()
        with self._lock:
            if self.guard.foreign(cmd.nonce):
                # Not the armer's: no latency, lateness or watchdog credit (counted by the guard).
                self.count("commands_rejected")
                return
            if cmd.reply_to is not None:
                seq, _, published = self._sample_times[cmd.reply_to % SAMPLE_TIMES]
                if seq == cmd.reply_to:
                    self.latency.add(received - published)
            if cmd.reply_to is not None and cmd.reply_to < self._seq and self.guard.armed:
                self.count("late_commands")  # its sample's period is over: the previous command was held
            if cmd.reply_to is not None and cmd.reply_to > self._seq:
                self.decoder.reject(self.keys.actuator_command, f"reply_to {cmd.reply_to} is in the future")
                return
            sample_t = self._sample_time(cmd.reply_to)
            if self.guard.accept(self.now(), cmd.u, cmd.sol_y, cmd.sol_z, cmd.nonce, sample_t):
                self._command_reply_to = cmd.reply_to
                if cmd.reply_to is not None:
                    self._last_reply_to = max(self._last_reply_to, cmd.reply_to)
            else:
                self.count("commands_rejected")

    def _sample_time(self, seq: int | None) -> float | None:
        """When sample ``seq`` was read (None for none; -inf if it is no longer known: stale)."""
        if seq is None:
            return None
        known, t, _ = self._sample_times[seq % SAMPLE_TIMES]
        return t if known == seq else -math.inf

    def _cmd_arm(self, req: Request):
        with self._lock:
            if self._hw_fault:
                return self.ack(False, f"hardware fault: {self._hw_fault}")
            nonce = req.args.get("nonce")
            if nonce is not None and not (isinstance(nonce, str) and 0 < len(nonce) <= 64):
                return self.ack(False, "nonce must be a string of 1..64 characters")
            t = self.now()
            if not self.guard.arm(t, nonce):
                return self.ack(False, "armed by another controller instance; disarm first")
            self._arm_seq = self._seq
            self._command_reply_to = None  # arming clears the guard's command
            # t is the arming instant: every sample and state later than it belongs to this run.
            return self.ack(True, f"armed at t={t:.3f} s", t=t, seq=self._seq)

    def _cmd_disarm(self, req: Request):
        with self._lock:
            self.guard.disarm(str(req.args.get("reason", "disarmed by request")))
            return self.ack(True, "disarmed")

    def status(self):
        st = super().status()
        counters = dict(st.counters)
        with self._lock:
            counters.update(self.latency.summary_us())
            counters.update({"read" + k[len("latency"):]: v for k, v in self.read_time.summary_us().items()})
        counters["encoder_errors"] = self.hw.decoder.errors
        if self.hw.active:
            try:
                counters.update(self.hw.output_levels())
            except HardwareError:
                self.count("status_readback_failed")
        return st.model_copy(update={"counters": counters})

    # -- the loop ------------------------------------------------------------------
    def _fault(self, where: str, exc: Exception) -> None:
        """A hardware error: trip (latched), remember why, force the safe outputs."""
        reason = f"hardware ({where}): {type(exc).__name__}: {exc}"
        self.count(f"hardware_errors:{type(exc).__name__}")
        with self._lock:
            if reason != self._hw_fault:
                log.error("%s: %s", self.instance, reason)
            self._hw_fault = reason
            self.guard.trip(reason)
        try:
            self.hw.write(SAFE_OUTPUTS)
        except HardwareError:
            self.count("safe_write_failed")

    def _read(self) -> None:
        started = time.perf_counter()
        t = started - self._t0
        try:
            r = self.hw.read(t)
        except HardwareError as exc:
            self._fault("read", exc)
            return
        self.read_time.add(time.perf_counter() - started)
        with self._lock:
            self._hw_fault = ""
            self._t = t
            u, sol_y, sol_z, reply_to, armed, tripped = self._applied
            sample = SensorSample(
                source=self.instance, seq=self._seq, t=t, p_a=r.p_a, p_b=r.p_b, x=r.x,
                adc_a=r.code_a, adc_b=r.code_b, encoder=r.count, dt=self.dt, applied_u=u,
                applied_sol_y=sol_y, applied_sol_z=sol_z, applied_reply_to=reply_to, armed=armed,
                tripped=tripped,
            )
            self._sample_times[self._seq % SAMPLE_TIMES] = (self._seq, t, time.perf_counter())
        self.publish(self.keys.sensor_raw, sample)
        self._pending_blocks = self._blocks.add(sample)
        self.count("samples")

    def _apply(self) -> None:
        with self._lock:
            k = self._seq
            if self.guard.armed and not self.guard.tripped and k > self._arm_seq:
                self.count("armed_steps")
                if self._last_reply_to < k:
                    self.count("steps_without_command")
            out = self.guard.output(self.now())
            reply_to = self._command_reply_to if out.armed and not out.tripped else None
            self._seq += 1
        try:
            applied = self.hw.write(Outputs(out.u, out.sol_y, out.sol_z))
        except HardwareError as exc:
            self._fault("write", exc)
            applied, reply_to = SAFE_OUTPUTS, None
        with self._lock:
            guard_counts = dict(self.guard.counters)
            tripped, reason = self.guard.tripped, self.guard.reason or self._hw_fault
            armed, last_trip = self.guard.armed, self.guard.last_trip
            # Dated with the guard state it reports (same lock as an arm, whose ack carries now()):
            # a state taken before an arm is never later than that arm, so the armer can tell
            # it from its own run's states (a stale trip or disarm must not end the new run).
            t_state = self.now()
            self._applied = (applied.u, applied.sol_y, applied.sol_z, reply_to, armed, tripped)
        with self._events_lock:
            for name, n in guard_counts.items():
                self.events[f"guard_{name}"] = n
        if k % self.cfg.state_every == 0:
            self.publish(self.keys.actuator_state, ActuatorState(
                source=self.instance, seq=k, t=t_state, u=applied.u, sol_y=applied.sol_y,
                sol_z=applied.sol_z, armed=armed, tripped=tripped, reason=reason, last_trip=last_trip,
                late_commands=self.counted("late_commands"),
            ))

    def run(self) -> None:
        # The stop event's wait sleeps in sleep (and in spin's coarse part), so a stop ends the wait;
        # a timerfd wait ends at its deadline, at most one period later. Closed when the loop ends.
        with Pacer(self.cfg.pacing, self.cfg.spin_tail_s, sleep=self.stop_event.wait) as pacer:
            self._loop(pacer)
        self.publish_blocks((self._blocks.flush(),))

    def _publish_pending_blocks(self) -> None:
        """Publish the blocks the last sample completed (once: a failed read adds none)."""
        blocks, self._pending_blocks = self._pending_blocks, ()
        self.publish_blocks(blocks)

    def _loop(self, pacer: Pacer) -> None:
        self._t0 = time.perf_counter()
        next_deadline = self._t0
        while not self.stop_event.is_set():
            self._read()
            # Absolute deadlines: sleep jitter does not accumulate; after a stall longer
            # than the slack the schedule restarts instead of racing to catch up.
            next_deadline += self.dt
            now = time.perf_counter()
            delay = next_deadline - now
            if delay > 0:
                pacer.wait_until(next_deadline, now)
            elif delay < -self.cfg.overrun_slack_s:
                self.count("overruns")
                next_deadline = time.perf_counter()
            self._apply()
            # After the deadline's write, not between the sample and the command's arrival.
            self._publish_pending_blocks()

    def safe_state(self) -> None:
        with self._lock:
            self.guard.disarm("service stopping")
        try:
            self.hw.deactivate()
        except HardwareError as exc:
            log.error("%s: safe state on exit failed: %s", self.instance, exc)
        else:
            # The last word on the actuator key is the safe state (not the last armed one).
            with self._lock:
                k, last_trip = self._seq, self.guard.last_trip
            self.publish(self.keys.actuator_state, ActuatorState(
                source=self.instance, seq=k, t=self.now(), u=0.0, sol_y=False, sol_z=False, armed=False,
                tripped=False, reason="service stopping", last_trip=last_trip,
                late_commands=self.counted("late_commands")))
        finally:
            self.hw.close()


def main(argv: list[str] | None = None) -> int:
    return service_main(IoBridgeService, IoBridgeSettings, argv)
