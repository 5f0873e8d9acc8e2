"""Motor command: PWM duty -> RC low-pass -> op-amp stage of eq 31 -> motor driver input.

The filtered PWM level ``V_in = duty * V_pwm`` (0-3.3 V) is shifted and scaled
by the op-amp stage of eq 31,

    V_out = V_in * R3/R1 + V_comp * R3/R2,

which with R1 = 6 kOhm, R2 = 18 kOhm, R3 = 24 kOhm, V_comp = -5 V (Table 3.5)
is ``4 V_in - 6.667 V``: -6.667 V at duty 0, +6.533 V at duty 1, 0 V at duty
0.5051 (ERRATA "Hardware": not the quoted +-6.4 V). Resistor tolerances and
the regulator's V_comp move both gain and offset, so a two-point calibration
(two duties and the voltages measured at the motor-driver input) replaces the
nominal line, and every command is clamped to ``v_limit`` and to what the
stage can reach.

Note the failure direction of this circuit: a PWM output that stops low
(process killed, software PWM thread gone) gives duty 0, i.e. **full negative
voltage**, not 0 V. The bridge therefore never stops the PWM: its safe state
is the zero-volt duty, and the motor driver's own enable should be wired to
a watchdog (docs/io_bridge.md).
"""

from __future__ import annotations

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, model_validator


class MotorStage(BaseModel):
    """The PWM-to-motor-voltage stage and its calibration (eq 31)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    r1: float = Field(6000.0, gt=0, description="input resistor R1, ohm")
    r2: float = Field(18000.0, gt=0, description="offset resistor R2, ohm")
    r3: float = Field(24000.0, gt=0, description="feedback resistor R3, ohm")
    v_comp: float = Field(-5.0, description="compensating voltage V_comp, V (the -5 V regulator)")
    v_pwm: float = Field(3.3, gt=0, description="PWM high level = filter output at duty 1, V")
    calibration: tuple[tuple[float, float], tuple[float, float]] | None = Field(
        None,
        description="two measured points ((duty1, volts1), (duty2, volts2)) replacing the nominal line",
    )
    v_limit: float = Field(6.4, gt=0, description="command clamp, +-V (the motor driver's input range)")
    duty_bits: int | None = Field(
        None, ge=1, le=32, description="quantise the duty to 2**bits steps (the thesis's PWM: 10); None: do not"
    )

    @model_validator(mode="after")
    def _check(self) -> MotorStage:
        if self.calibration is not None:
            (d1, _), (d2, _) = self.calibration
            if d1 == d2 or not (0.0 <= d1 <= 1.0 and 0.0 <= d2 <= 1.0):
                raise ValueError("calibration needs two different duties in [0, 1]")
        if self.gain == 0.0:
            raise ValueError("the stage has zero gain")
        lo, hi = self.reach
        if not lo <= 0.0 <= hi:
            raise ValueError(f"the stage spans {lo:.3f} .. {hi:.3f} V and cannot output 0 V (no safe state)")
        return self

    @property
    def gain(self) -> float:
        """Output volts per unit duty."""
        if self.calibration is not None:
            (d1, v1), (d2, v2) = self.calibration
            return (v2 - v1) / (d2 - d1)
        return self.v_pwm * self.r3 / self.r1

    @property
    def offset(self) -> float:
        """Output volts at duty 0."""
        if self.calibration is not None:
            (d1, v1), _ = self.calibration
            return v1 - self.gain * d1
        return self.v_comp * self.r3 / self.r2

    @property
    def reach(self) -> tuple[float, float]:
        """Lowest and highest output over duty 0..1, V."""
        a, b = self.offset, self.offset + self.gain
        return min(a, b), max(a, b)

    @property
    def output_range(self) -> tuple[float, float]:
        """The commandable range: the reach clamped to +-``v_limit``, V."""
        lo, hi = self.reach
        return max(lo, -self.v_limit), min(hi, self.v_limit)

    def clamp(self, volts):
        """Clamp a command to :attr:`output_range`."""
        lo, hi = self.output_range
        return np.clip(volts, lo, hi)

    def duty(self, volts):
        """Duty (0..1) that produces ``volts`` after clamping: the inverse of eq 31."""
        d = np.clip((self.clamp(volts) - self.offset) / self.gain, 0.0, 1.0)
        if self.duty_bits is not None:
            steps = float(1 << self.duty_bits)
            d = np.round(d * steps) / steps
        return d

    def volts(self, duty):
        """Output voltage of a duty (eq 31, or the calibration line)."""
        return self.offset + self.gain * np.clip(duty, 0.0, 1.0)

    @property
    def zero_duty(self) -> float:
        """The duty of the safe state, 0 V out."""
        return float(self.duty(0.0))
