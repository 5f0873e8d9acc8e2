"""Degree of Fault: the fault decision algorithm of thesis section 4.4 (eqs 38-41).

Measures (step 1): the variance and length fractal dimensions ``D_sigma``,
``D_l`` of 1024-sample frames every 512 samples, and the level-4 detail
coefficients ``d_4`` of the last 16384 samples.  Indicators (step 2): the
absolute mean, absolute maximum and variance of the last 60 fractal-dimension
points (30.72 s at 1 kHz) and of the ``d_4`` of the frame.  Components
(step 3, eqs 38-40), for a measure with healthy thresholds ``M, A, V``::

    "above":  DoF_x = max((|mean| - M) / M, (amax - A) / A, (var - V) / V, 0)
    "below":  DoF_x = max((M - |mean|) / M, (A - amax) / A, (V - var) / V, 0)

and ``DoF = C_DoF * DoF_sigma * DoF_l * DoF_4`` (eq. 41): an AND of the three
measures, each an OR of its three indicators.

Decisions (see ``docs/fault_detection.md``):

* The direction of each component is a setting.  Eqs 38/39 are "above";
  eq. 40 is printed "below", but section 4.3.1 and the summary (4.5) report
  that leakage *raises* the level-4 maximum and variance, so the default is
  "above" for all three (ERRATA: resolve from data, per operating mode).
* The indicators are recomputed on every new point (every fractal point and
  every level-4 coefficient, i.e. every 512 and 16 samples at 1 kHz), not
  once per 60-point block as in the thesis, which caused its 30.72 s delay.
* NaN fractal points (straight-line frames) are left out of the indicators;
  a window without any finite point gives NaN indicators and a zero
  component (no evidence of a fault).
* Until both windows are full (``ready``) the DoF is reported as 0 and
  ``detected`` is False.

References
----------
.. [1] Thesis, section 4.4, eqs 38-41 and Table 4.4.
"""

from __future__ import annotations

from dataclasses import dataclass
from datetime import datetime, timezone
from typing import Literal

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt

from .fractal import FractalTrajectoryStream, fractal_trajectories
from .wavelet_stats import StreamingDWT, coefficient_sample_index, detail_coefficients

__all__ = [
    "DegreeOfFault",
    "DoFResult",
    "DoFTrajectory",
    "FaultDecision",
    "MeasureThresholds",
    "component",
    "degree_of_fault",
    "degree_of_fault_trajectory",
    "indicators",
    "moving_indicators",
    "thesis_lab_rig",
]

Direction = Literal["above", "below"]

#: Names of the nine indicators in result records, in order.
INDICATOR_NAMES = ("mean_sigma", "amax_sigma", "var_sigma",
                   "mean_l", "amax_l", "var_l",
                   "mean_4", "amax_4", "var_4")


