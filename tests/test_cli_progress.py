"""Feedback on long work: `eha validate detection` and `eha analyze` draw their progress on stderr and leave
stdout to the results (issue 10, item 6)."""

from __future__ import annotations

import numpy as np
from typer.testing import CliRunner

from eha.cli.analyze_cmd import load_calibration
from eha.cli.main import app
from eha.detection import battery
from eha.detection.dof import degree_of_fault_trajectory

runner = CliRunner()  # click >= 8.2: result.stdout and result.stderr apart


def _fast_battery(monkeypatch):
    """The battery's bookkeeping without its simulations: every rig refused, every case without results."""
    monkeypatch.setattr(battery, "commission_rig", lambda plant: (None, f"rig {plant}: not simulated here"))
    monkeypatch.setattr(battery, "run_case", lambda spec, fractal_model=None, models=None: {})


def test_battery_reports_simulated_seconds_after_each_piece(monkeypatch):
    _fast_battery(monkeypatch)
    calls = []
    battery.run_battery(plants=2, hours=0.01, jobs=1, fractal_every=0, progress=lambda d, n: calls.append((d, n)))
    cases = battery.battery_cases(2, 0.01)
    total = 2 * len(battery.COMMISSION_CLASSES) * battery.COMMISSION_S + sum(c.duration for c in cases)
    assert len(calls) == 1 + 2 + len(cases)  # the start, a commissioning per rig, then every case
    assert calls[0] == (0.0, total)
    assert all(n == total for _, n in calls)
    done = [d for d, _ in calls]
    assert done == sorted(done) and done[-1] == total


def test_validate_detection_bar_on_stderr_report_on_stdout(monkeypatch):
    _fast_battery(monkeypatch)
    result = runner.invoke(app, ["validate", "detection", "--plants", "1", "--hours", "0.01"])
    assert result.exit_code == 0, result.output
    res, notes = battery.run_battery(1, 0.01, 1, 0)
    assert result.stdout == battery.report(res, notes, 1, 0.01) + "\n"
    assert "battery on 1 truth rig, simulated s" in result.stderr
    assert "simulated s" not in result.stdout


def test_analyze_bar_and_notes_on_stderr_result_line_on_stdout(tmp_path):
    x = np.cumsum(np.random.default_rng(3).normal(size=4000)) * 1e-3 + 2.0
    np.save(tmp_path / "x.npy", x)
    result = runner.invoke(app, ["analyze", str(tmp_path / "x.npy"), "-o", str(tmp_path / "o"), "--no-plots"])
    assert result.exit_code == 0, result.output
    tr = degree_of_fault_trajectory(x, 1e-3, load_calibration())
    detected = int((tr.ready & (tr.dof > load_calibration().detection_threshold)).sum())
    assert result.stdout.splitlines() == [
        f"0: 4000 samples at 1000 Hz, {(4000 - 1024) // 512 + 1} frames, {detected} of {int(tr.ready.sum())} "
        f"ready points detected -> {tmp_path / 'o'}"]
    label = result.stderr.index("analyze x.npy")
    assert label < result.stderr.index("one column, analysed as it is")  # the note after the bar's line
