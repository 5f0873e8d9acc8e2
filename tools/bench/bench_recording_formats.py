"""Benchmark: the recorder writing MCAP against CSV, in the same run, fed in lock-step.

Two recorder services (subprocesses, ``format=csv`` and ``format=mcap``)
record the same messages: every stream of the contract (8) at
``rate * 10 / 8`` Hz, i.e. 10 streams x ``rate`` (1 kHz) -equivalent
messages per simulated second, for ``--minutes`` of sample time. The values
are those of an in-process closed-loop simulation
(:func:`eha.sim.run_closed_loop`, dig-and-dump, 163 kg, ``--minutes`` long):
realistic numbers for the compression. The publisher (this process) is in
lock-step with the recorders: after every block of ``--block`` messages it
waits until both report (status counters ``received:<key>``) that they
received all of it, so nothing is lost and neither recorder is starved.

Prints per format: messages recorded and gaps against ``seq`` per stream
(expected: zero), the MCAP file's summary as the ``mcap`` package's reader
sees it (channels, indexed chunks, each schema checked against its model),
file size (bytes per message), and the recorder process's
CPU time per message (user + system, from ``wait4`` after it closed its
file, minus what it had used once it was up: start-up is not recording), with the MCAP/CSV ratio (the machine may be shared: the ratio is
the honest figure, both recorders run side by side under the same load).

Usage::

    python tools/bench/bench_recording_formats.py [--minutes 10] [--rate 1000] [--block 5000]
"""

from __future__ import annotations

import argparse
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import msgpack
import numpy as np


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def mcap_schema_check(path: Path) -> str:
    """Open ``path`` with the ``mcap`` package's reader; every channel's schema must be its model's JSON Schema."""
    import json

    from mcap.reader import make_reader

    from eha.messages import STREAMS
    from eha.recording_mcap import json_schema

    with open(path, "rb") as fh:
        summary = make_reader(fh).get_summary()
    if summary is None:
        return "no summary (not indexed)"
    wrong = []
    for channel in summary.channels.values():
        model = STREAMS[channel.metadata["stream"]]
        schema = summary.schemas[channel.schema_id]
        if (channel.message_encoding, schema.encoding, schema.name) != ("json", "jsonschema", model.SCHEMA) \
                or json.loads(schema.data) != json_schema(model):
            wrong.append(channel.topic)
    counts = summary.statistics.channel_message_counts if summary.statistics else {}
    return (f"{len(summary.channels)} channels, {len(summary.chunk_indexes)} indexed chunks, "
            f"{sum(counts.values())} messages in its statistics, "
            + (f"schemas differ from the models': {wrong}" if wrong else "every schema is its model's JSON Schema"))


