"""The flow-balance detector's state machine, without transport (pure, time passed in).

:class:`FlowMonitor` takes the sensor samples of one rig (``sensor/raw``) in
blocks, pairs each sample with the command the actuator side applied over its
period, feeds runs of consecutive rows to the streaming flow balance
(:class:`eha.detection.flow_balance.FlowBalance`) and decides per completed
block (:class:`eha.detection.flow_balance.FlowDecision`).  It returns one
:class:`eha.messages.FaultStatus` per block (every ``block_s``, 0.5 s).

* The applied command comes with the samples (:class:`eha.messages.SensorSample`):
  sample ``k + 1`` reports the guard output applied over ``[t_k, t_k+1)``, so
  row ``k`` is sample ``k``'s pressures and position with sample ``k + 1``'s
  ``applied_*``.  The newest sample waits for its successor.
* A hole in ``seq`` (a sample lost by the transport, or dropped as bad) loses
  the row of the sample before it as well, and restarts the estimate and the
  decision (``gaps``): the block balance integrates the pumped volume sample by
  sample and the window is 10 s of contiguous data.  Another source or ``dt``
  restarts everything; a sample whose ``seq`` is not after the newest is
  dropped (``stale``).
* Dormant (thesis 5.4.2): nothing is estimated, :meth:`dormant_status`
  repeats the last status with ``dormant=True``.  :meth:`activate` restarts
  the estimate and the decision: the repaired rig is judged on new data only.
"""

from __future__ import annotations

import numpy as np

from eha.detection.flow_balance import FlowBalance, FlowBalanceModel, FlowDecision
from eha.messages import FaultStatus

__all__ = ["FlowMonitor", "FlowRows", "pair_applied"]

_COLUMNS = ("seq", "t", "x", "p_a", "p_b", "u", "sol_y", "sol_z")


class FlowRows:
    """Columns ``seq``, ``t``, ``x``, ``p_a``, ``p_b`` and the applied ``u``, ``sol_y``, ``sol_z``.

    For samples: the ``applied_*`` each one reports (the step before it); after
    :func:`pair_applied`: the command applied over each row's own period.
    """

    __slots__ = _COLUMNS

    def __init__(self, seq, t, x, p_a, p_b, u, sol_y, sol_z) -> None:
        self.seq = np.asarray(seq, dtype=np.int64)
        self.t, self.x = np.asarray(t, dtype=np.float64), np.asarray(x, dtype=np.float64)
        self.p_a, self.p_b = np.asarray(p_a, dtype=np.float64), np.asarray(p_b, dtype=np.float64)
        self.u = np.asarray(u, dtype=np.float64)
        self.sol_y, self.sol_z = np.asarray(sol_y, dtype=bool), np.asarray(sol_z, dtype=bool)

    def __len__(self) -> int:
        return int(self.seq.size)

    def take(self, index) -> FlowRows:
        return FlowRows(*(getattr(self, c)[index] for c in _COLUMNS))

    @staticmethod
    def concat(a: FlowRows, b: FlowRows) -> FlowRows:
        return FlowRows(*(np.concatenate((getattr(a, c), getattr(b, c))) for c in _COLUMNS))


def pair_applied(samples: FlowRows) -> tuple[FlowRows, FlowRows]:
    """Rows of the flow balance from samples in ``seq`` order (pure).

    Returns ``(rows, rest)``: ``rows`` holds every sample ``k`` whose successor
    ``k + 1`` is present, with that successor's applied command (the command
    applied over ``k``'s period); ``rest`` is the last sample, which waits for
    its successor (empty if there are no samples).
    """
    n = len(samples)
    if n == 0:
        return samples, samples
    i = np.flatnonzero(np.diff(samples.seq) == 1)
    rows = FlowRows(samples.seq[i], samples.t[i], samples.x[i], samples.p_a[i], samples.p_b[i],
                    samples.u[i + 1], samples.sol_y[i + 1], samples.sol_z[i + 1])
    return rows, samples.take(slice(n - 1, n))


