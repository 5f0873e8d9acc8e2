"""Recorder service: writes chosen streams of a rig into a recording directory.

Idle by default (``eha up`` starts it with the others, and it records nothing
and subscribes nothing until asked): ``recorder/cmd/start`` {path, streams}
subscribes the streams and records them into ``path``: a new or empty
directory of CSV files (``format`` csv, :mod:`eha.recording`) or one
``.mcap`` file (``format`` mcap, :mod:`eha.recording_mcap`); ``recorder/cmd/stop`` unsubscribes,
writes what has arrived, closes the files and acknowledges the manifest's
counts. The setting ``path`` starts a recording at start-up instead (for
headless rigs); it is closed when the service stops.

Subscriber callbacks only append ``(stream, payload)`` to a backlog; a
writer thread decodes (counted, logged rejection of malformed payloads) and
writes every ``flush_interval_s``. If the backlog exceeds ``max_backlog``
messages, new ones are dropped and counted per stream (``dropped`` in the
manifest), never blocking the transport.
"""

from __future__ import annotations

import logging
import threading
import time
from collections import deque
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, field_validator

from eha import __version__
from eha.messages import STREAMS, Request
from eha.recordings import open_writer
from eha.service import Service, service_main
from eha.settings import ServiceSettings

log = logging.getLogger(__name__)

DEFAULT_STREAMS = ["sensor_raw", "sensor_denoised", "actuator_command", "actuator_state", "control_status",
                   "fault_dof", "sim_truth"]


def _check_streams(value: list[str]) -> list[str]:
    unknown = [s for s in value if s not in STREAMS]
    if unknown or not value:
        raise ValueError(f"streams must be a non-empty list of {', '.join(STREAMS)}; unknown: {unknown}")
    return list(dict.fromkeys(value))


class RecorderSettings(ServiceSettings):
    streams: list[str] = Field(default_factory=lambda: list(DEFAULT_STREAMS),
                               description="streams recorded by default (names of eha.keys.Keys attributes)")
    path: Path | None = Field(default=None, description="record into this directory from start-up (default: idle)")
    format: Literal["csv", "mcap"] = Field(default="csv", description="recording format unless a start asks")
    mcap_chunk_kib: int = Field(default=256, ge=16, le=65536,
                                description="MCAP chunk size [KiB uncompressed]: the most a crash loses")
    flush_interval_s: float = Field(default=0.5, gt=0, le=60, description="write and flush period [s]")
    max_backlog: int = Field(default=1_000_000, ge=1000, description="messages buffered for the writer")

    @field_validator("streams")
    @classmethod
    def _known_streams(cls, value: list[str]) -> list[str]:
        return _check_streams(value)


def _now() -> str:
    return datetime.now(timezone.utc).isoformat(timespec="milliseconds")


class _Recording:
    """A recording in progress: its subscribers, backlog and writer."""

    def __init__(self, writer: Any, streams: list[str]) -> None:
        self.writer = writer
        self.streams = streams
        self.backlog: deque[tuple[str, bytes]] = deque()
        self.subscribers: list[Any] = []
        # Backlog-full drops: incremented by the callbacks only, settled by the writer.
        self.overflow = dict.fromkeys(streams, 0)
        self.settled = dict.fromkeys(streams, 0)


