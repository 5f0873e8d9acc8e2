"""Intra-process delivery: services composed in one process hand each other message objects.

ROS 2's intra-process communication, for eha. When several services share a
process (:class:`eha.service.ServiceHost`), a message one of them publishes
reaches the other's subscription of the same key as the validated, immutable
object it already is: no encoding, no Zenoh callback thread, no decoding. It
still goes to Zenoh for everyone outside the process; a subscription attached
here takes only Zenoh samples from other sessions (``Locality.REMOTE``), so every
message arrives once.

A delivery never runs a subscriber's handler in the publisher's thread unless
the subscriber asked for it (``inline``): a component that hangs holding its
own lock cannot stop the publisher's loop. Without ``inline`` the message goes
into a bounded inbox of that subscription, drained by the subscription's worker
thread; a full inbox drops the oldest message, counted.

Measured on the composed fast loop (docs/architecture.md, "Composition"):
decoding the sample took 21 % of the interpreter's time in the composed
process, and each direction of the loop cost a wake-up of Zenoh's callback
thread.
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable
from typing import Any

#: What a subscription attaches: called with the message and the delivery time (perf_counter_ns).
#: It must return at once (file the message, wake a worker); it runs in the publisher's thread.
Deliver = Callable[[Any, int], None]


class LocalBus:
    """Routes of one process: key -> the deliveries of the subscriptions attached to it."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        # Replaced, never mutated, so deliver() reads it without the lock.
        self._routes: dict[str, tuple[Deliver, ...]] = {}

    def attach(self, key: str, deliver: Deliver) -> LocalRoute:
        """Deliver messages published on exactly ``key`` in this process; undeclare the route to stop."""
        with self._lock:
            routes = dict(self._routes)
            routes[key] = routes.get(key, ()) + (deliver,)
            self._routes = routes
        return LocalRoute(self, key, deliver)

    def detach(self, key: str, deliver: Deliver) -> None:
        with self._lock:
            routes = dict(self._routes)
            remaining = tuple(d for d in routes.get(key, ()) if d is not deliver)
            if remaining:
                routes[key] = remaining
            else:
                routes.pop(key, None)
            self._routes = routes

    def deliver(self, key: str, message: Any) -> int:
        """Hand ``message`` to every subscription attached to ``key``; returns how many."""
        routes = self._routes.get(key, ())
        if routes:
            now = time.perf_counter_ns()
            for deliver in routes:
                deliver(message, now)
        return len(routes)


class LocalRoute:
    """One attachment; :meth:`undeclare` (as for a Zenoh entity) detaches it."""

    def __init__(self, bus: LocalBus, key: str, deliver: Deliver) -> None:
        self._bus, self.key, self._deliver = bus, key, deliver

    def undeclare(self) -> None:
        self._bus.detach(self.key, self._deliver)


class LocalInbox:
    """Bounded FIFO of ``(message, delivered_ns)`` between a publisher's thread and one worker.

    ``put`` never blocks; when ``capacity`` messages wait, the oldest is dropped
    and ``on_drop`` is called (the service counts it).
    """

    def __init__(self, capacity: int, on_drop: Callable[[], None]) -> None:
        if capacity < 1:
            raise ValueError("capacity must be at least 1")
        self._items: deque[tuple[Any, int]] = deque()
        self._capacity = capacity
        self._ready = threading.Condition()
        self._on_drop = on_drop

    def put(self, message: Any, delivered_ns: int) -> None:
        with self._ready:
            dropped = len(self._items) >= self._capacity
            if dropped:
                self._items.popleft()
            self._items.append((message, delivered_ns))
            self._ready.notify()
        if dropped:
            self._on_drop()

    def take(self, timeout: float) -> list[tuple[Any, int]]:
        """Everything waiting, oldest first; waits up to ``timeout`` seconds when empty."""
        with self._ready:
            if not self._items:
                self._ready.wait(timeout)
            items = list(self._items)
            self._items.clear()
        return items

    def __len__(self) -> int:
        with self._ready:
            return len(self._items)
