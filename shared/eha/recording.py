"""Recording directories: one CSV file per stream plus a JSON manifest.

Layout of a recording directory::

    manifest.json        what was recorded: rig, streams, schema versions, start/end, counts, drops
    sensor_raw.csv       one file per stream, named by its attribute of :class:`eha.keys.Keys`
    fault_dof.csv
    fault_dof.1.csv      a further segment, only if a stream's columns changed (see below)

Each CSV (RFC 4180: UTF-8, CRLF line ends) has a header row and one row per message: the message's fields in
model order without ``schema`` and ``version`` (those are in the manifest),
a tuple field as ``name.0``, ``name.1``, a dict field (``FaultStatus.indicators``)
as one ``name.<key>`` column per key. Values: floats in shortest round-trip
form (``repr``, so reading gives the bits that were sent), booleans ``1``/``0``,
an absent optional value as an empty cell, strings CSV-quoted where needed
(an optional string, ``ActuatorCommand.nonce``, reads back absent for an
empty cell: its empty string and its absence are one cell).
Should a dict field bring other keys than the current segment's header, a new
segment file starts with the new header; :func:`load_recording` joins the
segments (a column missing from a segment reads as NaN).

Why CSV: the users are fluid-power labs whose tools (MATLAB ``readtable``,
spreadsheets, pandas, ``eha denoise``) read it without this package; appending
line by line keeps a recording usable after a crash (a line without its final
newline is the only possible damage, and the loader drops it); and ``repr``
floats are lossless. The cost (about 3x the size of binary, a few
microseconds per row to write) is affordable at the 1 kHz of these streams.

References
----------
.. [1] RFC 4180, "Common Format and MIME Type for Comma-Separated Values (CSV) Files".
"""

from __future__ import annotations

import csv
import io
import json
import os
import types
import typing
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from .messages import STREAMS, Sample

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "MANIFEST",
    "Column",
    "Manifest",
    "RecordingWriter",
    "StreamInfo",
    "export_stream",
    "flatten",
    "load_recording",
    "load_stream",
    "read_manifest",
]

FORMAT = "eha-recording"
FORMAT_VERSION = 1
MANIFEST = "manifest.json"

Kind = Literal["float", "int", "int?", "bool", "str", "str?"]

#: numpy dtype of each column kind on loading ("int?" is float so that absent values can be NaN).
_DTYPES: dict[str, Any] = {"float": np.float64, "int": np.int64, "int?": np.float64, "bool": np.bool_}

_OMIT = ("schema", "version")


class Column(BaseModel):
    """One CSV column: its header name and value kind."""

    model_config = ConfigDict(extra="forbid")

    name: str
    kind: Kind


class StreamFile(BaseModel):
    """One CSV segment of a stream."""

    model_config = ConfigDict(extra="forbid")

    file: str
    columns: list[Column]
    count: int = 0


class StreamInfo(BaseModel):
    """What was recorded of one stream."""

    model_config = ConfigDict(extra="forbid", populate_by_name=True)

    key: str = Field(description="Zenoh key expression subscribed")
    schema_: str = Field(alias="schema", description="message schema name")
    version: int = Field(description="message schema version")
    files: list[StreamFile] = Field(default_factory=list)
    count: int = Field(0, description="messages written")
    dropped: int = Field(0, description="messages received but not written (malformed, backlog full)")
    first_seq: int | None = None
    last_seq: int | None = None
    first_t: float | None = None
    last_t: float | None = None


class Manifest(BaseModel):
    """Contents of ``manifest.json``."""

    model_config = ConfigDict(extra="forbid")

    format: Literal["eha-recording"] = FORMAT
    format_version: int = FORMAT_VERSION
    rig: str
    package_version: str = ""
    started: str = Field(description="wall-clock start, ISO 8601 UTC")
    ended: str | None = Field(None, description="wall-clock end; None while recording (or after a crash)")
    complete: bool = Field(False, description="True once the recorder closed the files")
    aborted: str | None = Field(None, description="why the recording stopped early (disk full, I/O error); "
                                                  "the files then hold every complete row, as counted here")
    streams: dict[str, StreamInfo] = Field(default_factory=dict)

    @property
    def dropped(self) -> int:
        return sum(s.dropped for s in self.streams.values())


