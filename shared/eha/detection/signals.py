"""Monitored signals of the Degree of Fault: what the detector looks at.

The thesis computes the DoF on the denoised rod-side pressure P_B (section
4.3) and, in operating mode, isolates faults from the jerk of the rod
(section 4.2.2).  A :class:`~eha.detection.dof.DegreeOfFault` calibration
names its signal (``model.signal``); this module turns recorded or streamed
``p_a``, ``p_b`` (Pa) and ``x`` (m) into that signal, offline
(:func:`monitored_signal`) or sample by sample (:class:`SignalConditioner`),
through a dispatch table.

Units: pressures in MPa (the unit of Table 4.4), jerk in m/s^3.

Calibration, validation and the service must see the same signal: the
thresholds of eq. 20 grow with the window length (``sqrt(2 ln(N/2^j))``), so
a whole record denoised at once is much smoother than the 1024-sample
windows of the streaming denoiser (measured: mean VFD 1.28 vs 1.45 on the
same P_B).  The offline form therefore reproduces the streaming denoiser
exactly (:func:`streaming_denoise_offline`, vectorised over its windows),
and the offline jerk is the delayed causal Savitzky-Golay fit of the
streaming estimator, shifted back by its delay.

References
----------
.. [1] Thesis, sections 4.2.2 (jerk, operating mode) and 4.3 (P_B).
"""

from __future__ import annotations

import numpy as np
import pywt
from numpy.lib.stride_tricks import sliding_window_view

from eha.conditioning.denoise import wavelet_denoise
from eha.conditioning.derivatives import SavitzkyGolayDerivative
from eha.conditioning.streaming import StreamingDenoiser

__all__ = ["SIGNALS", "monitored_signal", "SignalConditioner", "streaming_denoise_offline"]

#: Pressure denoising: db4, 5 levels, fuzzy eq-20 thresholds (the thesis's
#: pressure settings) in the streaming windows of the denoiser service
#: (1024 / hop 64 / delay 96, ``docs/denoising.md``).
PRESSURE_DENOISE = {"wavelet": "db4", "level": 5}
STREAM = {"window": 1024, "hop": 64, "delay": 96}
#: Savitzky-Golay jerk: 101-point cubic fit (the conditioning default).
JERK_WINDOW = 101


