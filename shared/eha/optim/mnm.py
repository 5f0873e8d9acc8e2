"""Modified Nelder-Mead (MNM): bounded, globalised by deterministic restarts.

The local search is the Nelder-Mead simplex method [1]_ with the standard
acceptance tests of Lagarias et al. [2]_ and Guin's treatment of box bounds
[3]_: a trial point that leaves the box is moved halfway toward the centroid
until it is inside, so the objective is never evaluated outside the bounds.
The search is globalised as in Butt et al. [4]_ (thesis section 5.2, eqs
53-60): after each run the local minimiser :math:`X_0` is projected toward
each vertex :math:`V` of the box, :math:`P = X_c + (V - X_c)/2 - (X_0 - X_c)/2`
(the midpoint between the vertex and the reflection of :math:`X_0` through the
box centre :math:`X_c`); the best projected point that is not yet in the
memory of start points starts the next run.

Every step between two evaluations is a *checkpoint* at which the complete
search is described by an :class:`MNMState`, a JSON-serialisable pydantic
model: a search can be stopped (callback, evaluation budget, restart cap) and
resumed later with the same trajectory as an uninterrupted run.

References
----------
.. [1] J. A. Nelder and R. Mead, "A simplex method for function
   minimization", The Computer Journal 7(4), 308-313, 1965.
.. [2] J. C. Lagarias, J. A. Reeds, M. H. Wright and P. E. Wright,
   "Convergence properties of the Nelder-Mead simplex method in low
   dimensions", SIAM J. Optim. 9(1), 112-147, 1998.
.. [3] J. A. Guin, "Modification of the complex method of constrained
   optimization", The Computer Journal 10(4), 416-417, 1968.
.. [4] K. Butt, R. A. Rahman, N. Sepehri and S. Filizadeh, "Globalized and
   bounded Nelder-Mead algorithm with deterministic restarts for tuning
   controller parameters: Method and application", Optimal Control
   Applications and Methods 38, 1042-1055, 2017.
.. [5] M. A. Luersen and R. Le Riche, "Globalized Nelder-Mead method for
   engineering optimization", Computers & Structures 82, 2004.
"""

from __future__ import annotations

import concurrent.futures as cf
import math
from typing import Any, Callable, Iterable, Literal, Sequence

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

__all__ = [
    "REFLECTION",
    "EXPANSION",
    "CONTRACTION",
    "SHRINK",
    "DEFAULT_PENALTY",
    "StopRule",
    "RunRecord",
    "MNMState",
    "MNMResult",
    "minimize_mnm",
    "box_vertices",
    "projected_points",
    "sparse_start",
    "initial_simplex",
    "simplex_steps",
    "guin_move",
    "project_move",
    "BOUND_HANDLERS",
]

# Nelder-Mead coefficients of the thesis (section 5.2, steps 2-7): the
# standard values of Nelder & Mead [1]_ and Lagarias et al. [2]_.
REFLECTION = 1.0
EXPANSION = 2.0
CONTRACTION = 0.5
SHRINK = 0.5

DEFAULT_PENALTY = 1e30
"""Value substituted for NaN/inf objective values (finite so that simplex
arithmetic and ordering stay defined; far above any meaningful cost)."""

StopRule = Literal[
    "xtol", "ftol", "max_iter", "f_target", "max_fev", "max_restarts", "memory", "callback"
]
"""Stopping rules. Per run: ``xtol`` (small simplex), ``ftol`` (function values
converged), ``max_iter`` (N_max iterations). Global: ``f_target`` (target value
reached), ``max_fev`` (evaluation budget), ``max_restarts`` (R runs done),
``memory`` (every projected point already used as a start), ``callback``."""


# --------------------------------------------------------------------------
# Bound handling (dispatch table)
# --------------------------------------------------------------------------


