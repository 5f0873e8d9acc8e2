"""Log a running rig's fault statuses and latch changes, one line each, to stdout.

    python tools/log_fault_status.py [--connect tcp/127.0.0.1:7447] [--rig sim] [--seconds 140]

Start it, then ``eha up --timing realtime --no-live`` in another shell (it waits for the
hub). Every ``fault/dof`` status gives a line ``F t detected decidable dof fault_type
reason``; every change of the controller's latch gives ``C t latched dof_set``. This is
how the late latches of the realtime quick start were analysed (``docs/architecture.md``,
"Timing"): the fault window's decidable stretches, and when the leak was first indicated.
"""

from __future__ import annotations

import argparse
import contextlib
import sys
import threading
import time


def main(argv=None) -> int:
    from eha.client import Unreachable, open_client
    from eha.keys import Keys
    from eha.zenoh_config import ZenohSettings

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--connect", default="tcp/127.0.0.1:7447")
    ap.add_argument("--rig", default="sim")
    ap.add_argument("--seconds", type=float, default=140.0, help="how long to log")
    a = ap.parse_args(argv)
    keys = Keys(rig=a.rig)
    settings = ZenohSettings(rig=a.rig, connect=[a.connect])
    with contextlib.ExitStack() as stack:
        give_up = time.monotonic() + 60.0
        while True:
            try:
                session = stack.enter_context(open_client(settings))
                break
            except Unreachable:
                if time.monotonic() > give_up:
                    print(f"no hub at {a.connect} within 60 s", file=sys.stderr)
                    return 1
                time.sleep(0.5)
        log(session, keys, a.seconds)
    return 0


def log(session, keys, seconds: float) -> None:
    """Print the rig's fault statuses and latch changes for ``seconds``."""
    from eha.codec import Decoder
    from eha.messages import ControlStatus, FaultStatus

    decoder = Decoder()
    lock = threading.Lock()  # one line at a time from Zenoh's callback threads
    latched = [None]

    def on_fault(sample) -> None:
        m = decoder.decode(keys.fault_dof, FaultStatus, sample.payload.to_bytes())
        if m is not None:
            with lock:
                print(f"F {m.t:.3f} {int(m.detected)} {int(m.decidable)} {m.dof:.3f} {m.fault_type} {m.reason}",
                      flush=True)

    def on_control(sample) -> None:
        m = decoder.decode(keys.control_status, ControlStatus, sample.payload.to_bytes())
        if m is not None and m.latched != latched[0]:
            with lock:
                latched[0] = m.latched
                print(f"C {m.t:.3f} latched={m.latched} dof_set={m.dof_set:.4f}", flush=True)

    subs = [session.declare_subscriber(keys.fault_dof, on_fault),
            session.declare_subscriber(keys.control_status, on_control)]
    try:
        time.sleep(seconds)
    except KeyboardInterrupt:
        pass
    finally:
        for s in subs:
            s.undeclare()


if __name__ == "__main__":
    raise SystemExit(main())
