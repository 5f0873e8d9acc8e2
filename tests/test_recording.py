"""Recording directories (eha.recording): CSV per stream, manifest, loading and export."""

from __future__ import annotations

import csv
import doctest
import json

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

import eha.recording
from eha.cli.main import app
from eha.keys import Keys
from eha.messages import (
    STREAMS,
    ActuatorCommand,
    ActuatorState,
    ControlStatus,
    DenoisedSample,
    FaultStatus,
    JoystickSample,
    SCHEMA_VERSION,
    PlantTruth,
    SensorSample,
)
from eha.recording import (
    MANIFEST,
    RecordingWriter,
    export_stream,
    flatten,
    load_recording,
    load_stream,
    read_manifest,
)

KEYS = Keys("bench")
T0, T1 = "2026-12-14T10:00:00+00:00", "2026-12-14T10:00:05+00:00"


def examples(k: int) -> dict:
    """One message of every stream, sample k."""
    t = k * 1e-3
    return {
        "sensor_raw": SensorSample(source="sim", seq=k, t=t, p_a=5.5e5 + k, p_b=6e5 - k / 3, x=0.1 + k * 1e-7,
                                   adc_a=100 + k, adc_b=None if k % 2 else 7, encoder=-k, dt=1e-3),
        "sensor_denoised": DenoisedSample(source="sim", seq=k, t=t, p_a=1.0 / 3, p_b=2e6, x=0.1, velocity=-0.05,
                                          acceleration=1e-300, jerk=-1e300, delay=96),
        "actuator_command": ActuatorCommand(source="ctl", seq=k, t=t, u=-6.4, sol_y=bool(k % 2),
                                            reply_to=None if k == 0 else k - 1, nonce="n0nce" if k % 2 else None),
        "actuator_state": ActuatorState(source="sim", seq=k, t=t, u=0.0, sol_y=False, sol_z=True, armed=True,
                                        tripped=False, reason='no command, "late"\nfor 50 ms' if k == 1 else ""),
        "control_status": ControlStatus(source="ctl", seq=k, t=t, mode="ftc", profile="dig-and-dump",
                                        reference=0.05, velocity=0.049, error=0.001, weights=(0.3, 0.7), u=4.0,
                                        sol_y=True, sol_z=False, p_a=1e6, p_b=2e6, x=0.12, latched=k > 1),
        "joystick": JoystickSample(source="js", seq=k, t=t, value=-1.0),
        "fault_dof": FaultStatus(source="fd", seq=k, t=t, dof=0.8, dof_sigma=0.1, dof_l=0.2, dof_4=0.5,
                                 indicators={"sigma_a": 1.5, "l_b": 2.5}, detected=True,
                                 fault_type="internal_leakage", confidence=0.9, window_t0=t - 0.5, window_t1=t),
        "sim_truth": PlantTruth(source="sim", seq=k, t=t, x=0.1, v=0.0, p_a=5.5e5, p_b=5.5e5, omega=0.0,
                                leakage_coeff=0.0, leakage_flow=0.0, bulk_modulus=689e6, load_mass=367.0),
    }


def record(path, messages: dict[str, list]) -> eha.recording.Manifest:
    w = RecordingWriter(path, "bench", {n: getattr(KEYS, n) for n in messages}, started=T0, package_version="t")
    for name, msgs in messages.items():
        for m in msgs:
            w.write(name, m)
    return w.close(ended=T1)


def assert_rows_equal(table, msgs) -> None:
    assert len(table) == len(msgs)
    for row, msg in zip(table, msgs):
        for col, value in flatten(msg).items():
            got = row[col]
            if value is None:
                assert got == "" if isinstance(got, str) else np.isnan(got), col  # absent: empty / NaN
            elif isinstance(value, float):
                assert float(got) == value  # exact: repr round trip
            else:
                assert got == value, col


def test_round_trip_of_every_stream(tmp_path):
    msgs = {name: [examples(k)[name] for k in range(5)] for name in STREAMS}
    manifest = record(tmp_path / "rec", msgs)
    rec = load_recording(tmp_path / "rec")
    assert set(rec) == set(STREAMS)
    for name, sent in msgs.items():
        assert_rows_equal(rec[name], sent)
        info = manifest.streams[name]
        assert info.count == 5 and (info.first_seq, info.last_seq) == (0, 4) and info.last_t == 4e-3
        assert info.schema_ == STREAMS[name].SCHEMA and info.key == getattr(KEYS, name)
    assert rec["sensor_raw"].dtype["seq"] == np.int64 and rec["sensor_raw"].dtype["adc_b"] == np.float64
    assert rec["actuator_state"]["reason"][1] == 'no command, "late"\nfor 50 ms'
    assert rec["control_status"]["weights.1"].tolist() == [0.7] * 5