def templates(sim, n: int):
    """Per stream: (model, function k -> msgpack payload) over the simulated traces (cycled)."""
    from eha.messages import STREAMS

    m = len(sim.t)

    def base(name: str, k: int) -> dict:
        return {"schema": STREAMS[name].SCHEMA, "version": STREAMS[name].model_fields["version"].default,
                "source": "bench", "seq": k, "t": k / n}

    def i(k: int) -> int:
        return k % m

    fields = {
        "sensor_raw": lambda k: {"p_a": float(sim.p_a_meas[i(k)]), "p_b": float(sim.p_b_meas[i(k)]),
                                 "x": float(sim.x_meas[i(k)]), "adc_a": int(sim.p_a_meas[i(k)] / 500),
                                 "adc_b": int(sim.p_b_meas[i(k)] / 500), "encoder": int(sim.x_meas[i(k)] * 1e5),
                                 "dt": 1.0 / n, "applied_u": float(sim.u[i(k)])},
        "sensor_denoised": lambda k: {"p_a": float(sim.p_a[i(k)]), "p_b": float(sim.p_b[i(k)]), "x": float(sim.x[i(k)]),
                                      "velocity": float(sim.v_est[i(k)]), "acceleration": 0.0, "jerk": 0.0,
                                      "delay": 96},
        "actuator_command": lambda k: {"u": float(sim.u[i(k)]), "sol_y": bool(sim.sol_y[i(k)]),
                                       "sol_z": bool(sim.sol_z[i(k)]), "reply_to": k},
        "actuator_state": lambda k: {"u": float(sim.u[i(k)]), "sol_y": bool(sim.sol_y[i(k)]),
                                     "sol_z": bool(sim.sol_z[i(k)]), "armed": True, "tripped": False},
        "control_status": lambda k: {"mode": "reference", "profile": "dig-and-dump",
                                     "reference": float(sim.reference[i(k)]), "velocity": float(sim.v_est[i(k)]),
                                     "error": float(sim.reference[i(k)] - sim.v_est[i(k)]), "u": float(sim.u[i(k)]),
                                     "sol_y": bool(sim.sol_y[i(k)]), "sol_z": bool(sim.sol_z[i(k)]),
                                     "p_a": float(sim.p_a_meas[i(k)]), "p_b": float(sim.p_b_meas[i(k)]),
                                     "x": float(sim.x_meas[i(k)])},
        "joystick": lambda k: {"value": float(np.clip(sim.reference[i(k)] / 0.07, -1, 1))},
        "fault_dof": lambda k: {"dof": 0.0, "dof_sigma": 0.0, "dof_l": 0.0, "dof_4": 0.0,
                                "indicators": {"leak_lpm": float(sim.v_est[i(k)] * 10)}, "detected": False,
                                "window_t0": max(0.0, k / n - 10), "window_t1": k / n, "method": "flow_balance"},
        "sim_truth": lambda k: {"x": float(sim.x[i(k)]), "v": float(sim.v_true[i(k)]), "p_a": float(sim.p_a[i(k)]),
                                "p_b": float(sim.p_b[i(k)]), "omega": 0.0, "leakage_coeff": 0.0, "leakage_flow": 0.0,
                                "bulk_modulus": 689e6, "load_mass": 163.0},
    }
    out = {}
    for name, model in STREAMS.items():
        make = fields[name]
        allowed = set(model.model_fields) | {"schema"}
        model.model_validate({**base(name, 0), **{f: v for f, v in make(0).items() if f in allowed}})  # fields real

        def payload(k: int, name=name, make=make, allowed=allowed) -> bytes:
            return msgpack.packb({**base(name, k), **{f: v for f, v in make(k).items() if f in allowed}})

        out[name] = payload
    return out


