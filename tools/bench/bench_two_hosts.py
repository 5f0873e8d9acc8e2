"""The closed loop across two network namespaces: TLS + authentication + ACL against plain TCP.

    sudo python tools/bench/bench_two_hosts.py [--rates 100 1000] [--profile step-0.05] [--repeats 1] [--rt 20]

Builds a "workstation" and a "pi" namespace joined by a veth pair (a private
10.x subnet that exists only inside them), runs the hub and the controller in
"workstation" and the simulator (``timing=realtime``: the wall clock rules, a
late command is held, as on the rig) in "pi", and runs the profile once per
repeat, rate and transport, both transports in the same run and interleaved
(for each repeat and rate: TLS, then TCP, each with a fresh hub, controller and
simulator), so that both see the same machine load:

* ``tls``: the secure deployment (TLS with client certificates, usrpwd, the
  generated access control at the hub; services are clients of the hub);
* ``tcp``: the same topology in clear text without authentication or ACL.

Reported per run, from the simulator's counters: sensor-publish ->
command-received latency (median, p99, p99.9, max) of the commands that
arrived while their sample was the current one (the simulator times only
those), the late-command rate (commands that arrived after their sample's
step, per armed step; ``simlate``: those whose deadline the simulator itself
reached late, counted apart as it does), the
commands the guard rejected as stale (answering a sample older than its 50 ms
budget) and the guard trips; a run the guard ended early says so with the
controller's note, and its latency figures cover only the part that ran. On a
shared machine the absolute figures carry the other processes' load: compare
TLS with TCP measured in the same run (the ratio column, per repeat and rate),
and re-run on an idle machine. ``--rt N`` runs the services with SCHED_FIFO
priority N (root), as on a rig. The namespaces are deleted on exit, also on
failure.
"""

from __future__ import annotations

import argparse
import json
import random
import shutil
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

PORT = 7447  # inside the namespaces: nothing else listens there
TRANSPORTS = ("tls", "tcp")


def ip(*args: str) -> None:
    subprocess.run(["ip", *args], check=True, capture_output=True, text=True, timeout=10)


def build(tag: str, net: int) -> tuple[str, str, str, str]:
    ws, pi = f"eha-bw-{tag}", f"eha-bp-{tag}"
    ip("netns", "add", ws)
    ip("netns", "add", pi)
    ip("link", "add", f"{tag}w", "netns", ws, "type", "veth", "peer", "name", f"{tag}p", "netns", pi)
    for ns, dev, host in ((ws, f"{tag}w", 1), (pi, f"{tag}p", 2)):
        ip("-n", ns, "addr", "add", f"10.214.{net}.{host}/24", "dev", dev)
        ip("-n", ns, "link", "set", "lo", "up")
        ip("-n", ns, "link", "set", dev, "up")
    return ws, pi, f"10.214.{net}.1", f"10.214.{net}.2"


def wait_listening(ns: str, addr: str, port: int, proc: subprocess.Popen, timeout: float = 120.0) -> None:
    """Wait until ``addr:port`` accepts a TCP connection from namespace ``ns`` (the hub is up)."""
    probe = f"import socket; socket.create_connection(({addr!r}, {port}), 1).close()"
    deadline = time.monotonic() + timeout
    while subprocess.run(["ip", "netns", "exec", ns, sys.executable, "-c", probe], capture_output=True,
                         timeout=30).returncode != 0:
        if proc.poll() is not None or time.monotonic() > deadline:
            raise RuntimeError(f"the hub did not listen on {addr}:{port} within {timeout:g} s")
        time.sleep(0.2)


