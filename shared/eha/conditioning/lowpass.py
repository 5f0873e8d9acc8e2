"""First-order low-pass filter of thesis eq 33, discretised.

``LPF(s) = 1 / (tau s + 1)`` with ``tau = 0.1 s``: the baseline the thesis
compares the wavelet denoiser with (the Quanser DAQ's filtering). ERRATA: the
corner of ``1 / (0.1 s + 1)`` is ``1 / tau = 10 rad/s`` (1.59 Hz), not the
"10 Hz" of the text; the time constant is the parameter here, and
:func:`tau_from_cutoff` converts a corner frequency in Hz.

Two discretisations, selected by name from :data:`DISCRETISATIONS`:

* ``'bilinear'`` (Tustin, default): no added delay, unit DC gain, a zero at
  Nyquist; the frequency warping at 1.6 Hz of a 1 kHz stream is 1e-5.
* ``'zoh'``: exact for inputs held constant between samples,
  ``y[k] = a y[k-1] + (1 - a) u[k-1]`` with ``a = exp(-dt / tau)``; it adds
  one sample of delay.

The whole-array form (:func:`lowpass_filter`, :func:`scipy.signal.lfilter`)
and the streaming form (:class:`LowPass`) give identical output.

References
----------
.. [1] G. F. Franklin, J. D. Powell, M. L. Workman, *Digital Control of
   Dynamic Systems*, 3rd ed., Addison-Wesley, 1998, ch. 6.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field
from scipy.signal import lfilter, lfilter_zi

__all__ = [
    "LowPassConfig",
    "LowPass",
    "lowpass_coefficients",
    "lowpass_filter",
    "tau_from_cutoff",
    "DISCRETISATIONS",
]


def tau_from_cutoff(cutoff_hz: float) -> float:
    """Time constant of a first-order low-pass with corner `cutoff_hz` (Hz).

    Parameters
    ----------
    cutoff_hz : float
        -3 dB frequency in Hz (> 0).

    Returns
    -------
    float
        ``1 / (2 pi cutoff_hz)`` in seconds.
    """
    if not cutoff_hz > 0:
        raise ValueError("cutoff_hz must be positive")
    return 1.0 / (2.0 * np.pi * cutoff_hz)


def _bilinear(dt: float, tau: float) -> tuple[NDArray, NDArray]:
    k = 2.0 * tau / dt
    return np.array([1.0, 1.0]) / (1.0 + k), np.array([1.0, (1.0 - k) / (1.0 + k)])


def _zoh(dt: float, tau: float) -> tuple[NDArray, NDArray]:
    a = np.exp(-dt / tau)
    return np.array([0.0, 1.0 - a]), np.array([1.0, -a])


#: Discretisations of ``1 / (tau s + 1)``: ``f(dt, tau) -> (b, a)``.
DISCRETISATIONS = {"bilinear": _bilinear, "zoh": _zoh}


def lowpass_coefficients(
    dt: float, tau: float = 0.1, method: str = "bilinear"
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Digital coefficients ``(b, a)`` of ``1 / (tau s + 1)``.

    Parameters
    ----------
    dt : float
        Sample period in s (> 0).
    tau : float
        Time constant in s (> 0); eq 33 uses 0.1 s.
    method : {'bilinear', 'zoh'}
        Discretisation, see :data:`DISCRETISATIONS`.

    Returns
    -------
    b, a : ndarray
        Numerator and denominator in powers of ``z**-1``, ``a[0] == 1``.
    """
    if not dt > 0 or not tau > 0:
        raise ValueError("dt and tau must be positive")
    try:
        return DISCRETISATIONS[method](dt, tau)
    except KeyError:
        keys = ", ".join(f"'{k}'" for k in sorted(DISCRETISATIONS))
        raise ValueError(f"method must be one of {keys}, got {method!r}") from None


