"""Discrete fractional-order PID controller (thesis eq 52).

``G(s) = Kp + Ki s^-lam + Kd s^mu`` is realised, as in FOMCON ``oustapid``,
with an *exact* integrator so that the steady-state error to a step goes to
zero (an Oustaloup ``s^-lam`` alone has the finite DC gain ``w_b^-lam``)::

    u = Kp e  +  Ki * (1/s) * O_{1-lam}(s) e  +  Kd * O_mu(s) e

where ``O_a`` is the Oustaloup approximation of ``s^a`` on ``[w_b, w_h]``
(:mod:`eha.control.oustaloup`).  Both ``O`` filters are discretised with
Tustin into first-order cascades (:mod:`eha.control.lti`); the integrator is
the trapezoidal rule, i.e. Tustin's ``T/2 (z + 1)/(z - 1)``.  For
``lam = mu = 1`` the controller is the classic PID of eq 34 with its
derivative filtered at ``w_h`` (the Oustaloup recursion telescopes to
``w_h (s + w_b)/(s + w_h)``).

Design decisions (details and measurements in docs/control.md):

* No roll-off filter is added above ``w_h``: ``O_mu`` is biproper, its gain
  is flat at ``w_h^mu`` above the band, so the derivative's noise gain is
  already bounded by ``Kd w_h^mu`` and ``w_h`` is the knob that sets it.
* Anti-windup by conditional integration: on a sample where the increment
  would push the unsaturated output beyond ``u_limit``, the integrator only
  advances up to the value that puts the output on the limit (it never
  moves backwards), so the clamp is reached with full authority but the
  integrator does not wind up.  No tuning constant is needed.
* Bumpless parameter changes: the new fractional filters start at their
  equilibrium for the last error and the integrator is re-solved so that the
  new controller reproduces the last applied output; see :meth:`FOPID.set_params`
  for the bound on the first-sample jump.
* Setpoint weight ``c`` of the derivative (``derivative_weight``): the
  derivative filter acts on ``c r - y = e - (1 - c) r``.  ``c = 1`` is the
  derivative on the error of Fig 5.1 (the default), ``c = 0`` the derivative
  on the measurement, which removes the kick of a reference step while the
  response to the measurement (hence the loop's stability) is unchanged.

The per-sample update is a numba kernel over plain float64 arrays
(:func:`fopid_step`), so compiled closed-loop simulations can call it
directly with :attr:`FOPID.kernel_data` and :attr:`FOPID.state_vector`.

References
----------
.. [1] I. Podlubny, "Fractional-order systems and PI^lambda D^mu
   controllers", IEEE Trans. Autom. Control 44(1), 208-214, 1999.
.. [2] A. Tepljakov, FOMCON toolbox, ``oustapid`` (exact-integrator form).
.. [3] K. J. Astrom, T. Hagglund, "Advanced PID Control", ISA 2006,
   section 3.4 (setpoint weighting), 3.5 (integrator windup, conditional
   integration) and 3.6 (bumpless parameter changes).
"""

from __future__ import annotations

from typing import Literal, NamedTuple

import numba
import numpy as np

from .gains import FOPIDParams
from .lti import Cascade, cascade_equilibrium, cascade_response, cascade_step, tustin_cascade
from .oustaloup import OustaloupBand, default_band, oustaloup_zpk, zpk_response

__all__ = [
    "FOPID",
    "FOPIDState",
    "fopid_step",
    "fopid_rebase",
    "DEFAULT_U_LIMIT",
    "N_SCALAR_STATES",
    "S_INT",
    "S_VPREV",
    "S_ELAST",
    "S_ULAST",
    "S_RLAST",
]

#: Output clamp in volts (motor drive range quoted by the thesis).
DEFAULT_U_LIMIT = 6.4

# Layout of the parameter vector ``par`` of the kernels.
P_KP, P_KI, P_KD, P_DT, P_ULIM, P_GF, P_GD, P_AW, P_CD = range(9)
# Layout of the state vector: scalars first, then the section states of the
# integral-path filter O_{1-lam} and of the derivative filter O_mu.
S_INT, S_VPREV, S_ELAST, S_ULAST, S_RLAST = range(5)
N_SCALAR_STATES = 5

