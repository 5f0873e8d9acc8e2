"""The denoiser service's numerics: one aligned output row per raw sample.

Three estimators run on every raw sample of a stream:

* :class:`~eha.conditioning.streaming.StreamingDenoiser` on the two pressures
  (two channels of one state), emitting sample ``k - delay`` after sample ``k``;
* the eq-32 regression velocity (:func:`~eha.conditioning.regression.regression_step`)
  over the last ``velocity_window`` positions, whose estimate is the slope at
  the window's centre, ``(N - 1) / 2`` samples back;
* :class:`~eha.conditioning.derivatives.SavitzkyGolayDerivative` (centred,
  ``(W - 1) // 2`` samples back) for acceleration and jerk.

Alignment: each estimator's value is filed under the raw sample it refers to
(its own lag behind the newest input), and a row is released once every
estimator has filed its value for that sample, i.e. ``output_delay =
max(delay, N // 2, (W - 1) // 2)`` samples after the raw sample arrived. So
all fields of a row describe the same raw sample, whose ``seq``, ``t`` and
raw ``x`` it carries. For an even regression window the centre lies half a
sample after the sample it is filed under (N // 2 rounds the lag up): 0.5 ms
at 1 kHz.

Warm-up: after a (re)start the first rows would come from part-filled
regression and Savitzky-Golay windows (the latter padded with the first
position, which turns a moving rod into a spurious step of acceleration and
jerk). They are withheld: the first row released is the first sample whose
velocity and derivative windows were full. The pressure window may still be
shorter than ``window`` then (it grows from the restart on; see
:mod:`eha.conditioning.streaming`).

Pure numerics: arrays in, arrays out; gaps, bad samples and the transport
are the service's business (:mod:`eha.services.denoiser.service`).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from pydantic import BaseModel, ConfigDict, Field, model_validator

from eha.conditioning.denoise import DenoiseOptions
from eha.conditioning.derivatives import SavitzkyGolayDerivative
from eha.conditioning.regression import regression_block, regression_state
from eha.conditioning.streaming import StreamingDenoiser
from eha.sanity import SampleLimits, bad_sample_reason  # re-exported: the limits are shared by every consumer

__all__ = ["ConditioningConfig", "SampleLimits", "ConditionedBlock", "ConditioningPipeline", "bad_sample_reason"]


class ConditioningConfig(BaseModel):
    """Validated parameter set of the denoiser service (settings and the ``config`` command).

    ``method`` ... ``beta`` are those of :func:`~eha.conditioning.denoise.wavelet_denoise`;
    ``window``, ``hop``, ``delay`` those of
    :class:`~eha.conditioning.streaming.StreamingDenoiser` (``hop - 1 <= delay
    <= window - 1``); ``velocity_window`` is N of eq 32; ``derivative_window``
    and ``polyorder`` configure the Savitzky-Golay acceleration and jerk.
    """

    model_config = ConfigDict(extra="forbid", frozen=True)

    method: Literal["fuzzy", "soft", "hard"] = "fuzzy"
    wavelet: str = "db4"
    level: int = Field(5, ge=1)
    threshold: Literal["fixed", "universal", "sure"] = "fixed"
    alpha: float = Field(0.75, gt=0)
    beta: float = Field(32.0, gt=0)
    window: int = Field(1024, ge=16, le=65536, description="pressure window [samples]")
    hop: int = Field(64, ge=1, description="samples between re-denoisings")
    delay: int = Field(96, ge=0, description="pressure output delay [samples]")
    velocity_window: int = Field(100, ge=2, le=10000, description="eq 32 regression length N")
    derivative_window: int = Field(101, ge=5, le=10000, description="Savitzky-Golay window W")
    polyorder: int = Field(3, ge=3, description="Savitzky-Golay polynomial degree (>= 3 for jerk)")

    @model_validator(mode="after")
    def _consistent(self) -> "ConditioningConfig":
        if not 1 <= self.hop <= self.window:
            raise ValueError(f"need 1 <= hop <= window, got hop={self.hop}, window={self.window}")
        if not self.hop - 1 <= self.delay <= self.window - 1:
            raise ValueError(f"need hop - 1 <= delay <= window - 1, got delay={self.delay} "
                             f"(hop={self.hop}, window={self.window})")
        if self.polyorder >= self.derivative_window:
            raise ValueError("need polyorder < derivative_window")
        DenoiseOptions(wavelet=self.wavelet, level=self.level, method=self.method,
                       threshold=self.threshold, alpha=self.alpha, beta=self.beta)
        return self

    @property
    def velocity_lag(self) -> int:
        """Samples between the newest input and the sample a velocity estimate is filed under."""
        return self.velocity_window // 2

    @property
    def derivative_lag(self) -> int:
        """Delay of the centred Savitzky-Golay estimates [samples]."""
        return (self.derivative_window - 1) // 2

    @property
    def output_delay(self) -> int:
        """Samples between a released row's raw sample and the newest input."""
        return max(self.delay, self.velocity_lag, self.derivative_lag)

    @property
    def warmup(self) -> int:
        """Rows withheld after a restart (their velocity or derivative window was not full)."""
        return max(self.velocity_window - 1 - self.velocity_lag,
                   self.derivative_window - 1 - self.derivative_lag, 0)


