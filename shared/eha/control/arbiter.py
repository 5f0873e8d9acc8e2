"""Takagi-Sugeno fault-tolerant arbiter and the DoF_set latch (thesis 5.4.2).

The arbiter blends the outputs of the healthy-condition FOPID (``U_H``) and
the faulty-condition FOPID (``U_F``) by the degree of fault (DoF), eq 62::

    rules: DoF is mu-  -> U_H;  DoF is mu+ -> (U_H + U_F)/2;  DoF is mu++ -> U_F
    U = (mu-(DoF) U_H + mu+(DoF) (U_H + U_F)/2 + mu++(DoF) U_F) / sum(mu)
      = w_H(DoF) U_H + w_F(DoF) U_F,     w_H + w_F = 1

The breakpoints of the triangular memberships (Fig 5.8) are not given by
the thesis.  The defaults put the peak of ``mu+`` at the latched DoF of the
medium leak (0.15 at 3.2 L/min) and the shoulder of ``mu++`` at that of the
severe leak (0.8 at 7 L/min, the condition the faulty FOPID was tuned for);
see :class:`ArbiterConfig` and docs/control.md.

References
----------
.. [1] T. Takagi, M. Sugeno, "Fuzzy identification of systems and its
   applications to modeling and control", IEEE Trans. Syst. Man Cybern.
   15(1), 116-132, 1985.
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "ArbiterConfig",
    "FuzzyArbiter",
    "arbiter_weights",
    "arbiter_blend",
    "DofLatch",
    "time_median",
    "LatchState",
]


class ArbiterConfig(BaseModel):
    """Breakpoints of the three triangular memberships over DoF.

    ``mu-`` is a left shoulder: 1 for ``DoF <= 0``, falling linearly to 0 at
    ``neg_end``.  ``mu+`` is a triangle with feet ``pos_start``, ``pos_end``
    and peak ``pos_peak``.  ``mu++`` is a right shoulder rising from 0 at
    ``pp_start`` to 1 at ``pp_full`` and staying 1 beyond.

    Validation guarantees the thesis's boundary behaviour and a well-defined
    eq 62: only ``mu-`` is non-zero at DoF = 0 (``U = U_H``), only ``mu++``
    at DoF >= 1 (``U = U_F``), and the supports overlap so that the sum of
    memberships is positive on the whole of ``[0, inf)``.

    The defaults (0.15 / 0.15 / 0.8) form a Ruspini partition (the
    memberships sum to 1), so ``w_F`` is piecewise linear: 0 at DoF 0,
    0.233 at 0.07 (1.5 L/min), 0.5 at 0.15 (3.2 L/min), 1 from 0.8 (7 L/min).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    neg_end: float = Field(default=0.15, gt=0.0, le=1.0, allow_inf_nan=False)
    pos_start: float = Field(default=0.0, ge=0.0, lt=1.0, allow_inf_nan=False)
    pos_peak: float = Field(default=0.15, gt=0.0, lt=1.0, allow_inf_nan=False)
    pos_end: float = Field(default=0.8, gt=0.0, le=1.0, allow_inf_nan=False)
    pp_start: float = Field(default=0.15, ge=0.0, lt=1.0, allow_inf_nan=False)
    pp_full: float = Field(default=0.8, gt=0.0, le=1.0, allow_inf_nan=False)

    @model_validator(mode="after")
    def _consistent(self) -> "ArbiterConfig":
        if not self.pos_start < self.pos_peak < self.pos_end:
            raise ValueError("need pos_start < pos_peak < pos_end")
        if not self.pp_start < self.pp_full:
            raise ValueError("need pp_start < pp_full")
        # mu- > 0 on [0, neg_end), mu+ > 0 on (pos_start, pos_end),
        # mu++ > 0 on (pp_start, inf): the union covers [0, inf) iff
        # these overlaps hold.
        if not self.pos_start < self.neg_end:
            raise ValueError("gap in coverage: need pos_start < neg_end")
        if not self.pp_start < self.pos_end:
            raise ValueError("gap in coverage: need pp_start < pos_end")
        return self

    def as_array(self) -> np.ndarray:
        """Breakpoints as the float64 vector used by :func:`arbiter_weights`."""
        return np.array(
            [self.neg_end, self.pos_start, self.pos_peak, self.pos_end, self.pp_start, self.pp_full]
        )


@numba.njit(cache=True)
def _memberships(dof, bp):
    neg_end, pos_start, pos_peak, pos_end, pp_start, pp_full = bp[0], bp[1], bp[2], bp[3], bp[4], bp[5]
    m_neg = min(1.0, max(0.0, (neg_end - dof) / neg_end))
    if dof <= pos_start or dof >= pos_end:
        m_pos = 0.0
    elif dof <= pos_peak:
        m_pos = (dof - pos_start) / (pos_peak - pos_start)
    else:
        m_pos = (pos_end - dof) / (pos_end - pos_peak)
    m_pp = min(1.0, max(0.0, (dof - pp_start) / (pp_full - pp_start)))
    return m_neg, m_pos, m_pp


