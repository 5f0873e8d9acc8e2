"""Benchmark: CPU cost of the denoiser service at 1 kHz.

1. In process, no transport: microseconds per sample of the service's work
   (decode + checks + :class:`ConditioningPipeline` + encode the output) in
   blocks of 4, 10 and 20 samples (what ``batch_s`` = 4, 10, 20 ms gives at
   1 kHz), against the baseline measured in the same run: decode one
   ``SensorSample`` and encode one ``DenoisedSample`` with pydantic (the
   per-message codec cost).  Best of ``--repeat``.
   Then the same block calls with ``--idle-ms`` of sleep before each, as the
   worker sleeps between its wake-ups: what that costs the work (caches, the
   CPU's idle state) is much of the gap between the in-process and the
   real-process figures.
2. Real processes: the denoiser and bare subscribers of ``sensor/raw`` and
   ``sensor/block`` (``tools/bench/bench_fault_detector.py``'s baseline: a FIFO
   channel drained every ``--bare-period``, msgpack-unpacked), all at once, fed
   a paced 1 kHz stream as the simulator publishes it (every sample, and every
   10 samples a block); CPU time of each from /proc over the same interval
   (Linux), with the service's defaults (``feed = "block"``) or ``--set``
   (``feed=sample``: ``sensor/raw``).  The ratio to the bare subscriber of the
   samples is meaningful on a busy machine, the absolute shares only on an
   idle one.

Usage (re-run on an idle machine for absolute figures)::

    python tools/bench/bench_denoiser_service.py --repeat 3 --seconds 20
    python tools/bench/bench_denoiser_service.py --repeat 3 --seconds 20 --set feed=sample
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from eha.blocks import BlockBuilder
from eha.codec import decode_strict, encode
from eha.messages import DenoisedSample, SensorSample


def samples(n: int) -> list[SensorSample]:
    rng = np.random.default_rng(0)
    t = np.arange(n) * 1e-3
    p_a = 2e6 + 5e5 * np.sin(2 * np.pi * t) + 2e5 * rng.standard_normal(n)
    return [SensorSample(source="sim", seq=k, t=t[k], p_a=p_a[k], p_b=1e6, x=0.1 + 1e-3 * np.sin(t[k]), dt=1e-3)
            for k in range(n)]


def payloads(n: int) -> list[bytes]:
    return [encode(s) for s in samples(n)]


def one_block(rows: list[SensorSample]):
    builder = BlockBuilder(len(rows))
    (block,) = (b for s in rows for b in builder.add(s))
    return block


def in_process(n: int, repeat: int, block: int, feed: str = "sample", idle_s: float = 0.0) -> tuple[float, float]:
    """(service work, codec baseline) in microseconds per sample, ``block`` samples per call.

    ``feed = "block"``: the call's samples arrive as one ``sensor/block`` payload. ``idle_s``:
    the thread sleeps that long before each call, as the service's worker does between its
    wake-ups (the sleep is not counted; what the caches and the CPU lose meanwhile is).
    """
    from eha.services.denoiser.service import DenoiserService, DenoiserSettings

    class _Session:  # publish() goes here: counts only
        def declare_publisher(self, key, **options):
            return self

        def put(self, payload):
            pass

    data = payloads(n)
    rows = samples(n)
    calls = [[encode(one_block(rows[i:i + block]))] if feed == "block" else data[i:i + block]
             for i in range(200, n, block)]
    # warm-up: kernels and wavelet plans, the first 200 samples in the service's feed
    warm = [encode(one_block(rows[i:i + 100])) for i in (0, 100)] if feed == "block" else data[:200]
    best_work = best_base = float("inf")
    for _ in range(repeat):
        svc = DenoiserService(DenoiserSettings(feed=feed), _Session())
        svc._process(warm)
        work = 0.0
        for call in calls:
            if idle_s:
                time.sleep(idle_s)
            t0 = time.thread_time()
            svc._process(call)
            work += time.thread_time() - t0
        best_work = min(best_work, work / (n - 200))
        out = DenoisedSample(source="sim", seq=1, t=0.0, p_a=1.0, p_b=1.0, x=0.1, velocity=0.0,
                             acceleration=0.0, jerk=0.0, delay=96)
        t0 = time.thread_time()
        for p in data[200:]:
            m = decode_strict(SensorSample, p)
            encode(DenoisedSample(source=m.source, seq=m.seq, t=m.t, p_a=m.p_a, p_b=m.p_b, x=m.x,
                                  velocity=out.velocity, acceleration=0.0, jerk=0.0, delay=96))
        best_base = min(best_base, (time.thread_time() - t0) / (n - 200))
    return best_work * 1e6, best_base * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--skip-zenoh", action="store_true")
    parser.add_argument("--idle-ms", type=float, default=10.0, help="idle time before each call of the "
                        "idle in-process measurement [ms] (a block arrives every 10 ms)")
    parser.add_argument("--warmup", type=float, default=3.0, help="stream published before measuring [s]")
    parser.add_argument("--set", action="append", default=[], help="denoiser setting key=value")
    parser.add_argument("--bare-period", type=float, default=0.01, help="drain period of the bare subscriber [s]")
    args = parser.parse_args(argv)
    for feed, block in (("sample", 4), ("sample", 10), ("sample", 20), ("block", 10)):
        work, base = in_process(args.samples, args.repeat, block, feed)
        what = "one 10-row block" if feed == "block" else f"{block} samples"
        print(f"in process, {what} per call: {work:.1f} us/sample (pydantic codec baseline {base:.1f} us, "
              f"ratio {work / base:.2f}); at 1 kHz {work / 10:.1f} % of a core")
    hot = work  # the last line's calls, back to back
    work, _ = in_process(args.samples, args.repeat, 10, "block", args.idle_ms * 1e-3)
    print(f"in process, one 10-row block per call after {args.idle_ms:g} ms idle (as between the worker's "
          f"wake-ups): {work:.1f} us/sample, {work / hot:.2f}x the same calls back to back ({hot:.1f} us); "
          f"at 1 kHz {work / 10:.1f} % of a core")
    if not args.skip_zenoh:
        from bench_fault_detector import measure, report, schedule

        n = int((args.seconds + args.warmup) * 1000)
        plan = schedule(samples(n), "sensor_raw", 10)
        runs = [measure("denoiser", args.set, plan, 1000.0, args.warmup, args.bare_period)
                for _ in range(args.repeat)]
        report(f"denoiser {' '.join(args.set) or '(defaults: feed block)'}", runs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