class MeasureThresholds(BaseModel):
    """Healthy thresholds of one measure (one row group of Table 4.4).

    Attributes
    ----------
    mean, amax, var : float
        ``M``, ``A``, ``V``: thresholds of the absolute mean, absolute maximum
        and variance of the measure over its window.
    direction : {"above", "below"}
        Whether a fault moves the indicators above (eqs 38/39) or below
        (eq. 40 as printed) the thresholds.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    mean: PositiveFloat
    amax: PositiveFloat
    var: PositiveFloat
    direction: Direction = "above"

    def as_array(self):
        """``[mean, amax, var]``."""
        return np.array([self.mean, self.amax, self.var])


class DegreeOfFault(BaseModel):
    """Calibration of the fault decision algorithm (versioned, JSON-serialisable).

    The thresholds belong to a rig, a signal and the measurement settings
    stored with them; ``eha.detection.calibration`` derives them from healthy
    recordings, :func:`thesis_lab_rig` gives Table 4.4.
    """

    model_config = ConfigDict(extra="forbid")

    schema_version: Literal[1] = 1
    created: datetime
    source: str = Field(min_length=1, description="where the numbers come from")
    signal: Literal["p_b", "p_a", "jerk"] = Field(
        "p_b", description="monitored signal (eha.detection.signals): denoised P_B/P_A in MPa "
        "or rod jerk in m/s^3")
    sigma: MeasureThresholds
    length: MeasureThresholds
    d4: MeasureThresholds
    c_dof: PositiveFloat
    detection_threshold: float = Field(0.0, ge=0.0, description="detected when DoF > this")
    fd_frame_len: PositiveInt = 1024
    fd_hop: PositiveInt = 512
    fd_max_lag: PositiveInt = 16
    fd_window: PositiveInt = Field(60, ge=2, description="fractal points per indicator window")
    wavelet: str = "db8"
    level: PositiveInt = 4
    d4_frame_samples: PositiveInt = 16384

    @property
    def d4_window(self):
        """Level-``level`` coefficients per ``d4_frame_samples`` frame."""
        return self.d4_frame_samples // 2 ** self.level


def thesis_lab_rig(d4_direction="above", created=None):
    """Table 4.4 constants of the thesis lab rig (rod-side pressure, denoised).

    Parameters
    ----------
    d4_direction : {"above", "below"}, optional
        Direction of eq. 40.  The default "above" is the physically argued
        one; "below" is eq. 40 as printed, which is positive on the healthy
        rig itself (its maximum 12.3 < 34.5, ERRATA).
    created : datetime, optional
        Timestamp stored in the model (default: the thesis date is unknown,
        so the Unix epoch is used to keep the preset deterministic).

    Returns
    -------
    DegreeOfFault
    """
    return DegreeOfFault(
        created=created or datetime(1970, 1, 1, tzinfo=timezone.utc),
        source="thesis Table 4.4 (lab rig, experimental healthy averages)",
        sigma=MeasureThresholds(mean=1.22, amax=1.56, var=0.035),
        length=MeasureThresholds(mean=1.21, amax=1.54, var=0.022),
        d4=MeasureThresholds(mean=0.05, amax=34.5, var=3.45, direction=d4_direction),
        c_dof=410.6,
    )


def indicators(values):
    """``(|mean|, abs max, variance)`` of the finite entries of the last axis.

    Parameters
    ----------
    values : array_like, shape (..., n)

    Returns
    -------
    numpy.ndarray, shape (..., 3)
        NaN where a row has no finite entry (no warning).
    """
    v = np.asarray(values, dtype=np.float64)
    ok = np.isfinite(v)
    count = ok.sum(axis=-1)
    z = np.where(ok, v, 0.0)
    has = count > 0
    safe = np.maximum(count, 1)
    mean = z.sum(axis=-1) / safe
    var = np.where(ok, (z - mean[..., None]) ** 2, 0.0).sum(axis=-1) / safe
    amax = np.abs(z).max(axis=-1, initial=0.0)
    out = np.stack((np.abs(mean), amax, var), axis=-1)
    out[~has] = np.nan
    return out


def moving_indicators(values, window, step=1):
    """:func:`indicators` over moving windows ``values[e-window+1 : e+1]``.

    Returns
    -------
    end : numpy.ndarray of int
        Last index of each window.
    ind : numpy.ndarray, shape (n_windows, 3)
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size < window:
        return np.empty(0, dtype=np.intp), np.empty((0, 3))
    views = sliding_window_view(v, window)[::step]
    return np.arange(views.shape[0]) * step + window - 1, indicators(views)


def component(ind, thresholds):
    """One DoF component (eqs 38-40) from indicators ``(..., 3)``.

    NaN indicators count as no evidence (0).
    """
    thr = thresholds.as_array()
    ind = np.asarray(ind, dtype=np.float64)
    rel = (ind - thr) / thr if thresholds.direction == "above" else (thr - ind) / thr
    # fmax ignores NaN; the initial 0 is the max(..., 0) of eqs 38-40.
    return np.fmax.reduce(rel, axis=-1, initial=0.0)


def degree_of_fault(ind_sigma, ind_l, ind_4, model):
    """DoF (eq. 41) and its components from the three indicator triples.

    Parameters
    ----------
    ind_sigma, ind_l, ind_4 : array_like, shape (..., 3)
        Indicators ``(|mean|, abs max, var)`` of ``D_sigma``, ``D_l`` and ``d_4``.
    model : DegreeOfFault

    Returns
    -------
    dof : numpy.ndarray, shape (...)
    components : numpy.ndarray, shape (..., 3)
        ``DoF_sigma, DoF_l, DoF_4``.
    """
    comps = np.stack((component(ind_sigma, model.sigma),
                      component(ind_l, model.length),
                      component(ind_4, model.d4)), axis=-1)
    return model.c_dof * comps.prod(axis=-1), comps


