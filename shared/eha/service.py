"""Service lifecycle over Zenoh: liveliness, status, commands, counted decoding, clean shutdown.

A service is a thin shell: settings -> subscriptions -> library calls ->
publications. :class:`Service` gives it

* a liveliness token ``eha/<rig>/alive/<service>`` for as long as it runs;
* a status queryable ``eha/<rig>/status/<service>`` answering version, uptime,
  counters and the effective configuration;
* :meth:`Service.subscribe`, which decodes and validates every payload and
  drops bad ones with a logged reason and a per-key counter — a handler that
  raises is counted and logged too, it never kills the transport thread;
* :meth:`Service.command`, request/acknowledge queryables for ``eha`` commands;
* :func:`run_service`, which opens the session, runs until SIGINT/SIGTERM and
  always calls :meth:`Service.safe_state` before closing.
"""

from __future__ import annotations

import logging
import os
import secrets
import signal
import threading
import time
from collections import Counter
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

from pydantic import ValidationError

from . import __version__
from .codec import Decoder, decode_strict, encode
from .hops import HopTrace
from .intraprocess import Deliver, LocalBus, LocalInbox
from .keys import STREAM_QOS, Keys
from .messages import Ack, Message, Request, ServiceStatus
from .sanity import REQUEST_PAYLOAD_LIMIT, SAMPLE_PAYLOAD_LIMIT
from .settings import ServiceSettings

M = TypeVar("M", bound=Message)
#: (hop stamped at arrival, hop stamped once decoded, the sample seq a message belongs to)
#: — what :meth:`Service.subscribe` records in the hop trace (:mod:`eha.hops`)
HopMarks = tuple[str, str, Callable[[Any], "int | None"]]
log = logging.getLogger(__name__)
#: How long a starting service keeps asking "is this instance already alive?" [s]. Right after a
#: session opens, its routes to the other peers may not exist yet: a query then finds no route and
#: returns at once. Measured on loopback (2-core machine, load 5-9): the routes existed 1-7 ms after
#: open, so the window leaves a wide margin for a busy machine without costing every start seconds.
DOUBLE_START_CHECK_S = 0.75
#: Pause between two rounds of that question (a query without a route returns at once) [s].
DOUBLE_START_RETRY_S = 0.05
#: Timeout of each of those queries: a live twin that is busy may answer its status late [s].
DOUBLE_START_QUERY_TIMEOUT_S = 0.5
#: Messages a composed subscription holds for its worker before dropping the oldest (counted
#: ``local_overflow:<key>``): seconds of the 1 kHz streams, far more than a healthy worker lags.
LOCAL_INBOX_CAPACITY = 4096
#: Exit status of a service that refused to start beside a live twin.
ALREADY_RUNNING_EXIT = 3


def publisher_options(keys: Keys, key: str) -> dict[str, Any]:
    """Zenoh publisher options of ``key`` from :data:`eha.keys.STREAM_QOS` (Zenoh's defaults off the table).

    Every publisher of a stream uses them, the services' and a tool's standing in for one.
    """
    import zenoh

    # express: send at once instead of waiting to batch (a loop wants latency, not throughput)
    options: dict[str, Any] = {"express": True}
    for suffix, (priority, congestion) in STREAM_QOS.items():
        if key == keys.stream(suffix):
            options["priority"] = getattr(zenoh.Priority, priority)
            options["congestion_control"] = getattr(zenoh.CongestionControl, congestion)
    return options


class AlreadyRunning(RuntimeError):
    """The same service instance is already alive on this rig."""