def guin_move(x, centroid, lower, upper):
    """Move ``x`` halfway toward ``centroid`` until it lies in the box [3]_.

    Repeated halving is done in closed form: the number of halvings ``k`` is
    the smallest with ``centroid + (x - centroid)/2**k`` inside the box. If the
    centroid itself lies on a violated bound no halving can help and ``x`` is
    projected onto the box instead.

    Parameters
    ----------
    x, centroid : ndarray, shape (n,)
        Trial point and the (feasible) centroid it was generated from.
    lower, upper : ndarray, shape (n,)
        Box bounds.

    Returns
    -------
    ndarray, shape (n,)
        A point inside ``[lower, upper]``.
    """
    over = x > upper
    under = x < lower
    if not (over.any() or under.any()):
        return x
    d = x - centroid
    t = 1.0
    if over.any():
        t = min(t, float(np.min((upper[over] - centroid[over]) / d[over])))
    if under.any():
        t = min(t, float(np.min((lower[under] - centroid[under]) / d[under])))
    if t > 0.0:
        x = centroid + d * 2.0 ** -math.ceil(math.log2(1.0 / t))
    # The clip removes round-off and handles a centroid on the bound (t == 0).
    return np.clip(x, lower, upper)


def project_move(x, centroid, lower, upper):
    """Project ``x`` onto the box (componentwise clip; as in GBNM [5]_).

    ``centroid`` is unused; the signature matches :func:`guin_move`.
    """
    del centroid
    return np.clip(x, lower, upper)


BOUND_HANDLERS: dict[str, Callable] = {"guin": guin_move, "project": project_move}
"""Bound handling methods selectable by ``minimize_mnm(bound_handling=...)``."""


# --------------------------------------------------------------------------
# Geometry of the restarts (thesis eqs 53-60)
# --------------------------------------------------------------------------


def simplex_steps(start, lower, upper, beta, *, first_run):
    """Signed edge lengths :math:`\\alpha_i` of the initial simplex (eqs 54, 60).

    Parameters
    ----------
    start : ndarray, shape (n,)
        First vertex of the simplex.
    lower, upper : ndarray, shape (n,)
        Box bounds.
    beta : float
        Divisor of eq 54 (>= 2, so every vertex stays in the box).
    first_run : bool
        Eq 54 (``alpha_1 < 0``, others > 0) for the first run started at the
        box centre; otherwise eq 60: each step points toward the centre.

    Returns
    -------
    ndarray, shape (n,)
    """
    step = (upper - lower) / beta
    if first_run:
        signs = np.ones_like(step)
        signs[0] = -1.0
    else:
        signs = np.where(start > 0.5 * (lower + upper), -1.0, 1.0)
    return signs * step


def initial_simplex(start, alpha):
    """Initial simplex of eqs 53/59: ``start`` and ``start + alpha_i e_i``.

    Returns
    -------
    ndarray, shape (n + 1, n)
    """
    start = np.asarray(start, dtype=float)
    return np.vstack([start, start + np.diag(alpha)])


def box_vertices(n, *, max_vertices=None, rng=None):
    """Vertices of an n-box as booleans (``True`` = upper bound).

    All :math:`2^n` vertices when ``2**n <= max_vertices`` (or no cap), in
    binary order (bit ``j`` of the vertex index selects coordinate ``j``);
    otherwise ``max_vertices`` distinct vertices drawn with ``rng``.

    Returns
    -------
    ndarray of bool, shape (m, n)
    """
    if max_vertices is None or n < 63 and 2**n <= max_vertices:
        k = np.arange(2**n)[:, None]
        return ((k >> np.arange(n)) & 1).astype(bool)
    if rng is None:
        raise ValueError("sampling vertices needs an rng")
    chosen: dict[bytes, np.ndarray] = {}
    while len(chosen) < max_vertices:
        for row in rng.random((max_vertices, n)) < 0.5:
            chosen.setdefault(row.tobytes(), row)
            if len(chosen) == max_vertices:
                break
    return np.array(list(chosen.values()))


def projected_points(x_min, lower, upper, vertices):
    """Projections of a local minimiser toward box vertices (eqs 55-58).

    In coordinates centred on the box centre :math:`X_c` (eqs 56-58) the
    projection is :math:`\\hat P = \\hat V/2 - \\hat X_0/2`, i.e.
    :math:`P = X_c + (V - X_c)/2 - (X_0 - X_c)/2`: the midpoint between vertex
    :math:`V` and the reflection of :math:`X_0` through the centre. It is a
    convex combination of two points of the box, hence feasible.

    Parameters
    ----------
    x_min : ndarray, shape (n,)
        Local minimiser :math:`X_0` of the last run.
    lower, upper : ndarray, shape (n,)
        Box bounds.
    vertices : ndarray of bool, shape (m, n)
        From :func:`box_vertices`.

    Returns
    -------
    ndarray, shape (m, n)
    """
    centre = 0.5 * (lower + upper)
    v = np.where(vertices, upper, lower)
    return np.clip(centre + 0.5 * (v - centre) - 0.5 * (x_min - centre), lower, upper)


