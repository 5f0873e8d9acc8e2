"""Acceleration and jerk from quantised encoder position (Savitzky-Golay).

The rod position comes from an encoder (0.03 mm steps, 1 kHz). Finite
differences of such a signal are useless beyond the first derivative: the
quantisation noise (std ``q / sqrt(12)`` = 8.7 um) is amplified by
``dt**-k``. A least-squares polynomial fit over a window (Savitzky & Golay
1964) gives a linear FIR estimator whose noise gain falls as ``window**-(k+1/2)``.

* :class:`SavitzkyGolayDerivative` is the streaming form: bounded state (the
  last `window` samples per channel), one dot product per sample. It is
  causal and estimates the derivative ``delay`` samples in the past.
* :func:`savgol_derivative` (and :func:`acceleration`, :func:`jerk`) is the
  offline, non-causal, time-aligned form (centred fit, polynomial fits at
  the record ends, :func:`scipy.signal.savgol_filter` ``mode='interp'``).
  In the interior it equals the streaming output with the default centred
  delay, shifted by that delay.

Defaults (window 101, polyorder 3, centred: delay 50 samples = 50 ms at
1 kHz) put acceleration and jerk at the same instant as the 100-point
velocity regression of eq 32 (49.5 ms, :mod:`eha.conditioning.regression`,
which is the project's velocity estimator). Noise gains and delays are in
``docs/denoising.md``. With ``polyorder == deriv`` the estimate does not
depend on `delay` (the highest coefficient of the fit is the same wherever it
is evaluated), so its true delay is always the centre; a shorter delay needs
``polyorder > deriv`` and costs noise gain.

References
----------
.. [1] A. Savitzky and M. J. E. Golay, "Smoothing and differentiation of data
   by simplified least squares procedures", Anal. Chem. 36(8), 1627-1639,
   1964. DOI:10.1021/ac60214a047
.. [2] R. W. Schafer, "What is a Savitzky-Golay filter?", IEEE Signal
   Processing Magazine 28(4), 111-117, 2011. DOI:10.1109/MSP.2011.941097
"""

from __future__ import annotations

import numpy as np
from numba import njit
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator
from scipy.signal import savgol_coeffs, savgol_filter

__all__ = [
    "DerivativeConfig",
    "SavitzkyGolayDerivative",
    "savgol_weights",
    "savgol_derivative",
    "acceleration",
    "jerk",
    "frequency_response",
]