class Service:
    """Base class of every eha service process."""

    name = "service"
    #: Loop hops this service stamps when ``hop_trace_dir`` is set (see :mod:`eha.hops`).
    loop_hops: tuple[str, ...] = ()
    #: Counters in the status from the start, at 0: ``eha status`` shows "none yet" as 0, not as absent.
    counter_names: tuple[str, ...] = ()

    @classmethod
    def role(cls, settings: ServiceSettings) -> str:
        """The role this service authenticates as on a secure hub when ``zenoh.security.user`` is unset."""
        from .security import SERVICE_ROLES

        return SERVICE_ROLES[cls.name]

    def __init__(self, settings: ServiceSettings, session: Any) -> None:
        self.settings = settings
        self.session = session
        self.keys = Keys(settings.zenoh.rig)
        self.instance = settings.instance or self.name
        self.decoder = Decoder()
        self.events: Counter[str] = Counter(dict.fromkeys(self.counter_names, 0))
        self._events_lock = threading.Lock()
        self._declared: list[Any] = []
        self._workers: list[threading.Thread] = []
        self._publishers: dict[str, Any] = {}
        self._started = time.monotonic()
        self._claim_stamp: str | None = None  # set by start(): see refuse_double_start
        self.stop_event = threading.Event()
        # Set once the outputs are safe: from then on samples still in flight are not handled
        # and nothing is published (the session is about to close under them).
        self._closed = False
        self.hops = HopTrace(self.loop_hops) if settings.hop_trace_dir and self.loop_hops else None
        #: The bus of the process when composed with other services (set by ServiceHost before start).
        self.local_bus: LocalBus | None = None
        self._yield_after = (frozenset((self.keys.sensor_raw, self.keys.actuator_command))
                             if settings.yield_after_loop_message and hasattr(os, "sched_yield") else frozenset())

    # -- plumbing ------------------------------------------------------------
    def count(self, event: str, n: int = 1) -> None:
        with self._events_lock:
            self.events[event] += n

    def counted(self, event: str) -> int:
        """How often ``event`` has been counted so far."""
        with self._events_lock:
            return self.events[event]

    def dispatch(self, key: str, model: type[M], handler: Callable[[M], None], payload: bytes,
                 hops: HopMarks | None = None, stamps: tuple[tuple[str, int], ...] = ()) -> None:
        """Decode ``payload`` and call ``handler``; bad payloads and handler errors are counted, never raised.

        With ``hops`` (and a hop trace), ``stamps`` taken before decoding and the decoded hop are recorded.
        """
        if self._closed:
            return
        message = self.decoder.decode(key, model, payload)
        if message is not None:
            self.handle(key, handler, message, hops, stamps)

    def handle(self, key: str, handler: Callable[[M], None], message: M, hops: HopMarks | None = None,
               stamps: tuple[tuple[str, int], ...] = ()) -> None:
        """Call ``handler`` with a decoded (or intra-process) message; its errors are counted, never raised."""
        if self._closed:
            return
        if hops is not None and self.hops is not None:
            seq = hops[2](message)
            if seq is not None:
                for hop, ns in stamps:
                    self.hops.mark(hop, seq, ns)
                self.hops.mark(hops[1], seq)
        try:
            handler(message)
        except Exception:
            if self._closed:  # raced with the shutdown (e.g. zenoh: session closed): not a fault
                log.debug("%s: handler for %s during shutdown", self.instance, key, exc_info=True)
                return
            self.count(f"handler_error:{key}")
            log.exception("%s: handler for %s failed", self.instance, key)

    def oversize(self, key: str, payload: Any, limit: int = SAMPLE_PAYLOAD_LIMIT) -> bool:
        """True (counted ``oversize:<key>``, logged) if ``payload`` (bytes or ZBytes) exceeds ``limit``.

        Checked before the payload is copied out of the transport: a 10 MB message
        is refused without ever being buffered or decoded.
        """
        size = len(payload)
        if size <= limit:
            return False
        self.decoder.reject(key, f"payload of {size} bytes exceeds the {limit}-byte limit")
        self.count(f"oversize:{key}")
        return True

    def subscribe(self, key: str, model: type[M], handler: Callable[[M], None],
                  hops: HopMarks | None = None, inline: bool = False) -> None:
        """Subscribe ``key``; ``handler`` receives only decoded, validated messages.

        With ``hops`` (and a hop trace), the arrival and the decoded message are stamped.
        Composed with the publisher of ``key`` (:mod:`eha.intraprocess`), the handler gets the
        publisher's message object from this subscription's worker thread, or, with ``inline``,
        in the publisher's own thread: only for a handler that returns at once and whose locks
        the publisher never waits for (the actuator side taking a command).
        """

        def on_sample(sample: Any) -> None:
            arrived = time.perf_counter_ns()
            if not self.oversize(key, sample.payload):
                self.dispatch(key, model, handler, sample.payload.to_bytes(), hops,
                              ((hops[0], arrived),) if hops is not None else ())

        def handle_local(message: Any, delivered: int) -> None:
            self.decoder.accept(key)
            self.handle(key, handler, message, hops, ((hops[0], delivered),) if hops is not None else ())

        if inline:
            deliver = handle_local
        else:
            inbox = LocalInbox(LOCAL_INBOX_CAPACITY, lambda: self.count(f"local_overflow:{key}"))
            deliver = inbox.put

            def drain() -> None:
                while not self.stop_event.is_set():
                    for message, delivered in inbox.take(0.2):
                        handle_local(message, delivered)

        origin = self._attach_local(key, deliver)
        if origin and not inline:
            self.start_worker(drain, f"local:{key}")
        self._declared.append(self.session.declare_subscriber(key, on_sample, **origin))

    def subscribe_latest(self, key: str, model: type[M], handler: Callable[[M], None],
                         hops: HopMarks | None = None) -> None:
        """Like :meth:`subscribe`, for loops that must act on the present rather than a backlog.

        The transport callback only files the payload in a one-slot mailbox
        (microseconds); a worker thread of this subscription decodes and handles
        it. A sample that arrives while the worker is still busy replaces the
        waiting one, counted as ``superseded:<key>``. Without the hand-off a slow
        handler would hold Zenoh's delivery thread, and Zenoh queues samples for
        a busy callback without bound: in one process (composition, where local
        delivery is serial) the loop then ran on samples hundreds of
        milliseconds old (``tools/bench/bench_zenoh_loop.py``, docs/architecture.md).
        Composed with the publisher (:mod:`eha.intraprocess`), the publisher files
        its message object in the mailbox itself.
        """
        slot: list[tuple[Any, int]] = []
        ready = threading.Condition()

        def file(item: Any, arrived: int) -> None:
            with ready:
                if slot:
                    self.count(f"superseded:{key}")
                slot[:] = [(item, arrived)]
                ready.notify()

        def on_sample(sample: Any) -> None:
            arrived = time.perf_counter_ns()
            if not self.oversize(key, sample.payload):
                file(sample.payload.to_bytes(), arrived)

        def work() -> None:
            while not self.stop_event.is_set():
                with ready:
                    if not slot:
                        ready.wait(0.2)
                    if not slot:
                        continue
                    item, arrived = slot.pop()
                stamps = ((hops[0], arrived), ("woken", time.perf_counter_ns())) if hops is not None else ()
                if isinstance(item, bytes):
                    self.dispatch(key, model, handler, item, hops, stamps)
                else:
                    self.decoder.accept(key)
                    self.handle(key, handler, item, hops, stamps)

        self.start_worker(work, f"latest:{key}")
        origin = self._attach_local(key, file)
        self._declared.append(self.session.declare_subscriber(key, on_sample, **origin))

    def _attach_local(self, key: str, deliver: Deliver) -> dict[str, Any]:
        """Attach ``deliver`` to this process's bus; the Zenoh options of the subscription that goes with it.

        Attached, the Zenoh subscription takes samples from other sessions only: what this
        process publishes on ``key`` arrives once, through the bus.
        """
        if self.local_bus is None or any(c in key for c in "*$"):
            return {}
        import zenoh

        self._declared.append(self.local_bus.attach(key, deliver))
        return {"allowed_origin": zenoh.Locality.REMOTE}

    def start_worker(self, target: Callable[[], None], role: str) -> threading.Thread:
        """Start a daemon thread that runs ``target``; :meth:`close` sets the stop event and joins it."""
        thread = threading.Thread(target=target, name=f"{self.name}:{role}", daemon=True)
        self._workers.append(thread)
        thread.start()
        return thread

    def start_channel_worker(self, key: str, channel: Any, process: Callable[[list[bytes]], None],
                             period_s: float, lock: threading.Lock, limit: int = 4096) -> None:
        """Subscribe ``key`` through a bounded Zenoh ``channel`` and start the worker that drains it.

        Every ``period_s`` the worker takes what has arrived (at most ``limit`` payloads) and
        calls ``process`` once with it under ``lock`` (the service's own, which its commands
        take too), in order of arrival: no Python callback and no
        thread wake-up per message. Oversize payloads are counted and dropped
        (:meth:`oversize`); an exception in ``process`` is counted (``worker_error``) and
        logged. The wake-ups are timed, not driven by arrivals: a worker woken by each
        ``sensor/block`` ran its work right after the simulator's step every time, and the
        realtime loop beside it was late twice as often (docs/services.md, "Cost at 1 kHz").
        """
        sub = self.session.declare_subscriber(key, channel)
        self._declared.append(sub)

        def work() -> None:
            while not self.stop_event.wait(period_s):
                payloads = []
                while len(payloads) < limit and (sample := sub.try_recv()) is not None:
                    if not self.oversize(key, sample.payload):
                        payloads.append(sample.payload.to_bytes())
                if not payloads:
                    continue
                try:
                    with lock:
                        process(payloads)
                except Exception:
                    self.count("worker_error")
                    log.exception("%s: processing %s failed", self.instance, key)

        self.start_worker(work, f"channel:{key}")

    def publish(self, key: str, message: Message) -> None:
        """Put ``message`` on ``key``: to this process's subscribers as the object (first), then to Zenoh."""
        if self._closed:
            return
        if self.local_bus is not None:
            self.local_bus.deliver(key, message)
        pub = self._publishers.get(key)
        if pub is None:
            pub = self._publishers[key] = self.session.declare_publisher(key, **publisher_options(self.keys, key))
        pub.put(encode(message))
        if key in self._yield_after:
            # On one core the peer's receiving thread, just woken, otherwise waits for this
            # thread's next work (the controller's status, the simulator's block and truth).
            os.sched_yield()

    def publish_blocks(self, blocks: Iterable[Message | None]) -> None:
        """Put the blocks an actuator side's :class:`eha.blocks.BlockBuilder` completed on ``sensor/block``
        (``None``, an empty ``flush``: nothing)."""
        for block in blocks:
            if block is not None:
                self.publish(self.keys.sensor_block, block)

    def command(self, domain: str, verb: str, handler: Callable[[Request], Ack]) -> None:
        """Answer ``eha/<rig>/<domain>/cmd/<verb>`` queries with the :class:`Ack` of ``handler``."""
        key = self.keys.command(domain, verb)

        def on_query(query: Any) -> None:
            if query.payload is not None and self.oversize(key, query.payload, REQUEST_PAYLOAD_LIMIT):
                query.reply(key, encode(Ack(ok=False, service=self.instance, message="request too large")))
                return
            payload = query.payload.to_bytes() if query.payload is not None else b""
            try:
                request = decode_strict(Request, payload) if payload else Request()
            except ValueError as exc:
                self.decoder.reject(key, str(exc))
                ack = Ack(ok=False, service=self.instance, message=f"bad request: {exc}")
            else:
                try:
                    ack = handler(request)
                except (ValidationError, ValueError, KeyError, TypeError) as exc:
                    # Arguments that do not fit the verb: the requester's error, answered and counted.
                    self.decoder.reject(key, f"bad arguments: {type(exc).__name__}: {exc}")
                    ack = Ack(ok=False, service=self.instance, message=f"bad arguments: {exc}")
                except Exception as exc:
                    self.count(f"handler_error:{key}")
                    log.exception("%s: command %s failed", self.instance, key)
                    ack = Ack(ok=False, service=self.instance, message=f"{type(exc).__name__}: {exc}")
            query.reply(key, encode(ack))

        self._declared.append(self.session.declare_queryable(key, on_query))
        self.count("commands_declared")

    def ack(self, ok: bool = True, message: str = "", **state: Any) -> Ack:
        return Ack(ok=ok, service=self.instance, message=message, state=state)

    # -- lifecycle -----------------------------------------------------------
    def status(self) -> ServiceStatus:
        with self._events_lock:
            counters = dict(self.events)
        counters.update(self.decoder.counters())
        return ServiceStatus(
            service=self.name,
            instance=self.instance,
            package_version=__version__,
            uptime_s=time.monotonic() - self._started,
            counters=counters,
            config=self.settings.model_dump(mode="json"),
        )

    def refuse_double_start(self) -> None:
        """Raise :class:`AlreadyRunning` if this instance already answers on this rig.

        Two simulators (or controllers) on the same keys would both drive the
        loop; the second one is refused, naming the first. A peer session
        learns the liveliness tokens of the others only some time after it
        opened, so the status query (routed at once) is asked as well.

        Two instances starting at the same moment both find no status and no
        ``alive`` token (neither is declared before set-up ends). Each has
        declared a claim ``claim/<instance>/<stamp>`` first (:meth:`start`), so
        each sees the other's claim: the later stamp gives way, the earlier
        starts.
        """
        other = None
        # Asked again until the window closes (see DOUBLE_START_CHECK_S).
        deadline = time.monotonic() + DOUBLE_START_CHECK_S
        while True:
            for reply in self.session.get(self.keys.status(self.instance), timeout=DOUBLE_START_QUERY_TIMEOUT_S):
                if reply.ok is None:
                    continue
                try:
                    st = decode_strict(ServiceStatus, reply.ok.payload.to_bytes())
                except ValueError:
                    other = ""
                    continue
                connect = ", ".join(st.config.get("zenoh", {}).get("connect", [])) or "no endpoint"
                other = f" (version {st.package_version}, up {st.uptime_s:.0f} s, connected to {connect})"
                break
            if other is None:
                key = self.keys.alive(self.instance)
                if any(r.ok is not None
                       for r in self.session.liveliness().get(key, timeout=DOUBLE_START_QUERY_TIMEOUT_S)):
                    other = ""
            if other is None and self._claim_stamp is not None:
                claims = self.session.liveliness().get(self.keys.claim(self.instance),
                                                       timeout=DOUBLE_START_QUERY_TIMEOUT_S)
                stamps = [str(r.ok.key_expr).rsplit("/", 1)[1] for r in claims if r.ok is not None]
                if any(stamp < self._claim_stamp for stamp in stamps):
                    # Starting beside this one, or running and not yet seen by its status or token.
                    other = " (another instance claimed the name first)"
            if other is not None or time.monotonic() >= deadline:
                break
            time.sleep(DOUBLE_START_RETRY_S)
        if other is not None:
            raise AlreadyRunning(
                f"{self.instance} is already running on rig {self.keys.rig!r}{other}; stop it first "
                f"(or give this one another name: --set instance=NAME)")

    def start(self) -> None:
        """Refuse a double start, declare the common entities, then the service's own (:meth:`setup`)."""

        def on_status(query: Any) -> None:
            query.reply(self.keys.status(self.instance), encode(self.status()))

        # Fixed-width hex of the start time first: rival claims order by when they were made.
        self._claim_stamp = f"{time.time_ns():016x}{os.getpid():08x}{secrets.token_hex(4)}"
        self._declared.append(self.session.liveliness().declare_token(
            self.keys.claim(self.instance, self._claim_stamp)))
        self.refuse_double_start()
        self.setup()
        self._declared.append(self.session.declare_queryable(self.keys.status(self.instance), on_status))
        # Liveliness last: a service is announced only once it can serve.
        self._declared.append(self.session.liveliness().declare_token(self.keys.alive(self.instance)))
        log.info("%s up on rig %r", self.instance, self.keys.rig)

    def setup(self) -> None:
        """Declare subscriptions, publishers and commands (override)."""

    def run(self) -> None:
        """The service's main loop; the default waits for the stop event (override for loops)."""
        while not self.stop_event.wait(0.2):
            pass

    def safe_state(self) -> None:
        """Release outputs to a safe state (override where the service drives outputs)."""

    def close(self) -> None:
        self.stop_event.set()
        for worker in self._workers:
            worker.join(timeout=2.0)
        try:
            self.safe_state()
        finally:
            if self.hops is not None and self.settings.hop_trace_dir is not None:
                self.hops.save(self.settings.hop_trace_dir / f"{self.instance}.npz")
            self._closed = True
            for entity in reversed(self._declared):
                try:
                    entity.undeclare()
                except Exception:  # already gone with the session: nothing left to release
                    log.debug("undeclare failed", exc_info=True)
            self._declared.clear()


