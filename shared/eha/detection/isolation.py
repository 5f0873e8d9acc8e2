"""Fault isolation: internal leakage vs effective bulk modulus change (thesis 4.2).

Two modes, each comparing measured statistics with those of the healthy
system as ratios, so that the rules do not depend on units or rig:

Operating mode (section 4.2.2, Figs 4.11-4.15), on the jerk signal.
    Level-1 detail coefficients separate a bulk modulus change (larger
    maximum and variance) from a healthy system or a leakage (similar);
    level-4 (or 5) coefficients separate a leakage (larger) from the other
    two.  Per level the score is
    ``s_j = (log(amax_j / amax_j,healthy) + log(var_j / var_j,healthy) / 2) / 2``
    with the medians of the moving statistics (windows of 128 coefficients);
    the variance enters as a square root so both terms are log amplitude
    ratios.  Relative to ``tol = log(1 + rel_tol)``: ``e_bulk = s_1 / tol``,
    ``e_leak = s_4 / tol``.

Non-operating mode (section 4.2.1, Table 4.1, Fig. 4.8), on a pressure
segment just after the input has returned to zero and the transient has
passed (while the residual oscillation is above the noise; selecting the
segment is the caller's job, see :func:`quiet_segments`).
    A leakage raises both fractal dimensions by ~0.8 and lowers the detail
    coefficients by orders of magnitude; a bulk modulus change raises the
    dimensions by ~0.05 and the detail magnitudes.  With ``dD`` the mean rise
    of ``(D_sigma + D_l) / 2`` and ``rho`` the log ratio of the detail RMS
    (levels ``1 .. levels``): ``e_leak = max(dD / leak_rise, -rho / tol)``,
    ``e_bulk = rho / tol``.

Decision (both modes): if ``max(e_leak, e_bulk) < 1`` the system is healthy
with confidence ``1 - max(e_leak, e_bulk, 0)``; otherwise the fault with the
larger evidence, with confidence ``(e_max - max(e_other, 0)) / e_max``
(1 when the other measure is at or below its healthy level, 0 when both are
equally raised).  ``rel_tol`` and ``leak_rise`` are settings of the
reference models; their defaults (0.25 and 0.3) are not tuned on simulator
data, which other parts of the project validate.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, PositiveFloat, PositiveInt

from .fractal import fractal_trajectories
from .wavelet_stats import detail_coefficients, moving_statistics

__all__ = [
    "IsolationResult",
    "NonOperatingReference",
    "OperatingReference",
    "decide",
    "isolate_non_operating",
    "isolate_operating",
    "non_operating_reference",
    "operating_reference",
    "quiet_segments",
]

FaultType = Literal["healthy", "internal_leakage", "bulk_modulus"]


@dataclass(frozen=True)
class IsolationResult:
    """Isolated fault type.

    Attributes
    ----------
    fault_type : {"healthy", "internal_leakage", "bulk_modulus"}
    confidence : float
        In ``[0, 1]``.
    evidence : dict
        ``{"internal_leakage": e_leak, "bulk_modulus": e_bulk}`` (1 = at the
        tolerance).
    """

    fault_type: FaultType
    confidence: float
    evidence: dict


def decide(e_leak, e_bulk):
    """Fault type and confidence from the two evidences (module docstring)."""
    e = {"internal_leakage": float(e_leak), "bulk_modulus": float(e_bulk)}
    top = max(e, key=e.get)
    e_max = e[top]
    if not e_max >= 1.0:
        return IsolationResult("healthy", float(np.clip(1.0 - max(e_max, 0.0), 0.0, 1.0)), e)
    other = e["bulk_modulus" if top == "internal_leakage" else "internal_leakage"]
    return IsolationResult(top, float((e_max - max(other, 0.0)) / e_max), e)


class OperatingReference(BaseModel):
    """Healthy level-1 / level-high statistics of the jerk signal (operating mode)."""

    model_config = ConfigDict(extra="forbid")

    wavelet: str = "db4"
    window: PositiveInt = 128
    level_high: Literal[4, 5] = 4
    amax_1: PositiveFloat
    var_1: PositiveFloat
    amax_high: PositiveFloat
    var_high: PositiveFloat
    rel_tol: PositiveFloat = 0.25


def _level_medians(x, wavelet, level_high, window):
    d = detail_coefficients(x, wavelet, level_high)
    out = []
    for c in (d[0], d[level_high - 1]):
        st = moving_statistics(c, window, step=max(1, window // 4))
        if st.end.size == 0:
            raise ValueError("signal too short for one window of coefficients")
        out += [float(np.median(st.amax)), float(np.median(st.var))]
    return out


def operating_reference(healthy_jerk, wavelet="db4", window=128, level_high=4, rel_tol=0.25):
    """Build an :class:`OperatingReference` from healthy jerk recordings (medians pooled)."""
    vals = np.array([_level_medians(np.asarray(x, dtype=np.float64), wavelet, level_high, window)
                     for x in healthy_jerk])
    a1, v1, ah, vh = np.median(vals, axis=0)
    return OperatingReference(wavelet=wavelet, window=window, level_high=level_high,
                              amax_1=a1, var_1=v1, amax_high=ah, var_high=vh, rel_tol=rel_tol)


def isolate_operating(jerk, reference):
    """Isolate the fault type from the jerk signal in operating mode.

    Parameters
    ----------
    jerk : array_like
        Jerk signal, long enough for one window of level-``level_high``
        coefficients.
    reference : OperatingReference

    Returns
    -------
    IsolationResult
    """
    r = reference
    a1, v1, ah, vh = _level_medians(np.asarray(jerk, dtype=np.float64), r.wavelet,
                                    r.level_high, r.window)
    tol = np.log1p(r.rel_tol)
    with np.errstate(divide="ignore"):
        s1 = 0.5 * (np.log(a1 / r.amax_1) + 0.5 * np.log(v1 / r.var_1))
        sh = 0.5 * (np.log(ah / r.amax_high) + 0.5 * np.log(vh / r.var_high))
    return decide(sh / tol, s1 / tol)


class NonOperatingReference(BaseModel):
    """Healthy fractal dimensions and detail RMS of a settling pressure segment."""

    model_config = ConfigDict(extra="forbid")

    fd_frame_len: PositiveInt = 1024
    fd_hop: PositiveInt = 512
    fd_max_lag: PositiveInt = 16
    wavelet: str = "db4"
    levels: PositiveInt = 7
    fd_mean: float = Field(ge=1.0, le=2.5)
    detail_rms: PositiveFloat
    rel_tol: PositiveFloat = 0.25
    leak_rise: PositiveFloat = 0.3


def _segment_features(x, frame_len, hop, max_lag, wavelet, levels):
    _, vfd, lfd = fractal_trajectories(x, frame_len, hop, max_lag)
    fd = np.concatenate((vfd, lfd))
    fd = fd[np.isfinite(fd)]
    if fd.size == 0:
        raise ValueError("segment has no frame with a defined fractal dimension")
    d = np.concatenate(detail_coefficients(x, wavelet, levels))
    if d.size == 0:
        raise ValueError("segment shorter than the wavelet support")
    return float(fd.mean()), float(np.sqrt(np.mean(d * d)))


def non_operating_reference(healthy_segments, frame_len=1024, hop=512, max_lag=16,
                            wavelet="db4", levels=7, rel_tol=0.25, leak_rise=0.3):
    """Build a :class:`NonOperatingReference` from healthy settling segments."""
    feats = np.array([_segment_features(np.asarray(x, dtype=np.float64), frame_len, hop,
                                        max_lag, wavelet, levels) for x in healthy_segments])
    return NonOperatingReference(fd_frame_len=frame_len, fd_hop=hop, fd_max_lag=max_lag,
                                 wavelet=wavelet, levels=levels,
                                 fd_mean=float(np.mean(feats[:, 0])),
                                 detail_rms=float(np.exp(np.mean(np.log(feats[:, 1])))),
                                 rel_tol=rel_tol, leak_rise=leak_rise)


def isolate_non_operating(pressure, reference):
    """Isolate the fault type from a settling pressure segment (non-operating mode).

    Parameters
    ----------
    pressure : array_like
        Segment after the input returned to zero, at least one fractal frame.
    reference : NonOperatingReference

    Returns
    -------
    IsolationResult
    """
    r = reference
    fd, rms = _segment_features(np.asarray(pressure, dtype=np.float64), r.fd_frame_len,
                                r.fd_hop, r.fd_max_lag, r.wavelet, r.levels)
    tol = np.log1p(r.rel_tol)
    with np.errstate(divide="ignore"):
        rho = np.log(rms / r.detail_rms)
    d_fd = fd - r.fd_mean
    return decide(max(d_fd / r.leak_rise, -rho / tol), rho / tol)


def quiet_segments(u, length, skip=0, tol=0.0):
    """Segments that start ``skip`` samples after the input returns to zero.

    Parameters
    ----------
    u : array_like
        Input (command) signal.
    length : int
        Segment length in samples.
    skip : int, optional
        Samples to skip after the return to zero (the transient).
    tol : float, optional
        ``|u| <= tol`` counts as zero.

    Returns
    -------
    numpy.ndarray of int
        Start indices ``s`` such that ``u`` was non-zero at ``s - skip - 1``
        and is zero on ``[s - skip, s + length)``.
    """
    zero = np.abs(np.asarray(u, dtype=np.float64)) <= tol
    z = np.concatenate(([False], zero, [False])).astype(np.int8)
    edges = np.diff(z)
    begin = np.nonzero(edges == 1)[0]
    end = np.nonzero(edges == -1)[0]
    # Only returns to zero (a non-zero sample before), long enough to hold the segment.
    ok = (begin > 0) & (end - begin >= skip + length)
    return begin[ok] + skip
