"""Sensor chain of the rig: pressure transducers, divider, ADC, encoder, noise.

Both directions are provided as pure functions:

* physical -> codes (used by the simulator): pressure (Pa, gauge) ->
  transducer voltage (0-3000 psi -> 1-11 V) -> resistive divider
  ``R7/(R6+R7)`` -> ADC code (ADS1115 16 bit or ADS1015 12 bit at the
  +-6.144 V range); piston position -> encoder count (0.03 mm per count);
* codes -> physical (used by the Raspberry Pi I/O bridge *and* by every
  consumer of simulated data, so the simulator publishes exactly what the
  bridge publishes).

Measurement noise is added in pressure units before the transducer: white
Gaussian noise plus pink (1/f) noise from Paul Kellet's refined IIR filter
driven by white noise (seven states per channel, O(1) per sample).  All
randomness comes from a seeded :class:`numpy.random.Generator`, four standard
normals per sample in the fixed order ``[white_a, white_b, pink_a, pink_b]``,
so a sample-by-sample :class:`SensorModel` and the batch closed loop of
:mod:`eha.sim.closed_loop` produce identical codes from the same seed.

References
----------
.. [1] Thesis, section 3.3 (Table 3.3, eq 29, ADC error budget).
.. [2] Texas Instruments, ADS1115 / ADS1015 datasheets (FSR +-6.144 V:
   LSB 187.5 uV / 3 mV).
.. [3] P. Kellet, "Filter to make pink noise from white", music-dsp archive
   (1999): refined method, 1/f within 0.05 dB above ~ fs/4900.
"""

from __future__ import annotations

import math
from typing import Literal

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field

from eha.plant.params import PSI

ADC_BITS = {"ADS1115": 16, "ADS1015": 12}

# Kellet refined pink filter: six one-pole sections, a one-sample delayed tap
# and a direct tap.
_PINK_POLES = np.array([0.99886, 0.99332, 0.96900, 0.86650, 0.55000, -0.7616])
_PINK_GAINS = np.array([0.0555179, 0.0750759, 0.1538520, 0.3104856, 0.5329522, -0.0168980])
_PINK_DELAYED = 0.115926
_PINK_DIRECT = 0.5362


def _pink_rms() -> float:
    """Stationary RMS of the Kellet filter driven by unit white noise."""
    n = np.arange(40000)
    # 0.99886**40000 ~ 1e-20: the truncated tail is negligible.
    h = (_PINK_GAINS[:, None] * _PINK_POLES[:, None] ** n[None, :]).sum(axis=0)
    h[0] += _PINK_DIRECT
    h[1] += _PINK_DELAYED
    return float(np.sqrt(np.sum(h * h)))


PINK_RMS = _pink_rms()
"""RMS of the un-normalised pink filter output for unit-variance white input."""

N_PINK_STATE = 7
"""Pink filter states per channel: six pole sections and the delayed tap."""

# Slots of the flat sensor configuration array used by the numba kernels.
S_P_FULL = 0  # transducer full scale, Pa
S_V_ZERO = 1  # transducer output at 0 Pa, V
S_V_SPAN = 2  # transducer output span, V
S_DIVIDER = 3  # divider ratio R7/(R6+R7)
S_LSB = 4  # ADC LSB, V
S_CODE_MIN = 5
S_CODE_MAX = 6
S_WHITE = 7  # white noise std, Pa
S_PINK = 8  # pink noise std, Pa (already divided by PINK_RMS)
S_ENC_RES = 9  # encoder resolution, m/count
N_SENSOR = 10


