"""``eha up`` and ``eha run``: start services as processes on this machine."""

from __future__ import annotations

import importlib
import importlib.util
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING

import typer

from eha.cli.common import fail, target
from eha.processes import cpu_seconds, spawn, stop_processes

if TYPE_CHECKING:
    from eha.messages import ControlStatus

#: Service name -> module with ``main(argv) -> int``; `eha run` takes any of them.
SERVICE_MODULES = {
    "simulator": "eha.services.simulator.service",
    "denoiser": "eha.services.denoiser.service",
    "fault-detector": "eha.services.fault_detector.service",
    "controller": "eha.services.controller.service",
    "recorder": "eha.services.recorder.service",
    "tuner": "eha.services.tuner.service",
    "io-bridge": "eha.services.io_bridge.service",
    "foxglove": "eha.services.foxglove.service",
    "dashboard": "eha.services.dashboard.service",
}
#: Which services `eha up` puts into one process by default (eha.compose.LAYOUTS; docs/architecture.md).
DEFAULT_COMPOSE = "fast-loop"
#: What `eha up` starts by default, in start order (the tuner is started on demand).
UP_SERVICES = ("simulator", "denoiser", "fault-detector", "controller", "recorder")
#: Services on the 1 kHz loop's path: a process holding one of them keeps the default niceness.
LOOP_SERVICES = ("simulator", "controller", "io-bridge")
#: Niceness of `eha up`'s other processes. On a machine with fewer free cores than processes the
#: scheduler then runs the loop first when both wake (docs/architecture.md, "Observers at nice 10").
OBSERVER_NICE = 10


def _exists(module: str) -> bool:
    try:
        return importlib.util.find_spec(module) is not None
    except ModuleNotFoundError:  # the parent package is missing
        return False


def available_services() -> list[str]:
    """Services that `eha run` can start (their module is installed)."""
    return [name for name, mod in SERVICE_MODULES.items() if _exists(mod)]


def run(ctx: typer.Context, service: str = typer.Argument(
        "", help=f"service to run in this process: {' | '.join(SERVICE_MODULES)} (or several joined by '+', "
                 "e.g. simulator+controller; none: the services of the --config file's [process] table)")) -> None:
    """Run one service, or several in one process, in the foreground; extra options go to the service(s).

    Examples: ``eha run controller --connect tcp/192.168.1.20:7447 --rig bench``;
    ``eha run simulator+controller --set simulator:rate_hz=500`` (one process, one Zenoh session);
    ``eha run --config deploy/local.toml`` with ``[process] services = [...]`` in the file.
    """
    if not service or "+" in service:
        from eha.compose import main as compose_main

        raise typer.Exit(compose_main(([service] if service else []) + list(ctx.args)))
    if service not in available_services():
        fail(f"unknown service {service!r}; available: {', '.join(available_services())}", code=2)
    module = importlib.import_module(SERVICE_MODULES[service])
    raise typer.Exit(module.main(list(ctx.args)))


def hub(
    ctx: typer.Context,
    listen: list[str] = typer.Option([], help="endpoint(s) to listen on (default: the --hub endpoint)"),
) -> None:
    """Run only the Zenoh hub (a router-mode session) until interrupted, e.g. on a workstation.

    Example: ``eha --hub tcp/0.0.0.0:7447 hub`` lets services on a Raspberry Pi connect
    with ``--connect tcp/<workstation>:7447``.
    """
    import zenoh

    from eha.zenoh_config import hub_settings

    tgt = target(ctx)
    settings = hub_settings(tgt.zenoh(), tgt.hub)
    if listen:
        try:
            settings = settings.model_copy(update={"listen": type(settings)(listen=listen).listen})
        except ValueError as exc:
            raise typer.BadParameter(str(exc)) from exc
    from eha.security import InsecureConfig, open_hub

    try:
        session, _entities = open_hub(settings)
    except (InsecureConfig, ValueError) as exc:
        fail(f"refusing to start the hub secure: {exc}", code=2)
    except zenoh.ZError as exc:
        fail(f"cannot listen on {', '.join(settings.listen)}: {exc}")
    secure = " (TLS, usrpwd, access control)" if settings.security.enabled else ""
    typer.echo(f"hub for rig {tgt.rig!r} listening on {', '.join(settings.listen)}{secure}; Ctrl-C to stop")
    stop = threading.Event()
    previous = signal.signal(signal.SIGTERM, lambda *_: stop.set())
    try:
        while not stop.wait(0.5):
            pass
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, previous)
        session.close()


