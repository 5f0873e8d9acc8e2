"""Recordings in any of their formats: CSV directory, MCAP file, NPZ file.

- **CSV directory** (:mod:`eha.recording`): what the recorder writes by
  default; MATLAB, spreadsheets and pandas read it.
- **MCAP file** (:mod:`eha.recording_mcap`): ``--format mcap``; Foxglove,
  PlotJuggler and the ``mcap`` tools read it.
- **NPZ file**: ``numpy.load`` gives one structured array per stream (the
  CSV columns, see :func:`eha.recording.load_stream`) and ``__manifest__``,
  the manifest as JSON.

:func:`convert` goes between any two formats without loss: every message
reads back equal to the one recorded (floats bit for bit), with two
documented exceptions inherited from the column layout: a dict entry
(``FaultStatus.indicators``) whose value is NaN reads back as absent, because
a column missing from a CSV segment is NaN; and an optional string that is
empty (not absent) reads back as absent (one empty cell for both).
"""

from __future__ import annotations

import heapq
import math
import os
import typing
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from .messages import STREAMS, Sample
from .recording import (
    MANIFEST,
    Manifest,
    RecordingWriter,
    _columns,
    _DTYPES,
    _OMIT,
    _strip,
    flatten,
    load_recording,
    read_manifest,
)
from .recording_mcap import McapRecordingWriter, read_mcap, read_mcap_manifest

__all__ = ["Format", "convert", "detect_format", "iter_messages", "load_any", "manifest_of", "open_writer",
           "to_array", "unflatten"]

Format = Literal["csv", "mcap", "npz"]
NPZ_MANIFEST = "__manifest__"

#: Publication order within one sample period (simulator / io-bridge, then controller, detector).
PUBLISH_ORDER = ("actuator_state", "sensor_raw", "sim_truth", "joystick", "sensor_denoised", "actuator_command",
                 "control_status", "fault_dof")


def detect_format(path: os.PathLike | str) -> Format:
    """The format of an existing recording at ``path``."""
    p = Path(path)
    if p.is_dir():
        if not (p / MANIFEST).is_file():
            raise ValueError(f"{p} is a directory without {MANIFEST}: not a recording")
        return "csv"
    if p.suffix.lower() == ".mcap":
        return "mcap"
    if p.suffix.lower() == ".npz":
        return "npz"
    if not p.exists():
        raise FileNotFoundError(f"no recording at {p}")
    raise ValueError(f"{p}: a recording is a directory (CSV), a .mcap or a .npz file")


def target_format(path: os.PathLike | str) -> Format:
    """The format a new recording at ``path`` gets: by suffix, else a CSV directory."""
    suffix = Path(path).suffix.lower()
    return "mcap" if suffix == ".mcap" else "npz" if suffix == ".npz" else "csv"


def manifest_of(path: os.PathLike | str) -> Manifest:
    """The manifest of a recording in any format."""
    fmt = detect_format(path)
    if fmt == "csv":
        return read_manifest(path)
    if fmt == "mcap":
        return read_mcap_manifest(path)
    with np.load(path) as data:
        return Manifest.model_validate_json(str(data[NPZ_MANIFEST]))


def open_writer(path: os.PathLike | str, fmt: Literal["csv", "mcap"], rig: str, keys: dict[str, str],
                started: str, package_version: str = "", **options: Any):
    """A recording writer (CSV directory or MCAP file); both have write/drop/counts/flush/close."""
    if fmt == "mcap":
        return McapRecordingWriter(path, rig, keys, started, package_version, **options)
    if fmt == "csv":
        return RecordingWriter(path, rig, keys, started, package_version, **options)
    raise ValueError(f"unknown recording format {fmt!r}; csv or mcap")


# -- columns <-> messages ---------------------------------------------------------------------
def to_array(model: type[Sample], messages: list[Sample]) -> NDArray:
    """Messages of one stream as the structured array :func:`eha.recording.load_stream` gives."""
    cols = _columns(model, None)
    dict_keys: dict[str, dict[str, None]] = {}
    for attr, info in model.model_fields.items():
        if typing.get_origin(_strip(info.annotation)[0]) is dict:
            dict_keys[info.alias or attr] = {k: None for m in messages for k in getattr(m, attr)}
    kinds = {c.name: c.kind for c in cols}
    for name, keys in dict_keys.items():
        for k in keys:
            kinds[f"{name}.{k}"] = "float"
    rows = [flatten(m) for m in messages]
    fields = []
    for col, kind in kinds.items():
        if kind in ("str", "str?"):
            fields.append((col, f"U{max((len(r[col] or '') for r in rows), default=1) or 1}"))
        else:
            fields.append((col, _DTYPES[kind]))
    out = np.zeros(len(rows), dtype=fields)
    for col, kind in kinds.items():
        if kind in ("int?", "str?"):
            out[col] = [(np.nan if kind == "int?" else "") if r[col] is None else r[col] for r in rows]
        else:
            out[col] = [r.get(col, np.nan) for r in rows]
    return out


