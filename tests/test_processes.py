"""Children started with eha.processes.spawn end when their parent ends, however it ends."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from eha.processes import EXIT_GRACE_S, spawn

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="reads /proc")

# The middle process spawns CHILD, prints its pid and waits to be killed.
MIDDLE = """
import sys, time
from eha.processes import spawn
child = spawn([sys.executable, "-c", sys.argv[1], *sys.argv[2:]])
print(child.pid, flush=True)
time.sleep(600)
"""
# A child that must stay alive until its parent dies.
SLEEPER = "import eha, time; print('bound', flush=True); time.sleep(600)"
# A child that ignores SIGTERM (a shutdown that hangs): the watch thread still ends it.
STUBBORN = ("import signal, eha, time; signal.signal(signal.SIGTERM, signal.SIG_IGN); "
            "print('bound', flush=True); time.sleep(600)")
# A child whose parent is gone before it binds to it (the start-up race): it must not get past `import eha`.
LATE = "import sys, time; time.sleep(1.0); import eha; open(sys.argv[1], 'w').close(); time.sleep(600)"


def _running(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def _wait_gone(pid: int, timeout: float) -> float:
    start = time.monotonic()
    while _running(pid):
        if time.monotonic() - start > timeout:
            os.kill(pid, signal.SIGKILL)
            pytest.fail(f"child {pid} still alive {timeout} s after its parent was killed")
        time.sleep(0.02)
    return time.monotonic() - start


@pytest.fixture
def middle():
    """Start the middle process with a child program; the test kills it; its pipe is closed after."""
    procs: list[subprocess.Popen] = []

    def start(*child_argv: str) -> tuple[subprocess.Popen, int]:
        proc = spawn([sys.executable, "-c", MIDDLE, *child_argv], stdout=subprocess.PIPE)
        procs.append(proc)
        return proc, int(proc.stdout.readline())

    yield start
    for proc in procs:
        proc.kill()
        proc.wait()
        proc.stdout.close()


@pytest.mark.parametrize("child", [SLEEPER, STUBBORN], ids=["default", "ignores-sigterm"])
def test_child_dies_with_a_sigkilled_parent(middle, child):
    middle, pid = middle(child)
    assert middle.stdout.readline().strip() == b"bound"  # the child shares the middle's stdout
    assert _running(pid)
    middle.kill()
    middle.wait()
    _wait_gone(pid, timeout=EXIT_GRACE_S + 1.0)


def test_child_whose_parent_died_during_its_start_up_exits(middle, tmp_path):
    marker = tmp_path / "reached"
    middle, pid = middle(LATE, str(marker))
    middle.kill()
    middle.wait()
    _wait_gone(pid, timeout=30.0)
    assert not marker.exists()
