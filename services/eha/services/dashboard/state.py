"""What the dashboard shows, as a pure state: decoded messages in, JSON-able frames out.

:class:`DashState` receives decoded messages (already decimated by the
ingest), keeps a bounded history per chart group, detects the events an
operator wants logged (fault detected, latch closed, mode change, trip,
service gone/back) and builds frames for the browser and the terminal view.
It never reads a clock: every call that needs the time is given ``wall``
(seconds since the epoch, used only to label events and to tell how long a
service or stream has been silent).

Chart groups and their columns (``t`` is the sample time of the source):

``control``  reference, velocity, u, sol_y, sol_z, w_f, dof_set  (ControlStatus)
``sensor``   p_a, p_b, x                                         (SensorSample)
``fault``    dof, leak_lpm, bulk_modulus_mpa                      (FaultStatus)
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

from eha.messages import ActuatorState, ControlStatus, FaultStatus, SensorSample, ServiceStatus

#: Columns of each chart group, in frame order (``t`` first).
GROUPS: dict[str, tuple[str, ...]] = {
    "control": ("t", "reference", "velocity", "u", "sol_y", "sol_z", "w_f", "dof_set"),
    "sensor": ("t", "p_a", "p_b", "x"),
    "fault": ("t", "dof", "leak_lpm", "bulk_modulus_mpa"),
}

#: A source whose sample time jumps back by more than this has restarted: its history is cleared.
TIME_RESET_S = 1.0


def _num(value: float) -> float | None:
    """JSON has no NaN: a missing value is ``null``."""
    return float(value) if math.isfinite(value) else None


class History:
    """Columns of one chart group over the last ``span_s`` of sample time, with absolute row indices.

    A reader keeps the index of the next row it has not seen (its cursor);
    :meth:`since` returns the rows from there, so a slow reader gets a larger
    batch next time instead of missing rows.  Rows older than ``span_s`` are
    dropped; a cursor pointing before them resumes at the oldest row kept.
    """

    def __init__(self, columns: tuple[str, ...], span_s: float) -> None:
        self.columns = columns
        self.span_s = span_s
        self.rows: list[tuple] = []
        self.first = 0  # absolute index of rows[0]
        self.epoch = 0  # restarts of the source: a reader of an older epoch must drop what it has

    @property
    def end(self) -> int:
        return self.first + len(self.rows)

    def append(self, row: tuple) -> bool:
        """Add a row; ``False`` (and the history cleared) if its time jumped back (a restarted source)."""
        restarted = bool(self.rows) and row[0] < self.rows[-1][0] - TIME_RESET_S
        if restarted:
            self.first = self.end
            self.rows = []
            self.epoch += 1
        self.rows.append(row)
        horizon = row[0] - self.span_s
        if self.rows[0][0] < horizon and len(self.rows) % 64 == 0:  # trim in batches: O(1) amortised
            keep = next(i for i, r in enumerate(self.rows) if r[0] >= horizon)
            self.first += keep
            del self.rows[:keep]
        return not restarted

    def since(self, cursor: int, limit: int) -> tuple[list[list], int]:
        """Columns of the rows from ``cursor`` on (every k-th if more than ``limit``) and the new cursor."""
        start = max(cursor, self.first) - self.first
        rows = self.rows[start:]
        if len(rows) > limit:
            stride = math.ceil(len(rows) / limit)
            rows = rows[::-stride][::-1]  # keep the newest row
        cols = [[row[i] for row in rows] for i in range(len(self.columns))]
        return cols, self.end


@dataclass
class ServiceView:
    """Liveliness and the last status reply of one service instance."""

    alive: bool = False
    changed_wall: float = 0.0
    status: ServiceStatus | None = None
    status_wall: float = 0.0


@dataclass
class Latest:
    """The newest message of a stream and when it was ingested."""

    message: Any
    wall: float


@dataclass
class DashState:
    """Everything the dashboard shows, fed by the ingest, read by the web and terminal views.

    Parameters
    ----------
    span_s : float
        Sample time kept per chart group (the longest selectable window).
    max_events : int
        Length of the event log kept.
    stale_s : float
        A stream silent for longer than this is shown as stale.
    own_instance : str
        The instance name of the viewer itself, which is no sign of a running rig.
    """

    span_s: float = 600.0
    max_events: int = 500
    stale_s: float = 2.0
    own_instance: str = ""
    history: dict[str, History] = field(init=False)
    latest: dict[str, Latest] = field(default_factory=dict)
    services: dict[str, ServiceView] = field(default_factory=dict)
    events: list[dict[str, Any]] = field(default_factory=list)
    events_first: int = 0
    threshold_lpm: float | None = None
    late_rate: float | None = None
    ingest: dict[str, int] = field(default_factory=dict)
    _late_prev: tuple[int, int] | None = None

    def __post_init__(self) -> None:
        self.history = {name: History(cols, self.span_s) for name, cols in GROUPS.items()}

    # -- events ---------------------------------------------------------------------
    def event(self, wall: float, kind: str, text: str, t: float | None = None) -> None:
        self.events.append({"wall": wall, "t": t, "kind": kind, "text": text})
        if len(self.events) > self.max_events:
            drop = len(self.events) - self.max_events
            del self.events[:drop]
            self.events_first += drop

    def _append(self, group: str, row: tuple, wall: float) -> None:
        if not self.history[group].append(row):
            self.event(wall, "restart", f"{group} sample time jumped back to {row[0]:.3f} s: history cleared", row[0])

    # -- inputs (decoded messages) ------------------------------------------------------
    def on_control(self, m: ControlStatus, wall: float) -> None:
        prev = self.latest.get("control")
        if prev is not None:
            p: ControlStatus = prev.message
            if m.mode != p.mode:
                self.event(wall, "mode", f"mode {p.mode} -> {m.mode}", m.t)
            if m.latched and not p.latched:
                self.event(wall, "latch", f"latch closed: DoF_set = {m.dof_set:.3f}", m.t)
            elif p.latched and not m.latched:
                self.event(wall, "latch", "latch released (maintenance done)", m.t)
            if m.note and m.note != p.note:
                self.event(wall, "run", f"run ended: {m.note}", m.t)
        self.latest["control"] = Latest(m, wall)
        self._append("control", (m.t, m.reference, m.velocity, m.u, float(m.sol_y), float(m.sol_z),
                                 m.weights[1], m.dof_set), wall)

    def on_sensor(self, m: SensorSample, wall: float) -> None:
        self.latest["sensor"] = Latest(m, wall)
        self._append("sensor", (m.t, m.p_a, m.p_b, m.x), wall)

    def on_fault(self, m: FaultStatus, wall: float) -> None:
        prev = self.latest.get("fault")
        was = prev is not None and prev.message.detected
        if m.detected and not was:
            leak = m.indicators.get("leak_lpm")
            extra = f", leak {leak:.2f} L/min" if leak is not None else ""
            self.event(wall, "fault", f"fault detected: {m.fault_type} (DoF {m.dof:.3f}{extra})", m.t)
        elif was and not m.detected:
            self.event(wall, "fault", "fault indication cleared", m.t)
        self.latest["fault"] = Latest(m, wall)
        rows = self.history["fault"].rows
        if m.dormant and rows and m.t <= rows[-1][0]:
            return  # a dormant detector re-publishes the latch moment: nothing new to chart
        self._append("fault", (m.t, m.dof, m.indicators.get("leak_lpm", math.nan),
                               m.indicators.get("bulk_modulus_mpa", math.nan)), wall)

    def on_actuator(self, m: ActuatorState, wall: float) -> None:
        prev = self.latest.get("actuator")
        p: ActuatorState | None = prev.message if prev is not None else None
        if m.tripped and (p is None or not p.tripped):
            self.event(wall, "trip", f"guard tripped: {m.reason}", m.t)
        elif p is not None and p.tripped and not m.tripped:
            # Unarmed: a disarm acknowledged the trip; the machine stays stopped until someone arms it.
            self.event(wall, "trip", "guard trip cleared (re-armed)" if m.armed
                       else "guard trip acknowledged by a disarm (arm to run again)", m.t)
        elif p is not None and m.armed != p.armed and not m.tripped:
            self.event(wall, "guard", "guard armed" if m.armed else f"guard disarmed: {m.reason}", m.t)
        self.latest["actuator"] = Latest(m, wall)

    def on_alive(self, service: str, alive: bool, wall: float) -> None:
        view = self.services.setdefault(service, ServiceView())
        if view.alive == alive and view.changed_wall:
            return
        known = view.changed_wall > 0.0
        view.alive, view.changed_wall = alive, wall
        if alive:
            self.event(wall, "service", f"{service} back" if known else f"{service} alive")
        else:
            self.event(wall, "service", f"{service} gone")

    def on_status(self, st: ServiceStatus, wall: float) -> None:
        if st.service == "hub" and not self.services.get(st.instance, ServiceView()).alive:
            # A secure hub answers status (its ACL fingerprint) but holds no liveliness token:
            # its answer is its sign of life, not a service gone.
            self.on_alive(st.instance, True, wall)
        view = self.services.setdefault(st.instance, ServiceView())
        view.status, view.status_wall = st, wall
        if st.service == "simulator":
            # Late commands per accepted command since the previous status reply.
            now = (st.counters.get("late_commands", 0), st.counters.get("guard_accepted", 0))
            if self._late_prev is not None and now[1] > self._late_prev[1]:
                self.late_rate = (now[0] - self._late_prev[0]) / (now[1] - self._late_prev[1])
            self._late_prev = now

    # -- outputs ----------------------------------------------------------------------------
    def rig_running(self, wall: float) -> bool:
        """Is anything of the rig there: an alive service or a fresh sample?"""
        fresh = any(wall - latest.wall <= self.stale_s for latest in self.latest.values())
        # Viewers (this one, other dashboards) and the hub are no part of the rig.
        return fresh or any(v.alive and name != self.own_instance
                            and not (v.status and v.status.service in ("dashboard", "hub"))
                            for name, v in self.services.items())

    def summary(self, wall: float) -> dict[str, Any]:
        """The newest value of every panel field (no history), JSON-able."""
        out: dict[str, Any] = {"running": self.rig_running(wall)}
        c = self.latest.get("control")
        if c is not None:
            m: ControlStatus = c.message
            out["control"] = {
                "t": m.t, "seq": m.seq, "source": m.source, "stale": wall - c.wall > self.stale_s,
                "mode": m.mode, "profile": m.profile, "reference": m.reference, "velocity": m.velocity,
                "u": m.u, "sol_y": m.sol_y, "sol_z": m.sol_z, "w_h": m.weights[0], "w_f": m.weights[1],
                "dof_set": m.dof_set, "latched": m.latched, "note": m.note,
            }
        s = self.latest.get("sensor")
        if s is not None:
            m2: SensorSample = s.message
            out["sensor"] = {"t": m2.t, "seq": m2.seq, "source": m2.source, "stale": wall - s.wall > self.stale_s,
                             "p_a": m2.p_a, "p_b": m2.p_b, "x": m2.x}
        f = self.latest.get("fault")
        if f is not None:
            m3: FaultStatus = f.message
            out["fault"] = {
                "t": m3.t, "seq": m3.seq, "source": m3.source, "stale": wall - f.wall > self.stale_s,
                "dof": m3.dof, "detected": m3.detected, "fault_type": m3.fault_type,
                "confidence": m3.confidence, "dormant": m3.dormant, "method": m3.method,
                "decidable": m3.decidable, "reason": m3.reason, "decidable_fraction": m3.decidable_fraction,
                "leak_lpm": _num(m3.indicators.get("leak_lpm", math.nan)),
                "bulk_modulus_mpa": _num(m3.indicators.get("bulk_modulus_mpa", math.nan)),
            }
        out["threshold_lpm"] = self.threshold_lpm
        a = self.latest.get("actuator")
        if a is not None:
            m4: ActuatorState = a.message
            out["guard"] = {"t": m4.t, "stale": wall - a.wall > self.stale_s, "armed": m4.armed,
                            "tripped": m4.tripped, "reason": m4.reason, "u": m4.u}
        out["late_rate"] = self.late_rate
        out["services"] = {
            name: {
                "alive": v.alive, "since_s": wall - v.changed_wall if v.changed_wall else None,
                "uptime_s": v.status.uptime_s if v.status else None,
                "version": v.status.package_version if v.status else None,
                "counters": dict(v.status.counters) if v.status else {},
            }
            for name, v in sorted(self.services.items())
        }
        out["ingest"] = dict(self.ingest)
        return out

    def frame(self, cursors: dict[str, int], wall: float, limit: int = 4000) -> tuple[dict[str, Any], dict[str, int]]:
        """A frame for one reader: new chart rows and events since its ``cursors``, plus the summary."""
        new: dict[str, int] = {}
        series = {}
        reset = []
        for name, hist in self.history.items():
            if cursors.get(f"{name}#epoch", 0) != hist.epoch:
                reset.append(name)
            cols, new[name] = hist.since(cursors.get(name, 0), limit)
            new[f"{name}#epoch"] = hist.epoch
            if cols[0]:
                series[name] = [[_num(v) for v in col] for col in cols]
        start = max(cursors.get("events", 0), self.events_first) - self.events_first
        new["events"] = self.events_first + len(self.events)
        return {"summary": self.summary(wall), "series": series, "events": self.events[start:],
                "reset": reset}, new
