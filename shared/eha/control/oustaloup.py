"""Oustaloup recursive approximation of the fractional operator s^alpha.

The thesis (section 5.1, eqs 42-51) approximates ``s^alpha`` on a frequency
band ``[w_b, w_h]`` by ``N = 2M + 1`` real zero/pole pairs.  Eqs 50/51 are
misprinted (they put every corner below the band); this module implements the
standard form of Oustaloup et al. (2000), as in FOMCON ``oustafod``::

    H(s) = w_h^alpha * prod_{k=-M}^{M} (s + w'_k) / (s + w_k)
    w'_k = w_b (w_h / w_b)^((k + M + 1/2 - alpha/2) / N)     (zeros)
    w_k  = w_b (w_h / w_b)^((k + M + 1/2 + alpha/2) / N)     (poles)

Properties used by the tests: ``H(0) = w_b^alpha``, ``H(inf) = w_h^alpha``
and ``|H(j w_u)| = w_u^alpha`` at ``w_u = sqrt(w_b w_h)`` (exactly 1 for the
normalised operator ``(s / w_u)^alpha`` of eq 43).  For ``alpha = +-1`` the
recursion telescopes to one lead (lag) pair, i.e. a derivative filtered at
``w_h`` (an integrator leaking below ``w_b``).

References
----------
.. [1] A. Oustaloup, F. Levron, B. Mathieu, F. M. Nanot, "Frequency-band
   complex noninteger differentiator: characterization and synthesis",
   IEEE Trans. Circuits Syst. I 47(1), 25-39, 2000.
.. [2] A. Tepljakov, FOMCON toolbox for MATLAB, function ``oustafod``.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator

__all__ = [
    "ZPK",
    "ApproxError",
    "OustaloupBand",
    "default_band",
    "oustaloup_zpk",
    "zpk_response",
    "central_band",
    "approximation_error",
]

#: Fraction of the Nyquist frequency that caps the default upper corner w_h:
#: at 0.1 * Nyquist the Tustin frequency warping is 0.8 % and the discretised
#: approximation stays within the tolerances of docs/control.md.
WH_NYQUIST_FRACTION = 0.1
#: Rate-independent cap on the default w_h in rad/s: a decade and more above
#: the few-rad/s velocity loop and above the first notch (62.8 rad/s) of the
#: thesis's 100-point/1 kHz regression velocity estimate, beyond which the
#: derivative would only amplify estimator noise (gain Kd * w_h^mu).
WH_MAX = 100.0
#: Default lower corner w_b in rad/s (period ~630 s: far below the
#: few-rad/s velocity loop and below any task cycle of the excavator arm).
DEFAULT_WB = 0.01


class ZPK(NamedTuple):
    """Zeros, poles and gain of ``k * prod(s - z) / prod(s - p)``."""

    zeros: np.ndarray
    poles: np.ndarray
    gain: float


class OustaloupBand(BaseModel):
    """Validated approximation band and order.

    Parameters
    ----------
    wb, wh : float
        Lower and upper transitional frequencies in rad/s, ``0 < wb < wh``.
    order : int
        ``M``; the approximation has ``2M + 1`` zero/pole pairs (2-4, thesis
        section 5.1).
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    wb: float = Field(gt=0.0, allow_inf_nan=False)
    wh: float = Field(gt=0.0, allow_inf_nan=False)
    order: int = Field(default=2, ge=2, le=4)

    @model_validator(mode="after")
    def _ordered(self) -> "OustaloupBand":
        if not self.wh > self.wb:
            raise ValueError(f"wh ({self.wh}) must exceed wb ({self.wb})")
        return self


def default_band(rate_hz: float, order: int = 2) -> OustaloupBand:
    """Default band for a controller sampled at ``rate_hz``.

    ``w_b = 0.01`` rad/s and ``w_h = min(100 rad/s, 0.1 * pi * rate_hz)``:
    [0.01, 100] rad/s at 1 kHz, [0.01, 31.4] rad/s at 100 Hz.  The reasons
    (discretisation error near Nyquist, velocity-loop bandwidth of a few
    rad/s, derivative noise gain ``Kd * w_h^mu``) are given in
    docs/control.md.

    Parameters
    ----------
    rate_hz : float
        Sampling rate of the loop in Hz.
    order : int
        Oustaloup order ``M``.

    Returns
    -------
    OustaloupBand
    """
    if not (np.isfinite(rate_hz) and rate_hz > 0):
        raise ValueError(f"rate_hz must be positive and finite, got {rate_hz}")
    wh = min(WH_MAX, WH_NYQUIST_FRACTION * np.pi * rate_hz)
    return OustaloupBand(wb=DEFAULT_WB, wh=wh, order=order)