class RecorderService(Service):
    """Records rig streams to CSV files with a manifest, or to an MCAP file."""

    name = "recorder"

    def __init__(self, settings: RecorderSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self._lock = threading.Lock()  # guards _rec and the writer
        self._rec: _Recording | None = None
        self._aborted: dict[str, Any] | None = None  # the last recording stopped by a write error
        self._wake = threading.Event()

    def setup(self) -> None:
        self.command("recorder", "start", self._cmd_start)
        self.command("recorder", "stop", self._cmd_stop)
        self.start_worker(self._write_loop, "writer")
        if self.cfg.path is not None:
            ok, message, _ = self._start(self.cfg.path, self.cfg.streams)
            if not ok:
                raise RuntimeError(message)

    # -- recording ---------------------------------------------------------------------
    def _start(self, path: Path, streams: list[str], fmt: str | None = None) -> tuple[bool, str, dict[str, Any]]:
        fmt = fmt or self.cfg.format
        options = {"chunk_size": self.cfg.mcap_chunk_kib * 1024} if fmt == "mcap" else {}
        with self._lock:
            if self._rec is not None:
                return False, f"already recording to {self._rec.writer.path}", {}
            keys = {name: getattr(self.keys, name) for name in streams}
            try:
                writer = open_writer(path.resolve(), fmt, self.keys.rig, keys, started=_now(),
                                     package_version=__version__, **options)
            except (OSError, ValueError) as exc:
                return False, f"cannot record to {path}: {exc}", {}
            rec = _Recording(writer, streams)
            limit = self.cfg.max_backlog
            for name in streams:
                rec.subscribers.append(self.session.declare_subscriber(keys[name], self._appender(rec, name, limit)))
            self._rec = rec
            self.count("recordings")
        log.info("%s: recording %s to %s", self.instance, ", ".join(streams), writer.path)
        return True, f"recording {len(streams)} streams to {writer.path}", {"path": str(writer.path),
                                                                            "streams": streams, "format": fmt}

    def _appender(self, rec: _Recording, name: str, limit: int):
        backlog, overflow = rec.backlog, rec.overflow

        key = rec.writer.manifest.streams[name].key

        def on_sample(sample: Any) -> None:
            if self.oversize(key, sample.payload):  # refused before it is copied into the backlog
                overflow[name] += 1
                return
            if len(backlog) >= limit:
                overflow[name] += 1
                return
            backlog.append((name, sample.payload.to_bytes()))  # deque.append is atomic under the GIL

        return on_sample

    def _drain(self, rec: _Recording) -> None:
        """Decode and write everything in the backlog (caller holds the lock)."""
        writer, backlog = rec.writer, rec.backlog
        done = 0
        while backlog:
            done += 1
            if done % 32 == 0:
                # Let the transport threads in: each callback needs the GIL, and a thread that
                # holds it runs on for the whole switch interval (5 ms) before handing it over.
                time.sleep(0)
            name, payload = backlog.popleft()
            key = writer.manifest.streams[name].key
            message = self.decoder.decode(key, STREAMS[name], payload)
            if message is None:
                writer.drop(name)
                continue
            writer.write(name, message)
        for name, n in rec.overflow.items():
            if n > rec.settled[name]:
                writer.drop(name, n - rec.settled[name])
                self.count(f"backlog_full:{name}", n - rec.settled[name])
                rec.settled[name] = n
        writer.flush()

    def _write_loop(self) -> None:
        while not self.stop_event.is_set():
            self._wake.wait(self.cfg.flush_interval_s)
            self._wake.clear()
            with self._lock:
                if self._rec is not None:
                    try:
                        self._drain(self._rec)
                    except OSError as exc:
                        self._abort(exc)
                    except Exception:
                        self.count("writer_error")
                        log.exception("%s: writing the recording failed", self.instance)

    def _abort(self, exc: OSError) -> None:
        """Stop the recording after a write error (caller holds the lock); the recorder is free again.

        Every complete row stays, the manifest counts exactly those and names the reason;
        ``recorder/cmd/stop`` then answers with that reason, ``eha status`` shows
        ``recording_aborted:<errno name>``.
        """
        rec, self._rec = self._rec, None
        for sub in rec.subscribers:
            try:
                sub.undeclare()
            except Exception:  # the session may be going down with us: the subscriber goes with it
                log.debug("undeclare failed", exc_info=True)
        rec.backlog.clear()
        import errno

        kind = errno.errorcode.get(exc.errno, "EIO") if exc.errno else "EIO"
        reason = f"{kind}: {exc.strerror or exc}"
        self.count(f"recording_aborted:{kind}")
        try:
            if hasattr(rec.writer, "abort"):
                manifest = rec.writer.abort(reason, ended=_now())
            else:  # MCAP: its reader ends a cut file at the last complete record
                rec.writer.close(ended=_now())
                manifest = rec.writer.manifest
            counts = {n: st.count for n, st in manifest.streams.items()}
        except OSError as again:
            counts = {}
            reason += f" (and the final manifest could not be written: {again})"
        self._aborted = {"path": str(rec.writer.path), "reason": reason, "counts": counts}
        log.error("%s: recording %s stopped: %s; kept %s", self.instance, rec.writer.path, reason, counts)

    def _stop(self) -> tuple[bool, str, dict[str, Any]]:
        with self._lock:
            rec = self._rec
            if rec is None:
                if self._aborted is not None:
                    aborted, self._aborted = self._aborted, None
                    return False, f"the recording to {aborted['path']} stopped: {aborted['reason']}", aborted
                return False, "not recording", {}
            for sub in rec.subscribers:
                sub.undeclare()
            self._drain(rec)
            manifest = rec.writer.close(ended=_now())
            self._rec = None
        counts = {n: s.count for n, s in manifest.streams.items()}
        dropped = {n: s.dropped for n, s in manifest.streams.items()}
        log.info("%s: recording %s closed: %s", self.instance, rec.writer.path, counts)
        return True, f"recorded {sum(counts.values())} messages to {rec.writer.path}", {
            "path": str(rec.writer.path), "counts": counts, "dropped": dropped}

    # -- commands ----------------------------------------------------------------------
    def _cmd_start(self, req: Request):
        path = req.args.get("path")
        if not isinstance(path, str) or not path:
            return self.ack(False, "start needs {path: directory to record into}")
        streams = req.args.get("streams", self.cfg.streams)
        try:
            streams = _check_streams(list(streams))
        except (TypeError, ValueError) as exc:
            return self.ack(False, str(exc))
        fmt = req.args.get("format", self.cfg.format)
        if fmt not in ("csv", "mcap"):
            return self.ack(False, f"format must be csv or mcap, not {fmt!r}")
        extra = set(req.args) - {"path", "streams", "format"}
        if extra:
            return self.ack(False, f"unknown arguments {sorted(extra)}; start takes path, streams and format")
        ok, message, state = self._start(Path(path), streams, fmt)
        return self.ack(ok, message, **state)

    def _cmd_stop(self, req: Request):
        ok, message, state = self._stop()
        return self.ack(ok, message, **state)

    def close(self) -> None:
        self.stop_event.set()
        self._wake.set()
        super().close()

    def safe_state(self) -> None:
        # A recording still open when the service stops is closed, not abandoned.
        if self._rec is not None:
            self._stop()


def main(argv: list[str] | None = None) -> int:
    return service_main(RecorderService, RecorderSettings, argv)
