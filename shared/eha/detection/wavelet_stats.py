"""Wavelet detail coefficients and their moving statistics (thesis sections 4.1.3, 4.2.2).

The discrete wavelet transform here is the **extension-free** ("valid")
Mallat cascade: at every level only the coefficients whose filter support
lies entirely inside the data are kept.  They are exactly the interior
coefficients of :func:`pywt.wavedec` (any boundary mode but
``"periodization"``, whose downsampling phase differs), indexed from the
first sample, so

* a batch transform of a recording and a streaming transform of the same
  samples fed in arbitrary chunks give the same coefficients, and
* a moving frame of ``16384`` samples is simply the last ``16384 / 2**J``
  coefficients of the stream; no boundary extension enters the statistics.
  A boundary-extended transform of each frame would put artificial edge
  coefficients into the absolute maximum, the most fault-sensitive indicator
  (section 4.3.1).

Level-``j`` coefficient ``k`` depends on samples up to index
``(2**j - 1) * (F - 1) + 2**j * k + p_j`` (``F`` the filter length, ``0 <= p_j
< 2**j`` the phase that matches pywt, see :func:`coefficient_sample_index`):
it is stamped with the time of that sample.

The moving statistics over windows of ``w = 128`` coefficients (section
4.2.2, Figs 4.14/4.15/4.27) are: mean, variance (``ddof=0``), absolute
maximum and the lag-1 sample autocorrelation
``r1 = sum_{i<w-1} (c_i - m)(c_{i+1} - m) / sum_i (c_i - m)**2``
(Box-Jenkins estimator; NaN for a constant window).

Wavelets: ``"db4"`` is PyWavelets' 8-tap Daubechies wavelet, ``"db8"`` the
16-tap one used in section 4.3.1; any orthogonal PyWavelets name works.

References
----------
.. [1] S. Mallat, *A Wavelet Tour of Signal Processing*, 3rd ed., Academic
   Press, 2009, ch. 7.
.. [2] G. Box, G. Jenkins, *Time Series Analysis*, Holden-Day, 1976, eq. 2.1.12.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pywt
from numpy.lib.stride_tricks import sliding_window_view

__all__ = [
    "MovingStats",
    "StreamingDWT",
    "StreamingDetailStats",
    "coefficient_sample_index",
    "detail_coefficients",
    "moving_statistics",
]


def _filters(wavelet):
    w = pywt.Wavelet(wavelet)
    if not w.orthogonal:
        raise ValueError(f"wavelet {wavelet!r} is not orthogonal")
    return np.asarray(w.dec_lo), np.asarray(w.dec_hi)


def _phases(filter_len, level):
    """Downsampling phase of each level that reproduces pywt's coefficients.

    pywt keeps full-convolution index ``2k + 1`` of each level's input.  The
    valid part of level ``j``'s input starts ``off_j`` coefficients into
    pywt's (boundary-extended) one, so the valid convolution must start at
    ``off_j % 2`` to keep pywt's parity; the next level's offset follows.
    """
    phases, off = [], 0
    for _ in range(level):
        start = off % 2
        phases.append(start)
        off = (filter_len - 2 + start + off) // 2
    return phases


def _analysis_step(a, lo, hi, start=0):
    """One valid-mode level: (approximation, detail) of ``a``.

    Output ``k`` is ``sum_i h[i] a[start + 2k + F - 1 - i]``.
    """
    if a.size < lo.size + start:
        return np.empty(0), np.empty(0)
    return (np.convolve(a, lo, "valid")[start::2],
            np.convolve(a, hi, "valid")[start::2])


def detail_coefficients(x, wavelet="db4", level=4):
    """Extension-free detail coefficients of levels ``1 .. level``.

    Parameters
    ----------
    x : array_like, shape (L,)
        Signal.
    wavelet : str, optional
        Orthogonal PyWavelets wavelet name (default ``"db4"``; section 4.3.1
        uses ``"db8"``).
    level : int, optional
        Number of levels ``J`` (default 4).

    Returns
    -------
    list of numpy.ndarray
        ``[d_1, d_2, ..., d_J]`` (finest first): the coefficients of
        ``pywt.wavedec(x, wavelet, level=J)`` that no boundary extension
        touches, in order.  Empty if the signal is shorter than the support.
    """
    lo, hi = _filters(wavelet)
    a = np.asarray(x, dtype=np.float64)
    details = []
    for start in _phases(lo.size, level):
        a, d = _analysis_step(a, lo, hi, start)
        details.append(d)
    return details


def coefficient_sample_index(k, level, wavelet="db4"):
    """Index of the last sample that level-``level`` coefficient(s) ``k`` depend on."""
    f = pywt.Wavelet(wavelet).dec_len
    idx = np.asarray(k)
    # Coefficient k of level j needs input index start_j + 2k + F - 1 of level j - 1.
    for start in reversed(_phases(f, level)):
        idx = start + 2 * idx + f - 1
    return idx


@dataclass(frozen=True)
class MovingStats:
    """Moving statistics of a coefficient sequence over windows of ``w``.

    Attributes
    ----------
    end : numpy.ndarray of int
        Index of the last coefficient of each window.
    mean, var, amax, acf1 : numpy.ndarray
        Mean, variance (``ddof=0``), absolute maximum and lag-1
        autocorrelation of each window.
    """

    end: np.ndarray
    mean: np.ndarray
    var: np.ndarray
    amax: np.ndarray
    acf1: np.ndarray


def _window_stats(v):
    """Statistics of the rows of a 2-D array (or view) of windows."""
    mean = v.mean(axis=1)
    c = v - mean[:, None]
    ss = np.einsum("ij,ij->i", c, c)
    lag1 = np.einsum("ij,ij->i", c[:, :-1], c[:, 1:])
    # Constant window: no autocorrelation (NaN), computed without a 0/0 warning.
    acf1 = np.divide(lag1, ss, out=np.full_like(ss, np.nan), where=ss > 0)
    return mean, ss / v.shape[1], np.abs(v).max(axis=1), acf1


def moving_statistics(coeffs, window=128, step=1, chunk=4096):
    """Mean, variance, absolute maximum and lag-1 autocorrelation over moving windows.

    Parameters
    ----------
    coeffs : array_like, shape (n,)
        Coefficient sequence (e.g. one level of :func:`detail_coefficients`).
    window : int, optional
        Window length ``w >= 2`` (default 128, section 4.2.2).
    step : int, optional
        Advance between windows (default 1: every coefficient).
    chunk : int, optional
        Windows per vectorised block (memory bound; results do not depend on it).

    Returns
    -------
    MovingStats
        One entry per complete window ``coeffs[e-w+1 : e+1]``.
    """
    c = np.asarray(coeffs, dtype=np.float64)
    if window < 2:
        raise ValueError("window must be >= 2")
    if c.size < window:
        e = np.empty(0)
        return MovingStats(end=e.astype(np.intp), mean=e, var=e, amax=e, acf1=e)
    views = sliding_window_view(c, window)[::step]
    out = np.empty((4, views.shape[0]))
    for s in range(0, views.shape[0], chunk):
        out[:, s:s + chunk] = _window_stats(views[s:s + chunk])
    end = np.arange(views.shape[0]) * step + window - 1
    return MovingStats(end=end, mean=out[0], var=out[1], amax=out[2], acf1=out[3])


class StreamingDWT:
    """Online extension-free DWT: push samples, get the new detail coefficients.

    Gives the same coefficients as :func:`detail_coefficients` of the whole
    stream, whatever the chunking.

    Parameters
    ----------
    wavelet : str
        Orthogonal PyWavelets wavelet name.
    level : int
        Number of levels.
    emit_level : int, optional
        If given, the cascade runs only when the pushed samples complete a
        coefficient of this level; coefficients of finer levels are then
        delivered in batches with it.  Coefficients of ``emit_level`` still
        come out with the sample that completes them, and one-sample pushes
        cost a list append instead of a cascade (``2**emit_level`` times less
        work).  Default: run on every push.
    """

    def __init__(self, wavelet="db4", level=4, emit_level=None):
        self.wavelet = wavelet
        self.level = int(level)
        if emit_level is not None and not 1 <= emit_level <= self.level:
            raise ValueError("emit_level must be in 1 .. level")
        self.emit_level = emit_level
        self._lo, self._hi = _filters(wavelet)
        if emit_level is not None:
            self._emit_off = int(coefficient_sample_index(0, emit_level, wavelet))
        self._none = [(np.empty(0, dtype=np.int64), np.empty(0)) for _ in range(self.level)]
        self.reset()

    def reset(self):
        """Forget the stream; the next sample pushed has index 0."""
        self._pending = [np.empty(0) for _ in range(self.level)]
        self._count = np.zeros(self.level, dtype=np.int64)
        # Input samples still to drop at each level to set pywt's phase.
        self._skip = _phases(self._lo.size, self.level)
        self._stash = []
        self._n_pushed = 0
        if self.emit_level is not None:
            self._next_emit = self._emit_off

    def push(self, samples):
        """Append samples.

        Parameters
        ----------
        samples : array_like, shape (n,)

        Returns
        -------
        list of (numpy.ndarray, numpy.ndarray)
            Per level ``j = 1 .. level``: ``(k, d)``, the indices (from the
            start of the stream) and values of the new coefficients.
        """
        a = np.asarray(samples, dtype=np.float64).ravel()
        self._n_pushed += a.size
        if self.emit_level is not None:
            if self._n_pushed <= self._next_emit:
                self._stash.append(a.copy())
                return [(k, d) for k, d in self._none]
            a = np.concatenate([*self._stash, a])
            self._stash = []
            step = 2 ** self.emit_level
            self._next_emit += ((self._n_pushed - 1 - self._next_emit) // step + 1) * step
        out = []
        for j in range(self.level):
            if self._skip[j]:
                drop = min(self._skip[j], a.size)
                a = a[drop:]
                self._skip[j] -= drop
            buf = np.concatenate((self._pending[j], a))
            a, d = _analysis_step(buf, self._lo, self._hi)
            # The next output needs buf[2n : 2n + F]; keep from there on.
            self._pending[j] = buf[2 * d.size:]
            out.append((self._count[j] + np.arange(d.size), d))
            self._count[j] += d.size
        return out


class StreamingDetailStats:
    """Statistics of the last ``frame_samples / 2**level`` detail coefficients, online.

    This is the level-4 frame of the fault decision algorithm (section 4.4,
    step 1.3: "level 4 detail coefficients d_4 for a moving frame of 16384
    samples"), updated on every new coefficient (every ``2**level`` samples).

    Parameters
    ----------
    wavelet : str, optional
        Default ``"db8"`` (section 4.3.1).
    level : int, optional
        Default 4.
    frame_samples : int, optional
        Frame length in samples (default 16384); must be a multiple of
        ``2**level``.
    """

    def __init__(self, wavelet="db8", level=4, frame_samples=16384):
        if frame_samples % 2 ** level:
            raise ValueError("frame_samples must be a multiple of 2**level")
        self.level = int(level)
        self.window = frame_samples // 2 ** level
        self._dwt = StreamingDWT(wavelet, level, emit_level=level)
        self.reset()

    def reset(self):
        """Forget the stream and the window."""
        self._dwt.reset()
        self._ring = np.empty(self.window)
        self._n = 0

    @property
    def ready(self):
        """True once a full frame of coefficients has been seen."""
        return self._n >= self.window

    def push(self, samples):
        """Append samples; return the new level coefficients ``(k, d)``."""
        k, d = self._dwt.push(samples)[self.level - 1]
        # Ring order does not matter for mean/var/abs max: overwrite in place.
        idx = (self._n + np.arange(d.size)) % self.window
        if d.size > self.window:
            idx, d_ring = idx[-self.window:], d[-self.window:]
        else:
            d_ring = d
        self._ring[idx] = d_ring
        self._n += d.size
        return k, d

    def coefficients(self):
        """The coefficients currently in the window, oldest first."""
        if self._n <= self.window:
            return self._ring[:self._n].copy()
        pos = self._n % self.window
        return np.concatenate((self._ring[pos:], self._ring[:pos]))

    def stats(self):
        """Mean, variance, absolute maximum and lag-1 autocorrelation of the window.

        Returns
        -------
        tuple of float
            ``(mean, var, amax, acf1)``, as :func:`moving_statistics` of the
            window; NaNs while fewer than two coefficients were seen.
        """
        c = self.coefficients()
        if c.size < 2:
            return (np.nan,) * 4
        return tuple(float(s[0]) for s in _window_stats(c[None, :]))
