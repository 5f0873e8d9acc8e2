"""A write error (disk full) ends a CSV recording with every complete row and a manifest that counts them."""

from __future__ import annotations

import csv
import errno

import pytest

from eha.messages import SensorSample
from eha.recording import RESERVE, RecordingWriter, load_recording, read_manifest


def sample(k: int) -> SensorSample:
    return SensorSample(source="sim", seq=k, t=k * 1e-3, p_a=5.5e5, p_b=5.5e5, x=0.1, dt=1e-3)


class FullDisk:
    """A file that accepts ``room`` bytes, writes part of the next chunk, then fails with ENOSPC."""

    def __init__(self, fh, room: int) -> None:
        self._fh, self._room = fh, room

    def write(self, text: str) -> int:
        if len(text) > self._room:
            self._fh.write(text[: self._room])  # half a row reaches the disk
            self._fh.flush()
            self._room = 0
            raise OSError(errno.ENOSPC, "No space left on device")
        self._room -= len(text)
        return self._fh.write(text)

    def __getattr__(self, name):
        return getattr(self._fh, name)


def test_abort_keeps_complete_rows_and_a_matching_manifest(tmp_path):
    w = RecordingWriter(tmp_path / "r", "sim", {"sensor_raw": "eha/sim/sensor/raw"}, started="s")
    assert (tmp_path / "r" / RESERVE).stat().st_size > 0
    for k in range(10):
        w.write("sensor_raw", sample(k))
    w.flush()
    stream = w._streams["sensor_raw"]
    stream._fh.flush()
    stream._fh = FullDisk(stream._fh, room=250)
    stream._csv = csv.writer(stream._fh, lineterminator="\r\n")
    accepted = 10
    with pytest.raises(OSError):
        for k in range(10, 100):
            w.write("sensor_raw", sample(k))
            accepted += 1
            w.flush()
    manifest = w.abort("ENOSPC: No space left on device", ended="e")
    text = (tmp_path / "r" / "sensor_raw.csv").read_bytes()
    assert text.endswith(b"\r\n")  # no row cut in the middle
    rows = load_recording(tmp_path / "r")["sensor_raw"]
    assert manifest.aborted.startswith("ENOSPC") and manifest.complete
    assert read_manifest(tmp_path / "r").streams["sensor_raw"].count == rows.size > 10
    info = manifest.streams["sensor_raw"]
    assert info.last_seq == int(rows["seq"][-1]) and info.files[0].count == rows.size
    assert info.count + info.dropped == accepted  # what did not reach the disk is counted as dropped
    assert list(rows["seq"]) == list(range(rows.size))
    assert not (tmp_path / "r" / RESERVE).exists()


def test_close_releases_the_reserve(tmp_path):
    w = RecordingWriter(tmp_path / "r", "sim", {"sensor_raw": "eha/sim/sensor/raw"}, started="s")
    w.write("sensor_raw", sample(0))
    assert w.close(ended="e").aborted is None
    assert sorted(p.name for p in (tmp_path / "r").iterdir()) == ["manifest.json", "sensor_raw.csv"]
