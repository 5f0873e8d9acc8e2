"""Per-hop loop timestamps: ring rows keyed by seq, joined across processes, percentiles per hop."""

from __future__ import annotations

import numpy as np
import pytest

from eha.hops import HopTrace, hop_breakdown, load_tables


def test_marks_join_on_seq_and_give_each_hop_its_duration(tmp_path):
    sim = HopTrace(("built", "published", "answered"), capacity=8)
    ctrl = HopTrace(("received", "commanded"), capacity=8)
    for seq in range(20):  # more than the capacity: the ring keeps the newest 8
        base = 1_000_000 * seq
        sim.mark("built", seq, base)
        sim.mark("published", seq, base + 10_000)
        ctrl.mark("received", seq, base + 30_000)
        ctrl.mark("commanded", seq, base + 100_000)
        if seq != 15:  # one command never came back
            sim.mark("answered", seq, base + 130_000)
    sim.save(tmp_path / "simulator.npz")
    ctrl.save(tmp_path / "controller.npz")
    table = load_tables([tmp_path / "simulator.npz", tmp_path / "controller.npz"])
    assert list(table["seq"]) == list(range(12, 20))
    rows = {label: (n, q) for label, n, q in hop_breakdown(table, (0.5,))}
    assert rows["built -> published"] == (8, [10.0])
    assert rows["published -> received"] == (8, [20.0])
    assert rows["commanded -> answered"] == (7, [30.0])  # the missing answer is left out, not counted as 0
    assert rows["published -> answered (sensor->command)"] == (7, [120.0])


def test_unknown_hops_are_refused():
    with pytest.raises(ValueError, match="unknown hops"):
        HopTrace(("built", "teleported"))


def test_a_reused_row_forgets_the_older_seq():
    trace = HopTrace(("built", "published"), capacity=4)
    trace.mark("built", 1, 5)
    trace.mark("published", 1, 7)
    trace.mark("built", 5, 9)  # same row as seq 1
    table = trace.table()
    assert list(table["seq"]) == [5]
    assert table["built"][0] == 9 and table["published"][0] == 0
    assert np.all(table["published"] >= 0)