class DerivativeConfig(BaseModel):
    """Parameters of a Savitzky-Golay derivative estimator.

    ``deriv`` is 2 (acceleration) or 3 (jerk): velocity is eq 32, see
    :mod:`eha.conditioning.regression`. ``delay`` defaults to the centre,
    ``(window - 1) // 2``.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    deriv: int = Field(ge=2, le=3)
    dt: float = Field(1e-3, gt=0)
    window: int = Field(101, ge=2)
    polyorder: int = Field(3, ge=0)
    delay: int | None = Field(None, ge=0)

    @model_validator(mode="after")
    def _consistent(self) -> "DerivativeConfig":
        if not self.deriv <= self.polyorder < self.window:
            raise ValueError("need deriv <= polyorder < window")
        if self.delay is not None and self.delay > self.window - 1:
            raise ValueError("delay must be <= window - 1")
        return self

    @property
    def lag(self) -> int:
        """Delay in samples (the default centre if `delay` is None)."""
        return (self.window - 1) // 2 if self.delay is None else self.delay


def savgol_weights(
    deriv: int, dt: float, window: int = 101, polyorder: int = 3, delay: int | None = None
) -> NDArray[np.float64]:
    """FIR weights of a Savitzky-Golay derivative, oldest sample first.

    ``d^k x / dt^k`` at sample ``n - delay`` is ``weights @ x[n - window + 1 : n + 1]``.

    Parameters
    ----------
    deriv : int
        Derivative order (2 or 3).
    dt : float
        Sample period in s.
    window : int
        Samples in the fit.
    polyorder : int
        Degree of the fitted polynomial (exact for polynomials up to it).
    delay : int, optional
        Samples between the newest sample and the estimation instant;
        default centre ``(window - 1) // 2``.

    Returns
    -------
    ndarray
        ``window`` weights in units of ``1 / s**deriv``.
    """
    cfg = DerivativeConfig(deriv=deriv, dt=dt, window=window, polyorder=polyorder, delay=delay)
    return savgol_coeffs(
        cfg.window, cfg.polyorder, deriv=cfg.deriv, delta=cfg.dt,
        pos=cfg.window - 1 - cfg.lag, use="dot",
    )


def frequency_response(
    weights: ArrayLike, f: ArrayLike, dt: float, deriv: int, delay: int
) -> NDArray[np.complex128]:
    """Response of a derivative FIR relative to the ideal delayed derivative.

    Parameters
    ----------
    weights : array_like
        Weights from :func:`savgol_weights` (oldest first).
    f : array_like
        Frequencies in Hz.
    dt : float
        Sample period in s.
    deriv : int
        Derivative order the weights estimate.
    delay : int
        Estimation delay in samples.

    Returns
    -------
    ndarray
        ``H(f) / ((j 2 pi f)**deriv exp(-j 2 pi f delay dt))``: 1 means exact
        amplitude and phase at that frequency.
    """
    c = np.asarray(weights, dtype=float)
    f = np.atleast_1d(np.asarray(f, dtype=float))
    lags = np.arange(len(c))[::-1]  # weight i multiplies x[n - (window-1-i)]
    h = np.exp(-2j * np.pi * np.outer(f, lags) * dt) @ c
    return h / ((2j * np.pi * f) ** deriv * np.exp(-2j * np.pi * f * delay * dt))


class SavitzkyGolayDerivative:
    """Streaming acceleration or jerk estimator with per-channel state.

    Parameters
    ----------
    deriv : int
        2 (acceleration) or 3 (jerk).
    dt : float
        Sample period in s.
    window : int
        Samples in the polynomial fit (state per channel).
    polyorder : int
        Fitted polynomial degree.
    delay : int, optional
        Output delay in samples (default centre).

    Notes
    -----
    Until `window` samples have arrived the window is padded with the first
    sample (a position at rest), so the output starts at 0 instead of an
    undefined value; :attr:`ready` tells when the padding is gone.

    Examples
    --------
    >>> est = SavitzkyGolayDerivative(deriv=2, dt=1e-3, window=21)
    >>> t = np.arange(100) * 1e-3
    >>> a = est.process(0.5 * 3.0 * t**2)  # constant acceleration 3 m/s^2
    >>> float(np.round(a[-1], 9))
    3.0
    """

    def __init__(
        self, deriv: int, dt: float = 1e-3, window: int = 101, polyorder: int = 3,
        delay: int | None = None,
    ) -> None:
        self.config = DerivativeConfig(
            deriv=deriv, dt=dt, window=window, polyorder=polyorder, delay=delay
        )
        self.weights = savgol_weights(deriv, dt, window, polyorder, delay)
        self.delay = self.config.lag
        self.reset()

    @property
    def noise_gain(self) -> float:
        """Output std per unit std of white input noise (``||weights||_2``)."""
        return float(np.linalg.norm(self.weights))

    @property
    def ready(self) -> bool:
        """True once `window` samples have been seen since the last reset."""
        return self._count >= self.config.window

    def reset(self) -> None:
        """Forget the history (e.g. at a sequence gap)."""
        self._buf: NDArray | None = None  # (2 window, channels) double ring
        self._slot = 0
        self._count = 0

    def _start(self, x0: NDArray) -> None:
        w = self.config.window
        self._buf = np.broadcast_to(x0, (2 * w,) + x0.shape).astype(float)
        self._slot = w - 1

    def step(self, x: ArrayLike) -> NDArray[np.float64]:
        """Push one position sample; return the derivative ``delay`` samples ago.

        Parameters
        ----------
        x : array_like
            Position (scalar or one per channel).

        Returns
        -------
        ndarray
            Estimate in ``m / s**deriv``, shaped like `x`.
        """
        x = np.asarray(x, dtype=float)
        return self.process(x[np.newaxis])[0]

    def process(self, block: ArrayLike) -> NDArray[np.float64]:
        """Push a block (time along axis 0); same result as repeated :meth:`step`.

        Parameters
        ----------
        block : array_like
            Shape ``(n,)`` or ``(n, channels)``.

        Returns
        -------
        ndarray
            Estimates, same shape as `block`.
        """
        block = np.asarray(block, dtype=float)
        if block.shape[0] == 0:
            return block.copy()
        if self._buf is None:
            self._start(block[0])
        w = self.config.window
        out = np.empty_like(block)
        self._slot = _ring_fir(self._buf.reshape(2 * w, -1), self._slot, self.weights,
                               block.reshape(block.shape[0], -1), out.reshape(block.shape[0], -1))
        self._count += block.shape[0]
        return out


@njit(cache=True, error_model="numpy")
def _ring_fir(buf, slot, weights, block, out):
    """Push ``block`` (n, channels) into the double ring ``buf``; ``out`` = the FIR over the last window.

    Each sample is stored twice, so the last ``window`` samples are always one contiguous
    run of the ring. Returns the new slot. One loop for any block length: a 10-row block
    costs ~2 us per estimator instead of ~23 us in per-sample dot products (the denoiser's
    blocks), and ``step`` and ``process`` give the same bits.
    """
    w = weights.shape[0]
    for k in range(block.shape[0]):
        slot = (slot + 1) % w
        for c in range(block.shape[1]):
            v = block[k, c]
            buf[slot, c] = v
            buf[slot + w, c] = v
            acc = 0.0
            for i in range(w):
                acc += weights[i] * buf[slot + 1 + i, c]
            out[k, c] = acc
    return slot


def savgol_derivative(
    x: ArrayLike, dt: float, deriv: int, window: int = 101, polyorder: int = 3, axis: int = -1
) -> NDArray[np.float64]:
    """Offline, time-aligned Savitzky-Golay derivative of whole records.

    Parameters
    ----------
    x : array_like
        Positions.
    dt : float
        Sample period in s.
    deriv : int
        2 (acceleration) or 3 (jerk).
    window : int
        Odd number of samples in the centred fit.
    polyorder : int
        Fitted polynomial degree.
    axis : int
        Time axis.

    Returns
    -------
    ndarray
        Derivative at every sample (no delay); the first and last
        ``window // 2`` samples come from the end fits.
    """
    cfg = DerivativeConfig(deriv=deriv, dt=dt, window=window, polyorder=polyorder)
    if cfg.window % 2 == 0:
        raise ValueError("the offline (centred) estimator needs an odd window")
    x = np.asarray(x, dtype=float)
    if x.shape[axis] < cfg.window:
        raise ValueError(f"need at least window={cfg.window} samples, got {x.shape[axis]}")
    return savgol_filter(
        x, cfg.window, cfg.polyorder, deriv=cfg.deriv, delta=cfg.dt, axis=axis, mode="interp"
    )


def acceleration(
    x: ArrayLike, dt: float = 1e-3, window: int = 101, polyorder: int = 3, axis: int = -1
) -> NDArray[np.float64]:
    """Offline acceleration, :func:`savgol_derivative` with ``deriv=2``."""
    return savgol_derivative(x, dt, 2, window, polyorder, axis)


def jerk(
    x: ArrayLike, dt: float = 1e-3, window: int = 101, polyorder: int = 3, axis: int = -1
) -> NDArray[np.float64]:
    """Offline jerk, :func:`savgol_derivative` with ``deriv=3``."""
    return savgol_derivative(x, dt, 3, window, polyorder, axis)
