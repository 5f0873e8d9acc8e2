"""Fault-detector service: Degree of Fault on ``fault/dof``.

Two methods, selected by the setting ``method``:

``flow_balance`` (default)
    The volumetric balance of the closed chamber
    (:mod:`eha.detection.flow_balance`): subscribes ``sensor/block``
    (:class:`~eha.messages.SensorBlock`, the actuator side's samples in blocks;
    with ``feed = "sample"``, ``sensor/raw`` one :class:`~eha.messages.SensorSample`
    at a time); every sample carries the command the
    actuator side applied, after hold, clamp and trip. It pairs every sample
    with the command applied over its period (reported by the next sample)
    and publishes one :class:`~eha.messages.FaultStatus` per completed block
    (every 0.5 s), see :mod:`eha.services.fault_detector.flow`.
``fractal``
    The fractal/wavelet DoF of thesis chapter 4: subscribes ``sensor/denoised``
    (:class:`~eha.messages.DenoisedSample`, the denoiser's output; default) or
    the raw samples (conditioned here; ``sensor/block``, or ``sensor/raw`` by
    ``feed`` as above), selected by ``input``, and publishes one
    status per update of the online fault decision (every fractal point and
    every level-4 coefficient: 1/512 and 1/16 of the samples), see
    :mod:`eha.services.fault_detector.monitor`.  Messages wait in Zenoh's
    bounded FIFO channel (``queue_size``) instead of a Python callback per
    message: at 1 kHz the per-sample callback alone cost 7.9 % of a core, the
    channel 4.4 % (``docs/fault_detection.md``); a block per 10 samples cuts
    the wake-ups and decodes tenfold (``docs/architecture.md``).

A worker thread wakes every ``batch_s``, takes what has arrived and processes
it in blocks.  Nothing is skipped silently: a sample lost anywhere upstream
(transport congestion, a full queue) is a hole in ``seq``, counted in
``sequence_gaps``.  Malformed payloads are dropped by the decoder
(``dropped:<key>``); non-finite or implausible samples (``bad_samples``,
``bad:<reason>``) are dropped and leave a hole.  ``fractal``: holes of up to
``max_bridge`` samples are filled by interpolation (``bridged_samples``),
longer ones restart the windows.  ``flow_balance``: every hole restarts the
estimate.

Commands: ``fault/cmd/dormant`` (thesis 5.4.2: the controller, after latching
``DoF_set``) stops the processing and, every ``dormant_status_every``
received samples, re-publishes the status of the latch moment with
``dormant=True``; ``fault/cmd/activate`` (``eha maintenance done``) restarts
the windows and resumes.  Both acknowledge with the state.
"""

from __future__ import annotations

import logging
import threading
from pathlib import Path
from typing import Any, Literal

import numpy as np
from pydantic import Field

from eha.detection.dof import DegreeOfFault
from eha.detection.flow_balance import FlowBalanceModel, default_model
from eha.blocks import FeedSettings, decode_rows, feed_key
from eha.messages import DenoisedSample, Request
from eha.service import Service, service_main
from eha.sanity import SampleLimits, SequenceSettings, SourceSequence, plausible_samples
from eha.services.fault_detector.flow import FlowMonitor, FlowRows
from eha.services.fault_detector.monitor import FaultMonitor
from eha.settings import ServiceSettings

log = logging.getLogger(__name__)


def load_model(path: str) -> DegreeOfFault:
    """Calibration from ``path``, or the packaged simulated-rig one if empty."""
    if path:
        return DegreeOfFault.model_validate_json(Path(path).read_text())
    from importlib.resources import files

    text = files("eha.detection").joinpath("data/sim_rig_calibration.json").read_text()
    return DegreeOfFault.model_validate_json(text)


def load_flow_model(path: str) -> FlowBalanceModel:
    """Flow-balance calibration from ``path``, or the packaged simulated-rig one if empty."""
    if path:
        return FlowBalanceModel.model_validate_json(Path(path).read_text())
    return default_model()


