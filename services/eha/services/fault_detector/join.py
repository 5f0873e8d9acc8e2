"""Which actuator command was applied over each sensor sample (pure, no transport).

The flow balance (:mod:`eha.detection.flow_balance`) needs, for every sensor
sample ``k``, the command the actuator side *applied* over ``[t_k, t_k+1)``.
The detector does not see that directly: it sees the sensor samples
(``sensor/raw``), the controller's commands (``actuator/command``, each
answering a sample through ``reply_to``) and, every ``state_every`` samples,
the guard output itself (``actuator/state``).  :class:`CommandJoin` replays
what the simulator / I/O bridge does with them (``services/simulator``,
:class:`eha.safety.CommandGuard`):

* the actuator steps sample ``k`` after sample ``k`` and before sample
  ``k + 1``; it applies the last command accepted by then, i.e. the newest
  one with ``reply_to <= k`` (commands of one controller arrive in order).
  A command for ``k`` that reaches the detector after sample ``k + 1`` is
  *late* (counted), exactly as the simulator counts it: the previous command
  was held for ``k`` (with ``grace``, after sample ``k + 1 + grace``: a
  tolerated skew between the command and sensor paths);
* a command with both solenoids energised is rejected by the guard and is
  ignored here; the motor voltage is clamped to ``u_limit``;
* disarmed or tripped, the output is 0 V with both solenoids off.  The guard
  state comes from ``ActuatorState``: a state with ``seq = s`` is the output
  applied over sample ``s - 1`` (the simulator publishes it after that step,
  before sample ``s``), so it is used as is for that sample.  Between two
  states:

  - inactive at both ends: 0 V (before the first state, the earlier end is unknown);
  - active at the later end: the newest eligible command (one answering a
    sample after the last inactive state: arming clears the guard's command,
    a trip or disarm ignores the commands still in flight);
  - active -> inactive, or no state known: the newest eligible command while
    it is not older than the guard's ``timeout_s`` (the guard trips then),
    else 0 V.  A disarm in the middle of a run is not seen until the next
    state: at most ``state_every - 1`` samples are then wrong (a run the
    controller ends itself sends 0 V before disarming, which is exact).
    Not observable either: when a guard armed without any command yet trips
    (a command that arrives after that trip but before the next state is
    taken as applied), and a whole run between two states (taken as inactive).

A sample is finalised once a later sample has arrived and a state at or
after its step has arrived (or ``state_wait`` later samples have, when states
are lost or not published).  ``state_mismatch`` counts the states whose
output differs from what the commands alone gave: it measures how well the
arrival order at the detector reflects the actuator's.
"""

from __future__ import annotations

from bisect import bisect_left, bisect_right, insort
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

__all__ = ["CommandJoin", "JoinedRows"]

SAFE = (0.0, False, False)


@dataclass(frozen=True)
class JoinedRows:
    """Finalised samples in ``seq`` order with the command applied over each (``u`` in V)."""

    seq: np.ndarray
    t: np.ndarray
    dt: np.ndarray
    x: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    u: np.ndarray
    sol_y: np.ndarray
    sol_z: np.ndarray

    def __len__(self) -> int:
        return int(self.seq.size)


