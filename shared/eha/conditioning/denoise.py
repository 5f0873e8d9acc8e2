"""Offline wavelet denoising: decompose, threshold the details, reconstruct.

Thesis section 3.1 (eqs 17-27): a discrete wavelet decomposition to ``level``
levels, the detail coefficients of every level shrunk by a thresholding
function (:mod:`eha.conditioning.thresholds`) with a per-level threshold
value, and the inverse transform. The approximation coefficients are kept.

Decisions (see ``docs/denoising.md``):

* ``wavelet='db4'`` (PyWavelets' 8-tap Daubechies, 4 vanishing moments) is the
  default reading of the thesis's "Daubechies 4"; the 4-tap D4 is ``'db2'``
  and section 4.3.1 uses ``'db8'``. Any discrete PyWavelets name works.
* ``level`` larger than :func:`pywt.dwt_max_level` is clipped to it (the
  thesis asks for 15 levels of 65536 samples, impossible with db4), or
  raises with ``strict_level=True``. No PyWavelets warning is ever emitted.
* Noise sigma comes from the level-1 details of the signal itself (eq 21),
  unless given.

References
----------
.. [1] D. L. Donoho, "De-noising by soft-thresholding", IEEE Trans. Inf.
   Theory 41(3), 613-627, 1995. DOI:10.1109/18.382009
.. [2] S. Mallat, *A Wavelet Tour of Signal Processing*, 3rd ed., Academic
   Press, 2009, ch. 11.
"""

from __future__ import annotations

from functools import lru_cache
from typing import Literal

import numpy as np
import pywt
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, field_validator

from .thresholds import (
    THRESHOLD_FUNCTIONS,
    THRESHOLD_RULES,
    fixed_thresholds,
    noise_sigma,
    sure_thresholds,
    universal_thresholds,
)

__all__ = [
    "DenoiseOptions",
    "wavelet_denoise",
    "resolve_level",
    "snr_db",
    "rmse",
    "awgn",
]


@lru_cache(maxsize=64)
def _wavelet(name: str) -> pywt.Wavelet:
    # Wavelet construction costs ~10 us; the streaming denoiser calls the
    # denoiser thousands of times per second with the same name.
    try:
        return pywt.Wavelet(name)
    except ValueError:
        raise ValueError(
            f"unknown discrete wavelet {name!r} (see pywt.wavelist(kind='discrete'))"
        ) from None