def configure_logging(level: str) -> None:
    logging.basicConfig(level=level, format="%(asctime)s %(levelname)s %(name)s: %(message)s")


def apply_scheduling(settings: ServiceSettings) -> None:
    """Apply CPU affinity, niceness and real-time priority before any thread exists, so all inherit them.

    A loop service on a busy machine (or a Raspberry Pi running a desktop) keeps
    its deadlines only if the scheduler lets it run when its sample arrives. If
    the process may not change its scheduling, it says so and runs as it is.
    """
    import os

    if settings.cpu_affinity:
        try:
            os.sched_setaffinity(0, set(settings.cpu_affinity))
        except (OSError, AttributeError) as exc:
            log.warning("cannot set CPU affinity %s: %s", settings.cpu_affinity, exc)
    if settings.nice:
        try:
            os.nice(settings.nice)
        except (OSError, AttributeError) as exc:
            log.warning("cannot add niceness %d: %s", settings.nice, exc)
    if settings.realtime_priority is not None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(settings.realtime_priority))
        except (OSError, AttributeError) as exc:
            log.warning("cannot set SCHED_FIFO priority %d: %s", settings.realtime_priority, exc)


class ServiceHost:
    """Several services in one process, sharing one Zenoh session (composition).

    Each service is built, set up and run exactly as in a process of its own:
    its :meth:`Service.run` gets a thread, its subscriptions their workers.
    With ``intra_process`` (the default) the services share a
    :class:`~eha.intraprocess.LocalBus`: a message one publishes reaches the
    others' subscriptions of that key as the object, and goes to Zenoh for every
    subscriber outside the process, so the recorder, the detector and outside
    tools still see every message. Without it, Zenoh delivers within the session
    (its callback threads, encoded and decoded as across processes). Either way a
    subscriber's handler runs on a thread of its own, never inside the
    publisher's ``publish`` (unless it asked to, :meth:`Service.subscribe`): a
    component that hangs in its handler cannot stop the actuator side's own loop
    thread, whose guard then trips on its timeout as it would across processes.
    """

    def __init__(self, specs: list[tuple[type[Service], ServiceSettings]], session: Any,
                 intra_process: bool = True) -> None:
        self.services = [cls(settings, session) for cls, settings in specs]
        if intra_process and len(self.services) > 1:
            bus = LocalBus()
            for service in self.services:
                service.local_bus = bus
        self._threads: list[threading.Thread] = []
        self.stop_event = threading.Event()

    def start(self) -> None:
        for service in self.services:
            service.start()

    def _run(self, service: Service) -> None:
        try:
            service.run()
        except Exception:
            log.exception("%s: run failed; stopping the process", service.instance)
        finally:
            # One component ending ends the process, as a process of its own would end.
            self.stop_event.set()

    def run(self) -> None:
        """Run every service's loop in its own thread until :meth:`stop` or one of them ends."""
        for service in self.services:
            thread = threading.Thread(target=self._run, args=(service,), name=f"{service.name}:run", daemon=True)
            self._threads.append(thread)
            thread.start()
        while not self.stop_event.wait(0.2):  # a timed wait: signal handlers run in this thread
            pass
        self.stop()
        for thread in self._threads:
            thread.join(timeout=5.0)

    def stop(self) -> None:
        self.stop_event.set()
        for service in self.services:
            service.stop_event.set()

    def close(self) -> None:
        """Close in reverse start order; every service reaches its safe state even if another fails."""
        self.stop()
        errors = []
        for service in reversed(self.services):
            try:
                service.close()
            except Exception as exc:
                log.exception("%s: close failed", service.instance)
                errors.append(exc)
        if errors:
            raise errors[0]