@dataclass(frozen=True)
class DoFResult:
    """State of the fault decision after one new point.

    Attributes
    ----------
    t : float
        Time of the newest point.
    dof : float
        Degree of fault (0 until ``ready``).
    dof_sigma, dof_l, dof_4 : float
        Components (eqs 38-40).
    indicators : tuple of float
        The nine indicators, named by ``INDICATOR_NAMES``.
    detected : bool
        ``ready and dof > detection_threshold``.
    ready : bool
        Both windows are full.
    t0, t1 : float
        Time span covered: oldest point in either window, and ``t``.
    """

    t: float
    dof: float
    dof_sigma: float
    dof_l: float
    dof_4: float
    indicators: tuple
    detected: bool
    ready: bool
    t0: float
    t1: float

    def indicator(self, name):
        """Indicator by name (see ``INDICATOR_NAMES``)."""
        return self.indicators[INDICATOR_NAMES.index(name)]


class FaultDecision:
    """Streaming fault decision algorithm (section 4.4), updated on every new point.

    Feed fractal points with :meth:`update` and level-4 coefficients with
    :meth:`update_d4`, or raw samples with :meth:`step`, which runs the
    fractal trajectory and the streaming DWT with the model's settings.

    Parameters
    ----------
    model : DegreeOfFault
    """

    def __init__(self, model):
        self.model = model
        self._fd_stream = FractalTrajectoryStream(model.fd_frame_len, model.fd_hop,
                                                  model.fd_max_lag)
        self._dwt = StreamingDWT(model.wavelet, model.level, emit_level=model.level)
        # Last input sample of level coefficient k is _c_off + 2**level * k.
        self._c_off = int(coefficient_sample_index(0, model.level, model.wavelet))
        self.reset()

    def reset(self):
        """Empty both windows and the internal streams (e.g. after a dormant period)."""
        w, w4 = self.model.fd_window, self.model.d4_window
        self._fd = np.full((2, w), np.nan)
        self._fd_t = np.full(w, np.nan)
        self._n_fd = 0
        self._d4 = np.zeros(w4)
        self._d4_t = np.full(w4, np.nan)
        self._n_d4 = 0
        self._ind_fd = np.full((2, 3), np.nan)
        self._ind_4 = np.full(3, np.nan)
        self._fd_stream.reset()
        self._dwt.reset()
        self._t_first = None
        self._n_samples = 0
        self.result = None

    def _emit(self, t):
        m = self.model
        ready = self._n_fd >= m.fd_window and self._n_d4 >= m.d4_window
        dof, comps = degree_of_fault(self._ind_fd[0], self._ind_fd[1], self._ind_4, m)
        dof = float(dof) if ready else 0.0
        self.result = DoFResult(
            t=float(t), dof=dof, dof_sigma=float(comps[0]), dof_l=float(comps[1]),
            dof_4=float(comps[2]),
            indicators=tuple(float(v) for v in np.concatenate((self._ind_fd.ravel(), self._ind_4))),
            detected=bool(ready and dof > m.detection_threshold), ready=bool(ready),
            t0=float(min(np.fmin.reduce(self._fd_t), np.fmin.reduce(self._d4_t))),
            t1=float(t))
        return self.result

    def update(self, t, vfd, lfd):
        """Add one fractal-dimension point; return the new result."""
        i = self._n_fd % self.model.fd_window
        self._fd[:, i] = (vfd, lfd)
        self._fd_t[i] = t
        self._n_fd += 1
        self._ind_fd = indicators(self._fd)
        return self._emit(t)

    def update_d4(self, t, coeffs):
        """Add level-4 coefficient(s); return one result per coefficient.

        Parameters
        ----------
        t : float or array_like
            Time of each coefficient (its last input sample).
        coeffs : float or array_like
        """
        c = np.atleast_1d(np.asarray(coeffs, dtype=np.float64))
        tt = np.broadcast_to(np.asarray(t, dtype=np.float64), c.shape)
        w4 = self.model.d4_window
        out = []
        for tk, ck in zip(tt, c):
            i = self._n_d4 % w4
            self._d4[i] = ck
            self._d4_t[i] = tk
            self._n_d4 += 1
            win = self._d4[:min(self._n_d4, w4)]
            # Coefficients are finite: the plain reductions equal indicators(win).
            self._ind_4 = np.array([abs(win.mean()), np.abs(win).max(), win.var()])
            out.append(self._emit(tk))
        return out

    def step(self, t, dt, samples):
        """Process raw samples; return one result per new point, in time order.

        Parameters
        ----------
        t : float
            Time of ``samples[0]``.
        dt : float
            Sampling interval.
        samples : array_like, shape (n,)
            The monitored signal (consecutive with earlier calls).

        Returns
        -------
        list of DoFResult
        """
        x = np.asarray(samples, dtype=np.float64).ravel()
        if self._t_first is None:
            self._t_first = t
        # Times from sample indices since the first sample, so that events of
        # both streams are ordered exactly.
        pts = self._fd_stream.push(self._t_first + self._n_samples * dt, dt, x)
        self._n_samples += x.size
        k, d = self._dwt.push(x)[self.model.level - 1]
        if not (k.size or len(pts)):
            return []
        c_end = self._c_off + 2 ** self.model.level * k
        # A coefficient completed by the same sample as a frame is counted
        # before the frame's point (as in degree_of_fault_trajectory).
        events = sorted([(int(e), 1, j) for j, e in enumerate(pts.end)] +
                        [(int(e), 0, j) for j, e in enumerate(c_end)])
        out = []
        for e, kind, j in events:
            te = self._t_first + e * dt
            if kind == 1:
                out.append(self.update(te, pts.vfd[j], pts.lfd[j]))
            else:
                out.extend(self.update_d4(te, d[j]))
        return out


