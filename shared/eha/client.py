"""Client-side helpers for commands, status queries and liveliness (CLI, tuner, user tools)."""

from __future__ import annotations

import logging
from contextlib import contextmanager
from typing import Any, Iterator

from .codec import decode_strict, encode
from .keys import Keys
from .messages import Ack, Request, ServiceStatus
from .zenoh_config import ZenohSettings, to_zenoh_config

log = logging.getLogger(__name__)


#: How long a command-line client tries to reach the hub before it says so (Zenoh's own
#: default keeps trying for many seconds against an address that drops packets).
CONNECT_TIMEOUT_S = 2.0


class Unreachable(RuntimeError):
    """No Zenoh peer or router could be reached at the configured endpoints."""


@contextmanager
def open_client(settings: ZenohSettings) -> Iterator[Any]:
    """Open a short-lived client session to the hub; :class:`Unreachable` if nobody answers."""
    import zenoh

    client = settings.model_copy(update={"mode": "client", "listen": []})
    config = to_zenoh_config(client)
    config.insert_json5("connect/timeout_ms", str(int(CONNECT_TIMEOUT_S * 1000)))
    try:
        session = zenoh.open(config)
    except zenoh.ZError as exc:
        raise Unreachable(f"cannot reach {', '.join(settings.connect)}: is `eha up` (or a router) running?") from exc
    try:
        yield session
    finally:
        session.close()


def request(session: Any, key: str, args: dict[str, Any] | None = None, timeout: float = 3.0) -> Ack:
    """Send a command query and return the first acknowledgement; raise TimeoutError if none."""
    payload = encode(Request(args=args or {}))
    for reply in session.get(key, payload=payload, timeout=timeout):
        if reply.ok is not None:
            return decode_strict(Ack, reply.ok.payload.to_bytes())
        raise RuntimeError(f"{key}: error reply {reply.err.payload.to_bytes()!r}")
    raise TimeoutError(f"no service answered {key} within {timeout:g} s")


def alive_services(session: Any, keys: Keys, timeout: float = 1.0) -> list[str]:
    """Names of the services whose liveliness token is declared on this rig."""
    return _alive_names(keys, session.liveliness().get(keys.alive_all, timeout=timeout))


def service_status(session: Any, keys: Keys, timeout: float = 1.0) -> list[ServiceStatus]:
    """The status replies of this rig's services, sorted by instance."""
    return decode_statuses(session.get(keys.status_all, timeout=timeout))


def rig_overview(session: Any, keys: Keys, timeout: float = 1.0) -> tuple[list[str], list[ServiceStatus]]:
    """:func:`alive_services` and :func:`service_status` with both queries in flight at once.

    Each query ends when every route has answered, so the two together take as long as the
    slower, not the sum (``eha status`` is a round trip or two, not two timeouts).
    """
    alive = session.liveliness().get(keys.alive_all, timeout=timeout)
    statuses = session.get(keys.status_all, timeout=timeout)
    return _alive_names(keys, alive), decode_statuses(statuses)


def _alive_names(keys: Keys, replies: Any) -> list[str]:
    return sorted(keys.service_of_alive_key(str(r.ok.key_expr)) for r in replies if r.ok is not None)


def decode_statuses(replies: Any) -> list[ServiceStatus]:
    """The :class:`ServiceStatus` of each reply, sorted by instance; one that does not decode is logged."""
    out = []
    for reply in replies:
        if reply.ok is None:
            continue
        try:
            out.append(decode_strict(ServiceStatus, reply.ok.payload.to_bytes()))
        except ValueError as exc:
            log.warning("dropped a status reply from %s: %s", reply.ok.key_expr, exc)
    return sorted(out, key=lambda s: s.instance)
