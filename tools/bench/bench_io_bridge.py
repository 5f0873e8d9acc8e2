"""Benchmark: the I/O bridge's per-sample software cost on the fake hardware, and the bus budget.

Prints, best of ``--repeat`` runs (2 shared noisy cores):

* microseconds of CPU per sample for the bridge path on the register-level
  fake with a virtual clock (conversions take no wall time, so this is pure
  driver + fake + conversion + message overhead): ``Hardware.read`` (two
  single-shot conversions, or two continuous reads), ``Hardware.write`` and
  building the ``SensorSample``;
* the same figure for the baseline measured in the same run: the simulator's
  per-sample sensor path (``SensorModel.sample`` + ``to_physical`` + the
  ``SensorSample``), which publishes the same message;
* I2C transactions per sample (the budget assumes 4 per channel single-shot:
  config write, 2 polls, conversion read; 1 per channel continuous);
* the worst-case bus + conversion budget per sample from the datasheet
  figures (``eha.hardware.ads1x15.sample_budget``) for the configurations of
  ``docs/io_bridge.md``.

With ``--loop``, additionally: a hub, the io-bridge (fake plant, 163 kg, 100 Hz)
and the controller as real processes on loopback run ``step-0.05``; prints
the bridge's counters (hardware read time, sample -> command latency, late
commands, guard trips).

The fake's cost is an upper bound of what the Python side adds on a PC; a
Raspberry Pi 4 core is roughly 3-5x slower, and the real bus adds kernel
ioctl time per transaction that no fake can show.

Usage::

    python tools/bench/bench_io_bridge.py [--repeat 3] [--samples 5000] [--loop]
"""

from __future__ import annotations

import argparse
import time

from eha.hardware import FakeHardware, HardwareSettings, Outputs, sample_budget
from eha.hardware.interface import AdcChannel, AdcSettings, FakeSettings
from eha.messages import SensorSample
from eha.plant import SensorConfig, SensorModel

CONFIGS = {
    "ADS1115 860 SPS single-shot": AdcSettings(),
    "two ADS1015 3300 SPS continuous": AdcSettings(model="ADS1015", data_rate=3300, mode="continuous",
                                                   channel_b=AdcChannel(address=0x49)),
}


def bridge_us(adc: AdcSettings, n: int) -> tuple[float, float]:
    hw = FakeHardware(HardwareSettings(adc=adc, fake=FakeSettings(source="static", realtime=False)))
    hw.configure()
    hw.activate()
    out = Outputs(1.0, True, False)
    before = hw.bus.transactions
    start = time.perf_counter()
    for k in range(n):
        r = hw.read(k * 1e-3)
        SensorSample(source="io-bridge", seq=k, t=r.t, p_a=r.p_a, p_b=r.p_b, x=r.x, adc_a=r.code_a,
                     adc_b=r.code_b, encoder=r.count, dt=1e-3)
        hw.write(out)
    elapsed = time.perf_counter() - start
    return elapsed / n * 1e6, (hw.bus.transactions - before) / n


def simulator_us(n: int) -> float:
    sensors = SensorModel(SensorConfig(), seed=0)
    sensors.sample(0.0, 5.5e5, 5.5e5, 0.0)  # compile/load the kernel outside the timing
    start = time.perf_counter()
    for k in range(n):
        ca, cb, count = sensors.sample(k * 1e-3, 5.5e5, 5.6e5, 0.01)
        p_a, p_b, x = sensors.to_physical(ca, cb, count)
        SensorSample(source="simulator", seq=k, t=k * 1e-3, p_a=p_a, p_b=p_b, x=x, adc_a=ca, adc_b=cb,
                     encoder=count, dt=1e-3)
    return (time.perf_counter() - start) / n * 1e6


def loop_counters(profile: str = "step-0.05") -> dict[str, int]:
    """Run ``profile`` with the controller against the fake-plant bridge; the bridge's counters."""
    import socket
    import subprocess
    import sys

    import zenoh

    from eha.client import alive_services, request, service_status
    from eha.keys import Keys
    from eha.processes import stop_processes
    from eha.zenoh_config import ZenohSettings, hub_settings, to_zenoh_config

    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{sock.getsockname()[1]}"
    keys = Keys("benchiob")
    session = zenoh.open(to_zenoh_config(hub_settings(ZenohSettings(rig=keys.rig), endpoint)))
    common = ["--connect", endpoint, "--rig", keys.rig]
    procs = [
        subprocess.Popen([sys.executable, "-m", "eha.services.io_bridge", *common, "--set", "fake.plant.m_load=163"]),
        subprocess.Popen([sys.executable, "-m", "eha.services.controller", *common]),
    ]
    try:
        deadline = time.monotonic() + 120.0
        while len(alive_services(session, keys, timeout=0.3)) < 2:
            if time.monotonic() > deadline:
                raise TimeoutError("services did not come up")
        ack = request(session, keys.command("control", "run"), {"profile": profile})
        time.sleep(float(ack.state.get("duration_s", 6.0)) + 1.0)
        for st in service_status(session, keys, timeout=2.0):
            if st.service == "io-bridge":
                return st.counters
        raise RuntimeError("io-bridge did not answer status")
    finally:
        stop_processes(procs)
        session.close()


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=3)
    parser.add_argument("--samples", type=int, default=5000)
    parser.add_argument("--loop", action="store_true", help="also run the controller against the bridge")
    args = parser.parse_args(argv)

    base = min(simulator_us(args.samples) for _ in range(args.repeat))
    print(f"baseline: simulator sensor path + SensorSample   {base:7.1f} us/sample")
    for name, adc in CONFIGS.items():
        runs = [bridge_us(adc, args.samples) for _ in range(args.repeat)]
        us = min(r[0] for r in runs)
        print(f"bridge, fake {name:32s} {us:7.1f} us/sample  ({us / base:.1f}x baseline, "
              f"{runs[0][1]:.1f} I2C transactions/sample)")

    print("\nworst-case bus + conversion time per sample (two channels), datasheet figures:")
    rows = [("ADS1115", 860, "single_shot"), ("ADS1115", 475, "single_shot"), ("ADS1015", 3300, "single_shot"),
            ("ADS1015", 3300, "continuous")]
    for i2c_hz in (100e3, 400e3):
        for model, dr, mode in rows:
            b = sample_budget(dr, 2, mode, i2c_hz)
            print(f"  {model} {dr:5d} SPS {mode:12s} I2C {i2c_hz / 1e3:3.0f} kHz: {b * 1e3:6.3f} ms"
                  f"  -> max rate at 80 % of the period: {0.8 / b:7.0f} Hz")
    if args.loop:
        c = loop_counters()
        keys = ("samples", "guard_accepted", "guard_trips", "late_commands", "steps_without_command", "overruns",
                "read_p50_us", "read_p99_us", "read_max_us", "latency_p50_us", "latency_p99_us", "latency_max_us")
        print("\ncontroller + io-bridge (fake plant) on loopback, step-0.05 at 100 Hz:")
        print("  " + ", ".join(f"{k} {c.get(k, 0)}" for k in keys))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