def sparse_start(memory, lower, upper, rng, *, n_candidates=10, width=0.1):
    """Random start far from the used ones (after GBNM's restarts [5]_).

    Draws ``n_candidates`` uniform points and returns the one where a
    Gaussian kernel density of the ``memory`` points (standard deviation
    ``width`` times the box width per coordinate) is lowest.

    Parameters
    ----------
    memory : ndarray, shape (m, n)
        Start points used so far.
    lower, upper : ndarray, shape (n,)
        Box bounds.
    rng : numpy.random.Generator
        Source of the candidates.

    Returns
    -------
    ndarray, shape (n,)
    """
    span = upper - lower
    cand = rng.uniform(lower, upper, (n_candidates, lower.size))
    z = (cand[:, None, :] - memory[None, :, :]) / (width * span)
    density = np.exp(-0.5 * np.sum(z * z, axis=-1)).sum(axis=1)
    return cand[int(np.argmin(density))]


# --------------------------------------------------------------------------
# State and result
# --------------------------------------------------------------------------


class RunRecord(BaseModel):
    """History of one local Nelder-Mead run.

    Attributes
    ----------
    start : list of float
        First vertex of the run's initial simplex.
    origin : {"centre", "x0", "projection", "random"}
        How the start was chosen: box centre (eq 53), user ``x0``, best
        fresh projected point P0 (eqs 55-60), or :func:`sparse_start`.
    x, fun : list of float, float
        Best vertex at the end of the run (the local minimiser X0).
    nfev : int
        Evaluations of the run (initial simplex and simplex steps).
    nfev_projection : int
        Evaluations of the projected points that chose this run's start.
    nit : int
        Nelder-Mead iterations of the run.
    stop : StopRule
        Rule that ended the run.
    """

    model_config = ConfigDict(extra="forbid")

    start: list[float]
    origin: Literal["centre", "x0", "projection", "random"]
    x: list[float]
    fun: float
    nfev: int
    nfev_projection: int
    nit: int
    stop: StopRule


class MNMState(BaseModel):
    """Complete, JSON-serialisable state of an MNM search at a checkpoint.

    The first group of fields fixes the trajectory and must match on resume;
    the rest is the progress. ``pending_x``/``pending_f`` hold evaluations made
    after the checkpoint by a step that was interrupted (budget exhausted):
    on resume they are reused instead of calling the objective again.
    """

    model_config = ConfigDict(extra="forbid")

    lower: list[float]
    upper: list[float]
    beta: float
    seed: int
    max_vertices: int
    memory_tol: float
    bound_handling: Literal["guin", "project"]
    penalty: float
    when_exhausted: Literal["stop", "random"]

    phase: Literal["start", "simplex", "restart", "done"]
    start: list[float]
    origin: Literal["centre", "x0", "projection", "random"]
    alpha: list[float]
    simplex: list[list[float]] = Field(default_factory=list)
    fsimplex: list[float] = Field(default_factory=list)
    trial_f: list[float] = Field(default_factory=list)
    run_nit: int = 0
    run_nfev: int = 0
    run_nfev_projection: int = 0
    memory: list[list[float]] = Field(default_factory=list)
    runs: list[RunRecord] = Field(default_factory=list)
    x_best: list[float] = Field(default_factory=list)
    f_best: float | None = None
    nfev: int = 0
    nit: int = 0
    pending_x: list[list[float]] = Field(default_factory=list)
    pending_f: list[float] = Field(default_factory=list)


class MNMResult(BaseModel):
    """Result of :func:`minimize_mnm`.

    Attributes
    ----------
    x : list of float
        Best point evaluated (over all runs and projections).
    fun : float
        Its (penalised) objective value.
    nfev, nit : int
        Objective evaluations and Nelder-Mead iterations in total.
    stop_reason : StopRule
        Global rule that ended the search.
    runs : list of RunRecord
        Per-run history; a run interrupted by the global stop is included
        with that stop rule.
    memory : list of list of float
        Start points used so far (memory M of eqs 59-60).
    state : MNMState
        Checkpoint to pass back as ``resume=`` to continue the search.
    """

    model_config = ConfigDict(extra="forbid")

    x: list[float]
    fun: float
    nfev: int
    nit: int
    stop_reason: StopRule
    runs: list[RunRecord]
    memory: list[list[float]]
    state: MNMState


