"""Bad input gets a clear answer; the summary of `eha up` reads as a person reads it."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from eha.cli.main import app
from eha.cli.up import (
    OWN_PROCESS,
    _run_clock,
    cpu_line,
    cpu_snapshot,
    format_summary,
    late_commands_line,
    latency_line,
    missed_periods_line,
)

runner = CliRunner()


def _csv(path, t, **cols):
    names = ["t", *cols]
    rows = zip(t, *cols.values())
    path.write_text(",".join(names) + "\n" + "\n".join(",".join(map(str, r)) for r in rows) + "\n")
    return path


@pytest.fixture
def signal():
    rng = np.random.default_rng(3)
    return (np.cumsum(rng.normal(size=4000)) * 1e-3 + 2.0).tolist()


@pytest.mark.parametrize("cell", ["nan", "", "inf"])
def test_denoise_names_the_row_of_a_missing_or_non_finite_value(tmp_path, signal, cell):
    cells = [repr(v) for v in signal]
    cells[99] = cell  # data row 100 = line 101
    src = _csv(tmp_path / "in.csv", [k / 1000 for k in range(len(cells))], p_a=cells)
    result = runner.invoke(app, ["denoise", str(src), "-o", str(tmp_path / "out.csv")])
    assert result.exit_code == 2
    assert "line 101, column p_a: not a finite number" in result.output
    assert not (tmp_path / "out.csv").exists()


def test_denoise_npy_names_the_row(tmp_path, signal):
    x = np.array(signal)
    x[7] = np.nan
    np.save(tmp_path / "in.npy", x)
    result = runner.invoke(app, ["denoise", str(tmp_path / "in.npy"), "-o", str(tmp_path / "out.npy")])
    assert result.exit_code == 2 and "row 7, column 0" in result.output


def test_analyze_takes_a_1d_array_and_refuses_a_gap_naming_it(tmp_path, signal):
    np.save(tmp_path / "x.npy", np.array(signal))
    result = runner.invoke(app, ["analyze", str(tmp_path / "x.npy"), "-o", str(tmp_path / "o"), "--no-plots"])
    assert result.exit_code == 0, result.output
    assert "4000 samples" in result.output
    cells = [repr(v * 1e6) for v in signal]
    cells[10] = ""
    src = _csv(tmp_path / "gap.csv", [k / 1000 for k in range(4000)], p_b=cells)
    result = runner.invoke(app, ["analyze", str(src), "-o", str(tmp_path / "g"), "--no-plots"])
    assert result.exit_code == 2 and "line 12, column p_b" in result.output


def test_analyze_warns_about_another_rate_and_keeps_the_recordings_clock(tmp_path, signal):
    t = [3.5 + k / 100 for k in range(4000)]
    src = _csv(tmp_path / "r100.csv", t, p_b=[v * 1e6 for v in signal])
    result = runner.invoke(app, ["analyze", str(src), "-o", str(tmp_path / "o"), "--no-plots"])
    assert result.exit_code == 0, result.output
    assert "sampled at 100 Hz, the calibration at 1000 Hz" in result.output
    fractal = np.genfromtxt(tmp_path / "o" / "fractal.csv", delimiter=",", names=True)
    assert fractal["time"][0] == pytest.approx(3.5 + 1023 / 100)


def test_late_commands_never_exceed_the_commands_received():
    # The counts of the run: 560 late, 540 accepted, the rest refused after the trip.
    line = late_commands_line({"guard_accepted": 540, "commands_rejected": 300, "late_commands": 560})
    assert "560 of 840 received (66.67 %)" in line
    assert late_commands_line({}) is None


def test_summary_prints_integers_as_integers_and_one_clock():
    lines = format_summary({"samples": 90000.0, "duration_s": 90.0, "max_abs_u_V": 3.14159,
                            "p_b_MPa_min": 0.5, "p_b_MPa_max": 2.0, "latched_at_s": 53.6})
    assert lines[0].split() == ["samples", "90000"]
    assert "3.14 V" in lines[2] and "0.50 .. 2.00 MPa" in lines[3] and "53.60 s" in lines[4]
    assert _run_clock("leakage applied at t=34.532 s", 4.482) == (pytest.approx(30.05), "leakage applied")
    assert _run_clock("load 163 kg", 1.0) == (None, "load 163 kg")


def test_the_latency_line_gives_the_actuator_sides_percentiles_or_nothing():
    counters = {"latency_n": 89000, "latency_p50_us": 182, "latency_p99_us": 512, "latency_p999_us": 977}
    assert latency_line(counters).endswith("p50 182 us, p99 512 us, p99.9 977 us (wall clock, 89000 commands)")
    assert latency_line({}) is None and latency_line({"latency_n": 0}) is None


def test_periods_stepped_without_their_command_count_the_unanswered_samples_too():
    line = missed_periods_line({"armed_steps": 90000, "steps_without_command": 256, "late_commands": 24})
    assert "256 of 90000 (0.28 %)" in line
    assert missed_periods_line({}) is None


def test_the_cpu_line_gives_each_processs_share_of_a_core_over_the_run():
    before = {"simulator+controller": 10.0, "denoiser": 2.0, "gone": None, OWN_PROCESS: 1.0}
    after = {"simulator+controller": 46.0, "denoiser": 11.0, "gone": 5.0, OWN_PROCESS: 8.2}
    assert cpu_line(before, after, 90.0) == ("cpu (of one core)      simulator+controller 40.0 %, denoiser 10.0 %, "
                                             f"{OWN_PROCESS} 8.0 %")
    assert cpu_line({"x": None}, {"x": None}, 90.0) is None
    assert cpu_line(before, after, 0.0) is None


def test_a_cpu_snapshot_reads_a_running_child_and_this_process():
    import subprocess
    import sys

    # the child says when it has spent 0.3 s of CPU (however long a loaded machine takes), then idles
    spin = "import time\nt = time.process_time()\nwhile time.process_time() - t < 0.3: pass\nprint('spun', flush=True)\n" \
           "time.sleep(30)"
    child = subprocess.Popen([sys.executable, "-c", spin], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "spun"
        shot = cpu_snapshot({"busy": child})
        assert set(shot) == {"busy", OWN_PROCESS}
        assert shot["busy"] is None or shot["busy"] >= 0.25  # None off Linux (no /proc)
    finally:
        child.kill()
        child.wait()
        child.stdout.close()
