"""Fakes shared by the unit tests that run a service without Zenoh."""

from __future__ import annotations


class RecordingSession:
    """Stands in for the Zenoh session of a service: publishers append ``(key, payload)``."""

    def __init__(self) -> None:
        self.sent: list[tuple[str, bytes]] = []

    def declare_publisher(self, key, **_):
        session = self

        class Publisher:
            def put(self, payload):
                session.sent.append((key, bytes(payload)))

        return Publisher()

    def payloads(self, key):
        return [p for k, p in self.sent if k == key]
