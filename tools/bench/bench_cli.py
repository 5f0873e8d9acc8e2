"""Benchmark: how long the ``eha`` command line takes to answer.

Runs each command ``--repeat`` times as a fresh process and prints the median
wall time and CPU time (user + system of the child), beside the baseline
measured in the same run: a bare ``python -c pass``. On a shared machine the
ratio to the baseline is the figure to compare; on an idle one the seconds.

* ``eha --version`` and ``eha --help`` (targets: 0.3 s);
* ``eha status`` against ``--hub``/``--rig`` when given (target: 1 s with the
  system up, e.g. beside ``eha --hub tcp/127.0.0.1:7450 --rig bench up``);
* ``eha status`` against a closed local port and against an address that
  drops packets: "cannot reach" (target: 3 s).

Usage::

    python tools/bench/bench_cli.py [--repeat 5] [--hub tcp/127.0.0.1:7450 --rig bench]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import time

EHA = [sys.executable, "-m", "eha.cli.main"]


def measure(argv: list[str], repeat: int) -> tuple[float, float, int]:
    """Median wall and CPU seconds of ``argv`` over ``repeat`` runs, and its last exit status."""
    walls, cpus, code = [], [], 0
    for _ in range(repeat):
        before = os.times()
        start = time.perf_counter()
        code = subprocess.run(argv, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL).returncode
        walls.append(time.perf_counter() - start)
        after = os.times()
        cpus.append(after.children_user - before.children_user + after.children_system - before.children_system)
    return statistics.median(walls), statistics.median(cpus), code


def closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--hub", help="endpoint of a running system for `eha status`")
    parser.add_argument("--rig", default="sim")
    args = parser.parse_args()
    cases = [("python -c pass (baseline)", [sys.executable, "-c", "pass"]),
             ("eha --version", EHA + ["--version"]),
             ("eha --help", EHA + ["--help"])]
    if args.hub:
        cases.append((f"eha status ({args.hub}, rig {args.rig})", EHA + ["--hub", args.hub, "--rig", args.rig, "status"]))
    cases.append(("eha status, closed port", EHA + ["--hub", f"tcp/127.0.0.1:{closed_port()}", "status"]))
    cases.append(("eha status, dropped packets", EHA + ["--hub", "tcp/10.255.255.1:7447", "status"]))
    print(f"load average {os.getloadavg()[0]:.1f}; median of {args.repeat} runs")
    base = None
    for name, argv in cases:
        wall, cpu, code = measure(argv, args.repeat)
        base = base or wall
        print(f"{name:45s} wall {wall:6.3f} s ({wall / base:5.1f}x baseline)  cpu {cpu:6.3f} s  exit {code}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