@numba.njit(cache=True)
def arbiter_weights(dof, bp):
    """Weights ``(w_H, w_F)`` of eq 62 for one DoF value.

    Parameters
    ----------
    dof : float
        Degree of fault.  NaN (no fault information) is treated as 0, i.e.
        the healthy controller; ``+inf`` gives the faulty one.
    bp : ndarray, shape (6,)
        :meth:`ArbiterConfig.as_array`.

    Returns
    -------
    (float, float)
        ``w_H = (mu- + mu+/2)/sum``, ``w_F = (mu+/2 + mu++)/sum``.
    """
    if dof != dof:
        return 1.0, 0.0
    m_neg, m_pos, m_pp = _memberships(dof, bp)
    total = m_neg + m_pos + m_pp
    w_f = (0.5 * m_pos + m_pp) / total
    return 1.0 - w_f, w_f


@numba.njit(cache=True)
def arbiter_blend(dof, u_h, u_f, bp):
    """Arbiter output ``U`` of eq 62 (numba kernel for the fast loop)."""
    w_h, w_f = arbiter_weights(dof, bp)
    return w_h * u_h + w_f * u_f


class FuzzyArbiter:
    """Eq 62 over arrays of DoF.

    Parameters
    ----------
    config : ArbiterConfig, optional
        Membership breakpoints (defaults documented on the class).
    """

    def __init__(self, config: ArbiterConfig | None = None) -> None:
        self.config = config if config is not None else ArbiterConfig()
        self._bp = self.config.as_array()

    @property
    def breakpoints(self) -> np.ndarray:
        """Copy of the breakpoint vector for :func:`arbiter_blend`."""
        return self._bp.copy()

    def memberships(self, dof) -> np.ndarray:
        """``(mu-, mu+, mu++)`` stacked on a trailing axis of length 3."""
        d = np.asarray(dof, dtype=np.float64)
        if np.isnan(d).any():
            raise ValueError("DoF contains NaN")
        c = self.config
        m_neg = np.clip((c.neg_end - d) / c.neg_end, 0.0, 1.0)
        rise = (d - c.pos_start) / (c.pos_peak - c.pos_start)
        fall = (c.pos_end - d) / (c.pos_end - c.pos_peak)
        m_pos = np.clip(np.minimum(rise, fall), 0.0, 1.0)
        m_pp = np.clip((d - c.pp_start) / (c.pp_full - c.pp_start), 0.0, 1.0)
        return np.stack([m_neg, m_pos, m_pp], axis=-1)

    def weights(self, dof) -> tuple[np.ndarray, np.ndarray]:
        """``(w_H, w_F)`` for each DoF; ``w_H + w_F = 1``."""
        m = self.memberships(dof)
        w_f = (0.5 * m[..., 1] + m[..., 2]) / m.sum(axis=-1)
        return 1.0 - w_f, w_f

    def __call__(self, dof, u_h, u_f) -> np.ndarray:
        """Blended control input ``U`` (broadcasts over arrays)."""
        w_h, w_f = self.weights(dof)
        return w_h * np.asarray(u_h, dtype=np.float64) + w_f * np.asarray(u_f, dtype=np.float64)


def time_median(runs, tol: float = 1e-9) -> float:
    """Median of a piecewise-constant signal given as ``[value, duration]`` runs.

    With equal durations per sample this is ``np.median`` of the samples (the mean
    of the two middle values when the halves meet between them, to ``tol``); a
    1 kHz controller's 20 s hold is then a few runs rather than 20 000 samples.

    Examples
    --------
    >>> time_median([[0.8, 5.0], [0.3, 5.0], [0.8, 5.0], [0.3, 5.0]])
    0.55
    >>> time_median([[0.1, 1.0], [0.5, 3.0]])
    0.5
    """
    ordered = sorted(runs)
    half = 0.5 * sum(w for _, w in ordered)
    acc = 0.0
    for i, (value, w) in enumerate(ordered):
        acc += w
        if acc > half + tol:
            return float(value)
        if acc >= half - tol and i + 1 < len(ordered):
            return 0.5 * (float(value) + float(ordered[i + 1][0]))
    return float(ordered[-1][0])


class LatchState(NamedTuple):
    """Output of :meth:`DofLatch.step`."""

    latched: bool
    dof_set: float  # 0.0 until latched: the arbiter then gives U_H
    detector_dormant: bool
    held_s: float  # how long the current indication has lasted


