"""Zenoh's runtime threads as the services get them (eha.zenoh_config.ZENOH_RUNTIME)."""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap

import pytest

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"), reason="thread names from /proc")

# Two linked sessions in a fresh process (Zenoh reads ZENOH_RUNTIME once, when it first needs a
# runtime): prints the names of the process's RX threads.
PROBE = textwrap.dedent("""
    import os, socket, time
    import zenoh
    from eha.zenoh_config import ZenohSettings, to_zenoh_config
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    a = zenoh.open(to_zenoh_config(ZenohSettings(listen=[f"tcp/127.0.0.1:{port}"], connect=[])))
    b = zenoh.open(to_zenoh_config(ZenohSettings(connect=[f"tcp/127.0.0.1:{port}"])))
    got = []
    sub = a.declare_subscriber("probe/x", lambda sample: got.append(1))
    deadline = time.monotonic() + 10
    while not got and time.monotonic() < deadline:  # a sample has crossed the link: RX is running
        b.put("probe/x", b"1")
        time.sleep(0.05)
    names = sorted(open(f"/proc/self/task/{t}/comm").read().strip() for t in os.listdir("/proc/self/task"))
    print(" ".join(n for n in names if n.startswith("rx-")))
    b.close(); a.close()
""")


def rx_threads(env_runtime: str | None) -> list[str]:
    env = {k: v for k, v in os.environ.items() if k != "ZENOH_RUNTIME"}
    if env_runtime is not None:
        env["ZENOH_RUNTIME"] = env_runtime
    out = subprocess.run([sys.executable, "-c", PROBE], capture_output=True, text=True, timeout=60, env=env,
                         check=True)
    return out.stdout.split()


def test_a_process_gets_one_rx_thread():
    assert rx_threads(None) == ["rx-0"]  # Zenoh's own default is two


def test_the_users_zenoh_runtime_wins():
    assert rx_threads("(rx: (worker_threads: 3))") == ["rx-0", "rx-1", "rx-2"]
