"""msgpack encoding of the message models, with counted, logged rejection.

:func:`encode` turns a model into bytes. :class:`Decoder` turns bytes back into
a validated model or ``None``: a payload that is not msgpack, not a map, of the
wrong schema or version, or fails validation is dropped, its reason logged
(rate-limited per key) and counted per key and reason. Nothing raises into
the transport's callback thread.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import Counter
from typing import TypeVar

import msgpack
from pydantic import ValidationError

from .messages import Message

M = TypeVar("M", bound=Message)

log = logging.getLogger(__name__)


def encode(message: Message) -> bytes:
    """Serialise ``message`` as a msgpack map (field names as in the model, ``schema`` included)."""
    return msgpack.packb(message.model_dump(by_alias=True, mode="python"), use_bin_type=True)


def decode_strict(model: type[M], payload: bytes) -> M:
    """Decode ``payload`` as ``model``; raise ``ValueError`` with the reason on any failure."""
    try:
        data = msgpack.unpackb(payload, raw=False, strict_map_key=True)
    except Exception as exc:  # msgpack raises several unrelated types for bad input
        raise ValueError(f"not msgpack: {type(exc).__name__}") from exc
    if not isinstance(data, dict):
        raise ValueError(f"not a map but {type(data).__name__}")
    schema = data.get("schema")
    if schema != model.SCHEMA:
        raise ValueError(f"schema {schema!r} where {model.SCHEMA!r} was expected")
    try:
        return model.model_validate(data)
    except ValidationError as exc:
        first = exc.errors()[0]
        where = ".".join(str(p) for p in first.get("loc", ())) or "message"
        raise ValueError(f"invalid {where}: {first.get('msg', 'validation error')}") from exc


class Decoder:
    """Decode payloads per key, counting and logging what is dropped.

    Parameters
    ----------
    log_interval_s : float
        Minimum wall-clock interval between two log lines for the same key,
        so that a flood of bad payloads cannot flood the log.
    """

    def __init__(self, log_interval_s: float = 5.0) -> None:
        self._lock = threading.Lock()
        self.received: Counter[str] = Counter()
        self.dropped: Counter[str] = Counter()
        self._last_log: dict[str, float] = {}
        self._log_interval_s = log_interval_s

    def decode(self, key: str, model: type[M], payload: bytes) -> M | None:
        try:
            message = decode_strict(model, payload)
        except ValueError as exc:
            self.reject(key, str(exc))
            return None
        self.accept(key)
        return message

    def accept(self, key: str) -> None:
        """Count a message received on ``key`` (decoded here, or handed over within the process)."""
        with self._lock:
            self.received[key] += 1

    def reject(self, key: str, reason: str) -> None:
        """Count and (rate-limited) log a dropped payload or sample."""
        with self._lock:
            self.dropped[key] += 1
            count = self.dropped[key]
            now = time.monotonic()
            due = now - self._last_log.get(key, -1e9) >= self._log_interval_s
            if due:
                self._last_log[key] = now
        if due:
            log.warning("dropped message on %s (%d dropped so far): %s", key, count, reason)

    def counters(self) -> dict[str, int]:
        with self._lock:
            out = {f"received:{k}": v for k, v in self.received.items()}
            out.update({f"dropped:{k}": v for k, v in self.dropped.items()})
        return out