def streaming_denoise_offline(x, window=1024, hop=64, delay=96, chunk=512, **options):
    """What :class:`~eha.conditioning.streaming.StreamingDenoiser` emits for ``x``, vectorised.

    The streaming denoiser re-denoises the last ``window`` samples whenever
    the count reaches a multiple of ``hop``; sample ``i`` is emitted when
    the count reaches ``i + delay + 1``, from the window denoised at the
    boundary ``e = hop * floor((i + delay + 1) / hop)``.  Here all those
    windows are denoised as lanes of one call.

    Parameters
    ----------
    x : array_like, shape (n,)
    window, hop, delay : int
        As :class:`~eha.conditioning.streaming.StreamingDenoiser`.
    chunk : int
        Windows per ``wavelet_denoise`` call (bounds the memory).
    **options
        Denoising options (``wavelet``, ``level``, ...).

    Returns
    -------
    numpy.ndarray, shape (max(n - delay, 0),)
        The emitted samples, in input order (sample ``i`` of the output
        belongs to input ``i``).
    """
    x = np.asarray(x, dtype=np.float64)
    i = np.arange(max(x.size - delay, 0))
    e = hop * ((i + delay + 1) // hop)
    out = np.empty(i.size)
    # Boundaries before the first full window use the whole (shorter) history.
    short = e < window
    min_len = 2 * (pywt.Wavelet(options.get("wavelet", "db4")).dec_len - 1)
    for b in np.unique(e[short]):
        sel = e == b
        # As the streaming denoiser: too short a history passes through.
        den = wavelet_denoise(x[:b], strict_level=False, **options) if b >= min_len else x[:b]
        out[sel] = den[i[sel]]
    full = ~short
    if full.any():
        ends = np.unique(e[full])
        views = sliding_window_view(x, window)
        for c in range(0, ends.size, chunk):
            part = ends[c:c + chunk]
            den = wavelet_denoise(views[part - window], strict_level=False, **options)
            sel = full & (e >= part[0]) & (e <= part[-1])
            row = np.searchsorted(part, e[sel])
            out[sel] = den[row, i[sel] - (e[sel] - window)]
    return out


def _pressure(p, dt):
    y = streaming_denoise_offline(np.asarray(p, dtype=np.float64) * 1e-6, **STREAM, **PRESSURE_DENOISE)
    # The last `delay` samples are not emitted yet: hold the last value (the
    # record end is outside every indicator window that matters).
    return np.concatenate((y, np.full(STREAM["delay"], y[-1] if y.size else 0.0)))[:len(p)]


def _jerk(x, dt):
    est = SavitzkyGolayDerivative(3, dt, JERK_WINDOW)
    y = est.process(np.asarray(x, dtype=np.float64))
    # Output k is the jerk at sample k - delay: shift it back onto its sample.
    return np.concatenate((y[est.delay:], np.full(est.delay, y[-1] if y.size else 0.0)))


#: signal name -> (input column, offline conditioning)
SIGNALS = {
    "p_b": ("p_b", _pressure),
    "p_a": ("p_a", _pressure),
    "jerk": ("x", _jerk),
}


def monitored_signal(signal, dt, p_a=None, p_b=None, x=None):
    """Offline monitored signal of a whole record.

    Parameters
    ----------
    signal : {"p_b", "p_a", "jerk"}
        See :data:`SIGNALS`.
    dt : float
        Sampling interval, s.
    p_a, p_b : array_like, optional
        Measured chamber pressures, Pa.
    x : array_like, optional
        Measured rod position, m.

    Returns
    -------
    numpy.ndarray
        Denoised pressure (MPa) or jerk (m/s^3), one value per sample.
    """
    try:
        column, fn = SIGNALS[signal]
    except KeyError:
        raise ValueError(f"signal must be one of {sorted(SIGNALS)}, got {signal!r}") from None
    data = {"p_a": p_a, "p_b": p_b, "x": x}[column]
    if data is None:
        raise ValueError(f"signal {signal!r} needs the {column!r} column")
    return fn(data, dt)


class SignalConditioner:
    """Streaming form of :func:`monitored_signal` for raw samples.

    Parameters
    ----------
    signal : {"p_b", "p_a", "jerk"}
    dt : float
        Sampling interval, s.

    Attributes
    ----------
    delay : int
        Samples between an input and the output that belongs to it.
    """

    def __init__(self, signal, dt):
        if signal not in SIGNALS:
            raise ValueError(f"signal must be one of {sorted(SIGNALS)}, got {signal!r}")
        self.signal, self.column, self.dt = signal, SIGNALS[signal][0], float(dt)
        if self.column == "x":
            self._est = SavitzkyGolayDerivative(3, self.dt, JERK_WINDOW)
            self.delay = self._est.delay
        else:
            self._est = StreamingDenoiser(**STREAM, **PRESSURE_DENOISE)
            self.delay = self._est.delay

    def reset(self):
        """Forget the history (sequence gap)."""
        self._est.reset()

    def push(self, values):
        """Push raw values of the input column; return the conditioned outputs.

        Parameters
        ----------
        values : array_like, shape (n,)
            Pressures in Pa or positions in m.

        Returns
        -------
        numpy.ndarray
            Outputs available now (the jerk estimator returns one per input,
            delayed; the denoiser holds back its last ``delay`` samples).
        """
        v = np.asarray(values, dtype=np.float64).ravel()
        if self.column == "x":
            return self._est.process(v)
        return self._est.push(v * 1e-6)