class CommandJoin:
    """Join sensor samples with the actuator command applied over each of them.

    Feed the messages in their order of arrival: :meth:`sample`,
    :meth:`command`, :meth:`state`; take the finalised rows with :meth:`pop`.

    Parameters
    ----------
    u_limit : float
        The guard's motor-voltage bound, V (``GuardSettings.u_limit``).
    timeout_s : float
        The guard's command timeout, s (``GuardSettings.timeout_s``).
    state_wait : int
        Later samples after which a sample is finalised without a guard state.
    grace : int
        Path skew tolerated, in samples: the command for ``k`` counts as applied
        if it reaches the detector before sample ``k + 1 + grace`` (0: the
        actuator's own rule, exact when the detector sees the actuator's order).
    """

    def __init__(self, u_limit: float = 6.4, timeout_s: float = 0.05, state_wait: int = 50, grace: int = 0) -> None:
        self.u_limit, self.timeout_s, self.state_wait = float(u_limit), float(timeout_s), int(state_wait)
        self.grace = int(grace)
        self.counters: Counter[str] = Counter()
        self.reset()

    def reset(self) -> None:
        """Forget every sample, command and state (new source, detector re-activated)."""
        self._pending: deque[list] = deque()  # [seq, t, dt, x, p_a, p_b, cand or None, snapped]
        self._cmd_keys: list[int] = []  # reply_to, sorted
        self._cmds: list[tuple] = []  # (reply_to, u, sol_y, sol_z, t of the newest sample at arrival)
        self._state_keys: list[int] = []
        self._states: list[tuple] = []  # (seq, active, u, sol_y, sol_z)
        self._floor = -1  # commands answering earlier samples were cleared or ignored by the guard
        self._trip: int | None = None  # sample at which the guard's timeout tripped (inferred)
        self._states_seen = False
        self._newest: int | None = None
        self._newest_t = float("-inf")
        self._rows: list[tuple] = []

    # -- inputs ---------------------------------------------------------------------
    def sample(self, seq: int, t: float, dt: float, x: float, p_a: float, p_b: float) -> bool:
        """A sensor sample arrived; False (counted ``stale_samples``) if ``seq`` is not after the newest."""
        if self._newest is not None and seq <= self._newest:
            self.counters["stale_samples"] += 1
            return False
        for row in self._pending:
            if not row[7] and row[0] + self.grace < seq:
                # Its step has been taken: the commands received by now decide it.
                row[6], row[7] = self._newest_command(row[0]), True
        self._pending.append([seq, t, dt, x, p_a, p_b, None, False])
        self._newest, self._newest_t = seq, t
        self._finalise()
        return True

    def command(self, reply_to: int, u: float, sol_y: bool, sol_z: bool) -> None:
        """An actuator command answering sample ``reply_to`` arrived."""
        if sol_y and sol_z:
            self.counters["rejected_commands"] += 1
            return
        if self._newest is not None and reply_to + self.grace < self._newest:
            self.counters["late_commands"] += 1
        u = float(min(max(u, -self.u_limit), self.u_limit))
        i = bisect_right(self._cmd_keys, reply_to)
        if i and self._cmd_keys[i - 1] == reply_to:  # a repeated answer: the newer one is applied
            self._cmds[i - 1] = (reply_to, u, bool(sol_y), bool(sol_z), self._newest_t)
            return
        self._cmd_keys.insert(i, reply_to)
        self._cmds.insert(i, (reply_to, u, bool(sol_y), bool(sol_z), self._newest_t))

    def state(self, seq: int, u: float, sol_y: bool, sol_z: bool, armed: bool, tripped: bool) -> None:
        """An ``ActuatorState`` arrived: the guard output over sample ``seq - 1``."""
        i = bisect_left(self._state_keys, seq)
        if i < len(self._state_keys) and self._state_keys[i] == seq:
            return
        insort(self._state_keys, seq)
        self._states_seen = True
        self._states.insert(i, (seq, bool(armed and not tripped), float(u), bool(sol_y), bool(sol_z)))
        self._finalise()

    def pop(self) -> JoinedRows:
        """The samples finalised since the last call, in ``seq`` order."""
        rows, self._rows = self._rows, []
        cols = list(zip(*rows)) if rows else [()] * 9
        f = lambda c: np.asarray(c, dtype=np.float64)  # noqa: E731
        b = lambda c: np.asarray(c, dtype=bool)  # noqa: E731
        return JoinedRows(seq=np.asarray(cols[0], dtype=np.int64), t=f(cols[1]), dt=f(cols[2]), x=f(cols[3]),
                          p_a=f(cols[4]), p_b=f(cols[5]), u=f(cols[6]), sol_y=b(cols[7]), sol_z=b(cols[8]))

    @property
    def newest(self) -> int | None:
        """``seq`` of the newest sample received."""
        return self._newest

    @staticmethod
    def select(rows: JoinedRows, mask) -> JoinedRows:
        """The rows where ``mask`` is true."""
        return JoinedRows(**{k: getattr(rows, k)[mask] for k in JoinedRows.__dataclass_fields__})

    # -- resolution -----------------------------------------------------------------
    def _newest_command(self, k: int):
        i = bisect_right(self._cmd_keys, k)
        return self._cmds[i - 1] if i else None

    def _finalise(self) -> None:
        while self._pending and self._pending[0][7]:
            seq, t, dt, x, p_a, p_b, cand, _ = self._pending[0]
            j = bisect_left(self._state_keys, seq + 1)
            after = self._states[j] if j < len(self._states) else None
            if after is None and self._newest < seq + 1 + self.state_wait:
                return
            before = self._states[j - 1] if j else None
            out = self._resolve(seq, t, cand, before, after)
            if after is not None and after[0] == seq + 1:
                self.counters["exact_from_state"] += 1
                if after[2:] != out:
                    self.counters["state_mismatch"] += 1
                out = after[2:]
            if out == SAFE:
                self.counters["safe_samples"] += 1
            elif cand is not None and cand[0] < seq:
                self.counters["held_samples"] += 1
            self._rows.append((seq, t, dt, x, p_a, p_b, *out))
            self._pending.popleft()
            self._prune(seq + 1)

    def _resolve(self, seq, t, cand, before, after):
        """Guard output over sample ``seq`` from the commands and the states around it."""
        if after is not None and not after[1] and before is not None and not before[1]:
            return SAFE
        if self._trip is not None:
            # A trip latches until the guard is re-armed: a state says it is active again, or,
            # without states, the controller answers a sample after the trip.
            rearmed = (after is not None and after[1]) or (
                not self._states_seen and cand is not None and cand[0] > self._trip)
            if not rearmed:
                return SAFE
            self._floor, self._trip = max(self._floor, self._trip + 1), None
        # The newest inactive state at or before the sample: commands answering earlier samples
        # were cleared (arm) or ignored (trip, disarm) by the guard.
        i = bisect_right(self._state_keys, seq)
        floor = next((s[0] for s in reversed(self._states[:i]) if not s[1]), self._floor)
        if cand is None or cand[0] < max(floor, self._floor):
            return SAFE
        if after is not None and after[1]:
            return cand[1:4]
        # Active -> inactive between the states, or no state: the guard's own timeout.
        if t - cand[4] <= self.timeout_s:
            return cand[1:4]
        self._trip = seq
        self.counters["inferred_trips"] += 1
        return SAFE

    def _prune(self, keep_from: int) -> None:
        """Drop what no later sample can need: keep the newest command and state before ``keep_from``."""
        i = bisect_right(self._cmd_keys, keep_from) - 1
        if i > 0:
            del self._cmd_keys[:i], self._cmds[:i]
        i = bisect_right(self._state_keys, keep_from) - 1
        if i > 0:
            self._floor = max([self._floor] + [s[0] for s in self._states[:i] if not s[1]])
            del self._state_keys[:i], self._states[:i]