def trip_advice(note: str, timing: str) -> str:
    """What to try after a run that the actuator's guard ended (empty for any other early end).

    >>> trip_advice("actuator guard tripped: no valid command for 0.050 s", "realtime")[:40]
    'the loop missed its command deadline: on'
    >>> trip_advice("actuator guard tripped: no command for sample 7 within 1 s", "lockstep")[:33]
    'the controller answered no sample'
    """
    if "guard tripped" not in note:
        return ""
    if timing == "lockstep":
        return ("the controller answered no sample within the lock-step wait: see its log in the log "
                "directory below")
    return "the loop missed its command deadline: on a busy machine try --rt 20 as root, or --timing lockstep"


class StatusInbox:
    """Control-status payloads from Zenoh to ``eha up``'s loop, through a bounded ring.

    The subscription has a Zenoh ``RingChannel``: no Python callback per status. A
    callback would run on a Python thread of zenoh-python's, woken for every one of
    the 1000 statuses a second (3.9 % of a core, docs/architecture.md), or, run
    directly, would hold the hub's receive thread on the GIL (under ``--secure`` every
    message of the rig passes through it). The loop drains the ring; a ring found full
    means the loop fell ``capacity`` statuses behind and the oldest were overwritten,
    counted in ``overflows``.
    """

    def __init__(self, capacity: int = 20_000) -> None:  # 20 s of a 1 kHz loop
        self.capacity = capacity
        self.overflows = 0
        self._subscriber = None

    def subscribe(self, session, key: str):
        import zenoh

        self._subscriber = session.declare_subscriber(key, zenoh.handlers.RingChannel(self.capacity))
        return self._subscriber

    def take(self) -> list[bytes]:
        """Everything queued, oldest first (none before :meth:`subscribe`)."""
        taken: list[bytes] = []
        while self._subscriber is not None and (sample := self._subscriber.try_recv()) is not None:
            taken.append(sample.payload.to_bytes())
        if len(taken) >= self.capacity:
            self.overflows += 1
        return taken


def aborted_recordings(before: dict[str, int], now: dict[str, int]) -> list[str]:
    """The write errors (errno names) that stopped a recording between two recorder statuses.

    >>> aborted_recordings({"recording_aborted:ENOSPC": 1}, {"recording_aborted:ENOSPC": 2, "recordings": 3})
    ['ENOSPC']
    """
    prefix = "recording_aborted:"
    return sorted(name[len(prefix):] for name, n in now.items()
                  if name.startswith(prefix) and n > before.get(name, 0))


class RecorderWatch:
    """Asks the recorder's status every ``period_s`` without blocking ``eha up``'s loop.

    A recording that a write error stopped (disk full, I/O error) is otherwise noticed only
    by whoever next asks ``eha record stop``; ``eha up`` says it the moment it sees it.
    """

    def __init__(self, session, keys, period_s: float = 2.0, timeout_s: float = 1.0) -> None:
        self.session, self.key = session, keys.status("recorder")
        self.period_s, self.timeout_s = period_s, timeout_s
        self.counters: dict[str, int] | None = None  # the first status is the baseline
        self.aborted: list[str] = []
        self._pending = None
        self._asked = -math.inf

    def poll(self, now: float) -> list[str]:
        """Errno names of recordings stopped since the last poll (non-blocking)."""
        import zenoh

        from eha.client import decode_statuses

        new: list[str] = []
        if self._pending is not None:
            try:
                reply = self._pending.try_recv()
            except zenoh.ZError:  # the query ended with no (more) replies: nobody answered
                reply, self._pending = None, None
            if reply is not None and reply.ok is not None:
                self._pending = None
                for status in decode_statuses([reply]):  # one that does not decode is logged and skipped
                    new = self.seen(status.counters)
            elif now - self._asked > self.timeout_s:
                self._pending = None  # unanswered (a busy recorder): ask again later
        if self._pending is None and now - self._asked >= self.period_s:
            self._asked = now
            self._pending = self.session.get(self.key, timeout=self.timeout_s)
        return new

    def seen(self, counters: dict[str, int]) -> list[str]:
        """Take a recorder status's counters; the aborts since the one before (none for the first)."""
        new = aborted_recordings(self.counters, counters) if self.counters is not None else []
        self.counters = counters
        self.aborted += new
        return new


#: Sample time of idle statuses after a run's engaged ones that ends a run whose closing status was lost.
IDLE_ENDS_RUN_S = 1.0