class SensorConfig(BaseModel):
    """Configuration of the measurement chain (section 3.3 of the thesis)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    adc: Literal["ADS1115", "ADS1015"] = Field(
        "ADS1015",
        description="ADC chip. ADS1115: 16 bit, <= 860 SPS; ADS1015: 12 bit, <= 3300 SPS "
        "(ERRATA: two channels at 1 kHz need the ADS1015).",
    )
    adc_full_scale: float = Field(6.144, gt=0, description="ADC full-scale range +-V (PGA 2/3).")
    p_full_scale: float = Field(
        3000.0 * PSI, gt=0, description="Transducer full scale, Pa (K1 Ashcroft, 3000 psi)."
    )
    v_zero: float = Field(1.0, description="Transducer output at 0 Pa gauge, V (Table 3.3).")
    v_full: float = Field(11.0, description="Transducer output at full scale, V (Table 3.3).")
    r6: float = Field(6810.0, gt=0, description="Divider series resistor R6, ohm (Table 3.5).")
    r7: float = Field(
        6000.0,
        gt=0,
        description="Divider shunt resistor R7, ohm (Table 3.5). Eq 29 as printed (R6/R7 > 1) "
        "would amplify; the divider ratio is R7/(R6+R7) = 0.468 (docs/model.md).",
    )
    white_std: float = Field(10e3, ge=0, description="White pressure noise std, Pa.")
    pink_std: float = Field(
        31.6e3,
        ge=0,
        description="Pink (1/f) pressure noise std, Pa (ch. 5 'power 0.001' read as MPa^2).",
    )
    encoder_resolution: float = Field(
        0.03e-3, gt=0, description="Encoder resolution at the piston, m/count (section 3.3)."
    )

    @property
    def divider_ratio(self) -> float:
        """Voltage ratio of the divider in front of the ADC."""
        return self.r7 / (self.r6 + self.r7)

    @property
    def lsb(self) -> float:
        """ADC LSB in volts: 187.5 uV (ADS1115) or 3 mV (ADS1015) at +-6.144 V."""
        return self.adc_full_scale / 2 ** (ADC_BITS[self.adc] - 1)

    @property
    def code_range(self) -> tuple[int, int]:
        """Smallest and largest ADC output code."""
        half = 2 ** (ADC_BITS[self.adc] - 1)
        return -half, half - 1

    @property
    def pressure_lsb(self) -> float:
        """Pressure corresponding to one ADC code, Pa."""
        return self.lsb / self.divider_ratio / (self.v_full - self.v_zero) * self.p_full_scale

    def to_array(self) -> np.ndarray:
        """Flat ``float64`` array for the numba kernels (slots ``S_*``)."""
        c = np.empty(N_SENSOR)
        lo, hi = self.code_range
        c[S_P_FULL] = self.p_full_scale
        c[S_V_ZERO] = self.v_zero
        c[S_V_SPAN] = self.v_full - self.v_zero
        c[S_DIVIDER] = self.divider_ratio
        c[S_LSB] = self.lsb
        c[S_CODE_MIN] = lo
        c[S_CODE_MAX] = hi
        c[S_WHITE] = self.white_std
        c[S_PINK] = self.pink_std / PINK_RMS
        c[S_ENC_RES] = self.encoder_resolution
        return c


# --- scalar kernels (shared by SensorModel and the closed loop) ---------------


@njit(cache=True, error_model="numpy")
def pressure_to_code(p, c):
    """Pressure (Pa) -> ADC code, rounded to nearest and clipped to the ADC range."""
    volts = (c[S_V_ZERO] + c[S_V_SPAN] * p / c[S_P_FULL]) * c[S_DIVIDER]
    code = math.floor(volts / c[S_LSB] + 0.5)
    return min(max(code, c[S_CODE_MIN]), c[S_CODE_MAX])


@njit(cache=True, error_model="numpy")
def code_to_pressure(code, c):
    """ADC code -> pressure (Pa); exact inverse of the transfer at code centres."""
    volts = code * c[S_LSB] / c[S_DIVIDER]
    return (volts - c[S_V_ZERO]) / c[S_V_SPAN] * c[S_P_FULL]


@njit(cache=True, error_model="numpy")
def position_to_count(x, c):
    """Piston position from home (m) -> encoder count (nearest)."""
    return math.floor(x / c[S_ENC_RES] + 0.5)


@njit(cache=True, error_model="numpy")
def count_to_position(count, c):
    """Encoder count -> piston position from home, m."""
    return count * c[S_ENC_RES]


@njit(cache=True, error_model="numpy")
def pink_step(state, w):
    """One sample of Kellet's refined pink filter; ``state`` (7,) updated in place."""
    state[0] = 0.99886 * state[0] + w * 0.0555179
    state[1] = 0.99332 * state[1] + w * 0.0750759
    state[2] = 0.96900 * state[2] + w * 0.1538520
    state[3] = 0.86650 * state[3] + w * 0.3104856
    state[4] = 0.55000 * state[4] + w * 0.5329522
    state[5] = -0.7616 * state[5] - w * 0.0168980
    out = state[0] + state[1] + state[2] + state[3] + state[4] + state[5] + state[6] + w * 0.5362
    state[6] = w * 0.115926
    return out


