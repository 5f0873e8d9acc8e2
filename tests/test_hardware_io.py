"""Encoder, motor stage, GPIO, sensor scaling and the Hardware component (fake backend)."""

from __future__ import annotations

import doctest
import importlib

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pydantic import ValidationError

from eha.hardware import (
    SAFE_OUTPUTS,
    FakeGPIO,
    FakeHardware,
    GPIOError,
    HardwareSettings,
    MotorStage,
    Outputs,
    PressureChannel,
    QuadratureDecoder,
    SensorFault,
    SysfsPWM,
    TransducerChain,
)
from eha.hardware.encoder import ILLEGAL, TRANSITIONS
from eha.hardware.interface import AdcChannel, AdcSettings, FakeSettings
from eha.plant import PSI, EHAPlant, SensorConfig, SensorModel, pressure_to_codes

GRAY = (0b00, 0b10, 0b11, 0b01)  # forward (A leads B)


@pytest.mark.parametrize("name", ["eha.hardware.ads1x15", "eha.hardware.encoder", "eha.hardware.scaling"])
def test_docstring_examples(name):
    result = doctest.testmod(importlib.import_module(name))
    assert result.attempted > 0 and result.failed == 0


# -- encoder ------------------------------------------------------------------------


def test_transition_table():
    table = np.array(TRANSITIONS).reshape(4, 4)
    assert np.all(np.diag(table) == 0)
    assert sum(v == ILLEGAL for v in TRANSITIONS) == 4  # 00<->11 and 01<->10
    for i, s in enumerate(GRAY):
        assert table[s, GRAY[(i + 1) % 4]] == 1 and table[GRAY[(i + 1) % 4], s] == -1


steps = st.lists(st.sampled_from([-1, 0, 1]), max_size=400)


def _walk(moves, phase=0):
    states = []
    for m in moves:
        phase = (phase + m) % 4
        states.append(GRAY[phase])
    return states


@given(steps, st.booleans())
def test_full_state_decoding_counts_the_net_steps(moves, invert):
    d = QuadratureDecoder(invert=invert)
    for s in _walk(moves):
        d.update(s >> 1, s & 1)
    assert d.count == (-1 if invert else 1) * sum(moves) and d.errors == 0


@given(steps)
def test_edge_decoding_counts_the_net_steps(moves):
    d = QuadratureDecoder()
    prev = 0
    for s in _walk([m for m in moves if m]):
        changed = s ^ prev
        line = 0 if changed & 0b10 else 1
        d.edge(line, (s >> (1 - line)) & 1)
        prev = s
    assert d.count == sum(moves) and d.errors == 0


@given(steps, st.sets(st.integers(0, 399), max_size=20))
def test_skipped_states_are_counted_as_errors_and_not_counted(moves, skips):
    d = QuadratureDecoder()
    phase, expected, illegal = 0, 0, 0
    for i, m in enumerate(moves):
        if i in skips:  # jump two states: direction unknown
            phase = (phase + 2) % 4
            illegal += 1
        else:
            phase = (phase + m) % 4
            expected += m
        d.update(GRAY[phase] >> 1, GRAY[phase] & 1)
    assert d.errors == illegal and d.count == expected


def test_an_edge_to_the_present_level_is_a_missed_edge():
    d = QuadratureDecoder()
    d.edge(0, 1)
    d.edge(0, 1)
    assert (d.count, d.errors) == (1, 1)


# -- motor stage --------------------------------------------------------------------


def test_eq31_nominal_map_errata_values():
    m = MotorStage()
    assert float(m.volts(0.0)) == pytest.approx(-20 / 3)  # V_comp R3/R2
    assert float(m.volts(1.0)) == pytest.approx(3.3 * 4 - 20 / 3)  # +6.533 V
    assert m.zero_duty == pytest.approx((20 / 3) / 13.2)
    assert float(m.volts(m.zero_duty)) == pytest.approx(0.0, abs=1e-12)
    assert m.output_range == (-6.4, 6.4)


@given(st.floats(-6.4, 6.4))
def test_duty_inverts_eq31(v):
    m = MotorStage()
    assert float(m.volts(m.duty(v))) == pytest.approx(v, abs=1e-12)


@given(st.floats(-100, 100))
def test_commands_are_clamped_and_duties_bounded(v):
    m = MotorStage()
    d = float(m.duty(v))
    assert 0.0 <= d <= 1.0
    assert float(m.volts(d)) == pytest.approx(min(max(v, -6.4), 6.4), abs=1e-12)


def test_two_point_calibration_and_quantisation():
    m = MotorStage(calibration=((0.25, -3.5), (0.75, 3.1)), duty_bits=10)
    assert float(m.volts(0.25)) == pytest.approx(-3.5) and float(m.volts(0.75)) == pytest.approx(3.1)
    assert m.output_range == pytest.approx((-6.4, 6.4))
    v = np.linspace(-6.4, 6.4, 1001)
    assert np.max(np.abs(m.volts(m.duty(v)) - v)) <= m.gain / 2**10 / 2 + 1e-12
    assert float(m.duty(0.0)) * 1024 == round(float(m.duty(0.0)) * 1024)