@dataclass(frozen=True)
class DoFTrajectory:
    """Batch fault decision evaluated at every fractal point.

    Attributes
    ----------
    t : numpy.ndarray, shape (n,)
        Time of each fractal point (end of its frame).
    dof : numpy.ndarray, shape (n,)
        0 where not ``ready``.
    components : numpy.ndarray, shape (n, 3)
    indicators : numpy.ndarray, shape (n, 9)
        Ordered as ``INDICATOR_NAMES``.
    ready : numpy.ndarray of bool, shape (n,)
    """

    t: np.ndarray
    dof: np.ndarray
    components: np.ndarray
    indicators: np.ndarray
    ready: np.ndarray


def degree_of_fault_trajectory(x, dt, model, t0=0.0):
    """Vectorised fault decision over a whole recording.

    At each fractal point the result equals that of :class:`FaultDecision`
    fed the same samples, just after that point (the level-4 window then holds
    the coefficients completed up to that time).

    Parameters
    ----------
    x : array_like, shape (L,)
        Monitored signal.
    dt : float
        Sampling interval.
    model : DegreeOfFault
    t0 : float, optional
        Time of ``x[0]``.

    Returns
    -------
    DoFTrajectory
    """
    x = np.asarray(x, dtype=np.float64)
    m = model
    starts, vfd, lfd = fractal_trajectories(x, m.fd_frame_len, m.fd_hop, m.fd_max_lag)
    n = starts.size
    ends = starts + m.fd_frame_len - 1
    w = m.fd_window
    # Indicators over the last min(j+1, w) points: pad the front with NaN (ignored).
    pad = np.full(w - 1, np.nan)
    ind_s = indicators(sliding_window_view(np.concatenate((pad, vfd)), w)) if n else np.empty((0, 3))
    ind_l = indicators(sliding_window_view(np.concatenate((pad, lfd)), w)) if n else np.empty((0, 3))
    d4 = detail_coefficients(x, m.wavelet, m.level)[m.level - 1]
    w4 = m.d4_window
    # Coefficients known at each fractal point: those whose last sample <= frame end.
    c_end = coefficient_sample_index(np.arange(d4.size), m.level, m.wavelet)
    n_known = np.searchsorted(c_end, ends, side="right")
    padded = np.concatenate((np.full(w4, np.nan), d4))
    # Window of the last w4 known coefficients (NaN padding is ignored).
    rows = sliding_window_view(padded, w4)[n_known] if n else np.empty((0, w4))
    ind_4 = indicators(rows) if n else np.empty((0, 3))
    dof, comps = degree_of_fault(ind_s, ind_l, ind_4, m)
    ready = (np.arange(n) + 1 >= w) & (n_known >= w4)
    return DoFTrajectory(t=t0 + ends * dt, dof=np.where(ready, dof, 0.0), components=comps,
                         indicators=np.concatenate((ind_s, ind_l, ind_4), axis=1), ready=ready)