# --------------------------------------------------------------------------
# Engine
# --------------------------------------------------------------------------


class _BudgetExhausted(Exception):
    """Raised by the evaluator when ``max_fev`` would be exceeded."""


class _Stop(Exception):
    """Raised at a checkpoint to end the search with a given rule."""

    def __init__(self, rule):
        super().__init__(rule)
        self.rule = rule


def _as_bounds(bounds):
    if hasattr(bounds, "lb") and hasattr(bounds, "ub"):
        lower, upper = np.asarray(bounds.lb, float), np.asarray(bounds.ub, float)
    else:
        b = np.asarray(bounds, dtype=float)
        if b.ndim != 2 or b.shape[1] != 2:
            raise ValueError("bounds must be a sequence of (lower, upper) pairs")
        lower, upper = b[:, 0].copy(), b[:, 1].copy()
    if not (np.all(np.isfinite(lower)) and np.all(np.isfinite(upper))):
        raise ValueError("bounds must be finite")
    if np.any(upper <= lower):
        raise ValueError("every upper bound must exceed its lower bound")
    return lower, upper


def _mapper(workers):
    """Return ``(map_callable, executor_to_close)`` for ``workers``."""
    if isinstance(workers, cf.Executor):
        return workers.map, None
    if callable(workers):
        return workers, None
    if isinstance(workers, int) and workers >= 1:
        if workers == 1:
            return map, None
        ex = cf.ProcessPoolExecutor(max_workers=workers)
        return ex.map, ex
    raise ValueError("workers must be a positive int, an Executor or a map-like callable")