class FlowMonitor:
    """Online flow-balance detection of one rig.

    Parameters
    ----------
    model : FlowBalanceModel
        Calibration (plate data, block settings, threshold, bulk-modulus band, DoF table).
    name : str
        ``source`` field of the published statuses.
    """

    def __init__(self, model: FlowBalanceModel, name: str = "fault-detector") -> None:
        self.model, self.name = model, name
        self.balance = FlowBalance(model.settings)
        self.decision = FlowDecision(model)
        self.dormant = False
        self.last: FaultStatus | None = None
        self.gaps = 0
        self.restarts = 0
        self.stale = 0
        self._stream = None  # (source, dt) of the sensor samples
        self._waiting: FlowRows | None = None  # the newest sample, waiting for its successor
        self._next_seq = None  # row seq expected next by the estimate
        self._t_start = None  # time of the first row since the restart
        self._out_seq = 0
        self.decisions = 0  # decisions published, and how many of them were decidable
        self.decidable = 0

    def push(self, source: str, dt: float, samples: FlowRows) -> list[FaultStatus]:
        """Samples of one ``source`` and ``dt`` in order of arrival; one status per completed block.

        ``samples.u``/``sol_y``/``sol_z`` are the samples' ``applied_*`` fields.
        Another ``source`` or ``dt`` than before is a new stream.
        """
        if (source, dt) != self._stream:
            if self._stream is not None:
                self._restart()
            self._stream, self._waiting = (source, dt), None
        if self._waiting is not None:
            samples = FlowRows.concat(self._waiting, samples)
        # Keep only samples after every earlier one (the transport may repeat or reorder).
        newest = np.maximum.accumulate(samples.seq)
        keep = np.ones(len(samples), dtype=bool)
        keep[1:] = samples.seq[1:] > newest[:-1]
        if not keep.all():
            self.stale += int(np.count_nonzero(~keep))
            samples = samples.take(keep)
        rows, self._waiting = pair_applied(samples)
        if self.dormant or not len(rows):
            return []
        out = []
        # Runs of consecutive seq: each is one uniform record for the balance.
        cuts = list(np.flatnonzero(np.diff(rows.seq) != 1) + 1)
        if self._next_seq is not None and rows.seq[0] != self._next_seq:
            cuts.insert(0, 0)
        start = 0
        for b in cuts + [len(rows)]:
            if b > start:
                out.extend(self._push(rows, start, b, dt))
            if b < len(rows):
                self.gaps += 1
                self._restart()
            start = b
        self._next_seq = int(rows.seq[-1]) + 1
        return out

    def _push(self, rows: FlowRows, i0: int, i1: int, dt: float) -> list[FaultStatus]:
        if self._t_start is None:
            self._t_start = float(rows.t[i0])
        s = slice(i0, i1)
        est = self.balance.push(rows.t[i0], float(dt), rows.u[s], rows.sol_y[s], rows.sol_z[s],
                                rows.x[s], rows.p_a[s], rows.p_b[s])
        return [self._status(e, self.decision.update(e)) for e in est]

    def restart_stream(self) -> None:
        """The source restarted (``eha.sanity.SourceSequence``): start again from the next sample."""
        if self._stream is not None:
            self._restart()
        self._stream, self._waiting = None, None

    def _restart(self) -> None:
        self.balance.reset()
        self.decision.reset()
        self._t_start = None
        self._next_seq = None
        self.restarts += 1

    def _status(self, est, r) -> FaultStatus:
        self._out_seq += 1
        self.decisions += 1
        self.decidable += int(r.ready)
        ind = {"leak_lpm": r.leak_lpm, "leak_se_lpm": est.onset_se_lpm if r.onset else est.leak_se_lpm,
               "bulk_modulus_mpa": r.beta / 1e6, "bulk_modulus_at_mpa": est.beta_p / 1e6, "rows": float(est.rows)}
        if r.onset:
            ind["onset_rows"] = float(est.onset_rows)
        msg = FaultStatus(
            source=self.name, seq=self._out_seq, t=r.t, dof=r.dof, dof_sigma=0.0, dof_l=0.0, dof_4=0.0,
            indicators={k: float(v) for k, v in ind.items() if np.isfinite(v)},
            detected=r.detected, fault_type=r.fault_type, confidence=r.confidence,
            window_t0=max(self._t_start, r.t - self.model.settings.window_s), window_t1=r.t,
            dormant=False, method="flow_balance", decidable=r.ready, reason=r.reason,
            decidable_fraction=self.decidable / self.decisions)
        self.last = msg
        return msg

    # -- dormant / active -------------------------------------------------------------
    def set_dormant(self) -> None:
        """Stop estimating; the last status is kept (the latch moment)."""
        self.dormant = True

    def activate(self) -> None:
        """Leave the dormant state and restart the estimate on new data."""
        self.dormant = False
        # The sample of the dormant time still waiting is not judged either.
        self._waiting = None
        self._restart()

    def dormant_status(self) -> FaultStatus | None:
        """The last status marked dormant (a new ``seq``), or None before any status."""
        if self.last is None:
            return None
        self._out_seq += 1
        return self.last.model_copy(update={"seq": self._out_seq, "dormant": True})