class DenoiseOptions(BaseModel):
    """Validated parameter set of :func:`wavelet_denoise`.

    Used by :class:`eha.conditioning.streaming.StreamingDenoiser` and the
    ``eha denoise`` command; field meanings are those of
    :func:`wavelet_denoise`.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    wavelet: str = "db4"
    level: int | None = Field(5, ge=1)
    method: Literal["fuzzy", "soft", "hard"] = "fuzzy"
    threshold: Literal["fixed", "universal", "sure"] = "fixed"
    alpha: float = Field(0.75, gt=0)
    beta: float = Field(32.0, gt=0)
    mode: str = "symmetric"
    strict_level: bool = False

    @field_validator("wavelet")
    @classmethod
    def _known_wavelet(cls, v: str) -> str:
        _wavelet(v)
        return v

    @field_validator("mode")
    @classmethod
    def _known_mode(cls, v: str) -> str:
        if v not in pywt.Modes.modes:
            raise ValueError(f"mode must be one of {pywt.Modes.modes}, got {v!r}")
        return v


def resolve_level(
    n: int, wavelet: str = "db4", level: int | None = 5, strict: bool = False
) -> int:
    """Number of decomposition levels actually used for a signal of length `n`.

    Parameters
    ----------
    n : int
        Signal length.
    wavelet : str
        PyWavelets discrete wavelet name.
    level : int or None
        Requested levels; ``None`` means the maximum useful level.
    strict : bool
        Raise instead of clipping when `level` exceeds the maximum.

    Returns
    -------
    int
        ``min(level, pywt.dwt_max_level(n, filter_length))``.

    Raises
    ------
    ValueError
        If `level` < 1, if the signal is shorter than the wavelet filter
        (no level possible), or if `strict` and `level` is too high.
    """
    top = pywt.dwt_max_level(n, _wavelet(wavelet).dec_len)
    if top < 1:
        raise ValueError(
            f"signal of length {n} is too short for one level of {wavelet!r}"
        )
    if level is None:
        return top
    if level < 1:
        raise ValueError(f"level must be >= 1, got {level}")
    if level > top and strict:
        raise ValueError(
            f"level {level} exceeds the maximum {top} for {n} samples with {wavelet!r}"
        )
    return min(level, top)


def wavelet_denoise(
    x: ArrayLike,
    wavelet: str = "db4",
    level: int | None = 5,
    method: str = "fuzzy",
    threshold: str = "fixed",
    alpha: float = 0.75,
    beta: float = 32.0,
    mode: str = "symmetric",
    strict_level: bool = False,
    sigma: ArrayLike | None = None,
    axis: int = -1,
) -> NDArray[np.float64]:
    """Wavelet-shrinkage denoising of one or many signals.

    Parameters
    ----------
    x : array_like
        Signal(s); denoised along `axis`, each lane independently.
    wavelet : str
        Discrete wavelet (default ``'db4'``, 8 taps; D4 is ``'db2'``).
    level : int or None
        Decomposition levels (thesis uses 5 for pressures); clipped to the
        maximum for the length unless `strict_level`; ``None`` = maximum.
    method : {'fuzzy', 'soft', 'hard'}
        Thresholding function (eqs 24-27, 22, 23).
    threshold : {'fixed', 'universal', 'sure'}
        Threshold rule: level-dependent eq 20, ``sigma sqrt(2 ln N)``, or
        SureShrink per level.
    alpha, beta : float
        Fuzzy membership parameters (ignored by soft and hard).
    mode : str
        PyWavelets signal extension mode. ``'symmetric'`` (default) keeps the
        ends of non-periodic records free of wrap-around artefacts.
    strict_level : bool
        Raise instead of clipping an excessive `level`.
    sigma : array_like, optional
        Known noise standard deviation (scalar or one per lane). Default:
        estimated per lane from the level-1 details (eq 21).
    axis : int
        Time axis.

    Returns
    -------
    ndarray
        Denoised signal(s), same shape as `x`.

    Notes
    -----
    When no coefficient is thresholded (e.g. ``sigma=0``) the output equals
    the input to rounding: the transform is perfectly reconstructing.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> t = np.arange(4096) / 1000.0
    >>> clean = np.sin(2 * np.pi * 2 * t)
    >>> noisy = clean + 0.3 * rng.standard_normal(t.size)
    >>> bool(rmse(clean, wavelet_denoise(noisy)) < 0.3 * rmse(clean, noisy))
    True
    """
    try:
        shrink = THRESHOLD_FUNCTIONS[method]
    except KeyError:
        keys = ", ".join(f"'{k}'" for k in sorted(THRESHOLD_FUNCTIONS))
        raise ValueError(f"method must be one of {keys}, got {method!r}") from None
    options = {"alpha": alpha, "beta": beta} if method == "fuzzy" else {}

    x = np.asarray(x, dtype=float)
    if x.ndim == 0:
        raise ValueError("x must have at least one dimension")
    last = axis in (-1, x.ndim - 1)
    lanes = x if last else np.moveaxis(x, axis, -1)
    plan = _plan(lanes.shape[-1], wavelet, level, strict_level, mode, threshold)
    y = plan.run(lanes, shrink, options, sigma)
    return y if last else np.moveaxis(y, -1, axis)


#: Threshold rules proportional to sigma, precomputed per plan (SURE is not).
_SIGMA_PROPORTIONAL = {"fixed": fixed_thresholds, "universal": universal_thresholds}


class _Plan:
    """Everything about a denoising that depends only on length and options.

    Built once per (length, options) through :func:`_plan` so that repeated
    calls on windows of the same length (the streaming denoiser) only pay
    for the transform and the thresholding.
    """

    def __init__(self, n, wavelet, level, strict, mode, threshold):
        if threshold not in THRESHOLD_RULES:
            keys = ", ".join(f"'{k}'" for k in sorted(THRESHOLD_RULES))
            raise ValueError(f"threshold must be one of {keys}, got {threshold!r}")
        if mode not in pywt.Modes.modes:
            raise ValueError(f"mode must be one of {pywt.Modes.modes}, got {mode!r}")
        self.n, self.mode, self.threshold = n, mode, threshold
        self.wavelet = _wavelet(wavelet)
        self.level = resolve_level(n, wavelet, level, strict)
        # Detail lengths in wavedec order (coarsest first).
        lengths, m = [], n
        for _ in range(self.level):
            m = pywt.dwt_coeff_len(m, self.wavelet.dec_len, mode)
            lengths.append(m)
        self.sizes = lengths[::-1]
        edges = np.concatenate([[0], np.cumsum(self.sizes)]).tolist()
        self.slices = [slice(a, b) for a, b in zip(edges[:-1], edges[1:])]
        rule = _SIGMA_PROPORTIONAL.get(threshold)
        # lam / sigma for every detail coefficient, levels coarsest first.
        self.factors = (
            None
            if rule is None
            else np.repeat(np.concatenate(rule(1.0, n, self.level)[::-1], axis=None), self.sizes)
        )

    def run(self, lanes, shrink, options, sigma):
        coeffs = pywt.wavedec(lanes, self.wavelet, mode=self.mode, level=self.level, axis=-1)
        if sigma is None:
            sig = noise_sigma(coeffs[-1])  # eq 21, level-1 details
        else:
            sig = np.asarray(sigma, dtype=float)[..., None]
        # One thresholding call over all levels (each coefficient with its
        # own level's threshold): the per-call overhead of the ufunc chain
        # dominates for the short windows of the streaming denoiser.
        flat = np.concatenate(coeffs[1:], axis=-1)
        if self.factors is not None:
            lam = sig * self.factors
        else:
            lams = sure_thresholds(coeffs[:0:-1], sig)[::-1]
            lam = np.concatenate(
                [np.broadcast_to(v, v.shape[:-1] + (m,)) for v, m in zip(lams, self.sizes)],
                axis=-1,
            )
        out = shrink(flat, lam, **options)
        shrunk = [coeffs[0]] + [out[..., sl] for sl in self.slices]
        # Symmetric modes reconstruct one extra sample for odd lengths.
        return pywt.waverec(shrunk, self.wavelet, mode=self.mode, axis=-1)[..., : self.n]


@lru_cache(maxsize=256)
def _plan(n, wavelet, level, strict, mode, threshold) -> _Plan:
    return _Plan(n, wavelet, level, strict, mode, threshold)


def snr_db(clean: ArrayLike, estimate: ArrayLike) -> float:
    """Signal-to-noise ratio ``10 log10(||x||^2 / ||x - x_hat||^2)`` in dB.

    The thesis never defines its SNR (ERRATA); this is the definition used
    throughout the project, for both input (``estimate`` = noisy signal)
    and output SNR.

    Parameters
    ----------
    clean : array_like
        Reference signal ``x``.
    estimate : array_like
        Noisy or denoised signal ``x_hat``.

    Returns
    -------
    float
        SNR in dB (``inf`` for a perfect estimate).
    """
    clean = np.asarray(clean, dtype=float)
    err = np.sum((clean - np.asarray(estimate, dtype=float)) ** 2)
    with np.errstate(divide="ignore"):
        # err == 0: an exact estimate has infinite SNR.
        return float(10.0 * np.log10(np.sum(clean**2) / err))


def rmse(clean: ArrayLike, estimate: ArrayLike) -> float:
    """Root-mean-square error between a reference and an estimate.

    Parameters
    ----------
    clean, estimate : array_like
        Signals of the same shape.

    Returns
    -------
    float
        ``sqrt(mean((clean - estimate)**2))``.
    """
    diff = np.asarray(clean, dtype=float) - np.asarray(estimate, dtype=float)
    return float(np.sqrt(np.mean(diff**2)))


def awgn(
    x: ArrayLike, snr: float, rng: np.random.Generator
) -> NDArray[np.float64]:
    """Add white Gaussian noise for a given input SNR (same definition as :func:`snr_db`).

    The noise standard deviation is ``rms(x) / 10**(snr / 20)``, so the
    expected ``snr_db(x, awgn(x, snr, rng))`` is `snr`.

    Parameters
    ----------
    x : array_like
        Clean signal.
    snr : float
        Target SNR in dB.
    rng : numpy.random.Generator
        Noise source (pass a seeded generator for reproducible results).

    Returns
    -------
    ndarray
        ``x + noise``.
    """
    x = np.asarray(x, dtype=float)
    std = np.sqrt(np.mean(x**2)) / 10.0 ** (snr / 20.0)
    return x + std * rng.standard_normal(x.shape)