# -- flattening ------------------------------------------------------------------------
def _strip(annotation: Any) -> tuple[Any, bool]:
    """(base annotation, nullable) with Annotated and Optional removed."""
    nullable = False
    while True:
        origin = typing.get_origin(annotation)
        if origin is typing.Annotated:
            annotation = typing.get_args(annotation)[0]
        elif origin in (typing.Union, types.UnionType):
            args = [a for a in typing.get_args(annotation) if a is not type(None)]
            nullable = nullable or len(args) < len(typing.get_args(annotation))
            if len(args) != 1:
                raise TypeError(f"cannot record a union of {args}")
            annotation = args[0]
        else:
            return annotation, nullable


def _scalar_kind(annotation: Any) -> str:
    base, nullable = _strip(annotation)
    if typing.get_origin(base) is Literal:
        base = type(typing.get_args(base)[0])
    kinds = {bool: "bool", int: "int", float: "float", str: "str"}
    if base not in kinds:
        raise TypeError(f"cannot record a field of type {base!r}")
    kind = kinds[base]
    if nullable:
        if kind not in ("int", "str"):
            raise TypeError(f"cannot record an optional {kind}")
        return kind + "?"
    return kind


def _columns(model: type[Sample], message: Sample | None) -> list[Column]:
    """Header of ``model``: static fields, tuple elements and the dict keys of ``message`` (none if None)."""
    cols = []
    for name, info in model.model_fields.items():
        shown = info.alias or name
        if shown in _OMIT:
            continue
        base, _ = _strip(info.annotation)
        origin = typing.get_origin(base)
        if origin is tuple:
            cols += [Column(name=f"{shown}.{i}", kind=_scalar_kind(a)) for i, a in enumerate(typing.get_args(base))]
        elif origin is dict:
            kind = _scalar_kind(typing.get_args(base)[1])
            cols += [Column(name=f"{shown}.{k}", kind=kind) for k in (getattr(message, name) if message else ())]
        else:
            cols.append(Column(name=shown, kind=_scalar_kind(info.annotation)))
    return cols


def flatten(message: Sample) -> dict[str, Any]:
    """Column name -> value of one message, as written to its CSV row.

    Examples
    --------
    >>> from eha.messages import ControlStatus
    >>> st = ControlStatus(source="c", seq=1, t=0.5, mode="ftc", reference=0.05, velocity=0.04, error=0.01,
    ...                    weights=(0.25, 0.75), u=2.0, sol_y=True, sol_z=False, p_a=1e6, p_b=2e6, x=0.1)
    >>> row = flatten(st)
    >>> row["weights.0"], row["weights.1"], row["mode"], "schema" in row
    (0.25, 0.75, 'ftc', False)
    """
    row: dict[str, Any] = {}
    for name, value in message.model_dump(by_alias=True, mode="python").items():
        if name in _OMIT:
            continue
        if isinstance(value, tuple | list):
            row.update({f"{name}.{i}": v for i, v in enumerate(value)})
        elif isinstance(value, dict):
            row.update({f"{name}.{k}": v for k, v in value.items()})
        else:
            row[name] = value
    return row


# -- writing --------------------------------------------------------------------------------
_FORMAT = {
    "float": repr,
    "int": str,
    "str": str,
    "bool": lambda v: "1" if v else "0",
    "int?": lambda v: "" if v is None else str(v),
    "str?": lambda v: "" if v is None else str(v),
}


_SCALAR, _TUPLE, _DICT = range(3)


