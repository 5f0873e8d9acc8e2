"""The actuator-side hardware as one component with a lifecycle (as ros2_control hardware interfaces).

``configure`` opens the devices and checks that they answer, ``activate``
puts every output in its safe state and starts acquisition, ``read(t)`` returns
one :class:`Reading` in SI units, ``write(outputs)`` applies a motor voltage
and the solenoid states, ``deactivate`` returns to the safe state, ``close``
releases the devices. Every device problem surfaces as a
:class:`~eha.hardware.errors.HardwareError`.

Three layers stay apart: devices (:mod:`.ads1x15`, :mod:`.gpio`), unit
conversion (:mod:`.scaling`, :mod:`.encoder`, :mod:`.motor`) and, outside this
package, messaging (``eha.services.io_bridge``). Two implementations, chosen
by :attr:`HardwareSettings.backend`:

``pi``
    smbus2 on ``/dev/i2c-<bus>`` and lgpio (:class:`PiHardware`);
``fake``
    the register-level :class:`~eha.hardware.fake_ads1x15.FakeADS1x15Bus` and
    :class:`~eha.hardware.gpio.FakeGPIO` (:class:`FakeHardware`); the ADC
    inputs and encoder edges come from constant pressures or from an
    :class:`~eha.plant.EHAPlant` stepped in-process with the motor voltage
    and solenoid levels read back from the fake pins, so the bridge closes a
    loop without a rig.
"""

from __future__ import annotations

import errno
from abc import ABC, abstractmethod
import math
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

from pydantic import BaseModel, ConfigDict, Field, field_validator, model_validator

from eha.hardware.ads1x15 import (
    ADS1x15,
    DATA_RATES,
    MUX,
    PGA_CODE,
    Model,
    open_smbus,
    sample_budget,
    worst_conversion_time,
)
from eha.hardware.encoder import EncoderSettings, QuadratureDecoder
from eha.hardware.errors import HardwareError
from eha.hardware.fake_ads1x15 import FakeADS1x15Bus
from eha.hardware.gpio import GPIO, FakeGPIO, LgpioGPIO
from eha.hardware.motor import MotorStage
from eha.hardware.scaling import PressureChannel, TransducerChain
from eha.plant import EHAPlant, PlantParams

# -- settings ---------------------------------------------------------------------


class AdcChannel(BaseModel):
    """Where one pressure signal enters the ADC."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    address: int = Field(0x48, ge=0x48, le=0x4B, description="I2C address of the chip (ADDR pin)")
    mux: Literal[tuple(MUX)] = Field("AIN0", description="input: AIN0..AIN3 against GND, or a differential pair")
    full_scale: float = Field(6.144, description="PGA range, +-V: 6.144, 4.096, 2.048, 1.024, 0.512, 0.256")

    @field_validator("full_scale")
    @classmethod
    def _pga(cls, v: float) -> float:
        if v not in PGA_CODE:
            raise ValueError(f"no PGA range +-{v} V; valid: {sorted(PGA_CODE)}")
        return v


class AdcSettings(BaseModel):
    """The ADS1115/ADS1015 and the I2C bus."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    model: Model = Field("ADS1115", description="ADS1115 (16 bit, 8-860 SPS) or ADS1015 (12 bit, 128-3300 SPS)")
    i2c_bus: int = Field(1, ge=0, description="/dev/i2c-<n> (1 on the Pi header)")
    i2c_hz: float = Field(
        400_000, gt=0, description="bus clock set in config.txt (dtparam=i2c_arm_baudrate); used for the budget"
    )
    data_rate: int = Field(860, description="conversions per second (a rate of the chip)")
    mode: Literal["single_shot", "continuous"] = Field(
        "single_shot",
        description="single_shot: one conversion per channel per sample; continuous: each channel on its "
        "own chip converting all the time (the 1 kHz configuration)",
    )
    channel_a: AdcChannel = Field(default_factory=AdcChannel, description="p_a (cap side)")
    channel_b: AdcChannel = Field(default_factory=lambda: AdcChannel(mux="AIN1"), description="p_b (rod side)")
    timeout_factor: float = Field(2.0, ge=1.0, description="conversion-ready timeout in worst-case conversions")

    @model_validator(mode="after")
    def _check(self) -> AdcSettings:
        rates = sorted(set(DATA_RATES[self.model].values()))
        if self.data_rate not in rates:
            raise ValueError(f"{self.model} has no data rate {self.data_rate} SPS; valid: {rates}")
        if self.mode == "continuous" and self.channel_a.address == self.channel_b.address:
            raise ValueError("continuous mode converts one input per chip: put channel_a and channel_b on "
                             "different addresses (two chips, Table 3.5 U1/U2), or use single_shot")
        return self

    def budget(self) -> float:
        """Worst-case bus and conversion time of one sample (both channels), s."""
        return sample_budget(self.data_rate, 2, self.mode, self.i2c_hz)