class FaultDetectorSettings(ServiceSettings, FeedSettings):
    method: Literal["flow_balance", "fractal"] = Field(
        default="flow_balance", description="flow_balance: closed-chamber volume balance (sensor/raw with "
        "the applied command it carries); fractal: the fractal/wavelet DoF of thesis ch. 4")
    flow_calibration: str = Field(
        default="", description="flow_balance: calibration JSON (empty: packaged simulated rig)")
    input: Literal["denoised", "raw"] = Field(
        default="denoised", description="fractal: sensor/denoised from the denoiser, or sensor/raw denoised here")
    calibration: str = Field(default="", description="fractal: DoF calibration JSON (empty: packaged simulated rig)")
    limits: SampleLimits = Field(default_factory=SampleLimits)
    sequence: SequenceSettings = Field(default_factory=SequenceSettings,
                                       description="flow balance: when a seq jump is a restart of the source")
    queue_size: int = Field(default=16384, ge=16, description="capacity of the channel (messages)")
    dormant_status_every: int = Field(default=1000, ge=1, description="samples between dormant statuses")
    batch_s: float = Field(default=0.02, gt=0, le=1.0, description="worker wake-up period [s]: "
                           "samples are processed in blocks (the DoF changes every 16 samples)")
    max_bridge: int = Field(default=8, ge=0, description="fractal: longest hole in seq [samples] filled by "
                            "interpolation instead of restarting the windows (0: restart at every hole)")
    denoised_dt: float = Field(default=1e-3, gt=0, description="fractal: sample period of sensor/denoised [s] "
                               "(DenoisedSample carries no dt)")