def test_a_stage_that_cannot_output_zero_volts_is_refused():
    with pytest.raises(ValidationError, match="cannot output 0 V"):
        MotorStage(calibration=((0.0, 1.0), (1.0, 5.0)))


# -- GPIO ---------------------------------------------------------------------------


def test_fake_gpio_records_and_fires():
    g = FakeGPIO()
    g.claim_output(23, 0)
    g.write(23, 1)
    seen = []
    g.watch(17, lambda pin, level: seen.append((pin, level)))
    g.fire_edge(17, 1)
    g.fire_edge(17, 0)
    g.start_pwm(18, 10_000, 0.5)
    g.set_duty(18, 0.25)
    assert g.history == [(23, 0), (23, 1), (18, 0.5), (18, 0.25)]
    assert seen == [(17, 1), (17, 0)] and g.read(23) == 1 and g.pwm[18] == (10_000.0, 0.25)
    with pytest.raises(GPIOError):
        g.write(17, 1)  # an input
    with pytest.raises(GPIOError):
        g.set_duty(12, 0.5)  # no PWM there
    g.fault = OSError("gone")
    with pytest.raises(GPIOError, match="gone"):
        g.write(23, 0)


def test_sysfs_pwm_writes_nanoseconds(tmp_path):
    channel = tmp_path / "pwmchip0" / "pwm0"
    channel.mkdir(parents=True)
    for name in ("period", "duty_cycle", "enable"):
        (channel / name).write_text("0\n")
    pwm = SysfsPWM(0, 0, root=tmp_path)
    pwm.start(10_000.0, 0.5050505)
    assert (channel / "period").read_text() == "100000\n"
    assert (channel / "duty_cycle").read_text() == "50505\n"
    assert (channel / "enable").read_text() == "1\n"
    with pytest.raises(GPIOError, match="did not appear after export"):
        SysfsPWM(0, 1, root=tmp_path, export_timeout_s=0.02).start(10_000.0, 0.5)
    with pytest.raises(GPIOError, match="cannot export"):
        SysfsPWM(3, 0, root=tmp_path).start(10_000.0, 0.5)  # no such chip


# -- sensor scaling: the inverse of the simulator's chain ------------------------------


@pytest.mark.parametrize("model", ["ADS1115", "ADS1015"])
@settings(max_examples=200)
@given(p=st.floats(0.0, 20.0e6))
def test_bridge_code_to_pa_inverts_the_simulator_within_one_lsb(model, p):
    sim = SensorConfig(adc=model, white_std=0.0, pink_std=0.0)
    code = int(pressure_to_codes(p, sim))
    bridge = PressureChannel(TransducerChain(), model, 6.144)
    assert bridge.to_code(p) == code  # the same forward chain
    assert abs(bridge.to_pa(code) - p) <= sim.pressure_lsb / 2 * (1 + 1e-9)
    assert bridge.to_pa(code) == SensorModel(sim).to_physical(code, code, 0)[0]


def test_the_simulators_codes_are_read_back_through_the_fake_adc():
    """Pa -> fake ADC input -> driver -> Pa gives the simulator's code and pressure."""
    sim = SensorConfig(adc="ADS1115", white_std=0.0, pink_std=0.0)
    pressures = np.linspace(0.0, 7.0e6, 9)
    hw = FakeHardware(HardwareSettings(fake=FakeSettings(realtime=False)), pressures=None)
    for p in pressures:
        hw._pressures = lambda t, p=p: (p, 2 * p)
        if hw.gpio is None:
            hw.configure()
            hw.activate()
        r = hw.read(0.0)
        assert (r.code_a, r.code_b) == tuple(int(c) for c in pressure_to_codes([p, 2 * p], sim))
        assert abs(r.p_a - p) <= sim.pressure_lsb / 2 * (1 + 1e-9)


