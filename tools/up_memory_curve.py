"""Memory curve of a long ``eha up``: RSS of ``eha up`` and of each service it started, over time.

Runs the quick start's rig (``eha up --no-live``) with the default profile
repeated until the run lasts about ``--minutes``, and samples ``VmRSS`` and the
thread count of ``eha up`` and of every child process every ``--every`` s from
``/proc``. Prints the curve, then per process the first/max/last RSS and the
growth over the second half of the run (a least-squares slope, MB per 10 min):
the first minutes include imports, JIT-free warm-up and allocator growth; a
leak shows as a slope that does not fall to ~0 in the second half.

    python tools/up_memory_curve.py --minutes 60 --json up_memory.json

Linux only (``/proc``). The run uses its own hub port and rig name, so it can
run beside another ``eha up``.
"""

from __future__ import annotations

import argparse
import json
import os
import socket
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from eha.control.catalog import resolve_profile
from eha.processes import spawn, stop_processes


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def process_name(pid: int) -> str | None:
    """What ``eha up`` started as ``pid``: its services (``python -m eha.compose <name>[+<name>...]``),
    or ``eha-up`` for ``eha up`` itself; None if it is gone."""
    try:
        with open(f"/proc/{pid}/cmdline", "rb") as fh:
            argv = fh.read().split(b"\0")
    except OSError:
        return None
    return argv[argv.index(b"eha.compose") + 1].decode() if b"eha.compose" in argv[:-1] else "eha-up"


def proc_figures(pid: int) -> tuple[str, int, float] | None:
    """(name, threads, RSS in MB) of a live process, None if it is gone."""
    try:
        with open(f"/proc/{pid}/status") as fh:
            fields = dict(line.split(":", 1) for line in fh if ":" in line)
    except OSError:
        return None
    name = process_name(pid)
    if "VmRSS" not in fields or name is None:  # exiting (a zombie holds no memory)
        return None
    return name, int(fields["Threads"]), int(fields["VmRSS"].split()[0]) / 1024.0


def children(pid: int) -> list[int]:
    try:
        with open(f"/proc/{pid}/task/{pid}/children") as fh:
            return [int(c) for c in fh.read().split()]
    except OSError:
        return []


def slope_mb_per_10min(t_s: list[float], rss: list[float]) -> float:
    """Least-squares growth of the second half of the samples [MB per 10 min] (nan below 3 samples)."""
    half = len(t_s) // 2
    t, r = np.asarray(t_s[half:]), np.asarray(rss[half:])
    if len(t) < 3 or np.ptp(t) == 0:
        return float("nan")
    return float(np.polyfit(t, r, 1)[0] * 600.0)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--minutes", type=float, default=60.0, help="run length [min] (whole profile repeats)")
    parser.add_argument("--every", type=float, default=30.0, help="sampling period [s]")
    parser.add_argument("--profile", default="dig-and-dump", help="profile to repeat")
    parser.add_argument("--json", type=Path, help="also write the curve and figures here")
    args = parser.parse_args()

    repeats = max(1, round(args.minutes * 60.0 / resolve_profile(args.profile).duration))
    port, rig = free_port(), f"mem{uuid.uuid4().hex[:6]}"
    cmd = [sys.executable, "-m", "eha.cli.main", "--hub", f"tcp/127.0.0.1:{port}", "--rig", rig, "up",
           "--no-live", "--profile", f"{args.profile}*{repeats}"]
    curve: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="eha-upmem-") as tmp:
        log_path = Path(tmp) / "up.log"
        with open(log_path, "w") as log:
            up = spawn(cmd + ["--log-dir", str(Path(tmp) / "logs")], stdout=log, stderr=subprocess.STDOUT,
                       stdin=subprocess.DEVNULL)
        print(f"eha up (pid {up.pid}): {args.profile}*{repeats} on rig {rig}, port {port}; a sample every "
              f"{args.every:g} s", flush=True)
        start = time.monotonic()
        try:
            while up.poll() is None:
                t = time.monotonic() - start
                row: dict = {"t_s": round(t, 1)}
                for pid in [up.pid, *children(up.pid)]:
                    fig = proc_figures(pid)
                    if fig is not None:
                        row[fig[0]] = {"threads": fig[1], "rss_mb": round(fig[2], 1)}
                curve.append(row)
                print(f"{t:7.0f} s  " + "  ".join(f"{n} {v['rss_mb']:.1f} MB/{v['threads']}"
                                                 for n, v in row.items() if n != "t_s"), flush=True)
                deadline = time.monotonic() + args.every
                while up.poll() is None and time.monotonic() < deadline:
                    time.sleep(0.5)
        finally:
            stop_processes([up], timeout=30.0)
        summary = log_path.read_text()
    print("\n--- eha up's output ---\n" + summary.strip())
    names = sorted({n for row in curve for n in row if n != "t_s"}, key=lambda n: (n != "eha-up", n))
    figures = {}
    print(f"\n{'process':28s} {'RSS first':>9s} {'max':>7s} {'last':>7s}  {'2nd-half growth':>16s}  threads first/max/last")
    for n in names:
        rows = [(row["t_s"], row[n]) for row in curve if n in row]
        ts, rss, th = [r[0] for r in rows], [r[1]["rss_mb"] for r in rows], [r[1]["threads"] for r in rows]
        figures[n] = {"rss_first_mb": rss[0], "rss_max_mb": max(rss), "rss_last_mb": rss[-1],
                      "growth_2nd_half_mb_per_10min": slope_mb_per_10min(ts, rss),
                      "threads": [th[0], max(th), th[-1]], "samples": len(rows)}
        f = figures[n]
        print(f"{n:28s} {f['rss_first_mb']:9.1f} {f['rss_max_mb']:7.1f} {f['rss_last_mb']:7.1f}  "
              f"{f['growth_2nd_half_mb_per_10min']:+10.2f} MB/10 min  {th[0]}/{max(th)}/{th[-1]}")
    print(f"exit code of eha up: {up.returncode}; wall time {time.monotonic() - start:.0f} s; "
          f"load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}")
    if args.json:
        args.json.write_text(json.dumps({"command": cmd, "curve": curve, "figures": figures,
                                         "exit_code": up.returncode, "output": summary}, indent=1))
    return 0 if up.returncode == 0 else 1


if __name__ == "__main__":
    raise SystemExit(main())