@dataclass
class Trace:
    """What ``eha up`` collects from the control status stream for its summary.

    Running aggregates only, so that ``eha up``'s memory stays flat however long
    it runs (a list per column grew by about 0.6 kB per sample: 38 MB a minute).
    """

    fault_at: float | None = None
    t0: float | None = None
    t_last: float = 0.0
    n: int = 0
    sq_err: float = 0.0
    n_before: int = 0
    sq_before: float = 0.0
    max_abs_u: float = 0.0
    p_a_range: tuple[float, float] = (math.inf, -math.inf)
    p_b_range: tuple[float, float] = (math.inf, -math.inf)
    latched_at: float = math.nan
    dof_set: float = 0.0
    note: str = ""
    #: The run ended without its closing (``done``) status: ``control/status`` is a DROP stream,
    #: and a loaded machine can lose that one sample. Idle statuses after the run's engaged ones
    #: end it then, once the run has reached its profile's ``duration_s``, or after
    #: ``IDLE_ENDS_RUN_S`` of sample time idle (a run ended early). A shorter idle stretch is not
    #: an end: a controller that engaged provisionally before the actuator's arm acknowledgement
    #: (a secure link) is idle for a few samples before the run proper.
    closing_lost: bool = False
    duration_s: float = math.inf
    idle_since: float | None = None
    last: ControlStatus | None = None
    done: threading.Event = field(default_factory=threading.Event)
    lock: threading.Lock = field(default_factory=threading.Lock)

    def add(self, st: ControlStatus) -> None:
        with self.lock:
            self.last = st
            if st.mode != "idle":
                self.idle_since = None
                if self.t0 is None:
                    self.t0 = st.t
                self.t_last = st.t
                e2 = (st.reference - st.velocity) ** 2
                self.n += 1
                self.sq_err += e2
                if self.fault_at is not None and st.t - self.t0 < self.fault_at:
                    self.n_before += 1
                    self.sq_before += e2
                self.max_abs_u = max(self.max_abs_u, abs(st.u))
                self.p_a_range = (min(self.p_a_range[0], st.p_a), max(self.p_a_range[1], st.p_a))
                self.p_b_range = (min(self.p_b_range[0], st.p_b), max(self.p_b_range[1], st.p_b))
                if st.latched and math.isnan(self.latched_at):
                    self.latched_at = st.t - self.t0
                self.dof_set = max(self.dof_set, st.dof_set)
            elif self.t0 is not None and not st.done and not self.done.is_set():
                if self.idle_since is None:
                    self.idle_since = st.t
                self.closing_lost = (self.t_last - self.t0 >= self.duration_s - 0.5
                                     or st.t - self.idle_since >= IDLE_ENDS_RUN_S)
        if st.done:
            self.note = st.note
            self.done.set()
        elif self.closing_lost:
            self.done.set()

    def run_time(self, st: ControlStatus | None) -> float | None:
        """Time into the run of ``st`` [s], or None before the run's first sample."""
        with self.lock:
            return None if st is None or self.t0 is None else st.t - self.t0

    def summary(self) -> dict[str, float]:
        with self.lock:
            if not self.n:
                return {}
            extra: dict[str, float] = {}
            if self.fault_at is not None:
                if self.n_before:
                    extra["rmse_before_fault"] = math.sqrt(self.sq_before / self.n_before)
                if self.n > self.n_before:
                    extra["rmse_after_fault"] = math.sqrt((self.sq_err - self.sq_before) / (self.n - self.n_before))
            extra["latched_at_s"] = self.latched_at
            extra["dof_set"] = self.dof_set
            return {
                "samples": float(self.n),
                "duration_s": self.t_last - self.t0,
                "rmse_m_s": math.sqrt(self.sq_err / self.n),
                "max_abs_u_V": self.max_abs_u,
                "p_a_MPa_min": self.p_a_range[0] / 1e6,
                "p_a_MPa_max": self.p_a_range[1] / 1e6,
                "p_b_MPa_min": self.p_b_range[0] / 1e6,
                "p_b_MPa_max": self.p_b_range[1] / 1e6,
                **extra,
            }


#: How `eha up` prints the summary entries it knows: label, format with unit.
_SUMMARY_FORMATS = {
    "samples": ("samples", "{:.0f}"),
    "duration_s": ("duration", "{:.2f} s"),
    "rmse_m_s": ("RMSE", "{:.4f} m/s"),
    "rmse_before_fault": ("RMSE before the fault", "{:.4f} m/s"),
    "rmse_after_fault": ("RMSE after the fault", "{:.4f} m/s"),
    "max_abs_u_V": ("max |u|", "{:.2f} V"),
    "latched_at_s": ("latched at", "{:.2f} s"),
    "dof_set": ("DoF_set", "{:.3f}"),
}


def format_summary(summary: dict[str, float]) -> list[str]:
    """The summary as a person reads it: labels, units, integers as integers, a range per pressure.

    >>> format_summary({"samples": 90000.0, "duration_s": 89.999, "p_a_MPa_min": 0.5, "p_a_MPa_max": 4.25,
    ...                 "latched_at_s": float("nan"), "extra_count": 3.0})
    ['samples                90000', 'duration               90.00 s', 'p_a                    0.50 .. 4.25 MPa', 'latched at             never', 'extra_count            3']
    """
    lines = []
    for key, value in summary.items():
        if key.endswith("_MPa_max"):
            continue
        if key.endswith("_MPa_min"):
            name = key[: -len("_MPa_min")]
            text = f"{value:.2f} .. {summary.get(name + '_MPa_max', math.nan):.2f} MPa"
        elif key in _SUMMARY_FORMATS:
            name, fmt = _SUMMARY_FORMATS[key]
            text = "never" if key == "latched_at_s" and not math.isfinite(value) else fmt.format(value)
        else:
            name = key
            text = f"{value:.0f}" if float(value).is_integer() else f"{value:.4g}"
        lines.append(f"{name:22s} {text}")
    return lines


