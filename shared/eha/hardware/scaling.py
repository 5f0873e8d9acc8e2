"""Unit conversion between the rig's signals and SI: pressures from ADC codes, position from counts.

The conversion chain is the simulator's (:mod:`eha.plant.sensors`), run
backwards: K1 Ashcroft transducer 0-3000 psi -> 1-11 V, divider
``R7/(R6+R7)`` with R6 = 6.81 kOhm, R7 = 6 kOhm (Table 3.5; eq 29 as printed,
``R6/R7 > 1``, would amplify, see ``docs/model.md``), ADC code at the
channel's PGA range. :class:`PressureChannel` builds the
:class:`~eha.plant.sensors.SensorConfig` of one channel and converts with
:func:`~eha.plant.sensors.codes_to_pressure`, so the bridge publishes exactly
what the simulator publishes for the same codes.

A voltage-output transducer has a live zero: 1 V at 0 Pa gauge and about
0.95 V at full vacuum. A reading far below it (``open_wire_v``, 0.5 V at the
transducer by default) means a broken wire or a dead transducer supply (R7
pulls the ADC input to 0 V), never a pressure, and raises :class:`SensorFault`.
"""

from __future__ import annotations

import math

from pydantic import BaseModel, ConfigDict, Field

from eha.hardware.ads1x15 import Model, lsb_volts
from eha.hardware.errors import HardwareError
from eha.plant.sensors import SensorConfig, code_to_pressure

_DEFAULTS = SensorConfig.model_fields


class SensorFault(HardwareError):
    """A reading the transducer cannot produce (open wire, missing supply)."""


class TransducerChain(BaseModel):
    """Pressure transducer and the divider in front of the ADC (section 3.3, Table 3.3/3.5)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    p_full_scale: float = Field(_DEFAULTS["p_full_scale"].default, gt=0, description="transducer full scale, Pa")
    v_zero: float = Field(_DEFAULTS["v_zero"].default, description="transducer output at 0 Pa gauge, V")
    v_full: float = Field(_DEFAULTS["v_full"].default, description="transducer output at full scale, V")
    r6: float = Field(_DEFAULTS["r6"].default, gt=0, description="divider series resistor R6 (R8), ohm")
    r7: float = Field(_DEFAULTS["r7"].default, gt=0, description="divider shunt resistor R7 (R9), ohm")
    open_wire_v: float = Field(
        0.5, description="transducer voltages below this are an open wire / missing supply, V"
    )


class PressureChannel:
    """Code -> Pa for one ADC channel.

    Parameters
    ----------
    chain : TransducerChain
    model : {"ADS1115", "ADS1015"}
    full_scale : float
        PGA range of the channel, +-V.

    Examples
    --------
    >>> ch = PressureChannel(TransducerChain(), "ADS1115", 6.144)
    >>> round(ch.to_pa(ch.to_code(5.5e5)) / 1e5, 2)
    5.5
    """

    def __init__(self, chain: TransducerChain, model: Model, full_scale: float) -> None:
        self.chain = chain
        self.sensor_config = SensorConfig(
            adc=model, adc_full_scale=full_scale, p_full_scale=chain.p_full_scale, v_zero=chain.v_zero,
            v_full=chain.v_full, r6=chain.r6, r7=chain.r7, white_std=0.0, pink_std=0.0,
        )
        self._c = self.sensor_config.to_array()
        self.lsb = lsb_volts(model, full_scale)
        self._open_wire_code = chain.open_wire_v * self.sensor_config.divider_ratio / self.lsb

    def to_pa(self, code: int) -> float:
        """Gauge pressure of an ADC code, Pa; :class:`SensorFault` below the open-wire level."""
        if code < self._open_wire_code:
            volts = code * self.lsb / self.sensor_config.divider_ratio
            raise SensorFault(f"transducer reads {volts:.3f} V, below its {self.chain.v_zero:g} V live zero "
                              f"(open wire or no supply; limit {self.chain.open_wire_v:g} V)")
        return float(code_to_pressure(code, self._c))

    def adc_volts(self, p: float) -> float:
        """Voltage at the ADC input for gauge pressure ``p`` (the forward chain), V."""
        c = self.sensor_config
        return (c.v_zero + (c.v_full - c.v_zero) * p / c.p_full_scale) * c.divider_ratio

    def to_code(self, p: float) -> int:
        """Nearest ADC code of gauge pressure ``p`` (noiseless forward chain)."""
        return math.floor(self.adc_volts(p) / self.lsb + 0.5)


def max_pressure(chain: TransducerChain, full_scale: float) -> float:
    """Highest pressure the channel can read before the ADC clips, Pa."""
    ratio = chain.r7 / (chain.r6 + chain.r7)
    return (full_scale / ratio - chain.v_zero) / (chain.v_full - chain.v_zero) * chain.p_full_scale
