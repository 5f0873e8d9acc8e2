"""A register-level emulation of ADS1115 / ADS1015 chips behind an SMBus-like interface.

The fake implements the datasheet behaviour the driver relies on, so the
driver is tested against the chip rather than against itself:

* a config write with OS = 1 in single-shot mode starts a conversion of the
  selected multiplexer input; reading the config register returns OS = 0 until
  the conversion time (``1/DR`` times ``oscillator``) has elapsed on the
  injected clock, then OS = 1;
* the conversion register holds the last finished result (a read during a
  conversion returns the previous one); in continuous mode it is refreshed
  every conversion period with the input at the end of that period;
* a result is the input voltage (a callable of time per AIN pin, or the
  difference of two for a differential mux) over the LSB of the PGA range,
  rounded, saturated at the ends of the range, and, for the ADS1015,
  12 bits left-justified by 4;
* the register bytes go over the bus MSB first; the SMBus word calls swap
  them as real SMBus hardware does (little-endian words);
* an unknown address, or an injected fault, raises ``OSError`` (EREMOTEIO,
  "Remote I/O error", what the Linux I2C driver reports for a missing ACK).
"""

from __future__ import annotations

import errno
import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

from eha.hardware.ads1x15 import (
    CONFIG_RESET,
    DATA_RATES,
    MODE_CONTINUOUS,
    MUX_INPUTS,
    PGA_FSR,
    REG_CONFIG,
    REG_CONVERSION,
    REG_HI_THRESH,
    REG_LO_THRESH,
    Model,
    code_range,
    config_field,
    lsb_volts,
    to_register,
)

Signal = Callable[[float], float]


def _ground(t: float) -> float:
    """An unconnected input pin: 0 V."""
    return 0.0


class VirtualClock:
    """A clock that only moves when slept on: runs a polling driver without waiting."""

    def __init__(self, t: float = 0.0) -> None:
        self.t = t

    def __call__(self) -> float:
        return self.t

    def sleep(self, seconds: float) -> None:
        self.t += max(seconds, 0.0)


@dataclass
class _Chip:
    model: Model
    inputs: dict[int, Signal]
    registers: dict[int, int] = field(default_factory=lambda: {
        REG_CONVERSION: 0, REG_CONFIG: CONFIG_RESET, REG_LO_THRESH: 0x8000, REG_HI_THRESH: 0x7FFF})
    busy_until: float = -math.inf
    pending: int | None = None  # conversion register value when the running conversion ends
    continuous_since: float | None = None


