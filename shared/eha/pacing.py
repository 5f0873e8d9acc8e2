"""Waiting for an absolute deadline of a periodic loop: plain sleep, sleep with a busy-wait tail, or ``timerfd``.

The actuator side (the simulator's real-time loop, the io-bridge's sampling
loop) keeps its period against absolute deadlines on :func:`time.perf_counter`
(``next_deadline += dt``), so the jitter of one wake-up never accumulates and a
loop that stalled longer than its slack restarts its schedule. What is left to
choose is *how* to wait for the deadline; this module holds the three ways
``tools/bench/bench_pacing.py`` compares:

``sleep``
    ``sleep(deadline - now)`` when that is positive: what both loops always
    did. The wake-up is as late as the kernel's timer slack and the scheduler
    make it (on an idle Linux PC some 50-100 µs).
``spin``
    sleep until ``deadline - spin_tail_s``, then busy-wait on
    :func:`time.perf_counter`. The busy tail hides the wake-up lateness when it
    is shorter than the tail, at the price of a core (and, in Python, of the
    interpreter: a spinning thread holds the GIL that a composed controller's
    thread needs) for ``spin_tail_s`` of every period.
``timerfd``
    Linux only: a ``timerfd`` on ``CLOCK_MONOTONIC`` armed one-shot at the
    absolute deadline (``TFD_TIMER_ABSTIME``), then a blocking ``read``. One
    shot per period rather than a periodic interval, because the caller owns
    the schedule: it restarts it after a stall and may skip a wait entirely when
    it is already late, which a periodic kernel timer would not follow. Python
    3.11 has no ``os.timerfd_create``, so libc is called through :mod:`ctypes`.
    On Linux :func:`time.perf_counter` *is* ``clock_gettime(CLOCK_MONOTONIC)``
    (``time.get_clock_info("perf_counter").implementation``; checked when the
    pacer is built), so a perf_counter deadline is a valid timerfd expiry.

Every method returns at once for a deadline that has passed, and with the
default ``sleep`` (:func:`time.sleep`) none returns before the deadline.
"""

from __future__ import annotations

import ctypes
import math
import os
import sys
import time
from collections.abc import Callable
from typing import Literal, get_args

from pydantic import BaseModel, Field

Method = Literal["sleep", "spin", "timerfd"]
METHODS: tuple[str, ...] = get_args(Method)
#: Longest busy-wait tail a pacer accepts [s]: half a period at 1 kHz is already half a core.
MAX_SPIN_TAIL_S = 5e-4

_TFD_TIMER_ABSTIME = 1
_TFD_CLOEXEC = os.O_CLOEXEC  # the kernel defines TFD_CLOEXEC as O_CLOEXEC


class PacingSettings(BaseModel):
    """The pacing settings of a loop that keeps absolute deadlines (the simulator's, the io-bridge's)."""

    pacing: Method = Field(default="sleep", description="how the loop waits for its deadline (eha.pacing; "
                           "docs/architecture.md, 'Pacing of the actuator side')")
    spin_tail_s: float = Field(default=1e-4, ge=0, le=MAX_SPIN_TAIL_S,
                               description="pacing=spin: the busy-waited end of each wait [s]")


