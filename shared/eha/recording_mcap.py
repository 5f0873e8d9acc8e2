"""MCAP recordings: one ``.mcap`` file, one channel per stream, JSON messages with JSON Schemas.

The same streams as a CSV recording directory (:mod:`eha.recording`), in the
container format that Foxglove, PlotJuggler and the ``mcap`` CLI read [1]_:

- one **channel per stream**, its topic the Zenoh key expression with a
  leading slash (``/eha/<rig>/sensor/raw``, :func:`topic`: Foxglove's message
  paths, ``/eha/sim/sensor/raw.p_a``, need it), its metadata the stream name;
- one **schema per message model**, encoding ``jsonschema``, generated from
  the pydantic model (``model_json_schema``), named by the model's schema
  name (``sensor.sample``);
- message encoding **JSON**: each message is the model's
  ``model_dump_json`` (every field, ``schema`` and ``version`` included).
  Why JSON rather than the bus's msgpack: Foxglove decodes ``json`` +
  ``jsonschema`` channels natively, with field names for its plots, and
  without a custom decoder; the size overhead is removed by chunk
  compression (zstd), and pydantic-core's float output is shortest
  round-trip, so reading gives back the bits that were sent;
- ``log_time`` = ``publish_time`` = the sample time ``t`` in nanoseconds
  (the source's clock), ``sequence`` = ``seq`` (modulo 2**32), so a viewer's
  time axis is the rig's;
- **chunked** (``chunk_size`` uncompressed bytes, default 256 KiB) and
  **compressed** (zstd, which the ``mcap`` package installs),
  **indexed** (chunk and message indexes and statistics in the summary
  written by :meth:`McapRecordingWriter.close`);
- the manifest in two metadata records: ``eha.recording`` (rig, start,
  package version, streams) at the start and ``eha.recording.end`` (end,
  counts, drops) on close.

Crash safety: every chunk reaches the operating system when it is
complete, and :meth:`McapRecordingWriter.flush` (the recorder calls it every
``flush_interval_s``) completes the chunk in progress. A recorder killed by
SIGKILL therefore leaves a valid MCAP prefix without summary: at most the
chunk in progress is lost, i.e. at most ``chunk_size`` bytes of messages and
at most one flush interval. :func:`read_mcap` reads such a file linearly and
stops at the cut (the ``mcap`` package's ``StreamReader`` yields every
complete record before raising ``EndOfFile``).

References
----------
.. [1] MCAP file format specification, https://mcap.dev/spec
"""

from __future__ import annotations

import json
import os
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from mcap.exceptions import EndOfFile, McapError
from mcap.records import Channel, Message, Metadata, Schema
from mcap.stream_reader import StreamReader
from mcap.writer import CompressionType, Writer

from .messages import STREAMS, Sample
from .recording import Manifest, StreamInfo

__all__ = ["DEFAULT_CHUNK_SIZE", "topic", "McapRecordingWriter", "json_schema", "read_mcap",
           "read_mcap_manifest"]

DEFAULT_CHUNK_SIZE = 256 * 1024
META_START = "eha.recording"
META_END = "eha.recording.end"


def topic(key: str) -> str:
    """The Foxglove / MCAP topic of a key expression (the MCAP file and the live bridge use the same)."""
    return "/" + key


def json_schema(model: type[Sample]) -> dict[str, Any]:
    """JSON Schema of a stream's messages as serialised (field names by alias, so ``schema`` not ``schema_``)."""
    schema = model.model_json_schema(by_alias=True, mode="serialization")
    schema["$id"] = f"eha:{model.SCHEMA}"
    return schema