AntiWindup = Literal["conditional", "none"]
_AW_CODES = {"conditional": 1.0, "none": 0.0}


@numba.njit(cache=True)
def fopid_step(par, sos_f, sos_d, state, e, r):
    """One FOPID sample: update ``state`` in place and return the clamped output.

    Parameters
    ----------
    par : ndarray, shape (9,)
        ``[kp, ki, kd, dt, u_limit, g_f, g_d, anti_windup, c_d]`` where
        ``g_f``, ``g_d`` are the cascade gains of ``O_{1-lam}`` and ``O_mu``,
        ``anti_windup`` is 1.0 (conditional integration) or 0.0 (none) and
        ``c_d`` is the setpoint weight of the derivative.
    sos_f, sos_d : ndarray, shape (n, 3)
        First-order sections of ``O_{1-lam}`` and ``O_mu``.
    state : ndarray, shape (5 + 2n,)
        ``[integral, v_prev, e_last, u_last, r_last, s_f..., s_d...]``.
    e : float
        Control error (reference minus measurement).
    r : float
        Reference; only the derivative uses it, as ``e - (1 - c_d) r``
        (irrelevant for ``c_d = 1``).

    Returns
    -------
    float
        Output clamped to ``[-u_limit, u_limit]``.
    """
    n = sos_f.shape[0]
    s_f = state[N_SCALAR_STATES:N_SCALAR_STATES + n]
    s_d = state[N_SCALAR_STATES + n:N_SCALAR_STATES + 2 * n]
    v = par[P_GF] * cascade_step(sos_f, s_f, e)
    d = par[P_GD] * cascade_step(sos_d, s_d, e - (1.0 - par[P_CD]) * r)
    di = 0.5 * par[P_DT] * (v + state[S_VPREV])
    ulim = par[P_ULIM]
    u_free = par[P_KP] * e + par[P_KD] * d
    integ = state[S_INT] + di
    u = u_free + par[P_KI] * integ
    # Conditional integration: an increment that drives the output beyond
    # the limit is only taken up to the limit (never reversed), so the
    # output can reach the clamp but the integrator cannot wind up past it.
    if par[P_AW] != 0.0:
        if u > ulim and di > 0.0:
            integ = max(state[S_INT], (ulim - u_free) / par[P_KI])
            u = u_free + par[P_KI] * integ
        elif u < -ulim and di < 0.0:
            integ = min(state[S_INT], (-ulim - u_free) / par[P_KI])
            u = u_free + par[P_KI] * integ
    state[S_INT] = integ
    state[S_VPREV] = v
    if u > ulim:
        u = ulim
    elif u < -ulim:
        u = -ulim
    state[S_ELAST] = e
    state[S_ULAST] = u
    state[S_RLAST] = r
    return u


@numba.njit(cache=True)
def fopid_rebase(par, sos_f, sos_d, state):
    """Re-initialise ``state`` for new parameters without an output jump.

    The filter sections start at their equilibrium for the last inputs
    (``e_last``; ``e_last - (1 - c_d) r_last`` for the derivative) and the
    integral is solved so that ``Kp e_last + Kd d_eq + Ki I = u_last`` (the
    last *applied* output).  ``e_last``, ``u_last`` and ``r_last`` are kept.
    """
    n = sos_f.shape[0]
    e = state[S_ELAST]
    s_f = state[N_SCALAR_STATES:N_SCALAR_STATES + n]
    s_d = state[N_SCALAR_STATES + n:N_SCALAR_STATES + 2 * n]
    v = par[P_GF] * cascade_equilibrium(sos_f, s_f, e)
    d = par[P_GD] * cascade_equilibrium(sos_d, s_d, e - (1.0 - par[P_CD]) * state[S_RLAST])
    state[S_VPREV] = v
    state[S_INT] = (state[S_ULAST] - par[P_KP] * e - par[P_KD] * d) / par[P_KI]