class ConditionedBlock(NamedTuple):
    """Released rows, one per raw sample, oldest first (all arrays of one length)."""

    seq: NDArray[np.int64]
    t: NDArray[np.float64]
    p_a: NDArray[np.float64]
    p_b: NDArray[np.float64]
    x: NDArray[np.float64]
    velocity: NDArray[np.float64]
    acceleration: NDArray[np.float64]
    jerk: NDArray[np.float64]


# Columns of the float ring buffer.
_T, _PA, _PB, _X, _V, _A, _J = range(7)


class ConditioningPipeline:
    """Denoised pressures, velocity, acceleration and jerk, aligned per raw sample.

    Parameters
    ----------
    config : ConditioningConfig
        Estimator parameters.
    dt : float
        Sample period of the stream [s] (uniform between restarts).

    Examples
    --------
    >>> cfg = ConditioningConfig(window=128, hop=16, delay=32, velocity_window=20, derivative_window=21)
    >>> pipe = ConditioningPipeline(cfg, dt=1e-3)
    >>> k = np.arange(200)
    >>> out = pipe.push(k, k * 1e-3, np.full(200, 1e6), np.full(200, 2e6), 0.05 * k * 1e-3)
    >>> cfg.output_delay, cfg.warmup, int(out.seq[0]), len(out.seq)  # rows 10..167 released
    (32, 10, 10, 158)
    >>> bool(np.allclose(out.velocity, 0.05)), bool(np.allclose(out.p_a, 1e6))
    (True, True)
    """

    def __init__(self, config: ConditioningConfig, dt: float) -> None:
        if not dt > 0:
            raise ValueError("dt must be > 0")
        self.config = config
        self.dt = float(dt)
        self.output_delay = config.output_delay
        # Span of sample indices held: output_delay + 1 plus the largest block pushed at once.
        self._chunk = 256
        self._size = self.output_delay + 1 + self._chunk
        self._vals = np.zeros((self._size, 7))
        self._seq = np.zeros(self._size, dtype=np.int64)
        self._denoiser = StreamingDenoiser(
            window=config.window, hop=config.hop, delay=config.delay, wavelet=config.wavelet,
            level=config.level, method=config.method, threshold=config.threshold,
            alpha=config.alpha, beta=config.beta,
        )
        self._acc = SavitzkyGolayDerivative(2, self.dt, config.derivative_window, config.polyorder)
        self._jerk = SavitzkyGolayDerivative(3, self.dt, config.derivative_window, config.polyorder)
        self._reg_buf, self._reg_state = regression_state(config.velocity_window)
        self.reset()

    def reset(self) -> int:
        """Restart every estimator (sequence gap, new config); return the rows discarded.

        The discarded rows are the samples pushed but not yet released (at
        most ``output_delay``; rows still in warm-up are not counted).
        """
        held = getattr(self, "_n", 0) - max(getattr(self, "_out", 0), self.config.warmup)
        self._denoiser.reset()
        self._acc.reset()
        self._jerk.reset()
        self._reg_buf[:] = 0.0
        self._reg_state[:] = 0.0
        self._n = 0  # samples pushed since the restart
        self._out = 0  # rows released (or withheld in warm-up)
        return max(held, 0)

    @property
    def pushed(self) -> int:
        """Samples pushed since the last restart."""
        return self._n

    def push(self, seq: ArrayLike, t: ArrayLike, p_a: ArrayLike, p_b: ArrayLike, x: ArrayLike) -> ConditionedBlock:
        """Feed consecutive raw samples; return the rows that became complete.

        Parameters
        ----------
        seq, t, p_a, p_b, x : array_like, shape (n,)
            Sequence numbers, sample times [s], pressures [Pa] and positions [m]
            of ``n`` consecutive samples (the caller checks continuity).

        Returns
        -------
        ConditionedBlock
            Rows for the raw samples ``pushed - output_delay - m .. pushed -
            output_delay - 1`` (minus warm-up rows), independent of how the
            input is split into calls.
        """
        seq = np.atleast_1d(np.asarray(seq, dtype=np.int64))
        cols = [np.atleast_1d(np.asarray(c, dtype=float)) for c in (t, p_a, p_b, x)]
        n = seq.size
        if any(c.size != n for c in cols):
            raise ValueError("seq, t, p_a, p_b and x must have the same length")
        parts = [self._push_chunk(seq[i:i + self._chunk], *(c[i:i + self._chunk] for c in cols))
                 for i in range(0, n, self._chunk)]
        if len(parts) == 1:
            return parts[0]
        return ConditionedBlock(*(np.concatenate(f) for f in zip(*parts))) if parts else self._empty()

    def _empty(self) -> ConditionedBlock:
        return ConditionedBlock(np.empty(0, dtype=np.int64), *(np.empty(0) for _ in range(7)))

    def _spans(self, start: int, length: int) -> list[tuple[slice, slice]]:
        """(ring slice, value slice) pairs for samples ``start .. start + length - 1`` (wraps once at most)."""
        pos = start % self._size
        first = min(length, self._size - pos)
        spans = [(slice(pos, pos + first), slice(0, first))]
        if first < length:
            spans.append((slice(0, length - first), slice(first, length)))
        return spans

    def _file(self, start: int, col: int | slice, values: NDArray) -> None:
        """Store values for samples ``start, start + 1, ...`` (negative indices do not exist)."""
        skip = max(0, -start)
        if skip >= len(values):
            return
        for ring, part in self._spans(start + skip, len(values) - skip):
            self._vals[ring, col] = values[skip:][part]

    def _push_chunk(self, seq, t, p_a, p_b, x) -> ConditionedBlock:
        cfg, n0, m = self.config, self._n, seq.size
        for ring, part in self._spans(n0, m):
            self._seq[ring] = seq[part]
            self._vals[ring, _T] = t[part]
            self._vals[ring, _X] = x[part]
        lanes = np.empty((m, 2))
        lanes[:, 0], lanes[:, 1] = p_a, p_b
        first = self._denoiser.emitted
        self._file(first, slice(_PA, _PB + 1), self._denoiser.push(lanes))
        vel = np.empty(m)
        regression_block(self._reg_buf, self._reg_state, x, self.dt, vel)
        self._file(n0 - cfg.velocity_lag, _V, vel)
        acc, jerk = self._acc.process(x), self._jerk.process(x)
        self._file(n0 - cfg.derivative_lag, _A, acc)
        self._file(n0 - cfg.derivative_lag, _J, jerk)
        self._n = n0 + m
        start, stop = max(self._out, cfg.warmup), self._n - self.output_delay
        self._out = max(self._out, stop)
        if stop <= start:
            return self._empty()
        spans = self._spans(start, stop - start)
        seqs = np.concatenate([self._seq[r] for r, _ in spans]) if len(spans) > 1 else self._seq[spans[0][0]].copy()
        v = np.concatenate([self._vals[r] for r, _ in spans]) if len(spans) > 1 else self._vals[spans[0][0]].copy()
        return ConditionedBlock(seqs, v[:, _T], v[:, _PA], v[:, _PB], v[:, _X], v[:, _V], v[:, _A], v[:, _J])