class Pacer:
    """Wait until absolute :func:`time.perf_counter` deadlines by one method.

    Parameters
    ----------
    method : {"sleep", "spin", "timerfd"}
        How to wait (module docstring).
    spin_tail_s : float
        ``spin`` only: the last part of the wait that is busy [s], in
        ``[0, MAX_SPIN_TAIL_S]``. With 0, ``spin`` makes exactly the call
        ``sleep`` makes (then finds the deadline passed).
    sleep : callable, optional
        What sleeps for a duration in ``sleep`` and in the coarse part of
        ``spin`` (default :func:`time.sleep`). The io-bridge passes its stop
        event's ``wait``, so a stop request ends the wait: a return value of
        True (``Event.wait`` once the event is set) ends the wait at once, in
        ``spin`` too. Another early return is made up by spinning (``spin``),
        or returned as it is (``sleep``, as the loops always did).
    clock : callable, optional
        The clock of the deadlines (default :func:`time.perf_counter`); a
        different one is for tests of ``sleep`` and ``spin`` only: ``timerfd``
        requires perf_counter, since the kernel timer runs on CLOCK_MONOTONIC.

    Raises
    ------
    ValueError
        Unknown method, or a tail outside ``[0, MAX_SPIN_TAIL_S]``.
    RuntimeError
        ``timerfd`` off Linux, without libc's ``timerfd_create``, with a
        perf_counter that is not CLOCK_MONOTONIC, or with another clock.
    OSError
        ``timerfd_create`` failed (e.g. out of file descriptors).

    Notes
    -----
    Not thread-safe: one loop thread waits on one pacer. ``timerfd`` holds a file
    descriptor until :meth:`close` (or the end of a ``with`` block); close it from
    the thread that waits, never while a wait is in progress.
    """

    def __init__(self, method: Method = "sleep", spin_tail_s: float = 1e-4,
                 sleep: Callable[[float], object] = time.sleep,
                 clock: Callable[[], float] = time.perf_counter) -> None:
        if method not in METHODS:
            raise ValueError(f"unknown pacing method {method!r}: one of {', '.join(METHODS)}")
        if not (0.0 <= spin_tail_s <= MAX_SPIN_TAIL_S):  # also rejects NaN
            raise ValueError(f"spin_tail_s must be in [0, {MAX_SPIN_TAIL_S:g}] s, got {spin_tail_s!r}")
        self.method = method
        self.spin_tail_s = float(spin_tail_s)
        self._sleep = sleep
        self._clock = clock
        self.fd: int | None = None
        if method == "timerfd":
            self._open_timerfd()

    # -- timerfd ----------------------------------------------------------------
    def _open_timerfd(self) -> None:
        if not sys.platform.startswith("linux"):
            raise RuntimeError(f"pacing 'timerfd' needs Linux (this is {sys.platform}); use 'sleep' or 'spin'")
        if self._clock is not time.perf_counter:
            raise RuntimeError("pacing 'timerfd' waits on CLOCK_MONOTONIC: its deadlines must be time.perf_counter()")
        implementation = time.get_clock_info("perf_counter").implementation
        if "CLOCK_MONOTONIC" not in implementation or "RAW" in implementation:
            raise RuntimeError(f"time.perf_counter is {implementation}, not CLOCK_MONOTONIC: "
                               "its deadlines cannot arm a timerfd")
        class Timespec(ctypes.Structure):
            # time_t and long are both C long on the Linux ABIs Python's default build uses.
            _fields_ = [("tv_sec", ctypes.c_long), ("tv_nsec", ctypes.c_long)]

        class Itimerspec(ctypes.Structure):
            _fields_ = [("it_interval", Timespec), ("it_value", Timespec)]

        libc = ctypes.CDLL(None, use_errno=True)
        try:
            create, settime = libc.timerfd_create, libc.timerfd_settime
        except AttributeError as exc:
            raise RuntimeError("this libc has no timerfd_create/timerfd_settime: use 'sleep' or 'spin'") from exc
        create.argtypes, create.restype = [ctypes.c_int, ctypes.c_int], ctypes.c_int
        settime.argtypes = [ctypes.c_int, ctypes.c_int, ctypes.POINTER(Itimerspec), ctypes.POINTER(Itimerspec)]
        settime.restype = ctypes.c_int
        fd = create(time.CLOCK_MONOTONIC, _TFD_CLOEXEC)
        if fd < 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_create: {os.strerror(err)}")
        self.fd = fd
        self._settime = settime
        self._spec = Itimerspec()  # it_interval stays zero: one shot per wait
        self._spec_ref = ctypes.byref(self._spec)

    def _arm(self, deadline: float) -> None:
        # Rounded up to the nanosecond: the timer never fires before the deadline.
        ns = math.ceil(deadline * 1e9)
        sec, nsec = divmod(ns, 1_000_000_000)
        self._spec.it_value.tv_sec = sec
        self._spec.it_value.tv_nsec = nsec
        if self._settime(self.fd, _TFD_TIMER_ABSTIME, self._spec_ref, None) != 0:
            err = ctypes.get_errno()
            raise OSError(err, f"timerfd_settime: {os.strerror(err)}")

    # -- waiting ----------------------------------------------------------------
    def wait_until(self, deadline: float, now: float | None = None) -> None:
        """Return at ``deadline`` (a clock value) or as soon after as the method manages.

        Parameters
        ----------
        deadline : float
            Absolute time on the pacer's clock [s].
        now : float, optional
            The clock as the caller just read it (saves a read; ``sleep`` then
            sleeps exactly ``deadline - now``, as the loops did before pacers).
        """
        if now is None:
            now = self._clock()
        delay = deadline - now
        if delay <= 0:
            return
        if self.method == "sleep":
            self._sleep(delay)
        elif self.method == "spin":
            coarse = delay - self.spin_tail_s
            if coarse > 0 and self._sleep(coarse) is True:
                return  # stopped: spinning out a long period would only delay the stop
            clock = self._clock
            while clock() < deadline:
                pass
        else:
            if self.fd is None:
                raise ValueError("wait on a closed timerfd pacer")
            # A float perf_counter read may fall an ulp short of the ns the timer fired at:
            # re-arm (it then fires at once) until the clock agrees the deadline has passed.
            while True:
                self._arm(deadline)
                os.read(self.fd, 8)  # the expiry count; blocks until the deadline
                if self._clock() >= deadline:
                    return

    def close(self) -> None:
        """Release the timerfd (idempotent; nothing to release for ``sleep`` and ``spin``)."""
        fd, self.fd = self.fd, None
        if fd is not None:
            os.close(fd)

    def __enter__(self) -> Pacer:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def __repr__(self) -> str:
        tail = f", spin_tail_s={self.spin_tail_s:g}" if self.method == "spin" else ""
        return f"Pacer({self.method!r}{tail})"