class _Engine:
    """Mutable working copy of :class:`MNMState` with numpy arrays."""

    def __init__(self, fun, state: MNMState, mapper, max_fev):
        self.fun = fun
        self.map = mapper
        self.max_fev = max_fev
        self.lower = np.array(state.lower)
        self.upper = np.array(state.upper)
        self.range = self.upper - self.lower
        self.n = self.lower.size
        self.beta = state.beta
        self.seed = state.seed
        self.max_vertices = state.max_vertices
        self.memory_tol = state.memory_tol
        self.bound_handling = state.bound_handling
        self.move = BOUND_HANDLERS[state.bound_handling]
        self.penalty = state.penalty
        self.when_exhausted = state.when_exhausted
        self.phase = state.phase
        self.start = np.array(state.start)
        self.origin = state.origin
        self.alpha = np.array(state.alpha)
        self.X = np.array(state.simplex, dtype=float).reshape(-1, self.n)
        self.F = np.array(state.fsimplex, dtype=float)
        self.trial_f = np.array(state.trial_f, dtype=float)
        self.run_nit = state.run_nit
        self.run_nfev = state.run_nfev
        self.run_nfev_projection = state.run_nfev_projection
        self.memory = [np.array(m) for m in state.memory]
        self.runs = list(state.runs)
        self.x_best = np.array(state.x_best) if state.x_best else None
        self.f_best = state.f_best
        self.nfev = state.nfev
        self.nit = state.nit
        # Replay queue: evaluations after the checkpoint of an interrupted run.
        self.replay = [
            (np.array(x, dtype=float), float(f)) for x, f in zip(state.pending_x, state.pending_f)
        ]
        self.step: dict[bytes, float | None] = {}
        self.log: list[tuple[np.ndarray, float]] = []
        # Counters as of the last checkpoint: what a resumed search starts from.
        self.counts = (self.nfev, self.run_nfev, self.run_nfev_projection, self.f_best, self.x_best)

    # -- evaluation -------------------------------------------------------

    def evaluate(self, X, bucket="run_nfev"):
        """Evaluate the rows of ``X`` in order, counting them into ``bucket``.

        A point already evaluated in the current step is reused uncounted. A
        point that heads the replay queue (evaluations made after the last
        checkpoint of an interrupted search) is reused *and* counted, so that
        counters and budget of a resumed search match an uninterrupted one.
        Other points are evaluated, a batch at once through the mapper.
        """
        X = np.atleast_2d(X)
        room = np.inf if self.max_fev is None else self.max_fev - self.nfev
        if len(X) == 1 and room > 0 and not self.replay:
            return np.array([self._single(X[0], bucket)])
        plan = []  # (row, source) with source "step", "replay" or "fresh"
        for i, x in enumerate(X):
            key = x.tobytes()
            if key in self.step:
                plan.append((i, "step"))
                continue
            if room <= 0:
                break
            room -= 1
            if self.replay and self.replay[0][0].tobytes() == key:
                plan.append((i, "replay"))
                self.step[key] = self.replay.pop(0)[1]
            else:
                plan.append((i, "fresh"))
                self.step[key] = None  # a duplicate later in X reuses this
        fresh = [X[i].copy() for i, src in plan if src == "fresh"]
        if len(fresh) == 1:
            values = iter([self.fun(fresh[0])])
        else:
            values = iter(self.map(self.fun, fresh) if fresh else ())
        out = np.empty(len(plan))
        for i, src in plan:
            key = X[i].tobytes()
            if src == "fresh":
                self.step[key] = self._penalise(next(values))
            f = self.step[key]
            if src != "step":
                self.log.append((X[i].copy(), f))
                self.nfev += 1
                setattr(self, bucket, getattr(self, bucket) + 1)
                if self.f_best is None or f < self.f_best:
                    self.f_best, self.x_best = f, X[i].copy()
            out[i] = f
        if len(plan) < len(X):
            raise _BudgetExhausted
        return out

    def _single(self, x, bucket):
        """Fast path of :meth:`evaluate` for one point without replay."""
        key = x.tobytes()
        f = self.step.get(key)
        if f is not None:
            return f
        f = self._penalise(self.fun(x.copy()))
        self.step[key] = f
        self.log.append((x.copy(), f))
        self.nfev += 1
        setattr(self, bucket, getattr(self, bucket) + 1)
        if self.f_best is None or f < self.f_best:
            self.f_best, self.x_best = f, x.copy()
        return f

    def _penalise(self, f):
        f = float(f)
        return f if math.isfinite(f) else self.penalty

    def checkpoint(self):
        """Forget the step's evaluations and snapshot the counters."""
        self.step.clear()
        self.log.clear()
        self.replay.clear()
        self.counts = (self.nfev, self.run_nfev, self.run_nfev_projection, self.f_best, self.x_best)

    # -- Nelder-Mead ------------------------------------------------------

    def begin_run(self):
        X = initial_simplex(self.start, self.alpha)
        X = np.clip(X, self.lower, self.upper)
        self.run_nfev = 0
        F = self.evaluate(X)
        order = np.argsort(F, kind="stable")
        self.X, self.F = X[order], F[order]
        self.trial_f = np.empty(0)
        self.run_nit = 0
        self.phase = "simplex"

    def run_rule(self, xtol, ftol, max_iter):
        X, F = self.X, self.F
        if np.max(np.abs(X[1:] - X[0]) / self.range) <= xtol:
            return "xtol"
        # The last step's trial values take part: a simplex can be flat by
        # symmetry (vertices on one level set) while the function is not.
        tol = ftol * max(1.0, abs(F[0]))
        if (
            self.trial_f.size
            and np.max(np.abs(F[1:] - F[0])) <= tol
            and np.max(np.abs(self.trial_f - F[0])) <= tol
        ):
            return "ftol"
        if self.run_nit >= max_iter:
            return "max_iter"
        return None

    def nm_step(self):
        """One Nelder-Mead iteration with the tests of Lagarias et al. [2]_.

        The simplex is only modified after all evaluations of the step, so an
        interruption leaves the last checkpoint intact.
        """
        X, F = self.X, self.F
        lo, hi = self.lower, self.upper
        xbar = X[:-1].mean(axis=0)
        d = xbar - X[-1]
        xr = self.move(xbar + REFLECTION * d, xbar, lo, hi)
        fr = self.evaluate(xr)[0]
        trials = [fr]
        new = None
        if fr < F[0]:
            xe = self.move(xbar + REFLECTION * EXPANSION * d, xbar, lo, hi)
            # A bound may cut the expansion back onto the reflected point.
            fe = fr if np.array_equal(xe, xr) else self.evaluate(xe)[0]
            trials.append(fe)
            new = (xe, fe) if fe < fr else (xr, fr)
        elif fr < F[-2]:
            new = (xr, fr)
        elif fr < F[-1]:
            xc = self.move(xbar + REFLECTION * CONTRACTION * d, xbar, lo, hi)
            fc = fr if np.array_equal(xc, xr) else self.evaluate(xc)[0]
            trials.append(fc)
            if fc <= fr:
                new = (xc, fc)
        else:
            # Inside contraction: a convex combination, always feasible.
            xcc = xbar - CONTRACTION * d
            fcc = self.evaluate(xcc)[0]
            trials.append(fcc)
            if fcc < F[-1]:
                new = (xcc, fcc)
        if new is None:
            Xs = X.copy()
            Xs[1:] = X[0] + SHRINK * (X[1:] - X[0])
            Fs = F.copy()
            Fs[1:] = self.evaluate(Xs[1:])
            X, F = Xs, Fs
        else:
            X = X.copy()
            F = F.copy()
            X[-1], F[-1] = new
        # Stable sort: a new vertex tying an old one goes after it [2]_.
        order = np.argsort(F, kind="stable")
        self.X, self.F = X[order], F[order]
        self.trial_f = np.array(trials)
        self.run_nit += 1
        self.nit += 1

    def end_run(self, rule):
        self.runs.append(self.current_run(rule))
        self.phase = "restart"

    def current_run(self, rule):
        return RunRecord(
            start=self.start.tolist(),
            origin=self.origin,
            x=self.X[0].tolist(),
            fun=float(self.F[0]),
            nfev=self.run_nfev,
            nfev_projection=self.run_nfev_projection,
            nit=self.run_nit,
            stop=rule,
        )

    # -- restarts ---------------------------------------------------------

    def in_memory(self, p):
        if not self.memory:
            return False
        M = np.array(self.memory)
        return bool(np.any(np.max(np.abs(M - p) / self.range, axis=1) <= self.memory_tol))

    def restart(self):
        """Choose the next start point P0 from the projections (eqs 55-60).

        Projections already in memory cannot be chosen, so they are not
        evaluated. When every projection is in memory, either return
        ``False`` (thesis: stop) or draw a sparse random start.
        """
        rng = np.random.default_rng([self.seed, len(self.runs)])
        V = box_vertices(self.n, max_vertices=self.max_vertices, rng=rng)
        P = projected_points(np.array(self.runs[-1].x), self.lower, self.upper, V)
        fresh = P[[not self.in_memory(p) for p in P]]
        self.run_nfev_projection = 0
        if len(fresh) > 0:
            f = self.evaluate(fresh, "run_nfev_projection")
            p0 = fresh[int(np.argmin(f))]
            self.origin = "projection"
        elif self.when_exhausted == "random":
            rng = np.random.default_rng([self.seed, len(self.runs), 1])
            p0 = sparse_start(np.array(self.memory), self.lower, self.upper, rng)
            self.origin = "random"
        else:
            self.phase = "done"
            return False
        self.memory.append(p0.copy())
        self.start = p0
        self.alpha = simplex_steps(p0, self.lower, self.upper, self.beta, first_run=False)
        self.phase = "start"
        return True

    # -- export -----------------------------------------------------------

    def state(self) -> MNMState:
        return MNMState(
            lower=self.lower.tolist(),
            upper=self.upper.tolist(),
            beta=self.beta,
            seed=self.seed,
            max_vertices=self.max_vertices,
            memory_tol=self.memory_tol,
            bound_handling=self.bound_handling,
            penalty=self.penalty,
            when_exhausted=self.when_exhausted,
            phase=self.phase,
            start=self.start.tolist(),
            origin=self.origin,
            alpha=self.alpha.tolist(),
            simplex=self.X.tolist(),
            fsimplex=self.F.tolist(),
            trial_f=self.trial_f.tolist(),
            run_nit=self.run_nit,
            run_nfev=self.counts[1],
            run_nfev_projection=self.counts[2],
            memory=[m.tolist() for m in self.memory],
            runs=list(self.runs),
            x_best=[] if self.counts[4] is None else self.counts[4].tolist(),
            f_best=self.counts[3],
            nfev=self.counts[0],
            nit=self.nit,
            pending_x=[x.tolist() for x, _ in self.log],
            pending_f=[f for _, f in self.log],
        )


