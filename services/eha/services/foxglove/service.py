"""Foxglove bridge: the rig's streams, statuses and liveliness as a Foxglove WebSocket server.

An observer: it subscribes, queries status, and publishes nothing on the bus.
Built on the ``foxglove-sdk`` package: a WebSocket server (default
``ws://127.0.0.1:8765``, protocol ``foxglove.websocket.v1``) that Foxglove
(the app or the browser version) and any client of that protocol connect to.

Channels, all JSON-encoded with a JSON Schema generated from the pydantic
model (so Foxglove's plots know every field):

- one per stream of the contract (:data:`eha.messages.STREAMS`), topic the
  key expression with a leading slash, e.g. ``/eha/sim/sensor/raw`` (as in
  an MCAP recording, so one layout serves both); the message is the bus
  message as JSON (every field, ``schema`` and ``version`` included);
- ``/eha/<rig>/status``: every service's :class:`~eha.messages.ServiceStatus`
  (counters and effective configuration), polled every ``status_period_s``;
- ``/eha/<rig>/alive``: :class:`Liveliness` ``{service, alive}`` on every
  liveliness change, and every ``status_period_s`` for each service alive
  (so that a client that subscribes later learns the current set).

A message's log time is the wall clock at receipt (a live view); the sample
time is its field ``t``. Downsampling: ``every`` maps a stream to N, and
only messages whose ``seq`` is a multiple of N are forwarded (every bridge
keeps the same samples, whatever it joined). Nothing is decoded for a
channel no client subscribes. Subscriber callbacks only append the payload
to a bounded backlog (``max_backlog``, drops counted per stream); a worker
thread decodes (counted, logged rejection) and forwards every ``batch_s``.
"""

from __future__ import annotations

import json
import logging
import time
from collections import deque
from typing import Any

from pydantic import BaseModel, ConfigDict, Field, field_validator

from eha.client import service_status
from eha.messages import STREAMS, ServiceStatus
from eha.recording_mcap import json_schema, topic
from eha.service import Service, service_main
from eha.settings import ServiceSettings

log = logging.getLogger(__name__)


class Liveliness(BaseModel):
    """A liveliness change of a service instance, as the bridge's ``alive`` channel carries it."""

    model_config = ConfigDict(extra="forbid")

    service: str = Field(description="service instance (liveliness key eha/<rig>/alive/<instance>)")
    alive: bool = Field(description="True when its token appears, False when it goes")


class FoxgloveSettings(ServiceSettings):
    host: str = Field(default="127.0.0.1", description="address the WebSocket server binds to")
    port: int = Field(default=8765, ge=0, le=65535, description="WebSocket port (0: any free one, logged)")
    streams: list[str] = Field(default_factory=lambda: list(STREAMS), description="streams bridged")
    every: dict[str, int] = Field(default_factory=dict, description="stream -> N: forward messages whose seq "
                                  "is a multiple of N (downsampling; default 1, every message)")
    status_period_s: float = Field(default=1.0, gt=0, le=60, description="service status poll period [s]")
    batch_s: float = Field(default=0.02, gt=0, le=1, description="forwarding period of the worker [s]")
    max_backlog: int = Field(default=100_000, ge=100, description="messages buffered for the worker")

    @field_validator("streams")
    @classmethod
    def _known(cls, value: list[str]) -> list[str]:
        unknown = [s for s in value if s not in STREAMS]
        if unknown:
            raise ValueError(f"unknown streams {unknown}; known: {', '.join(STREAMS)}")
        return list(dict.fromkeys(value))

    @field_validator("every")
    @classmethod
    def _positive(cls, value: dict[str, int]) -> dict[str, int]:
        bad = {k: n for k, n in value.items() if k not in STREAMS or n < 1}
        if bad:
            raise ValueError(f"every needs known streams and N >= 1, got {bad}")
        return value