def test_open_wire_reads_are_sensor_faults():
    ch = PressureChannel(TransducerChain(), "ADS1115", 6.144)
    assert ch.to_pa(ch.to_code(-101325.0)) < 0  # full vacuum is still a reading
    with pytest.raises(SensorFault, match="open wire"):
        ch.to_pa(ch.to_code(0.0) // 4)
    assert 3000 * PSI < 20.7e6


# -- the Hardware component ---------------------------------------------------------


def fake_hw(**fake):
    hw = FakeHardware(HardwareSettings(fake=FakeSettings(realtime=False, **fake)))
    hw.configure()
    hw.activate()
    return hw


def test_lifecycle_outputs():
    hw = fake_hw(source="static")
    s, g = hw.settings, hw.gpio
    assert g.duty(s.pwm.pin) == pytest.approx(hw.motor.zero_duty) and g.read(s.solenoids.pin_y) == 0
    applied = hw.write(Outputs(3.0, True, False))
    assert applied == Outputs(3.0, True, False)
    assert g.duty(s.pwm.pin) == pytest.approx(float(hw.motor.duty(3.0)))
    assert (g.read(s.solenoids.pin_y), g.read(s.solenoids.pin_z)) == (1, 0)
    assert hw.output_levels() == {"gpio_sol_y": 1, "gpio_sol_z": 0,
                                  "pwm_duty_ppm": round(float(hw.motor.duty(3.0)) * 1e6)}
    # Switching y -> z de-energises y before energising z.
    hw.write(Outputs(-2.0, False, True))
    assert g.history[-2:] == [(s.solenoids.pin_y, 0), (s.solenoids.pin_z, 1)]
    assert hw.write(Outputs(9.0, False, False)).u == 6.4
    with pytest.raises(ValueError, match="both"):
        hw.write(Outputs(0.0, True, True))
    hw.deactivate()
    # Safe: zero-volt duty, never a stopped PWM (duty 0 is -6.7 V on this circuit).
    assert g.duty(s.pwm.pin) == pytest.approx(hw.motor.zero_duty) and g.read(s.solenoids.pin_z) == 0
    assert hw.applied == SAFE_OUTPUTS


def test_the_fake_plant_closes_the_loop_through_the_pins():
    """The in-process plant sees the voltage and solenoids read back from the pins."""
    hw = fake_hw(source="plant")
    reference = EHAPlant(hw.settings.fake.plant)
    dt, t = 0.01, 0.0
    x0 = hw.read(t).x
    for _ in range(200):
        hw.write(Outputs(3.0, True, False))
        reference.step(t, dt, 3.0, True, False)
        t += dt
        r = hw.read(t)
        assert abs(r.x - hw.plant.position) <= hw.settings.encoder.resolution / 2 + 1e-12
    assert hw.plant.position == pytest.approx(reference.position, abs=1e-9)
    assert r.x - x0 > 0.05 and r.encoder_errors == 0
    assert (r.p_a, r.p_b) == pytest.approx((reference.p_a, reference.p_b), abs=hw.scale_a.sensor_config.pressure_lsb)


def test_injected_i2c_fault_window():
    from eha.hardware import ADCBusError

    hw = fake_hw(source="static", i2c_fault_at_s=1.0, i2c_fault_duration_s=0.5)
    hw.read(0.9)
    with pytest.raises(ADCBusError, match="Remote I/O"):
        hw.read(1.2)
    hw.read(1.6)


# -- settings -----------------------------------------------------------------------


def test_rate_checks():
    hw = HardwareSettings()
    hw.check_rate(100.0, 0.8)
    with pytest.raises(ValueError, match="two ADS1015 chips in continuous mode"):
        hw.check_rate(1000.0, 0.8)
    fast = HardwareSettings(adc=AdcSettings(model="ADS1015", data_rate=3300, mode="continuous",
                                            channel_b=AdcChannel(address=0x49)))
    fast.check_rate(1000.0, 0.8)
    with pytest.raises(ValueError, match="repeat conversions"):
        HardwareSettings(adc=AdcSettings(model="ADS1015", data_rate=920, mode="continuous",
                                         channel_b=AdcChannel(address=0x49))).check_rate(1000.0, 0.8)
    with pytest.raises(ValidationError, match="different addresses"):
        AdcSettings(mode="continuous")
    with pytest.raises(ValidationError, match="no data rate"):
        AdcSettings(data_rate=3300)
    with pytest.raises(ValidationError, match="pins must differ"):
        HardwareSettings(solenoids={"pin_y": 17})


def test_continuous_two_chip_configuration_reads_from_the_first_sample():
    adc = AdcSettings(model="ADS1015", data_rate=3300, mode="continuous", channel_b=AdcChannel(address=0x49))
    hw = FakeHardware(HardwareSettings(adc=adc, fake=FakeSettings(realtime=False)),
                      pressures=lambda t: (1.0e6, 2.0e6))
    hw.configure()
    hw.activate()
    before = hw.bus.transactions
    r = hw.read(0.0)
    assert (r.p_a, r.p_b) == pytest.approx((1.0e6, 2.0e6), abs=hw.scale_a.sensor_config.pressure_lsb)
    assert hw.bus.transactions - before == 2  # one conversion-register read per chip


def test_bridge_settings_refuse_impossible_rates_at_startup(capsys):
    from eha.services.io_bridge.service import IoBridgeSettings, main

    assert IoBridgeSettings().rate_hz == 100.0 and IoBridgeSettings().hardware == "fake"
    with pytest.raises(ValidationError, match="1000 Hz leaves 1.000 ms"):
        IoBridgeSettings(rate_hz=1000)
    IoBridgeSettings(rate_hz=1000, adc={"model": "ADS1015", "data_rate": 3300, "mode": "continuous",
                                        "channel_b": {"address": 0x49}})
    with pytest.raises(ValidationError, match="Extra inputs"):
        IoBridgeSettings(adc={"speed": 1})
    assert main(["--set", "rate_hz=1000"]) == 2
    assert "two ADS1015 chips in continuous mode" in capsys.readouterr().out
