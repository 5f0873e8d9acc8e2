"""Pacing of the actuator side's 1 kHz loop: sleep, sleep + busy-wait tail, timerfd (wake-up lateness and CPU).

    python tools/bench/bench_pacing.py [--seconds 10] [--rounds 2] [--rate 1000] [--work-us 100]
                                       [--tails 50e-6 100e-6 200e-6] [--burners N] [--thread-work-us US]
                                       [--sleep-slack-ns NS]

The loop is the simulator's and the io-bridge's (:mod:`eha.pacing`): per period
some work, then ``next_deadline += dt`` and a wait for that absolute
:func:`time.perf_counter` deadline (the schedule restarts after a stall longer
than 50 ms, as in the services); only the wait differs between the methods:

* ``sleep``: ``time.sleep(deadline - now)``, what the services do by default;
* ``spin`` per ``--tails`` value: sleep until ``deadline - tail``, then busy-wait;
* ``timerfd``: a CLOCK_MONOTONIC timerfd armed one-shot at the deadline, a blocking read;
* with ``--sleep-slack-ns NS``, also ``sleep`` with the loop thread's timer slack
  (``PR_SET_TIMERSLACK``, 50 µs by default for a normal thread; the kernel may
  defer a sleeper's wake-up by that much; the timerfd's wake-ups here did not move
  with it) set to NS for its slices.

``--work-us`` of CPU work per period (a calibrated busy loop, default 100 µs)
stand in for the plant step and the publishing. ``--burners N`` starts N
``python -c "while True: pass"`` processes for the run (the other services of
a 2-core machine); they are stopped on any exit and die with this process
(:func:`eha.processes.spawn`). ``--thread-work-us US`` adds a second thread in the
process, released after each period's work and doing US µs of CPU work, as a
composed controller's thread answers the sample: its release → done time shows
what a busy-wait holding the interpreter costs it.

Each method runs ``--seconds`` in all, in ``--rounds`` interleaved slices (each
round's order rotated by one), so a drifting machine load hits all methods alike. Printed per method: the wake-up
lateness after the deadline (p50 / p99 / p99.9 µs; a period whose work already
ran past the deadline counts with its lateness, without a wait), the share of
periods woken more than 100 µs and 500 µs late, the schedule restarts, the
process CPU (``time.process_time`` over wall time, % of one core, the work
included) and the ratios of the lateness p99 and the CPU to the ``sleep`` row
of the same run — on a shared machine the ratios are the figure that carries over.
"""

from __future__ import annotations

import argparse
import ctypes
import os
import signal
import subprocess
import sys
import threading
import time

import numpy as np

from eha.processes import spawn, stop_processes

OVERRUN_SLACK_S = 0.05  # the services' default overrun_slack_s
_PR_SET_TIMERSLACK, _PR_GET_TIMERSLACK = 29, 30


def start_burners(n: int) -> list[subprocess.Popen]:
    # ``import eha`` binds each burner's life to this process (eha.processes.spawn)
    return [spawn([sys.executable, "-c", "import eha\nwhile True: pass"]) for _ in range(n)]


def _spin_iterations(n: int) -> None:
    for _ in range(n):
        pass


def calibrate(us: float) -> int:
    """Iterations of :func:`_spin_iterations` that take ``us`` µs of CPU (best of several: noisy cores)."""
    if us <= 0:
        return 0
    n = 100_000
    best = min(_timed(n) for _ in range(7))
    return max(1, int(n * us * 1e-6 / best))


def _timed(n: int) -> float:
    t0 = time.perf_counter()
    _spin_iterations(n)
    return time.perf_counter() - t0


class Companion:
    """A second thread released once per period that does fixed CPU work (a composed controller)."""

    def __init__(self, iterations: int) -> None:
        self.iterations = iterations
        self._go = threading.Condition()
        self._released = 0.0
        self._pending = False
        self._stop = False
        self.done_after: list[float] = []
        self.recording = False
        self.thread = threading.Thread(target=self._work, name="bench:companion", daemon=True)
        self.thread.start()

    def release(self) -> None:
        with self._go:
            self._released = time.perf_counter()
            self._pending = True
            self._go.notify()

    def _work(self) -> None:
        while True:
            with self._go:
                self._go.wait_for(lambda: self._pending or self._stop)
                if self._stop:
                    return
                self._pending = False
                released = self._released
            _spin_iterations(self.iterations)
            if self.recording:
                self.done_after.append(time.perf_counter() - released)

    def stop(self) -> None:
        with self._go:
            self._stop = True
            self._go.notify()
        self.thread.join(2.0)