class FoxgloveService(Service):
    """Foxglove WebSocket bridge of the rig's streams, statuses and liveliness (an observer)."""

    name = "foxglove"

    def __init__(self, settings: FoxgloveSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self._backlog: deque[tuple[str, bytes]] = deque()
        self._overflow = dict.fromkeys(settings.streams, 0)
        self._settled = dict.fromkeys(settings.streams, 0)
        self.server = None
        self._alive: set[str] = set()

    def setup(self) -> None:
        import foxglove

        self.context = foxglove.Context()
        self.channels = {
            name: foxglove.Channel(topic(getattr(self.keys, name)), schema=self._schema(STREAMS[name]),
                                   message_encoding="json", context=self.context, metadata={"stream": name})
            for name in self.cfg.streams}
        self.status_channel = foxglove.Channel(f"/eha/{self.keys.rig}/status", schema=self._schema(ServiceStatus),
                                               message_encoding="json", context=self.context)
        self.alive_channel = foxglove.Channel(f"/eha/{self.keys.rig}/alive", schema=self._schema(Liveliness),
                                              message_encoding="json", context=self.context)
        self.server = foxglove.start_server(name=f"eha-ftc {self.keys.rig}", host=self.cfg.host, port=self.cfg.port,
                                            context=self.context)
        log.info("%s: Foxglove WebSocket server on ws://%s:%d", self.instance, self.cfg.host, self.server.port)
        for name in self.cfg.streams:
            self._declared.append(self.session.declare_subscriber(getattr(self.keys, name), self._appender(name)))
        self._declared.append(self.session.liveliness().declare_subscriber(
            self.keys.alive_all, self._on_liveliness, history=True))
        self.start_worker(self._forward_loop, "forward")
        self.start_worker(self._status_loop, "status")

    @staticmethod
    def _schema(model: type[BaseModel]):
        import foxglove

        schema = json_schema(model) if hasattr(model, "SCHEMA") else model.model_json_schema(by_alias=True)
        name = getattr(model, "SCHEMA", f"eha.{model.__name__}")
        return foxglove.Schema(name=name, encoding="jsonschema", data=json.dumps(schema).encode())

    # -- streams ------------------------------------------------------------------------------
    def _appender(self, name: str):
        backlog, overflow, limit = self._backlog, self._overflow, self.cfg.max_backlog
        channel = self.channels[name]

        def on_sample(sample: Any) -> None:
            if not channel.has_sinks():
                return  # nobody looks: no decoding, no queueing
            if len(backlog) >= limit:
                overflow[name] += 1
                return
            backlog.append((name, sample.payload.to_bytes()))  # atomic under the GIL

        return on_sample

    def _forward_loop(self) -> None:
        while not self.stop_event.wait(self.cfg.batch_s):
            try:
                self._forward()
            except Exception:
                self.count("forward_error")
                log.exception("%s: forwarding failed", self.instance)

    def _forward(self) -> None:
        every = self.cfg.every
        backlog = self._backlog
        while backlog:
            name, payload = backlog.popleft()
            key = getattr(self.keys, name)
            message = self.decoder.decode(key, STREAMS[name], payload)
            if message is None:
                continue
            n = every.get(name, 1)
            if message.seq % n:
                continue
            self.channels[name].log(message.__pydantic_serializer__.to_json(message, by_alias=True))
            self.count(f"forwarded:{name}")
        for name, n in self._overflow.items():
            if n > self._settled[name]:
                self.count(f"backlog_full:{name}", n - self._settled[name])
                self._settled[name] = n

    # -- status and liveliness ---------------------------------------------------------------------
    def _status_loop(self) -> None:
        while not self.stop_event.is_set():
            started = time.monotonic()
            if self.alive_channel.has_sinks():
                for service in sorted(self._alive.copy()):  # copy(): atomic against the liveliness callback
                    self.alive_channel.log(Liveliness(service=service, alive=True).model_dump_json().encode())
            if self.status_channel.has_sinks():
                try:
                    for st in service_status(self.session, self.keys, timeout=min(1.0, self.cfg.status_period_s)):
                        self.status_channel.log(st.model_dump_json(by_alias=True).encode())
                except Exception:
                    self.count("status_error")
                    log.exception("%s: status poll failed", self.instance)
            self.stop_event.wait(max(0.0, self.cfg.status_period_s - (time.monotonic() - started)))

    def _on_liveliness(self, sample: Any) -> None:
        import zenoh

        try:
            service = self.keys.service_of_alive_key(str(sample.key_expr))
        except ValueError:
            return
        alive = sample.kind == zenoh.SampleKind.PUT
        (self._alive.add if alive else self._alive.discard)(service)
        self.alive_channel.log(Liveliness(service=service, alive=alive).model_dump_json().encode())

    def close(self) -> None:
        self.stop_event.set()
        super().close()
        if self.server is not None:
            self.server.stop()
            self.server = None


def main(argv: list[str] | None = None) -> int:
    return service_main(FoxgloveService, FoxgloveSettings, argv)
