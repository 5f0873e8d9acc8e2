"""CPU of the fault-detector service at 1 kHz against a bare subscriber of the same key, in the same run.

Opens a hub on a free loopback port, starts the fault-detector service and a
bare subscriber process (a Zenoh FIFO channel on the same key, drained every
``--batch-s`` like the service, each payload unpacked with msgpack and
nothing else: the transport floor), both at once, and publishes ``--seconds``
of samples paced at ``--rate`` Hz with an express publisher, as the simulator
does.  Both processes' user+system CPU time is read from /proc (Linux) over
the same interval, after ``--warmup`` s of stream: the ratio is meaningful on
a busy machine, the absolute shares only on an idle one.

``--method flow_balance`` (default) publishes ``sensor/raw`` from a simulated
163 kg dig-and-dump run with a 7 L/min leak from 6 s, every sample carrying
the command applied over the step before it; ``--method fractal`` publishes
``sensor/denoised`` or ``sensor/raw`` (``--input``), a noisy sine.

Usage (re-run on an idle machine for absolute figures)::

    python tools/bench/bench_fault_detector.py --method flow_balance --seconds 20 --repeat 3
    python tools/bench/bench_fault_detector.py --method fractal --input denoised --seconds 20
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid

import numpy as np

from eha.client import alive_services, service_status
from eha.codec import encode
from eha.keys import Keys
from eha.messages import DenoisedSample, SensorSample
from eha.processes import stop_processes
from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config


def cpu_seconds(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


#: The baseline process: one FIFO channel on the key, drained every period, every payload unpacked.
BARE = """
import sys, time, msgpack, zenoh
from eha.zenoh_config import ZenohSettings, to_zenoh_config
endpoint, key, period, rig = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
s = zenoh.open(to_zenoh_config(ZenohSettings(rig=rig, connect=[endpoint])))
sub = s.declare_subscriber(key, zenoh.handlers.FifoChannel(16384))
print("ready", flush=True)
n = 0
while True:
    time.sleep(period)
    while (x := sub.try_recv()) is not None:
        msgpack.unpackb(x.payload.to_bytes())
        n += 1