def test_manifest_is_json_with_counts_and_versions(tmp_path):
    record(tmp_path / "rec", {"sensor_raw": [examples(k)["sensor_raw"] for k in range(3)]})
    data = json.loads((tmp_path / "rec" / MANIFEST).read_text())
    assert data["format"] == "eha-recording" and data["rig"] == "bench" and data["complete"] is True
    assert data["started"] == T0 and data["ended"] == T1
    raw = data["streams"]["sensor_raw"]
    assert raw["schema"] == "sensor.sample" and raw["version"] == SCHEMA_VERSION and raw["count"] == 3
    assert raw["files"][0]["file"] == "sensor_raw.csv"
    assert read_manifest(tmp_path / "rec").dropped == 0


def test_csv_is_readable_without_this_package(tmp_path):
    record(tmp_path / "rec", {"sensor_raw": [examples(k)["sensor_raw"] for k in range(3)]})
    with open(tmp_path / "rec" / "sensor_raw.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert list(rows[0]) == ["source", "seq", "t", "p_a", "p_b", "x", "adc_a", "adc_b", "encoder", "dt", "applied_u",
                            "applied_sol_y", "applied_sol_z", "applied_reply_to", "armed", "tripped"]
    assert rows[1]["adc_b"] == "" and rows[2]["adc_b"] == "7" and float(rows[2]["p_b"]) == 6e5 - 2 / 3


def test_changed_dict_keys_start_a_new_segment(tmp_path):
    base = [examples(k)["fault_dof"] for k in range(4)]
    more = base[2].model_copy(update={"indicators": {"sigma_a": 1.0, "l_b": 2.0, "d4_max": 9.0}})
    fewer = base[3].model_copy(update={"indicators": {}})
    msgs = base[:2] + [more, fewer]
    manifest = record(tmp_path / "rec", {"fault_dof": msgs})
    files = manifest.streams["fault_dof"].files
    assert [f.file for f in files] == ["fault_dof.csv", "fault_dof.1.csv", "fault_dof.2.csv"]
    assert [f.count for f in files] == [2, 1, 1]
    table = load_stream(tmp_path / "rec", "fault_dof")
    assert table["seq"].tolist() == [0, 1, 2, 3]
    np.testing.assert_array_equal(table["indicators.d4_max"], [np.nan, np.nan, 9.0, np.nan])
    np.testing.assert_array_equal(table["indicators.sigma_a"], [1.5, 1.5, 1.0, np.nan])


def test_a_line_cut_by_a_crash_is_dropped(tmp_path):
    record(tmp_path / "rec", {"sensor_raw": [examples(k)["sensor_raw"] for k in range(4)]})
    path = tmp_path / "rec" / "sensor_raw.csv"
    text = path.read_text()
    path.write_text(text[:-7])  # the last row lost its end, its p_b would read wrong
    table = load_stream(tmp_path / "rec", "sensor_raw")
    assert table["seq"].tolist() == [0, 1, 2]


def test_writer_refuses_to_overwrite_and_unknown_streams(tmp_path):
    (tmp_path / "full").mkdir()
    (tmp_path / "full" / "x").write_text("keep me")
    with pytest.raises(FileExistsError):
        RecordingWriter(tmp_path / "full", "bench", {"sensor_raw": KEYS.sensor_raw}, started=T0)
    with pytest.raises(ValueError, match="unknown streams"):
        RecordingWriter(tmp_path / "new", "bench", {"sensor/raw": KEYS.sensor_raw}, started=T0)
    (tmp_path / "empty").mkdir()
    RecordingWriter(tmp_path / "empty", "bench", {"sensor_raw": KEYS.sensor_raw}, started=T0)
    m = read_manifest(tmp_path / "empty")
    assert not m.complete and m.ended is None and m.streams["sensor_raw"].count == 0
    empty = load_stream(tmp_path / "empty", "sensor_raw")
    assert len(empty) == 0 and empty.dtype.names[:3] == ("source", "seq", "t")
    assert empty["seq"].dtype == np.int64
    with pytest.raises(KeyError, match="no stream"):
        load_stream(tmp_path / "empty", "fault_dof")


