"""Velocity from position by least-squares regression over the last N samples.

Eq 32 of the thesis with the squared denominator (ERRATA)::

    v = sum (x_i - mean x)(t_i - mean t) / sum (t_i - mean t)^2

For uniformly spaced samples ``t_i = t_0 + k dt`` (``k = 0..m-1``) the slope
only needs two running sums over the window::

    S1 = sum x_k,   Sk = sum k x_k,
    v  = (Sk - (m-1)/2 S1) / (dt m (m^2 - 1) / 12)

Sliding the window by one sample updates them in O(1)::

    Sk' = Sk - (S1 - x_0) + (m-1) x_new,   S1' = S1 - x_0 + x_new

Round-off in the running sums accumulates, so they are recomputed exactly
from the ring buffer every ``window`` samples (amortised O(1)).  Before the
window is full the slope of all samples seen so far is returned (0 for the
first sample).

The estimate is the slope at the window's centre, i.e. it lags the true
velocity by ``(N-1)/2 dt`` (49.5 ms for N = 100 at 1 kHz, 0.495 s at 100 Hz);
``N`` is a parameter, not a constant.

References
----------
.. [1] Thesis, section 3.3.2, eq (32); ERRATA "Plant model".
.. [2] A. Savitzky, M. J. E. Golay, "Smoothing and differentiation of data by
   simplified least squares procedures", Anal. Chem. 36(8), 1964 (the
   first-derivative, first-order convolution weights used offline).
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Slots of the streaming state array.
R_S1 = 0  # running sum of x over the window
R_SK = 1  # running sum of k x_k (k = 0 oldest)
R_COUNT = 2  # samples in the window (<= window)
R_HEAD = 3  # ring index of the oldest sample once full / next write before
R_SINCE = 4  # samples since the last exact recomputation
N_REG_STATE = 5


def regression_state(window: int) -> tuple[np.ndarray, np.ndarray]:
    """Fresh ``(buffer, state)`` arrays for :func:`regression_step`."""
    if window < 2:
        raise ValueError("window must be >= 2")
    return np.zeros(window), np.zeros(N_REG_STATE)


@njit(cache=True, error_model="numpy")
def regression_step(buf, st, x_new, dt):
    """Push one position sample and return the regression slope (m/s).

    Parameters
    ----------
    buf : ndarray, shape (N,)
        Ring buffer of the last N positions (updated in place).
    st : ndarray, shape (5,)
        Running sums and counters (updated in place), see ``R_*``.
    x_new : float
        Newest position sample.
    dt : float
        Sample interval (> 0), s.

    Returns
    -------
    float
        Least-squares slope over the (possibly partly filled) window.
    """
    n = buf.shape[0]
    m = int(st[R_COUNT])
    if m < n:
        buf[m] = x_new
        st[R_SK] += m * x_new
        st[R_S1] += x_new
        m += 1
        st[R_COUNT] = m
        if m == 1:
            return 0.0
    else:
        head = int(st[R_HEAD])
        x_old = buf[head]
        buf[head] = x_new
        head += 1
        if head == n:
            head = 0
        st[R_HEAD] = head
        st[R_SK] = st[R_SK] - (st[R_S1] - x_old) + (n - 1) * x_new
        st[R_S1] = st[R_S1] - x_old + x_new
        st[R_SINCE] += 1
        if st[R_SINCE] >= n:
            # Exact recomputation in window order against round-off drift.
            s1 = 0.0
            sk = 0.0
            for k in range(n):
                v = buf[(head + k) % n]
                s1 += v
                sk += k * v
            st[R_S1] = s1
            st[R_SK] = sk
            st[R_SINCE] = 0.0
    num = st[R_SK] - 0.5 * (m - 1) * st[R_S1]
    den = dt * m * (m * m - 1.0) / 12.0
    return num / den


@njit(cache=True, error_model="numpy")
def regression_block(buf, st, x, dt, out):
    """:func:`regression_step` for each sample of ``x`` in turn; the slopes go to ``out``.

    One compiled call per block instead of one per sample (the dispatch costs about as
    much as the step itself).
    """
    for k in range(x.shape[0]):
        out[k] = regression_step(buf, st, x[k], dt)


class StreamingRegression:
    """Sample-by-sample regression velocity (eq 32 corrected).

    Parameters
    ----------
    window : int
        Number of samples N in the regression (default 100, the thesis).
    dt : float
        Sample interval, s (uniform sampling).

    Examples
    --------
    >>> reg = StreamingRegression(window=5, dt=0.01)
    >>> [round(reg.update(0.02 * k), 12) for k in range(3)]
    [0.0, 2.0, 2.0]
    """

    def __init__(self, window: int = 100, dt: float = 1e-3):
        if dt <= 0.0:
            raise ValueError("dt must be > 0")
        self.window = int(window)
        self.dt = float(dt)
        self._buf, self._st = regression_state(self.window)

    def update(self, x: float) -> float:
        """Push position ``x`` (m) and return the velocity estimate (m/s)."""
        return regression_step(self._buf, self._st, float(x), self.dt)

    def reset(self) -> None:
        """Forget all samples."""
        self._buf[:] = 0.0
        self._st[:] = 0.0

    @property
    def delay(self) -> float:
        """Group delay of the full-window estimate, ``(N-1)/2 dt`` in s."""
        return 0.5 * (self.window - 1) * self.dt


def regression_velocity(x, dt: float, window: int = 100) -> np.ndarray:
    """Offline (vectorised) regression velocity, identical to the streaming one.

    Parameters
    ----------
    x : array_like, shape (n,)
        Uniformly sampled positions.
    dt : float
        Sample interval, s.
    window : int
        Regression length N.

    Returns
    -------
    ndarray, shape (n,)
        ``v[i]`` is the slope over ``x[max(0, i-N+1) : i+1]`` (0 at ``i = 0``).
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError("x must be one-dimensional")
    if window < 2:
        raise ValueError("window must be >= 2")
    if dt <= 0.0:
        raise ValueError("dt must be > 0")
    n = x.size
    v = np.zeros(n)
    # Growing windows at the start: direct sums over x[0..i].
    head = min(n, window - 1)
    k = np.arange(head, dtype=np.float64)
    s1 = np.cumsum(x[:head])
    sk = np.cumsum(k * x[:head])
    m = k + 1.0
    with np.errstate(divide="ignore", invalid="ignore"):
        v[:head] = np.where(m > 1, (sk - 0.5 * (m - 1) * s1) / (dt * m * (m * m - 1) / 12.0), 0.0)
    if n >= window:
        # Full windows: correlation with the centred ramp (Savitzky-Golay
        # first-derivative weights of order 1).
        kk = np.arange(window, dtype=np.float64) - 0.5 * (window - 1)
        w = kk / (dt * window * (window * window - 1.0) / 12.0)
        v[window - 1:] = np.correlate(x, w, mode="valid")
    return v
