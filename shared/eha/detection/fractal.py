"""Variance and length fractal dimensions of signal frames, and their trajectories.

Implements thesis section 4.1.2 (eqs 35-36, Figs 4.1-4.2) after Kinsner's
variance fractal dimension trajectory (VFDT) and length fractal dimension
trajectory (LFDT), with the two misprints of Fig. 4.1 corrected (see
``docs/fault_detection.md``):

* the variance at lag ``m`` is taken over that lag's own increments (Fig. 4.1
  divides by the constant count of the first lag, which gives 2.5 for white
  noise);
* the lag is not reset to 1 inside the loop (step 3.2.1).

For a frame ``x[0:N]`` and dyadic lags ``m = 1, 2, 4, ..., K`` the increments
``d_m[n] = x[n+m] - x[n]`` are taken at **every** ``n = 0 .. N-m-1``
(overlapping increments: lower estimator variance than the non-overlapping
``n = 0, m, 2m, ...`` of Fig. 4.1, same expectation).  Then

* variance: ``var_m = mean((d_m - mean(d_m))**2)``, ``S_v`` the least-squares
  slope of ``log var_m`` against ``log m``, ``D_sigma = 2 - S_v / 2``
  (eq. 36);
* length: ``len_m = mean(|d_m|) / m``, the curve length per sample measured
  with a ruler of ``m`` samples (the ``N/m`` rulers of length ``mean |d_m|``
  each, divided by the constant ``N``), ``S_l`` its log-log slope and
  ``D_L = 1 - S_l`` (eq. 35).

For a self-affine signal with Hurst exponent ``H`` both give ``2 - H``:
white noise 2, Brownian motion 1.5, a smooth curve 1.  Both are invariant to
the amplitude and offset of the frame (a scale only shifts the logarithms).

A frame whose increment variance is zero at some lag (a straight line, a
constant) has no variance dimension: NaN is returned, without a warning.
The length dimension of a constant frame is NaN likewise; that of a straight
line is 1 (the length dimension does not remove the mean increment, as in
Fig. 4.1).

References
----------
.. [1] W. Kinsner, "Batch and real-time computation of a fractal dimension
   based on variance of a time series", Tech. Rep. DEL94-6, University of
   Manitoba, 1994.
.. [2] W. Kinsner and W. Grieder, "Speech segmentation using multifractal
   measures and amplification of signal features", Proc. 7th IEEE ICCI,
   pp. 351-357, 2008.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.lib.stride_tricks import sliding_window_view

__all__ = [
    "FractalPoints",
    "FractalTrajectoryStream",
    "dyadic_lags",
    "fractal_dimensions",
    "fractal_trajectories",
    "frame_starts",
]

#: Relative size of a rounding-level increment: an increment variance below
#: ``(_ROUNDING * max|x|)**2`` is numerically zero (straight line).
_ROUNDING = 64.0 * np.finfo(np.float64).eps


def dyadic_lags(frame_len, max_lag=16):
    """Dyadic lags ``1, 2, 4, ..., <= max_lag`` used for the log-log fits.

    Parameters
    ----------
    frame_len : int
        Frame length ``N``; lags must satisfy ``m <= N // 4`` so that every lag
        has at least ``3N/4`` increments.
    max_lag : int, optional
        Largest lag ``K`` (default 16, see ``docs/fault_detection.md``: on
        1024-sample frames it gives the smallest bias and spread for white
        and Brownian noise among K = 16 ... 256).

    Returns
    -------
    numpy.ndarray of int
        At least two lags.
    """
    if max_lag < 2:
        raise ValueError("max_lag must be >= 2 (a slope needs two lags)")
    if max_lag > frame_len // 4:
        raise ValueError(f"max_lag={max_lag} exceeds frame_len // 4 = {frame_len // 4}")
    return 2 ** np.arange(int(np.log2(max_lag)) + 1)


def _slopes(log_m, log_y):
    """Least-squares slopes of ``log_y[..., k]`` against ``log_m[k]``."""
    lm = log_m - log_m.mean()
    return (log_y @ lm) / (lm @ lm)


def _dimensions_from_views(frames, lags):
    """VFD and LFD for a 2-D array (or strided view) of frames.

    The only Python loop is over the ~5-10 lags; each lag is one vectorised
    pass over all frames.
    """
    n_frames, n = frames.shape
    log_var = np.empty((n_frames, lags.size))
    log_len = np.empty((n_frames, lags.size))
    # Rounding level per frame: increments of a straight line are exact to
    # about eps * |x|, so their variance is ~(eps * |x|)**2, not 0.
    scale = np.abs(frames).max(axis=1)
    tiny_var = (_ROUNDING * scale) ** 2
    tiny_len = _ROUNDING * scale
    undefined_v = np.zeros(n_frames, dtype=bool)
    undefined_l = np.zeros(n_frames, dtype=bool)
    for k, m in enumerate(lags):
        d = frames[:, m:] - frames[:, :-m]
        length = np.abs(d).mean(axis=1) / m
        d -= d.mean(axis=1)[:, None]
        var = np.einsum("ij,ij->i", d, d) / d.shape[1]
        undefined_v |= var <= tiny_var
        undefined_l |= length * m <= tiny_len
        log_var[:, k] = np.log(np.maximum(var, np.finfo(np.float64).tiny))
        log_len[:, k] = np.log(np.maximum(length, np.finfo(np.float64).tiny))
    log_m = np.log(lags.astype(np.float64))
    vfd = 2.0 - _slopes(log_m, log_var) / 2.0
    lfd = 1.0 - _slopes(log_m, log_len)
    vfd[undefined_v] = np.nan
    lfd[undefined_l] = np.nan
    return vfd, lfd


def fractal_dimensions(frame, max_lag=16):
    """Variance and length fractal dimensions of one frame (Fig. 4.1, corrected).

    Parameters
    ----------
    frame : array_like, shape (N,)
        Samples of one frame, ``N >= 4 * max_lag``.
    max_lag : int, optional
        Largest dyadic lag ``K`` (default 16).

    Returns
    -------
    vfd : float
        Variance fractal dimension ``D_sigma = 2 - S_v / 2`` (eq. 36); NaN if
        the increment variance vanishes at some lag (straight line).
    lfd : float
        Length fractal dimension ``D_L = 1 - S_l`` (eq. 35); NaN for a constant
        frame.

    Examples
    --------
    >>> rng = np.random.default_rng(0)
    >>> vfd, lfd = fractal_dimensions(rng.standard_normal(1024))
    >>> bool(abs(vfd - 2) < 0.05 and abs(lfd - 2) < 0.05)
    True
    """
    x = np.asarray(frame, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError("frame must be one-dimensional")
    lags = dyadic_lags(x.size, max_lag)
    vfd, lfd = _dimensions_from_views(x[None, :], lags)
    return float(vfd[0]), float(lfd[0])


def frame_starts(n_samples, frame_len, hop):
    """Start indices of the complete frames ``x[s:s+frame_len]``, ``s = 0, hop, ...``."""
    if n_samples < frame_len:
        return np.empty(0, dtype=np.intp)
    return np.arange(0, n_samples - frame_len + 1, hop)


def fractal_trajectories(x, frame_len=1024, hop=512, max_lag=16, chunk=256):
    """VFD and LFD trajectories (Fig. 4.2) of a signal, vectorised over frames.

    Parameters
    ----------
    x : array_like, shape (L,)
        Signal.
    frame_len : int, optional
        Frame length ``N_f`` (default 1024).
    hop : int, optional
        Frame advance (default 512, i.e. 50 % overlap as in section 4.2).
    max_lag : int, optional
        Largest dyadic lag (default 16).
    chunk : int, optional
        Frames processed per vectorised block (bounds the temporary memory to
        ``chunk * frame_len`` doubles; results do not depend on it).

    Returns
    -------
    starts : numpy.ndarray of int, shape (F,)
        Start sample of each frame ``x[s:s+frame_len]``; frames that would run
        past the end are not computed (Fig. 4.2 stops at ``L_t - N_f``).
    vfd, lfd : numpy.ndarray, shape (F,)
        Dimensions per frame, identical to :func:`fractal_dimensions` of each
        frame.
    """
    x = np.asarray(x, dtype=np.float64)
    if x.ndim != 1:
        raise ValueError("x must be one-dimensional")
    if hop < 1:
        raise ValueError("hop must be >= 1")
    lags = dyadic_lags(frame_len, max_lag)
    starts = frame_starts(x.size, frame_len, hop)
    vfd = np.empty(starts.size)
    lfd = np.empty(starts.size)
    if starts.size:
        frames = sliding_window_view(x, frame_len)[::hop]
        for c in range(0, starts.size, chunk):
            vfd[c:c + chunk], lfd[c:c + chunk] = _dimensions_from_views(
                frames[c:c + chunk], lags)
    return starts, vfd, lfd


@dataclass(frozen=True)
class FractalPoints:
    """Trajectory points emitted by :class:`FractalTrajectoryStream`.

    Attributes
    ----------
    t : numpy.ndarray
        Time of the last sample of each completed frame (the point is causal:
        it is known at that time).
    end : numpy.ndarray of int
        Index of that sample, counted from the first sample since ``reset``.
    vfd, lfd : numpy.ndarray
        Dimensions of each completed frame.
    """

    t: np.ndarray
    end: np.ndarray
    vfd: np.ndarray
    lfd: np.ndarray

    def __len__(self):
        return self.t.size


def _read_only(a):
    a.flags.writeable = False
    return a


# Shared result for pushes that complete no frame (read-only: it is shared).
_NO_POINTS = FractalPoints(t=_read_only(np.empty(0)), end=_read_only(np.empty(0, dtype=np.intp)),
                           vfd=_read_only(np.empty(0)), lfd=_read_only(np.empty(0)))


class FractalTrajectoryStream:
    """Online VFD/LFD trajectory: feed samples, get a point every ``hop`` samples.

    The points are those of :func:`fractal_trajectories` on the concatenated
    input, sample for sample.

    Parameters
    ----------
    frame_len, hop, max_lag : int
        As in :func:`fractal_trajectories`.

    Examples
    --------
    >>> s = FractalTrajectoryStream(frame_len=256, hop=128)
    >>> pts = s.push(0.0, 1e-3, np.random.default_rng(1).standard_normal(640))
    >>> len(pts), float(pts.t[0])
    (4, 0.255)
    """

    def __init__(self, frame_len=1024, hop=512, max_lag=16):
        if not 1 <= hop <= frame_len:
            raise ValueError("need 1 <= hop <= frame_len")
        self.frame_len = int(frame_len)
        self.hop = int(hop)
        self.lags = dyadic_lags(self.frame_len, max_lag)
        self.reset()

    def reset(self):
        """Forget all samples; the next frame starts with the next sample pushed."""
        self._buf = np.empty(0)
        # Chunks not yet joined to _buf: joining only when a frame completes
        # keeps one-sample pushes O(1) instead of copying the frame each time.
        self._pending = []
        self._n_pending = 0
        # Index (in samples pushed so far) of _buf[0], and of the next frame start.
        self._buf_start = 0
        self._next_start = 0

    def push(self, t0, dt, samples):
        """Append samples; return the points of the frames they complete.

        Parameters
        ----------
        t0 : float
            Time of ``samples[0]``.
        dt : float
            Sampling interval.
        samples : array_like, shape (n,)
            New samples, consecutive with the previous ones.

        Returns
        -------
        FractalPoints
            Possibly empty.
        """
        new = np.asarray(samples, dtype=np.float64).ravel()
        first_new = self._buf_start + self._buf.size + self._n_pending
        if first_new + new.size < self._next_start + self.frame_len:
            self._pending.append(new.copy())
            self._n_pending += new.size
            return _NO_POINTS
        buf = np.concatenate([self._buf, *self._pending, new])
        self._pending, self._n_pending = [], 0
        offset = self._next_start - self._buf_start
        n_frames = (buf.size - offset - self.frame_len) // self.hop + 1
        frames = sliding_window_view(buf[offset:], self.frame_len)[::self.hop][:n_frames]
        vfd, lfd = _dimensions_from_views(frames, self.lags)
        ends = self._next_start + np.arange(n_frames) * self.hop + self.frame_len - 1
        t = t0 + (ends - first_new) * dt
        self._next_start += n_frames * self.hop
        keep_from = self._next_start - self._buf_start
        # Keep only what the next frame needs; copy so a caller's array is not retained.
        self._buf = buf[keep_from:].copy()
        self._buf_start = self._next_start
        return FractalPoints(t=t, end=ends, vfd=vfd, lfd=lfd)
