"""CPU of the fault-detector service at 1 kHz against a bare subscriber of the same key, in the same run.

Opens a hub on a free loopback port, starts the fault-detector service and one
bare subscriber process per published key (a Zenoh FIFO channel on the key,
drained every ``--batch-s`` like the service, each payload unpacked with
msgpack and nothing else: the transport floor), all at once, and publishes
``--seconds`` of samples paced at ``--rate`` Hz with express publishers, as the
simulator does: every sample on ``sensor/raw`` and, every ``--block-rows``
samples, the same samples as one ``sensor/block``.  The processes'
user+system CPU time is read from /proc (Linux) over the same interval, after
``--warmup`` s of stream: the ratios are meaningful on a busy machine, the
absolute shares only on an idle one.  The service takes its ``feed``
(``--set feed=sample``: ``sensor/raw``); the ratio is to the bare subscriber
of ``sensor/raw``, the floor of a per-sample consumer.

``--method flow_balance`` (default) publishes a simulated 163 kg
dig-and-dump run with a 7 L/min leak from 6 s, every sample carrying the
command applied over the step before it; ``--method fractal`` publishes
``sensor/denoised`` (``--input denoised``, one message per sample: no blocks)
or the raw samples (``--input raw``), a noisy sine.

Usage (re-run on an idle machine for absolute figures)::

    python tools/bench/bench_fault_detector.py --method flow_balance --seconds 20 --repeat 3
    python tools/bench/bench_fault_detector.py --method flow_balance --seconds 20 --set feed=sample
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
from eha.blocks import BlockBuilder
from eha.codec import encode
from eha.keys import Keys
from eha.messages import DenoisedSample, SensorSample
from eha.processes import cpu_seconds, stop_processes
from eha.service import publisher_options
from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config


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


def flow_samples(n: int, dt: float) -> list[SensorSample]:
    """``sensor/raw`` of a simulated closed-loop run (163 kg, 7 L/min leak from 6 s), repeated to ``n``."""
    from eha.detection.simrig import flow_record, simulate

    rec = flow_record(simulate(163.0, 5, 24.0, faults=[(6.0, "leakage_lpm", 7.0)]))
    m = rec["u"].size
    out = []
    for k in range(n):
        j, prev = k % m, (k - 1) % m
        out.append(SensorSample(
            source="bench", seq=k, t=k * dt, p_a=float(rec["p_a"][j]), p_b=float(rec["p_b"][j]),
            x=float(rec["x"][j]), dt=dt, applied_u=float(rec["u"][prev]) if k else 0.0,
            applied_sol_y=bool(rec["sol_y"][prev]) and k > 0, applied_sol_z=bool(rec["sol_z"][prev]) and k > 0,
            applied_reply_to=k - 1 if k else None, armed=k > 0))
    return out


def sine_samples(n: int, dt: float, denoised: bool) -> list[SensorSample] | list[DenoisedSample]:
    rng = np.random.default_rng(0)
    p = 1e6 + 3e5 * np.sin(2 * np.pi * 0.25 * np.arange(n) * dt) + 3e4 * rng.standard_normal(n)
    if denoised:
        return [DenoisedSample(source="bench", seq=k, t=k * dt, p_a=1e6, p_b=float(p[k]), x=0.1,
                               velocity=0.0, acceleration=0.0, jerk=0.0, delay=0) for k in range(n)]
    return [SensorSample(source="bench", seq=k, t=k * dt, p_a=1e6, p_b=float(p[k]), x=0.1, dt=dt) for k in range(n)]


def schedule(samples: list, key_attr: str, block_rows: int) -> list[tuple[int, str, bytes]]:
    """(period, key attribute, payload) in publication order: each sample, and each block when it is full."""
    out = []
    builder = BlockBuilder(block_rows) if key_attr == "sensor_raw" else None
    for k, sample in enumerate(samples):
        out.append((k, key_attr, encode(sample)))
        if builder is not None:
            out += [(k, "sensor_block", encode(b)) for b in builder.add(sample)]
    return out


def measure(service: str, settings: list[str], plan: list[tuple[int, str, bytes]], rate: float,
            warmup_s: float, bare_period_s: float) -> dict:
    """CPU shares of ``service`` and of a bare subscriber per key over the same paced stream (one run).

    ``plan`` is :func:`schedule`'s; the periods of its first ``warmup_s`` are published
    before the measured interval. Returns the shares of a core (``service``, and
    ``bare:<key attribute>`` for each key), the ratio of the service to the first key's
    bare subscriber, the wall time measured and the service's counters.
    """
    import zenoh

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    keys = Keys(f"bench{uuid.uuid4().hex[:8]}")
    session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), endpoint)))
    attrs = list(dict.fromkeys(attr for _, attr, _ in plan))
    logs = tempfile.mkdtemp(prefix=f"bench-{service}-")
    procs = {}
    try:
        for attr in attrs:
            with open(os.path.join(logs, f"bare-{attr}.log"), "wb") as err:
                procs[f"bare:{attr}"] = subprocess.Popen(
                    [sys.executable, "-c", BARE, endpoint, getattr(keys, attr), str(bare_period_s), keys.rig],
                    stdout=subprocess.PIPE, stderr=err, stdin=subprocess.DEVNULL, text=True)
        with open(os.path.join(logs, f"{service}.log"), "wb") as log:
            args = [a for kv in settings for a in ("--set", kv)]
            procs[service] = subprocess.Popen(
                [sys.executable, "-m", f"eha.services.{service.replace('-', '_')}", "--connect", endpoint,
                 "--rig", keys.rig, *args], stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        for attr in attrs:
            if procs[f"bare:{attr}"].stdout.readline().strip() != "ready":
                raise SystemExit(f"bare subscriber of {attr} did not start; log in {logs}")
        deadline = time.monotonic() + 180
        while service not in alive_services(session, keys, timeout=0.3):
            if procs[service].poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"{service} did not come up; log in {logs}")
        # the QoS the simulator publishes these streams with (sensor/raw and sensor/block lossless)
        pubs = {attr: session.declare_publisher(getattr(keys, attr), **publisher_options(keys, getattr(keys, attr)))
                for attr in attrs}
        warm = int(warmup_s * rate)
        c0 = w0 = None
        start = time.monotonic()
        for k, attr, payload in plan:
            if k == warm and c0 is None:
                w0, c0 = time.monotonic(), {n: cpu_seconds(p.pid) for n, p in procs.items()}
            target = start + k / rate
            while (now := time.monotonic()) < target:
                time.sleep(min(0.001, target - now))
            pubs[attr].put(payload)
        time.sleep(0.2)  # the last batch
        wall = time.monotonic() - w0
        c1 = {n: cpu_seconds(p.pid) for n, p in procs.items()}
        counters = next(s.counters for s in service_status(session, keys) if s.service == service)
        for pub in pubs.values():
            pub.undeclare()
        share = {n: (c1[n] - c0[n]) / wall for n in procs}
        floor = share[f"bare:{attrs[0]}"]
        return {"service": share[service], "bare": floor, "bare_block": share.get("bare:sensor_block"),
                "ratio": share[service] / max(floor, 1e-9), "wall": wall, "samples": plan[-1][0] + 1 - warm,
                "counters": counters}
    finally:
        stop_processes(procs.values())
        session.close()


def report(name: str, runs: list[dict]) -> None:
    for r in runs:
        c = r["counters"]
        block = "" if r["bare_block"] is None else f", of sensor/block {100 * r['bare_block']:.1f} %"
        print(f"{name}: {r['samples']} samples over {r['wall']:.1f} s: service {100 * r['service']:.1f} % of a core, "
              f"bare subscriber of the samples {100 * r['bare']:.1f} %{block} (same run), ratio {r['ratio']:.2f}; "
              f"samples {c.get('samples', 0)}, gaps {c.get('sequence_gaps', 0)}, published {c.get('published', 0)}")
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
    ap.add_argument("--block-rows", type=int, default=10, help="samples per sensor/block (the simulator's default)")
    ap.add_argument("--bare-period", type=float, default=None,
                    help="drain period of the bare subscriber [s] (default: the service's batch_s)")
    args = ap.parse_args(argv)
    dt = 1.0 / args.rate
    n = int((args.seconds + args.warmup) * args.rate)
    flow = args.method == "flow_balance"
    denoised = not flow and args.input == "denoised"
    samples = flow_samples(n, dt) if flow else sine_samples(n, dt, denoised)
    plan = schedule(samples, "sensor_denoised" if denoised else "sensor_raw", args.block_rows)
    settings = [f"method={args.method}", f"input={args.input}", *args.set]
    batch = next((float(s.split("=", 1)[1]) for s in settings if s.startswith("batch_s=")), 0.02)
    bare = batch if args.bare_period is None else args.bare_period
    runs = [measure("fault-detector", settings, plan, args.rate, args.warmup, bare) for _ in range(args.repeat)]
    feed = next((s.split("=", 1)[1] for s in settings if s.startswith("feed=")), "block")
    report(f"fault-detector {args.method}" + ("" if flow else f" ({args.input})") + ("" if denoised else f", feed {feed}"),
           runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
