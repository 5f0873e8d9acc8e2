"""Closed loop over Zenoh on loopback: per-hop latency breakdown, late commands, tracking vs in-process.

    python tools/bench/bench_zenoh_loop.py [--rates 1000] [--profile dig-and-dump]
                                           [--compose none fast-loop] [--pin 0] [--rt PRIO]
                                           [--yield-after-loop-message]

In one run, on the same machine load:

1. **the yardstick**: a bare zenoh-python ping-pong between two processes that
   join a hub here exactly as the services do (peer mode, loopback), one ping per
   period at the loop rate — the round trip no loop over this transport can beat —
   and the same ping-pong within one session (what a composed process gets);
2. **the loop**, for each ``--compose`` layout: ``none`` runs the simulator
   (paced real time) and the controller as two processes; ``fast-loop`` runs
   both in one process (``eha run simulator+controller``, one Zenoh session).
   The profile runs once with ``hop_trace_dir`` set, so both services stamp every
   hop of every period (:mod:`eha.hops`); the stamps are joined on ``seq``.

Printed per layout: percentiles of every hop (sample built -> handed to
publish -> received by the controller -> decoded -> computed -> command handed
to publish -> received by the actuator side -> decoded -> applied at the next
deadline; composed, "received" is the intra-process hand-off), the
sensor->command total and its ratio to the ping-pong round trip of the same run;
the late-command fraction (commands that arrived after their sample's step) and
the periods stepped without their own command (late, or the sample never
answered because a newer one superseded it);
the tracking RMSE against the same loop in-process (:func:`eha.sim.run_closed_loop`,
same kernels, rate, seed and estimator window).

``--yield-after-loop-message`` turns that service setting on (a peer on the same
core takes the loop's message before the sender's next work).
``--pin CPU`` pins the service processes to one core, and the yardstick is then
measured twice: as above, and with both ping-pong processes pinned to that core
too (the placement the loop has); ``--rt PRIO`` runs them with that SCHED_FIFO
priority (root), as a rig would run its loop processes.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

QUANTILES = (0.5, 0.99, 0.999)


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _peer_session(endpoint: str):
    import zenoh

    from eha.zenoh_config import ZenohSettings, to_zenoh_config

    return zenoh.open(to_zenoh_config(ZenohSettings(connect=[endpoint])))


def pong(endpoint: str, prefix: str) -> None:
    """Echo every ping until stdin closes (a separate process, like a controller)."""
    session = _peer_session(endpoint)
    pub = session.declare_publisher(f"{prefix}/pong", express=True)
    sub = session.declare_subscriber(f"{prefix}/ping", lambda s: pub.put(s.payload.to_bytes()))
    token = session.liveliness().declare_token(f"{prefix}/alive/pong")  # dropped = undeclared
    sys.stdin.read()
    token.undeclare()
    sub.undeclare()
    session.close()


def ping(endpoint: str, prefix: str, rate: float, count: int, in_session: bool = False) -> None:
    """One ping per period (absolute deadlines), print the round-trip times [µs] as JSON.

    ``in_session``: the pong runs in this process on the same session (what a composed
    process gets: Zenoh's local delivery, no socket).
    """
    import threading

    session = _peer_session(endpoint)
    if in_session:
        echo = session.declare_publisher(f"{prefix}/pong", express=True)
        echo_sub = session.declare_subscriber(f"{prefix}/ping", lambda s: echo.put(s.payload.to_bytes()))
        token = session.liveliness().declare_token(f"{prefix}/alive/pong")
    answered = threading.Event()
    sub = session.declare_subscriber(f"{prefix}/pong", lambda s: answered.set())
    pub = session.declare_publisher(f"{prefix}/ping", express=True)
    while not list(session.liveliness().get(f"{prefix}/alive/pong", timeout=0.5)):
        time.sleep(0.1)
    payload = bytes(90)  # about the size of an encoded SensorSample
    rtt = []
    for _ in range(200):  # routes and connections settle before measuring
        answered.clear()
        pub.put(payload)
        answered.wait(1.0)
    next_deadline = time.perf_counter()
    for _ in range(count):
        answered.clear()
        t0 = time.perf_counter_ns()
        pub.put(payload)
        if answered.wait(1.0):
            rtt.append((time.perf_counter_ns() - t0) / 1e3)
        next_deadline += 1.0 / rate
        delay = next_deadline - time.perf_counter()
        if delay > 0:
            time.sleep(delay)
    sub.undeclare()
    if in_session:
        token.undeclare()
        echo_sub.undeclare()
    session.close()
    print(json.dumps(rtt))


def ping_pong(endpoint: str, rate: float, count: int, in_session: bool = False,
              cpu: int | None = None) -> np.ndarray:
    """Round trips [µs] of :func:`ping` against :func:`pong` (``cpu``: both processes pinned to that core)."""
    prefix = f"pingpong{os.getpid()}{'s' if in_session else ''}{'' if cpu is None else f'c{cpu}'}"
    me = [sys.executable, __file__] if cpu is None else [sys.executable, __file__, "--cpu", str(cpu)]
    ping_args = [*me, "--role", "ping", "--endpoint", endpoint, "--prefix", prefix, "--rate", str(rate),
                 "--count", str(count)]
    if in_session:
        return np.array(json.loads(subprocess.run([*ping_args, "--in-session"], capture_output=True, text=True,
                                                  timeout=120 + 3 * count / rate, check=True).stdout))
    ponger = subprocess.Popen([*me, "--role", "pong", "--endpoint", endpoint, "--prefix", prefix],
                              stdin=subprocess.PIPE)
    try:
        out = subprocess.run(ping_args, capture_output=True, text=True, timeout=120 + 3 * count / rate,
                             check=True).stdout
    finally:
        ponger.stdin.close()
        ponger.wait(10)
    return np.array(json.loads(out))


def run_loop(hub, endpoint: str, rig: str, compose: str, rate: float, profile: str, window: int, seed: int,
             pin: int | None, rt: int | None, trace_dir: Path, yield_after: bool = False) -> dict:
    from eha.client import alive_services, request, service_status
    from eha.codec import decode_strict
    from eha.hops import hop_breakdown, load_tables
    from eha.keys import Keys
    from eha.messages import ControlStatus
    from eha.processes import stop_processes

    keys = Keys(rig)
    common = ["--connect", endpoint, "--rig", rig, "--set", "log_level=WARNING", "--set", f"hop_trace_dir={trace_dir}"]
    if pin is not None:
        common += ["--set", f"cpu_affinity=[{pin}]"]
    if rt is not None:
        common += ["--set", f"realtime_priority={rt}"]
    if yield_after:
        common += ["--set", "yield_after_loop_message=true"]
    sim = ["--set", "simulator:timing=realtime", "--set", f"simulator:rate_hz={rate}",
           "--set", f"simulator:seed={seed}"]
    ctrl = ["--set", f"controller:loop.velocity_window={window}"]
    run = [sys.executable, "-m", "eha.compose"]
    if compose == "none":
        procs = [subprocess.Popen([*run, "simulator", *common, *sim]),
                 subprocess.Popen([*run, "controller", *common, *ctrl])]
    else:
        procs = [subprocess.Popen([*run, "simulator+controller", *common, *sim, *ctrl])]
    payloads: list[bytes] = []
    try:
        while not {"simulator", "controller"} <= set(alive_services(hub, keys, 0.3)):
            if any(p.poll() is not None for p in procs):
                raise RuntimeError("a service exited during start-up")
            time.sleep(0.2)
        sub = hub.declare_subscriber(keys.control_status, lambda s: payloads.append(s.payload.to_bytes()))
        ack = request(hub, keys.command("control", "run"), {"profile": profile}, timeout=10.0)
        assert ack.ok, ack.message
        deadline = time.monotonic() + ack.state["duration_s"] * 3 + 30
        done = False
        while not done and time.monotonic() < deadline:
            time.sleep(0.2)
            done = any(decode_strict(ControlStatus, b).done for b in payloads[-50:])
        sub.undeclare()
        counters = {s.service: s.counters for s in service_status(hub, keys, 1.0)}["simulator"]
    finally:
        stop_processes(procs)
    status = [decode_strict(ControlStatus, b) for b in payloads]
    engaged = [s for s in status if s.mode != "idle"]
    note = next((s.note for s in status if s.done), "no end of run seen")
    err = np.array([s.reference - s.velocity for s in engaged])
    table = load_tables([trace_dir / "simulator.npz", trace_dir / "controller.npz"])
    # Only the periods of the run: the controller commands only while engaged.
    run_rows = table["commanded"] > 0
    table = {k: v[run_rows] for k, v in table.items()}
    commands = counters.get("guard_accepted", 0)
    late = table["answered"] > table["applied"]
    return {
        "samples": len(engaged),
        "rmse": float(np.sqrt(np.mean(err**2))),
        "late_fraction": counters.get("late_commands", 0) / max(commands, 1),
        "late_by_stamps": float(np.mean(late)) if late.size else float("nan"),
        "commands": commands,
        "breakdown": hop_breakdown(table, QUANTILES),
        "overruns": counters.get("overruns", 0),
        "behind": counters.get("behind_real_time", 0),
        # Late commands plus samples never answered (a newer one superseded them): periods the
        # plant was stepped without its own command.
        "missed_fraction": counters.get("steps_without_command", 0) / max(counters.get("armed_steps", 0), 1),
        "note": note,
    }


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rates", type=float, nargs="+", default=[1000.0])
    parser.add_argument("--profile", default="dig-and-dump")
    parser.add_argument("--compose", nargs="+", choices=("none", "fast-loop"), default=["none", "fast-loop"])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--pings", type=int, default=5000, help="ping-pong round trips per rate")
    parser.add_argument("--pin", type=int, default=None, help="pin the service processes to this CPU")
    parser.add_argument("--rt", type=int, default=None, help="run the services with this SCHED_FIFO priority")
    parser.add_argument("--yield-after-loop-message", action="store_true",
                        help="the services' setting yield_after_loop_message (for --pin)")
    parser.add_argument("--role", choices=("pong", "ping"), help=argparse.SUPPRESS)
    parser.add_argument("--endpoint", help=argparse.SUPPRESS)
    parser.add_argument("--prefix", help=argparse.SUPPRESS)
    parser.add_argument("--rate", type=float, help=argparse.SUPPRESS)
    parser.add_argument("--count", type=int, help=argparse.SUPPRESS)
    parser.add_argument("--in-session", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--cpu", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.cpu is not None:  # before the Zenoh session starts its threads, which inherit it
        os.sched_setaffinity(0, {args.cpu})
    if args.role == "pong":
        pong(args.endpoint, args.prefix)
        return 0
    if args.role == "ping":
        ping(args.endpoint, args.prefix, args.rate, args.count, args.in_session)
        return 0

    import zenoh

    from eha.control.catalog import resolve_profile
    from eha.plant import PlantParams
    from eha.sim import run_closed_loop
    from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config

    endpoint = f"tcp/127.0.0.1:{_free_port()}"
    rig = f"bench{os.getpid()}"
    hub = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=rig), endpoint)))
    try:
        for rate in args.rates:
            # The eq-32 window is a time window: 100 samples at 1 kHz = 0.1 s; keep 0.1 s at other rates.
            window = max(2, int(round(0.1 * rate)))
            rtt = ping_pong(endpoint, rate, args.pings)
            rtt_q = [float(np.quantile(rtt, q)) for q in QUANTILES]
            local = ping_pong(endpoint, rate, args.pings, in_session=True)
            local_q = [float(np.quantile(local, q)) for q in QUANTILES]
            ref = run_closed_loop(resolve_profile(args.profile), PlantParams(), rate_hz=rate, seed=args.seed,
                                  window=window)
            rmse_in = float(np.sqrt(np.mean((ref.reference - ref.v_est) ** 2)))
            print(f"\n== {rate:g} Hz; yardstick: bare zenoh-python ping-pong, two processes, same hub, "
                  f"n={rtt.size}: round trip p50 {rtt_q[0]:.0f} / p99 {rtt_q[1]:.0f} / p99.9 {rtt_q[2]:.0f} µs")
            print(f"   the same ping-pong inside one session (a composed process): p50 {local_q[0]:.0f} / "
                  f"p99 {local_q[1]:.0f} / p99.9 {local_q[2]:.0f} µs (p50 ratio {local_q[0] / rtt_q[0]:.2f})")
            if args.pin is not None:
                # The loop's placement: a wake-up on the same core is a context switch, across
                # cores of a virtual machine an interrupt to another vCPU, often idle.
                rtt = ping_pong(endpoint, rate, args.pings, cpu=args.pin)
                pinned_q = [float(np.quantile(rtt, q)) for q in QUANTILES]
                print(f"   the two-process ping-pong with both processes on CPU {args.pin} (the loop's placement, "
                      f"the yardstick of the ratios below): p50 {pinned_q[0]:.0f} / p99 {pinned_q[1]:.0f} / "
                      f"p99.9 {pinned_q[2]:.0f} µs (p50 ratio {pinned_q[0] / rtt_q[0]:.2f})")
                rtt_q = pinned_q
            for compose in args.compose:
                with tempfile.TemporaryDirectory(prefix="eha-hops-") as tmp:
                    z = run_loop(hub, endpoint, rig, compose, rate, args.profile, window, args.seed, args.pin,
                                 args.rt, Path(tmp), args.yield_after_loop_message)
                print(f"\n-- compose={compose}: {z['commands']} commands, late {100 * z['late_fraction']:.3f} % "
                      f"(stamps: {100 * z['late_by_stamps']:.3f} %), stepped without their command "
                      f"{100 * z['missed_fraction']:.3f} %, overruns {z['overruns']}, "
                      f"RMSE {z['rmse']:.5f} vs in-process {rmse_in:.5f} (ratio {z['rmse'] / rmse_in:.4f}); "
                      f"simulator behind real time in {z['behind']} periods")
                if z["note"]:
                    print(f"   run ended early: {z['note']} (figures cover only part of the profile)")
                print(f"{'hop':44s} {'n':>7} {'p50 µs':>8} {'p99 µs':>8} {'p99.9 µs':>9} {'p50/rtt':>8}")
                for label, n, q in z["breakdown"]:
                    print(f"{label:44s} {n:7d} {q[0]:8.1f} {q[1]:8.1f} {q[2]:9.1f} {q[0] / rtt_q[0]:8.2f}")
    finally:
        hub.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