class FOPIDState(NamedTuple):
    """Snapshot of the controller state (copies)."""

    integral: float  # state of the exact integrator (before Ki)
    v_prev: float  # last output of O_{1-lam} (trapezoidal rule memory)
    e_last: float
    u_last: float  # last applied (clamped) output
    r_last: float  # last reference (used by a derivative weight below 1)
    frac_states: np.ndarray
    deriv_states: np.ndarray


class FOPID:
    """Discrete FOPID ``Kp + Ki s^-lam + Kd s^mu`` with exact integrator.

    Parameters
    ----------
    params : FOPIDParams
        Gains and exponents.
    rate_hz : float
        Loop sampling rate; the controller is discretised for ``dt = 1/rate_hz``.
    band : (float, float), optional
        Oustaloup band ``(w_b, w_h)`` in rad/s; default
        :func:`eha.control.oustaloup.default_band`
        (``w_h = min(100 rad/s, 0.1 Nyquist)``).
        ``w_h`` must stay below the Nyquist frequency.
    order : int
        Oustaloup order ``M`` (2-4).
    u_limit : float
        Output clamp in volts (default 6.4 V).
    anti_windup : {"conditional", "none"}
        Integrator anti-windup scheme.
    prewarp : float, optional
        Tustin prewarping frequency in rad/s (none by default; below
        0.1 Nyquist the unwarped error is < 0.06 dB, 0.25 deg).
    derivative_weight : float
        Setpoint weight ``c`` in ``[0, 1]`` of the derivative: it acts on
        ``c r - y``; 1 (default) is the derivative on the error, 0 the
        derivative on the measurement (no kick on reference steps).

    Examples
    --------
    >>> from eha.control.gains import preset
    >>> c = FOPID(preset("healthy"), rate_hz=1000.0)
    >>> u = c.step(0.0, 1e-3, 0.05)
    """

    def __init__(
        self,
        params: FOPIDParams,
        rate_hz: float,
        band: tuple[float, float] | None = None,
        order: int = 2,
        u_limit: float = DEFAULT_U_LIMIT,
        anti_windup: AntiWindup = "conditional",
        prewarp: float | None = None,
        derivative_weight: float = 1.0,
    ) -> None:
        if not (np.isfinite(rate_hz) and rate_hz > 0):
            raise ValueError(f"rate_hz must be positive and finite, got {rate_hz}")
        if not (np.isfinite(u_limit) and u_limit > 0):
            raise ValueError(f"u_limit must be positive and finite, got {u_limit}")
        if anti_windup not in _AW_CODES:
            raise ValueError(f"anti_windup must be one of {sorted(_AW_CODES)}, got {anti_windup!r}")
        if not 0.0 <= derivative_weight <= 1.0:
            raise ValueError(f"derivative_weight must lie in [0, 1], got {derivative_weight}")
        if band is None:
            self.band = default_band(rate_hz, order)
        else:
            self.band = OustaloupBand(wb=band[0], wh=band[1], order=order)
        if self.band.wh >= np.pi * rate_hz:
            raise ValueError(
                f"w_h = {self.band.wh} rad/s must lie below the Nyquist frequency "
                f"{np.pi * rate_hz:.4g} rad/s"
            )
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.u_limit = float(u_limit)
        self.anti_windup = anti_windup
        self.prewarp = prewarp
        self.derivative_weight = float(derivative_weight)
        n = 2 * self.band.order + 1
        self._state = np.zeros(N_SCALAR_STATES + 2 * n)
        self._design(params)

    def _cascade(self, alpha: float) -> Cascade:
        z, p, k = oustaloup_zpk(alpha, self.band.wb, self.band.wh, self.band.order)
        return tustin_cascade(z, p, k, self.rate_hz, self.prewarp)

    def _design(self, params: FOPIDParams) -> None:
        self.params = params
        self._frac = self._cascade(1.0 - params.lam)
        self._deriv = self._cascade(params.mu)
        self._par = np.array(
            [
                params.kp,
                params.ki,
                params.kd,
                self.dt,
                self.u_limit,
                self._frac.gain,
                self._deriv.gain,
                _AW_CODES[self.anti_windup],
                self.derivative_weight,
            ]
        )

    # -- per-sample interface -------------------------------------------
    def step(self, t: float, dt: float, error: float, reference: float = 0.0) -> float:
        """Advance one sample and return the clamped output in volts.

        ``t`` is accepted for the common ``step(t, dt, ...)`` interface; the
        controller is time-invariant.  ``dt`` must equal ``1/rate_hz``
        (relative tolerance 1e-6): the filters are designed for that rate.
        ``reference`` matters only with a ``derivative_weight`` below 1.
        """
        if abs(dt * self.rate_hz - 1.0) > 1e-6:
            raise ValueError(f"dt = {dt} does not match the design rate {self.rate_hz} Hz")
        return fopid_step(self._par, self._frac.sos, self._deriv.sos, self._state, float(error),
                          float(reference))

    def reset(self) -> None:
        """Zero all states (integrator, filters, last error and output)."""
        self._state[:] = 0.0

    def set_params(self, params: FOPIDParams) -> None:
        """Change gains/exponents bumplessly.

        The new filters start at their equilibrium for the last error ``e``
        and the integrator is solved so that the new controller reproduces
        the last applied output ``u``.  The first output after the change is
        then exactly what an equilibrated controller with the new parameters
        would produce (before clamping; constant reference)::

            u_next - u = (Kp + Kd d0 + Ki T f0 / 2) (e_next - e) + Ki T F(1) e

        with ``d0``, ``f0`` the direct feed-throughs of the discrete
        ``Kd``-path and ``O_{1-lam}`` filters and ``F(1) = w_b^(1-lam)`` the
        DC gain of ``O_{1-lam}``.  For a constant error the jump is one
        ordinary integration step, ``Ki T w_b^(1-lam) |e|``.
        """
        self._design(params)
        fopid_rebase(self._par, self._frac.sos, self._deriv.sos, self._state)

    # -- inspection -------------------------------------------------------
    @property
    def state(self) -> FOPIDState:
        """Copy of the current state."""
        n = self._frac.sos.shape[0]
        s = self._state
        return FOPIDState(
            float(s[S_INT]),
            float(s[S_VPREV]),
            float(s[S_ELAST]),
            float(s[S_ULAST]),
            float(s[S_RLAST]),
            s[N_SCALAR_STATES:N_SCALAR_STATES + n].copy(),
            s[N_SCALAR_STATES + n:].copy(),
        )

    @property
    def kernel_data(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(par, sos_f, sos_d)`` for :func:`fopid_step` in compiled loops."""
        return self._par, self._frac.sos, self._deriv.sos

    @property
    def state_vector(self) -> np.ndarray:
        """The live state array used by :func:`fopid_step` (not a copy)."""
        return self._state

    @property
    def feedthrough(self) -> tuple[float, float]:
        """``(Kd d0, f0)``: direct feed-throughs of the derivative path and of
        ``O_{1-lam}`` (used in the bumpless bound of :meth:`set_params`)."""
        return (
            float(self.params.kd * self._deriv.gain * np.prod(self._deriv.sos[:, 0])),
            float(self._frac.gain * np.prod(self._frac.sos[:, 0])),
        )

    def frequency_response(self, w) -> np.ndarray:
        """Discrete linear (unclamped) response ``C(e^{j w T})`` at ``w`` rad/s."""
        w = np.asarray(w, dtype=np.float64)
        zinv = np.exp(-1j * w * self.dt)
        integ = 0.5 * self.dt * (1.0 + zinv) / (1.0 - zinv)
        p = self.params
        return (
            p.kp
            + p.ki * integ * cascade_response(self._frac, w)
            + p.kd * cascade_response(self._deriv, w)
        )

    def continuous_response(self, w) -> np.ndarray:
        """Response of the continuous approximation it was discretised from."""
        w = np.asarray(w, dtype=np.float64)
        b = self.band
        p = self.params
        zf, pf, kf = oustaloup_zpk(1.0 - p.lam, b.wb, b.wh, b.order)
        zd, pd, kd = oustaloup_zpk(p.mu, b.wb, b.wh, b.order)
        return (
            p.kp
            + p.ki * zpk_response(zf, pf, kf, w) / (1j * w)
            + p.kd * zpk_response(zd, pd, kd, w)
        )