def recorder_counts(session, keys, instances) -> dict[str, dict[str, int]]:
    from eha.client import service_status

    return {s.instance: s.counters for s in service_status(session, keys, timeout=2.0) if s.instance in instances}


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--minutes", type=float, default=10.0, help="sample time recorded [min]")
    parser.add_argument("--rate", type=float, default=1000.0, help="per-stream-equivalent rate [Hz] (x10 streams)")
    parser.add_argument("--block", type=int, default=5000, help="messages between two lock-step waits")
    parser.add_argument("--keep", type=Path, default=None, help="keep the recordings in this new directory")
    args = parser.parse_args(argv)

    import zenoh

    from eha.control.profiles import dig_and_dump
    from eha.keys import Keys
    from eha.messages import STREAMS
    from eha.plant import PlantParams
    from eha.processes import cpu_seconds
    from eha.recording import load_stream
    from eha.recording_mcap import read_mcap
    from eha.recordings import manifest_of
    from eha.sim import run_closed_loop
    from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config

    per_stream_hz = args.rate * 10 / len(STREAMS)
    n_per_stream = int(args.minutes * 60 * per_stream_hz)
    sim_seconds = min(args.minutes * 60, 300.0)  # the traces are cycled beyond 5 min
    sim = run_closed_loop(dig_and_dump(), PlantParams(m_load=163.0), rate_hz=per_stream_hz, duration=sim_seconds)
    payloads = templates(sim, per_stream_hz)

    root = Path(tempfile.mkdtemp(prefix="bench-formats-"))
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    keys = Keys(f"benchfmt{os.getpid()}")
    session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), endpoint)))
    procs: dict[str, subprocess.Popen] = {}
    streams = list(STREAMS)
    try:
        for fmt in ("csv", "mcap"):
            procs[fmt] = subprocess.Popen(
                [sys.executable, "-m", "eha.services.recorder", "--connect", endpoint, "--rig", keys.rig,
                 "--set", f"instance=recorder-{fmt}", "--set", f"format={fmt}",
                 "--set", f"path={root / ('rec.mcap' if fmt == 'mcap' else 'rec')}",
                 "--set", f"streams={streams!r}".replace("'", '"'), "--set", "max_backlog=2000000"],
                stdout=subprocess.DEVNULL, stderr=subprocess.STDOUT)
        instances = {f"recorder-{fmt}" for fmt in procs}
        deadline = time.monotonic() + 120
        while set(recorder_counts(session, keys, instances)) != instances:
            if time.monotonic() > deadline or any(p.poll() is not None for p in procs.values()):
                raise RuntimeError("the recorders did not start")
            time.sleep(0.2)
        startup = {fmt: cpu_seconds(proc.pid) for fmt, proc in procs.items()}  # imports etc.: not recording
        if None in startup.values():
            raise RuntimeError("the recorders' CPU time needs Linux /proc")
        pubs = {name: session.declare_publisher(getattr(keys, name), congestion_control=zenoh.CongestionControl.BLOCK)
                for name in streams}
        sent = 0
        t0 = time.perf_counter()
        for k in range(n_per_stream):
            for name in streams:
                pubs[name].put(payloads[name](k))
            sent += len(streams)
            if sent % args.block < len(streams) or k == n_per_stream - 1:
                target = k + 1
                while True:  # lock-step: both recorders have every message so far
                    counts = recorder_counts(session, keys, instances)
                    if len(counts) == 2 and all(c.get(f"received:{getattr(keys, s)}", 0) >= target
                                                for c in counts.values() for s in streams):
                        break
                    time.sleep(0.005)
                if k % (args.block * 20) < 1:
                    print(f"  {target / per_stream_hz:7.1f} s of samples, {time.perf_counter() - t0:6.1f} s wall",
                          file=sys.stderr)
        for pub in pubs.values():
            pub.undeclare()
        cpu = {}
        for fmt, proc in procs.items():
            proc.send_signal(signal.SIGTERM)  # closes the recording
            _, status, usage = os.wait4(proc.pid, 0)
            proc.returncode = os.waitstatus_to_exitcode(status)
            cpu[fmt] = usage.ru_utime + usage.ru_stime - startup[fmt]
        print(f"{len(streams)} streams x {per_stream_hz:g} Hz = {len(streams) * per_stream_hz:g} messages per "
              f"sample second ({args.rate:g} Hz x 10 equivalent), {args.minutes:g} min: {sent} messages")
        for fmt in ("csv", "mcap"):
            path = root / ("rec.mcap" if fmt == "mcap" else "rec")
            manifest = manifest_of(path)
            gaps = {}
            if fmt == "mcap":  # streamed: the file is not held in memory
                last: dict[str, int] = {}
                for name, message in read_mcap(path):
                    if message.seq != last.get(name, -1) + 1:
                        gaps[name] = gaps.get(name, 0) + 1
                    last[name] = message.seq
                gaps.update({n: gaps.get(n, 0) + 1 for n in streams if last.get(n) != n_per_stream - 1})
            else:
                for name in streams:
                    seq = load_stream(path, name)["seq"]
                    holes = int((np.diff(seq) != 1).sum()) + int(len(seq) == 0 or seq[0] != 0
                                                                 or seq[-1] != n_per_stream - 1)
                    if holes:
                        gaps[name] = holes
            size = sum(f.stat().st_size for f in path.iterdir()) if path.is_dir() else path.stat().st_size
            total = sum(s.count for s in manifest.streams.values())
            print(f"  {fmt:5s} {total:9d} messages, gaps against seq {sum(gaps.values())} {gaps or ''}, "
                  f"dropped {manifest.dropped}, {size / 1e6:8.1f} MB ({size / total:6.1f} B/message), "
                  f"recorder CPU {cpu[fmt]:7.1f} s ({cpu[fmt] / total * 1e6:5.1f} us/message)")
        print(f"  mcap reader (make_reader, the file's summary): {mcap_schema_check(root / 'rec.mcap')}")
        print(f"  MCAP / CSV: size {((root / 'rec.mcap').stat().st_size / sum(f.stat().st_size for f in (root / 'rec').iterdir())):.3f}, "
              f"recorder CPU {cpu['mcap'] / cpu['csv']:.3f}")
        if args.keep is not None:
            shutil.copytree(root, args.keep)
    finally:
        for proc in procs.values():
            if proc.poll() is None:
                proc.kill()
                proc.wait()
        session.close()
        shutil.rmtree(root, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
