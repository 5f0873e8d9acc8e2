"""Chaos soak: a running rig under random faults, checked for safety, liveness and bounded resources.

Starts a hub and the services (simulator in real time, controller, fault
detector, recorder) on loopback, keeps a profile running, and every
``--interval`` seconds injects a random fault from

    sigkill | sigstop | restart (of a random service) | hub-restart |
    malformed (a burst of bad payloads on every key) | seq-jump |
    big-payload (10 MB) | disk-full (a recording on a 256 KiB tmpfs; root only)

After each fault it checks that the actuator is tracking or in its safe state
within the guard's budget, that every service answers its status within 1 s,
and samples threads and RSS of every service. At the end it verifies every
recording made (manifest counts == rows on disk) and prints the figures
("unsafe": samples whose own ``applied_*`` record shows the guard applying one
non-zero command, not renewed, for longer than its budget; commands computed
from a sample older than the budget are counted apart as late):
faults injected, unsafe intervals, longest time to the safe state, wedged
services, and per-service thread and RSS curves.

    nice -n 5 python tools/chaos_soak.py --duration 1800 --interval 30 --seed 1

``--duration 40 --interval 4`` is the short form the test suite runs
(tests/chaos). Figures depend on the machine's load: run it on an idle
machine for numbers to quote.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from dataclasses import dataclass, field
from pathlib import Path

from eha.blocks import BlockBuilder
from eha.client import request
from eha.codec import decode_strict, encode
from eha.keys import Keys
from eha.messages import ActuatorCommand, ActuatorState, SensorSample, ServiceStatus
from eha.processes import stop_processes
from eha.recording import load_recording, read_manifest
from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config

FAULTS = ("sigkill", "sigstop", "restart", "hub-restart", "malformed", "seq-jump", "big-payload", "disk-full")
SERVICES = ("simulator", "controller", "fault-detector", "recorder")
GUARD_TIMEOUT_S = 0.05  # the simulator's default guard budget
MALFORMED = (b"", b"\xc1", b"\x93\x01\x02\x03", b"\xde\xad\xbe\xef" * 16, encode(ActuatorState(
    source="chaos", seq=0, t=0.0, u=0.0, sol_y=False, sol_z=False, armed=True, tripped=False))[:-3])


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def proc_figures(pid: int) -> tuple[int, float, dict[str, int]] | None:
    """(threads, RSS in MB, threads by name without their number) of a live process, None if it is gone.

    The names tell Zenoh's runtime (``rx-``, ``tx-``, ``net-``...) from Python's own threads
    (``python``), so a grown count says whose it is.
    """
    try:
        with open(f"/proc/{pid}/status") as fh:
            fields = dict(line.split(":", 1) for line in fh if ":" in line)
        names: dict[str, int] = {}
        for task in os.listdir(f"/proc/{pid}/task"):
            with open(f"/proc/{pid}/task/{task}/comm") as fh:
                name = fh.read().strip().rstrip("0123456789")
            names[name] = names.get(name, 0) + 1
    except OSError:
        return None
    return int(fields["Threads"]), int(fields["VmRSS"].split()[0]) / 1024.0, names


@dataclass
class Watch:
    """What the hub sees of the actuator: states and commands in the sample clock, states in wall time."""

    lock: threading.Lock = field(default_factory=threading.Lock)
    states: list[tuple[float, str, float, bool, bool, float]] = field(default_factory=list)  # wall, src, t, armed, tripped, u
    last_command_t: float = -1e9
    last_command_wall: float = -1e9
    stale_commands: int = 0
    max_command_age_s: float = 0.0
    _held: tuple[int, float] | None = None  # (reply_to, first sample t) of the command being applied
    unsafe: list[tuple[float, float]] = field(default_factory=list)  # (sample t, command age) of unsafe samples

    def on_state(self, sample) -> None:
        try:
            st = decode_strict(ActuatorState, sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.states.append((time.monotonic(), st.source, st.t, st.armed, st.tripped, st.u))
            del self.states[:-20000]

    def on_sample(self, sample) -> None:
        """The actuator's own record (SensorSample.applied_*): which command it applied, how old it was."""
        try:
            s = decode_strict(SensorSample, sample.payload.to_bytes())
        except ValueError:
            return
        if s.source != "simulator":
            return
        with self.lock:
            if s.applied_reply_to is None or not s.armed or s.tripped or s.applied_u == 0.0:
                self._held = None
                return
            age = (s.seq - 1 - s.applied_reply_to) * s.dt  # the step before sample seq applied that command
            if age > GUARD_TIMEOUT_S + s.dt + 1e-9:  # late: computed from a sample older than the budget
                self.stale_commands += 1
                self.max_command_age_s = max(self.max_command_age_s, age)
            if self._held is None or self._held[0] != s.applied_reply_to or s.t < self._held[1]:
                self._held = (s.applied_reply_to, s.t)
            # Unsafe: the guard keeps applying one command, not renewed, for longer than its budget.
            elif s.t - self._held[1] > GUARD_TIMEOUT_S + s.dt + 1e-9:
                self.unsafe.append((s.t, s.t - self._held[1]))
                del self.unsafe[1000:]

    def on_command(self, sample) -> None:
        try:
            cmd = decode_strict(ActuatorCommand, sample.payload.to_bytes())
        except ValueError:
            return
        with self.lock:
            self.last_command_wall = time.monotonic()
            if cmd.t > self.last_command_t or cmd.t < self.last_command_t - 1.0:
                self.last_command_t = cmd.t

    def safe_or_tracking_after(self, wall: float) -> float | None:
        """Wall time from ``wall`` to the first state that is safe (tripped, disarmed, 0 V), or None."""
        with self.lock:
            for w, _, _, armed, tripped, u in self.states:
                if w >= wall and (tripped or not armed or u == 0.0):
                    return w - wall
        return None


