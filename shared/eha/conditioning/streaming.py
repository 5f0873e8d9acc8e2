"""Causal, bounded-memory wavelet denoising of sample streams.

The offline denoiser (:func:`eha.conditioning.denoise.wavelet_denoise`) needs
the whole record. :class:`StreamingDenoiser` keeps only the last `window`
samples of each channel, re-denoises that window every `hop` samples, and
emits every input sample exactly once, in order, exactly `delay` samples
after it arrived: after ``n`` samples have been pushed, samples
``0 .. n - 1 - delay`` have been returned.

A sample emitted ``delay`` samples late comes from the latest denoised
window, computed between 0 and ``hop - 1`` samples earlier, so it had at
least ``delay - hop + 1`` and at most ``delay`` later samples in that window
("lookahead"). Wavelet denoising is worst at the ends of a window (the
boundary extension is a guess), so a larger `delay` gives output closer to
offline denoising at the price of latency; a smaller `hop` costs more
computation (one denoising per hop) and raises the minimum lookahead.
The measured trade-off is in ``docs/denoising.md``.

Until `window` samples have arrived the window is the whole history (the
level is clipped to what the shorter window allows; a history shorter than
the wavelet filter passes through unchanged).
"""

from __future__ import annotations

import numpy as np
import pywt
from numpy.typing import ArrayLike, NDArray

from .denoise import DenoiseOptions, resolve_level, wavelet_denoise

__all__ = ["StreamingDenoiser"]


