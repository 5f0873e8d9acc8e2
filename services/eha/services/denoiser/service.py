"""Denoiser service: raw sensor samples in, denoised pressures and rod derivatives out.

Subscribes ``sensor/block`` (:class:`~eha.messages.SensorBlock`, the actuator
side's samples in blocks; with ``feed = "sample"``, ``sensor/raw`` one
:class:`~eha.messages.SensorSample` at a time) and publishes one
:class:`~eha.messages.DenoisedSample` per raw sample on ``sensor/denoised``,
with the raw sample's ``source``, ``seq`` and ``t``, ``output_delay`` samples
after it arrived (alignment: :mod:`eha.services.denoiser.pipeline`).

Zenoh files the messages in a bounded ring (``queue_size``; when it is full the
oldest waiting one is dropped, which the stream then shows as a sequence
gap); a worker thread wakes every ``batch_wait_s``, decodes, checks and
processes whatever has arrived, as one block.

* A payload that is not a valid ``SensorBlock`` (``SensorSample``) is dropped by
  the decoder (``dropped:<key>``, reason logged); a bad sample, non-finite
  (which fails decoding too; counted apart for the sample feed) or outside
  :class:`SampleLimits`, is also counted as ``bad_samples`` and
  ``bad:non_finite`` / ``bad:out_of_range``. Neither is ever published.
* The estimators assume uniform sampling, so every hole in the sequence (a
  missing or dropped sample) restarts them: ``sequence_gaps`` counts the
  holes, ``restarts`` every restart, ``discarded`` the rows held back at a
  restart (at most ``output_delay``), ``warmup_withheld`` the rows withheld
  while windows refill. A repeated ``seq`` is dropped (``duplicates``); a
  ``seq`` going backwards, another ``source`` or another ``dt`` is a new stream
  (``stream_restarts``).
* ``denoiser/cmd/config`` (query: acknowledged with the effective config; or a
  put of the same ``Request`` payload: applied, visible in the status) updates
  any fields of :class:`ConditioningConfig`; a valid change restarts the
  windows, an invalid one is refused with the reason and changes nothing.
  Empty ``args`` only report the effective config.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from typing import Any

import msgpack
import numpy as np
from pydantic import Field, ValidationError

from eha.blocks import FeedSettings, decode_rows, feed_key
from eha.messages import DenoisedSample, Request, SensorSample
from eha.service import Service, service_main
from eha.services.denoiser.pipeline import (
    ConditionedBlock,
    ConditioningConfig,
    ConditioningPipeline,
    SampleLimits,
)
from eha.sanity import plausible_samples
from eha.settings import ServiceSettings

log = logging.getLogger(__name__)


class DenoiserSettings(ServiceSettings, FeedSettings):
    conditioning: ConditioningConfig = Field(default_factory=ConditioningConfig)
    limits: SampleLimits = Field(default_factory=SampleLimits)
    queue_size: int = Field(default=8192, ge=16, description="messages (blocks, or samples) Zenoh buffers "
                            "for the worker")
    # 20 ms: two blocks per wake-up; each wake-up's work costs ~4x as much as the same work back to
    # back (cold caches), so fewer wake-ups save 2-5 points of a core. The realtime loop beside it
    # was no later than with 4 ms beyond the runs' scatter, over 17 interleaved pairs, composed or
    # not (docs/services.md, "Cost at 1 kHz").
    batch_wait_s: float = Field(default=0.02, gt=0, le=0.1,
                                description="the worker wakes this often and processes what has arrived [s]")
    log_interval_s: float = Field(default=5.0, gt=0, description="least time between two gap log lines")


def _validation_reason(exc: ValidationError) -> str:
    return "; ".join(f"{'.'.join(map(str, e['loc'])) or 'config'}: {e['msg']}" for e in exc.errors())


class DenoiserService(Service):
    """Streaming wavelet denoiser of the pressures, with velocity, acceleration and jerk of the rod."""

    name = "denoiser"
    counter_names = ("samples", "published", "sequence_gaps", "restarts")

    def __init__(self, settings: DenoiserSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self._lock = threading.Lock()
        self._pipeline: ConditioningPipeline | None = None
        self._stream: tuple[str, float] | None = None  # (source, dt) of the current stream
        self._last_seq = -1
        self._last_log = -math.inf
        self._key = feed_key(self.keys, settings.feed)

    # -- wiring ---------------------------------------------------------------------
    def setup(self) -> None:
        # Load the numba kernel and the wavelet plans before announcing the service.
        warm = ConditioningPipeline(self.cfg.conditioning, 1e-3)
        k = np.arange(2 * self.cfg.conditioning.hop + 1)
        warm.push(k, k * 1e-3, np.ones(k.size), np.ones(k.size), np.zeros(k.size))
        import zenoh

        # A ring inside Zenoh, drained by the worker: no Python callback (and no thread wake-up) per
        # sample, and a worker that falls behind loses the oldest samples rather than holding up
        # Zenoh's receive path (and, through the hub, the loop that publishes them).
        self.start_channel_worker(self._key, zenoh.handlers.RingChannel(self.cfg.queue_size), self._process,
                                  self.cfg.batch_wait_s, self._lock)
        self.command("denoiser", "config", self._cmd_config)
        self.subscribe(self.keys.command("denoiser", "config"), Request, self._put_config)

    def _decode(self, payload: bytes) -> list:
        """The payload's plausible samples (``SensorSample`` s or a block's rows), in order."""
        rows = decode_rows(self.decoder, self._key, self.cfg.feed, payload)
        if not rows and self.cfg.feed == "sample" and self._non_finite(payload):
            self.count("bad_samples")  # as plausible_samples counts the other bad samples
            self.count("bad:non_finite")
        return plausible_samples(rows, self.cfg.limits, self.count)

    @staticmethod
    def _non_finite(payload: bytes) -> bool:
        """A well-formed sample whose only fault is a NaN/inf measurement (counted as bad, not malformed)."""
        try:
            data = msgpack.unpackb(payload, raw=False)
        except Exception:  # not msgpack at all: malformed
            return False
        if not isinstance(data, dict) or data.get("schema") != SensorSample.SCHEMA:
            return False
        values = [data.get(f) for f in ("p_a", "p_b", "x")]
        return any(isinstance(v, float) and not math.isfinite(v) for v in values)

    def _note(self, message: str, *args: Any) -> None:
        now = time.monotonic()
        if now - self._last_log >= self.cfg.log_interval_s:
            self._last_log = now
            log.warning(message, *args)

    def _restart(self, counter: str) -> None:
        self.count(counter)
        self.count("restarts")
        if self._pipeline is not None:
            self.count("discarded", self._pipeline.reset())

    def _process(self, payloads: list[bytes]) -> None:
        rows: list = []
        for msg in (m for payload in payloads for m in self._decode(payload)):
            stream = (msg.source, msg.dt)
            if self._pipeline is None or stream != self._stream or msg.seq < self._last_seq:
                self._run(rows)
                rows = []
                if self._pipeline is not None:
                    self._note("%s: new stream %s (seq %d after %d); restarting",
                               self.instance, stream, msg.seq, self._last_seq)
                    self._restart("stream_restarts")
                if self._pipeline is None or msg.dt != self._pipeline.dt:
                    self._pipeline = ConditioningPipeline(self.cfg.conditioning, msg.dt)
                self._stream = stream
            elif msg.seq == self._last_seq:
                self.count("duplicates")
                continue
            elif msg.seq != self._last_seq + 1:
                self._run(rows)
                rows = []
                self._note("%s: sequence gap %d -> %d; restarting the windows",
                           self.instance, self._last_seq, msg.seq)
                self._restart("sequence_gaps")
            self._last_seq = msg.seq
            rows.append(msg)
        self._run(rows)

    def _run(self, rows: list) -> None:
        if not rows:
            return
        pipe = self._pipeline
        before = pipe.pushed
        out = pipe.push(
            [m.seq for m in rows], [m.t for m in rows], [m.p_a for m in rows],
            [m.p_b for m in rows], [m.x for m in rows],
        )
        self.count("samples", len(rows))
        warm = pipe.config.warmup

        def due(n: int) -> int:
            return min(max(n - pipe.output_delay, 0), warm)

        withheld = due(pipe.pushed) - due(before)
        if withheld > 0:
            self.count("warmup_withheld", withheld)
        self._publish(out, rows[0].source, pipe.output_delay)

    def _publish(self, out: ConditionedBlock, source: str, delay: int) -> None:
        key = self.keys.sensor_denoised
        cols = [c.tolist() for c in out]
        published = 0
        for seq, t, p_a, p_b, x, v, a, j in zip(*cols):
            try:
                msg = DenoisedSample(source=source, seq=seq, t=t, p_a=p_a, p_b=p_b, x=x, velocity=v,
                                     acceleration=a, jerk=j, delay=delay)
            except ValidationError:
                # Finite inputs give finite outputs; this guards the contract, not a known case.
                self.count("unpublishable")
                continue
            self.publish(key, msg)
            published += 1
        self.count("published", published)

    # -- runtime configuration ------------------------------------------------------------
    def _apply(self, args: dict[str, Any]) -> tuple[bool, str, ConditioningConfig]:
        current = self.cfg.conditioning
        if not args:
            return True, "effective config (unchanged)", current
        try:
            new = ConditioningConfig.model_validate({**current.model_dump(), **args})
        except ValidationError as exc:
            self.count("config_rejected")
            return False, f"invalid config: {_validation_reason(exc)}", current
        with self._lock:
            self.cfg = self.cfg.model_copy(update={"conditioning": new})
            self.settings = self.cfg
            if self._pipeline is not None:
                discarded = self._pipeline.reset()
                self.count("discarded", discarded)
                self._pipeline = ConditioningPipeline(new, self._pipeline.dt)
            self.count("config_applied")
        log.info("%s: config %s", self.instance, new.model_dump())
        return True, "config applied; windows restarted", new

    def _state(self, cfg: ConditioningConfig) -> dict[str, Any]:
        return {**cfg.model_dump(), "output_delay": cfg.output_delay, "warmup": cfg.warmup}

    def _cmd_config(self, req: Request):
        ok, message, cfg = self._apply(req.args)
        return self.ack(ok, message, **self._state(cfg))

    def _put_config(self, req: Request) -> None:
        ok, message, _ = self._apply(req.args)
        if not ok:
            log.warning("%s: config put refused: %s", self.instance, message)


def main(argv: list[str] | None = None) -> int:
    return service_main(DenoiserService, DenoiserSettings, argv)