class SolenoidSettings(BaseModel):
    """The two directional-valve solenoids (transistor stages Q1/Q2)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pin_y: int = Field(23, ge=0, le=53, description="BCM GPIO of solenoid y")
    pin_z: int = Field(24, ge=0, le=53, description="BCM GPIO of solenoid z")
    active_high: bool = Field(True, description="a high GPIO energises the solenoid (2N2222 low-side switch)")


class PwmSettings(BaseModel):
    """The motor PWM output."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    pin: int = Field(18, ge=0, le=53, description="BCM GPIO of the PWM (18: hardware PWM0)")
    frequency: float = Field(10_000.0, gt=0, le=1e6, description="PWM frequency, Hz")
    backend: Literal["hardware", "software"] = Field(
        "hardware", description="hardware: sysfs PWM channel; software: lgpio tx_pwm (jitter, <= 10 kHz)"
    )
    chip: int = Field(0, ge=0, description="sysfs pwmchip (hardware PWM)")
    channel: int = Field(0, ge=0, description="sysfs PWM channel routed to `pin` (hardware PWM)")

    @model_validator(mode="after")
    def _check(self) -> PwmSettings:
        if self.backend == "software" and self.frequency > 10_000:
            raise ValueError("lgpio software PWM runs at most 10 kHz")
        return self


class FakeSettings(BaseModel):
    """What drives the fake rig."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    source: Literal["plant", "static"] = Field(
        "plant", description="plant: an EHA plant stepped with the fake pins' outputs; static: constant inputs"
    )
    plant: PlantParams = Field(default_factory=PlantParams)
    p_a: float = Field(5.5e5, description="static: cap-side pressure, Pa")
    p_b: float = Field(5.5e5, description="static: rod-side pressure, Pa")
    i2c_fault_at_s: float | None = Field(None, ge=0, description="every I2C transaction fails from this time on")
    i2c_fault_duration_s: float = Field(math.inf, gt=0, description="... for this long")
    realtime: bool = Field(True, description="conversions take their real time (False: a virtual clock)")


class HardwareSettings(BaseModel):
    """Everything the bridge's hardware layer needs."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    backend: Literal["fake", "pi"] = Field("fake", description="pi: smbus2 + lgpio; fake: register-level fakes")
    gpio_chip: int = Field(0, ge=0, description="/dev/gpiochip<n>")
    adc: AdcSettings = Field(default_factory=AdcSettings)
    transducer: TransducerChain = Field(default_factory=TransducerChain)
    encoder: EncoderSettings = Field(default_factory=EncoderSettings)
    solenoids: SolenoidSettings = Field(default_factory=SolenoidSettings)
    pwm: PwmSettings = Field(default_factory=PwmSettings)
    motor: MotorStage = Field(default_factory=MotorStage)
    fake: FakeSettings = Field(default_factory=FakeSettings)

    @model_validator(mode="after")
    def _pins(self) -> HardwareSettings:
        pins = [self.encoder.pin_a, self.encoder.pin_b, self.solenoids.pin_y, self.solenoids.pin_z, self.pwm.pin]
        if len(set(pins)) != len(pins):
            raise ValueError(f"GPIO pins must differ: encoder A/B, solenoid y/z, PWM = {pins}")
        return self

    def check_rate(self, rate_hz: float, budget_fraction: float) -> None:
        """Refuse a sample rate the ADC cannot serve; ``ValueError`` says what would."""
        adc, period = self.adc, 1.0 / rate_hz
        budget = adc.budget()
        if adc.mode == "continuous" and adc.data_rate < rate_hz:
            raise ValueError(f"continuous mode at {adc.data_rate} SPS would repeat conversions at {rate_hz:g} Hz: "
                             f"set adc.data_rate >= {rate_hz:g}")
        if budget > budget_fraction * period:
            fastest = max(DATA_RATES["ADS1015"].values())
            raise ValueError(
                f"{rate_hz:g} Hz leaves {period * 1e3:.3f} ms per sample; two {adc.mode} conversions on the "
                f"{adc.model} at {adc.data_rate} SPS over I2C at {adc.i2c_hz / 1e3:g} kHz need "
                f"{budget * 1e3:.3f} ms (at most {budget_fraction:.0%} of the period is allowed). "
                f"Lower rate_hz, raise adc.data_rate, or for 1 kHz use two ADS1015 chips in continuous mode "
                f"at {fastest} SPS (docs/io_bridge.md)"
            )


