"""Service processes started by ``eha up``, the tests and the benchmarks: they die with their parent.

:func:`spawn` starts a child with ``EHA_PARENT_PID`` in its environment; the
child's first import of :mod:`eha` calls :func:`die_with_parent`, which

* asks the Linux kernel for SIGTERM when the parent dies (``prctl(PR_SET_PDEATHSIG)``),
* compares ``getppid()`` with the parent's pid right after, so a parent that
  died before the request (during the child's interpreter start-up) is noticed,
* and starts a watch thread that polls the parent pid (every platform; it also
  covers a kernel that refused the request) and ends the process within
  :data:`EXIT_GRACE_S` of SIGTERM should its shutdown hang.

A service handles SIGTERM by releasing its outputs and closing, exactly as
when ``eha up`` stops it. So a SIGKILLed ``eha up`` leaves no orphans.

Linux sends the parent-death signal when the *thread* that forked the child
ends: spawn from a thread that outlives the child (the main thread).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterable, Sequence
from typing import IO, Any

PARENT_ENV = "EHA_PARENT_PID"
#: Seconds a child whose parent died may take to shut down cleanly before it is ended.
EXIT_GRACE_S = 1.0
#: Exit status of a child that found its parent gone.
ORPHAN_EXIT = 75
_PR_SET_PDEATHSIG = 1
_WATCH_PERIOD_S = 0.2


def spawn(args: Sequence[str], stdout: IO[Any] | int | None = None, **popen: Any) -> subprocess.Popen:
    """``subprocess.Popen(args)`` for a child that ends when this process ends (see module doc)."""
    env = dict(popen.pop("env", None) or os.environ)
    env[PARENT_ENV] = str(os.getpid())
    popen.setdefault("stdin", subprocess.DEVNULL)
    if stdout is not None:
        popen.setdefault("stderr", subprocess.STDOUT)
    return subprocess.Popen(list(args), stdout=stdout, env=env, **popen)


def _request_parent_death_signal() -> None:
    if not sys.platform.startswith("linux"):
        return
    import ctypes

    try:
        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, int(signal.SIGTERM), 0, 0, 0)
    except (OSError, AttributeError):  # no libc prctl (e.g. musl quirks): the watch thread remains
        pass


def die_with_parent() -> None:
    """Bind this process's life to the parent named in ``EHA_PARENT_PID`` (no-op without it).

    The variable is removed, so this process's own children are bound to it,
    not to its parent.
    """
    value = os.environ.pop(PARENT_ENV, "")
    if not value.isdigit():
        return
    parent = int(value)
    _request_parent_death_signal()
    if os.getppid() != parent:  # died before the kernel knew to tell us
        os._exit(ORPHAN_EXIT)

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(_WATCH_PERIOD_S)
        os.kill(os.getpid(), signal.SIGTERM)
        time.sleep(EXIT_GRACE_S)
        os._exit(ORPHAN_EXIT)

    threading.Thread(target=watch, name="eha:parent-watch", daemon=True).start()


def stop_processes(procs: Iterable[subprocess.Popen], timeout: float = 10.0) -> None:
    """SIGTERM every running process (they release outputs and exit), then kill what is left at ``timeout``."""
    procs = list(procs)
    for proc in procs:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    deadline = time.monotonic() + timeout
    for proc in procs:
        try:
            proc.wait(max(0.1, deadline - time.monotonic()))
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def cpu_seconds(pid: int) -> float | None:
    """User + system CPU seconds a process has used so far (Linux ``/proc``); None where unavailable."""
    try:
        with open(f"/proc/{pid}/stat") as fh:
            # the command name in parentheses may hold spaces; the fields after it are fixed
            fields = fh.read().rsplit(")", 1)[1].split()
        return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")
    except (OSError, IndexError, ValueError):
        return None
