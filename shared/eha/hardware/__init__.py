"""Raspberry Pi I/O of the rig (thesis section 3.3): ADC, encoder, solenoids, motor PWM.

Public API
----------
ADS1x15, FakeADS1x15Bus, VirtualClock, sample_budget and the register tables
    The pressure ADC and its register-level fake (:mod:`.ads1x15`, :mod:`.fake_ads1x15`).
PressureChannel, TransducerChain
    ADC code <-> Pa, the inverse of the simulator's sensor chain (:mod:`.scaling`).
QuadratureDecoder, EncoderSettings
    x4 encoder decoding (:mod:`.encoder`).
MotorStage
    Eq 31 and its inverse, with calibration and clamp (:mod:`.motor`).
GPIO, FakeGPIO, LgpioGPIO, SysfsPWM
    Pins and PWM (:mod:`.gpio`).
Hardware, PiHardware, FakeHardware, HardwareSettings, make_hardware
    The component the I/O bridge service drives (:mod:`.interface`).

Nothing here imports smbus2 or lgpio until a real device is opened.
"""

from eha.hardware.ads1x15 import (
    ADCBusError,
    ADCClipping,
    ADCError,
    ADCTimeout,
    ADS1x15,
    sample_budget,
)
from eha.hardware.encoder import EncoderSettings, QuadratureDecoder
from eha.hardware.errors import HardwareError
from eha.hardware.fake_ads1x15 import FakeADS1x15Bus, VirtualClock
from eha.hardware.gpio import GPIO, FakeGPIO, GPIOError, LgpioGPIO, SysfsPWM
from eha.hardware.interface import (
    SAFE_OUTPUTS,
    FakeHardware,
    Hardware,
    HardwareSettings,
    Outputs,
    PiHardware,
    Reading,
    make_hardware,
)
from eha.hardware.motor import MotorStage
from eha.hardware.scaling import PressureChannel, SensorFault, TransducerChain

__all__ = [
    "ADCBusError",
    "ADCClipping",
    "ADCError",
    "ADCTimeout",
    "ADS1x15",
    "EncoderSettings",
    "FakeADS1x15Bus",
    "FakeGPIO",
    "FakeHardware",
    "GPIO",
    "GPIOError",
    "Hardware",
    "HardwareError",
    "HardwareSettings",
    "LgpioGPIO",
    "MotorStage",
    "Outputs",
    "PiHardware",
    "PressureChannel",
    "QuadratureDecoder",
    "Reading",
    "SAFE_OUTPUTS",
    "SensorFault",
    "SysfsPWM",
    "TransducerChain",
    "VirtualClock",
    "make_hardware",
    "sample_budget",
]