def late_commands_line(counters: dict[str, int]) -> str | None:
    """``late commands L of N received (p %)``; None before any command.

    The simulator counts a command late when it arrives for a step already
    taken while the guard is armed, and also after a trip, when the guard
    refuses it; so both are counted over the commands it received (accepted
    or refused), never over the accepted ones alone (which gave 560 of 540).
    """
    received = counters.get("guard_accepted", 0) + counters.get("commands_rejected", 0)
    if not received:
        return None
    late = counters.get("late_commands", 0)
    return f"{'late commands':22s} {late} of {received} received ({100.0 * late / received:.2f} %)"


#: Controller counters of runs that did not end at their profile's end, and what they mean.
ABNORMAL_ENDS = {"runs_ended_by_guard_trip": "the actuator's guard tripped",
                 "runs_ended_by_outside_disarm": "the actuator was disarmed from outside",
                 "runs_ended_by_actuator_restart": "the actuator side restarted"}


def closing_lost_note(counters: dict[str, int]) -> str:
    """How the run ended, from the controller's counters, when its closing status was lost ("" if at the
    profile's end). ``eha up`` starts one run per controller, so any count is this run's."""
    ended = [what for name, what in ABNORMAL_ENDS.items() if counters.get(name, 0) > 0]
    return "; ".join(ended) + " (the controller's counters; its log has the reason)" if ended else ""


def missed_periods_line(counters: dict[str, int]) -> str | None:
    """``missed periods S of N (p %): ...``: periods stepped without their command, late or never answered.

    A sample the controller never answered (superseded by a newer one while it was
    busy) costs the plant its command just as a late answer does, but is no late
    command: this is the figure that counts both.
    """
    steps = counters.get("armed_steps", 0)
    if not steps:
        return None
    missed = counters.get("steps_without_command", 0)
    return (f"{'missed periods':22s} {missed} of {steps} ({100.0 * missed / steps:.2f} %): stepped without their "
            f"command (late, or the sample never answered)")


def latency_line(counters: dict[str, int]) -> str | None:
    """The actuator side's sample published -> command received percentiles; None without any."""
    if not counters.get("latency_n"):
        return None
    return (f"{'sample -> command':22s} p50 {counters['latency_p50_us']} us, p99 {counters['latency_p99_us']} us, "
            f"p99.9 {counters['latency_p999_us']} us (wall clock, {counters['latency_n']} commands)")


#: What ``eha up``'s own process runs besides its status loop (its CPU share's name in the summary).
OWN_PROCESS = "eha up + hub"


def cpu_snapshot(procs: dict[str, subprocess.Popen]) -> dict[str, float | None]:
    """CPU seconds so far of each service process and of this one (:data:`OWN_PROCESS`)."""
    shot = {name: cpu_seconds(p.pid) for name, p in procs.items()}
    shot[OWN_PROCESS] = cpu_seconds(os.getpid())
    return shot


def cpu_line(before: dict[str, float | None], after: dict[str, float | None], wall_s: float) -> str | None:
    """Each process's share of a core over the run, e.g. ``denoiser 10.1 %``; None without /proc."""
    if not wall_s > 0:
        return None
    shares = [f"{name} {100.0 * (after[name] - b) / wall_s:.1f} %" for name, b in before.items()
              if b is not None and after.get(name) is not None]
    if not shares:
        return None
    return f"{'cpu (of one core)':22s} " + ", ".join(shares)


def _run_clock(message: str, t0: float) -> tuple[float | None, str]:
    """Take the simulator's ``at t=X s`` out of an acknowledgement: (X on the run's clock, the rest)."""
    found = re.search(r" at t=([-+0-9.eE]+) s", message)
    if found is None:
        return None, message
    return float(found.group(1)) - t0, message[: found.start()] + message[found.end():]


def parse_fault(spec: str) -> tuple[float, str, dict]:
    """``T:leakage=LPM``, ``T:bulk-modulus=PA``, ``T:clear`` -> (time, verb, args)."""
    when, sep, what = spec.partition(":")
    try:
        t = float(when)
        kind, _, value = what.partition("=")
        if kind == "leakage":
            return t, "fault", {"kind": "leakage", "lpm": float(value), "dp_pa": 3.0e6}
        if kind == "bulk-modulus":
            return t, "fault", {"kind": "bulk_modulus", "value": float(value)}
        if kind == "clear" and not value:
            return t, "fault", {"kind": "clear"}
        if kind == "load":
            return t, "load", {"mass": float(value)}
    except ValueError:
        pass
    raise typer.BadParameter(f"{spec!r}: use T:leakage=LPM, T:bulk-modulus=PA, T:load=KG or T:clear")