class FaultDetectorService(Service):
    """Online fault detection (flow balance, or the DoF of thesis 4.4) with dormant/active states (5.4.2)."""

    name = "fault-detector"
    # What a user watching the detector needs from its first status (docs/robustness.md): 0 until it happens.
    counter_names = ("samples", "published", "undecidable", "sequence_gaps", "stale_samples", "source_restarts",
                     "bad_samples", "bridged_samples", "worker_error", "dormant", "activated")

    def __init__(self, settings: FaultDetectorSettings, session) -> None:
        super().__init__(settings, session)
        self.cfg = settings
        self._lock = threading.Lock()
        self._since_dormant_status = 0
        self._sequence = SourceSequence(settings.sequence)
        name = settings.instance or self.name
        self._raw_key = feed_key(self.keys, settings.feed)
        if settings.method == "flow_balance":
            self.flow_model = load_flow_model(settings.flow_calibration)
            self.monitor = FlowMonitor(self.flow_model, name)
            return
        self.model = load_model(settings.calibration)
        self.monitor = FaultMonitor(self.model, settings.input, name, settings.max_bridge)
        self._key = self._raw_key if settings.input == "raw" else self.keys.sensor_denoised

    def setup(self) -> None:
        if self.cfg.method == "flow_balance":
            self._setup_flow()
        else:
            self._setup_fractal()
        self.command("fault", "dormant", self._cmd_dormant)
        self.command("fault", "activate", self._cmd_activate)

    # -- flow balance -------------------------------------------------------------------
    def _setup_flow(self) -> None:
        import zenoh

        self.start_channel_worker(self._raw_key, zenoh.handlers.FifoChannel(self.cfg.queue_size),
                                  self._process_flow, self.cfg.batch_s, self._lock, limit=8192)

    def _flow_blocks(self, payloads: list[bytes]) -> list[tuple[str, float, FlowRows, bool]]:
        """Decoded, plausible samples as blocks of one ``(source, dt)``, in order of arrival.

        The fourth field says that the source restarted before the block (``eha.sanity``:
        seq backwards or far ahead); the monitor then starts again instead of waiting for
        the sequence to catch up (one ``seq = 2**62`` would otherwise drop everything after it).
        """
        msgs, restarts = [], set()
        for m in (m for p in payloads for m in self._checked(self._raw_key, p)):
            verdict = self._sequence.check(m.source, m.seq, m.t, m.dt)
            if verdict == "duplicate":
                self.decoder.reject(self._raw_key, f"seq {m.seq} repeated")
                continue
            if verdict == "restart":
                self.count("source_restarts")
                log.warning("%s: %s restarted (seq %d): estimate restarted", self.instance, m.source, m.seq)
                restarts.add(len(msgs))
            msgs.append(m)
        blocks, start = [], 0
        for k in range(1, len(msgs) + 1):
            if k == len(msgs) or k in restarts or (msgs[k].source, msgs[k].dt) != (msgs[start].source, msgs[start].dt):
                block = msgs[start:k]
                rows = FlowRows([m.seq for m in block], [m.t for m in block], [m.x for m in block],
                                [m.p_a for m in block], [m.p_b for m in block], [m.applied_u for m in block],
                                [m.applied_sol_y for m in block], [m.applied_sol_z for m in block])
                blocks.append((block[0].source, block[0].dt, rows, start in restarts))
                start = k
        return blocks

    def _process_flow(self, payloads: list[bytes]) -> None:
        mon = self.monitor
        blocks = self._flow_blocks(payloads)
        samples = sum(len(rows) for _, _, rows, _ in blocks)
        self.count("samples", samples)
        gaps, stale = mon.gaps, mon.stale
        out = []
        for source, dt, rows, restarted in blocks:
            if restarted:
                mon.restart_stream()
            out.extend(mon.push(source, dt, rows))
        if mon.gaps > gaps:
            self.count("sequence_gaps", mon.gaps - gaps)
        if mon.stale > stale:
            self.count("stale_samples", mon.stale - stale)
        if mon.dormant:
            self._dormant_tick(samples)
            return
        for status in out:
            self.publish(self.keys.fault_dof, status)
        self.count("published", len(out))
        # decidable fraction = 1 - undecidable / published (also in every FaultStatus)
        self.count("undecidable", sum(not s.decidable for s in out))

    def _checked(self, key: str, payload: bytes) -> list:
        """The payload's plausible samples (malformed: counted by the decoder; implausible: ``bad_samples``)."""
        if key == self.keys.sensor_denoised:
            msg = self.decoder.decode(key, DenoisedSample, payload)
            msgs = [] if msg is None else [msg]
        else:
            msgs = decode_rows(self.decoder, key, self.cfg.feed, payload)
        return plausible_samples(msgs, self.cfg.limits, self.count)

    def _dormant_tick(self, samples: int) -> None:
        self._since_dormant_status += samples
        if self._since_dormant_status >= self.cfg.dormant_status_every:
            self._since_dormant_status = 0
            status = self.monitor.dormant_status()
            if status is not None:
                self.publish(self.keys.fault_dof, status)

    # -- fractal ------------------------------------------------------------------------
    def _setup_fractal(self) -> None:
        # Compile the decision's code paths before announcing the service.
        warm = FaultMonitor(self.model, self.cfg.input)
        n = 2 * self.model.fd_frame_len
        warm.push("warm", np.arange(n), np.arange(n) * 1e-3, 1e-3, np.full(n, 1e5))

        import zenoh

        self.start_channel_worker(self._key, zenoh.handlers.FifoChannel(self.cfg.queue_size),
                                  self._process, self.cfg.batch_s, self._lock)

    def _process(self, payloads: list[bytes]) -> None:
        msgs = [m for p in payloads for m in self._checked(self._key, p)]
        self.count("samples", len(msgs))
        if self.monitor.dormant:
            self._dormant_tick(len(msgs))
            return
        col = self.monitor.column
        dt = self.cfg.denoised_dt if self.cfg.input == "denoised" else None
        # Blocks of one source and dt; holes in seq are handled by the monitor.
        start = 0
        for k in range(1, len(msgs) + 1):
            if k == len(msgs) or msgs[k].source != msgs[start].source or (
                    dt is None and msgs[k].dt != msgs[start].dt):
                block = msgs[start:k]
                if block:
                    self._push(block, dt if dt is not None else block[0].dt, col)
                start = k

    def _push(self, block, dt, col) -> None:
        gaps, bridged = self.monitor.gaps, self.monitor.bridged
        out = self.monitor.push(block[0].source, [m.seq for m in block], [m.t for m in block], dt,
                                [getattr(m, col) for m in block])
        if self.monitor.gaps > gaps:
            self.count("sequence_gaps", self.monitor.gaps - gaps)
        if self.monitor.bridged > bridged:
            self.count("bridged_samples", self.monitor.bridged - bridged)
        for status in out:
            self.publish(self.keys.fault_dof, status)
        self.count("published", len(out))

    # -- commands -----------------------------------------------------------------------
    def _state(self) -> dict[str, Any]:
        last = self.monitor.last
        state = {"dormant": self.monitor.dormant, "dof": last.dof if last else 0.0,
                 "detected": last.detected if last else False, "method": self.cfg.method}
        if self.cfg.method == "fractal":
            state.update(signal=self.model.signal, input=self.cfg.input)
        else:
            state.update(fault_type=last.fault_type if last else "none")
        return state

    def _cmd_dormant(self, req: Request):
        with self._lock:
            self.monitor.set_dormant()
            self._since_dormant_status = 0
            status = self.monitor.dormant_status()
        if status is not None:
            self.publish(self.keys.fault_dof, status)
        self.count("dormant")
        return self.ack(True, "dormant: holding the DoF of the latch moment", **self._state())

    def _cmd_activate(self, req: Request):
        with self._lock:
            self.monitor.activate()
        self.count("activated")
        return self.ack(True, "active: windows restarted", **self._state())


def main(argv: list[str] | None = None) -> int:
    return service_main(FaultDetectorService, FaultDetectorSettings, argv)