class StreamingDenoiser:
    """Sliding-window wavelet denoiser for 1 kHz streams, one state per channel.

    Parameters
    ----------
    window : int
        Samples per denoised window (memory per channel).
    hop : int
        Samples between re-denoisings (1 <= hop <= window).
    delay : int
        Output latency in samples, ``hop - 1 <= delay <= window - 1``.
    **denoise_options
        Fields of :class:`~eha.conditioning.denoise.DenoiseOptions`
        (``wavelet``, ``level``, ``method``, ``threshold``, ``alpha``,
        ``beta``, ``mode``, ``strict_level``), validated once here.

    Examples
    --------
    >>> sd = StreamingDenoiser(window=256, hop=16, delay=64)
    >>> out = sd.push(np.zeros(100))
    >>> out.shape  # 100 pushed, the newest 64 still held back
    (36,)
    """

    def __init__(
        self, window: int = 1024, hop: int = 64, delay: int = 96, **denoise_options
    ) -> None:
        if not 1 <= hop <= window:
            raise ValueError(f"need 1 <= hop <= window, got hop={hop}, window={window}")
        if not hop - 1 <= delay <= window - 1:
            raise ValueError(
                f"need hop - 1 <= delay <= window - 1, got delay={delay} "
                f"(hop={hop}, window={window})"
            )
        self.window, self.hop, self.delay = int(window), int(hop), int(delay)
        self.options = DenoiseOptions(**denoise_options)
        # Fails early if strict_level and the full window cannot hold the level.
        self.level = resolve_level(
            window, self.options.wavelet, self.options.level, self.options.strict_level
        )
        self._kwargs = self.options.model_dump(exclude={"strict_level", "level"})
        # dwt_max_level(n, L) >= 1 needs n >= 2 (L - 1): shorter histories
        # (only at start-up) pass through.
        self._min_len = 2 * (pywt.Wavelet(self.options.wavelet).dec_len - 1)
        self.reset()

    # -- state ------------------------------------------------------------
    def reset(self) -> None:
        """Discard all state (use at a sequence gap; see :meth:`flush`)."""
        self._win: NDArray | None = None  # (channels, <= window) up to _end
        self._pending: list[NDArray] = []  # samples since the last denoising
        self._den: NDArray | None = None  # denoised window ending at _end
        self._end = 0  # samples covered by _win / _den
        self._count = 0  # samples pushed
        self._emitted = 0  # samples returned
        self._single = True  # 1-D input: return 1-D output
        self._channels: int | None = None

    @property
    def pushed(self) -> int:
        """Samples pushed since the last reset."""
        return self._count

    @property
    def emitted(self) -> int:
        """Samples returned since the last reset."""
        return self._emitted

    # -- processing -------------------------------------------------------
    def _denoise_window(self) -> None:
        parts = [self._win] if self._win is not None else []
        win = np.concatenate(parts + self._pending, axis=1)[:, -self.window :]
        self._pending = []
        self._win = win
        self._end = self._count
        n = win.shape[1]
        if n < self._min_len:
            self._den = win.copy()
        else:
            # A single lane goes through pywt's faster 1-D path.
            lanes = win[0] if win.shape[0] == 1 else win
            den = wavelet_denoise(lanes, level=self.level, strict_level=False, **self._kwargs)
            self._den = den.reshape(win.shape)

    def _emit_until(self, stop: int, out: list[NDArray]) -> None:
        if stop > self._emitted:
            start_of_den = self._end - self._den.shape[1]
            out.append(self._den[:, self._emitted - start_of_den : stop - start_of_den])
            self._emitted = stop

    def _as_lanes(self, samples: ArrayLike) -> tuple[NDArray, bool]:
        s = np.asarray(samples, dtype=float)
        if s.ndim == 1:
            lanes = s[None, :]
        elif s.ndim == 2:
            lanes = s.T
        else:
            raise ValueError("samples must have shape (n,) or (n, channels)")
        if self._channels is None:
            self._channels = lanes.shape[0]
        elif lanes.shape[0] != self._channels:
            raise ValueError(f"got {lanes.shape[0]} channels, stream has {self._channels}")
        self._single = s.ndim == 1
        return lanes, self._single

    @staticmethod
    def _result(out: list[NDArray], channels: int, single: bool) -> NDArray:
        if not out:
            lanes = np.empty((channels, 0))
        else:
            lanes = out[0] if len(out) == 1 else np.concatenate(out, axis=1)
        return lanes[0].copy() if single else lanes.T.copy()

    def push(self, samples: ArrayLike) -> NDArray[np.float64]:
        """Feed new samples; return the denoised samples that became due.

        Parameters
        ----------
        samples : array_like
            Shape ``(n,)`` for one channel or ``(n, channels)``; the channel
            count must stay the same until :meth:`reset`.

        Returns
        -------
        ndarray
            The next samples of the output, shape ``(m,)`` or
            ``(m, channels)``, ``m`` such that the total emitted is
            ``max(0, pushed - delay)``. The result does not depend on how
            the input is split into calls.
        """
        lanes, single = self._as_lanes(samples)
        n = lanes.shape[1]
        if n < self.hop - self._count % self.hop:
            # Fast path (e.g. one sample per call): no window boundary is
            # crossed, so every due sample comes from the current window.
            self._pending.append(lanes)
            self._count += n
            stop = self._count - self.delay
            if stop <= self._emitted:
                return np.empty((0,) if single else (0, lanes.shape[0]))
            first = self._end - self._den.shape[1]
            seg = self._den[:, self._emitted - first : stop - first]
            self._emitted = stop
            return seg[0].copy() if single else seg.T.copy()
        out: list[NDArray] = []
        pos = 0
        while pos < n:
            to_boundary = self.hop - self._count % self.hop
            k = min(n - pos, to_boundary)
            seg = lanes[:, pos : pos + k]
            if k == to_boundary:
                # Samples due before the boundary come from the old window.
                self._emit_until(self._count + k - 1 - self.delay, out)
                self._pending.append(seg)
                self._count += k
                self._denoise_window()
            else:
                self._pending.append(seg)
                self._count += k
            self._emit_until(self._count - self.delay, out)
            pos += k
        return self._result(out, lanes.shape[0], single)

    def flush(self) -> NDArray[np.float64]:
        """Return the samples still held back, then reset.

        The held-back samples are denoised with the history available (the
        last ones with no lookahead). Use at the end of a record or before
        a sequence gap.

        Returns
        -------
        ndarray
            The remaining ``pushed - emitted`` samples, shaped as in :meth:`push`.
        """
        if self._count == 0:
            self.reset()
            return np.empty(0)
        channels = self._channels
        out: list[NDArray] = []
        if self._pending:
            self._denoise_window()
        self._emit_until(self._count, out)
        result = self._result(out, channels, self._single)
        self.reset()
        return result
