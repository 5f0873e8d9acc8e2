"""Benchmark: what the dashboard page costs, and how late a bus sample reaches its pixel.

A synthetic rig in this process publishes ``control/status`` and
``sensor/raw`` at ``--rate`` (1 kHz), ``actuator/state`` at a tenth of it and
``fault/dof`` at 2 Hz, recording the wall time of every control-status seq
at publication.  The dashboard runs as its own process (``eha run
dashboard``); headless Chromium (Debian's ``/usr/bin/chromium`` through
Playwright) opens 0, 1, then 2 pages of it.  Figures:

* server CPU [% of one core] of the dashboard process for 0, 1 and 2 browsers,
  and per browser = (CPU with k - CPU with 0) / k;
* browser frame time: the page's own measurement of applying a frame and
  redrawing its six charts (``window.__dash.frameMs``), p50/p95, and frames/s;
* sample on the bus -> pixel: publication of a control-status seq to the start
  of the animation frame after the one that drew it (``window.__dash.paints``),
  p50/p95/max (target p95 <= 200 ms).

The machine is shared, so each figure comes with a baseline measured in the
same run: a bare Zenoh subscriber in this process (publication -> callback
latency, p50/p95) and the load average.  Re-run on an idle machine for the
absolute figures.

Usage::

    python tools/bench/bench_dashboard.py [--seconds 10] [--rate 1000] [--window 10]
"""

from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import threading
import time
import uuid

import msgpack
import numpy as np

from eha.client import alive_services
from eha.codec import encode
from eha.keys import Keys
from eha.messages import ActuatorState, ControlStatus, FaultStatus, SensorSample
from eha.processes import cpu_seconds, stop_processes
from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config

CHROMIUM = "/usr/bin/chromium"
ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class SyntheticRig:
    """Publishes the dashboard's streams from this process, stamping control-status seqs."""

    def __init__(self, session, keys: Keys, rate: float) -> None:
        self.session, self.keys, self.rate = session, keys, rate
        self.published: dict[int, float] = {}
        self.stop = threading.Event()
        self.pubs = {k: session.declare_publisher(k, express=True) for k in
                     (keys.control_status, keys.sensor_raw, keys.actuator_state, keys.fault_dof)}

    def run(self) -> None:
        dt = 1.0 / self.rate
        start = time.perf_counter()
        k = 0
        while not self.stop.is_set():
            t = k * dt
            v = 0.05 * np.sin(2 * np.pi * 0.2 * t)
            p_a, p_b = 2e6 + 5e5 * np.sin(t), 1e6 + 2e5 * np.cos(t)
            self.pubs[self.keys.sensor_raw].put(encode(SensorSample(
                source="simulator", seq=k, t=t, p_a=p_a, p_b=p_b, x=0.1 + 0.05 * np.sin(t), dt=dt)))
            payload = encode(ControlStatus(
                source="controller", seq=k, t=t, mode="reference", reference=v, velocity=0.98 * v, error=0.02 * v,
                u=40 * v, sol_y=v > 0, sol_z=v < 0, p_a=p_a, p_b=p_b, x=0.1, weights=(1.0, 0.0)))
            self.published[k] = time.time()
            self.pubs[self.keys.control_status].put(payload)
            if k % 10 == 0:
                self.pubs[self.keys.actuator_state].put(encode(ActuatorState(
                    source="simulator", seq=k, t=t, u=40 * v, sol_y=v > 0, sol_z=v < 0, armed=True, tripped=False)))
            if k % int(self.rate / 2) == 0:
                self.pubs[self.keys.fault_dof].put(encode(FaultStatus(
                    source="fault-detector", seq=k, t=t, dof=0.0, dof_sigma=0, dof_l=0, dof_4=0,
                    indicators={"leak_lpm": 0.05 * np.sin(t), "bulk_modulus_mpa": 689.0}, detected=False,
                    window_t0=max(0.0, t - 10), window_t1=t, method="flow_balance")))
            k += 1
            delay = start + k * dt - time.perf_counter()
            if delay > 0:
                time.sleep(delay)


