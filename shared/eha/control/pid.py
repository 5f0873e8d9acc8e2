"""Discrete PID velocity controller (thesis eq 34) with clamp and anti-windup.

``C(s) = Kp + Ki/s + Kd s`` discretised per sample ``dt``:

* integral: backward Euler, stored as the integral *term* ``I = sum Ki e dt``
  (volts), so changing ``Ki`` never makes the output jump;
* derivative: backward difference with an optional first-order filter
  ``Kd s / (Tf s + 1)`` (backward Euler, ``Tf = 0`` is the plain difference),
  applied to ``w r - y`` with setpoint weight ``w`` (0: derivative on
  measurement, the default, so that the rectangular velocity pulses of the
  reference do not produce a ``Kd/dt`` kick; 1: on the error);
* output clamp ``[-u_limit, u_limit]`` (6.4 V motor drive range, section 3.3);
* anti-windup by conditional integration: the integrator does not advance on a
  sample where the unclamped output is beyond the clamp and the increment
  would push it further;
* bumpless gain change: the integral term absorbs the change of the P and D
  terms at the last sample, so the output is continuous.

The per-sample update :func:`pid_step` is a numba kernel over two float64
arrays (gains ``G_*`` and state ``S_*``), so compiled loops
(:mod:`eha.sim.closed_loop`) call exactly the code the services use.

References
----------
.. [1] Thesis, section 3.4.3, eq (34): Kp = 4, Ki = 80, Kd = 0.1.
.. [2] K. J. Astrom, T. Hagglund, "Advanced PID Control", ISA 2006, sections
   3.3 (setpoint weighting, derivative filter), 3.5 (windup) and 3.6
   (bumpless parameter changes).
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field

G_KP = 0
G_KI = 1
G_KD = 2
G_ULIM = 3
G_TF = 4
G_DW = 5
N_PID_GAINS = 6

S_I = 0  # integral term, V
S_ED_PREV = 1  # previous derivative input w r - y
S_D = 2  # filtered derivative of w r - y (before Kd)
S_INIT = 3  # 1 once the first sample has been seen
S_E_LAST = 4  # last error r - y
S_U_LAST = 5  # last (clamped) output
N_PID_STATE = 6


class PIDGains(BaseModel):
    """Gains and limits of the discrete PID (defaults: thesis eq 34)."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    kp: float = Field(4.0, ge=0, description="Proportional gain, V/(m/s).")
    ki: float = Field(80.0, ge=0, description="Integral gain, V/m.")
    kd: float = Field(0.1, ge=0, description="Derivative gain, V/(m/s^2).")
    u_limit: float = Field(6.4, gt=0, description="Output clamp +-V (section 3.3).")
    tf: float = Field(0.0, ge=0, description="Derivative filter time constant, s (0: none).")
    derivative_on: Literal["measurement", "error"] = Field(
        "measurement", description="Signal the derivative acts on (setpoint weight 0 or 1)."
    )

    def to_array(self) -> np.ndarray:
        """Flat gain array for :func:`pid_step` (slots ``G_*``)."""
        g = np.empty(N_PID_GAINS)
        g[G_KP] = self.kp
        g[G_KI] = self.ki
        g[G_KD] = self.kd
        g[G_ULIM] = self.u_limit
        g[G_TF] = self.tf
        g[G_DW] = 1.0 if self.derivative_on == "error" else 0.0
        return g


@njit(cache=True, error_model="numpy")
def pid_step(g, s, r, y, dt):
    """One PID sample; updates state ``s`` in place and returns the clamped output.

    Parameters
    ----------
    g : ndarray, shape (6,)
        Gains ``[kp, ki, kd, u_limit, tf, d_weight]``.
    s : ndarray, shape (6,)
        State ``[I, ed_prev, d, init, e_last, u_last]``.
    r, y : float
        Reference and measurement.
    dt : float
        Sample interval, s.
    """
    e = r - y
    ed = g[G_DW] * r - y
    if s[S_INIT] == 0.0:
        s[S_ED_PREV] = ed
        s[S_INIT] = 1.0
    s[S_D] = (g[G_TF] * s[S_D] + (ed - s[S_ED_PREV])) / (g[G_TF] + dt)
    s[S_ED_PREV] = ed
    di = g[G_KI] * e * dt
    u_free = g[G_KP] * e + g[G_KD] * s[S_D] + s[S_I]
    ulim = g[G_ULIM]
    u = u_free + di
    if not ((u > ulim and di > 0.0) or (u < -ulim and di < 0.0)):
        s[S_I] += di
    else:
        u = u_free
    if u > ulim:
        u = ulim
    elif u < -ulim:
        u = -ulim
    s[S_E_LAST] = e
    s[S_U_LAST] = u
    return u


@njit(cache=True, error_model="numpy")
def pid_rebase(g_old, g_new, s):
    """Make a gain change bumpless: shift the integral term by the P and D change."""
    s[S_I] += (g_old[G_KP] - g_new[G_KP]) * s[S_E_LAST] + (g_old[G_KD] - g_new[G_KD]) * s[S_D]


class PID:
    """Discrete PID with clamp, anti-windup and bumpless gain change.

    Examples
    --------
    Pure proportional response:

    >>> c = PID(PIDGains(kp=2.0, ki=0.0, kd=0.0))
    >>> c.step(0.0, 1e-3, 0.05, 0.0)
    0.1
    """

    def __init__(self, gains: PIDGains | None = None):
        self.gains = gains if gains is not None else PIDGains()
        self._g = self.gains.to_array()
        self._s = np.zeros(N_PID_STATE)

    def step(self, t: float, dt: float, reference: float, measurement: float) -> float:
        """Advance one sample (time ``t`` to ``t + dt``) and return the output, V."""
        return pid_step(self._g, self._s, float(reference), float(measurement), float(dt))

    def set_gains(self, gains: PIDGains) -> None:
        """Change the gains without a jump of the output."""
        g_new = gains.to_array()
        pid_rebase(self._g, g_new, self._s)
        self.gains = gains
        self._g = g_new

    def reset(self) -> None:
        """Zero the state."""
        self._s[:] = 0.0

    @property
    def integral(self) -> float:
        """Current integral term, V."""
        return float(self._s[S_I])

    @property
    def kernel_data(self) -> tuple[np.ndarray, np.ndarray]:
        """``(gains, state)`` arrays for :func:`pid_step` in compiled loops (live state)."""
        return self._g, self._s