def run_slice(pacer, seconds: float, rate: float, work: int, companion: Companion | None,
              slack_ns: int | None = None) -> dict:
    """One slice of the loop on ``pacer``: lateness per period [s], CPU and wall time, restarts."""
    if slack_ns is not None:
        libc = ctypes.CDLL(None, use_errno=True)
        previous = libc.prctl(_PR_GET_TIMERSLACK, 0, 0, 0, 0)
        libc.prctl(_PR_SET_TIMERSLACK, slack_ns, 0, 0, 0)
        try:
            return run_slice(pacer, seconds, rate, work, companion)
        finally:
            libc.prctl(_PR_SET_TIMERSLACK, previous, 0, 0, 0)
    dt = 1.0 / rate
    n = round(seconds * rate)
    late = np.empty(n)
    restarts = 0
    if companion is not None:
        companion.done_after = []
        companion.recording = True
    cpu0, wall0 = time.process_time(), time.perf_counter()
    next_deadline = wall0
    for i in range(n):
        _spin_iterations(work)
        if companion is not None:
            companion.release()
        next_deadline += dt
        now = time.perf_counter()
        pacer.wait_until(next_deadline, now)
        late[i] = time.perf_counter() - next_deadline
        if now - next_deadline > OVERRUN_SLACK_S:
            restarts += 1
            next_deadline = time.perf_counter()
    cpu, wall = time.process_time() - cpu0, time.perf_counter() - wall0
    done = []
    if companion is not None:
        companion.recording = False
        done = companion.done_after
    return {"late": late, "cpu": cpu, "wall": wall, "restarts": restarts, "done": done}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="loop time per method, all rounds together")
    parser.add_argument("--rounds", type=int, default=2, help="interleaved slices per method")
    parser.add_argument("--rate", type=float, default=1000.0, help="loop rate [Hz]")
    parser.add_argument("--work-us", type=float, default=100.0, help="CPU work per period [µs]")
    parser.add_argument("--tails", type=float, nargs="*", default=[50e-6, 100e-6, 200e-6],
                        help="busy-wait tails of the spin method [s]")
    parser.add_argument("--burners", type=int, default=0, help="busy processes beside the loop")
    parser.add_argument("--thread-work-us", type=float, default=0.0,
                        help="a second thread's CPU work per period [µs] (0: no second thread)")
    parser.add_argument("--no-timerfd", action="store_true", help="leave the timerfd method out")
    parser.add_argument("--sleep-slack-ns", type=int, default=None,
                        help="add a sleep row with the loop thread's timer slack set to this [ns] (Linux)")
    args = parser.parse_args(argv)

    from eha.pacing import Pacer
    from eha.service import GIL_SWITCH_INTERVAL_S

    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)  # as every service process does
    # SIGTERM ends the bench through the finally blocks (burners killed), as Ctrl-C does.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    methods: list[tuple[str, str, float, int | None]] = [("sleep", "sleep", 0.0, None)]
    if args.sleep_slack_ns is not None and sys.platform.startswith("linux"):
        methods.append((f"sleep slack {args.sleep_slack_ns}ns", "sleep", 0.0, args.sleep_slack_ns))
    methods += [(f"spin {tail * 1e6:g} µs", "spin", tail, None) for tail in args.tails]
    if not args.no_timerfd and sys.platform.startswith("linux"):
        methods.append(("timerfd", "timerfd", 0.0, None))
    work = calibrate(args.work_us)
    companion_work = calibrate(args.thread_work_us)
    load0 = os.getloadavg()
    results: dict[str, list[dict]] = {label: [] for label, *_ in methods}
    burners = start_burners(args.burners)
    companion = None
    try:
        companion = Companion(companion_work) if args.thread_work_us > 0 else None
        pacers = {label: Pacer(method, tail) for label, method, tail, _ in methods}
        try:
            for r in range(args.rounds):
                # Each round starts one method later: no method is always the one after the baseline.
                for label, _, _, slack_ns in methods[r % len(methods):] + methods[:r % len(methods)]:
                    results[label].append(run_slice(pacers[label], args.seconds / args.rounds, args.rate, work,
                                                    companion, slack_ns))
        finally:
            for pacer in pacers.values():
                pacer.close()
    finally:
        if companion is not None:
            companion.stop()
        stop_processes(burners, timeout=2.0)
    load1 = os.getloadavg()

    print(f"{args.rate:g} Hz, {args.work_us:g} µs work/period, {args.burners} burners, "
          f"{args.seconds:g} s per method in {args.rounds} rounds"
          + (f", second thread {args.thread_work_us:g} µs/period" if args.thread_work_us > 0 else "")
          + f"; perf_counter = {time.get_clock_info('perf_counter').implementation}; "
          f"load average {load0[0]:.2f} before, {load1[0]:.2f} after; {os.cpu_count()} CPUs")
    header = (f"{'method':18s} {'periods':>8} {'p50 µs':>8} {'p99 µs':>8} {'p99.9 µs':>9} {'>100µs %':>9} "
              f"{'>500µs %':>9} {'restarts':>8} {'CPU %':>6} {'p99/sleep':>9} {'CPU/sleep':>9}")
    if companion is not None:
        header += f" {'thread p50/p99 µs':>18}"
    print(header)
    base_p99 = base_cpu = None
    for label, *_ in methods:
        late = np.concatenate([r["late"] for r in results[label]]) * 1e6
        cpu = sum(r["cpu"] for r in results[label]) / sum(r["wall"] for r in results[label]) * 100
        p50, p99, p999 = np.quantile(late, (0.5, 0.99, 0.999))
        if base_p99 is None:
            base_p99, base_cpu = p99, cpu
        line = (f"{label:18s} {late.size:8d} {p50:8.1f} {p99:8.1f} {p999:9.1f} {100 * np.mean(late > 100):9.2f} "
                f"{100 * np.mean(late > 500):9.3f} {sum(r['restarts'] for r in results[label]):8d} {cpu:6.1f} "
                f"{p99 / base_p99:9.2f} {cpu / base_cpu:9.2f}")
        if companion is not None:
            done = np.concatenate([r["done"] for r in results[label]]) * 1e6
            line += f" {np.quantile(done, 0.5):8.0f} / {np.quantile(done, 0.99):7.0f}"
        print(line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