def _check_alpha(alpha: float) -> float:
    alpha = float(alpha)
    if not (-1.0 <= alpha <= 1.0):
        raise ValueError(f"alpha must lie in [-1, 1], got {alpha}")
    return alpha


def oustaloup_zpk(alpha: float, wb: float, wh: float, order: int = 2) -> ZPK:
    """Zeros, poles and gain of the Oustaloup approximation of ``s^alpha``.

    Parameters
    ----------
    alpha : float
        Fractional order in ``[-1, 1]``; negative values give a fractional
        integrator (with the finite DC gain ``w_b^alpha``).
    wb, wh : float
        Band ``[wb, wh]`` in rad/s.
    order : int
        ``M`` (2-4); ``2M + 1`` zero/pole pairs.

    Returns
    -------
    ZPK
        ``zeros`` and ``poles`` as negative real numbers, ascending in
        magnitude, and ``gain = wh^alpha``.

    Examples
    --------
    >>> z, p, k = oustaloup_zpk(0.5, 0.01, 100.0, order=2)
    >>> bool(abs(abs(zpk_response(z, p, k, [1.0])[0]) - 1.0) < 1e-12)
    True
    """
    alpha = _check_alpha(alpha)
    band = OustaloupBand(wb=wb, wh=wh, order=order)
    m = band.order
    n = 2 * m + 1
    k = np.arange(-m, m + 1, dtype=np.float64)
    ratio = band.wh / band.wb
    zeros = -band.wb * ratio ** ((k + m + 0.5 - alpha / 2.0) / n)
    poles = -band.wb * ratio ** ((k + m + 0.5 + alpha / 2.0) / n)
    return ZPK(zeros, poles, float(band.wh**alpha))


def zpk_response(zeros, poles, gain, w) -> np.ndarray:
    """Frequency response ``H(j w)`` of a continuous zpk, evaluated in product form.

    The product of first-order factors is used instead of polynomial
    coefficients, which lose digits for spread-out real roots.

    Parameters
    ----------
    zeros, poles : array_like
        Roots (complex or real).
    gain : float
    w : array_like
        Angular frequencies in rad/s.

    Returns
    -------
    ndarray of complex
    """
    s = 1j * np.asarray(w, dtype=np.float64)[..., None]
    z = np.asarray(zeros, dtype=np.complex128)
    p = np.asarray(poles, dtype=np.complex128)
    if z.size != p.size:
        # Unequal degree: fall back to separate products.
        return gain * np.prod(s - z, axis=-1) / np.prod(s - p, axis=-1)
    return gain * np.prod((s - z) / (s - p), axis=-1)


def central_band(wb: float, wh: float, margin_decades: float = 1.0) -> tuple[float, float]:
    """Central part of ``[wb, wh]``: ``margin_decades`` inside each edge.

    The tolerances of docs/control.md hold on this sub-band; within about a
    decade of the edges the approximation bends towards the constant
    asymptotes ``wb^alpha`` and ``wh^alpha`` by construction.

    Raises
    ------
    ValueError
        If the band is narrower than twice the margin.
    """
    lo = wb * 10.0**margin_decades
    hi = wh / 10.0**margin_decades
    if not lo < hi:
        raise ValueError(
            f"band [{wb}, {wh}] is narrower than 2 x {margin_decades} decades; "
            "no central part to evaluate"
        )
    return lo, hi


class ApproxError(NamedTuple):
    """Worst-case error of an approximation over a frequency grid."""

    mag_db: float  # max |20 log10 |H| - 20 log10 |(jw)^alpha||
    phase_deg: float  # max |angle H - alpha * 90 deg|
    w_lo: float
    w_hi: float


def approximation_error(
    alpha: float,
    wb: float,
    wh: float,
    order: int = 2,
    margin_decades: float = 1.0,
    n_points: int = 400,
) -> ApproxError:
    """Maximum magnitude (dB) and phase (deg) error against exact ``(j w)^alpha``.

    Evaluated on ``n_points`` log-spaced frequencies over
    :func:`central_band`.

    Parameters
    ----------
    alpha, wb, wh, order
        As in :func:`oustaloup_zpk`.
    margin_decades : float
        Decades excluded at each end of the band.
    n_points : int
        Grid size.

    Returns
    -------
    ApproxError
    """
    z, p, k = oustaloup_zpk(alpha, wb, wh, order)
    lo, hi = central_band(wb, wh, margin_decades)
    w = np.geomspace(lo, hi, n_points)
    h = zpk_response(z, p, k, w)
    mag_err = 20.0 * np.log10(np.abs(h)) - 20.0 * alpha * np.log10(w)
    phase_err = np.degrees(np.angle(h)) - 90.0 * alpha
    return ApproxError(
        float(np.max(np.abs(mag_err))), float(np.max(np.abs(phase_err))), lo, hi
    )