def test_flush_keeps_the_manifest_current_while_recording(tmp_path):
    w = RecordingWriter(tmp_path / "rec", "bench", {"sensor_raw": KEYS.sensor_raw}, started=T0)
    for k in range(3):
        w.write("sensor_raw", examples(k)["sensor_raw"])
    w.drop("sensor_raw", 2)
    w.flush()
    m = read_manifest(tmp_path / "rec")
    assert m.streams["sensor_raw"].count == 3 and m.dropped == 2 and not m.complete
    assert len(load_stream(tmp_path / "rec", "sensor_raw")) == 3
    assert w.close(ended=T1).complete and read_manifest(tmp_path / "rec").complete


@settings(max_examples=40, deadline=None)
@given(
    values=st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=20),
    text=st.text(st.characters(blacklist_categories=("Cs",), blacklist_characters="\x00"), max_size=30),
)
def test_floats_and_strings_round_trip_exactly(tmp_path_factory, values, text):
    path = tmp_path_factory.mktemp("rec")
    msgs = [ActuatorState(source="sim", seq=k, t=v, u=-v, sol_y=False, sol_z=False, armed=False, tripped=True,
                          reason=text) for k, v in enumerate(values)]
    record(path, {"actuator_state": msgs})
    assert_rows_equal(load_stream(path, "actuator_state"), msgs)


@pytest.mark.parametrize("suffix", [".csv", ".npy"])
def test_export_is_what_eha_denoise_reads(tmp_path, suffix):
    rng = np.random.default_rng(0)
    n = 600
    clean = 2e6 + 5e5 * np.sin(2 * np.pi * 2 * np.arange(n) * 1e-3)
    noisy = clean + 2e5 * rng.standard_normal(n)
    msgs = [SensorSample(source="sim", seq=k, t=k * 1e-3, p_a=noisy[k], p_b=1e6, x=0.1, dt=1e-3) for k in range(n)]
    record(tmp_path / "rec", {"sensor_raw": msgs})
    out = tmp_path / f"raw{suffix}"
    names = export_stream(tmp_path / "rec", "sensor_raw", out, columns=["p_a", "p_b"])
    assert names == ["t", "p_a", "p_b"]
    den = tmp_path / f"den{suffix}"
    args = [str(out), "-o", str(den)] + (["--column", "1", "--column", "2"] if suffix == ".npy" else [])
    result = CliRunner().invoke(app, ["denoise", *args])
    assert result.exit_code == 0, result.output
    if suffix == ".csv":
        with open(den, newline="") as fh:
            rows = list(csv.DictReader(fh))
        t = np.array([float(r["t"]) for r in rows])
        p_a = np.array([float(r["p_a"]) for r in rows])
    else:
        table = np.load(den)
        t, p_a = table[:, 0], table[:, 1]
    np.testing.assert_array_equal(t, np.arange(n) * 1e-3)  # the time column is not denoised
    assert np.std(p_a - clean) < 0.6 * np.std(noisy - clean)


def test_export_default_columns_and_refusals(tmp_path):
    record(tmp_path / "rec", {"control_status": [examples(k)["control_status"] for k in range(3)]})
    names = export_stream(tmp_path / "rec", "control_status", tmp_path / "st.npy")
    assert names[0] == "t" and "seq" not in names and "mode" not in names and "weights.0" in names
    assert np.load(tmp_path / "st.npy").shape == (3, len(names))
    with pytest.raises(ValueError, match="not numeric"):
        export_stream(tmp_path / "rec", "control_status", tmp_path / "x.csv", columns=["mode"])
    with pytest.raises(ValueError, match=".csv or .npy"):
        export_stream(tmp_path / "rec", "control_status", tmp_path / "x.txt")


def test_docstring_examples():
    assert doctest.testmod(eha.recording).failed == 0


def test_cli_info_and_export(tmp_path):
    record(tmp_path / "rec", {"sensor_raw": [examples(k)["sensor_raw"] for k in range(4)]})
    runner = CliRunner()
    info = runner.invoke(app, ["record", "info", str(tmp_path / "rec")])
    assert info.exit_code == 0, info.output
    assert "complete" in info.output and "sensor_raw" in info.output and "4 rows" in info.output
    out = tmp_path / "raw.csv"
    exported = runner.invoke(app, ["record", "export", str(tmp_path / "rec"), "sensor_raw", "-o", str(out),
                                   "-c", "p_a", "-c", "x"])
    assert exported.exit_code == 0, exported.output
    assert out.read_text().splitlines()[0] == "t,p_a,x"
    bad = runner.invoke(app, ["record", "export", str(tmp_path / "rec"), "nope", "-o", str(out)])
    assert bad.exit_code == 2
    assert runner.invoke(app, ["record", "info", str(tmp_path / "missing")]).exit_code == 2
