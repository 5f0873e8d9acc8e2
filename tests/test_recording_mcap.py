"""MCAP recordings (eha.recording_mcap) and conversion between CSV, MCAP and NPZ (eha.recordings)."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import textwrap

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from mcap.exceptions import EndOfFile
from mcap.reader import make_reader
from mcap.records import Message
from mcap.stream_reader import StreamReader
from typer.testing import CliRunner

from eha.cli.main import app
from eha.messages import STREAMS, FaultStatus, SensorSample
from eha.recording_mcap import McapRecordingWriter, json_schema, read_mcap, read_mcap_manifest
from eha.cli.analyze_cmd import read_recording
from eha.recordings import PUBLISH_ORDER, convert, iter_messages, load_any, manifest_of
from test_recording import KEYS, T0, T1, assert_rows_equal, examples


def write_mcap(path, messages: dict[str, list], **options):
    w = McapRecordingWriter(path, "bench", {n: getattr(KEYS, n) for n in messages}, started=T0,
                            package_version="t", **options)
    for k in range(max(map(len, messages.values()))):
        for name, msgs in messages.items():
            if k < len(msgs):
                w.write(name, msgs[k])
    w.drop("sensor_raw", 2)
    return w.close(ended=T1)


def every_stream(n: int = 5) -> dict[str, list]:
    return {name: [examples(k)[name] for k in range(n)] for name in STREAMS}


def test_mcap_has_one_json_channel_per_stream_with_the_models_schemas(tmp_path):
    msgs = every_stream()
    manifest = write_mcap(tmp_path / "rec.mcap", msgs)
    with open(tmp_path / "rec.mcap", "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        assert summary is not None and summary.chunk_indexes, "indexed"
        assert {c.compression for c in summary.chunk_indexes} == {"zstd"}
        topics = {c.topic: c for c in summary.channels.values()}
        assert set(topics) == {'/' + getattr(KEYS, n) for n in STREAMS}
        for name, model in STREAMS.items():
            channel = topics['/' + getattr(KEYS, name)]
            schema = summary.schemas[channel.schema_id]
            assert (channel.message_encoding, schema.encoding, schema.name) == ("json", "jsonschema", model.SCHEMA)
            assert json.loads(schema.data) == json_schema(model)
            assert channel.metadata == {"stream": name}
        assert summary.statistics.message_count == 5 * len(STREAMS)
        # Messages are plain JSON with every field: what Foxglove plots.
        _, channel, message = next(reader.iter_messages(topics=['/' + KEYS.sensor_raw]))
        assert json.loads(message.data) == msgs["sensor_raw"][0].model_dump(by_alias=True, mode="json")
        assert message.log_time == 0 and message.sequence == 0
    assert manifest.streams["sensor_raw"].dropped == 2
    read = read_mcap_manifest(tmp_path / "rec.mcap")
    assert read.complete and read.ended == T1 and read.rig == "bench"
    assert read.streams == manifest.streams


def test_mcap_round_trip_and_json_schema_validates_the_messages(tmp_path):
    msgs = every_stream()
    write_mcap(tmp_path / "rec.mcap", msgs)
    got: dict[str, list] = {}
    for name, message in read_mcap(tmp_path / "rec.mcap"):
        got.setdefault(name, []).append(message)
    assert got == msgs


def test_conversions_are_lossless_mcap_csv_npz_mcap(tmp_path):
    msgs = every_stream(7)
    # indicators change keys: CSV segments, NaN for an absent key in the joined columns
    msgs["fault_dof"][3] = msgs["fault_dof"][3].model_copy(update={"indicators": {"other": -0.125}})
    write_mcap(tmp_path / "a.mcap", msgs)
    convert(tmp_path / "a.mcap", tmp_path / "b")
    convert(tmp_path / "b", tmp_path / "c.npz")
    convert(tmp_path / "c.npz", tmp_path / "d.mcap")
    convert(tmp_path / "d.mcap", tmp_path / "e")
    for rec in ("a.mcap", "b", "c.npz", "d.mcap", "e"):
        got: dict[str, list] = {}
        for name, message in iter_messages(tmp_path / rec):
            got.setdefault(name, []).append(message)
        assert got == msgs, rec
        manifest = manifest_of(tmp_path / rec)
        assert manifest.rig == "bench" and manifest.started == T0 and manifest.ended == T1
        assert {n: (s.count, s.dropped) for n, s in manifest.streams.items()} == {
            n: (7, 2 if n == "sensor_raw" else 0) for n in STREAMS}
    arrays = load_any(tmp_path / "c.npz")
    for name in STREAMS:
        assert_rows_equal(arrays[name], msgs[name])
    assert np.load(tmp_path / "c.npz")["sensor_raw"]["p_a"][1] == msgs["sensor_raw"][1].p_a


@settings(max_examples=25, deadline=None)
@given(st.lists(st.floats(allow_nan=False, allow_infinity=False), min_size=1, max_size=20))
def test_floats_survive_mcap_bit_for_bit(tmp_path_factory, values):
    path = tmp_path_factory.mktemp("f") / "rec.mcap"
    msgs = [SensorSample(source="s", seq=k, t=abs(v) % 1e6, p_a=v, p_b=-v, x=v / 3, dt=1e-3)
            for k, v in enumerate(values)]
    write_mcap(path, {"sensor_raw": msgs})
    assert [m for _, m in read_mcap(path)] == msgs


def test_iter_messages_merges_streams_in_time_order(tmp_path):
    a = [SensorSample(source="s", seq=k, t=k * 1e-3, p_a=1.0, p_b=1.0, x=0.0, dt=1e-3) for k in range(4)]
    f = [FaultStatus(source="f", seq=k, t=k * 2e-3 + 5e-4, dof=0.0, dof_sigma=0.0, dof_l=0.0, dof_4=0.0,
                     detected=False, window_t0=0.0, window_t1=0.0) for k in range(2)]
    write_mcap(tmp_path / "r.mcap", {"fault_dof": f, "sensor_raw": a})
    times = [m.t for _, m in iter_messages(tmp_path / "r.mcap")]
    assert times == sorted(times) and len(times) == 6
    assert [n for n, _ in iter_messages(tmp_path / "r.mcap", ["fault_dof"])] == ["fault_dof"] * 2


_KILLED_WRITER = textwrap.dedent("""
    import sys, time
    from eha.messages import SensorSample
    from eha.recording_mcap import McapRecordingWriter
    w = McapRecordingWriter(sys.argv[1], "bench", {"sensor_raw": "eha/bench/sensor/raw"},
                            started="2026-12-14T10:00:00+00:00", chunk_size=int(sys.argv[2]))
    for k in range(int(sys.argv[3])):
        w.write("sensor_raw", SensorSample(source="s", seq=k, t=k * 1e-3, p_a=5e5 + k, p_b=6e5, x=0.1, dt=1e-3))
    print("written", flush=True)
    time.sleep(60)  # killed here, with a chunk in progress
