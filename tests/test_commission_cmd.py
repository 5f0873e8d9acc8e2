"""``eha commission`` on recordings of a truth-model rig: the same model as the library's commissioning."""

from __future__ import annotations

import csv

import numpy as np
import pytest
from typer.testing import CliRunner

from eha.cli.main import app
from eha.detection.battery import COMMISSION_CLASSES, COMMISSION_SEED0, CaseSpec, commission_rig, simulate_case
from eha.detection.flow_balance import FlowBalanceModel
from eha.sim.closed_loop import T_PA_MEAS, T_PB_MEAS, T_SOL_Y, T_SOL_Z, T_U, T_X_MEAS

RIG = 3


def write_sensor_csv(path, tr, dt=1e-3):
    """What the recorder keeps of sensor/raw: each sample reports the command applied in the step before it."""
    n = tr.shape[0]
    applied = np.vstack([np.zeros((1, 3)), tr[:-1][:, [T_U, T_SOL_Y, T_SOL_Z]]])
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["seq", "t", "dt", "x", "p_a", "p_b", "applied_u", "applied_sol_y", "applied_sol_z"])
        for k in range(n):
            w.writerow([k, f"{k * dt:.3f}", dt, *(repr(float(tr[k, c])) for c in (T_X_MEAS, T_PA_MEAS, T_PB_MEAS)),
                        repr(float(applied[k, 0])), int(applied[k, 1] > 0.5), int(applied[k, 2] > 0.5)])


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    d = tmp_path_factory.mktemp("commissioning")
    paths = []
    for j, cls in enumerate(COMMISSION_CLASSES):
        tr, _ = simulate_case(CaseSpec(RIG, cls, j, "none", 0.0, 0.0, 80.0, COMMISSION_SEED0 + 10 * RIG + j))
        paths.append(d / f"{cls}.csv")
        write_sensor_csv(paths[-1], tr)
    return paths


def test_commission_writes_the_model_the_library_fits(recordings, tmp_path):
    out = tmp_path / "flow.json"
    res = CliRunner().invoke(app, ["commission", *map(str, recordings), "-o", str(out)])
    assert res.exit_code == 0, res.output
    assert "leak threshold" in res.output and "held out" in res.output
    assert "warning" not in res.output  # 0.21 L/min, below the default --max-threshold of 0.5
    model = FlowBalanceModel.model_validate_json(out.read_text())
    # rig 3's healthy runs identify no bulk-modulus band: the output says so, and what to record
    assert not model.beta_identified and "larger pressure swings" in res.output
    library, _ = commission_rig(RIG)
    # the same records but the one row each recording loses to the pairing of samples with commands
    for field in ("A_a", "A_b", "tau_m", "motor_zeta", "min_dp"):
        assert getattr(model.settings, field) == pytest.approx(getattr(library.settings, field), rel=2e-3), field
    assert model.threshold_lpm == pytest.approx(library.threshold_lpm, rel=0.05)


def test_commission_warns_when_the_threshold_is_above_what_the_user_needs(recordings, tmp_path):
    out = tmp_path / "flow.json"
    res = CliRunner().invoke(app, ["commission", *map(str, recordings), "-o", str(out), "--max-threshold", "0.1"])
    assert res.exit_code == 0, res.output
    model = FlowBalanceModel.model_validate_json(out.read_text())  # written anyway
    assert f"leak threshold {model.threshold_lpm:.3f} L/min is above --max-threshold 0.1" in res.output


def test_commission_refuses_recordings_without_the_applied_command(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("seq,dt,x,p_a,p_b\n0,0.001,0,1e6,1e6\n1,0.001,0,1e6,1e6\n")
    res = CliRunner().invoke(app, ["commission", str(bad), "-o", str(tmp_path / "m.json")])
    assert res.exit_code == 2 and "applied_u" in res.output


def test_commission_says_why_it_refuses(recordings, tmp_path):
    plate = tmp_path / "plate.json"
    plate.write_text('{"V_d": 8e-6, "K_m": 5.8}')
    # a few seconds only: no contiguous run long enough
    short = tmp_path / "short.csv"
    short.write_text("".join(recordings[0].read_text().splitlines(keepends=True)[:3000]))
    res = CliRunner().invoke(app, ["commission", str(short), "-o", str(tmp_path / "m.json"), "--plate", str(plate)])
    assert res.exit_code == 2 and "no contiguous run" in res.output