def _spawn(names: list[str], args: list[str], log_dir: Path) -> subprocess.Popen:
    """One process running ``names`` (one service, or several composed on one Zenoh session)."""
    label = "+".join(names)
    with open(log_dir / f"{label}.log", "wb") as log:  # the child keeps its own descriptor
        return spawn([sys.executable, "-m", "eha.compose", label, *args], stdout=log)


def default_log_dir(rig: str, hub: str) -> Path:
    """Where `eha up` keeps service logs: one directory per rig and hub, reused by the next run.

    ``$XDG_STATE_HOME/eha/up/<rig>-<port>`` (default ``~/.local/state/...``):
    the logs of the last run stay where the user can find them, and runs do
    not pile up directories.
    """
    import os

    state = Path(os.environ.get("XDG_STATE_HOME") or Path.home() / ".local" / "state")
    port = hub.rsplit(":", 1)[-1]
    return state / "eha" / "up" / f"{rig}-{port}"


def _log_tail(path: Path, lines: int = 3) -> str:
    try:
        tail = path.read_text(errors="replace").strip().splitlines()[-lines:]
    except OSError:
        return ""
    return "".join(f"\n    {line}" for line in tail)


_STOP_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _stop_on_sigterm() -> dict:
    """SIGTERM and SIGHUP end `eha up` like Ctrl-C does: services stopped, summary printed.

    Returns the previous handlers, to be restored.
    """

    def interrupt(signum, _frame):
        raise KeyboardInterrupt

    return {sig: signal.signal(sig, interrupt) for sig in _STOP_SIGNALS}


def _finish_stopping() -> None:
    """A second Ctrl-C/SIGTERM while the services stop must not cut the (bounded) stop short."""

    def noted(signum, _frame):
        typer.echo(f"\n(signal {signum}: already stopping the services, at most a few seconds)", err=True)

    for sig in _STOP_SIGNALS:
        signal.signal(sig, noted)


def process_groups(names: list[str], compose: str) -> list[list[str]]:
    """Split ``names`` into processes: the ``compose`` layout's services share one, the rest run alone."""
    from eha.compose import LAYOUTS

    together = [n for n in names if n in LAYOUTS[compose]]
    groups = [together] if len(together) > 1 else []
    return groups + [[n] for n in names if len(together) <= 1 or n not in together]


def loop_core() -> int | None:
    """The core for the loop's two processes when they run apart: this process's last allowed CPU.

    None with a single CPU, and where a process cannot be pinned (not Linux: `cpu_affinity` would only
    log that it cannot be set, and the yield was measured only with pinning).
    """
    if not hasattr(os, "sched_getaffinity"):
        return None
    cpus = sorted(os.sched_getaffinity(0))
    return cpus[-1] if len(cpus) > 1 else None


def process_overrides(group: list[str], groups: list[list[str]], core: int | None = None) -> list[str]:
    """The ``--set`` arguments of one `eha up` process among ``groups``.

    An observer-only process runs at :data:`OBSERVER_NICE`. With ``core``, a simulator and a
    controller in processes of their own (``--compose none``) both run on that core and yield after
    each loop message: the sample and the command then pass by a context switch instead of waking the
    other core (docs/architecture.md, "Separate processes on one core").
    """
    if not any(n in LOOP_SERVICES for n in group):
        return ["--set", f"nice={OBSERVER_NICE}"]
    split = ["simulator"] in groups and ["controller"] in groups
    if core is not None and split and group in (["simulator"], ["controller"]):
        return ["--set", f"cpu_affinity=[{core}]", "--set", "yield_after_loop_message=true"]
    return []