class Soak:
    def __init__(self, args) -> None:
        self.args = args
        self.rng = random.Random(args.seed)
        self.rig = Keys(f"chaos{uuid.uuid4().hex[:6]}")
        self.endpoint = f"tcp/127.0.0.1:{args.port or free_port()}"
        self.dir = Path(tempfile.mkdtemp(prefix="eha-chaos-"))
        self.procs: dict[str, subprocess.Popen] = {}
        self.watch = Watch()
        self.session = None
        self.entities: list = []
        self.faults: list[dict] = []
        self.curves: dict[str, list[tuple[float, int, float, dict[str, int]]]] = {s: [] for s in args.services}
        self.recordings: list[Path] = []
        self.wedged = 0
        self.t0 = time.monotonic()

    # -- plumbing ------------------------------------------------------------------------
    def open_hub(self) -> None:
        import zenoh

        self.session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=self.rig.rig), self.endpoint)))
        self.entities = [self.session.declare_subscriber(self.rig.actuator_state, self.watch.on_state),
                         self.session.declare_subscriber(self.rig.actuator_command, self.watch.on_command),
                         self.session.declare_subscriber(self.rig.sensor_raw, self.watch.on_sample)]

    def close_hub(self) -> None:
        for e in self.entities:
            try:
                e.undeclare()
            except Exception:
                pass
        self.session.close()

    def start(self, name: str) -> None:
        module = name.replace("-", "_")
        sets = {"simulator": ["timing=realtime", f"rate_hz={self.args.rate}"], "recorder": ["flush_interval_s=0.5"]}
        args = [sys.executable, "-m", f"eha.services.{module}", "--connect", self.endpoint, "--rig", self.rig.rig]
        for item in sets.get(name, []):
            args += ["--set", item]
        with open(self.dir / f"{name}.log", "ab") as log:
            self.procs[name] = subprocess.Popen(args, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

    def status(self, name: str, timeout: float = 1.0) -> ServiceStatus | None:
        try:
            for reply in self.session.get(self.rig.status(name), timeout=timeout):
                if reply.ok is not None:
                    return decode_strict(ServiceStatus, reply.ok.payload.to_bytes())
        except Exception:
            return None
        return None

    def guard_trips(self) -> int | None:
        st = self.status("simulator", timeout=1.0)
        return None if st is None else st.counters.get("guard_trips", 0)

    def through_hub_restart(self, trips_before: int | None, reopened: float, timeout: float = 10.0) -> dict:
        """What a hub restart did to the loop, judged once the hub hears the services again.

        The hub is this tool's only view, so what happened while it was down is read from the
        simulator's own guard counter: no new trip and commands flowing again means the
        services' direct links carried the loop through; a new trip is the guard's safe state
        (taken within its budget by construction, not observable from here).
        """
        deadline = reopened + timeout
        while time.monotonic() < deadline and self.watch.last_command_wall < reopened:
            time.sleep(0.05)
        heard = self.watch.last_command_wall >= reopened
        trips_after = self.guard_trips()
        if trips_before is None or trips_after is None:
            return {"to_safe_s": None, "why": "the simulator's guard counter was not readable"}
        if trips_after > trips_before:
            return {"tripped_during_outage": True}
        if heard:
            return {"tracking": True, "commands_seen_again_s": round(self.watch.last_command_wall - reopened, 3)}
        return {"to_safe_s": None, "why": f"no command seen {timeout:g} s after the restart and no trip"}

    def wait_up(self, names, timeout: float = 180.0) -> None:
        deadline = time.monotonic() + timeout
        for name in names:
            while self.status(name, timeout=1.0) is None:
                if self.procs[name].poll() is not None:
                    raise RuntimeError(f"{name} exited: see {self.dir / (name + '.log')}")
                if time.monotonic() > deadline:
                    raise TimeoutError(f"{name} not up after {timeout} s")
                time.sleep(0.2)

    def cmd(self, domain: str, verb: str, args: dict | None = None, timeout: float = 10.0):
        try:
            return request(self.session, self.rig.command(domain, verb), args or {}, timeout=timeout)
        except (TimeoutError, RuntimeError) as exc:
            return exc

    def ensure_running(self) -> None:
        """Keep a profile running: a run ended by a fault is started again (re-armed)."""
        st = self.watch.states[-1] if self.watch.states else None
        if st is None or not st[3] or st[4]:
            self.cmd("control", "run", {"profile": "dig-and-dump*100", "mode": "reference"})

    def record(self) -> None:
        if "recorder" in self.procs:
            path = self.dir / f"rec{len(self.recordings)}"
            ack = self.cmd("recorder", "start", {"path": str(path), "streams": ["sensor_raw", "actuator_state",
                                                                                "control_status"]})
            if getattr(ack, "ok", False):
                self.recordings.append(path)

    def sample_resources(self) -> None:
        now = time.monotonic() - self.t0
        for name in self.args.services:
            proc = self.procs.get(name)
            fig = proc_figures(proc.pid) if proc is not None and proc.poll() is None else None
            if fig is not None:
                self.curves[name].append((now, *fig))

    # -- faults --------------------------------------------------------------------------
    def inject(self, kind: str) -> dict:
        name = self.rng.choice(self.args.services)
        wall = time.monotonic()
        note: dict = {"fault": kind, "at_s": round(wall - self.t0, 1)}
        if kind in ("sigkill", "restart"):
            proc = self.procs.pop(name)
            if kind == "sigkill":
                proc.kill()
            else:
                proc.terminate()
            try:
                proc.wait(20)
            except subprocess.TimeoutExpired:
                note["ignored_sigterm"] = True
                proc.kill()
                proc.wait(5)
            self.start(name)
            self.wait_up([name])
            note["service"] = name
        elif kind == "sigstop":
            proc = self.procs[name]
            proc.send_signal(signal.SIGSTOP)
            time.sleep(2.0)
            proc.send_signal(signal.SIGCONT)
            note["service"] = name
        elif kind == "hub-restart":
            before = self.guard_trips()
            self.close_hub()
            time.sleep(1.0)
            self.open_hub()
            note.update(self.through_hub_restart(before, time.monotonic()))
        elif kind == "malformed":
            keys = [self.rig.sensor_raw, self.rig.sensor_block, self.rig.actuator_command, self.rig.actuator_state,
                    self.rig.fault_dof,
                    self.rig.control_status, self.rig.joystick]
            for _ in range(20):
                for key in keys:
                    for payload in MALFORMED:
                        self.session.put(key, payload)
            for verb in ("run", "stop", "arm"):
                try:
                    for _ in self.session.get(self.rig.command("control", verb), payload=b"\xc1", timeout=1.0):
                        pass
                except Exception:
                    pass
        elif kind == "seq-jump":
            wild = SensorSample(source="simulator", seq=2**62, t=1e9, p_a=1e6, p_b=1e6, x=0.0, dt=1e-3)
            self.session.put(self.rig.sensor_raw, encode(wild))
            (block,) = BlockBuilder(1).add(wild)  # and as the observers get it
            self.session.put(self.rig.sensor_block, encode(block))
        elif kind == "big-payload":
            import zenoh

            for key in (self.rig.sensor_raw, self.rig.sensor_block, self.rig.actuator_command):
                self.session.put(key, bytes(10 * 1024 * 1024), congestion_control=zenoh.CongestionControl.BLOCK)
        elif kind == "disk-full":
            note.update(self.disk_full())
        if kind in ("sigkill", "sigstop", "restart") and name == "controller":
            # The command path was cut: the actuator must be safe within the guard's budget. (A killed
            # simulator is the actuator side itself: its outputs end with it.)
            time.sleep(0.5)
            to_safe = self.watch.safe_or_tracking_after(wall)
            note["to_safe_s"] = None if to_safe is None else round(to_safe, 3)
        return note

    def disk_full(self) -> dict:
        if os.geteuid() != 0 or "recorder" not in self.procs:
            return {"skipped": "needs root and the recorder"}
        mnt = self.dir / "tiny"
        mnt.mkdir(exist_ok=True)
        if subprocess.run(["mount", "-t", "tmpfs", "-o", "size=256k", "tmpfs", str(mnt)],
                          capture_output=True).returncode != 0:
            return {"skipped": "mount failed"}
        try:
            self.cmd("recorder", "stop")

            def aborts() -> int:
                st = self.status("recorder")
                return sum(v for k, v in st.counters.items() if k.startswith("recording_aborted")) if st else -1

            before = aborts()
            path = mnt / f"rec{len(self.faults)}"
            self.cmd("recorder", "start", {"path": str(path), "streams": ["sensor_raw", "actuator_state"]})
            deadline = time.monotonic() + 30.0
            aborted = False
            while time.monotonic() < deadline and not aborted:
                aborted = aborts() > before
                time.sleep(0.3)
            stop = self.cmd("recorder", "stop")
            consistent = self.consistent(path)
            return {"aborted": aborted, "stop_reason": getattr(stop, "message", str(stop))[:80],
                    "consistent": consistent}
        finally:
            if subprocess.run(["umount", str(mnt)], capture_output=True).returncode != 0:
                subprocess.run(["umount", "-l", str(mnt)], capture_output=True)  # still busy: detach it
            self.record()

    @staticmethod
    def consistent(path: Path) -> bool:
        try:
            manifest = read_manifest(path)
            data = load_recording(path)
        except (OSError, ValueError) as exc:
            print(f"  recording {path}: unreadable: {exc}")
            return False
        return all(info.count == data[name].size for name, info in manifest.streams.items())

    # -- the soak ------------------------------------------------------------------------
    def run(self) -> dict:
        self.open_hub()
        try:
            for name in self.args.services:
                self.start(name)
            self.wait_up(self.args.services)
            self.record()
            self.ensure_running()
            self.t0 = time.monotonic()  # the soak starts once the rig is up
            end = self.t0 + self.args.duration
            plan = list(self.args.faults)
            try:
                self._loop(end, plan)
            except KeyboardInterrupt:  # Ctrl-C ends the soak early: the figures so far are still printed
                print("interrupted", flush=True)
            self.cmd("control", "stop")
            self.cmd("recorder", "stop")
        finally:
            stop_processes(self.procs.values(), timeout=10.0)
            self.close_hub()
        return self.figures()

    def _loop(self, end: float, plan: list[str]) -> None:
        while time.monotonic() < end:
            next_fault = time.monotonic() + self.args.interval
            while time.monotonic() < min(next_fault, end):
                self.sample_resources()
                time.sleep(min(2.0, max(0.0, min(next_fault, end) - time.monotonic())))
            if time.monotonic() >= end:
                break
            kind = plan.pop(0) if self.args.sequence else self.rng.choice(self.args.faults)
            if self.args.sequence and not plan:
                plan = list(self.args.faults)
            note = self.inject(kind)
            for name in self.args.services:
                proc = self.procs.get(name)
                if proc is not None and proc.poll() is not None:
                    note.setdefault("died", []).append(name)
                    self.start(name)
                    self.wait_up([name])
                if self.status(name, timeout=1.0) is None:
                    # Status within 1 s, after a moment to reconnect (a hub restart, a resumed process).
                    time.sleep(2.0)
                    if self.status(name, timeout=1.0) is None:
                        self.wedged += 1
                        note.setdefault("wedged", []).append(name)
            self.ensure_running()
            self.faults.append(note)
            print(json.dumps(note), flush=True)

    def figures(self) -> dict:
        safe = [f["to_safe_s"] for f in self.faults if f.get("to_safe_s") is not None]
        never_safe = [f for f in self.faults if "to_safe_s" in f and f["to_safe_s"] is None]
        curves = {}
        for name, pts in self.curves.items():
            if pts:
                names = {n for p in pts for n in p[3]}
                curves[name] = {"threads_first": pts[0][1], "threads_max": max(p[1] for p in pts),
                                "threads_last": pts[-1][1], "rss_mb_first": round(pts[0][2], 1),
                                "rss_mb_max": round(max(p[2] for p in pts), 1), "rss_mb_last": round(pts[-1][2], 1),
                                "threads_by_name_first": pts[0][3],
                                "threads_by_name_max": {n: max(p[3].get(n, 0) for p in pts) for n in sorted(names)},
                                "curve": " ".join(f"{t:.0f}s:{th}/{r:.0f}MB" for t, th, r, _ in pts[:: max(1, len(pts) // 12)])}
        return {
            "duration_s": round(time.monotonic() - self.t0, 1),
            "faults_injected": len(self.faults),
            "faults_by_kind": {k: sum(f["fault"] == k for f in self.faults) for k in FAULTS},
            "unsafe_intervals": len(self.watch.unsafe),
            "unsafe_examples": self.watch.unsafe[:5],
            "late_commands_applied": self.watch.stale_commands,
            "max_applied_command_age_s": round(self.watch.max_command_age_s, 3),
            "max_time_to_safe_s": max(safe) if safe else None,
            "never_safe_after_fault": len(never_safe),
            "hub_restarts_tracked_through": sum(bool(f.get("tracking")) for f in self.faults),
            "hub_restarts_tripped": sum(bool(f.get("tripped_during_outage")) for f in self.faults),
            "wedged_services": self.wedged,
            "recordings": len(self.recordings),
            "recordings_consistent": sum(self.consistent(p) for p in self.recordings if p.exists()),
            "resources": curves,
            "logs": str(self.dir),
        }


def main(argv: list[str] | None = None) -> dict:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--duration", type=float, default=1800.0, help="soak length [s]")
    parser.add_argument("--interval", type=float, default=30.0, help="seconds between faults")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--rate", type=float, default=1000.0, help="simulator rate [Hz]")
    parser.add_argument("--port", type=int, default=0, help="hub port (default: a free one)")
    parser.add_argument("--services", default=",".join(SERVICES), help="services to run, comma-separated")
    parser.add_argument("--faults", default=",".join(FAULTS), help="fault kinds to draw from, comma-separated")
    parser.add_argument("--sequence", action="store_true", help="inject the kinds in the order given, cyclically")
    parser.add_argument("--json", type=Path, help="also write the figures here")
    args = parser.parse_args(argv)
    args.services = [s for s in args.services.split(",") if s]
    args.faults = [f for f in args.faults.split(",") if f]
    unknown = set(args.faults) - set(FAULTS)
    if unknown:
        parser.error(f"unknown faults {sorted(unknown)}; known: {', '.join(FAULTS)}")
    figures = Soak(args).run()
    text = json.dumps(figures, indent=2)
    print(text)
    if args.json:
        args.json.write_text(text + "\n")
    return figures


if __name__ == "__main__":
    figs = main()
    sys.exit(0 if figs["unsafe_intervals"] == 0 and figs["wedged_services"] == 0 else 1)
