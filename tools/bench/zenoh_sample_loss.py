"""Measure raw samples lost before they reach the subscribing services.

Starts a hub here, the simulator (lock-step), the controller and the denoiser
as processes, runs the ``step-0.05`` profile, waits ``--seconds`` and prints
each service's ``sequence_gaps`` (and the denoiser's ``samples``, ``published``,
``restarts``) from its status. A sequence gap at the controller or the
denoiser is a raw sample that did not reach it (Zenoh did not deliver it, or
the denoiser's ring was full and dropped it). Prints the
machine's load average before and after (the losses depend on it).

Usage::

    python tools/bench/zenoh_sample_loss.py [--seconds 8] [--repeat 1]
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


def run_once(seconds: float) -> dict[str, dict[str, int]]:
    import zenoh

    from eha.client import alive_services, request, service_status
    from eha.keys import Keys
    from eha.processes import stop_processes
    from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        hub = f"tcp/127.0.0.1:{s.getsockname()[1]}"
    keys = Keys(f"loss{uuid.uuid4().hex[:6]}")
    session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), hub)))
    logs = tempfile.mkdtemp(prefix="zenoh-loss-")
    procs = []
    try:
        for name, extra in (("simulator", ["--set", "timing=lockstep"]), ("controller", []), ("denoiser", [])):
            with open(os.path.join(logs, f"{name}.log"), "wb") as log:
                procs.append(subprocess.Popen(
                    [sys.executable, "-m", f"eha.services.{name}", "--connect", hub, "--rig", keys.rig, *extra],
                    stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL))
        deadline = time.monotonic() + 120
        while not {"simulator", "controller", "denoiser"} <= set(alive_services(session, keys, timeout=0.3)):
            if time.monotonic() > deadline:
                raise TimeoutError(f"services not up; logs in {logs}")
        ack = request(session, keys.command("control", "run"), {"profile": "step-0.05"}, timeout=5.0)
        if not ack.ok:
            raise RuntimeError(ack.message)
        time.sleep(seconds)
        wanted = ("sequence_gaps", "samples", "published", "restarts")
        return {st.instance: {k: st.counters.get(k, 0) for k in wanted if k in st.counters or k == "sequence_gaps"}
                for st in service_status(session, keys) if st.instance in ("controller", "denoiser")}
    finally:
        stop_processes(procs)
        session.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=8.0)
    parser.add_argument("--repeat", type=int, default=1)
    args = parser.parse_args(argv)
    for _ in range(args.repeat):
        before = os.getloadavg()[0]
        result = run_once(args.seconds)
        print(f"load {before:.1f} -> {os.getloadavg()[0]:.1f}: {result}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
