"""Simulator service: the EHA plant and its sensors behind the same keys as the I/O bridge.

It publishes :class:`~eha.messages.SensorSample` on ``sensor/raw`` exactly as the
Raspberry Pi I/O bridge does (ADC codes converted by the same functions), takes
:class:`~eha.messages.ActuatorCommand` from ``actuator/command`` through the
same :class:`~eha.safety.CommandGuard`, and adds what a rig cannot: the true
plant state on ``sim/truth`` and fault injection on ``sim/cmd/*``. Like the I/O
bridge, it publishes its samples again every ``block_rows`` samples as one
:class:`~eha.messages.SensorBlock` on ``sensor/block``, for the observers
(:mod:`eha.blocks`).

Sample ``k`` carries the guard output the plant was stepped with between
sample ``k - 1`` and sample ``k`` (``applied_*``, ``armed``, ``tripped``; see
:class:`~eha.messages.SensorSample`): the command applied over ``[t_k, t_k+1)``
is reported by sample ``k + 1``.

Timing modes
------------
realtime
    the simulator is the clock: one step per period against absolute wall-clock
    deadlines; a command that arrives after its deadline is counted as late and
    the previous command is held (as on the rig). A period the simulator itself
    overran (it reached the deadline already late) during a run is counted as
    ``behind_real_time`` (a share of ``armed_steps``), and a command that missed such a deadline as
    ``late_commands_simulator_behind``, not as the controller's ``late_commands``;
    in such a period the simulator waits up to one period of wall time for the
    command before stepping, so that its own lateness does not starve the
    controller (simulated time then runs slower than the wall clock).
lockstep
    after publishing sample k the simulator waits for the command answering k,
    then steps: deterministic, independent of machine load (tests).
paced
    lock-step, but never ahead of the wall clock: the simulator waits for the
    command answering k (up to ``lockstep_timeout_s``, then the guard trips)
    and steps at the period's deadline at the earliest. On an idle machine it
    runs at real time; on a busy one simulated time stretches instead of the
    plant being stepped without a command, and the periods that ended past
    their deadline are counted as ``behind_real_time``. The simulated demo of
    ``eha up`` uses it; it is a simulation's choice, not a rig's: the io-bridge
    always keeps its wall-clock watchdog.
free
    steps as fast as it can without waiting for commands.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Literal

import numpy as np
from pydantic import Field

from eha.blocks import BlockBuilder, BlockSettings
from eha.messages import ActuatorCommand, ActuatorState, PlantTruth, Request, SensorSample
from eha.pacing import Pacer, PacingSettings
from eha.plant import EHAPlant, PlantParams, SensorConfig, SensorModel
from eha.plant.truth import TruthPlant, sample_truth
from eha.safety import CommandGuard, GuardSettings
from eha.stats import LatencyStats
from eha.service import Service, service_main
from eha.settings import ServiceSettings

log = logging.getLogger(__name__)


class SimulatorSettings(ServiceSettings, PacingSettings, BlockSettings):
    rate_hz: float = Field(default=1000.0, gt=0, le=20000, description="sensor sample rate [Hz]")
    timing: Literal["realtime", "paced", "lockstep", "free"] = "realtime"
    seed: int = Field(default=0, ge=0, description="noise seed: identical seed -> identical output")
    plant: PlantParams = Field(default_factory=PlantParams)
    plant_model: Literal["design", "truth"] = Field(
        default="design", description="design model, or a truth-model rig drawn from truth_seed (plant.m_load kept)")
    truth_seed: int = Field(default=0, ge=0, description="seed of the truth-model rig's parameters")
    sensors: SensorConfig = Field(default_factory=SensorConfig)
    guard: GuardSettings = Field(default_factory=GuardSettings)
    lockstep_timeout_s: float = Field(default=1.0, gt=0, description="lock-step: wall time to wait for a command")
    truth_every: int = Field(default=10, ge=1, description="publish sim/truth every n samples")
    state_every: int = Field(default=10, ge=1, description="publish actuator/state every n samples")
    overrun_slack_s: float = Field(default=0.05, gt=0, description="restart the schedule after a stall this long")


class SimulatorService(Service):
    """Plant simulator standing in for the rig and its I/O bridge."""

    name = "simulator"
    loop_hops = ("built", "published", "answered", "cmd_decoded", "applied")

    def __init__(self, settings: SimulatorSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self.dt = 1.0 / settings.rate_hz
        if settings.plant_model == "truth":
            truth = sample_truth(settings.truth_seed, load=settings.plant.m_load, base=settings.plant)
            self.plant = TruthPlant(truth, seed=settings.seed)
            self.sensors = SensorModel(truth.sensors(settings.sensors), seed=settings.seed)
        else:
            self.plant = EHAPlant(settings.plant)
            self.sensors = SensorModel(settings.sensors, seed=settings.seed)
        self._beta0 = self.plant.params.beta_e
        self.guard = CommandGuard(settings.guard)
        self._lock = threading.Lock()
        self._answered = threading.Condition(self._lock)
        self._t = 0.0
        self._seq = 0
        self._blocks = BlockBuilder(settings.block_rows)
        self._last_reply_to = -1
        # When each sample of the last few seconds was published (ring by seq): the latency of
        # a command is taken against its own sample, a late one included.
        self._published_at = np.zeros(4096)
        self.latency = LatencyStats()
        self._guard_epoch = 0
        self._arm_seq = -1
        self._command_reply_to = None  # reply_to of the command the guard holds
        # Output of the last step and the guard state after it, reported by the next sample.
        self._applied = (0.0, False, False, None, False, False)
        # Per sample (ring): did the simulator itself reach that sample's deadline late? Then a
        # command that missed it is the simulator's lateness, not the controller's.
        self._behind = np.zeros(4096, dtype=bool)

    # -- subscriptions and commands ------------------------------------------
    def setup(self) -> None:
        # Compile/load the plant and sensor kernels before announcing the service.
        scratch = EHAPlant(self.cfg.plant)
        scratch.step(0.0, self.dt, 0.0, False, False)
        SensorModel(self.cfg.sensors, seed=0).sample(0.0, scratch.p_a, scratch.p_b, scratch.position)
        # inline: a composed controller hands its command over in its own thread (the handler only
        # takes the guard's lock for microseconds); the simulator's loop never waits on it.
        self.subscribe(self.keys.actuator_command, ActuatorCommand, self._on_command,
                       hops=("answered", "cmd_decoded", lambda cmd: cmd.reply_to), inline=True)
        self.command("sim", "fault", self._cmd_fault)
        self.command("sim", "load", self._cmd_load)
        self.command("sim", "reset", self._cmd_reset)
        self.command("actuator", "arm", self._cmd_arm)
        self.command("actuator", "disarm", self._cmd_disarm)

    def _on_command(self, cmd: ActuatorCommand) -> None:
        received = time.perf_counter()
        with self._lock:
            if self.guard.foreign(cmd.nonce):
                # Not the armer's: no latency, lateness or watchdog credit (counted by the guard).
                self.count("commands_rejected")
                return
            if cmd.reply_to is not None and 0 <= self._seq - cmd.reply_to < self._published_at.size:
                published = self._published_at[cmd.reply_to % self._published_at.size]
                if published > 0.0:
                    self.latency.add(received - published)
            if cmd.reply_to is not None and cmd.reply_to < self._seq and self.guard.armed:
                # Its sample's step has been taken (the previous command was held): late.
                if self._behind[cmd.reply_to % self._behind.size]:
                    self.count("late_commands_simulator_behind")
                else:
                    self.count("late_commands")
            if cmd.reply_to is not None and cmd.reply_to > self._seq:
                self.decoder.reject(self.keys.actuator_command, f"reply_to {cmd.reply_to} is in the future")
                return
            # Sample k was taken at k * dt: the guard judges the command's freshness by it.
            sample_t = None if cmd.reply_to is None else cmd.reply_to * self.dt
            if self.guard.accept(self._t, cmd.u, cmd.sol_y, cmd.sol_z, cmd.nonce, sample_t):
                self._command_reply_to = cmd.reply_to
                if cmd.reply_to is not None:
                    self._last_reply_to = max(self._last_reply_to, cmd.reply_to)
            else:
                self.count("commands_rejected")
            self._answered.notify_all()

    def status(self):
        st = super().status()
        counters = dict(st.counters)
        with self._lock:
            counters.update(self.latency.summary_us())
        return st.model_copy(update={"counters": counters})

    def _cmd_fault(self, req: Request):
        kind = req.args.get("kind")
        with self._lock:
            if kind == "leakage":
                if "lpm" in req.args:
                    dp = float(req.args.get("dp_pa", 3.0e6))
                    self.plant.set_leakage_lpm(float(req.args["lpm"]), dp)
                elif "coeff" in req.args:
                    self.plant.set_leakage_coeff(float(req.args["coeff"]))
                else:
                    return self.ack(False, "leakage needs 'lpm' (with optional 'dp_pa') or 'coeff'")
            elif kind == "bulk_modulus":
                self.plant.set_bulk_modulus(float(req.args["value"]))
            elif kind == "clear":
                self.plant.set_leakage_coeff(0.0)
                self.plant.set_bulk_modulus(self._beta0)
            else:
                return self.ack(False, f"unknown fault kind {kind!r}: leakage | bulk_modulus | clear")
            self.count(f"fault_{kind}")
            return self.ack(True, f"{kind} applied at t={self._t:.3f} s", **self._fault_state())

    def _cmd_load(self, req: Request):
        mass = float(req.args["mass"])
        with self._lock:
            self.plant.set_load_mass(mass)
            return self.ack(True, f"load {mass:g} kg at t={self._t:.3f} s", **self._fault_state())

    def _cmd_reset(self, req: Request):
        with self._lock:
            self.plant.reset()
            self.guard.disarm("reset")
            self._guard_changed()
            return self.ack(True, f"plant reset at t={self._t:.3f} s, guard disarmed", t=self._t, seq=self._seq,
                            **self._fault_state())

    def _guard_changed(self) -> None:
        """Wake a lock-step wait: an arm or disarm ends the wait for the old run's command."""
        self._guard_epoch += 1
        self._answered.notify_all()

    def _cmd_arm(self, req: Request):
        with self._lock:
            nonce = req.args.get("nonce")
            if nonce is not None and not (isinstance(nonce, str) and 0 < len(nonce) <= 64):
                return self.ack(False, "nonce must be a string of 1..64 characters")
            if not self.guard.arm(self._t, nonce):
                return self.ack(False, "armed by another controller instance; disarm first")
            self._arm_seq = self._seq
            self._command_reply_to = None  # arming clears the guard's command
            self._guard_changed()
            return self.ack(True, f"armed at t={self._t:.3f} s", t=self._t, seq=self._seq)

    def _cmd_disarm(self, req: Request):
        with self._lock:
            self.guard.disarm(str(req.args.get("reason", "disarmed by request")))
            self._guard_changed()
            return self.ack(True, "disarmed")

    def _fault_state(self) -> dict:
        return {
            "leakage_coeff": self.plant.params.K_l,
            "bulk_modulus": self.plant.params.beta_e,
            "load_mass": self.plant.params.m_load,
        }

    # -- the loop ---------------------------------------------------------------
    def _sample(self) -> SensorSample:
        # The truth rig's transducers add bandwidth, offset and gain error before the noise.
        p_a, p_b = (self.plant.measured_pressures() if isinstance(self.plant, TruthPlant)
                    else (self.plant.p_a, self.plant.p_b))
        code_a, code_b, count = self.sensors.sample(self._t, p_a, p_b, self.plant.position)
        p_a, p_b, x = self.sensors.to_physical(code_a, code_b, count)
        u, sol_y, sol_z, reply_to, armed, tripped = self._applied
        return SensorSample(
            source=self.instance, seq=self._seq, t=self._t, p_a=p_a, p_b=p_b, x=x,
            adc_a=int(code_a), adc_b=int(code_b), encoder=int(count), dt=self.dt, applied_u=u,
            applied_sol_y=sol_y, applied_sol_z=sol_z, applied_reply_to=reply_to, armed=armed, tripped=tripped,
        )

    def _truth(self) -> PlantTruth:
        p = self.plant
        return PlantTruth(
            source=self.instance, seq=self._seq, t=self._t, x=p.position, v=p.velocity, p_a=p.p_a,
            p_b=p.p_b, omega=p.omega_m, leakage_coeff=p.params.K_l, leakage_flow=p.flows()["leakage"],
            bulk_modulus=p.params.beta_e, load_mass=p.params.m_load,
        )

    def run(self) -> None:
        # Built here, not in __init__: the timerfd is the loop thread's, closed when the loop ends.
        with Pacer(self.cfg.pacing, self.cfg.spin_tail_s) as pacer:
            self._loop(pacer)
        self.publish_blocks((self._blocks.flush(),))

    def _loop(self, pacer: Pacer) -> None:
        timing = self.cfg.timing
        next_deadline = time.perf_counter()
        hops = self.hops
        while not self.stop_event.is_set():
            if hops is not None:
                hops.mark("built", self._seq)
            with self._lock:
                sample = self._sample()
                truth = self._truth() if self._seq % self.cfg.truth_every == 0 else None
            with self._lock:
                self._published_at[sample.seq % self._published_at.size] = time.perf_counter()
            if hops is not None:
                hops.mark("published", sample.seq)
            self.publish(self.keys.sensor_raw, sample)
            blocks = self._blocks.add(sample)
            if truth is not None:
                self.publish(self.keys.sim_truth, truth)
            k = sample.seq
            if timing in ("lockstep", "paced"):
                with self._lock:
                    armed = self.guard.armed and not self.guard.tripped
                    epoch = self._guard_epoch
                    # A sample published before (or while) the guard was armed belongs to no
                    # run: the controller does not answer it, so it must not be waited for.
                    if armed and k > self._arm_seq and not self._answered.wait_for(
                        lambda: self._last_reply_to >= k or self.stop_event.is_set() or self._guard_epoch != epoch,
                        timeout=self.cfg.lockstep_timeout_s,
                    ):
                        # In lock-step the wait itself is the watchdog: simulated time does
                        # not advance while the command is missing, so trip now.
                        self.count("lockstep_timeouts")
                        self.guard.trip(f"no command for sample {k} within {self.cfg.lockstep_timeout_s:g} s")
            if timing in ("realtime", "paced") or (timing == "lockstep" and not armed):
                # Absolute deadlines, so sleep jitter does not accumulate; after a stall
                # longer than the slack the schedule restarts instead of racing to catch up.
                # (Disarmed, lock-step has nobody to wait for: it keeps real time rather than spin.)
                next_deadline += self.dt
                now = time.perf_counter()
                delay = next_deadline - now
                # Past the deadline before sleeping: this period went to the simulator itself
                # (its own step and publishing, or the scheduler), the controller had no time.
                behind = timing in ("realtime", "paced") and delay <= 0
                self._behind[k % self._behind.size] = behind
                if behind:
                    with self._lock:
                        in_run = self.guard.armed and not self.guard.tripped and k > self._arm_seq
                    if in_run:  # a share of the run's periods (armed_steps), as eha up reports it
                        self.count("behind_real_time")
                if delay > 0:
                    pacer.wait_until(next_deadline, now)
                elif behind and timing == "realtime":
                    # The simulator itself is late: the controller is still owed its period.
                    # Wait up to one period (wall time) for the answer to k rather than step at
                    # once and charge the simulator's lateness to the controller (simulated time
                    # then runs slower than the wall clock, which behind_real_time reports). A
                    # controller that is gone still trips the guard: 50 such steps, 0.1 s.
                    with self._lock:
                        if self.guard.armed and not self.guard.tripped and k > self._arm_seq:
                            self._answered.wait_for(lambda: self._last_reply_to >= k or self.stop_event.is_set(),
                                                    timeout=self.dt)
                if delay < -self.cfg.overrun_slack_s:
                    self.count("overruns")
                    next_deadline = time.perf_counter()
            else:
                next_deadline = time.perf_counter()
            if hops is not None:
                hops.mark("applied", k)
            self._step(k)
            # After the step, where the controller (composed: in this process) has answered k
            # and is idle, not while it computes.
            self.publish_blocks(blocks)

    def _step(self, k: int) -> None:
        """Step the plant over sample ``k``'s period with the guard output; publish the state when due."""
        with self._lock:
            # The sample published before arming was never meant to be answered.
            if self.guard.armed and not self.guard.tripped and k > self._arm_seq:
                self.count("armed_steps")
                if self._last_reply_to < k:
                    self.count("steps_without_command")
            out = self.guard.output(self._t)
            self.plant.step(self._t, self.dt, out.u, out.sol_y, out.sol_z)
            active = out.armed and not out.tripped
            self._applied = (out.u, out.sol_y, out.sol_z, self._command_reply_to if active else None,
                             out.armed, out.tripped)
            self._seq += 1
            self._t = self._seq * self.dt
            state_due = self._seq % self.cfg.state_every == 0
            if state_due:
                state = ActuatorState(
                    source=self.instance, seq=self._seq, t=self._t, u=out.u, sol_y=out.sol_y,
                    sol_z=out.sol_z, armed=out.armed, tripped=out.tripped, reason=out.reason,
                    last_trip=out.last_trip, late_commands=self.counted("late_commands"),
                )
            guard_counts = dict(self.guard.counters)
        with self._events_lock:
            for name, n in guard_counts.items():
                self.events[f"guard_{name}"] = n
        if state_due:
            self.publish(self.keys.actuator_state, state)

    def safe_state(self) -> None:
        with self._lock:
            self.guard.disarm("service stopping")
            out = self.guard.output(self._t)
            final = ActuatorState(source=self.instance, seq=self._seq, t=self._t, u=out.u, sol_y=out.sol_y,
                                  sol_z=out.sol_z, armed=out.armed, tripped=out.tripped, reason=out.reason,
                                  last_trip=out.last_trip, late_commands=self.counted("late_commands"))
        # The last word on the actuator key is the safe state (not the last armed one).
        self.publish(self.keys.actuator_state, final)


def main(argv: list[str] | None = None) -> int:
    return service_main(SimulatorService, SimulatorSettings, argv)
