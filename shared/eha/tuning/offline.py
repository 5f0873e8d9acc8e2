"""Offline FOPID tuning: the MNM search over simulated closed-loop runs.

:func:`tune_offline` minimises the eq-61 objective of an
:class:`~eha.tuning.objective.ObjectiveConfig` over the Table 5.1 box with
:func:`eha.optim.mnm.minimize_mnm`, records every evaluation and hands a
:class:`Progress` to the caller at every MNM checkpoint (so the CLI can show
progress and write the result file, which is also the checkpoint).
:func:`run_search` is the driver shared with the online tuner.

Examples
--------
>>> from eha.tuning.objective import ObjectiveConfig
>>> res = tune_offline(ObjectiveConfig(profile="step-0.05"), restarts=1, max_iter=2)
>>> res.state.nfev > 0, res.stop_reason
(True, 'max_restarts')
"""

from __future__ import annotations

import concurrent.futures as cf
from dataclasses import dataclass
from typing import Callable, Literal

import numpy as np

from eha.optim.mnm import MNMState, minimize_mnm
from eha.tuning.objective import LOWER, UPPER, ObjectiveConfig, SimObjective
from eha.tuning.results import TuningResult

__all__ = ["Progress", "initial_result", "run_search", "tune_offline"]


@dataclass
class Progress:
    """What a checkpoint callback sees; :meth:`result` builds the resumable result."""

    nfev: int
    f_best: float | None
    run: int
    restarts: int
    _snapshot: Callable[[], TuningResult]

    def result(self) -> TuningResult:
        return self._snapshot()


class _Recorder:
    """Calls the objective and logs ``[*x, f]`` rows, in evaluation order, in the calling process."""

    def __init__(self, fun, rows: list[list[float]], executor: cf.Executor | None) -> None:
        self.fun, self.rows, self.executor = fun, rows, executor

    def __call__(self, x) -> float:
        f = float(self.fun(x))
        self.rows.append([*map(float, x), f])
        return f

    def map(self, _fun, points):
        points = list(points)
        values = list(self.executor.map(self.fun, points)) if self.executor else [self.fun(p) for p in points]
        for x, f in zip(points, values):
            self.rows.append([*map(float, x), float(f)])
        return values


def run_search(
    fun: Callable[[np.ndarray], float],
    template: TuningResult,
    *,
    workers: int = 1,
    max_fev: int | None = None,
    x0=None,
    on_checkpoint: Callable[[Progress], bool | None] | None = None,
) -> TuningResult:
    """Run or resume the MNM search described by ``template``.

    ``x0`` (a :data:`~eha.tuning.objective.PARAM_ORDER` vector) starts the
    first run there instead of at the box centre (ignored on resume).

    ``template.state`` is resumed unless its phase is ``"start"``;
    ``template.evaluations`` is continued.  ``on_checkpoint(progress)``
    returning true stops the search (stop reason ``"callback"``; the result
    is resumable).  Penalised values are finite (the objective never returns
    NaN), so the MNM penalty is only a backstop.
    """
    rows = [list(r) for r in template.evaluations]
    executor = cf.ProcessPoolExecutor(workers) if workers > 1 else None
    rec = _Recorder(fun, rows, executor)
    resume = None if template.state.phase == "start" else template.state
    if resume is not None:
        x0 = None

    def snapshot(state, stop=""):
        return template.model_copy(update={"state": state, "evaluations": rows[:state.nfev],
                                           "stop_reason": stop})

    def callback(state):
        if on_checkpoint is None:
            return None
        return on_checkpoint(Progress(state.nfev, state.f_best, len(state.runs) + (state.phase != "done"),
                                      template.restarts, lambda: snapshot(state)))

    try:
        res = minimize_mnm(rec, list(zip(template.lower, template.upper)), max_iter=template.max_iter,
                           max_restarts=template.restarts, max_fev=max_fev, seed=template.seed, x0=x0,
                           workers=rec.map, callback=callback, resume=resume)
    finally:
        if executor is not None:
            executor.shutdown()
    stop = "" if res.stop_reason in ("callback", "max_fev") else res.stop_reason
    out = snapshot(res.state, stop)
    # A budget stop keeps the evaluations of the interrupted step (replayed on resume).
    return out.model_copy(update={"evaluations": rows[:res.state.nfev + len(res.state.pending_f)]})


def initial_result(config: ObjectiveConfig, mode: Literal["offline", "online"], *, restarts: int,
                   max_iter: int, seed: int = 0) -> TuningResult:
    """An empty result (phase ``start``) for a new search."""
    state = MNMState(lower=list(LOWER), upper=list(UPPER), beta=10.0, seed=seed, max_vertices=64,
                     memory_tol=1e-3, bound_handling="guin", penalty=1e30, when_exhausted="stop",
                     phase="start", start=[], origin="centre", alpha=[])
    return TuningResult(mode=mode, objective=config, restarts=restarts, max_iter=max_iter, seed=seed,
                        state=state)


def tune_offline(
    config: ObjectiveConfig,
    *,
    restarts: int = 20,
    max_iter: int = 500,
    seed: int = 0,
    workers: int = 1,
    max_fev: int | None = None,
    x0=None,
    resume: TuningResult | None = None,
    on_checkpoint: Callable[[Progress], bool | None] | None = None,
) -> TuningResult:
    """Tune a FOPID on the simulation of ``config`` (thesis section 5.3, Table 5.1).

    Parameters
    ----------
    config : ObjectiveConfig
        Case weights, target (healthy or leakage), profile, envelope.
    restarts, max_iter : int
        R and N_max (Table 5.1 simulation: 20 and 500).  On resume they may be
        raised (they apply to totals).
    seed : int
        MNM seed.
    workers : int
        Processes evaluating the batches (initial simplex, shrink, projections).
    max_fev : int, optional
        Evaluation budget of this call (over the totals); the result is resumable.
    x0 : array_like, optional
        Start of the first run (default: the box centre, eq 53).
    resume : TuningResult, optional
        A result file's content to continue; its objective and seed are used.
    on_checkpoint : callable, optional
        ``on_checkpoint(progress)`` at every MNM checkpoint; true stops.
    """
    if resume is not None:
        if resume.mode != "offline":
            raise ValueError("an online result cannot be resumed offline")
        template = resume.model_copy(update={"restarts": restarts, "max_iter": max_iter})
    else:
        template = initial_result(config, "offline", restarts=restarts, max_iter=max_iter, seed=seed)
    return run_search(SimObjective(template.objective), template, workers=workers, max_fev=max_fev,
                      x0=x0, on_checkpoint=on_checkpoint)