class _StreamWriter:
    """CSV rows of one stream; the per-row path avoids pydantic and dict building (it runs at 1 kHz)."""

    def __init__(self, root: Path, name: str, model: type[Sample], info: StreamInfo) -> None:
        self.root, self.name, self.model, self.info = root, name, model, info
        self._fh = None
        self._csv = None
        self.count = 0
        self.first: tuple[int, float] | None = None
        self.last: tuple[int, float] | None = None
        # One step per field, in model order (the order of _columns): scalar, tuple or dict.
        self._plan: list[tuple[int, str, Any]] = []
        self._dicts: list[str] = []
        for attr, field in model.model_fields.items():
            if (field.alias or attr) in _OMIT:
                continue
            base, _ = _strip(field.annotation)
            origin = typing.get_origin(base)
            if origin is tuple:
                self._plan.append((_TUPLE, attr, [_FORMAT[_scalar_kind(a)] for a in typing.get_args(base)]))
            elif origin is dict:
                self._plan.append((_DICT, attr, _FORMAT[_scalar_kind(typing.get_args(base)[1])]))
                self._dicts.append(attr)
            else:
                self._plan.append((_SCALAR, attr, _FORMAT[_scalar_kind(field.annotation)]))
        self._keys: list[tuple[str, ...]] = []

    def _open_segment(self, message: Sample, keys: list[tuple[str, ...]]) -> None:
        if self._fh is not None:
            self._fh.close()
        self._sync()
        n = len(self.info.files)
        file = f"{self.name}.csv" if n == 0 else f"{self.name}.{n}.csv"
        cols = _columns(self.model, message)
        self.info.files.append(StreamFile(file=file, columns=cols))
        self._segment_start = self.count
        self._keys = keys
        # RFC 4180 line ends: the csv module then quotes any field holding "\r" or "\n"
        # (with a bare "\n" terminator a lone "\r" in a string would be written unquoted).
        self._fh = open(self.root / file, "w", newline="", encoding="utf-8")
        self._csv = csv.writer(self._fh, lineterminator="\r\n")
        self._csv.writerow([c.name for c in cols])

    def write(self, message: Sample) -> None:
        # Column order is that of _columns: model fields in order, tuples and dicts expanded in place.
        keys = [tuple(getattr(message, a)) for a in self._dicts]
        if self._fh is None or keys != self._keys:
            self._open_segment(message, keys)
        row: list[str] = []
        for step, attr, fmt in self._plan:
            value = getattr(message, attr)
            if step == _SCALAR:
                row.append(fmt(value))
            elif step == _TUPLE:
                row.extend(f(v) for f, v in zip(fmt, value))
            else:
                row.extend(map(fmt, value.values()))
        self._csv.writerow(row)
        self.count += 1
        if self.first is None:
            self.first = (message.seq, message.t)
        self.last = (message.seq, message.t)

    def _sync(self) -> None:
        """Copy the running counts into the manifest's StreamInfo."""
        info = self.info
        if info.files:
            info.files[-1].count = self.count - self._segment_start
        info.count = self.count
        if self.first is not None:
            (info.first_seq, info.first_t), (info.last_seq, info.last_t) = self.first, self.last

    def flush(self) -> None:
        if self._fh is not None:
            self._fh.flush()
        self._sync()

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None
        self._sync()

    def abort(self) -> int:
        """Close after a write error: cut every file to its last complete row, count what is there.

        Returns the number of messages counted as written that did not reach the files.
        """
        if self._fh is not None:
            try:
                self._fh.close()  # flushes what it can; the descriptor is released even if that fails
            except OSError:
                pass
            self._fh = None
        self._sync()
        written = 0
        last_row: list[str] | None = None
        header: list[str] = []
        for seg in self.info.files:
            file = self.root / seg.file
            if not file.exists():
                seg.count = 0
                continue
            with open(file, "rb") as fh:
                data = fh.read()
            keep = data.rfind(b"\n") + 1
            if keep < len(data):
                with open(file, "r+b") as fh:
                    fh.truncate(keep)
            head, rows = _read_rows(file)
            seg.count = len(rows)
            written += len(rows)
            if rows:
                header, last_row = head, rows[-1]
        lost = self.count - written
        self.count = self.info.count = written
        if last_row is not None and "seq" in header and "t" in header:
            self.last = (int(last_row[header.index("seq")]), float(last_row[header.index("t")]))
            self.info.last_seq, self.info.last_t = self.last
        elif written == 0:
            self.first = self.last = None
            self.info.first_seq = self.info.first_t = self.info.last_seq = self.info.last_t = None
        self.info.dropped += lost
        return lost


#: Space kept free for the final manifest: released when the recording ends, also on a full disk.
RESERVE = ".eha-reserve"
RESERVE_BYTES = 64 * 1024


