"""The fault detector's state machine, without transport (pure, time passed in).

:class:`FaultMonitor` takes consecutive samples of one stream (``seq``, ``t``
and the input column), conditions them into the calibration's monitored
signal when the input is raw (:class:`eha.detection.signals.SignalConditioner`),
runs the online fault decision (:class:`eha.detection.dof.FaultDecision`) and
returns one :class:`eha.messages.FaultStatus` per update (every fractal point
and every level-4 coefficient).

* A hole in ``seq`` longer than ``max_bridge`` samples (or another source /
  ``dt``) restarts the conditioning and both indicator windows: the frames
  assume uniform sampling.  Shorter holes (a few samples lost by the
  transport under load) are filled by linear interpolation in ``seq``
  (``bridged``): restarting 31 s windows at every lost sample would keep the
  detector from ever becoming ready on a loaded machine
  (``docs/fault_detection.md``).
* Dormant (thesis 5.4.2: the controller latched ``DoF_set``): samples are not
  processed; :meth:`dormant_status` repeats the last status with
  ``dormant=True``, i.e. the DoF of the latch moment, which is the value the
  controller's arbiter acts on.  :meth:`activate` (after maintenance) restarts
  the windows: the repaired rig must be judged on new data only.
* Fault type: the DoF of eq. 41 detects; it does not isolate.  A detection
  is reported as ``"unknown"`` with confidence 0 (isolation needs calibrated
  references, ``eha.detection.isolation``, not validated on the simulator).
"""

from __future__ import annotations

import numpy as np

from eha.detection.dof import INDICATOR_NAMES, FaultDecision
from eha.detection.signals import SIGNALS, SignalConditioner
from eha.messages import FaultStatus

__all__ = ["FaultMonitor", "input_column"]


def input_column(signal, source):
    """Message field the monitor reads for ``signal`` from ``source`` ("raw"/"denoised")."""
    # DenoisedSample carries each monitored signal under its own name.
    return SIGNALS[signal][0] if source == "raw" else signal


class FaultMonitor:
    """Online Degree of Fault of one sample stream.

    Parameters
    ----------
    model : eha.detection.dof.DegreeOfFault
        Calibration (thresholds, settings, monitored signal).
    source : {"denoised", "raw"}
        Denoised samples carry the monitored signal (pressures in Pa are
        scaled to MPa); raw samples are conditioned here.
    name : str
        ``source`` field of the published statuses.
    max_bridge : int
        Longest hole (missing samples) filled by interpolation; 0 restarts
        at every hole.
    """

    def __init__(self, model, source="denoised", name="fault-detector", max_bridge=0):
        self.model, self.source, self.name = model, source, name
        self.max_bridge = int(max_bridge)
        self.column = input_column(model.signal, source)
        self._scale = 1e-6 if model.signal in ("p_a", "p_b") else 1.0
        self._decision = FaultDecision(model)
        self._cond = None
        self._stream = None
        self._last_seq = None
        self._out_seq = 0
        self.dormant = False
        self.last = None
        self._last_tv = None  # (t, value) of the last sample, for bridging
        self.gaps = 0
        self.bridged = 0
        self.restarts = 0

    def _restart(self):
        self._decision.reset()
        if self._cond is not None:
            self._cond.reset()
        self.restarts += 1

    def activate(self):
        """Leave the dormant state and restart the windows."""
        self.dormant = False
        self._restart()
        self._last_seq = None

    def set_dormant(self):
        """Stop processing; the last status is kept (the latch moment)."""
        self.dormant = True

    def push(self, source, seq, t, dt, values):
        """Push consecutive samples of one stream.

        Parameters
        ----------
        source : str
            ``source`` of the samples (another source is a new stream).
        seq : array_like of int
            Sample indices, increasing.
        t : array_like of float
            Sample times, s.
        dt : float
            Nominal sample period, s.
        values : array_like of float
            The input column (Pa, m or m/s^3).

        Returns
        -------
        list of FaultStatus
            One per update, in time order (empty while dormant).
        """
        if self.dormant:
            return []
        seq = np.asarray(seq, dtype=np.int64)
        t = np.asarray(t, dtype=np.float64)
        v = np.asarray(values, dtype=np.float64)
        if (source, dt) != self._stream:
            if self._stream is not None:
                self._restart()
            self._stream = (source, dt)
            self._cond = SignalConditioner(self.model.signal, dt) if self.source == "raw" else None
            self._last_seq = None
        if self.max_bridge > 0 and seq.size:
            seq, t, v = self._bridge(seq, t, v)
        # Split at holes: each run of consecutive seqs is one uniform block.
        cuts = list(np.flatnonzero(np.diff(seq) != 1) + 1)
        if self._last_seq is not None and seq.size and seq[0] != self._last_seq + 1:
            cuts.insert(0, 0)
        out = []
        start = 0
        for b in cuts + [seq.size]:
            if b > start:
                out.extend(self._block(t[start:b], dt, v[start:b]))
            if b < seq.size:
                self.gaps += 1
                self._restart()
            start = b
        if seq.size:
            self._last_seq = int(seq[-1])
            self._last_tv = (float(t[-1]), float(v[-1]))
        return out

    def _bridge(self, seq, t, v):
        """Fill holes of at most ``max_bridge`` samples by interpolation in ``seq``."""
        if self._last_seq is not None:
            s = np.concatenate(([self._last_seq], seq))
            tt = np.concatenate(([self._last_tv[0]], t))
            vv = np.concatenate(([self._last_tv[1]], v))
        else:
            s, tt, vv = seq, t, v
        hole = np.diff(s) - 1
        small = np.flatnonzero((hole > 0) & (hole <= self.max_bridge))
        if small.size == 0:
            return seq, t, v
        new = np.concatenate([np.arange(s[i] + 1, s[i + 1]) for i in small])
        self.bridged += new.size
        order = np.argsort(np.concatenate((seq, new)), kind="stable")
        return (np.concatenate((seq, new))[order], np.concatenate((t, np.interp(new, s, tt)))[order],
                np.concatenate((v, np.interp(new, s, vv)))[order])

    def _block(self, t, dt, v):
        if self._cond is not None:
            delay = self._cond.delay
            y = self._cond.push(v)
            # The conditioned output lags its input by `delay` samples.
            t0 = t[-1] - (y.size - 1 + delay) * dt if y.size else 0.0
        else:
            y, t0 = v * self._scale, t[0]
        if y.size == 0:
            return []
        return [self._status(r) for r in self._decision.step(float(t0), dt, y)]

    def _status(self, r):
        self._out_seq += 1
        msg = FaultStatus(
            source=self.name, seq=self._out_seq, t=r.t, dof=r.dof, dof_sigma=r.dof_sigma,
            dof_l=r.dof_l, dof_4=r.dof_4,
            indicators={k: v for k, v in zip(INDICATOR_NAMES, r.indicators) if np.isfinite(v)},
            detected=r.detected, fault_type="unknown" if r.detected else "none", confidence=0.0,
            window_t0=r.t0 if np.isfinite(r.t0) else r.t, window_t1=r.t1, dormant=False,
            decidable=bool(r.ready), reason="" if r.ready else "warming up (fractal and wavelet windows filling)")
        self.last = msg
        return msg

    def dormant_status(self):
        """The last status marked dormant (a new ``seq``), or None before any update."""
        if self.last is None:
            return None
        self._out_seq += 1
        return self.last.model_copy(update={"seq": self._out_seq, "dormant": True})
