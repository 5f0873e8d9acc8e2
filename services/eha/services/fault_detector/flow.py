"""The flow-balance detector's state machine, without transport (pure, time passed in).

:class:`FlowMonitor` takes the messages of one rig in their order of arrival
(sensor samples, actuator commands, actuator states), joins each sample with
the command applied over it (:class:`~eha.services.fault_detector.join.CommandJoin`),
feeds runs of consecutive samples to the streaming flow balance
(:class:`eha.detection.flow_balance.FlowBalance`) and decides per completed
block (:class:`eha.detection.flow_balance.FlowDecision`).  It returns one
:class:`eha.messages.FaultStatus` per block (every ``block_s``, 0.5 s).

* A hole in ``seq`` (a sample lost by the transport, or dropped as bad)
  restarts the estimate and the decision (``gaps``): the block balance
  integrates the pumped volume sample by sample and the window is 10 s of
  contiguous data.  Another source or ``dt`` restarts everything.
* Dormant (thesis 5.4.2): the join keeps following the commands (so the
  command in force is known at once on activation), nothing is estimated,
  :meth:`dormant_status` repeats the last status with ``dormant=True``.
  :meth:`activate` restarts the estimate and the decision: the repaired rig
  is judged on new data only.
"""

from __future__ import annotations

import numpy as np

from eha.detection.flow_balance import FlowBalance, FlowBalanceModel, FlowDecision
from eha.messages import FaultStatus
from eha.services.fault_detector.join import CommandJoin, JoinedRows

__all__ = ["FlowMonitor"]


class FlowMonitor:
    """Online flow-balance detection of one rig.

    Parameters
    ----------
    model : FlowBalanceModel
        Calibration (plate data, block settings, threshold, bulk-modulus band, DoF table).
    name : str
        ``source`` field of the published statuses.
    u_limit, timeout_s : float
        The actuator guard's motor bound (V) and command timeout (s), see :class:`CommandJoin`.
    state_wait : int
        Samples to wait for an ``ActuatorState`` before finalising without it.
    grace : int
        Path skew between the command and sensor streams tolerated, samples (:class:`CommandJoin`).
    """

    def __init__(self, model: FlowBalanceModel, name: str = "fault-detector", u_limit: float = 6.4,
                 timeout_s: float = 0.05, state_wait: int = 50, grace: int = 0) -> None:
        self.model, self.name = model, name
        self.join = CommandJoin(u_limit, timeout_s, state_wait, grace)
        self.balance = FlowBalance(model.settings)
        self.decision = FlowDecision(model)
        self.dormant = False
        self.last: FaultStatus | None = None
        self.gaps = 0
        self.restarts = 0
        self._stream = None  # (source, dt) of the sensor samples
        self._next_seq = None  # seq expected next by the estimate
        self._t_start = None  # time of the first sample since the restart
        self._out_seq = 0
        self._active_from = None  # first seq after the last activation

    # -- inputs, in order of arrival ------------------------------------------------
    def sample(self, source: str, seq: int, t: float, dt: float, x: float, p_a: float, p_b: float) -> bool:
        """A sensor sample; another ``source`` or ``dt`` is a new stream. False if ``seq`` is stale."""
        if (source, dt) != self._stream:
            if self._stream is not None:
                self.join.reset()
                self._restart()
            self._stream = (source, dt)
        return self.join.sample(seq, t, dt, x, p_a, p_b)

    def command(self, reply_to: int, u: float, sol_y: bool, sol_z: bool) -> None:
        self.join.command(reply_to, u, sol_y, sol_z)

    def state(self, source: str, seq: int, u: float, sol_y: bool, sol_z: bool, armed: bool, tripped: bool) -> None:
        """An actuator state; one from another source than the sensor samples is ignored."""
        if self._stream is not None and source == self._stream[0]:
            self.join.state(seq, u, sol_y, sol_z, armed, tripped)

    # -- processing -----------------------------------------------------------------
    def process(self) -> list[FaultStatus]:
        """Estimate over the samples finalised by the join; one status per completed block."""
        rows = self.join.pop()
        if self._active_from is not None and len(rows) and rows.seq[0] < self._active_from:
            rows = self.join.select(rows, rows.seq >= self._active_from)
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
                out.extend(self._push(rows, start, b))
            if b < len(rows):
                self.gaps += 1
                self._restart()
            start = b
        self._next_seq = int(rows.seq[-1]) + 1
        return out

    def _push(self, rows: JoinedRows, i0: int, i1: int) -> list[FaultStatus]:
        if self._t_start is None:
            self._t_start = float(rows.t[i0])
        s = slice(i0, i1)
        est = self.balance.push(rows.t[i0], float(rows.dt[i0]), rows.u[s], rows.sol_y[s], rows.sol_z[s],
                                rows.x[s], rows.p_a[s], rows.p_b[s])
        return [self._status(e, self.decision.update(e)) for e in est]

    def _restart(self) -> None:
        self.balance.reset()
        self.decision.reset()
        self._t_start = None
        self._next_seq = None
        self.restarts += 1

    def _status(self, est, r) -> FaultStatus:
        self._out_seq += 1
        ind = {"leak_lpm": r.leak_lpm, "bulk_modulus_mpa": r.beta / 1e6, "rows": float(est.rows)}
        msg = FaultStatus(
            source=self.name, seq=self._out_seq, t=r.t, dof=r.dof, dof_sigma=0.0, dof_l=0.0, dof_4=0.0,
            indicators={k: float(v) for k, v in ind.items() if np.isfinite(v)},
            detected=r.detected, fault_type=r.fault_type, confidence=r.confidence,
            window_t0=max(self._t_start, r.t - self.model.settings.window_s), window_t1=r.t,
            dormant=False, method="flow_balance")
        self.last = msg
        return msg

    # -- dormant / active -------------------------------------------------------------
    def set_dormant(self) -> None:
        """Stop estimating; the last status is kept (the latch moment)."""
        self.dormant = True

    def activate(self) -> None:
        """Leave the dormant state and restart the estimate on new data."""
        self.dormant = False
        # Samples of the dormant time still inside the join are not judged either.
        self._active_from = None if self.join.newest is None else self.join.newest + 1
        self._restart()

    def dormant_status(self) -> FaultStatus | None:
        """The last status marked dormant (a new ``seq``), or None before any status."""
        if self.last is None:
            return None
        self._out_seq += 1
        return self.last.model_copy(update={"seq": self._out_seq, "dormant": True})
