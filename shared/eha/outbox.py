"""Requests to another service, off the caller's thread, bounded: one worker, one slot per purpose.

A service that must tell another one something (the controller disarming the
actuator after a run, putting the detector to sleep after a latch) cannot
wait for the answer on its sample thread, and must not start a thread per
event either: if the other side never answers, that is one thread per sample
(issue 11: 21,466 threads). An :class:`Outbox` has a single worker thread
that runs the requests one after another, in the order their purposes were
last submitted, and for each purpose at most one request pending: a newer
submission replaces the pending one (counted ``coalesced``), and the futures
of both receive its result. Every request function carries its own timeout,
so the worker is never stuck for longer than that.
"""

from __future__ import annotations

import logging
import threading
from collections import Counter, OrderedDict
from collections.abc import Callable
from concurrent.futures import Future
from typing import Any

log = logging.getLogger(__name__)

__all__ = ["Outbox"]


class Outbox:
    """A single worker thread and a coalescing slot per purpose.

    Parameters
    ----------
    name : str
        Thread name (for ``py-spy`` and logs).
    """

    def __init__(self, name: str) -> None:
        self.counters: Counter[str] = Counter()
        self._pending: OrderedDict[str, tuple[Callable[[], Any], list[Future]]] = OrderedDict()
        self._cond = threading.Condition()
        self._stopping = False
        self._thread = threading.Thread(target=self._work, name=name, daemon=True)
        self._thread.start()

    def submit(self, purpose: str, fn: Callable[[], Any]) -> Future:
        """Run ``fn`` on the worker; replaces a still pending request of the same ``purpose``."""
        future: Future = Future()
        with self._cond:
            if self._stopping:
                future.set_exception(RuntimeError("outbox closed"))
                return future
            futures = [future]
            if purpose in self._pending:
                futures += self._pending.pop(purpose)[1]
                self.counters["coalesced"] += 1
            # Moved to the end: the latest intent runs last (disarm, arm, disarm ends disarmed).
            self._pending[purpose] = (fn, futures)
            self.counters["submitted"] += 1
            self._cond.notify()
        return future

    def _work(self) -> None:
        while True:
            with self._cond:
                while not self._pending and not self._stopping:
                    self._cond.wait()
                if not self._pending:
                    return
                purpose, (fn, futures) = self._pending.popitem(last=False)
            try:
                result = fn()
            except Exception as exc:  # the request's own failure goes to whoever waits for it
                self.counters[f"failed:{purpose}"] += 1
                log.debug("outbox %s failed", purpose, exc_info=True)
                for f in futures:
                    f.set_exception(exc)
            else:
                for f in futures:
                    f.set_result(result)

    def pending(self) -> int:
        with self._cond:
            return len(self._pending)

    def close(self, timeout: float = 3.0) -> None:
        """Run what is pending (each request bounded by its own timeout), then end the worker."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        self._thread.join(timeout)