def lowpass_filter(
    x: ArrayLike,
    dt: float,
    tau: float = 0.1,
    method: str = "bilinear",
    initial: Literal["first", "zero"] = "first",
    axis: int = -1,
) -> NDArray[np.float64]:
    """Filter whole signals with the eq 33 low-pass.

    Parameters
    ----------
    x : array_like
        Signal(s).
    dt : float
        Sample period in s.
    tau : float
        Time constant in s.
    method : {'bilinear', 'zoh'}
        Discretisation.
    initial : {'first', 'zero'}
        ``'first'`` starts in steady state at the first sample (no start-up
        transient, e.g. for a pressure that sits at 0.55 MPa); ``'zero'``
        starts from rest.
    axis : int
        Time axis.

    Returns
    -------
    ndarray
        Filtered signal(s), same shape as `x`.
    """
    x = np.asarray(x, dtype=float)
    b, a = lowpass_coefficients(dt, tau, method)
    if initial == "zero":
        return lfilter(b, a, x, axis=axis)
    if initial != "first":
        raise ValueError(f"initial must be 'first' or 'zero', got {initial!r}")
    x0 = np.take(x, [0], axis=axis)
    y, _ = lfilter(b, a, x, axis=axis, zi=lfilter_zi(b, a)[0] * x0)
    return y


class LowPassConfig(BaseModel):
    """Parameters of :class:`LowPass` (see :func:`lowpass_filter`)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    dt: float = Field(1e-3, gt=0)
    tau: float = Field(0.1, gt=0)
    method: Literal["bilinear", "zoh"] = "bilinear"
    initial: Literal["first", "zero"] = "first"


class LowPass:
    """Streaming eq 33 low-pass with per-channel state.

    Transposed direct form II with one state per channel, the same
    recursion as :func:`scipy.signal.lfilter`, so streaming and
    :func:`lowpass_filter` agree to rounding.

    Parameters
    ----------
    dt, tau, method, initial
        See :func:`lowpass_filter`.

    Examples
    --------
    >>> lp = LowPass(dt=1e-3, tau=0.1)
    >>> float(lp.step(1.0))  # steady state at the first sample
    1.0
    """

    def __init__(
        self,
        dt: float = 1e-3,
        tau: float = 0.1,
        method: str = "bilinear",
        initial: str = "first",
    ) -> None:
        self.config = LowPassConfig(dt=dt, tau=tau, method=method, initial=initial)
        b, a = lowpass_coefficients(dt, tau, method)
        self._b0, self._b1, self._a1 = float(b[0]), float(b[1]), float(a[1])
        self._state: NDArray | None = None

    def reset(self) -> None:
        """Forget the state; the next sample re-initialises the filter."""
        self._state = None

    def _init_state(self, u: NDArray) -> None:
        if self.config.initial == "first":
            # Steady state y = u: z = y - b0 u = (1 - b0) u.
            self._state = (1.0 - self._b0) * u
        else:
            self._state = np.zeros_like(u)

    def step(self, u: ArrayLike) -> NDArray[np.float64]:
        """Filter one sample (scalar or one value per channel).

        Parameters
        ----------
        u : array_like
            Input at this sample.

        Returns
        -------
        ndarray
            Output at this sample, shaped like `u`.
        """
        u = np.asarray(u, dtype=float)
        if self._state is None:
            self._init_state(u)
        y = self._b0 * u + self._state
        self._state = self._b1 * u - self._a1 * y
        return y

    def process(self, block: ArrayLike) -> NDArray[np.float64]:
        """Filter a block of samples, time along axis 0, continuing the state.

        Parameters
        ----------
        block : array_like
            Shape ``(n,)`` or ``(n, channels)``.

        Returns
        -------
        ndarray
            Filtered block, same shape.
        """
        block = np.asarray(block, dtype=float)
        if block.shape[0] == 0:
            return block.copy()
        if self._state is None:
            self._init_state(block[0])
        y, zf = lfilter(
            [self._b0, self._b1], [1.0, self._a1], block, axis=0,
            zi=self._state[None, ...],
        )
        self._state = zf[0]
        return y
