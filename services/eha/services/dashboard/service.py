"""Dashboard service: a live web page of the rig (``eha dashboard``, ``eha run dashboard``).

It subscribes the rig's streams through :class:`~eha.services.dashboard.ingest.Ingest`
(decimated inside Zenoh by ring channels, decoded by one worker) and serves, with
starlette on uvicorn, one page (``static/index.html``, charts by the vendored
uPlot) on ``http`` (loopback ``127.0.0.1:8050`` by default).  Each browser gets
a websocket that pushes at most ``frame_hz`` frames a second, each only after
the page acknowledged the previous one: the new chart rows since that
browser's cursor (so a slow browser gets fewer, larger frames, never a backlog
and never a gap), new events and the newest values.

Read-only is the default: the page has no control and ``POST /api/action``
answers 403.  With ``operator=true`` (``eha dashboard --operator``) the page
offers the actions of :mod:`eha.services.dashboard.actions`, each behind a
confirmation, and shows the service's acknowledgement or refusal.  On a secure
hub a read-only dashboard authenticates as ``viewer`` (it may read, not
command) and an operator dashboard as ``operator`` (:meth:`DashboardService.role`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import socket
import threading
import time
from pathlib import Path
from typing import Any

from pydantic import Field

from eha import __version__
from eha.client import request
from eha.service import Service, service_main
from eha.settings import ServiceSettings

from .actions import ACTIONS, BadAction, build_request
from .ingest import Ingest
from .state import DashState

log = logging.getLogger(__name__)
STATIC = Path(__file__).with_name("static")


class DashboardSettings(ServiceSettings):
    http: str = Field(default="127.0.0.1:8050", pattern=r"^[^\s:]+:\d{1,5}$",
                      description="HOST:PORT the page is served on (loopback by default)")
    operator: bool = Field(default=False, description="offer operator actions (inject, load, arm, ...)")
    frame_hz: float = Field(default=30.0, gt=0, le=30.0, description="highest frame rate pushed to a browser")
    ingest_hz: float = Field(default=50.0, gt=0, le=200.0, description="rows per second taken from a 1 kHz stream")
    fault_ring: int = Field(default=64, ge=1, description="fault/dof statuses Zenoh holds between two ingest rounds")
    status_period_s: float = Field(default=1.0, ge=0.2, le=10.0, description="status queryable poll period")
    history_s: float = Field(default=600.0, ge=10.0, le=3600.0, description="sample time kept for the charts")
    action_timeout_s: float = Field(default=3.0, gt=0, le=30.0, description="wait for an action's acknowledgement")
    browser_timeout_s: float = Field(default=60.0, ge=5.0, le=600.0,
                                     description="a browser that takes a frame or acknowledges it no faster is gone")
    record_dir: str = Field(default="recordings", description="directory the page proposes for a recording")


class DashboardService(Service):
    """Live web dashboard of one rig (read-only unless ``operator``)."""

    name = "dashboard"
    counter_names = ("browser_timeouts",)

    @classmethod
    def role(cls, settings: DashboardSettings) -> str:
        # Operator actions need operator credentials; read-only is the viewer role (observer's rights).
        return "operator" if settings.operator else super().role(settings)

    def __init__(self, settings: DashboardSettings, session: Any) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self.state = DashState(span_s=settings.history_s, own_instance=self.instance)
        self.lock = threading.Lock()
        self.ingest = Ingest(session, self.keys, self.state, self.lock, settings.ingest_hz,
                             settings.fault_ring, settings.status_period_s)
        self.clients = 0
        self.frames_sent = 0
        self._socket: socket.socket | None = None

    # -- service ------------------------------------------------------------------------
    def setup(self) -> None:
        host, _, port = self.cfg.http.rpartition(":")
        sock = socket.socket(socket.AF_INET6 if ":" in host else socket.AF_INET)
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            sock.bind((host, int(port)))
        except OSError as exc:
            sock.close()
            raise SystemExit(f"dashboard: cannot listen on http://{self.cfg.http}: {exc.strerror}") from None
        # Listening before the liveliness token is declared: a browser that connects as soon as the
        # service is announced waits in the backlog until uvicorn accepts.
        sock.listen(128)
        self._socket = sock
        self._declared.extend(self.ingest.declare())
        self.start_worker(lambda: self.ingest.decode_loop(self.stop_event), "decode")
        self.start_worker(lambda: self.ingest.status_loop(self.stop_event), "status")

    def status(self):
        st = super().status()
        counters = dict(st.counters)
        counters.update(self.ingest.snapshot_counters())
        counters.update(browsers=self.clients, frames_sent=self.frames_sent)
        return st.model_copy(update={"counters": counters})

    def run(self) -> None:
        import uvicorn

        # The websocket's own keep-alive gives a page as long as the frame protocol does (a page
        # starved of CPU answers pings late too); uvicorn's default would drop it after 20 s.
        server = uvicorn.Server(uvicorn.Config(self.app(), log_level="warning", lifespan="off",
                                               ws_ping_timeout=self.cfg.browser_timeout_s))
        web = threading.Thread(target=server.run, kwargs={"sockets": [self._socket]}, name="dashboard:web",
                               daemon=True)
        web.start()
        log.info("dashboard of rig %r on http://%s/%s", self.keys.rig, self.cfg.http,
                 " (operator)" if self.cfg.operator else " (read-only)")
        while not self.stop_event.wait(0.2):
            if not web.is_alive():
                raise SystemExit("dashboard: the web server stopped")
        server.should_exit = True
        web.join(timeout=5.0)

    # -- web ----------------------------------------------------------------------------
    def config(self) -> dict[str, Any]:
        return {
            "rig": self.keys.rig, "operator": self.cfg.operator, "version": __version__,
            "hub": self.settings.zenoh.connect, "frame_hz": self.cfg.frame_hz, "history_s": self.cfg.history_s,
            "stale_s": self.state.stale_s, "record_dir": self.cfg.record_dir,
            "actions": {name: a.label for name, a in ACTIONS.items()} if self.cfg.operator else {},
        }

    def act(self, name: str, args: dict[str, Any]) -> tuple[int, dict[str, Any]]:
        """Run one operator action (blocking: called from the web thread pool)."""
        if not self.cfg.operator:
            return 403, {"ok": False, "service": "dashboard",
                         "message": "read-only dashboard: start it with --operator to act on the rig"}
        try:
            domain, verb, req = build_request(name, args)
        except BadAction as exc:
            return 400, {"ok": False, "service": "dashboard", "message": f"not sent: {exc}"}
        try:
            ack = request(self.session, self.keys.command(domain, verb), req, timeout=self.cfg.action_timeout_s)
            out = {"ok": ack.ok, "service": ack.service, "message": ack.message}
        except (TimeoutError, RuntimeError) as exc:
            out = {"ok": False, "service": "", "message": str(exc)}
        self.count(f"action_{'ok' if out['ok'] else 'refused'}:{name}")
        verdict = "acknowledged" if out["ok"] else "refused"
        with self.lock:
            self.state.event(time.time(), "operator",
                             f"{ACTIONS[name].label}: {out['service'] or 'no answer'} {verdict}: {out['message']}")
        return 200, out

    def app(self):
        from starlette.applications import Starlette
        from starlette.concurrency import run_in_threadpool
        from starlette.requests import Request as HttpRequest
        from starlette.responses import FileResponse, JSONResponse
        from starlette.routing import Mount, Route, WebSocketRoute
        from starlette.staticfiles import StaticFiles
        from starlette.websockets import WebSocket, WebSocketDisconnect

        async def index(_: HttpRequest):
            return FileResponse(STATIC / "index.html", headers={"Cache-Control": "no-store"})

        async def config(_: HttpRequest):
            return JSONResponse(self.config())

        async def state(_: HttpRequest):
            with self.lock:
                summary = self.state.summary(time.time())
            return JSONResponse(summary)

        async def action(req: HttpRequest):
            try:
                body = await req.json()
                name, args = body["action"], body.get("args", {})
                if not isinstance(name, str) or not isinstance(args, dict):
                    raise TypeError("action must be a string and args an object")
            except (ValueError, KeyError, TypeError) as exc:
                return JSONResponse({"ok": False, "service": "dashboard", "message": f"bad request: {exc}"}, 400)
            code, out = await run_in_threadpool(self.act, name, args)
            return JSONResponse(out, code)

        async def stream(ws: WebSocket):
            await ws.accept()
            self.clients += 1
            cursors: dict[str, int] = {}
            period = 1.0 / self.cfg.frame_hz
            gone_s = self.cfg.browser_timeout_s
            last_sent = 0.0
            try:
                while not self.stop_event.is_set():
                    started = time.monotonic()
                    with self.lock:
                        frame, cursors = self.state.frame(cursors, time.time())
                    # Nothing new: a heartbeat twice a second keeps liveliness and staleness current.
                    if frame["series"] or frame["events"] or frame["reset"] or started - last_sent >= 0.5:
                        frame["server_wall"] = time.time()
                        await asyncio.wait_for(ws.send_text(json.dumps(frame, separators=(",", ":"))), gone_s)
                        self.frames_sent += 1
                        last_sent = started
                        # One frame in flight: the page acknowledges each once it has drawn it, so a
                        # slow page gets fewer, larger frames instead of a backlog in the socket. A page
                        # starved of CPU may take seconds: dropping it would make it start again from
                        # the whole history, which takes longer still.
                        await asyncio.wait_for(ws.receive_text(), gone_s)
                    await asyncio.sleep(max(0.0, period - (time.monotonic() - started)))
            except asyncio.TimeoutError:
                self.count("browser_timeouts")
                log.info("a browser took no frame for %g s: its socket is closed", gone_s)
            except (WebSocketDisconnect, RuntimeError):
                pass  # the browser went away (a closed tab, a reload)
            finally:
                self.clients -= 1

        return Starlette(routes=[
            Route("/", index),
            Route("/api/config", config),
            Route("/api/state", state),
            Route("/api/action", action, methods=["POST"]),
            WebSocketRoute("/ws", stream),
            Mount("/static", StaticFiles(directory=STATIC), name="static"),
        ])


def main(argv: list[str] | None = None) -> int:
    return service_main(DashboardService, DashboardSettings, argv)
