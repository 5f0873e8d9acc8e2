"""CPU and wake-ups of every thread of a running ``eha up``: where the 2 cores go.

Starts the quick start's rig (``eha up --timing realtime --no-live`` unless other
``eha up`` options follow ``--``), waits ``--after`` s into the run, and counts over
``--seconds`` s, per process and thread name, from ``/proc/<pid>/task/<tid>``:

* CPU, from ``schedstat`` (the scheduler's run time, ns: not tick-sampled);
* wake-ups, the voluntary context switches (a thread that slept and was woken);
* preemptions, the involuntary ones (a runnable thread that lost its core).

Wake-ups are a budget of their own where each costs much CPU by itself: the tool first
measures what one timed wake-up of a sleeping Python thread costs (on the project's 2-core
VM about 75 us). Then prints ``eha up``'s summary.

    python tools/up_census.py
    python tools/up_census.py --repeat 3 -- --timing realtime --no-live --compose none

Linux only. The run uses its own hub port and rig name, so it can run beside another
``eha up``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import threading
import time
import uuid
from collections import defaultdict
from pathlib import Path

from up_memory_curve import children, free_port, process_name

from eha.processes import spawn, stop_processes

SUMMARY_LINES = ("RMSE before", "RMSE after", "latched at", "DoF_set", "late commands", "missed periods",
                 "simulator behind", "sample -> command", "sequence gaps", "statuses not summarised")


def wakeup_cost_us(period_s: float = 0.004, count: int = 500) -> float:
    """CPU of one timed wake-up of a sleeping Python thread [us], measured here and now: the
    yardstick of the census (``threading.Event.wait(period_s)`` in a loop, the thread's CPU time)."""
    event = threading.Event()
    start = time.thread_time()
    for _ in range(count):
        event.wait(period_s)
    return (time.thread_time() - start) / count * 1e6


def thread_counters(pid: int) -> dict[tuple[int, str], tuple[int, int, int]]:
    """(tid, thread name) -> (run time ns, voluntary, involuntary switches) of ``pid``'s threads."""
    out = {}
    try:
        tids = os.listdir(f"/proc/{pid}/task")
    except OSError:
        return out
    for tid in tids:
        base = f"/proc/{pid}/task/{tid}"
        try:
            with open(f"{base}/comm") as fh:
                comm = fh.read().strip()
            with open(f"{base}/schedstat") as fh:
                run_ns = int(fh.read().split()[0])
            with open(f"{base}/status") as fh:
                fields = dict(line.split(":", 1) for line in fh if ":" in line)
        except OSError:  # the thread ended meanwhile
            continue
        out[(int(tid), comm)] = (run_ns, int(fields["voluntary_ctxt_switches"]),
                                 int(fields["nonvoluntary_ctxt_switches"]))
    return out


def census(root: int, seconds: float) -> dict[tuple[str, str], list[float]]:
    """(process, thread name) -> [CPU % of a core, wake-ups/s, preemptions/s] over ``seconds``."""
    pids = [root, *children(root)]
    names = {pid: process_name(pid) for pid in pids}
    before = {pid: thread_counters(pid) for pid in pids}
    time.sleep(seconds)
    rows: dict[tuple[str, str], list[float]] = defaultdict(lambda: [0.0, 0.0, 0.0])
    for pid in pids:
        for key, (run_ns, vol, inv) in thread_counters(pid).items():
            if key not in before[pid] or names[pid] is None:
                continue  # a thread born during the count has no start
            r0, v0, i0 = before[pid][key]
            row = rows[(names[pid], key[1])]
            row[0] += (run_ns - r0) / 1e9 / seconds * 100.0
            row[1] += (vol - v0) / seconds
            row[2] += (inv - i0) / seconds
    return rows


def print_census(rows: dict[tuple[str, str], list[float]]) -> None:
    print(f"  {'process':34s} {'thread':10s} {'CPU %':>7s} {'wake-ups/s':>11s} {'preempted/s':>12s}")
    total = [0.0, 0.0, 0.0]
    for (proc, thread), (cpu, wakes, pre) in sorted(rows.items(), key=lambda kv: -kv[1][0]):
        total = [t + x for t, x in zip(total, (cpu, wakes, pre))]
        if cpu >= 0.1 or wakes >= 20:
            print(f"  {proc:34s} {thread:10s} {cpu:7.2f} {wakes:11.0f} {pre:12.0f}")
    per_proc: dict[str, list[float]] = defaultdict(lambda: [0.0, 0.0])
    for (proc, _), (cpu, wakes, _) in rows.items():
        per_proc[proc][0] += cpu
        per_proc[proc][1] += wakes
    for proc, (cpu, wakes) in sorted(per_proc.items(), key=lambda kv: -kv[1][0]):
        print(f"  {proc:34s} {'(all)':10s} {cpu:7.2f} {wakes:11.0f}")
    print(f"  {'total':34s} {'':10s} {total[0]:7.2f} {total[1]:11.0f} {total[2]:12.0f}")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--after", type=float, default=35.0, help="seconds into the run before counting")
    parser.add_argument("--seconds", type=float, default=20.0, help="length of the count [s]")
    parser.add_argument("--repeat", type=int, default=1, help="runs, one after the other")
    parser.add_argument("up_args", nargs="*", help="eha up options (after --)")
    args = parser.parse_args()
    if not sys.platform.startswith("linux"):
        parser.error("Linux only: the counters come from /proc")
    up_args = args.up_args or ["--timing", "realtime", "--no-live"]
    print(f"one timed wake-up of a sleeping Python thread costs {wakeup_cost_us():.0f} us of CPU here "
          "(threading.Event.wait(0.004) in a loop)")
    for run in range(args.repeat):
        port, rig = free_port(), f"census{uuid.uuid4().hex[:6]}"
        cmd = [sys.executable, "-m", "eha.cli.main", "--hub", f"tcp/127.0.0.1:{port}", "--rig", rig, "up",
               *up_args]
        with tempfile.TemporaryDirectory(prefix="eha-census-") as tmp:
            log_path = Path(tmp) / "up.log"
            with open(log_path, "w") as log:
                up = spawn(cmd + ["--log-dir", str(Path(tmp) / "logs")], stdout=log, stderr=subprocess.STDOUT)
            try:
                time.sleep(args.after)
                rows = census(up.pid, args.seconds)
                up.wait(timeout=600)
            finally:
                stop_processes([up], timeout=30.0)
            output = log_path.read_text()
        print(f"run {run + 1}: eha up {' '.join(up_args)}, counted {args.seconds:g} s from {args.after:g} s; "
              f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
        print_census(rows)
        for line in output.splitlines():
            if line.strip().startswith(SUMMARY_LINES):
                print(f"  {line.strip()}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
