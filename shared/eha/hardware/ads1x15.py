"""TI ADS1115 / ADS1015 delta-sigma ADCs over I2C: register tables, driver, timing budget.

The two chips share one register map (thesis Table 3.6) and differ in
resolution and data rates: the ADS1115 converts to 16 bits at 8-860 SPS, the
ADS1015 to 12 bits at 128-3300 SPS with the result left-justified in the
16-bit conversion register (ERRATA "Hardware": 12 bits, not 14).

Registers are 16 bits wide and transferred **MSB first** (big-endian). SMBus
"word" calls (``read_word_data``) are little-endian, so the driver uses the
plain I2C block calls of smbus2 (``read_i2c_block_data`` /
``write_i2c_block_data``: pointer byte, then the two data bytes in bus order).

Invalid readings are never returned as numbers: a conversion that does not
finish within its data-rate bound (:class:`ADCTimeout`), a code at either end
of the range, i.e. a clipped input or an open wire (:class:`ADCClipping`),
an ADS1015 result with its four always-zero bits set, i.e. another chip at
that address (:class:`ADCError`), or an I2C failure (:class:`ADCBusError`)
raise. The I/O bridge turns each of them into a latched safe-state trip.

References
----------
.. [1] Texas Instruments, "ADS111x Ultra-Small, Low-Power, I2C-Compatible,
   860-SPS, 16-Bit ADCs", SBAS444 (section 8.6 Register map, Table 8).
.. [2] Texas Instruments, "ADS101x ... 3300-SPS, 12-Bit ADCs", SBAS473.
.. [3] Klipper, ``klippy/extras/ads1x1x.py``: the same tables as dicts; a
   reading outside the valid range shuts the printer down.
.. [4] NXP, UM10204 "I2C-bus specification": 9 clocks per byte (8 data + ACK),
   START, repeated START and STOP.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Literal, Protocol

from eha.hardware.errors import HardwareError

# -- register map ------------------------------------------------------------------

#: Address-pointer values of the four registers.
REG_CONVERSION = 0x00
REG_CONFIG = 0x01
REG_LO_THRESH = 0x02
REG_HI_THRESH = 0x03

#: Power-on value of the config register (both chips): single-shot, AIN0-AIN1,
#: +-2.048 V, 128 SPS (ADS1115) / 1600 SPS (ADS1015), comparator disabled.
CONFIG_RESET = 0x8583

#: Config-register fields: name -> (shift, width).
CONFIG_FIELDS: dict[str, tuple[int, int]] = {
    "OS": (15, 1),  # write 1: start a single conversion; read 0: converting, 1: idle
    "MUX": (12, 3),  # input multiplexer
    "PGA": (9, 3),  # full-scale range
    "MODE": (8, 1),  # 0: continuous, 1: single-shot / power-down
    "DR": (5, 3),  # data rate
    "COMP_MODE": (4, 1),  # 0: traditional comparator, 1: window
    "COMP_POL": (3, 1),  # ALERT/RDY active low (0) / high (1)
    "COMP_LAT": (2, 1),  # non-latching (0) / latching (1)
    "COMP_QUE": (0, 2),  # 11: comparator disabled, ALERT/RDY high impedance
}

MODE_CONTINUOUS = 0
MODE_SINGLE = 1
COMP_QUE_DISABLE = 0b11

#: Input multiplexer codes (positive input - negative input).
MUX: dict[str, int] = {
    "AIN0-AIN1": 0b000,
    "AIN0-AIN3": 0b001,
    "AIN1-AIN3": 0b010,
    "AIN2-AIN3": 0b011,
    "AIN0": 0b100,  # single-ended: against GND
    "AIN1": 0b101,
    "AIN2": 0b110,
    "AIN3": 0b111,
}

#: Inputs (positive, negative) of each multiplexer code; ``None`` is GND.
MUX_INPUTS: dict[int, tuple[int, int | None]] = {
    0b000: (0, 1), 0b001: (0, 3), 0b010: (1, 3), 0b011: (2, 3),
    0b100: (0, None), 0b101: (1, None), 0b110: (2, None), 0b111: (3, None),
}

#: PGA code -> full-scale range, +-V (codes 101, 110, 111 are all 0.256 V).
PGA_FSR: dict[int, float] = {
    0b000: 6.144, 0b001: 4.096, 0b010: 2.048, 0b011: 1.024,
    0b100: 0.512, 0b101: 0.256, 0b110: 0.256, 0b111: 0.256,
}
#: Full-scale range, V -> the PGA code written for it.
PGA_CODE: dict[float, int] = {6.144: 0b000, 4.096: 0b001, 2.048: 0b010, 1.024: 0b011, 0.512: 0b100, 0.256: 0b101}

Model = Literal["ADS1115", "ADS1015"]

#: DR code -> samples per second, per chip.
DATA_RATES: dict[str, dict[int, int]] = {
    "ADS1115": {0b000: 8, 0b001: 16, 0b010: 32, 0b011: 64, 0b100: 128, 0b101: 250, 0b110: 475, 0b111: 860},
    "ADS1015": {0b000: 128, 0b001: 250, 0b010: 490, 0b011: 920, 0b100: 1600, 0b101: 2400, 0b110: 3300,
                0b111: 3300},
}
#: Output resolution and the left shift of the code in the conversion register.
RESOLUTION_BITS: dict[str, int] = {"ADS1115": 16, "ADS1015": 12}
CODE_SHIFT: dict[str, int] = {"ADS1115": 0, "ADS1015": 4}

#: Data-rate accuracy of the internal oscillator (datasheets: +-10 %).
DR_TOLERANCE = 0.10
#: Power-up time of single-shot mode before the conversion starts (datasheet: 25 us).
WAKEUP_S = 25e-6

#: Bus clocks of one register write: START, address+W, pointer, MSB, LSB (9 each), STOP.
WRITE_REGISTER_CLOCKS = 1 + 4 * 9 + 1
#: Bus clocks of one register read (smbus ``read_i2c_block_data``): START, address+W,
#: pointer, repeated START, address+R, MSB, LSB, STOP.
READ_REGISTER_CLOCKS = 1 + 2 * 9 + 1 + 3 * 9 + 1


def dr_code(model: Model, data_rate: int) -> int:
    """DR field for ``data_rate`` SPS; ``ValueError`` if the chip has no such rate."""
    for code, rate in DATA_RATES[model].items():
        if rate == data_rate:
            return code
    raise ValueError(f"{model} has no data rate {data_rate} SPS; valid: {sorted(set(DATA_RATES[model].values()))}")


def pga_code(full_scale: float) -> int:
    """PGA field for a full-scale range in volts; ``ValueError`` if none matches."""
    try:
        return PGA_CODE[full_scale]
    except KeyError:
        raise ValueError(f"no PGA range +-{full_scale} V; valid: {sorted(PGA_CODE)}") from None


def code_range(model: Model) -> tuple[int, int]:
    """Smallest and largest output code (right-justified)."""
    half = 1 << (RESOLUTION_BITS[model] - 1)
    return -half, half - 1


def lsb_volts(model: Model, full_scale: float) -> float:
    """Input voltage of one code: FSR / 2**(bits-1), e.g. 187.5 uV for the ADS1115 at 6.144 V."""
    return full_scale / (1 << (RESOLUTION_BITS[model] - 1))


def config_word(mux: int, pga: int, mode: int, dr: int, start: bool = True) -> int:
    """Config register value; the comparator is disabled (ALERT/RDY unused)."""
    return ((1 if start else 0) << 15) | (mux << 12) | (pga << 9) | (mode << 8) | (dr << 5) | COMP_QUE_DISABLE


def config_field(word: int, name: str) -> int:
    """Extract field ``name`` (:data:`CONFIG_FIELDS`) from a config word."""
    shift, width = CONFIG_FIELDS[name]
    return (word >> shift) & ((1 << width) - 1)


def to_register(code: int, model: Model) -> int:
    """Right-justified signed code -> the 16-bit conversion-register content."""
    return (code << CODE_SHIFT[model]) & 0xFFFF


def from_register(raw: int, model: Model) -> int:
    """16-bit conversion-register content -> right-justified signed code."""
    signed = raw - 0x10000 if raw & 0x8000 else raw
    return signed >> CODE_SHIFT[model]


# -- timing ------------------------------------------------------------------------


def conversion_time(data_rate: int) -> float:
    """Nominal conversion time, s (one period of the data rate)."""
    return 1.0 / data_rate


def worst_conversion_time(data_rate: int) -> float:
    """Single-shot wake-up plus a conversion on an oscillator 10 % slow, s."""
    return (1.0 + DR_TOLERANCE) / data_rate + WAKEUP_S


def single_shot_timeout(data_rate: int, factor: float = 2.0) -> float:
    """How long to poll for conversion-ready before declaring the chip dead, s."""
    return factor * worst_conversion_time(data_rate)


def sample_budget(
    data_rate: int,
    n_channels: int,
    mode: Literal["single_shot", "continuous"],
    i2c_hz: float,
    polls: int = 2,
) -> float:
    """Worst-case bus plus conversion time to read ``n_channels`` once, s.

    Single-shot, per channel in turn: write the config (start), the worst-case
    conversion, ``polls`` config reads for OS, one conversion read. Continuous
    (one channel per chip, the chip converting all the time): one conversion
    read per channel. Kernel and interpreter time are not included: the
    caller keeps a margin for them.
    """
    read = READ_REGISTER_CLOCKS / i2c_hz
    if mode == "continuous":
        return n_channels * read
    write = WRITE_REGISTER_CLOCKS / i2c_hz
    return n_channels * (write + worst_conversion_time(data_rate) + polls * read + read)


# -- errors ------------------------------------------------------------------------


class ADCError(HardwareError):
    """A reading that must not be used; the message says why."""


class ADCTimeout(ADCError):
    """The conversion did not finish within the bound computed from the data rate."""


class ADCClipping(ADCError):
    """The code is at an end of the range: input beyond the PGA range or an open wire."""


class ADCBusError(ADCError):
    """The I2C transaction failed (no acknowledge, bus error); the ``OSError`` is chained."""


# -- driver ------------------------------------------------------------------------


class SMBusLike(Protocol):
    """The part of :class:`smbus2.SMBus` the driver uses."""

    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force: bool | None = None) -> list[int]: ...

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: Sequence[int], force: bool | None = None) -> None: ...


class ADS1x15:
    """One ADS1115 or ADS1015 on an SMBus-like bus.

    Parameters
    ----------
    bus : SMBusLike
        ``smbus2.SMBus`` or :class:`eha.hardware.fake_ads1x15.FakeADS1x15Bus`.
    address : int
        7-bit I2C address (0x48-0x4B by the ADDR pin).
    model : {"ADS1115", "ADS1015"}
    data_rate : int
        Samples per second; must be one of the chip's rates.
    clock, sleep : callable
        Monotonic clock (s) and sleep; injected so that a fake bus with a
        virtual clock runs the driver without waiting.
    timeout_factor : float
        Poll for conversion-ready up to this many worst-case conversion times.

    Examples
    --------
    >>> from eha.hardware.fake_ads1x15 import FakeADS1x15Bus, VirtualClock
    >>> clock = VirtualClock()
    >>> bus = FakeADS1x15Bus({0x48: "ADS1115"}, {0x48: {0: lambda t: 1.5}}, clock=clock)
    >>> adc = ADS1x15(bus, 0x48, "ADS1115", 860, clock=clock, sleep=clock.sleep)
    >>> adc.read_single(MUX["AIN0"], 6.144)
    8000
    """

    def __init__(
        self,
        bus: SMBusLike,
        address: int = 0x48,
        model: Model = "ADS1115",
        data_rate: int = 860,
        clock: Callable[[], float] = time.perf_counter,
        sleep: Callable[[float], None] = time.sleep,
        timeout_factor: float = 2.0,
    ) -> None:
        self.bus, self.address, self.model = bus, address, model
        self.data_rate = data_rate
        self._dr = dr_code(model, data_rate)
        self._lo, self._hi = code_range(model)
        self._clock, self._sleep = clock, sleep
        self.timeout = single_shot_timeout(data_rate, timeout_factor)
        # Poll from the nominal conversion time on: with a slow oscillator (+10 %) and a
        # config read taking ~0.1 conversion at 860 SPS / 400 kHz, two polls are typical.
        self._first_wait = conversion_time(data_rate)
        self._poll_interval = max(conversion_time(data_rate) / 10.0, 20e-6)
        self.polls = 0  # config reads spent waiting, for the timing budget

    # -- register access (big-endian) --
    def write_register(self, register: int, value: int) -> None:
        try:
            self.bus.write_i2c_block_data(self.address, register, [(value >> 8) & 0xFF, value & 0xFF])
        except OSError as exc:
            raise ADCBusError(f"I2C write to 0x{self.address:02x} register {register} failed: {exc}") from exc

    def read_register(self, register: int) -> int:
        try:
            msb, lsb = self.bus.read_i2c_block_data(self.address, register, 2)
        except OSError as exc:
            raise ADCBusError(f"I2C read of 0x{self.address:02x} register {register} failed: {exc}") from exc
        return (msb << 8) | lsb

    # -- conversions --
    def probe(self) -> int:
        """Read the config register once (is the chip there?); return its value."""
        return self.read_register(REG_CONFIG)

    def read_single(self, mux: int, full_scale: float) -> int:
        """Start a single-shot conversion of ``mux`` at ``full_scale`` and return its code."""
        self.write_register(REG_CONFIG, config_word(mux, pga_code(full_scale), MODE_SINGLE, self._dr))
        started = self._clock()
        self._sleep(self._first_wait)
        while True:
            self.polls += 1
            if config_field(self.read_register(REG_CONFIG), "OS"):
                break
            if self._clock() - started > self.timeout:
                raise ADCTimeout(
                    f"0x{self.address:02x}: conversion not ready after {self.timeout * 1e3:.2f} ms "
                    f"({self.model} at {self.data_rate} SPS)"
                )
            self._sleep(self._poll_interval)
        return self._checked(self.read_register(REG_CONVERSION))

    def start_continuous(self, mux: int, full_scale: float) -> None:
        """Put the chip in continuous mode on ``mux``; read with :meth:`read_latest`."""
        self.write_register(REG_CONFIG, config_word(mux, pga_code(full_scale), MODE_CONTINUOUS, self._dr, start=False))

    def read_latest(self) -> int:
        """The most recent conversion result (continuous mode)."""
        return self._checked(self.read_register(REG_CONVERSION))

    def power_down(self) -> None:
        """Back to single-shot mode: the chip idles between conversions."""
        self.write_register(REG_CONFIG, CONFIG_RESET & ~0x8000)

    def _checked(self, raw: int) -> int:
        if self.model == "ADS1015" and raw & 0x000F:
            raise ADCError(f"0x{self.address:02x}: ADS1015 result 0x{raw:04x} has its low 4 bits set: "
                           "is another chip (an ADS1115?) at this address?")
        code = from_register(raw, self.model)
        if code <= self._lo or code >= self._hi:
            raise ADCClipping(f"0x{self.address:02x}: code {code} at full scale (input beyond the PGA range "
                              "or an open wire)")
        return code

    def volts(self, code: int, full_scale: float) -> float:
        """Code -> input voltage at ``full_scale``."""
        return code * lsb_volts(self.model, full_scale)


def open_smbus(bus: int):
    """The real bus ``/dev/i2c-<bus>`` (smbus2 imported here only, so laptops never need it)."""
    from smbus2 import SMBus

    return SMBus(bus)
