"""ADS1115/ADS1015 driver against the register-level fake (datasheet behaviour, virtual clock)."""

from __future__ import annotations

import errno

import pytest
from hypothesis import given
from hypothesis import strategies as st

from eha.hardware.ads1x15 import (
    CONFIG_RESET,
    DATA_RATES,
    MUX,
    PGA_FSR,
    READ_REGISTER_CLOCKS,
    REG_CONFIG,
    REG_CONVERSION,
    WRITE_REGISTER_CLOCKS,
    ADCBusError,
    ADCClipping,
    ADCError,
    ADCTimeout,
    ADS1x15,
    code_range,
    config_field,
    config_word,
    dr_code,
    from_register,
    lsb_volts,
    pga_code,
    sample_budget,
    single_shot_timeout,
    to_register,
    worst_conversion_time,
)
from eha.hardware.fake_ads1x15 import FakeADS1x15Bus, VirtualClock

ADDR = 0x48


def make(model="ADS1115", rate=860, inputs=None, oscillator=1.0):
    clock = VirtualClock()
    bus = FakeADS1x15Bus({ADDR: model}, {ADDR: inputs or {}}, clock=clock, oscillator=oscillator)
    return ADS1x15(bus, ADDR, model, rate, clock=clock, sleep=clock.sleep), bus, clock


# -- tables -----------------------------------------------------------------------


def test_reset_value_decodes_to_the_datasheet_defaults():
    fields = {name: config_field(CONFIG_RESET, name) for name in ("OS", "MUX", "PGA", "MODE", "DR", "COMP_QUE")}
    assert fields == {"OS": 1, "MUX": 0, "PGA": 0b010, "MODE": 1, "DR": 0b100, "COMP_QUE": 0b11}
    assert PGA_FSR[fields["PGA"]] == 2.048
    assert DATA_RATES["ADS1115"][fields["DR"]] == 128 and DATA_RATES["ADS1015"][fields["DR"]] == 1600


def test_rate_tables_and_lsb():
    assert sorted(set(DATA_RATES["ADS1115"].values())) == [8, 16, 32, 64, 128, 250, 475, 860]
    assert sorted(set(DATA_RATES["ADS1015"].values())) == [128, 250, 490, 920, 1600, 2400, 3300]
    assert lsb_volts("ADS1115", 6.144) == pytest.approx(187.5e-6)  # thesis section 3.3
    assert lsb_volts("ADS1015", 6.144) == pytest.approx(3e-3)
    assert code_range("ADS1015") == (-2048, 2047)
    with pytest.raises(ValueError, match="no data rate"):
        dr_code("ADS1115", 3300)
    with pytest.raises(ValueError, match="no PGA"):
        pga_code(5.0)


@given(st.sampled_from(list(MUX.values())), st.integers(0, 5), st.integers(0, 7), st.integers(0, 1))
def test_config_word_fields_round_trip(mux, pga, dr, mode):
    word = config_word(mux, pga, mode, dr)
    assert (config_field(word, "OS"), config_field(word, "MUX"), config_field(word, "PGA")) == (1, mux, pga)
    assert (config_field(word, "MODE"), config_field(word, "DR"), config_field(word, "COMP_QUE")) == (mode, dr, 3)


@given(st.integers(-32768, 32767))
def test_ads1115_register_round_trip(code):
    assert from_register(to_register(code, "ADS1115"), "ADS1115") == code


@given(st.integers(-2048, 2047))
def test_ads1015_is_left_justified_by_four(code):
    raw = to_register(code, "ADS1015")
    assert raw & 0xF == 0 and from_register(raw, "ADS1015") == code
    assert to_register(-1, "ADS1015") == 0xFFF0


# -- the fake chip ------------------------------------------------------------------


def test_fake_conversion_ready_follows_the_data_rate():
    _, bus, clock = make(inputs={0: lambda t: 1.0})
    period = 1.0 / 860
    bus.write_i2c_block_data(ADDR, REG_CONFIG, list(config_word(MUX["AIN0"], 0, 1, 7).to_bytes(2, "big")))
    msb, _ = bus.read_i2c_block_data(ADDR, REG_CONFIG, 2)
    assert msb & 0x80 == 0  # OS = 0: converting
    assert bus.read_i2c_block_data(ADDR, REG_CONVERSION, 2) == [0, 0]  # previous result until done
    clock.sleep(0.999 * period)
    assert bus.read_i2c_block_data(ADDR, REG_CONFIG, 2)[0] & 0x80 == 0
    clock.sleep(0.002 * period)
    assert bus.read_i2c_block_data(ADDR, REG_CONFIG, 2)[0] & 0x80
    msb, lsb = bus.read_i2c_block_data(ADDR, REG_CONVERSION, 2)
    assert (msb << 8) | lsb == round(1.0 / 187.5e-6)


def test_smbus_word_calls_are_byte_swapped():
    _, bus, _ = make()
    block = bus.read_i2c_block_data(ADDR, REG_CONFIG, 2)
    word = bus.read_word_data(ADDR, REG_CONFIG)
    assert (block[0] << 8) | block[1] == CONFIG_RESET
    assert word == ((CONFIG_RESET & 0xFF) << 8) | (CONFIG_RESET >> 8)


