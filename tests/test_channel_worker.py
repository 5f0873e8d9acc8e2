"""Service.start_channel_worker: wakes on arrival, batches, drops what is not a message, ends at close."""

import json
import threading
import time

import zenoh

from eha.service import Service
from eha.settings import ServiceSettings


def _session():
    config = zenoh.Config()
    config.insert_json5("mode", json.dumps("peer"))
    config.insert_json5("listen/endpoints", "[]")
    config.insert_json5("scouting/multicast/enabled", "false")
    return zenoh.open(config)


class _Collector(Service):
    name = "collector"

    def __init__(self, settings, session, gather_s: float, fail_on: bytes | None = None) -> None:
        super().__init__(settings, session)
        self.calls: list[list[bytes]] = []
        self.arrived = threading.Event()
        self._gather_s, self._fail_on = gather_s, fail_on

    def setup(self) -> None:
        self.start_channel_worker(self.keys.sensor_block, zenoh.handlers.FifoChannel(64), self._take,
                                  gather_s=self._gather_s, limit=3)

    def _take(self, payloads: list[bytes]) -> None:
        self.calls.append(payloads)
        self.arrived.set()
        if self._fail_on in payloads:
            raise RuntimeError("a processing error")


def _wait_for(predicate, timeout=5.0):
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, "timed out"
        time.sleep(0.01)


def test_payloads_that_arrive_together_are_processed_together_in_order_and_at_most_limit_at_once():
    session = _session()
    svc = _Collector(ServiceSettings(), session, gather_s=0.2)
    try:
        svc.setup()
        for k in range(5):
            session.put(svc.keys.sensor_block, bytes([k]))
        _wait_for(lambda: sum(map(len, svc.calls)) == 5)
        assert [p for call in svc.calls for p in call] == [bytes([k]) for k in range(5)]
        assert svc.calls[0] == [b"\x00", b"\x01", b"\x02"]  # gathered, and capped at limit
    finally:
        svc.close()
        session.close()


def test_a_delete_is_dropped_with_its_reason_an_error_is_counted_and_close_ends_the_sleeping_worker():
    session = _session()
    svc = _Collector(ServiceSettings(), session, gather_s=0.0, fail_on=b"bad")
    try:
        svc.setup()
        session.delete(svc.keys.sensor_block)  # a DELETE from the bus (here: this session's own, not at close)
        session.put(svc.keys.sensor_block, b"bad")
        _wait_for(lambda: svc.events.get("worker_error") == 1)
        session.put(svc.keys.sensor_block, b"good")
        _wait_for(lambda: [b"good"] in svc.calls)
        assert svc.decoder.counters()[f"dropped:{svc.keys.sensor_block}"] == 1
        worker = svc._workers[0]
        assert worker.is_alive()
        t0 = time.monotonic()
        svc.close()  # the worker sleeps in recv(); close wakes it
        assert not worker.is_alive() and time.monotonic() - t0 < 1.0
    finally:
        session.close()
