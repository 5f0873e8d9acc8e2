"""Per-hop timestamps of the control loop, recorded without disturbing it.

Each service on the loop path keeps a :class:`HopTrace`: a preallocated
table of ``time.perf_counter_ns()`` stamps, one row per sample ``seq``
(ring-indexed, ``capacity`` rows), one column per hop it sees. Marking a hop
is one array store, no allocation and no I/O; the table is written as
``.npz`` when the service closes. ``perf_counter`` is ``CLOCK_MONOTONIC`` on
Linux, shared by every process of the machine, so the tables of the
simulator and the controller join on ``seq`` into one breakdown
(``tools/bench/bench_zenoh_loop.py``).

The hops of one period, in order (``LOOP_HOPS``)::

    built        the actuator side has the sample in hand (before the message is built)
    published    the SensorSample is built and handed to publish()
    received     the controller got it: its transport callback (the payload), or, composed,
                 the intra-process hand-off (the object; eha.intraprocess)
    woken        the controller's loop thread took it from the mailbox
    decoded      the payload is a validated SensorSample (composed: nothing to decode)
    computed     the loop step returned
    commanded    the ActuatorCommand is built and handed to publish()
    answered     the actuator side got it (transport callback, or the hand-off)
    cmd_decoded  the command is a validated ActuatorCommand
    applied      the step that uses it began (the period's deadline)

``published`` and ``commanded`` are stamped before the message leaves: composed,
it reaches the other service before its Zenoh put (for the observers) is done.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

LOOP_HOPS = ("built", "published", "received", "woken", "decoded", "computed", "commanded", "answered", "cmd_decoded",
             "applied")


class HopTrace:
    """A ring of timestamp rows keyed by sample sequence number.

    Parameters
    ----------
    hops : tuple of str
        The hops this process marks (a subset of :data:`LOOP_HOPS`).
    capacity : int
        Rows kept; older sequence numbers are overwritten.
    """

    def __init__(self, hops: tuple[str, ...], capacity: int = 1 << 18) -> None:
        unknown = set(hops) - set(LOOP_HOPS)
        if unknown:
            raise ValueError(f"unknown hops {sorted(unknown)}; known: {', '.join(LOOP_HOPS)}")
        self.hops = tuple(hops)
        self.column = {name: i for i, name in enumerate(self.hops)}
        self.capacity = capacity
        self.stamps = np.zeros((capacity, len(self.hops)), dtype=np.int64)
        self.seqs = np.full(capacity, -1, dtype=np.int64)

    def mark(self, hop: str, seq: int, ns: int | None = None) -> None:
        """Stamp ``hop`` of sample ``seq`` (now, or at ``ns`` taken earlier)."""
        row = seq % self.capacity
        if self.seqs[row] != seq:
            self.seqs[row] = seq
            self.stamps[row] = 0
        self.stamps[row, self.column[hop]] = time.perf_counter_ns() if ns is None else ns

    def table(self) -> dict[str, np.ndarray]:
        """``{"seq": ..., hop: ns, ...}`` for every row in use, ordered by seq (0 = hop not seen)."""
        used = self.seqs >= 0
        order = np.argsort(self.seqs[used], kind="stable")
        out = {"seq": self.seqs[used][order]}
        for name, col in self.column.items():
            out[name] = self.stamps[used, col][order]
        return out

    def save(self, path: Path) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(path, **self.table())


def load_tables(paths: list[Path]) -> dict[str, np.ndarray]:
    """Join the tables of several processes on ``seq`` (only seqs present in all of them)."""
    tables = [dict(np.load(p)) for p in paths]
    common = tables[0]["seq"]
    for t in tables[1:]:
        common = np.intersect1d(common, t["seq"])
    out: dict[str, np.ndarray] = {"seq": common}
    for t in tables:
        index = np.searchsorted(t["seq"], common)
        for name, values in t.items():
            if name != "seq":
                out[name] = values[index]
    return out


def hop_breakdown(table: dict[str, np.ndarray], quantiles=(0.5, 0.99, 0.999)) -> list[tuple[str, int, list[float]]]:
    """Percentiles [µs] of each consecutive hop present in ``table``, plus the sensor->command total.

    Rows missing a hop (0) are left out of that hop's statistics: ``(label, n, [q...])``.
    """
    names = [h for h in LOOP_HOPS if h in table]
    rows = []

    def add(label: str, a: str, b: str) -> None:
        ok = (table[a] > 0) & (table[b] > 0)
        d = (table[b][ok] - table[a][ok]) / 1e3
        rows.append((label, int(ok.sum()), [float(np.quantile(d, q)) if d.size else float("nan") for q in quantiles]))

    for a, b in zip(names, names[1:]):
        add(f"{a} -> {b}", a, b)
    if "published" in table and "answered" in table:
        add("published -> answered (sensor->command)", "published", "answered")
    return rows
