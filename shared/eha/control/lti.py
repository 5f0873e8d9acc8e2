"""Discretisation of real zpk filters into cascades of first-order sections.

A continuous zpk with ``n`` real zeros and ``n`` real poles (an Oustaloup
approximation) is mapped to discrete time with the bilinear (Tustin)
transform, :func:`scipy.signal.bilinear_zpk`, and realised as a cascade of
``n`` first-order sections, one per zero/pole pair::

    H(z) = g * prod_i (1 - zd_i z^-1) / (1 - pd_i z^-1)

Each section is run in transposed direct form II.  The realisation never
forms polynomial (tf) coefficients: an order-5 Oustaloup polynomial has
coefficients spanning ~20 orders of magnitude and its roots near ``z = 1``
are hypersensitive to coefficient rounding, whereas a first-order section
stores its root exactly (see docs/control.md for the measured loss).

Sections are stored as rows ``[b0, b1, a1]`` of an ``(n, 3)`` float64 array
(``y = b0 x + s;  s' = b1 x - a1 y``) with one state per section, so the
per-sample kernels below can be called from numba-compiled loops.

References
----------
.. [1] A. V. Oppenheim, R. W. Schafer, "Discrete-Time Signal Processing",
   3rd ed., sections 6.3-6.5 (transposed forms, cascade structures) and
   7.1 (bilinear transformation, prewarping).
"""

from __future__ import annotations

from typing import NamedTuple

import numba
import numpy as np
from scipy import signal

__all__ = [
    "Cascade",
    "tustin_cascade",
    "cascade_response",
    "cascade_dc_gain",
    "cascade_step",
    "cascade_filter",
    "cascade_equilibrium",
]


class Cascade(NamedTuple):
    """Discrete cascade: ``gain * prod_i (b0 + b1 z^-1) / (1 + a1 z^-1)``."""

    sos: np.ndarray  # (n, 3) rows [b0, b1, a1]
    gain: float
    fs: float


def _bilinear_fs(fs: float, prewarp: float | None) -> float:
    """Bilinear constant ``c/2`` such that ``s = c (z - 1)/(z + 1)``.

    With prewarping at ``w0`` the continuous and discrete responses agree
    exactly at ``w0``: ``c = w0 / tan(w0 T / 2)``.
    """
    if prewarp is None:
        return fs
    w0 = float(prewarp)
    if not (0.0 < w0 < np.pi * fs):
        raise ValueError(f"prewarp frequency {w0} rad/s must lie in (0, pi*fs)")
    return w0 / (2.0 * np.tan(w0 / (2.0 * fs)))


def tustin_cascade(zeros, poles, gain: float, fs: float, prewarp: float | None = None) -> Cascade:
    """Tustin discretisation of a real, proper zpk into first-order sections.

    Parameters
    ----------
    zeros, poles : array_like of float
        Real roots (left half-plane for a stable filter), equal in number.
        Zero ``i`` is paired with pole ``i`` after sorting both by magnitude,
        which for interlaced roots (Oustaloup) keeps each section close to
        unity gain and its state of the order of its input.
    gain : float
        Continuous gain ``k`` of ``k * prod(s - z) / prod(s - p)``.
    fs : float
        Sampling rate in Hz.
    prewarp : float, optional
        Frequency in rad/s at which the responses are matched exactly.

    Returns
    -------
    Cascade
    """
    z = np.asarray(zeros, dtype=np.float64).ravel()
    p = np.asarray(poles, dtype=np.float64).ravel()
    if z.size != p.size:
        raise ValueError("a first-order cascade needs as many zeros as poles")
    if not (np.isfinite(fs) and fs > 0):
        raise ValueError(f"fs must be positive, got {fs}")
    fs_b = _bilinear_fs(fs, prewarp)
    zd, pd, kd = signal.bilinear_zpk(z, p, gain, fs_b)
    zd = np.real(zd[np.argsort(np.abs(z))])
    pd = np.real(pd[np.argsort(np.abs(p))])
    sos = np.empty((z.size, 3), dtype=np.float64)
    sos[:, 0] = 1.0
    sos[:, 1] = -zd
    sos[:, 2] = -pd
    return Cascade(sos, float(np.real(kd)), float(fs))


def cascade_response(casc: Cascade, w) -> np.ndarray:
    """Frequency response of a cascade at angular frequencies ``w`` (rad/s)."""
    zinv = np.exp(-1j * np.asarray(w, dtype=np.float64) / casc.fs)[..., None]
    b0, b1, a1 = casc.sos[:, 0], casc.sos[:, 1], casc.sos[:, 2]
    return casc.gain * np.prod((b0 + b1 * zinv) / (1.0 + a1 * zinv), axis=-1)


def cascade_dc_gain(sos: np.ndarray, gain: float) -> float:
    """DC gain ``H(z = 1)`` of a cascade."""
    return float(gain * np.prod((sos[:, 0] + sos[:, 1]) / (1.0 + sos[:, 2])))


@numba.njit(cache=True)
def cascade_step(sos, state, x):
    """Advance a unit-gain cascade by one sample (in place on ``state``).

    Parameters
    ----------
    sos : ndarray, shape (n, 3)
        Rows ``[b0, b1, a1]``.
    state : ndarray, shape (n,)
        One transposed-direct-form-II state per section; updated in place.
    x : float
        Input sample.

    Returns
    -------
    float
        Output of the cascade without the overall gain.
    """
    y = x
    for i in range(sos.shape[0]):
        xi = y
        y = sos[i, 0] * xi + state[i]
        state[i] = sos[i, 1] * xi - sos[i, 2] * y
    return y


@numba.njit(cache=True)
def cascade_equilibrium(sos, state, x):
    """Set ``state`` to the steady state for a constant input ``x``.

    After this call a constant input ``x`` produces a constant output (the
    DC gain times ``x``) from the first sample on; used for bumpless
    parameter changes.

    Returns
    -------
    float
        The steady output without the overall gain.
    """
    y = x
    for i in range(sos.shape[0]):
        xi = y
        y = xi * (sos[i, 0] + sos[i, 1]) / (1.0 + sos[i, 2])
        state[i] = sos[i, 1] * xi - sos[i, 2] * y
    return y


@numba.njit(cache=True)
def _filter_kernel(sos, gain, x, state):
    out = np.empty_like(x)
    for n in range(x.shape[0]):
        out[n] = gain * cascade_step(sos, state, x[n])
    return out


def cascade_filter(casc: Cascade, x, state: np.ndarray | None = None) -> np.ndarray:
    """Filter a whole signal through a cascade.

    Parameters
    ----------
    casc : Cascade
    x : array_like
        Input samples.
    state : ndarray, optional
        Initial section states (zeros by default); updated in place.

    Returns
    -------
    ndarray
    """
    x = np.ascontiguousarray(x, dtype=np.float64)
    if state is None:
        state = np.zeros(casc.sos.shape[0])
    return _filter_kernel(casc.sos, casc.gain, x, state)
