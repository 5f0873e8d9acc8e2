"""The closed loop across two network namespaces: TLS + authentication + ACL against plain TCP.

    sudo python tools/bench/bench_two_hosts.py [--rates 100 1000] [--profile step-0.05] [--repeats 1]

Builds a "workstation" and a "pi" namespace joined by a veth pair (a private
10.x subnet that exists only inside them), runs the hub and the controller in
"workstation" and the simulator (paced real time) in "pi", and runs the
profile once per transport and rate, both transports in the same run:

* ``tls``: the secure deployment (TLS with client certificates, usrpwd, the
  generated access control at the hub; services are clients of the hub);
* ``tcp``: the same topology in clear text without authentication or ACL.

Reported per run, from the simulator's counters: sensor-publish ->
command-received latency (median, p99, p99.9, max), the late-command rate
(commands that arrived after their sample's step, per armed step) and the
guard trips (a run the guard's 50 ms watchdog ended has no latency figures). On a shared machine the
absolute figures carry the other processes' load: compare TLS with TCP
measured in the same run (the ratio column), and re-run on an idle machine.
The namespaces are deleted on exit, also on failure.
"""

from __future__ import annotations

import argparse
import json
import random
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

PORT = 7447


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
        seen = 0
        while True:
            n = len(payloads)
            if any(decode_strict(ControlStatus, p).done for p in payloads[seen:n]):
                break
            seen = n
            if time.monotonic() > deadline + float(ack.state["duration_s"]):
                raise TimeoutError("run not done")
            time.sleep(0.2)
        sub.undeclare()
        time.sleep(0.5)  # the run's disarm follows its last command
        sim = next(s for s in service_status(session, keys) if s.service == "simulator")
        print(json.dumps(sim.counters))
    finally:
        session.close()
    return 0


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rates", type=float, nargs="+", default=[100.0, 1000.0])
    parser.add_argument("--profile", default="step-0.05")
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
        for transport in ("tls", "tcp"):
            rig = f"b{tag}{transport}"
            hub = f"{transport}/{ws_addr}:{PORT}"
            secure = transport == "tls"
            hub_cmd = ["-c", "from eha.cli.main import app; app()", "--rig", rig, "--hub", hub]
            if secure:
                hub_cmd += ["--secure-dir", str(keydir), "--secure-host", "workstation"]
            procs = {}

            def spawn(name: str, ns: str, cmd: list[str]) -> None:
                with open(tmp / f"{transport}-{name}.log", "ab") as log:
                    procs[name] = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *cmd],
                                                   stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)

            def service(name: str, host: str, *extra: str) -> list[str]:
                cmd = ["-m", f"eha.services.{name}", "--connect", hub, "--rig", rig, "--set", "zenoh.listen=[]",
                       *extra]
                return cmd + (security.service_overrides(keydir, host, name) if secure else ["--mode", "client"])

            try:
                spawn("hub", ws, hub_cmd + ["hub"])
                spawn("controller", ws, service("controller", "workstation"))
                for rate in args.rates:
                    spawn("simulator", pi, service("simulator", "pi", "--set", "timing=realtime",
                                                   "--set", f"rate_hz={rate}"))
                    drive_cmd = [sys.executable, __file__, "--drive", "--rig", rig, "--hub", hub,
                                 "--profile", args.profile]
                    if secure:
                        drive_cmd += ["--secure-dir", str(keydir)]
                    out = subprocess.run(["ip", "netns", "exec", ws, *drive_cmd], capture_output=True,
                                         text=True, timeout=600)
                    if out.returncode != 0:
                        raise RuntimeError(f"{transport} {rate:g} Hz: {out.stderr[-2000:]}")
                    sim = json.loads(out.stdout.strip().splitlines()[-1])
                    print(f"{transport} {rate:g} Hz simulator counters: {json.dumps(sim)}", flush=True)
                    results.append((transport, rate, sim))
                    stop_processes([procs.pop("simulator")])
            finally:
                stop_processes(procs.values())
    finally:
        for ns in namespaces:
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)

    print(f"profile {args.profile!r}, simulator paced in real time in 'pi', controller + hub in 'workstation'")
    print(f"{'transport':9s} {'rate':>6s} {'p50 us':>8s} {'p99 us':>8s} {'p99.9 us':>9s} {'max us':>8s} "
          f"{'late %':>7s} {'trips':>5s} {'p50 vs tcp':>10s}")
    tcp = {rate: sim for transport, rate, sim in results if transport == "tcp"}
    for transport, rate, sim in results:
        # A run the guard ended at once (a missed deadline) has no latency figures: shown as '-'.
        fig = [str(sim.get(f"latency_{q}_us", "-")) for q in ("p50", "p99", "p999", "max")]
        late = 100.0 * sim.get("late_commands", 0) / max(1, sim.get("armed_steps", 0))
        base = tcp.get(rate, {}).get("latency_p50_us")
        ratio = f"{sim['latency_p50_us'] / base:.2f}" if base and "latency_p50_us" in sim else "-"
        print(f"{transport:9s} {rate:6g} {fig[0]:>8s} {fig[1]:>8s} {fig[2]:>9s} {fig[3]:>8s} {late:7.3f} "
              f"{sim.get('guard_trips', 0):5d} {ratio:>10s}")
    print("note: on a shared machine the figures carry its load; compare rows of the same run")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