# -- the driver ---------------------------------------------------------------------


@pytest.mark.parametrize("model", ["ADS1115", "ADS1015"])
@pytest.mark.parametrize("fsr", [6.144, 4.096, 2.048, 0.256])
def test_single_shot_codes_of_known_voltages(model, fsr):
    v = 0.3 * fsr
    adc, _, clock = make(model, 860 if model == "ADS1115" else 3300, {2: lambda t: v})
    code = adc.read_single(MUX["AIN2"], fsr)
    assert code == round(v / lsb_volts(model, fsr))
    assert adc.volts(code, fsr) == pytest.approx(v, abs=lsb_volts(model, fsr) / 2)
    assert clock.t == pytest.approx(1.0 / adc.data_rate)  # ready at the first poll after 1/DR


def test_differential_mux_subtracts():
    adc, _, _ = make(inputs={0: lambda t: 2.0, 1: lambda t: 2.5})
    assert adc.read_single(MUX["AIN0-AIN1"], 2.048) == round(-0.5 / lsb_volts("ADS1115", 2.048))


def test_a_slow_oscillator_within_the_datasheet_limit_is_read():
    adc, _, _ = make(inputs={0: lambda t: 1.0}, oscillator=1.1)
    assert adc.read_single(MUX["AIN0"], 6.144) == round(1.0 / 187.5e-6)
    assert 2 <= adc.polls <= 3  # polls every 0.1/DR from 1/DR on


def test_a_conversion_that_never_finishes_times_out_within_the_bound():
    adc, _, clock = make(inputs={0: lambda t: 1.0}, oscillator=5.0)
    with pytest.raises(ADCTimeout, match="not ready"):
        adc.read_single(MUX["AIN0"], 6.144)
    timeout = single_shot_timeout(860)
    assert timeout == pytest.approx(2 * (1.1 / 860 + 25e-6))
    assert timeout <= clock.t <= timeout + 2.0 / 860 / 10


@pytest.mark.parametrize("model", ["ADS1115", "ADS1015"])
@pytest.mark.parametrize("v", [7.0, 6.2, -6.2])
def test_inputs_at_full_scale_are_clipping_errors(model, v):
    adc, _, _ = make(model, 128, {0: lambda t: v})
    with pytest.raises(ADCClipping, match="full scale"):
        adc.read_single(MUX["AIN0"], 6.144)


def test_i2c_errors_are_bus_errors_with_the_cause():
    adc, bus, _ = make()
    bus.inject_fault(OSError(errno.EREMOTEIO, "Remote I/O error"))
    with pytest.raises(ADCBusError) as info:
        adc.read_single(MUX["AIN0"], 6.144)
    assert isinstance(info.value.__cause__, OSError)
    bus.inject_fault(None)
    assert adc.probe() & 0x0100  # single-shot mode bit of the config register
    missing = ADS1x15(bus, 0x49, "ADS1115", 860, clock=bus.clock, sleep=bus.clock.sleep)
    with pytest.raises(ADCBusError, match="0x49"):
        missing.probe()


def test_an_ads1115_read_as_an_ads1015_is_rejected():
    clock = VirtualClock()
    bus = FakeADS1x15Bus({ADDR: "ADS1115"}, {ADDR: {0: lambda t: 1.0003}}, clock=clock)
    # The DR code of 128 SPS on an ADS1015 is 8 SPS on an ADS1115: a long enough timeout sees the result.
    adc = ADS1x15(bus, ADDR, "ADS1015", 128, clock=clock, sleep=clock.sleep, timeout_factor=20.0)
    with pytest.raises(ADCError, match="low 4 bits"):
        adc.read_single(MUX["AIN0"], 6.144)


def test_continuous_mode_tracks_the_input():
    level = {"v": 1.0}
    adc, _, clock = make("ADS1015", 3300, {1: lambda t: level["v"]})
    adc.start_continuous(MUX["AIN1"], 4.096)
    clock.sleep(1.5 / 3300)
    assert adc.read_latest() == round(1.0 / 2e-3)
    level["v"] = 2.0
    clock.sleep(1.0 / 3300)
    assert adc.read_latest() == round(2.0 / 2e-3)


def test_sample_budget_counts_bus_clocks_and_conversions():
    assert WRITE_REGISTER_CLOCKS == 38 and READ_REGISTER_CLOCKS == 48
    read, write = 48 / 400e3, 38 / 400e3
    single = sample_budget(860, 2, "single_shot", 400e3)
    assert single == pytest.approx(2 * (write + worst_conversion_time(860) + 3 * read))
    assert single == pytest.approx(3.518e-3, abs=1e-6)
    assert sample_budget(3300, 2, "continuous", 400e3) == pytest.approx(2 * read)
    assert sample_budget(3300, 2, "single_shot", 100e3) > 1e-3  # the thesis's 100 kHz bus