"""


def flow_payloads(n: int, dt: float) -> list[bytes]:
    """``sensor/raw`` of a simulated closed-loop run (163 kg, 7 L/min leak from 6 s), repeated to ``n``."""
    from eha.detection.simrig import flow_record, simulate

    rec = flow_record(simulate(163.0, 5, 24.0, faults=[(6.0, "leakage_lpm", 7.0)]))
    m = rec["u"].size
    out = []
    for k in range(n):
        j, prev = k % m, (k - 1) % m
        out.append(encode(SensorSample(
            source="bench", seq=k, t=k * dt, p_a=float(rec["p_a"][j]), p_b=float(rec["p_b"][j]),
            x=float(rec["x"][j]), dt=dt, applied_u=float(rec["u"][prev]) if k else 0.0,
            applied_sol_y=bool(rec["sol_y"][prev]) and k > 0, applied_sol_z=bool(rec["sol_z"][prev]) and k > 0,
            applied_reply_to=k - 1 if k else None, armed=k > 0)))
    return out


def sine_payloads(n: int, dt: float, denoised: bool) -> list[bytes]:
    rng = np.random.default_rng(0)
    p = 1e6 + 3e5 * np.sin(2 * np.pi * 0.25 * np.arange(n) * dt) + 3e4 * rng.standard_normal(n)
    if denoised:
        return [encode(DenoisedSample(source="bench", seq=k, t=k * dt, p_a=1e6, p_b=float(p[k]), x=0.1,
                                      velocity=0.0, acceleration=0.0, jerk=0.0, delay=0)) for k in range(n)]
    return [encode(SensorSample(source="bench", seq=k, t=k * dt, p_a=1e6, p_b=float(p[k]), x=0.1, dt=dt))
            for k in range(n)]


def measure(service: str, settings: list[str], key_attr: str, payloads: list[bytes], rate: float,
            warmup_s: float, bare_period_s: float) -> dict:
    """CPU shares of ``service`` and of the bare subscriber over the same paced stream (one run).

    The first ``warmup_s`` of ``payloads`` are published before the measured interval.
    Returns the shares of a core (``service``, ``bare``), their ratio, the wall time
    measured and the service's counters.
    """
    import zenoh

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    keys = Keys(f"bench{uuid.uuid4().hex[:8]}")
    session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), endpoint)))
    key = getattr(keys, key_attr)
    logs = tempfile.mkdtemp(prefix=f"bench-{service}-")
    procs = {}
    try:
        with open(os.path.join(logs, "bare.log"), "wb") as err:
            procs["bare"] = subprocess.Popen([sys.executable, "-c", BARE, endpoint, key, str(bare_period_s), keys.rig],
                                             stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, text=True)
        with open(os.path.join(logs, f"{service}.log"), "wb") as log:
            args = [a for kv in settings for a in ("--set", kv)]
            procs[service] = subprocess.Popen(
                [sys.executable, "-m", f"eha.services.{service.replace('-', '_')}", "--connect", endpoint,
                 "--rig", keys.rig, *args], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        if procs["bare"].stdout.readline().strip() != "ready":
            raise SystemExit(f"bare subscriber did not start; log in {logs}")
        deadline = time.monotonic() + 180
        while service not in alive_services(session, keys, timeout=0.3):
            if procs[service].poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"{service} did not come up; log in {logs}")
        pub = session.declare_publisher(key, express=True)
        warm = int(warmup_s * rate)
        c0 = w0 = None
        start = time.monotonic()
        for k, payload in enumerate(payloads):
            if k == warm:
                w0, c0 = time.monotonic(), {n: cpu_seconds(p.pid) for n, p in procs.items()}
            target = start + k / rate
            while (now := time.monotonic()) < target:
                time.sleep(min(0.001, target - now))
            pub.put(payload)
        time.sleep(0.2)  # the last batch
        wall = time.monotonic() - w0
        c1 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
        counters = next(s.counters for s in service_status(session, keys) if s.service == service)
        pub.undeclare()
        share = {n: (c1[n] - c0[n]) / wall for n in procs}
        return {"service": share[service], "bare": share["bare"], "ratio": share[service] / max(share["bare"], 1e-9),
                "wall": wall, "samples": len(payloads) - warm, "counters": counters}
    finally:
        stop_processes(procs.values())
        session.close()


def report(name: str, runs: list[dict]) -> None:
    for r in runs:
        c = r["counters"]
        print(f"{name}: {r['samples']} samples over {r['wall']:.1f} s: service {100 * r['service']:.1f} % of a core, "
              f"bare subscriber {100 * r['bare']:.1f} % (same run), ratio {r['ratio']:.2f}, overhead "
              f"{100 * (r['service'] - r['bare']):.1f} points; samples {c.get('samples', 0)}, "
              f"gaps {c.get('sequence_gaps', 0)}, published {c.get('published', 0)}")
    best = min(runs, key=lambda r: r["ratio"])
    print(f"{name}: median ratio {np.median([r['ratio'] for r in runs]):.2f} (best {best['ratio']:.2f}); "
          f"median service {100 * np.median([r['service'] for r in runs]):.1f} %, "
          f"bare {100 * np.median([r['bare'] for r in runs]):.1f} % of a core")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", choices=("fractal", "flow_balance"), default="flow_balance")
    ap.add_argument("--input", choices=("denoised", "raw"), default="denoised", help="fractal method only")
    ap.add_argument("--seconds", type=float, default=20.0, help="measured stream length")
    ap.add_argument("--warmup", type=float, default=3.0, help="stream published before measuring [s]")
    ap.add_argument("--rate", type=float, default=1000.0)
    ap.add_argument("--repeat", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], help="extra service setting key=value")
    ap.add_argument("--bare-period", type=float, default=None,
                    help="drain period of the bare subscriber [s] (default: the service's batch_s)")
    args = ap.parse_args(argv)
    dt = 1.0 / args.rate
    n = int((args.seconds + args.warmup) * args.rate)
    flow = args.method == "flow_balance"
    denoised = not flow and args.input == "denoised"
    payloads = flow_payloads(n, dt) if flow else sine_payloads(n, dt, denoised)
    settings = [f"method={args.method}", f"input={args.input}", *args.set]
    batch = next((float(s.split("=", 1)[1]) for s in settings if s.startswith("batch_s=")), 0.02)
    bare = batch if args.bare_period is None else args.bare_period
    runs = [measure("fault-detector", settings, "sensor_denoised" if denoised else "sensor_raw", payloads,
                    args.rate, args.warmup, bare) for _ in range(args.repeat)]
    report(f"fault-detector {args.method}" + ("" if flow else f" ({args.input})"), runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
