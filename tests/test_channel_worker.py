"""Service.start_channel_worker: batches what arrived, in order, bounded; counts errors; ends at close."""

import threading
import time

import zenoh

from eha.service import Service
from eha.settings import ServiceSettings


class _Collector(Service):
    name = "collector"

    def __init__(self, settings, session, period_s: float, fail_on: bytes | None = None) -> None:
        super().__init__(settings, session)
        self.calls: list[list[bytes]] = []
        self._period_s, self._fail_on = period_s, fail_on

    def setup(self) -> None:
        self.start_channel_worker(self.keys.sensor_block, zenoh.handlers.FifoChannel(64), self._take,
                                  self._period_s, threading.Lock(), limit=3)

    def _take(self, payloads: list[bytes]) -> None:
        self.calls.append(payloads)
        if self._fail_on in payloads:
            raise RuntimeError("a processing error")


def _wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_what_arrived_between_wake_ups_is_processed_together_in_order_and_at_most_limit_at_once(isolated_session):
    svc = _Collector(ServiceSettings(), isolated_session, period_s=0.3)
    try:
        svc.setup()
        for k in range(5):
            isolated_session.put(svc.keys.sensor_block, bytes([k]))
        _wait_for(lambda: sum(map(len, svc.calls)) == 5)
        assert [p for call in svc.calls for p in call] == [bytes([k]) for k in range(5)]
        assert [len(call) for call in svc.calls] == [3, 2]  # one wake-up's arrivals, capped at limit
    finally:
        svc.close()


def test_an_error_in_processing_is_counted_the_worker_goes_on_and_close_ends_it(isolated_session):
    svc = _Collector(ServiceSettings(), isolated_session, period_s=0.01, fail_on=b"bad")
    try:
        svc.setup()
        isolated_session.put(svc.keys.sensor_block, b"bad")
        _wait_for(lambda: svc.events.get("worker_error") == 1)
        isolated_session.put(svc.keys.sensor_block, b"good")
        _wait_for(lambda: [b"good"] in svc.calls)
        worker = svc._workers[0]
        t0 = time.monotonic()
        svc.close()
        assert not worker.is_alive() and time.monotonic() - t0 < 1.0
    finally:
        svc.stop_event.set()  # the worker ends even if an assertion above failed