class _Unbuffered:
    """A file whose every write goes to the OS at once, so a finished chunk survives SIGKILL.

    (The ``mcap`` writer wraps a raw ``FileIO`` in a ``BufferedWriter``; this
    plain object is passed through as is.)
    """

    def __init__(self, path: Path) -> None:
        self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o644)
        self._pos = 0

    def write(self, data: bytes) -> int:
        view = memoryview(data)
        while view:
            n = os.write(self._fd, view)
            view = view[n:]
            self._pos += n
        return len(data)

    def tell(self) -> int:
        return self._pos

    def flush(self) -> None:
        """Nothing buffered here; :meth:`sync` reaches the disk."""

    def sync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        os.close(self._fd)


class McapRecordingWriter:
    """Write messages of several streams into a new ``.mcap`` file.

    The interface is that of :class:`eha.recording.RecordingWriter` (``write``,
    ``drop``, ``counts``, ``flush``, ``close``, ``path``, ``manifest``), so the
    recorder holds either.

    Parameters
    ----------
    path : path-like
        File to create (must not exist); ``.mcap`` is appended if missing.
    rig, keys, started, package_version
        As for :class:`eha.recording.RecordingWriter`.
    chunk_size : int
        Uncompressed bytes per chunk: the most a crash can lose.
    """

    def __init__(self, path: os.PathLike | str, rig: str, keys: dict[str, str], started: str,
                 package_version: str = "", chunk_size: int = DEFAULT_CHUNK_SIZE) -> None:
        path = Path(path)
        self.path = path if path.suffix == ".mcap" else path.with_name(path.name + ".mcap")
        unknown = sorted(set(keys) - set(STREAMS))
        if unknown:
            raise ValueError(f"unknown streams {unknown}; known: {', '.join(STREAMS)}")
        if self.path.exists():
            raise FileExistsError(f"{self.path} exists")
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.manifest = Manifest(rig=rig, package_version=package_version, started=started)
        self._file = _Unbuffered(self.path)
        self._mcap = Writer(self._file, chunk_size=chunk_size, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library=f"eha-ftc {package_version}".strip())
        self._channels: dict[str, int] = {}
        self._counts = dict.fromkeys(keys, 0)
        self._first: dict[str, tuple[int, float]] = {}
        self._last: dict[str, tuple[int, float]] = {}
        schemas: dict[str, int] = {}
        for name, key in keys.items():
            model = STREAMS[name]
            if model.SCHEMA not in schemas:
                schemas[model.SCHEMA] = self._mcap.register_schema(
                    name=model.SCHEMA, encoding="jsonschema", data=json.dumps(json_schema(model)).encode())
            self._channels[name] = self._mcap.register_channel(
                topic=topic(key), message_encoding="json", schema_id=schemas[model.SCHEMA], metadata={"stream": name})
            self.manifest.streams[name] = StreamInfo(key=key, schema=model.SCHEMA,
                                                     version=model.model_fields["version"].default)
        self._mcap.add_metadata(META_START, {
            "rig": rig, "started": started, "package_version": package_version,
            "format_version": str(self.manifest.format_version),
            "streams": json.dumps({n: s.model_dump(by_alias=True, include={"key", "schema_", "version"})
                                   for n, s in self.manifest.streams.items()})})
        self._mcap.flush()

    def write(self, name: str, message: Sample) -> None:
        """Append one message (of the stream's model) to stream ``name``."""
        ns = max(0, round(message.t * 1e9))
        self._mcap.add_message(self._channels[name], log_time=ns, publish_time=ns,
                               data=message.__pydantic_serializer__.to_json(message, by_alias=True),
                               sequence=message.seq & 0xFFFFFFFF)
        self._counts[name] += 1
        if name not in self._first:
            self._first[name] = (message.seq, message.t)
        self._last[name] = (message.seq, message.t)

    def drop(self, name: str, n: int = 1) -> None:
        """Count messages of ``name`` that were received but could not be written."""
        self.manifest.streams[name].dropped += n

    def counts(self) -> dict[str, int]:
        return dict(self._counts)

    def _sync(self) -> None:
        for name, info in self.manifest.streams.items():
            info.count = self._counts[name]
            if name in self._first:
                (info.first_seq, info.first_t), (info.last_seq, info.last_t) = self._first[name], self._last[name]

    def flush(self) -> None:
        """Complete the chunk in progress and hand it to the OS (bounds what a crash loses)."""
        self._mcap.flush()
        self._sync()

    def close(self, ended: str) -> Manifest:
        """Write the end metadata, the indexes and the summary; close the file."""
        self._sync()
        self.manifest.ended = ended
        self.manifest.complete = True
        self._mcap.flush()
        self._mcap.add_metadata(META_END, {
            "ended": ended,
            "streams": json.dumps({n: s.model_dump(include={"count", "dropped", "first_seq", "last_seq",
                                                            "first_t", "last_t"})
                                   for n, s in self.manifest.streams.items()})})
        self._mcap.finish()
        self._file.sync()
        self._file.close()
        return self.manifest