class FakeADS1x15Bus:
    """SMBus-like bus with emulated ADS1x15 chips.

    Parameters
    ----------
    chips : dict
        I2C address -> model.
    inputs : dict
        I2C address -> {AIN pin: callable ``volts(t)``}; missing pins read 0 V.
    clock : callable
        Time source, s (``time.perf_counter`` for a real-time fake,
        :class:`VirtualClock` for tests).
    oscillator : float
        Conversion time as a multiple of the nominal ``1/DR`` (1.1: a 10 %
        slow oscillator, the datasheet limit).

    Attributes
    ----------
    transactions : int
        Bus transactions so far (for timing budgets).
    fault : OSError or None
        When set, every transaction raises it.
    """

    def __init__(
        self,
        chips: dict[int, Model],
        inputs: dict[int, dict[int, Signal]] | None = None,
        clock: Callable[[], float] = time.perf_counter,
        oscillator: float = 1.0,
    ) -> None:
        inputs = inputs or {}
        self._chips = {addr: _Chip(model, dict(inputs.get(addr, {}))) for addr, model in chips.items()}
        self.clock = clock
        self.oscillator = oscillator
        self.transactions = 0
        self.fault: OSError | None = None

    # -- emulation --
    def set_input(self, address: int, pin: int, signal: Signal) -> None:
        self._chips[address].inputs[pin] = signal

    def inject_fault(self, exc: OSError | None = None) -> None:
        """Make every following transaction fail (``None`` clears the fault)."""
        self.fault = exc

    def _chip(self, address: int) -> _Chip:
        self.transactions += 1
        if self.fault is not None:
            raise self.fault
        chip = self._chips.get(address)
        if chip is None:
            raise OSError(errno.EREMOTEIO, f"Remote I/O error (no device at 0x{address:02x})")
        return chip

    def _period(self, chip: _Chip) -> float:
        return self.oscillator / DATA_RATES[chip.model][config_field(chip.registers[REG_CONFIG], "DR")]

    def _convert(self, chip: _Chip, t: float) -> int:
        config = chip.registers[REG_CONFIG]
        pos, neg = MUX_INPUTS[config_field(config, "MUX")]
        v = chip.inputs.get(pos, _ground)(t) - (0.0 if neg is None else chip.inputs.get(neg, _ground)(t))
        lo, hi = code_range(chip.model)
        code = min(max(math.floor(v / lsb_volts(chip.model, PGA_FSR[config_field(config, "PGA")]) + 0.5), lo), hi)
        return to_register(code, chip.model)

    def _settle(self, chip: _Chip) -> None:
        """Bring the registers up to the present time."""
        now = self.clock()
        if chip.continuous_since is not None:
            period = self._period(chip)
            n = math.floor((now - chip.continuous_since) / period)
            if n >= 1:
                chip.registers[REG_CONVERSION] = self._convert(chip, chip.continuous_since + n * period)
        elif chip.pending is not None and now >= chip.busy_until:
            chip.registers[REG_CONVERSION], chip.pending = chip.pending, None

    def _read(self, address: int, register: int) -> int:
        chip = self._chip(address)
        self._settle(chip)
        value = chip.registers[register & 0x03]
        if register & 0x03 == REG_CONFIG:
            converting = chip.continuous_since is not None or self.clock() < chip.busy_until
            value = (value & 0x7FFF) | (0 if converting else 0x8000)
        return value

    def _write(self, address: int, register: int, value: int) -> None:
        chip = self._chip(address)
        self._settle(chip)
        register &= 0x03
        if register == REG_CONVERSION:
            return  # read-only
        if register != REG_CONFIG:
            chip.registers[register] = value
            return
        chip.registers[REG_CONFIG] = value & 0x7FFF
        now = self.clock()
        if config_field(value, "MODE") == MODE_CONTINUOUS:
            chip.continuous_since, chip.pending = now, None
        else:
            chip.continuous_since = None
            # OS = 1 starts a conversion only when the device is idle (datasheet 9.6.3).
            if config_field(value, "OS") and now >= chip.busy_until:
                chip.busy_until = now + self._period(chip)
                chip.pending = self._convert(chip, now)

    # -- the smbus2 interface --
    def read_i2c_block_data(self, i2c_addr: int, register: int, length: int, force: bool | None = None) -> list[int]:
        value = self._read(i2c_addr, register)
        data = [(value >> 8) & 0xFF, value & 0xFF]
        return (data * (length // 2 + 1))[:length]

    def write_i2c_block_data(self, i2c_addr: int, register: int, data: Sequence[int], force: bool | None = None) -> None:
        if len(data) != 2:
            raise OSError(errno.EINVAL, f"ADS1x15 registers are 2 bytes, got {len(data)}")
        self._write(i2c_addr, register, (data[0] << 8) | data[1])

    def read_word_data(self, i2c_addr: int, register: int, force: bool | None = None) -> int:
        value = self._read(i2c_addr, register)
        return ((value & 0xFF) << 8) | (value >> 8)  # SMBus words arrive low byte first

    def write_word_data(self, i2c_addr: int, register: int, value: int, force: bool | None = None) -> None:
        self._write(i2c_addr, register, ((value & 0xFF) << 8) | ((value >> 8) & 0xFF))

    def close(self) -> None:
        """Nothing to release (``smbus2.SMBus`` has ``close``)."""
