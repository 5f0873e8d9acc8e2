"""Wavelet coefficient thresholding functions and threshold-value rules.

Two families, each behind a dispatch table in the style of PyWavelets
``pywt/_thresholding.py``:

* *thresholding functions* ``f(x, lam)`` that shrink coefficients
  (:func:`soft`, eq 22; :func:`hard`, eq 23; :func:`fuzzy`, eqs 24-27 of the
  thesis), selected with :func:`threshold`;
* *threshold rules* that choose ``lam`` per decomposition level
  (:func:`fixed_thresholds`, eq 20; :func:`universal_thresholds`;
  :func:`sure_thresholds`), selected with :func:`level_thresholds`, with the
  noise level from :func:`noise_sigma` (eq 21).

All functions are pure and vectorised. Threshold values broadcast against the
data, so one call handles many channels (one ``lam`` per row).

References
----------
.. [1] D. L. Donoho and I. M. Johnstone, "Ideal spatial adaptation by wavelet
   shrinkage", Biometrika 81(3), 425-455, 1994. DOI:10.1093/biomet/81.3.425
.. [2] D. L. Donoho and I. M. Johnstone, "Adapting to unknown smoothness via
   wavelet shrinkage", J. Amer. Statist. Assoc. 90(432), 1200-1224, 1995.
   DOI:10.1080/01621459.1995.10476626
.. [3] T. Takagi and M. Sugeno, "Fuzzy identification of systems and its
   applications to modeling and control", IEEE Trans. SMC 15(1), 116-132,
   1985. DOI:10.1109/TSMC.1985.6313399
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    "soft",
    "hard",
    "fuzzy",
    "fuzzy_weight",
    "threshold",
    "THRESHOLD_FUNCTIONS",
    "noise_sigma",
    "fixed_thresholds",
    "universal_thresholds",
    "sure_threshold",
    "sure_thresholds",
    "level_thresholds",
    "THRESHOLD_RULES",
    "MAD_TO_SIGMA",
]

#: Median absolute value of a standard normal variable (eq 21 divisor).
MAD_TO_SIGMA = 0.6745


def _check_lam(lam: ArrayLike) -> NDArray[np.float64]:
    lam = np.asarray(lam, dtype=float)
    if np.any(lam < 0):
        raise ValueError("threshold values must be non-negative")
    return lam


def soft(x: ArrayLike, lam: ArrayLike) -> NDArray[np.float64]:
    """Soft thresholding (thesis eq 22).

    ``sgn(x) * max(|x| - lam, 0)``: coefficients below ``lam`` are zeroed and
    the others are shrunk towards zero by ``lam`` [1]_.

    Parameters
    ----------
    x : array_like
        Coefficients (real).
    lam : array_like
        Non-negative threshold, broadcastable against `x`.

    Returns
    -------
    ndarray
        Thresholded coefficients, same shape as the broadcast of `x` and `lam`.

    Examples
    --------
    >>> soft([-3.0, 0.5, 2.0], 1.0)
    array([-2.,  0.,  1.])
    """
    x = np.asarray(x, dtype=float)
    lam = _check_lam(lam)
    return np.sign(x) * np.maximum(np.abs(x) - lam, 0.0)


def hard(x: ArrayLike, lam: ArrayLike) -> NDArray[np.float64]:
    """Hard thresholding (thesis eq 23).

    Keeps coefficients with ``|x| >= lam`` unchanged and zeroes the rest [1]_.

    Parameters
    ----------
    x : array_like
        Coefficients (real).
    lam : array_like
        Non-negative threshold, broadcastable against `x`.

    Returns
    -------
    ndarray
        Thresholded coefficients.

    Examples
    --------
    >>> hard([-3.0, -1.0, 0.5, 2.0], 1.0)
    array([-3., -1.,  0.,  2.])
    """
    x = np.asarray(x, dtype=float)
    lam = _check_lam(lam)
    return np.where(np.abs(x) >= lam, x, 0.0)


def fuzzy_weight(
    u: ArrayLike, alpha: float = 0.75, beta: float = 32.0
) -> NDArray[np.float64]:
    """Gain of the fuzzy threshold as a function of ``u = x / lam``.

    The Takagi-Sugeno system of eqs 24-27 has the rule outputs ``x, 0, x``,
    so its defuzzified output is ``x * w(u)`` with

    ``w = (mu_minus + mu_plus) / (mu_minus + mu_0 + mu_plus)``,

    ``mu_0 = exp(-u**2 / (2 alpha**2))`` (Gaussian of standard deviation
    ``alpha * lam``, eq 24) and ``mu_-/+ = expit(-/+ beta (u +/- 1))``
    (logistic curves centred at ``-/+ lam`` with slope ``beta / lam``,
    eqs 25-26). ``w`` is even in ``u`` and lies in ``[0, 1]``.

    Parameters
    ----------
    u : array_like
        Coefficients divided by the threshold; ``inf`` is allowed.
    alpha : float
        Width of the zero rule, relative to ``lam`` (> 0).
    beta : float
        Steepness of the pass rules (> 0).

    Returns
    -------
    ndarray
        The gain ``w(u)``.

    Notes
    -----
    Every exponential has a non-positive argument (``expit(z)`` is
    ``exp(-|z|) / (1 + exp(-|z|))`` or its complement), so nothing can
    overflow and only plain ``np.exp`` is needed, which numpy vectorises
    (scipy's ``expit`` is ~50x slower per element). Where numerator and
    denominator both underflow to 0 (only for ``alpha`` < 0.03 together
    with ``beta`` > 700) the ratio is formed in the log domain,
    ``expit(log(mu_- + mu_+) - log(mu_0))``.
    """
    if not alpha > 0 or not beta > 0:
        raise ValueError("alpha and beta must be positive")
    # Beyond 1e150 every term has reached its limit (mu_0 = 0, mu_+ = 1);
    # the clamps keep u*u and (u/alpha)**2 finite. NaN propagates.
    u = np.minimum(np.abs(np.asarray(u, dtype=float)), 1e150)
    s = _expit(beta * (u - 1.0)) + _expit(-beta * (u + 1.0))
    r = np.minimum(u, 1e150 * alpha) / alpha
    q = 0.5 * r * r  # -log(mu_0)
    den = s + np.exp(-q)
    lost = den == 0.0
    if not np.any(lost):
        return s / den
    w = np.divide(s, den, out=np.ones_like(s), where=~lost)
    ul = u[lost]
    log_s = np.logaddexp(
        -np.logaddexp(0.0, -beta * (ul - 1.0)), -np.logaddexp(0.0, beta * (ul + 1.0))
    )
    w[lost] = _expit(log_s + q[lost])
    return w


def _expit(z: NDArray) -> NDArray:
    # 1 / (1 + exp(-z)) with exp of non-positive arguments only (no overflow).
    e = np.exp(-np.abs(z))
    return np.where(z >= 0.0, 1.0, e) / (1.0 + e)


def fuzzy(
    x: ArrayLike, lam: ArrayLike, alpha: float = 0.75, beta: float = 32.0
) -> NDArray[np.float64]:
    """Fuzzy (Takagi-Sugeno) thresholding of the thesis (eqs 24-27).

    Three rules [3]_: *x is mu_-* -> ``x``; *x is mu_0* -> ``0``;
    *x is mu_+* -> ``x``, defuzzified by the weighted mean of eq 27. The
    result lies between soft and hard thresholding above ``lam``, lets part
    of the coefficients just below ``lam`` through, and tends to hard
    thresholding for ``|x| >> lam`` (thesis Fig. 3.4).

    Parameters
    ----------
    x : array_like
        Coefficients (real).
    lam : array_like
        Non-negative threshold, broadcastable against `x`. ``lam == 0``
        returns `x` (the limit of the function as ``lam -> 0``).
    alpha : float
        Standard deviation of the zero-rule Gaussian in units of ``lam``
        (thesis default 0.75). Larger values move the curve towards soft.
    beta : float
        Slope of the logistic pass rules in units of ``1 / lam`` (thesis
        default 32). Smaller values pass more sub-threshold coefficients.

    Returns
    -------
    ndarray
        ``x * fuzzy_weight(x / lam, alpha, beta)``.

    Notes
    -----
    Odd in `x` and scale invariant: ``fuzzy(c x, c lam) = c fuzzy(x, lam)``
    for ``c > 0``, because the gain depends on ``x / lam`` only. ERRATA: the
    ``a`` of eq 24 is ``alpha``.

    Examples
    --------
    >>> np.round(fuzzy([0.0, 0.5, 1.0, 3.0], 1.0), 4)
    array([0.    , 0.    , 0.5488, 2.999 ])
    """
    x = np.asarray(x, dtype=float)
    lam = _check_lam(lam)
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # |x|/0 and huge/tiny overflow to inf: gain 1, the correct limit.
        # lam == 0 is the identity (also for x == 0, where 0/0 gives NaN).
        u = np.abs(x) / lam
    if np.ndim(lam) == 0:
        return x if lam == 0 else x * fuzzy_weight(u, alpha, beta)
    return x * np.where(lam == 0, 1.0, fuzzy_weight(u, alpha, beta))


#: Thresholding functions by name, for :func:`threshold` and the denoiser.
THRESHOLD_FUNCTIONS = {"soft": soft, "hard": hard, "fuzzy": fuzzy}


def threshold(
    x: ArrayLike, lam: ArrayLike, method: str = "fuzzy", **options: float
) -> NDArray[np.float64]:
    """Threshold coefficients with the named function.

    Parameters
    ----------
    x : array_like
        Coefficients.
    lam : array_like
        Non-negative threshold, broadcastable against `x`.
    method : {'fuzzy', 'soft', 'hard'}
        Thresholding function, see :data:`THRESHOLD_FUNCTIONS`.
    **options
        ``alpha`` and ``beta`` for ``'fuzzy'``; not accepted by the others.

    Returns
    -------
    ndarray
        Thresholded coefficients.
    """
    try:
        func = THRESHOLD_FUNCTIONS[method]
    except KeyError:
        keys = ", ".join(f"'{k}'" for k in sorted(THRESHOLD_FUNCTIONS))
        raise ValueError(f"method must be one of {keys}, got {method!r}") from None
    return func(x, lam, **options)


# --------------------------------------------------------------------------
# Threshold values
# --------------------------------------------------------------------------


def noise_sigma(d1: ArrayLike, axis: int = -1) -> NDArray[np.float64]:
    """Robust noise standard deviation from level-1 details (thesis eq 21).

    ``median(|d1|) / 0.6745`` [1]_: the finest detail coefficients of a
    smooth signal are dominated by the noise, and the median ignores the few
    large coefficients carried by edges.

    Parameters
    ----------
    d1 : array_like
        Level-1 detail coefficients.
    axis : int
        Axis along which the median is taken.

    Returns
    -------
    ndarray
        Estimated sigma, with `axis` kept as length 1 for broadcasting.
    """
    a = np.abs(np.asarray(d1, dtype=float))
    last = axis in (-1, a.ndim - 1)
    a = a if last else np.moveaxis(a, axis, -1)
    m = a.shape[-1]
    if m == 0:
        raise ValueError("no level-1 detail coefficients")
    # np.median costs ~4x this partition for the short streaming windows.
    lo, hi = (m - 1) // 2, m // 2
    part = np.partition(a, (lo, hi), axis=-1)
    med = 0.5 * (part[..., lo : lo + 1] + part[..., hi : hi + 1])
    return (med if last else np.moveaxis(med, -1, axis)) / MAD_TO_SIGMA


def fixed_thresholds(sigma: ArrayLike, n: int, levels: int) -> list[NDArray]:
    """Level-dependent fixed thresholds of thesis eq 20.

    ``lam_j = sigma * sqrt(2 ln(n / 2**j))`` for ``j = 1 .. levels``
    (ERRATA: level dependent, not the universal threshold). ``n / 2**j``
    approximates the number of coefficients at level `j`; where it drops
    to 1 or below the threshold is 0.

    Parameters
    ----------
    sigma : array_like
        Noise standard deviation (scalar or one per channel).
    n : int
        Signal length.
    levels : int
        Number of detail levels.

    Returns
    -------
    list of ndarray
        ``[lam_1, ..., lam_levels]``, finest first, each shaped like `sigma`.
    """
    sigma = np.asarray(sigma, dtype=float)
    return [
        sigma * np.sqrt(2.0 * max(np.log(n / 2.0**j), 0.0))
        for j in range(1, levels + 1)
    ]


def universal_thresholds(sigma: ArrayLike, n: int, levels: int) -> list[NDArray]:
    """Universal (VisuShrink) threshold ``sigma * sqrt(2 ln n)`` for every level [1]_.

    Parameters
    ----------
    sigma : array_like
        Noise standard deviation.
    n : int
        Signal length.
    levels : int
        Number of detail levels.

    Returns
    -------
    list of ndarray
        The same threshold repeated for levels ``1 .. levels``.
    """
    lam = np.asarray(sigma, dtype=float) * np.sqrt(2.0 * np.log(max(n, 1)))
    return [lam] * levels


def sure_threshold(
    d: ArrayLike, sigma: ArrayLike, hybrid: bool = True
) -> NDArray[np.float64]:
    """SureShrink threshold of one level (Donoho & Johnstone 1995 [2]_).

    Minimises Stein's unbiased estimate of the soft-thresholding risk of the
    normalised coefficients ``z = d / sigma``,

    ``SURE(t) = m - 2 #{|z_i| <= t} + sum_i min(|z_i|, t)**2``,

    over the candidates ``t in {|z_i|}`` capped at ``sqrt(2 ln m)``. With
    `hybrid` the universal threshold ``sqrt(2 ln m)`` is used when the
    level is sparse, ``mean(z**2 - 1) <= log2(m)**1.5 / sqrt(m)``, where SURE
    is known to be unreliable.

    Parameters
    ----------
    d : array_like
        Detail coefficients of one level, along the last axis.
    sigma : array_like
        Noise standard deviation, broadcastable against `d` (last axis 1).
    hybrid : bool
        Apply the sparsity test of SureShrink.

    Returns
    -------
    ndarray
        Threshold (in the units of `d`), last axis of length 1.
    """
    d = np.asarray(d, dtype=float)
    sigma = np.asarray(sigma, dtype=float)
    m = d.shape[-1]
    if m == 0:
        return np.zeros(d.shape[:-1] + (1,))
    k = np.arange(m)
    t_univ = np.sqrt(2.0 * np.log(m))
    with np.errstate(divide="ignore", invalid="ignore", over="ignore"):
        # sigma == 0 (noise-free input) gives inf/nan here; those channels
        # get a zero threshold below, so the intermediate values are unused.
        z2 = np.sort((d / sigma) ** 2, axis=-1)
        # Risk at t**2 = z2[k]: k+1 values at or below t, the rest clipped.
        risk = m - 2.0 * (k + 1) + np.cumsum(z2, axis=-1) + (m - 1 - k) * z2
        best = np.take_along_axis(z2, np.argmin(risk, axis=-1)[..., None], axis=-1)
        t = np.minimum(np.sqrt(best), t_univ)
        if hybrid:
            energy = np.mean(z2, axis=-1, keepdims=True) - 1.0
            t = np.where(energy <= np.log2(m) ** 1.5 / np.sqrt(m), t_univ, t)
    return np.where(sigma > 0, t * sigma, 0.0)


def sure_thresholds(
    details: list[NDArray], sigma: ArrayLike, hybrid: bool = True
) -> list[NDArray]:
    """SureShrink threshold for each detail level.

    Parameters
    ----------
    details : list of ndarray
        Detail coefficients, finest level first, along the last axis.
    sigma : array_like
        Noise standard deviation (last axis of length 1).
    hybrid : bool
        See :func:`sure_threshold`.

    Returns
    -------
    list of ndarray
        One threshold per level, finest first.
    """
    return [sure_threshold(d, sigma, hybrid) for d in details]


def _fixed_rule(details, sigma, n):
    return fixed_thresholds(sigma, n, len(details))


def _universal_rule(details, sigma, n):
    return universal_thresholds(sigma, n, len(details))


def _sure_rule(details, sigma, n):
    return sure_thresholds(details, sigma)


#: Threshold rules by name: ``rule(details, sigma, n) -> [lam_1, ...]``.
THRESHOLD_RULES = {
    "fixed": _fixed_rule,
    "universal": _universal_rule,
    "sure": _sure_rule,
}


def level_thresholds(
    details: list[NDArray], sigma: ArrayLike, n: int, rule: str = "fixed"
) -> list[NDArray]:
    """Threshold values for each detail level by the named rule.

    Parameters
    ----------
    details : list of ndarray
        Detail coefficients, finest level (j = 1) first.
    sigma : array_like
        Noise standard deviation, broadcastable against each level.
    n : int
        Length of the signal that was decomposed.
    rule : {'fixed', 'universal', 'sure'}
        Eq 20, the universal threshold, or SureShrink.

    Returns
    -------
    list of ndarray
        ``[lam_1, ..., lam_J]``, finest first.
    """
    try:
        func = THRESHOLD_RULES[rule]
    except KeyError:
        keys = ", ".join(f"'{k}'" for k in sorted(THRESHOLD_RULES))
        raise ValueError(f"threshold must be one of {keys}, got {rule!r}") from None
    return func(details, sigma, n)