class DofLatch:
    """The DoF_set latch of section 5.4.2 as a pure state machine.

    A fault indication (``detected`` and ``dof > 0``) that lasts
    continuously for ``hold_s`` seconds latches ``dof_set``; any sample
    without indication restarts the timer.  Once latched, ``dof_set`` is held
    until :meth:`maintenance_done`.

    ``severity`` chooses what is latched:

    ``"thesis"`` (default)
        the DoF of the sample that completes the hold; the detector is then
        asked to stay dormant and later inputs are ignored (section 5.4.2).
    ``"track"``
        the severity rule of issue 13: the latched DoF is the *median* DoF
        of the hold (so an intermittent fault latches what it indicated
        over the hold, not the phase it happened to be in at its end), and
        the detector stays active.  From then on ``dof_set`` is the time
        median of the fault's *episode*: every indicated, decided DoF since
        the latch or since the fault last grew.  A further continuous hold
        whose median exceeds the episode's by more than ``raise_by`` means
        the fault grew: the episode restarts from that hold (a growing fault
        is followed with the latch's own delay).  Any other indication, a
        complete hold or one cut short by a healthy decision, joins the
        episode, so ``dof_set`` settles on the median of what the fault
        indicated rather than on its highest hold (an intermittent fault),
        and a low reading moves it only by its share of the episode's time.
        The episode keeps seconds per DoF rounded to ``EPISODE_DECIMALS``,
        so its memory is bounded however long the fault runs.

    A call ``step(t, dt, ...)`` reports the indication over ``[t, t + dt)``,
    so indications at ``t = 0, dt, ..., hold_s - dt`` latch on the last of
    them (the one whose interval ends at ``hold_s``).

    Parameters
    ----------
    hold_s : float
        Required continuous indication in seconds (thesis: 20 s).
    severity : {"thesis", "track"}
    raise_by : float
        ``"track"``: relative excess of a hold's median over the episode's
        that restarts the episode.
    """

    #: Absolute tolerance in seconds on the accumulated hold time, so that
    #: ``hold_s / dt`` samples latch despite float rounding of ``sum(dt)``.
    TIME_TOL = 1e-9
    #: Decimals of DoF the ``"track"`` episode keeps: at most 10 001 levels for DoF in [0, 1].
    EPISODE_DECIMALS = 4

    def __init__(self, hold_s: float = 20.0, severity: str = "thesis", raise_by: float = 0.25) -> None:
        if not (np.isfinite(hold_s) and hold_s > 0):
            raise ValueError(f"hold_s must be positive and finite, got {hold_s}")
        if severity not in ("thesis", "track"):
            raise ValueError(f"severity must be 'thesis' or 'track', got {severity!r}")
        self.hold_s = float(hold_s)
        self.severity = severity
        self.raise_by = float(raise_by)
        self.maintenance_done()

    def step(self, t: float, dt: float, dof: float, detected: bool, decidable: bool = True) -> LatchState:
        """Feed one detector decision covering ``[t, t + dt)``.

        ``t`` is accepted for the common interface; timing uses ``dt`` only.
        ``decidable=False`` is a live detector saying it cannot see (valve
        settling, check-valve port open, too little excitation): such time
        neither clears a running indication nor latches by itself; it counts
        towards the hold only when the next decided sample indicates the fault
        again (a leak does not heal while it cannot be observed), and is
        dropped when the next decided sample is healthy.
        """
        if not (np.isfinite(dt) and dt > 0):
            raise ValueError(f"dt must be positive and finite, got {dt}")
        track = self.severity == "track"
        if self._latched and not track:
            return self.state
        if not decidable:
            if self._held > 0.0:
                self._unseen += dt
            return self.state
        if detected and np.isfinite(dof) and dof > 0.0:
            self._held += self._unseen + dt
            self._unseen = 0.0
            if track:
                runs = self._hold_runs
                if runs and runs[-1][0] == dof:
                    runs[-1][1] += dt
                else:
                    runs.append([float(dof), dt])
            if self._held >= self.hold_s - self.TIME_TOL:
                if not track:
                    self._latched = True
                    self._dof_set = float(dof)
                else:
                    if self._latched and time_median(self._hold_runs, self.TIME_TOL) > (
                            1.0 + self.raise_by) * self._episode_median():
                        self._episode = {}  # the fault grew: its new level starts a new episode
                    self._latched = True
                    self._join_episode()
                    self._held = 0.0  # the next hold starts afresh
                    self._hold_runs = []
        else:
            if self._latched and self._hold_runs:  # an indication cut short still tells the level
                self._join_episode()
            self._held = 0.0
            self._unseen = 0.0
            self._hold_runs = []
        return self.state

    def _episode_median(self) -> float:
        return time_median([[level, w] for level, w in self._episode.items()], self.TIME_TOL)

    def _join_episode(self) -> None:
        for dof, w in self._hold_runs:
            level = round(dof, self.EPISODE_DECIMALS)
            self._episode[level] = self._episode.get(level, 0.0) + w
        self._dof_set = self._episode_median()

    @property
    def state(self) -> LatchState:
        """Current state without advancing."""
        return LatchState(self._latched, self._dof_set, self._latched and self.severity == "thesis", self._held)

    def maintenance_done(self) -> None:
        """Clear the latch after repair: DoF_set = 0, detector re-activated."""
        self._latched = False
        self._dof_set = 0.0
        self._held = 0.0
        self._unseen = 0.0
        self._hold_runs: list[list[float]] = []  # [DoF, seconds] of the hold so far, run-length coded
        self._episode: dict[float, float] = {}  # "track": seconds per DoF level since the latch or the fault grew