def _plan(model: type[Sample]) -> list[tuple[str, str, Any]]:
    plan = []
    for attr, info in model.model_fields.items():
        shown = info.alias or attr
        if shown in _OMIT:
            continue
        base, nullable = _strip(info.annotation)
        origin = typing.get_origin(base)
        kind = ("tuple" if origin is tuple else "dict" if origin is dict
                else ("str?" if base is str else "int?") if nullable else "scalar")
        plan.append((shown, kind, len(typing.get_args(base)) if origin is tuple else 0))
    return plan


def unflatten(model: type[Sample], table: NDArray) -> list[Sample]:
    """The messages of a structured array as :func:`to_array` / ``load_stream`` give it."""
    names = table.dtype.names or ()
    columns = {n: table[n].tolist() for n in names}  # Python scalars: int, float, bool, str
    plan = _plan(model)
    dict_cols = {shown: [(n, n[len(shown) + 1:]) for n in names if n.startswith(shown + ".")]
                 for shown, kind, _ in plan if kind == "dict"}
    out = []
    for i in range(len(table)):
        data: dict[str, Any] = {}
        for shown, kind, n in plan:
            if kind == "scalar":
                data[shown] = columns[shown][i]
            elif kind == "int?":
                v = columns[shown][i]
                data[shown] = None if isinstance(v, float) and math.isnan(v) else int(v)
            elif kind == "str?":
                data[shown] = columns[shown][i] or None
            elif kind == "tuple":
                data[shown] = tuple(columns[f"{shown}.{j}"][i] for j in range(n))
            else:
                data[shown] = {k: columns[c][i] for c, k in dict_cols[shown] if not math.isnan(columns[c][i])}
        out.append(model.model_validate(data))
    return out


# -- reading any format -------------------------------------------------------------------------
def load_any(path: os.PathLike | str, streams: Iterable[str] | None = None) -> dict[str, NDArray]:
    """Stream name -> structured array (the columns of :func:`eha.recording.load_stream`), any format."""
    wanted = None if streams is None else set(streams)
    fmt = detect_format(path)
    if fmt == "csv":
        data = load_recording(path)
    elif fmt == "npz":
        with np.load(path) as npz:
            data = {k: npz[k] for k in npz.files if k != NPZ_MANIFEST}
    else:
        manifest = read_mcap_manifest(path)
        grouped: dict[str, list[Sample]] = {name: [] for name in manifest.streams}
        for name, message in read_mcap(path, None if wanted is None else list(wanted)):
            grouped[name].append(message)
        data = {name: to_array(STREAMS[name], msgs) for name, msgs in grouped.items()
                if manifest.streams[name].schema_ == STREAMS[name].SCHEMA}
    return {k: v for k, v in data.items() if wanted is None or k in wanted}


def iter_messages(path: os.PathLike | str, streams: Iterable[str] | None = None,
                  ) -> Iterator[tuple[str, Sample]]:
    """(stream, message) of a recording in any format, merged in sample-time order.

    Within a stream the recorded order is kept; between streams, messages
    are ordered by ``t``, and messages of equal ``t`` in the order the rig
    publishes them within a sample period (:data:`PUBLISH_ORDER`: the
    actuator state of step ``k-1`` carries ``t_k`` and precedes sample ``k``;
    the command answering sample ``k`` carries ``t_k`` and follows it). The
    order of arrival at the recorder is not used: it depends on the
    transport's thread scheduling, the sample times do not.
    """
    wanted = None if streams is None else list(streams)
    if detect_format(path) == "mcap":
        grouped: dict[str, list[Sample]] = {}
        for name, message in read_mcap(path, wanted):
            grouped.setdefault(name, []).append(message)
    else:
        grouped = {name: unflatten(STREAMS[name], table) for name, table in load_any(path, wanted).items()
                   if name in STREAMS}
    rank = {name: i for i, name in enumerate(PUBLISH_ORDER)}
    runs = [[(m.t, rank[name], k, name, m) for k, m in enumerate(msgs)] for name, msgs in grouped.items()]
    for _, _, _, name, message in heapq.merge(*runs):
        yield name, message


# -- conversion -----------------------------------------------------------------------------------
def convert(src: os.PathLike | str, dst: os.PathLike | str) -> Manifest:
    """Convert a recording between formats (by the destination's suffix: ``.mcap``, ``.npz``, else CSV dir).

    Returns the manifest of the written recording. Counts, drops, rig, start
    and end are carried over; the destination must not exist (an empty
    directory is accepted for CSV).
    """
    source = manifest_of(src)
    fmt = target_format(dst)
    keys = {name: info.key for name, info in source.streams.items() if name in STREAMS}
    if fmt == "npz":
        if Path(dst).exists():
            raise FileExistsError(f"{dst} exists")
        arrays = load_any(src, keys)
        manifest = source.model_copy(deep=True)
        for name, info in manifest.streams.items():
            info.files = []
        np.savez_compressed(dst, **{NPZ_MANIFEST: np.array(manifest.model_dump_json(by_alias=True))}, **arrays)
        return manifest
    writer = open_writer(dst, fmt, source.rig, keys, source.started, source.package_version)
    for name, message in iter_messages(src, keys):
        writer.write(name, message)
    for name, info in source.streams.items():
        if name in keys and info.dropped:
            writer.drop(name, info.dropped)
    return writer.close(ended=source.ended or source.started)