@njit(cache=True, error_model="numpy")
def sense(p_a, p_b, x_p, normals, pink_a, pink_b, c):
    """Noisy codes for one sample.

    Parameters
    ----------
    p_a, p_b : float
        True chamber pressures, Pa.
    x_p : float
        True piston position, m.
    normals : ndarray, shape (4,)
        Standard normals ``[white_a, white_b, pink_a, pink_b]``.
    pink_a, pink_b : ndarray, shape (7,)
        Pink filter states, updated in place.
    c : ndarray
        Sensor configuration array (:meth:`SensorConfig.to_array`).

    Returns
    -------
    tuple of float
        ``(code_a, code_b, encoder_count)`` (integral values).
    """
    na = c[S_WHITE] * normals[0] + c[S_PINK] * pink_step(pink_a, normals[2])
    nb = c[S_WHITE] * normals[1] + c[S_PINK] * pink_step(pink_b, normals[3])
    return (
        pressure_to_code(p_a + na, c),
        pressure_to_code(p_b + nb, c),
        position_to_count(x_p, c),
    )


# --- vectorised conversions --------------------------------------------------


def pressure_to_codes(p, config: SensorConfig) -> np.ndarray:
    """Vectorised noiseless pressure (Pa) -> ADC codes (int64)."""
    c = config.to_array()
    volts = (c[S_V_ZERO] + c[S_V_SPAN] * np.asarray(p, dtype=np.float64) / c[S_P_FULL]) * c[
        S_DIVIDER
    ]
    code = np.floor(volts / c[S_LSB] + 0.5)
    return np.clip(code, c[S_CODE_MIN], c[S_CODE_MAX]).astype(np.int64)


def codes_to_pressure(code, config: SensorConfig) -> np.ndarray:
    """Vectorised ADC codes -> pressure (Pa); the I/O bridge's conversion."""
    c = config.to_array()
    volts = np.asarray(code, dtype=np.float64) * c[S_LSB] / c[S_DIVIDER]
    return (volts - c[S_V_ZERO]) / c[S_V_SPAN] * c[S_P_FULL]


def positions_to_counts(x, config: SensorConfig) -> np.ndarray:
    """Vectorised piston position (m) -> encoder counts (int64)."""
    return np.floor(np.asarray(x, dtype=np.float64) / config.encoder_resolution + 0.5).astype(
        np.int64
    )


def counts_to_position(count, config: SensorConfig) -> np.ndarray:
    """Vectorised encoder counts -> piston position (m); the I/O bridge's conversion."""
    return np.asarray(count, dtype=np.float64) * config.encoder_resolution


class SensorModel:
    """Sample-by-sample simulated sensors with reproducible noise.

    Parameters
    ----------
    config : SensorConfig
        Measurement chain.
    seed : int or None
        Seed of the :class:`numpy.random.Generator` (PCG64).  Identical seeds
        give identical code sequences.

    Examples
    --------
    >>> s = SensorModel(SensorConfig(white_std=0.0, pink_std=0.0), seed=1)
    >>> ca, cb, n = s.sample(0.0, 5.5e5, 5.5e5, 0.0015)
    >>> n, round(s.to_physical(ca, cb, n)[0] / 1e5, 1)
    (50, 5.5)
    """

    def __init__(self, config: SensorConfig | None = None, seed: int | None = 0):
        self.config = config if config is not None else SensorConfig()
        self.seed = seed
        self._c = self.config.to_array()
        self.reset()

    def reset(self) -> None:
        """Restart the noise streams from the seed."""
        self.rng = np.random.default_rng(self.seed)
        self._pink_a = np.zeros(N_PINK_STATE)
        self._pink_b = np.zeros(N_PINK_STATE)

    def sample(self, t: float, p_a: float, p_b: float, x_p: float) -> tuple[int, int, int]:
        """Codes ``(adc_code_a, adc_code_b, encoder_count)`` for the true values at ``t``.

        The sensors are memoryless apart from the noise streams, so ``t`` only
        documents the sample time (samples must be taken in time order).
        """
        normals = self.rng.standard_normal(4)
        ca, cb, n = sense(p_a, p_b, x_p, normals, self._pink_a, self._pink_b, self._c)
        return int(ca), int(cb), int(n)

    def to_physical(self, code_a: int, code_b: int, count: int) -> tuple[float, float, float]:
        """Codes -> ``(p_a, p_b, x_p)`` in Pa, Pa, m (the I/O bridge conversion)."""
        c = self._c
        return (
            float(code_to_pressure(code_a, c)),
            float(code_to_pressure(code_b, c)),
            float(count_to_position(count, c)),
        )

    @property
    def config_array(self) -> np.ndarray:
        """Copy of the flat configuration array."""
        return self._c.copy()
