"""Tuner service: hosts online MNM tuning of the controller's FOPID, commanded over Zenoh.

Commands (``eha/<rig>/tuner/cmd/<verb>``):

``start`` {case, target, restarts, max_iter, seed, profile, apply, max_fev, result, x0, limits}
    starts an online tuning (:func:`eha.tuning.online.tune_online`) in a
    worker thread; refused while one runs.  ``result`` (optional) is a path
    on the tuner's machine for the result file, written at checkpoints and
    resumed if it exists; ``x0`` [Kp, Ki, Kd, mu, lam] starts the first
    run there; ``limits`` overrides the
    :class:`~eha.tuning.objective.SafetyLimits` fields.  ``apply`` (default true) leaves the best gains on
    the controller; otherwise its previous gains are restored.
``stop``
    ends the running tuning; the controller's previous gains are restored
    (the worker's ``finally``), the result so far is kept.
``status``
    progress: ``state`` (idle, running, done, stopped, failed), ``nfev``,
    ``f_best``, ``run``, ``restarts``, ``best`` (gains), ``detail``.

The progress is also in the status queryable's ``config.progress``.  The
tuner's liveliness token ``eha/<rig>/alive/tuner`` is the owner of trial
gains when ``online.trial_gains`` is on, so a controller with the trial
wiring reverts the candidate if this process dies.
"""

from __future__ import annotations

import logging
import threading
import time
from pathlib import Path
from typing import Any, Literal

from pydantic import BaseModel, ConfigDict, Field

from eha.messages import Request, ServiceStatus
from eha.service import Service, service_main
from eha.settings import ServiceSettings
from eha.tuning.objective import ObjectiveConfig, SafetyLimits
from eha.tuning.online import OnlineSettings, tune_online
from eha.tuning.results import best_params, load_result, save_result

log = logging.getLogger(__name__)


class TunerSettings(ServiceSettings):
    online: OnlineSettings = Field(default_factory=OnlineSettings)
    checkpoint_every_s: float = Field(default=5.0, gt=0, description="result-file write interval")


class StartArgs(BaseModel):
    """Arguments of ``tuner/cmd/start``."""

    model_config = ConfigDict(extra="forbid")

    case: Literal[1, 2, 3] = 3
    target: str = "healthy"
    profile: str = "dig-and-dump"
    restarts: int = Field(6, ge=1)
    max_iter: int = Field(100, ge=1)
    seed: int = 0
    max_fev: int | None = Field(None, ge=1)
    apply: bool = True
    result: str = ""
    x0: tuple[float, float, float, float, float] | None = None
    limits: SafetyLimits = Field(default_factory=SafetyLimits)


class TunerService(Service):
    """Online FOPID tuning on request."""

    name = "tuner"

    def __init__(self, settings: TunerSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self._lock = threading.Lock()
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._progress: dict[str, Any] = {"state": "idle", "detail": ""}

    def setup(self) -> None:
        self.command("tuner", "start", self._cmd_start)
        self.command("tuner", "stop", self._cmd_stop)
        self.command("tuner", "status", self._cmd_status)

    def _set(self, **kv: Any) -> None:
        with self._lock:
            self._progress.update(kv)

    def progress(self) -> dict[str, Any]:
        with self._lock:
            return dict(self._progress)

    def _cmd_start(self, req: Request):
        args = StartArgs(**req.args)
        config = ObjectiveConfig(case=args.case, target=args.target, profile=args.profile, limits=args.limits)
        with self._lock:
            if self._thread is not None and self._thread.is_alive():
                return self.ack(False, "a tuning is running; stop it first", **self._progress)
            self._stop = threading.Event()
            self._progress = {"state": "running", "detail": "", "nfev": 0, "f_best": None, "run": 1,
                              "restarts": args.restarts, "best": None}
            self._thread = threading.Thread(target=self._work, args=(args, config, self._stop),
                                            name="tuning", daemon=True)
            self._thread.start()
        self.count("tunings")
        return self.ack(True, f"tuning case {args.case} {args.target} on {args.profile!r}", **self.progress())

    def _cmd_stop(self, req: Request):
        thread = self._thread
        if thread is None or not thread.is_alive():
            return self.ack(False, "no tuning is running", **self.progress())
        # Not joined here: the worker needs the session's callbacks to restore the gains.
        self._stop.set()
        self._set(detail="stopping")
        return self.ack(True, "stopping; the previous gains will be restored", **self.progress())

    def _cmd_status(self, req: Request):
        return self.ack(True, self.progress()["state"], **self.progress())

    def _work(self, args: StartArgs, config: ObjectiveConfig, stop: threading.Event) -> None:
        path = Path(args.result) if args.result else None
        resume = load_result(path) if path is not None and path.exists() else None
        last = [time.monotonic()]
        latest = []

        def on_checkpoint(p) -> None:
            latest[:] = [p]
            self._set(nfev=p.nfev, f_best=p.f_best, run=p.run)
            if path is not None and time.monotonic() - last[0] >= self.cfg.checkpoint_every_s:
                last[0] = time.monotonic()
                save_result(path, p.result())

        try:
            res = tune_online(self.session, self.keys, config, restarts=args.restarts, max_iter=args.max_iter,
                              seed=args.seed, settings=self.cfg.online, owner=self.keys.alive(self.instance),
                              resume=resume, apply_best=args.apply, max_fev=args.max_fev, x0=args.x0, stop=stop,
                              on_checkpoint=on_checkpoint)
        except (KeyboardInterrupt, Exception) as exc:
            if path is not None and latest:
                save_result(path, latest[0].result())  # resumable from the last checkpoint
            if isinstance(exc, KeyboardInterrupt):
                self._set(state="stopped", detail="stopped by request; previous gains restored")
            else:
                log.exception("tuning failed")
                self._set(state="failed", detail=f"{type(exc).__name__}: {exc}")
            return
        if path is not None:
            save_result(path, res)
        params, of = best_params(res)
        self._set(state="done", nfev=res.state.nfev, f_best=of, best=params.model_dump(),
                  detail=f"stop: {res.stop_reason or 'budget'}" + ("; best gains applied" if args.apply else ""))

    def status(self) -> ServiceStatus:
        st = super().status()
        return st.model_copy(update={"config": {**st.config, "progress": self.progress()}})

    def safe_state(self) -> None:
        thread = self._thread
        if thread is not None and thread.is_alive():
            self._stop.set()
            thread.join(self.cfg.online.command_timeout_s * 3)


def main(argv: list[str] | None = None) -> int:
    return service_main(TunerService, TunerSettings, argv)