# -- the component ---------------------------------------------------------------


@dataclass(frozen=True)
class Reading:
    """One sample of the rig in raw and SI units."""

    t: float
    code_a: int
    code_b: int
    count: int
    p_a: float
    p_b: float
    x: float
    encoder_errors: int


@dataclass(frozen=True)
class Outputs:
    """Motor voltage and solenoid states."""

    u: float
    sol_y: bool
    sol_z: bool


SAFE_OUTPUTS = Outputs(0.0, False, False)


class Hardware(ABC):
    """The actuator side over injected devices; subclasses open them (:meth:`_open`).

    Parameters
    ----------
    settings : HardwareSettings
    clock, sleep : callable
        Time source and sleep for the ADC's conversion-ready polling.
    """

    def __init__(self, settings: HardwareSettings, clock: Callable[[], float] = time.perf_counter,
                 sleep: Callable[[float], None] = time.sleep) -> None:
        self.settings = settings
        self.clock, self.sleep = clock, sleep
        adc = settings.adc
        self.scale_a = PressureChannel(settings.transducer, adc.model, adc.channel_a.full_scale)
        self.scale_b = PressureChannel(settings.transducer, adc.model, adc.channel_b.full_scale)
        self.decoder = QuadratureDecoder(invert=settings.encoder.invert)
        self.motor = settings.motor
        self.bus = None
        self.gpio: GPIO | None = None
        self._adcs: dict[int, ADS1x15] = {}
        self.applied = SAFE_OUTPUTS
        self.duty = settings.motor.zero_duty
        self.active = False

    @abstractmethod
    def _open(self) -> tuple[object, GPIO]:
        """Open the bus and the GPIO backend."""

    # -- lifecycle --
    def configure(self) -> None:
        """Open the devices, check that every ADC answers, claim the outputs in their safe state."""
        s = self.settings
        self.bus, self.gpio = self._open()
        for address in {s.adc.channel_a.address, s.adc.channel_b.address}:
            adc = ADS1x15(self.bus, address, s.adc.model, s.adc.data_rate, self.clock, self.sleep,
                          s.adc.timeout_factor)
            adc.probe()
            self._adcs[address] = adc
        off = 0 if s.solenoids.active_high else 1
        self.gpio.claim_output(s.solenoids.pin_y, off)
        self.gpio.claim_output(s.solenoids.pin_z, off)

    def activate(self) -> None:
        """Safe outputs (PWM at the zero-volt duty), encoder edges on, continuous conversions started."""
        s, gpio = self.settings, self.gpio
        self.gpio.start_pwm(s.pwm.pin, s.pwm.frequency, self.motor.zero_duty)
        self.write(SAFE_OUTPUTS)
        a, b = s.encoder.pin_a, s.encoder.pin_b
        self.decoder = QuadratureDecoder(gpio.read(a), gpio.read(b), invert=s.encoder.invert)
        gpio.watch(a, lambda _pin, level: self.decoder.edge(0, level))
        gpio.watch(b, lambda _pin, level: self.decoder.edge(1, level))
        if s.adc.mode == "continuous":
            for ch in (s.adc.channel_a, s.adc.channel_b):
                self._adcs[ch.address].start_continuous(MUX[ch.mux], ch.full_scale)
            # The conversion register holds the power-on 0 until the first conversion ends.
            self.sleep(worst_conversion_time(s.adc.data_rate))
        self.active = True

    def _code(self, ch: AdcChannel) -> int:
        adc = self._adcs[ch.address]
        if self.settings.adc.mode == "continuous":
            return adc.read_latest()
        return adc.read_single(MUX[ch.mux], ch.full_scale)

    def read(self, t: float) -> Reading:
        """Both pressures and the rod position at time ``t``."""
        s = self.settings
        code_a = self._code(s.adc.channel_a)
        code_b = self._code(s.adc.channel_b)
        count = self.decoder.count
        return Reading(
            t=t, code_a=code_a, code_b=code_b, count=count,
            p_a=self.scale_a.to_pa(code_a), p_b=self.scale_b.to_pa(code_b),
            x=count * s.encoder.resolution, encoder_errors=self.decoder.errors,
        )

    def write(self, out: Outputs) -> Outputs:
        """Apply ``out``; return what was applied (the motor voltage clamped to the stage's range)."""
        s, gpio = self.settings, self.gpio
        if out.sol_y and out.sol_z:
            raise ValueError("both solenoids energised")
        u = float(self.motor.clamp(out.u))
        duty = float(self.motor.duty(u))
        gpio.set_duty(s.pwm.pin, duty)
        self.duty = duty
        on = 1 if s.solenoids.active_high else 0
        # De-energise before energising, so that both are never on at once.
        order = [(s.solenoids.pin_y, out.sol_y), (s.solenoids.pin_z, out.sol_z)]
        for pin, energised in sorted(order, key=lambda item: item[1]):
            gpio.write(pin, on if energised else 1 - on)
        self.applied = Outputs(u, out.sol_y, out.sol_z)
        return self.applied

    def output_levels(self) -> dict[str, int]:
        """Solenoid GPIO levels as read back from the pins, and the PWM duty last set (ppm)."""
        s = self.settings.solenoids
        return {"gpio_sol_y": self.gpio.read(s.pin_y), "gpio_sol_z": self.gpio.read(s.pin_z),
                "pwm_duty_ppm": round(self.duty * 1e6)}

    def deactivate(self) -> None:
        """Motor 0 V and solenoids off; the PWM keeps running at the zero-volt duty (stopped, it gives -6.7 V)."""
        if self.gpio is None:
            return
        try:
            self.write(SAFE_OUTPUTS)
        finally:
            self.active = False
            for adc in self._adcs.values():
                try:
                    adc.power_down()
                except HardwareError:
                    pass  # the outputs are safe; an ADC that no longer answers needs no power-down

    def close(self) -> None:
        """Release the devices."""
        if self.gpio is not None:
            self.gpio.close()
        close = getattr(self.bus, "close", None)
        if close is not None:
            close()