def _records(fh: BinaryIO) -> Iterator[Any]:
    """Every complete record of an MCAP stream; a file cut by a crash ends at its last complete record."""
    try:
        yield from StreamReader(fh).records
    except EndOfFile:
        return


def read_mcap(path: os.PathLike | str, streams: list[str] | None = None,
              ) -> Iterator[tuple[str, Sample]]:
    """(stream name, validated message) of an MCAP recording in file order.

    Channels of an unknown model are skipped; ``streams`` restricts the
    streams read. A message that does not validate raises ``ValueError``
    (a recording is not a network: corruption is an error, not a drop).
    """
    channels: dict[int, tuple[str, type[Sample]]] = {}
    schemas: dict[int, str] = {}
    by_schema = {model.SCHEMA: model for model in STREAMS.values()}
    with open(path, "rb") as fh:
        for record in _records(fh):
            if isinstance(record, Message):
                target = channels.get(record.channel_id)
                if target is not None:
                    name, model = target
                    try:
                        yield name, model.model_validate_json(record.data)
                    except ValueError as exc:
                        raise ValueError(f"{path}: a {name} message does not validate: {exc}") from exc
            elif isinstance(record, Schema):
                schemas[record.id] = record.name
            elif isinstance(record, Channel):
                name = record.metadata.get("stream", "")
                model = STREAMS.get(name) or by_schema.get(schemas.get(record.schema_id, ""))
                if model is not None and (streams is None or name in streams) and record.message_encoding == "json":
                    channels[record.id] = (name, model)


def read_mcap_manifest(path: os.PathLike | str) -> Manifest:
    """The manifest of an MCAP recording; counts are recounted from the file if it was not closed."""
    start: dict[str, str] | None = None
    end: dict[str, str] | None = None
    counts: dict[int, int] = {}
    topics: dict[int, str] = {}
    with open(path, "rb") as fh:
        for record in _records(fh):
            if isinstance(record, Message):
                counts[record.channel_id] = counts.get(record.channel_id, 0) + 1
            elif isinstance(record, Channel):
                topics[record.id] = record.metadata.get("stream", record.topic)
            elif isinstance(record, Metadata):
                if record.name == META_START:
                    start = record.metadata
                elif record.name == META_END:
                    end = record.metadata
    if start is None:
        raise McapError(f"{path}: no {META_START!r} metadata; not an eha recording")
    manifest = Manifest(rig=start["rig"], started=start["started"], package_version=start.get("package_version", ""),
                        format_version=int(start.get("format_version", 1)))
    for name, info in json.loads(start["streams"]).items():
        manifest.streams[name] = StreamInfo.model_validate(info)
    if end is not None:
        manifest.ended, manifest.complete = end["ended"], True
        for name, info in json.loads(end["streams"]).items():
            for field, value in info.items():
                setattr(manifest.streams[name], field, value)
    else:
        for channel, name in topics.items():
            if name in manifest.streams:
                manifest.streams[name].count = counts.get(channel, 0)
    return manifest