def _fresh_state(lower, upper, x0, settings):
    beta = settings["beta"]
    if x0 is None:
        start = 0.5 * (lower + upper)
        alpha = simplex_steps(start, lower, upper, beta, first_run=True)
    else:
        start = np.asarray(x0, dtype=float)
        if start.shape != lower.shape or np.any(start < lower) or np.any(start > upper):
            raise ValueError("x0 must be a point inside the bounds")
        alpha = simplex_steps(start, lower, upper, beta, first_run=False)
    return MNMState(
        **settings,
        phase="start",
        start=start.tolist(),
        origin="centre" if x0 is None else "x0",
        alpha=alpha.tolist(),
        memory=[start.tolist()],
    )


_TRAJECTORY_FIELDS = (
    "lower",
    "upper",
    "beta",
    "seed",
    "max_vertices",
    "memory_tol",
    "bound_handling",
    "penalty",
    "when_exhausted",
)


def minimize_mnm(
    fun: Callable[[np.ndarray], float],
    bounds: Any,
    *,
    x0: Sequence[float] | None = None,
    max_iter: int = 500,
    max_restarts: int = 20,
    max_fev: int | None = None,
    f_target: float | None = None,
    xtol: float = 1e-6,
    ftol: float = 1e-8,
    beta: float = 10.0,
    memory_tol: float = 1e-3,
    max_vertices: int = 64,
    bound_handling: Literal["guin", "project"] = "guin",
    penalty: float = DEFAULT_PENALTY,
    when_exhausted: Literal["stop", "random"] = "stop",
    seed: int = 0,
    workers: int | cf.Executor | Callable[[Callable, Iterable], Iterable] = 1,
    callback: Callable[[MNMState], bool | None] | None = None,
    resume: MNMResult | MNMState | None = None,
) -> MNMResult:
    """Minimise ``fun`` over a box with the modified Nelder-Mead method.

    Parameters
    ----------
    fun : callable
        ``fun(x) -> float`` for ``x`` an ndarray of shape ``(n,)``; only ever
        called with points inside the bounds. NaN/inf results are replaced by
        ``penalty``. Must be picklable when ``workers`` is an int > 1.
    bounds : sequence of (float, float) or scipy.optimize.Bounds
        Finite box ``[lower_i, upper_i]`` with ``lower_i < upper_i``.
    x0 : array_like, optional
        Start of the first run. Default: the box centre (thesis eq 53).
    max_iter : int
        Iteration cap N_max of each local run (thesis Table 5.1: 500).
    max_restarts : int
        Maximum number of runs R, the first included (Table 5.1: 20).
    max_fev : int, optional
        Hard cap on objective evaluations over the whole search.
    f_target : float, optional
        Stop as soon as the best value is <= ``f_target`` (checked at every
        checkpoint).
    xtol : float
        Run ends when every vertex is within ``xtol`` of the best one, per
        coordinate relative to the box width.
    ftol : float
        Run ends when ``|f - f_1| <= ftol * max(1, |f_1|)`` for every vertex
        value and every trial value of the last iteration.
    beta : float
        Divisor of eq 54: initial simplex edges are ``(upper-lower)/beta``
        (>= 2 keeps the initial simplex inside the box).
    memory_tol : float
        A point is in memory when it is within ``memory_tol`` (relative to
        the box width, per coordinate) of a used start point.
    max_vertices : int
        Cap on the box vertices used for projections; above it (n > 6 with
        the default) that many distinct vertices are drawn per restart from
        ``numpy.random.default_rng([seed, restart])``.
    bound_handling : {"guin", "project"}
        Move infeasible trial points halfway toward the centroid [3]_
        (default) or clip them onto the box.
    penalty : float
        Finite value used for NaN/inf objective values.
    when_exhausted : {"stop", "random"}
        When every projected point is already in memory: stop with
        ``"memory"`` (thesis) or start the next run from
        :func:`sparse_start` (an extension after GBNM [5]_).
    seed : int
        Seed of the vertex sampling (only used above ``max_vertices``) and
        of :func:`sparse_start`.
    workers : int, Executor or callable
        Batches of independent points (initial simplex, shrink, projections)
        are evaluated with ``executor.map`` / ``workers(fun, points)``; an int
        > 1 creates a ``ProcessPoolExecutor`` for the call. Results are the
        same as serial for a deterministic ``fun``.
    callback : callable, optional
        ``callback(state)`` at every checkpoint (after each iteration, each
        run end and each restart); a true return value stops the search with
        ``"callback"``. ``state.model_dump_json()`` saves it.
    resume : MNMResult or MNMState, optional
        Continue a previous search. Bounds, ``beta``, ``seed``,
        ``max_vertices``, ``memory_tol``, ``bound_handling``, ``penalty`` and
        ``when_exhausted`` must match; ``x0`` must be None. The caps and tolerances apply to the
        totals (``max_fev`` counts evaluations of the earlier part too).

    Returns
    -------
    MNMResult

    Notes
    -----
    Acceptance tests are the standard ones [2]_ rather than the literal steps
    3/5 of thesis section 5.2 (see docs/optimiser.md).

    Examples
    --------
    >>> from eha.optim.testfunctions import branin
    >>> r = minimize_mnm(branin, [(-5, 10), (0, 15)], f_target=0.3979)
    >>> r.stop_reason, round(r.fun, 4)
    ('f_target', 0.3979)
    """
    lower, upper = _as_bounds(bounds)
    if beta < 2.0:
        raise ValueError("beta must be >= 2 so the initial simplex stays in the box")
    if bound_handling not in BOUND_HANDLERS:
        raise ValueError(f"bound_handling must be one of {sorted(BOUND_HANDLERS)}")
    if max_iter < 1 or max_restarts < 1 or max_vertices < 1:
        raise ValueError("max_iter, max_restarts and max_vertices must be >= 1")
    if max_fev is not None and max_fev < 1:
        raise ValueError("max_fev must be >= 1")
    if when_exhausted not in ("stop", "random"):
        raise ValueError('when_exhausted must be "stop" or "random"')
    if not math.isfinite(penalty):
        raise ValueError("penalty must be finite")
    settings = dict(
        lower=lower.tolist(),
        upper=upper.tolist(),
        beta=float(beta),
        seed=int(seed),
        max_vertices=int(max_vertices),
        memory_tol=float(memory_tol),
        bound_handling=bound_handling,
        penalty=float(penalty),
        when_exhausted=when_exhausted,
    )
    if resume is None:
        state = _fresh_state(lower, upper, x0, settings)
    else:
        state = resume.state if isinstance(resume, MNMResult) else resume
        if x0 is not None:
            raise ValueError("x0 cannot be combined with resume")
        for key in _TRAJECTORY_FIELDS:
            if getattr(state, key) != settings[key]:
                raise ValueError(f"resume: {key} differs from the resumed search")

    mapper, executor = _mapper(workers)
    eng = _Engine(fun, state, mapper, max_fev)

    def check(rule=None):
        """End-of-checkpoint bookkeeping; raises _Stop when a global rule fires."""
        eng.checkpoint()
        if callback is not None and callback(eng.state()):
            raise _Stop("callback")
        if rule is not None:
            raise _Stop(rule)

    try:
        while True:
            if f_target is not None and eng.f_best is not None and eng.f_best <= f_target:
                raise _Stop("f_target")
            if max_fev is not None and eng.nfev >= max_fev:
                raise _Stop("max_fev")
            if eng.phase == "start":
                eng.begin_run()
                check()
            elif eng.phase == "simplex":
                rule = eng.run_rule(xtol, ftol, max_iter)
                if rule is None:
                    eng.nm_step()
                else:
                    eng.end_run(rule)
                check()
            elif eng.phase == "restart":
                if len(eng.runs) >= max_restarts:
                    raise _Stop("max_restarts")
                if not eng.restart():
                    check("memory")
                check()
            else:
                raise _Stop("memory")
    except _BudgetExhausted:
        stop = "max_fev"
    except _Stop as s:
        stop = s.rule
    finally:
        if executor is not None:
            executor.shutdown()

    runs = list(eng.runs)
    if eng.phase == "simplex":
        runs.append(eng.current_run(stop))
    return MNMResult(
        x=eng.x_best.tolist(),
        fun=float(eng.f_best),
        nfev=eng.nfev,
        nit=eng.nit,
        stop_reason=stop,
        runs=runs,
        memory=[m.tolist() for m in eng.memory],
        state=eng.state(),
    )