#: Switch interval of every service process [s] (see :func:`run_services`; docs/architecture.md).
GIL_SWITCH_INTERVAL_S = 2.5e-4


def _one_process_settings(specs: list[tuple[type[Service], ServiceSettings]]) -> ServiceSettings:
    """The settings that belong to the process rather than a service must agree across its services."""
    first = specs[0][1]
    for cls, settings in specs[1:]:
        for name in ("zenoh", "realtime_priority", "cpu_affinity", "nice", "intra_process"):
            if getattr(settings, name) != getattr(first, name):
                raise ValueError(f"{name} of {cls.name} differs from that of {specs[0][0].name}: "
                                 "services in one process share one session and one scheduling")
    return first


class _StopDuringStart(Exception):
    """SIGINT/SIGTERM arrived while the services were still starting."""


def _with_role(settings: ServiceSettings, role: str) -> ServiceSettings:
    """A secure service authenticates as its role unless told otherwise (eha.security.ROLES)."""
    from .zenoh_config import SecuritySettings

    security = SecuritySettings(**{**settings.zenoh.security.model_dump(exclude={"password_file"}), "user": role})
    return settings.model_copy(update={"zenoh": settings.zenoh.model_copy(update={"security": security})})


def run_services(specs: list[tuple[type[Service], ServiceSettings]]) -> int:
    """Open one Zenoh session, run the services until SIGINT/SIGTERM, shut down cleanly."""
    import sys

    import zenoh

    from .zenoh_config import to_zenoh_config

    process = _one_process_settings(specs)
    configure_logging(min((s.log_level for _, s in specs), key=lambda level: logging.getLevelName(level)))
    apply_scheduling(process)
    # A thread that wants the interpreter waits up to the switch interval for the one holding it
    # (5 ms by default: five periods at 1 kHz). Loop threads, Zenoh's delivery threads and the
    # hand-off of subscribe_latest pass the interpreter to each other every period.
    sys.setswitchinterval(GIL_SWITCH_INTERVAL_S)
    names = "+".join(cls.name for cls, _ in specs)
    if process.zenoh.security.enabled and process.zenoh.security.user is None:
        roles = {cls.role(settings) for cls, settings in specs}
        if len(roles) > 1:
            # One session authenticates once: services of different roles cannot share it unnamed.
            log.error("%s: one session has one role; these services have %s: set zenoh.security.user",
                      names, ", ".join(sorted(roles)))
            return 2
        specs = [(cls, _with_role(settings, cls.role(settings))) for cls, settings in specs]
        process = specs[0][1]
    with zenoh.open(to_zenoh_config(process.zenoh)) as session:
        if process.zenoh.security.enabled:
            from .security import InsecureConfig, require_secure_hub

            try:
                if process.zenoh.mode != "client":
                    raise InsecureConfig("a secure service joins the hub as a client (the hub is `eha hub`)")
                digest = require_secure_hub(session, process.zenoh.rig)
            except InsecureConfig as exc:
                log.error("%s refuses to start secure: %s", names, exc)
                return 3
            log.info("%s: secure as %r via %s: the hub enforces access control %s", names,
                     process.zenoh.security.user, ", ".join(process.zenoh.connect), digest)
        host = ServiceHost(specs, session, intra_process=process.intra_process)

        starting = True

        def on_signal(signum: int, _frame: Any) -> None:
            log.info("%s: signal %d, stopping", names, signum)
            host.stop()
            if starting:
                # Set-up (kernel warm-up, declarations) can take seconds on a busy machine:
                # abandon it now rather than finish starting only to stop.
                raise _StopDuringStart

        previous = {sig: signal.signal(sig, on_signal) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            try:
                host.start()
                starting = False
            except AlreadyRunning as exc:
                log.error("%s", exc)
                return ALREADY_RUNNING_EXIT
            except _StopDuringStart:
                return 0
            host.run()
        finally:
            host.close()
            for sig, handler in previous.items():
                signal.signal(sig, handler)
    return 0


def run_service(service_cls: type[Service], settings: ServiceSettings) -> int:
    """Open the Zenoh session, run ``service_cls`` until SIGINT/SIGTERM, shut down cleanly."""
    return run_services([(service_cls, settings)])


def service_main(service_cls: type[Service], settings_cls: type[ServiceSettings], argv: list[str] | None = None) -> int:
    """Command-line entry of a service: ``--config FILE``, ``--set key=value``, common shortcuts.

    ``python -m eha.services.<name>`` and ``eha run <name>`` both end here.
    Invalid settings exit with status 2 and the validation message.
    """
    return compose_main([(service_cls, settings_cls)], argv)


def compose_main(classes: list[tuple[type[Service], type[ServiceSettings]]], argv: list[str] | None = None) -> int:
    """Command-line entry of one process running ``classes`` (``eha run simulator+controller``).

    Every service reads the same options; ``--set NAME:key=value`` and a
    ``[services.NAME]`` table of the config file apply to service NAME only.
    """
    import argparse
    import json
    from pathlib import Path

    from pydantic import ValidationError

    from .settings import load_settings

    names = "+".join(cls.name for cls, _ in classes)
    parser = argparse.ArgumentParser(prog=f"eha run {names}", description=classes[0][0].__doc__ if len(classes) == 1
                                     else f"{names} in one process, sharing one Zenoh session")
    parser.add_argument("--config", type=Path, help="TOML settings file")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="[SERVICE:]KEY=VALUE",
                        help="override one setting, e.g. --set zenoh.rig=bench2 or --set simulator:rate_hz=500 "
                             "(repeatable)")
    parser.add_argument("--rig", help="rig name (zenoh.rig)")
    parser.add_argument("--connect", action="append", help="endpoint to connect to (repeatable)")
    parser.add_argument("--listen", action="append", help="endpoint to listen on (repeatable)")
    parser.add_argument("--mode", choices=("peer", "client", "router"), help="zenoh session mode")
    args = parser.parse_args(argv)
    overrides = list(args.overrides)
    if args.rig:
        overrides.append(f"zenoh.rig={args.rig}")
    if args.mode:
        overrides.append(f"zenoh.mode={args.mode}")
    for name in ("connect", "listen"):
        if getattr(args, name):
            overrides.append(f"zenoh.{name}={json.dumps(getattr(args, name))}")
    specs = []
    for service_cls, settings_cls in classes:
        try:
            specs.append((service_cls, load_settings(settings_cls, args.config, overrides, service=service_cls.name)))
        except (ValidationError, ValueError, OSError) as exc:
            print(f"invalid settings for {service_cls.name}: {exc}")
            return 2
    try:
        _one_process_settings(specs)
    except ValueError as exc:
        print(f"cannot run {names} in one process: {exc}")
        return 2
    return run_services(specs)