""")


def test_sigkill_leaves_a_readable_file_losing_at_most_the_chunk_in_progress(tmp_path):
    chunk, written = 64 * 1024, 5000
    path = tmp_path / "killed.mcap"
    proc = subprocess.Popen([sys.executable, "-c", _KILLED_WRITER, str(path), str(chunk), str(written)],
                            stdout=subprocess.PIPE, text=True, env=os.environ)
    try:
        assert proc.stdout.readline() == "written\n"
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)
    finally:
        proc.kill()
        proc.stdout.close()
    # The mcap package's own reader yields every record up to the cut, then reports the missing end.
    records = []
    with open(path, "rb") as fh, pytest.raises(EndOfFile):
        for record in StreamReader(fh).records:
            records.append(record)
    assert sum(isinstance(r, Message) for r in records) > 0
    got = [m for _, m in read_mcap(path)]
    assert [m.seq for m in got] == list(range(len(got)))  # a prefix, no holes
    # A message in a chunk: its JSON plus 35 bytes of record header and times; a chunk closes once
    # it holds more than chunk_size bytes, so the open chunk holds at most chunk_size // smallest + 1.
    smallest = 35 + min(len(m.model_dump_json(by_alias=True)) for m in got)
    lost = written - len(got)
    assert 0 < lost <= chunk // smallest + 1, lost
    manifest = read_mcap_manifest(path)
    assert not manifest.complete and manifest.streams["sensor_raw"].count == len(got)


def test_cli_record_export_and_info_of_mcap(tmp_path):
    write_mcap(tmp_path / "r.mcap", every_stream(3))
    runner = CliRunner()
    result = runner.invoke(app, ["record", "export", str(tmp_path / "r.mcap"), "-o", str(tmp_path / "r.npz")])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["record", "export", str(tmp_path / "r.npz"), "-o", str(tmp_path / "csv")])
    assert result.exit_code == 0, result.output
    result = runner.invoke(app, ["record", "info", str(tmp_path / "r.mcap")])
    assert result.exit_code == 0 and "sensor_raw" in result.output and "mcap" in result.output, result.output
    assert load_any(tmp_path / "csv")["sensor_raw"]["seq"].tolist() == [0, 1, 2]
    result = runner.invoke(app, ["record", "export", str(tmp_path / "r.mcap"), "-o", str(tmp_path / "csv")])
    assert result.exit_code == 2 and "exists" in result.output


def test_publish_order_covers_every_stream():
    assert sorted(PUBLISH_ORDER) == sorted(STREAMS)


def test_analyze_and_calibrate_read_a_recording_directly(tmp_path):
    rng = np.random.default_rng(3)
    n = 4096
    p_b = 2e6 + np.cumsum(rng.normal(0, 1e3, n))
    msgs = [SensorSample(source="sim", seq=k, t=k * 1e-3, p_a=1e6, p_b=float(p_b[k]), x=0.1, adc_a=k, dt=1e-3)
            for k in range(n)]
    write_mcap(tmp_path / "r.mcap", {"sensor_raw": msgs})
    convert(tmp_path / "r.mcap", tmp_path / "csv")
    cols = read_recording(tmp_path / "r.mcap")  # the reader of eha analyze and eha calibrate
    assert np.array_equal(cols["p_b"], p_b) and np.array_equal(cols["t"], np.arange(n) * 1e-3)
    csv_cols = read_recording(tmp_path / "csv")
    assert all(np.array_equal(v, csv_cols[k], equal_nan=True) for k, v in cols.items())
    outs = []
    for rec in ("r.mcap", "csv"):
        res = CliRunner().invoke(app, ["analyze", str(tmp_path / rec), "-o", str(tmp_path / f"o-{rec}"),
                                       "--no-plots"])
        assert res.exit_code == 0, res.output
        outs.append((tmp_path / f"o-{rec}" / "fractal.csv").read_text())
    assert outs[0] == outs[1] and len(outs[0].splitlines()) > 3
    empty = McapRecordingWriter(tmp_path / "e.mcap", "bench", {"fault_dof": KEYS.fault_dof}, started=T0)
    empty.close(ended=T1)
    res = CliRunner().invoke(app, ["analyze", str(tmp_path / "e.mcap"), "-o", str(tmp_path / "oe")])
    assert res.exit_code == 2 and "recorded: fault_dof" in res.output


def test_replay_pacing():
    import doctest

    import eha.replay

    assert doctest.testmod(eha.replay).failed == 0
    fast = eha.replay.Pacer(speed=None)
    assert [fast.delay(t, wall=0.0) for t in (0.0, 5.0, 10.0)] == [0.0, 0.0, 0.0]
    with pytest.raises(ValueError):
        eha.replay.Pacer(speed=0.0)