class PiHardware(Hardware):
    """The Raspberry Pi: smbus2 on ``/dev/i2c-<bus>`` and lgpio."""

    def _open(self) -> tuple[object, GPIO]:
        s = self.settings
        try:
            bus = open_smbus(s.adc.i2c_bus)
        except OSError as exc:
            raise HardwareError(f"cannot open /dev/i2c-{s.adc.i2c_bus}: {exc} (is I2C enabled?)") from exc
        return bus, LgpioGPIO(s.gpio_chip, s.pwm.backend, s.pwm.chip, s.pwm.channel)


class FakeHardware(Hardware):
    """Register-level fakes, driven by constant pressures or an in-process plant.

    Parameters
    ----------
    settings : HardwareSettings
    clock, sleep : callable
        For the fake chips as well as the driver; ``fake.realtime = False``
        in the settings selects a :class:`~eha.hardware.fake_ads1x15.VirtualClock`.
    pressures : callable, optional
        ``pressures(t) -> (p_a, p_b)`` in Pa, replacing ``fake.source``.

    Attributes
    ----------
    plant : EHAPlant or None
        The plant (``fake.source = "plant"``); stepped in :meth:`read` with the
        motor voltage and solenoid levels read back from the fake pins.
    """

    def __init__(self, settings: HardwareSettings, clock: Callable[[], float] | None = None,
                 sleep: Callable[[float], None] | None = None,
                 pressures: Callable[[float], tuple[float, float]] | None = None) -> None:
        if clock is None:
            if settings.fake.realtime:
                clock, sleep = time.perf_counter, time.sleep
            else:
                from eha.hardware.fake_ads1x15 import VirtualClock

                clock = VirtualClock()
                sleep = clock.sleep
        super().__init__(settings, clock, sleep or time.sleep)
        fake = settings.fake
        self.plant = EHAPlant(fake.plant) if pressures is None and fake.source == "plant" else None
        self._pressures = pressures
        self._t_plant: float | None = None
        self._p = (fake.p_a, fake.p_b)

    def _open(self) -> tuple[FakeADS1x15Bus, FakeGPIO]:
        if self.plant is not None:
            # Compile/load the plant kernels now rather than in the first sample period.
            EHAPlant(self.settings.fake.plant).step(0.0, 1e-3, 0.0, False, False)
        s = self.settings.adc
        chips = {s.channel_a.address: s.model, s.channel_b.address: s.model}
        bus = FakeADS1x15Bus(chips, clock=self.clock)
        # Each channel's pressure on its mux's positive pin (a differential mux sees it against 0 V).
        for ch, scale, index in ((s.channel_a, self.scale_a, 0), (s.channel_b, self.scale_b, 1)):
            pin = int(ch.mux[3])
            bus.set_input(ch.address, pin, lambda _t, scale=scale, index=index: scale.adc_volts(self._p[index]))
        return bus, FakeGPIO()

    def output_levels(self) -> dict[str, int]:
        """As :meth:`Hardware.output_levels`, with the duty read back from the fake PWM pin."""
        levels = super().output_levels()
        levels["pwm_duty_ppm"] = round(self.gpio.duty(self.settings.pwm.pin) * 1e6)
        return levels

    def _plant_inputs(self) -> tuple[float, bool, bool]:
        s, gpio = self.settings, self.gpio
        on = 1 if s.solenoids.active_high else 0
        u = float(self.motor.volts(gpio.duty(s.pwm.pin)))
        return u, gpio.read(s.solenoids.pin_y) == on, gpio.read(s.solenoids.pin_z) == on

    def _move_encoder(self, x: float) -> None:
        """Fire the Gray-code edges that take the fake encoder lines to position ``x``."""
        s = self.settings.encoder
        sign = -1 if s.invert else 1
        target = math.floor(x / s.resolution + 0.5)
        gray = (0b00, 0b10, 0b11, 0b01)  # forward sequence of (A << 1) | B
        while (step := target - self.decoder.count) != 0:
            phase = gray.index(self.decoder.state)
            new = gray[(phase + (1 if step * sign > 0 else -1)) % 4]
            changed = new ^ self.decoder.state
            pin = s.pin_a if changed & 0b10 else s.pin_b
            self.gpio.fire_edge(pin, (new >> (1 if pin == s.pin_a else 0)) & 1)

    def read(self, t: float) -> Reading:
        fake = self.settings.fake
        if fake.i2c_fault_at_s is not None:
            in_fault = fake.i2c_fault_at_s <= t < fake.i2c_fault_at_s + fake.i2c_fault_duration_s
            self.bus.inject_fault(OSError(errno.EREMOTEIO, "Remote I/O error (injected)") if in_fault else None)
        if self._pressures is not None:
            self._p = self._pressures(t)
        elif self.plant is not None:
            if self._t_plant is not None and t > self._t_plant:
                self.plant.step(self._t_plant, t - self._t_plant, *self._plant_inputs())
            self._t_plant = t
            self._p = (self.plant.p_a, self.plant.p_b)
            self._move_encoder(self.plant.position)
        return super().read(t)


def make_hardware(settings: HardwareSettings) -> Hardware:
    """The implementation selected by ``settings.backend``."""
    return PiHardware(settings) if settings.backend == "pi" else FakeHardware(settings)