class RecordingWriter:
    """Write messages of several streams into a new recording directory.

    Parameters
    ----------
    path : path-like
        Directory to create (it may exist if empty).
    rig : str
        Rig name, for the manifest.
    keys : dict
        Stream name (a key of :data:`eha.messages.STREAMS`) -> key expression.
    started : str
        Wall-clock start time (ISO 8601), passed in by the caller.
    package_version : str
        Version of the recording software.

    Notes
    -----
    The manifest is written on creation, on every :meth:`flush` and on
    :meth:`close` (which sets ``complete``), so a crashed recorder leaves a
    manifest that is at most one flush behind the CSV files. On a write error
    (disk full) :meth:`abort` cuts the files to their complete rows and writes a
    manifest that counts exactly those, in the space reserved for it at creation.
    """

    def __init__(self, path: os.PathLike | str, rig: str, keys: dict[str, str], started: str,
                 package_version: str = "") -> None:
        self.path = Path(path)
        unknown = sorted(set(keys) - set(STREAMS))
        if unknown:
            raise ValueError(f"unknown streams {unknown}; known: {', '.join(STREAMS)}")
        if self.path.exists() and (not self.path.is_dir() or any(self.path.iterdir())):
            raise FileExistsError(f"{self.path} exists and is not an empty directory")
        self.path.mkdir(parents=True, exist_ok=True)
        self.manifest = Manifest(rig=rig, package_version=package_version, started=started)
        self._streams: dict[str, _StreamWriter] = {}
        for name, key in keys.items():
            model = STREAMS[name]
            info = StreamInfo(key=key, schema=model.SCHEMA, version=model.model_fields["version"].default)
            self.manifest.streams[name] = info
            self._streams[name] = _StreamWriter(self.path, name, model, info)
        (self.path / RESERVE).write_bytes(bytes(RESERVE_BYTES))
        self._write_manifest()

    def write(self, name: str, message: Sample) -> None:
        """Append one message (of the stream's model) to stream ``name``."""
        self._streams[name].write(message)

    def drop(self, name: str, n: int = 1) -> None:
        """Count messages of ``name`` that were received but could not be written."""
        self.manifest.streams[name].dropped += n

    def counts(self) -> dict[str, int]:
        return {name: stream.count for name, stream in self._streams.items()}

    def flush(self) -> None:
        """Push buffered rows to the files and refresh the manifest."""
        for stream in self._streams.values():
            stream.flush()
        self._write_manifest()

    def close(self, ended: str) -> Manifest:
        """Close the files, write the final manifest and return it."""
        for stream in self._streams.values():
            stream.close()
        (self.path / RESERVE).unlink(missing_ok=True)
        self.manifest.ended = ended
        self.manifest.complete = True
        self._write_manifest()
        return self.manifest

    def abort(self, reason: str, ended: str) -> Manifest:
        """End the recording after a write error: the manifest then matches the complete rows on disk."""
        for stream in self._streams.values():
            stream.abort()
        (self.path / RESERVE).unlink(missing_ok=True)
        self.manifest.ended = ended
        self.manifest.complete = True
        self.manifest.aborted = reason
        self._write_manifest()
        return self.manifest

    def _write_manifest(self) -> None:
        tmp = self.path / (MANIFEST + ".tmp")
        tmp.write_text(self.manifest.model_dump_json(indent=2, by_alias=True) + "\n", encoding="utf-8")
        tmp.replace(self.path / MANIFEST)  # atomic: a reader never sees half a manifest


# -- reading ------------------------------------------------------------------------------------
def read_manifest(path: os.PathLike | str) -> Manifest:
    """The manifest of the recording directory ``path``."""
    text = (Path(path) / MANIFEST).read_text(encoding="utf-8")
    return Manifest.model_validate(json.loads(text))


def _read_rows(file: Path) -> tuple[list[str], list[list[str]]]:
    with open(file, newline="", encoding="utf-8") as fh:
        text = fh.read()
    if text and not text.endswith("\n"):
        text = text[: text.rfind("\n") + 1]  # a crash cut the last line: drop it
    rows = list(csv.reader(io.StringIO(text, newline="")))
    if not rows:
        return [], []
    return rows[0], rows[1:]


def _convert(cells: list[str], kind: str) -> NDArray:
    if kind in ("str", "str?"):
        return np.array(cells, dtype=f"U{max(1, max(map(len, cells), default=1))}")
    if kind == "bool":
        return np.array([c == "1" for c in cells], dtype=np.bool_)
    if kind == "int?":
        return np.array([float(c) if c else np.nan for c in cells], dtype=np.float64)
    return np.array(cells, dtype=_DTYPES[kind]) if cells else np.empty(0, dtype=_DTYPES[kind])


