"""CPU load of the fault-detector service process at 1 kHz (real process over Zenoh on loopback).

Opens a hub session, starts ``python -m eha.services.fault_detector`` with its
packaged calibration, publishes ``--seconds`` of samples paced at ``--rate``
Hz, and reads the process's user+system CPU time from /proc before and after
(Linux).  Prints the CPU share of one core and, as a baseline measured in the
same run, the share of the idle process over the same wall time.

``--method fractal`` (thesis DoF) takes ``sensor/denoised`` or ``sensor/raw``
(``--input``); ``--method flow_balance`` (the service default) takes
``sensor/raw`` with the applied command in every sample, as the simulator
publishes it.

Usage::

    python tools/bench/bench_fault_detector.py --method fractal --input denoised --seconds 20
    python tools/bench/bench_fault_detector.py --method fractal --input raw --seconds 20
    python tools/bench/bench_fault_detector.py --method flow_balance --seconds 20
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import time
import uuid

import numpy as np

from eha.client import alive_services, service_status
from eha.codec import encode
from eha.keys import Keys
from eha.messages import DenoisedSample, FaultStatus, SensorSample
from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config


def cpu_seconds(pid):
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--method", choices=("fractal", "flow_balance"), default="flow_balance")
    ap.add_argument("--input", choices=("denoised", "raw"), default="denoised", help="fractal method only")
    ap.add_argument("--seconds", type=float, default=20.0)
    ap.add_argument("--rate", type=float, default=1000.0)
    args = ap.parse_args(argv)
    import zenoh

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    endpoint = f"tcp/127.0.0.1:{port}"
    keys = Keys(f"bench{uuid.uuid4().hex[:8]}")
    session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), endpoint)))
    flow = args.method == "flow_balance"
    n = int(args.seconds * args.rate)
    dt = 1.0 / args.rate
    rng = np.random.default_rng(0)
    p = 1e6 + 3e5 * np.sin(2 * np.pi * 0.25 * np.arange(n) * dt) + 3e4 * rng.standard_normal(n)
    key = keys.sensor_raw if args.input == "raw" or flow else keys.sensor_denoised
    if args.input == "raw" or flow:
        payloads = [encode(SensorSample(source="bench", seq=k, t=k * dt, p_a=1e6, p_b=float(p[k]), x=0.1,
                                        dt=dt, applied_u=0.5, applied_sol_y=True, applied_reply_to=k - 1 if k else None,
                                        armed=True)) for k in range(n)]
    else:
        payloads = [encode(DenoisedSample(source="bench", seq=k, t=k * dt, p_a=1e6, p_b=float(p[k]), x=0.1,
                                          velocity=0.0, acceleration=0.0, jerk=0.0, delay=0))
                    for k in range(n)]
    sub_keys = [key]
    try:
        pubs = {k: session.declare_publisher(k) for k in sub_keys}

        def drive(proc):
            """Publish the record paced; CPU share of ``proc`` while busy and while idle."""
            time.sleep(1.0)
            c0, w0 = cpu_seconds(proc.pid), time.monotonic()
            time.sleep(2.0)
            idle = (cpu_seconds(proc.pid) - c0) / (time.monotonic() - w0)
            c0, w0 = cpu_seconds(proc.pid), time.monotonic()
            for k, payload in enumerate(payloads):
                target = w0 + k * dt
                while time.monotonic() < target:
                    time.sleep(max(0.0, min(0.001, target - time.monotonic())))
                pubs[key].put(payload)
            time.sleep(0.5)
            wall = time.monotonic() - w0
            return (cpu_seconds(proc.pid) - c0) / wall, idle, wall

        # Baseline: a bare process that only receives the same keys (FIFO channel) and unpacks msgpack.
        bare = subprocess.Popen([sys.executable, "-c", BARE, endpoint, *sub_keys],
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
        try:
            assert bare.stdout.readline().strip() == "ready"
            bare_busy, _, _ = drive(bare)
        finally:
            bare.terminate()
            bare.wait(10)

        proc = subprocess.Popen([sys.executable, "-m", "eha.services.fault_detector", "--connect", endpoint,
                                 "--rig", keys.rig, "--set", f"method={args.method}", "--set", f"input={args.input}"],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            while "fault-detector" not in alive_services(session, keys, timeout=0.3):
                if proc.poll() is not None:
                    raise SystemExit("fault-detector exited")
                time.sleep(0.1)
            got = []
            sub = session.declare_subscriber(keys.fault_dof, lambda s: got.append(s.payload.to_bytes()))
            busy, idle, wall = drive(proc)
            counters = next(s.counters for s in service_status(session, keys) if s.service == "fault-detector")
            sub.undeclare()
        finally:
            proc.terminate()
            proc.wait(10)
        statuses = [FaultStatus.model_validate(__import__("msgpack").unpackb(b)) for b in got[-1:]]
        what = "flow_balance (sensor/raw)" if flow else \
            f"fractal, input {args.input}"
        print(f"{what}: {n} samples at {args.rate:g} Hz over {wall:.1f} s; "
              f"CPU {100 * busy:.1f} % of a core (idle {100 * idle:.1f} %); bare subscriber of the same keys "
              f"(baseline, same run) {100 * bare_busy:.1f} %: ratio {busy / max(bare_busy, 1e-9):.2f}; "
              f"{len(got)} statuses; samples {counters.get('samples', 0)}, "
              f"gaps {counters.get('sequence_gaps', 0)}; "
              f"last DoF {statuses[0].dof if statuses else float('nan'):.3g}")
    finally:
        session.close()


#: The baseline process: receive the keys through one FIFO channel each, unpack every payload.
BARE = """
import sys, threading, time, msgpack, zenoh
from eha.zenoh_config import ZenohSettings, to_zenoh_config
endpoint, keys = sys.argv[1], sys.argv[2:]
s = zenoh.open(to_zenoh_config(ZenohSettings(mode="peer", connect=[endpoint], listen=[])))
subs = [s.declare_subscriber(k, zenoh.handlers.FifoChannel(16384)) for k in keys]
print("ready", flush=True)
while True:
    for sub in subs:
        while (x := sub.try_recv()) is not None:
            msgpack.unpackb(x.payload.to_bytes())
    time.sleep(0.02)
"""


if __name__ == "__main__":
    main()