def up(
    ctx: typer.Context,
    profile: str = typer.Option("dig-and-dump*5", help="reference profile (NAME or NAME*REPEATS) or a CSV path"),
    controller: str = typer.Option("ftc", help="pid | fopid | ftc (healthy/faulty FOPIDs blended by the DoF)"),
    timing: str = typer.Option("paced", help="simulator timing: paced (waits for each command, never ahead of the wall clock) | realtime (the wall clock rules; a late command is held) | lockstep | free"),
    rate: float = typer.Option(1000.0, min=10.0, max=5000.0, help="sample rate [Hz]"),
    pacing: str = typer.Option("sleep", help="how the simulator waits for each deadline: sleep | spin | timerfd "
                                             "(docs/architecture.md, 'Pacing of the actuator side')"),
    load: float = typer.Option(0.0, min=0.0, max=367.0, help="load mass [kg]"),
    seed: int = typer.Option(0, min=0, help="sensor noise seed"),
    plant: str = typer.Option("design", help="simulated plant: design (the identified model) | truth "
                                             "(a truth-model rig drawn from --plant-seed)"),
    plant_seed: int = typer.Option(0, min=0, help="seed of the truth-model rig's parameters (--plant truth)"),
    fault: list[str] = typer.Option(None, help="scheduled fault (default 30:leakage=7): T:leakage=LPM | "
                                               "T:bulk-modulus=PA | T:load=KG | T:clear"),
    healthy: bool = typer.Option(False, "--healthy", help="no default fault"),
    services: str = typer.Option("", help="comma-separated services to start (default: simulator, denoiser, fault-detector, controller, recorder)"),
    live: bool = typer.Option(True, help="show a live status line"),
    log_dir: Path = typer.Option(None, help="where service logs go (default: ~/.local/state/eha/up/RIG-PORT, reused)"),
    start_timeout: float = typer.Option(180.0, help="seconds to wait for services to come up"),
    rt: int = typer.Option(None, min=1, max=99, help="run the services with this SCHED_FIFO priority (root)"),
    secure: bool = typer.Option(False, "--secure", help="TLS, a password per role and access control, with "
                                                        "keys generated for this run (docs/security.md)"),
    dashboard: bool = typer.Option(False, "--dashboard", help="also start the read-only web dashboard"),
    dashboard_listen: str = typer.Option("127.0.0.1:8050", help="HOST:PORT of the dashboard page"),
    compose: str = typer.Option(DEFAULT_COMPOSE, help="fast-loop: simulator and controller in one process (one Zenoh "
                                "session), the rest alone | none: a process per service | all: one process"),
) -> None:
    """Start the services on this machine over Zenoh, run a profile on the simulated rig, summarise."""
    import zenoh

    from eha.client import alive_services, request, service_status
    from eha.codec import Decoder
    from eha.messages import ControlStatus
    from eha.pacing import METHODS as PACING_METHODS
    from eha.security import InsecureConfig, open_hub, require_secure_hub, service_overrides
    from eha.zenoh_config import hub_settings

    tgt = target(ctx)
    if timing not in ("realtime", "paced", "lockstep", "free"):
        raise typer.BadParameter("timing must be realtime, paced, lockstep or free")
    if controller not in ("pid", "fopid", "ftc"):
        raise typer.BadParameter("controller must be pid, fopid or ftc")
    if plant not in ("design", "truth"):
        raise typer.BadParameter("plant must be design or truth")
    if compose not in ("fast-loop", "none", "all"):
        raise typer.BadParameter("compose must be fast-loop, none or all")
    if pacing not in PACING_METHODS:
        raise typer.BadParameter(f"pacing must be {', '.join(PACING_METHODS[:-1])} or {PACING_METHODS[-1]}")
    if not fault and not healthy:
        fault = ["30:leakage=7"]
    schedule = sorted(parse_fault(f) for f in fault or [])
    fault_at = next((when for when, verb, _ in schedule if verb == "fault"), None)
    names = [s.strip() for s in services.split(",") if s.strip()] or [
        n for n in UP_SERVICES if n in available_services()]
    if dashboard and "dashboard" not in names:
        names.append("dashboard")
    unknown = [n for n in names if n not in available_services()]
    if unknown:
        fail(f"unknown services {unknown}; available: {available_services()}", code=2)
    for needed in ("simulator", "controller"):
        if needed not in names:
            fail(f"`eha up` needs the {needed} service", code=2)
    zs, hub_endpoint, secure_dir = tgt.zenoh(), tgt.hub, None
    if secure:
        from eha.security import init_directory, tls_endpoint
        from eha.zenoh_config import SecuritySettings, ZenohSettings

        secure_dir = Path(tempfile.mkdtemp(prefix="eha-secure-"))
        init_directory(secure_dir, {"local": []}, rig=tgt.rig)
        hub_endpoint = tls_endpoint(tgt.hub)
        zs = ZenohSettings(rig=tgt.rig, connect=[hub_endpoint], mode="client",
                           security=SecuritySettings(enabled=True, directory=secure_dir, host="local"))
    try:
        hub, _hub_entities = open_hub(hub_settings(zs, hub_endpoint))
    except InsecureConfig as exc:
        fail(f"refusing to start secure: {exc}", code=2)
    except zenoh.ZError as exc:
        if "in use" in str(exc):
            fail(f"{hub_endpoint} is in use (another `eha up` or `eha hub`?): stop it, or choose another "
                 f"port, e.g. eha --hub tcp/127.0.0.1:7448 up")
        fail(f"cannot listen on {hub_endpoint}: {exc}")
    log_dir = log_dir or default_log_dir(tgt.rig, tgt.hub)
    log_dir.mkdir(parents=True, exist_ok=True)
    common = ["--connect", hub_endpoint, "--rig", tgt.rig]
    if rt is not None:
        common += ["--set", f"realtime_priority={rt}"]
    # Scoped (simulator:...) so that a process composing several services applies them to the simulator only.
    common += ["--set", f"simulator:timing={timing}", "--set", f"simulator:rate_hz={rate}",
               "--set", f"simulator:seed={seed}", "--set", f"simulator:plant_model={plant}",
               "--set", f"simulator:truth_seed={plant_seed}", "--set", f"simulator:pacing={pacing}",
               "--set", f"dashboard:http={dashboard_listen}"]
    procs: dict[str, subprocess.Popen] = {}
    trace = Trace(fault_at=fault_at)
    decoder = Decoder()
    key = tgt.keys.control_status

    inbox = StatusInbox()

    def drain() -> None:
        for payload in inbox.take():
            msg = decoder.decode(key, ControlStatus, payload)
            if msg is not None:
                trace.add(msg)

    interrupted = False
    security_line = ""
    run_wall_s: float | None = None
    cpu_run: str | None = None
    recorder: RecorderWatch | None = None
    previous_handlers = _stop_on_sigterm()
    try:
        # A secure session authenticates as one role: under --secure every service has its own process.
        groups = process_groups(names, "none" if secure_dir else compose)
        # Secure, every service is a client of the hub, so the loop crosses it (and its core):
        # the one-core placement was measured only between peers.
        core = None if secure_dir else loop_core()
        for group in groups:
            own = ((service_overrides(secure_dir, "local", group[0]) if secure_dir else [])
                   + process_overrides(group, groups, core))
            procs["+".join(group)] = _spawn(group, common + own, log_dir)
        typer.echo(f"starting {', '.join('+'.join(g) for g in groups)} (logs in {log_dir}) ...")
        deadline = time.monotonic() + start_timeout
        while True:
            alive = alive_services(hub, tgt.keys, timeout=0.5)
            if all(n in alive for n in names):
                break
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead:
                fail("; ".join(f"{n} exited during start-up:{_log_tail(log_dir / f'{n}.log')}" for n in dead)
                     + f"\n(logs in {log_dir})")
            if time.monotonic() > deadline:
                fail(f"services not up after {start_timeout:g} s: missing {sorted(set(names) - set(alive))}")
            time.sleep(0.3)
        if secure_dir is not None:
            # Every service checked this digest before it went alive (else exit 3, see above).
            try:
                acl = require_secure_hub(hub, tgt.rig)
            except InsecureConfig as exc:
                fail(f"refusing to run: {exc}", code=3)
            security_line = (f"{'security':22s} TLS (mutual), a password per role, access control {acl} "
                             f"enforced by the hub and checked by each of the {len(names)} services")
        if "dashboard" in names:
            typer.echo(f"dashboard: http://{dashboard_listen}/")
        sub = inbox.subscribe(hub, key)
        if load:
            typer.echo(request(hub, tgt.keys.command("sim", "load"), {"mass": load}).message)
        ack = request(hub, tgt.keys.command("control", "gains"), {"set": "controller", "kind": controller})
        if not ack.ok:
            fail(f"controller refused {controller!r}: {ack.message}")
        ack = request(hub, tgt.keys.command("control", "run"), {"profile": profile}, timeout=10.0)
        if not ack.ok:
            fail(f"controller refused the run: {ack.message}")
        trace.duration_s = float(ack.state.get("duration_s", math.inf))
        typer.echo(f"running profile {profile!r} ({ack.state.get('duration_s', float('nan')):.1f} s), Ctrl-C to stop")
        pending = list(schedule)
        recorder = RecorderWatch(hub, tgt.keys) if "recorder" in names else None
        last_print = 0.0
        tty = sys.stdout.isatty()
        run_wall_start, cpu_start = time.monotonic(), cpu_snapshot(procs)
        while not trace.done.is_set():
            time.sleep(0.05)
            drain()
            st = trace.last
            started = trace.run_time(st)
            run_t = started if started is not None else 0.0
            while pending and started is not None and run_t >= pending[0][0]:
                when, verb, args = pending.pop(0)
                at, what = _run_clock(request(hub, tgt.keys.command("sim", verb), args).message, trace.t0)
                typer.echo(("\n" if tty else "") + f"[t={run_t if at is None else at:7.2f} s] {what}")
            if live and st is not None and time.monotonic() - last_print > (0.2 if tty else 5.0):
                last_print = time.monotonic()
                line = (f"t={run_t:7.2f} s  ref={st.reference:+.4f}  v={st.velocity:+.4f} m/s  "
                        f"pa={st.p_a / 1e6:5.2f}  pb={st.p_b / 1e6:5.2f} MPa  u={st.u:+5.2f} V  "
                        f"w_F={st.weights[1]:.2f}{' latched DoF_set=%.3f' % st.dof_set if st.latched else ''}")
                # On a terminal the line is redrawn in place (\x1b[K clears what a longer one left);
                # into a file or pipe it is a plain line every few seconds.
                typer.echo(f"\r{line}\x1b[K" if tty else line, nl=not tty)
            for kind in recorder.poll(time.monotonic()) if recorder is not None else ():
                typer.secho(("\n" if tty else "") + f"[t={run_t:7.2f} s] the recorder stopped its recording: {kind} "
                            f"(every complete row is kept; `eha record stop` gives the reason); the run goes on",
                            fg=typer.colors.RED)
            dead = [n for n, p in procs.items() if p.poll() is not None]
            if dead:
                fail(f"\n{', '.join(dead)} exited; see {log_dir}")
        run_wall_s = time.monotonic() - run_wall_start
        cpu_run = cpu_line(cpu_start, cpu_snapshot(procs), run_wall_s)
        sub.undeclare()
    except KeyboardInterrupt:
        interrupted = True
        typer.echo("\ninterrupted")
    finally:
        _finish_stopping()
        sim_counters: dict[str, int] = {}
        controller_counters: dict[str, int] = {}
        gaps: dict[str, int] = {}
        try:
            for st in service_status(hub, tgt.keys, timeout=0.5):
                if "sequence_gaps" in st.counters:
                    gaps[st.instance] = st.counters["sequence_gaps"]
                if st.service == "simulator":
                    sim_counters = st.counters
                elif st.service == "controller":
                    controller_counters = st.counters
                elif st.service == "recorder" and recorder is not None:
                    recorder.seen(st.counters)  # an abort since its last poll still makes the summary
        except Exception as exc:  # the summary is best effort once services are going down
            typer.echo(f"(no simulator counters: {exc})")
        stop_processes(procs.values(), timeout=5.0)
        hub.close()
        for sig, handler in previous_handlers.items():
            signal.signal(sig, handler)
        if secure_dir is not None:
            shutil.rmtree(secure_dir, ignore_errors=True)  # this run's keys: nobody needs them afterwards
    summary = trace.summary()
    typer.echo("")
    if not summary:
        fail("no control status received")
    typer.echo("summary" + (" (interrupted)" if interrupted else "") + ":")
    for line in format_summary(summary):
        typer.echo(f"  {line}")
    if security_line:
        typer.echo(f"  {security_line}")
    if recorder is not None and recorder.aborted:
        typer.secho(f"  {'recording stopped':22s} {', '.join(recorder.aborted)} (a write error; see the recorder's log)",
                    fg=typer.colors.RED)
    if trace.closing_lost:
        trace.note = closing_lost_note(controller_counters)
        typer.echo(f"  {'closing status':22s} not received (control/status drops samples under load); "
                   "the run's end was taken from the idle status after it")
    if trace.note:
        typer.secho(f"  run ended early: {trace.note}", fg=typer.colors.RED)
        advice = trip_advice(trace.note, timing)
        if advice:
            typer.echo(f"  ({advice})")
    if inbox.overflows:
        typer.secho(f"  {'statuses not summarised':22s} eha up's own loop fell {inbox.capacity} statuses "
                    f"behind {inbox.overflows} time(s); the oldest were lost", fg=typer.colors.YELLOW)
    late_line = late_commands_line(sim_counters)
    if late_line:
        typer.echo(f"  {late_line}")
    missed = missed_periods_line(sim_counters)
    if missed:
        typer.echo(f"  {missed}")
    behind = sim_counters.get("behind_real_time", 0)
    steps = sim_counters.get("armed_steps", 0)
    if behind and steps:
        # Said apart: in these periods the simulator itself, not the controller, missed the deadline.
        typer.echo(f"  {'simulator behind':22s} {behind} of {steps} periods ({100.0 * behind / steps:.2f} %): it "
                   f"fell behind real time itself; "
                   f"{sim_counters.get('late_commands_simulator_behind', 0)} commands missed those deadlines")
    latency = latency_line(sim_counters)
    if latency:
        typer.echo(f"  {latency}")
    if gaps:
        # The controller acts on the newest sample: its gaps are samples a newer one superseded.
        typer.echo(f"  {'sequence gaps':22s} " + ", ".join(
            f"{name} {n}" + (" (superseded samples)" if name == "controller" else "")
            for name, n in sorted(gaps.items())))
    if run_wall_s is not None and math.isfinite(summary.get("duration_s", math.nan)):
        # Paced timing stretches simulated time on a busy machine instead of stepping without a command.
        typer.echo(f"  wall time              {run_wall_s:.2f} s for {summary['duration_s']:.2f} s simulated "
                   f"(real-time factor {summary['duration_s'] / run_wall_s:.2f})")
    if cpu_run:
        typer.echo(f"  {cpu_run}")
    typer.echo(f"  logs in {log_dir}")
    if trace.note or not math.isfinite(summary.get("rmse_m_s", math.nan)):
        raise typer.Exit(1)
