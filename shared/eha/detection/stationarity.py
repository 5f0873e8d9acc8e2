"""Wavelet spectrum test of second-order stationarity (thesis section 4.1.1).

A test in the spirit of von Sachs & Neumann (2000) and of Nason's ``hwtos2``
(R package ``locits``, 2013), written from the papers' description; there is
no Python implementation to compare with and no R code was consulted.  Under
the null hypothesis the evolutionary wavelet spectrum is constant in time, so
the Haar wavelet coefficients of its estimate over time have mean zero; large
standardised Haar coefficients indicate non-stationarity.

Procedure for a frame ``x[0:N]`` (all steps vectorised over frames):

1. Centre the frame.
2. Non-decimated Haar wavelet coefficients at scales ``i = 1 .. I``
   (``psi_i`` = ``+2**(-i/2)`` on ``2**(i-1)`` samples then ``-2**(-i/2)``),
   only at the ``N - 2**i + 1`` positions where the wavelet lies inside the
   frame (no periodic wrap: the wrap would join the two ends of a
   non-stationary frame).
3. Raw wavelet periodogram ``I_{i,k} = d_{i,k}**2`` (not bias-corrected:
   the correction by the inverse of the A matrix mixes scales with a
   linear map that is constant in time, which cannot create or remove a time
   variation, and it inflates the variance; ``hwtos2`` tests the raw
   periodogram likewise).
4. Decimated Haar coefficients of each periodogram scale over time, for block
   lengths ``b = 2**s``: the difference of the means ``B1, B2`` of ``I``
   over pairs of adjacent blocks starting every ``b`` positions (the
   decimated pairs, every ``2b``, plus the pairs shifted by half a pair: a
   change at a dyadic point such as mid-frame would otherwise fall between
   two pairs at every scale but the coarsest, which the valid periodogram,
   ``N - 2**i + 1`` long, cannot hold).  Only
   blocks holding at least ``min_blocks_per_support`` wavelet supports
   (``b >= min_blocks_per_support * 2**i``) are used: adjacent periodogram
   values are strongly correlated over one support.
5. Null variance for a Gaussian stationary process with autocovariance
   ``c``: ``Cov(I_{i,k}, I_{i,k+t}) = 2 g_i(t)**2`` with
   ``g_i(t) = sum_r c(t + r) Psi_i(r)`` (``Psi_i`` the autocorrelation
   wavelet), so ``Var(B2 - B1) = (1 / b**2) sum_t R_b(t) 2 g_i(t)**2`` where
   ``R_b`` is the autocorrelation of the +-1 Haar pattern of length ``2b``
   and ``E I = g_i(0)``.  ``c`` is the sample autocovariance of the frame
   (stationary under the null), truncated after ``max_lag`` lags with a
   Bartlett taper.
6. The block means are sums of a few correlated chi-square variables: their
   linear Haar difference is far from normal in the tails that a multiple
   test looks at (measured: 2-9 times the normal rate of ``|z| > 3.5`` for
   white noise).  The statistic is therefore the Wilson-Hilferty difference
   ``z = (B2**(1/3) - B1**(1/3)) / sd`` with the delta-method
   ``sd = sqrt(Var(B2 - B1)) / (3 g_i(0)**(2/3))``, whose tails are at or
   below the normal rate for white noise and AR(1) with phi = 0.9.
7. Two-sided normal p-values and a multiple-test correction over all
   ``(i, b, position)``: Bonferroni (default) or the Benjamini-Hochberg false
   discovery rate.  The frame's p-value is the smallest adjusted p-value; the
   frame is stationary when it exceeds ``alpha``.

Measured size and power are in ``docs/fault_detection.md`` (reproduced by
``tools/validate_stationarity.py``).

References
----------
.. [1] R. von Sachs and M. H. Neumann, "A wavelet-based test for
   stationarity", J. Time Series Anal. 21(5), pp. 597-613, 2000.
.. [2] G. P. Nason, "A test for second-order stationarity and approximate
   confidence intervals for localized autocovariances for locally stationary
   time series", J. R. Statist. Soc. B 75(5), pp. 879-904, 2013.
.. [3] G. P. Nason, M. von Sachs and G. Kroisandt, "Wavelet processes and
   adaptive estimation of the evolutionary wavelet spectrum", J. R. Statist.
   Soc. B 62(2), pp. 271-292, 2000.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view
from scipy.special import ndtr

__all__ = [
    "StationarityResult",
    "is_stationary",
    "stationarity_flags",
    "stationarity_test",
]


@dataclass(frozen=True)
class StationarityResult:
    """Outcome of :func:`stationarity_test` for a batch of frames.

    Attributes
    ----------
    p_value : numpy.ndarray, shape (F,)
        (``F = 1`` for a single frame.)  Smallest multiple-test-adjusted p-value of each frame (1 for a
        constant frame).
    stationary : numpy.ndarray of bool, shape (F,)
        ``p_value > alpha``.
    n_tests : int
        Number of Haar coefficients tested per frame.
    """

    p_value: np.ndarray
    stationary: np.ndarray
    n_tests: int


def _haar_ndwt_periodogram(x, scale):
    """Raw non-decimated Haar periodogram at ``scale`` (valid positions only)."""
    h = 2 ** (scale - 1)
    s = np.concatenate((np.zeros(x.shape[:-1] + (1,)), np.cumsum(x, axis=-1)), axis=-1)
    n_pos = x.shape[-1] - 2 * h + 1
    d = (2.0 * s[..., h:h + n_pos] - s[..., :n_pos] - s[..., 2 * h:2 * h + n_pos])
    return d * d / (2 * h)


def _haar_autocorrelation(scale):
    """Autocorrelation wavelet ``Psi_i(r)``, ``r = -(2**i - 1) .. 2**i - 1``."""
    h = 2 ** (scale - 1)
    psi = np.concatenate((np.ones(h), -np.ones(h))) / np.sqrt(2 * h)
    return np.correlate(psi, psi, "full")


def _pattern_autocorrelation(b, lags):
    """Autocorrelation ``R_b(t)`` of the pattern ``(-1,)*b + (+1,)*b`` at ``|t|``."""
    t = np.abs(lags)
    return np.where(t <= b, 2 * b - 3 * t, t - 2 * b)


def _autocovariance(x, max_lag):
    """Biased sample autocovariance at lags ``0 .. max_lag`` along the last axis."""
    n = x.shape[-1]
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    f = np.fft.rfft(x, nfft, axis=-1)
    return np.fft.irfft(f * f.conj(), nfft, axis=-1)[..., :max_lag + 1] / n


def _test_design(n, n_scales, min_blocks_per_support):
    """The ``(scale, block)`` pairs tested and their coefficient counts."""
    design = []
    if n_scales is None:
        n_scales = int(np.log2(n))
    for i in range(1, n_scales + 1):
        n_pos = n - 2 ** i + 1
        b = 2 ** i * min_blocks_per_support
        while 2 * b <= n_pos:
            design.append((i, b, (n_pos - 2 * b) // b + 1))
            b *= 2
    return design


def stationarity_test(frames, alpha=0.05, n_scales=None, min_blocks_per_support=4,
                      max_lag=None, method="bonferroni"):
    """Wavelet spectrum test of stationarity for one frame or a batch of frames.

    Parameters
    ----------
    frames : array_like, shape (N,) or (F, N)
        Frame(s) of ``N >= 64`` samples.
    alpha : float, optional
        Level of the test (default 0.05).
    n_scales : int, optional
        Largest periodogram scale; default: every scale ``i`` that allows at
        least one pair of blocks (``i = 1 .. 6`` for ``N = 1024``).
    min_blocks_per_support : int, optional
        Smallest Haar block length in units of the periodogram scale's support
        ``2**i`` (default 4).
    max_lag : int, optional
        Truncation lag of the autocovariance estimate (default
        ``2 * sqrt(N)``, 64 for ``N = 1024``).
    method : {"bonferroni", "fdr"}, optional
        Multiple-test correction (default Bonferroni).

    Returns
    -------
    StationarityResult
    """
    x = np.asarray(frames, dtype=np.float64)
    x2 = np.atleast_2d(x)
    n = x2.shape[-1]
    if n < 64:
        raise ValueError("frames must have at least 64 samples")
    if method not in ("bonferroni", "fdr"):
        raise ValueError(f"unknown method {method!r}")
    if max_lag is None:
        max_lag = int(2 * np.sqrt(n))
    max_lag = min(max_lag, n - 1)
    design = _test_design(n, n_scales, min_blocks_per_support)
    if not design:
        raise ValueError("no Haar coefficient to test: frame too short for these scales")
    x2 = x2 - x2.mean(axis=-1, keepdims=True)
    acov = _autocovariance(x2, max_lag)
    acov *= 1.0 - np.arange(max_lag + 1) / (max_lag + 1)
    c_two_sided = np.concatenate((acov[:, :0:-1], acov), axis=1)

    p_all = []
    for i in sorted({d[0] for d in design}):
        psi_ac = _haar_autocorrelation(i)
        # g_i(t) for t = -(L-1) .. L-1, L = max_lag + 2**i (zero beyond).
        g = _batch_convolve(c_two_sided, psi_ac)
        centre = (g.shape[1] - 1) // 2
        lags = np.arange(g.shape[1]) - centre
        g2 = 2.0 * g * g
        per = _haar_ndwt_periodogram(x2, i)
        csum = np.concatenate((np.zeros((per.shape[0], 1)), np.cumsum(per, axis=1)), axis=1)
        mu = g[:, centre]
        for (_, b, n_coef) in (d for d in design if d[0] == i):
            start = np.arange(n_coef) * b
            mean1 = (csum[:, start + b] - csum[:, start]) / b
            mean2 = (csum[:, start + 2 * b] - csum[:, start + b]) / b
            keep = np.abs(lags) < 2 * b
            var_h = (g2[:, keep] @ _pattern_autocorrelation(b, lags[keep])) / (2 * b)
            # Wilson-Hilferty: cube roots of the block means are close to
            # normal; delta method for the variance of their difference:
            # z = |B2^(1/3) - B1^(1/3)| * 3 mu^(2/3) / sd(B2 - B1).
            sd = np.sqrt(np.maximum(2.0 * var_h / b, 0.0))
            diff = np.abs(np.cbrt(mean2) - np.cbrt(mean1)) * (3.0 * np.cbrt(mu)[:, None] ** 2)
            # A constant frame (sd = 0) has nothing to test: z = 0, p = 1.
            z = np.divide(diff, sd[:, None], out=np.zeros_like(diff), where=sd[:, None] > 0)
            p_all.append(2.0 * ndtr(-z))
    p = np.concatenate(p_all, axis=1)
    n_tests = p.shape[1]
    if method == "bonferroni":
        p_adj = np.minimum(1.0, n_tests * p.min(axis=1))
    else:
        ps = np.sort(p, axis=1)
        p_adj = np.minimum(1.0, (n_tests * ps / np.arange(1, n_tests + 1)).min(axis=1))
    return StationarityResult(p_value=p_adj, stationary=p_adj > alpha, n_tests=n_tests)


def _batch_convolve(rows, kernel):
    """Full convolution of every row with ``kernel`` (one FFT batch)."""
    n = rows.shape[1] + kernel.size - 1
    nfft = 1 << int(np.ceil(np.log2(n)))
    out = np.fft.irfft(np.fft.rfft(rows, nfft, axis=1) * np.fft.rfft(kernel, nfft), nfft, axis=1)
    return out[:, :n]


def is_stationary(frame, alpha=0.05, **kwargs):
    """Test one frame for second-order stationarity.

    Parameters
    ----------
    frame : array_like, shape (N,)
    alpha : float, optional
        Level (default 0.05).
    **kwargs
        Passed to :func:`stationarity_test`.

    Returns
    -------
    stationary : bool
        False when the null hypothesis of stationarity is rejected at ``alpha``.
    p_value : float
        Multiple-test-adjusted p-value.

    Examples
    --------
    >>> rng = np.random.default_rng(3)
    >>> is_stationary(rng.standard_normal(1024))[0]
    True
    >>> x = rng.standard_normal(1024) * np.r_[np.ones(512), 3 * np.ones(512)]
    >>> is_stationary(x)[0]
    False
    """
    x = np.asarray(frame, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError("frame must be one-dimensional")
    r = stationarity_test(x, alpha=alpha, **kwargs)
    return bool(r.stationary[0]), float(r.p_value[0])


def stationarity_flags(x, frame_len=1024, hop=512, alpha=0.05, chunk=512, **kwargs):
    """Stationarity flag of every trajectory frame ``x[s:s+frame_len]``, ``s = 0, hop, ...``.

    Uses the same frames as :func:`eha.detection.fractal.fractal_trajectories`.

    Returns
    -------
    stationary : numpy.ndarray of bool, shape (F,)
    p_value : numpy.ndarray, shape (F,)
    """
    x = np.asarray(x, dtype=np.float64)
    if x.size < frame_len:
        return np.empty(0, dtype=bool), np.empty(0)
    frames = sliding_window_view(x, frame_len)[::hop]
    p = np.concatenate([stationarity_test(frames[c:c + chunk], alpha=alpha, **kwargs).p_value
                        for c in range(0, frames.shape[0], chunk)])
    return p > alpha, p