def pct(values, q) -> float:
    return float(np.percentile(values, q)) if len(values) else float("nan")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="measurement per browser count")
    ap.add_argument("--rate", type=float, default=1000.0, help="synthetic stream rate [Hz]")
    ap.add_argument("--window", type=int, default=10, choices=(10, 60, 600), help="chart window [s]")
    args = ap.parse_args()

    import zenoh
    from playwright.sync_api import sync_playwright

    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(f"bench{uuid.uuid4().hex[:6]}")
    hub = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), endpoint)))
    port = free_port()
    log = tempfile.NamedTemporaryFile(prefix="bench-dashboard-", suffix=".log", delete=False)
    dash = subprocess.Popen([sys.executable, "-m", "eha.services.dashboard", "--connect", endpoint, "--rig", keys.rig,
                             "--set", f"http=127.0.0.1:{port}", "--set", "log_level=WARNING"],
                            stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
    bare: list[tuple[int, float]] = []
    rig = SyntheticRig(hub, keys, args.rate)

    def on_bare(sample) -> None:
        arrived = time.time()
        # msgpack only, no validation: the transport's floor, not a decoder benchmark.
        bare.append((msgpack.unpackb(sample.payload.to_bytes())["seq"], arrived))

    try:
        deadline = time.monotonic() + 120
        while "dashboard" not in alive_services(hub, keys, timeout=0.3):
            if dash.poll() is not None or time.monotonic() > deadline:
                raise SystemExit(f"dashboard did not start; see {log.name}")
        publisher = threading.Thread(target=rig.run, daemon=True)
        publisher.start()
        bare_sub = hub.declare_subscriber(keys.control_status, on_bare)
        time.sleep(2.0)  # the dashboard's history fills; the first frames of a page are larger
        bare_start = len(bare)
        results = {}
        with sync_playwright() as pw:
            # A fresh profile (Playwright's temporary user-data-dir); one context per page, so that
            # every page is a front window whose animation frames run (a background tab's are throttled).
            browser = pw.chromium.launch(executable_path=CHROMIUM, headless=True, args=ARGS)
            pages = []
            for n in (0, 1, 2):
                while len(pages) < n:
                    page = browser.new_context(viewport={"width": 1500, "height": 1000}).new_page()
                    page.goto(f"http://127.0.0.1:{port}/")
                    page.click(f"button[data-window='{args.window}']")
                    page.wait_for_function("() => window.__dash && window.__dash.paints.length > 5", timeout=30_000)
                    pages.append(page)
                for page in pages:
                    page.evaluate("() => { window.__dash.paints.length = 0; window.__dash.frameMs.length = 0;"
                                  " window.__dash.frames = 0; }")
                load0 = os.getloadavg()[0]
                cpu0, wall0 = cpu_seconds(dash.pid), time.monotonic()
                time.sleep(args.seconds)
                cpu1, wall1 = cpu_seconds(dash.pid), time.monotonic()
                entry = {"cpu_pct": 100 * (cpu1 - cpu0) / (wall1 - wall0), "load": (load0 + os.getloadavg()[0]) / 2}
                if pages:
                    got = pages[0].evaluate("() => [window.__dash.paints, window.__dash.frameMs, window.__dash.frames]")
                    paints, frame_ms, frames = got
                    lat = [wall_ms - 1e3 * rig.published[seq] for seq, wall_ms in paints if seq in rig.published]
                    entry.update(latency_ms=lat, frame_ms=frame_ms, frames_per_s=frames / (wall1 - wall0))
                results[n] = entry
            browser.close()
        bare_sub.undeclare()
        # Bare floor: publication -> arrival at a plain subscriber in this process.
        bare_lat = [1e3 * (arrived - rig.published[seq]) for seq, arrived in bare[bare_start:]]
    finally:
        rig.stop.set()
        stop_processes([dash])
        hub.close()

    print(f"dashboard cost, {args.rate:g} Hz synthetic streams, {args.window} s chart window, "
          f"{args.seconds:g} s per step (shared machine: compare with the baselines below)")
    for n, e in results.items():
        print(f"  {n} browser(s): server CPU {e['cpu_pct']:5.1f} % of a core   (load average {e['load']:.1f})")
    for n in (1, 2):
        print(f"  server CPU per browser ({n}): {(results[n]['cpu_pct'] - results[0]['cpu_pct']) / n:5.1f} % of a core")
    for n in (1, 2):
        e = results[n]
        print(f"  {n} browser(s): frames {e['frames_per_s']:.1f}/s, frame time p50 {pct(e['frame_ms'], 50):.2f} ms "
              f"p95 {pct(e['frame_ms'], 95):.2f} ms; bus -> pixel p50 {pct(e['latency_ms'], 50):.0f} ms "
              f"p95 {pct(e['latency_ms'], 95):.0f} ms max {max(e['latency_ms'], default=float('nan')):.0f} ms "
              f"({len(e['latency_ms'])} paints)")
    print(f"  baseline, bare subscriber in the bench process: publication -> callback p50 {pct(bare_lat, 50):.1f} ms "
          f"p95 {pct(bare_lat, 95):.1f} ms")
    p95 = pct(results[1]["latency_ms"], 95)
    print(f"  target bus -> pixel p95 <= 200 ms: {'met' if p95 <= 200 else 'NOT met'} ({p95:.0f} ms, 1 browser)")


if __name__ == "__main__":
    main()