def drive(args: argparse.Namespace) -> int:
    """Inside the workstation namespace: wait for the services, run the profile, print the simulator's counters."""
    import zenoh

    from eha.client import alive_services, request, service_status
    from eha.codec import decode_strict
    from eha.keys import Keys
    from eha.messages import ControlStatus
    from eha.zenoh_config import SecuritySettings, ZenohSettings, to_zenoh_config

    keys = Keys(args.rig)
    security = (SecuritySettings(enabled=True, directory=args.secure_dir, host="workstation", user="operator")
                if args.secure_dir else SecuritySettings())
    zs = ZenohSettings(rig=args.rig, mode="client", connect=[args.hub], listen=[], security=security)
    deadline = time.monotonic() + 300
    while True:
        try:
            session = zenoh.open(to_zenoh_config(zs))
            break
        except zenoh.ZError:  # the hub may still be importing
            if time.monotonic() > deadline:
                raise
            time.sleep(1.0)
    try:
        while not {"simulator", "controller"} <= set(alive_services(session, keys)):
            if time.monotonic() > deadline:
                raise TimeoutError("services not alive after 300 s")
            time.sleep(0.3)
        payloads: list[bytes] = []
        sub = session.declare_subscriber(keys.control_status, lambda s: payloads.append(s.payload.to_bytes()))
        ack = request(session, keys.command("control", "run"), {"profile": args.profile}, timeout=10.0)
        if not ack.ok:
            raise RuntimeError(ack.message)
        seen, note = 0, None
        while note is None:
            n = len(payloads)
            note = next((m.note for m in (decode_strict(ControlStatus, p) for p in payloads[seen:n]) if m.done),
                        None)
            seen = n
            if time.monotonic() > deadline + float(ack.state["duration_s"]):
                raise TimeoutError("run not done")
            if note is None:
                time.sleep(0.2)
        sub.undeclare()
        time.sleep(0.5)  # the run's disarm follows its last command
        sim = next(s for s in service_status(session, keys) if s.service == "simulator")
        print(json.dumps({"counters": sim.counters, "note": note}))
    finally:
        session.close()
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    parser.add_argument("--profile", default="step-0.05", help="profile name or a time,velocity CSV path")
    parser.add_argument("--repeats", type=int, default=1, help="runs per rate and transport")
    parser.add_argument("--transports", nargs="+", choices=TRANSPORTS, default=list(TRANSPORTS))
    parser.add_argument("--rt", type=int, choices=range(1, 100), metavar="PRIO",
                        help="SCHED_FIFO priority of the services (root)")
    parser.add_argument("--drive", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--rig", help=argparse.SUPPRESS)
    parser.add_argument("--hub", help=argparse.SUPPRESS)
    parser.add_argument("--secure-dir", type=Path, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.drive:
        return drive(args)

    from eha import security
    from eha.processes import stop_processes

    tag = uuid.uuid4().hex[:6]
    tmp = Path(tempfile.mkdtemp(prefix="eha-bench-2h-"))
    namespaces: list[str] = []
    results = []
    try:
        ws, pi, ws_addr, pi_addr = build(tag, random.randrange(1, 254))
        namespaces += [ws, pi]
        keydir = tmp / "secure"
        security.init_directory(keydir, {"workstation": [ws_addr], "pi": [pi_addr]}, rig="bench")
        for repeat in range(args.repeats):
            for rate in args.rates:
                for transport in args.transports:
                    run = f"{transport}-{rate:g}hz-{repeat}"
                    rig = f"b{tag}{transport}{repeat}{int(rate)}"
                    hub = f"{transport}/{ws_addr}:{PORT}"
                    secure = transport == "tls"
                    procs = {}

                    def spawn(name: str, ns: str, cmd: list[str]) -> None:
                        with open(tmp / f"{run}-{name}.log", "ab") as log:
                            procs[name] = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *cmd],
                                                           stdout=log, stderr=subprocess.STDOUT,
                                                           stdin=subprocess.DEVNULL)

                    def service(name: str, host: str, *extra: str) -> list[str]:
                        cmd = ["-m", f"eha.services.{name}", "--connect", hub, "--rig", rig,
                               "--set", "zenoh.listen=[]", *extra]
                        if args.rt is not None:
                            cmd += ["--set", f"realtime_priority={args.rt}"]
                        return cmd + (security.service_overrides(keydir, host, name) if secure
                                      else ["--mode", "client"])

                    hub_cmd = ["-c", "from eha.cli.main import app; app()", "--rig", rig, "--hub", hub]
                    if secure:
                        hub_cmd += ["--secure-dir", str(keydir), "--secure-host", "workstation"]
                    drive_cmd = [sys.executable, __file__, "--drive", "--rig", rig, "--hub", hub,
                                 "--profile", args.profile]
                    if secure:
                        drive_cmd += ["--secure-dir", str(keydir)]
                    try:
                        spawn("hub", ws, hub_cmd + ["hub"])
                        # A secure service that finds no hub refuses to start (5 s): wait until it listens.
                        wait_listening(pi, ws_addr, PORT, procs["hub"])
                        spawn("controller", ws, service("controller", "workstation"))
                        spawn("simulator", pi, service("simulator", "pi", "--set", "timing=realtime",
                                                       "--set", f"rate_hz={rate}"))
                        out = subprocess.run(["ip", "netns", "exec", ws, *drive_cmd], capture_output=True,
                                             text=True, timeout=600)
                    finally:
                        stop_processes(procs.values())
                    if out.returncode != 0:
                        raise RuntimeError(f"{run}: {out.stderr[-2000:]} (logs in {tmp})")
                    res = json.loads(out.stdout.strip().splitlines()[-1])
                    print(f"{run}: note {res['note']!r}, simulator counters {json.dumps(res['counters'])}",
                          flush=True)
                    results.append((repeat, rate, transport, res["counters"], res["note"]))
    finally:
        for ns in namespaces:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)
        shutil.rmtree(tmp / "secure", ignore_errors=True)  # this run's keys; the logs stay
        print(f"logs in {tmp}", flush=True)

    print(f"profile {args.profile!r}, simulator in real time in 'pi', controller + hub in 'workstation'"
          + (f", SCHED_FIFO {args.rt}" if args.rt else ""))
    print(f"{'run':>3s} {'transport':9s} {'rate':>6s} {'p50 us':>8s} {'p99 us':>8s} {'p99.9 us':>9s} "
          f"{'max us':>8s} {'late %':>7s} {'simlate %':>9s} {'stale':>5s} {'trips':>5s} {'p50 vs tcp':>10s}  note")
    tcp = {(repeat, rate): sim for repeat, rate, transport, sim, _ in results if transport == "tcp"}
    for repeat, rate, transport, sim, note in results:
        fig = [str(sim.get(f"latency_{q}_us", "-")) for q in ("p50", "p99", "p999", "max")]
        steps = max(1, sim.get("armed_steps", 0))
        late = 100.0 * sim.get("late_commands", 0) / steps
        sim_late = 100.0 * sim.get("late_commands_simulator_behind", 0) / steps
        base = tcp.get((repeat, rate), {}).get("latency_p50_us")
        ratio = f"{sim['latency_p50_us'] / base:.2f}" if base and "latency_p50_us" in sim else "-"
        print(f"{repeat:3d} {transport:9s} {rate:6g} {fig[0]:>8s} {fig[1]:>8s} {fig[2]:>9s} {fig[3]:>8s} "
              f"{late:7.3f} {sim_late:9.3f} {sim.get('guard_rejected_stale', 0):5d} {sim.get('guard_trips', 0):5d} "
              f"{ratio:>10s}  {note or 'completed'}")
    print("note: on a shared machine the figures carry its load; compare rows of the same repeat and rate")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