def load_stream(path: os.PathLike | str, name: str, manifest: Manifest | None = None) -> NDArray:
    """One stream of a recording as a structured array (one field per CSV column).

    Column kinds map to ``float64`` (float, and optional int with NaN for
    absent values), ``int64``, ``bool`` and fixed-width unicode (str). Segments
    are concatenated in order; a column absent from a segment is NaN there.
    A stream with no rows has the message's fields (without dict keys).
    """
    root = Path(path)
    manifest = manifest or read_manifest(root)
    if name not in manifest.streams:
        raise KeyError(f"no stream {name!r} in {root}; recorded: {', '.join(manifest.streams)}")
    info = manifest.streams[name]
    kinds: dict[str, str] = {}
    for seg in info.files:
        for col in seg.columns:
            kinds.setdefault(col.name, col.kind)
    model = STREAMS.get(name)
    if not info.files and model is not None and model.SCHEMA == info.schema_:
        # Nothing was recorded: still give the message's fields (no dict keys are known).
        kinds = {col.name: col.kind for col in _columns(model, None)}
    parts: list[dict[str, NDArray]] = []
    for seg in info.files:
        header, rows = _read_rows(root / seg.file)
        if header != [c.name for c in seg.columns]:
            raise ValueError(f"{root / seg.file}: header {header} does not match the manifest")
        rows = [r for r in rows if len(r) == len(header)]
        parts.append({c.name: _convert([r[j] for r in rows], c.kind) for j, c in enumerate(seg.columns)})
    sizes = [len(next(iter(p.values()), [])) for p in parts]
    n = sum(sizes)
    fields = []
    for col, kind in kinds.items():
        if kind in ("str", "str?"):
            width = max((p[col].dtype.itemsize // 4 for p in parts if col in p), default=1)
            fields.append((col, f"U{width}"))
        else:
            fields.append((col, _DTYPES[kind]))
    out = np.zeros(n, dtype=fields)
    for col, kind in kinds.items():
        if any(col not in p for p in parts) and kind != "float":
            raise ValueError(f"stream {name!r}: column {col!r} of kind {kind} is missing from a segment")
    start = 0
    for part, size in zip(parts, sizes):
        for col in kinds:
            out[col][start:start + size] = part[col] if col in part else np.nan
        start += size
    return out


def load_recording(path: os.PathLike | str) -> dict[str, NDArray]:
    """Every stream of a recording: stream name -> structured array (see :func:`load_stream`).

    Examples
    --------
    >>> import tempfile
    >>> from eha.messages import SensorSample
    >>> d = tempfile.mkdtemp()
    >>> w = RecordingWriter(d, "sim", {"sensor_raw": "eha/sim/sensor/raw"}, started="2026-01-01T00:00:00Z")
    >>> for k in range(3):
    ...     w.write("sensor_raw", SensorSample(source="sim", seq=k, t=k * 1e-3, p_a=5.5e5, p_b=5.5e5,
    ...                                        x=0.1, dt=1e-3))
    >>> _ = w.close(ended="2026-01-01T00:00:01Z")
    >>> rec = load_recording(d)
    >>> rec["sensor_raw"]["seq"].tolist(), float(rec["sensor_raw"]["t"][2]), rec["sensor_raw"]["adc_a"][0]
    ([0, 1, 2], 0.002, np.float64(nan))
    """
    manifest = read_manifest(path)
    return {name: load_stream(path, name, manifest) for name in manifest.streams}


def export_stream(path: os.PathLike | str, name: str, output: os.PathLike | str,
                  columns: list[str] | None = None) -> list[str]:
    """Write one stream in the layout ``eha denoise`` reads: time column ``t`` first, then numbers.

    Parameters
    ----------
    path : path-like
        Recording directory.
    name : str
        Stream name, e.g. ``"sensor_raw"``.
    output : path-like
        ``.csv`` (header ``t,<columns>``; ``eha denoise`` skips ``t`` by name) or
        ``.npy`` (float array ``(n, 1 + len(columns))``, column 0 = ``t``; pass
        ``--column 1 --column 2 ...`` to ``eha denoise``).
    columns : list of str, optional
        Numeric columns to export; default every float column except ``t``.

    Returns
    -------
    list of str
        The exported column names, ``t`` first.
    """
    data = load_stream(path, name)
    kinds = {c.name: c.kind for f in read_manifest(path).streams[name].files for c in f.columns}
    if columns is None:
        columns = [c for c, k in kinds.items() if k == "float" and c != "t"]
    bad = [c for c in columns if kinds.get(c) in (None, "str", "str?") or c == "t"]
    if bad:
        raise ValueError(f"not numeric signal columns of {name!r}: {bad}; numeric: "
                         f"{[c for c, k in kinds.items() if k != 'str' and c != 't']}")
    names = ["t", *columns]
    table = np.column_stack([data[c].astype(np.float64) for c in names]) if len(data) else np.empty((0, len(names)))
    out = Path(output)
    suffix = out.suffix.lower()
    if suffix == ".npy":
        np.save(out, table)
    elif suffix == ".csv":
        with open(out, "w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh, lineterminator="\n")
            writer.writerow(names)
            writer.writerows([[repr(float(v)) for v in row] for row in table])
    else:
        raise ValueError(f"output must be .csv or .npy, got {out.suffix!r}")
    return names
