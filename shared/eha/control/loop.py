"""The per-sample velocity loop of the controller service, in every operating mode.

One :meth:`VelocityLoop.step` per sensor sample runs, in this order, the same
numba kernels as the fast in-process loop (:mod:`eha.sim.closed_loop`):

1. the regression velocity (eq 32 corrected) on the measured rod position;
2. the input of the active operating mode (thesis chapter 2, Fig 2.2):

   ========================  ==================================  ===========
   mode                      input                               loop
   ========================  ==================================  ===========
   ``idle``                  none: motor 0 V (non-operating)     open
   ``input``                 profile value, V, to the motor      open
   ``reference``             profile value, m/s, as v_ref         closed
   ``joystick-input``        joystick in [-1, 1] x u_limit, V    open
   ``joystick-reference``    joystick in [-1, 1] x v_max, m/s    closed
   ========================  ==================================  ===========

3. in closed loop the controller: the eq-34 PID, one FOPID, or the
   fault-tolerant pair blended by the fuzzy arbiter of eq 62 on the latched
   ``DoF_set`` (:class:`eha.control.arbiter.DofLatch`);
4. the solenoid logic with hysteresis on the measured load pressure.

Open-loop modes keep the controllers *tracking* the applied output, so a switch
into a closed-loop mode starts from the voltage being applied (bumpless
transfer): the first closed-loop output differs from the last applied one only
by the proportional and derivative action on the error change.

Fault-tolerant pair (:func:`ftc_step`): by default both FOPIDs *track* the
blended output ``U`` (each integrator is shifted after every sample so that
its controller would have produced ``U``).  With constant weights and no
clamping this is exactly eq 62 (the blend of two linear controllers equals the
blend of their increments), but the latch switch is bumpless and the
controller that is not (fully) applied cannot wind up against the applied
output.  ``ftc_tracking=False`` gives the literal eq 62 on two free-running
controllers.  Measured effects in docs/control.md.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

import numpy as np
from numba import njit
from pydantic import BaseModel, ConfigDict, Field

from eha.conditioning.regression import regression_state, regression_step
from eha.control.arbiter import ArbiterConfig, DofLatch, arbiter_weights
from eha.control.fopid import (
    FOPID,
    N_SCALAR_STATES,
    P_KI,
    S_ELAST,
    S_INT,
    S_RLAST,
    S_ULAST,
    fopid_rebase,
    fopid_step,
)
from eha.control.gains import FOPIDParams, preset
from eha.control.pid import G_KP, PID, PIDGains, S_E_LAST, S_I, S_INIT, S_U_LAST
from eha.control.valve import DEFAULT_OMEGA, valve_update

Mode = Literal["idle", "input", "reference", "joystick-input", "joystick-reference"]
ControllerKind = Literal["pid", "fopid", "ftc"]
from eha.control.modes import CLOSED_LOOP_MODES, MODES  # noqa: E402  (light module, shared with the CLI)


@njit(cache=True, error_model="numpy")
def track_output(par, state, u_applied, u_own):
    """Shift a FOPID's integrator so that its last output equals ``u_applied``.

    ``u_own`` is what the controller itself returned on that sample.  The
    next output is then ``u_applied`` plus the controller's own increment
    (back-calculation with the tracking time constant equal to one sample,
    Astrom & Hagglund 2006, section 3.5).
    """
    state[S_INT] += (u_applied - u_own) / par[P_KI]
    state[S_ULAST] = u_applied


@njit(cache=True, error_model="numpy")
def ftc_step(par_h, sos_fh, sos_dh, s_h, par_f, sos_ff, sos_df, s_f, e, r, dof_set, bp, tracking):
    """One sample of the fault-tolerant pair: two FOPIDs blended by eq 62.

    Parameters
    ----------
    par_h, sos_fh, sos_dh, s_h : ndarray
        :attr:`eha.control.fopid.FOPID.kernel_data` and live state of the
        healthy-condition FOPID (``U_H``).
    par_f, sos_ff, sos_df, s_f : ndarray
        The same for the faulty-condition FOPID (``U_F``).
    e : float
        Velocity error, m/s.
    r : float
        Velocity reference, m/s (for a derivative weight below 1).
    dof_set : float
        Latched degree of fault (NaN: no fault information, ``U_H``).
    bp : ndarray, shape (6,)
        Arbiter breakpoints, :meth:`eha.control.arbiter.ArbiterConfig.as_array`.
    tracking : bool
        Feed the blended output back to both integrators (:func:`track_output`).

    Returns
    -------
    (float, float, float, float)
        ``(U, U_H, U_F, w_F)``; ``U`` lies within both clamps.
    """
    u_h = fopid_step(par_h, sos_fh, sos_dh, s_h, e, r)
    u_f = fopid_step(par_f, sos_ff, sos_df, s_f, e, r)
    w_h, w_f = arbiter_weights(dof_set, bp)
    u = w_h * u_h + w_f * u_f
    if tracking:
        track_output(par_h, s_h, u, u_h)
        track_output(par_f, s_f, u, u_f)
    return u, u_h, u_f, w_f


class LoopSettings(BaseModel):
    """Controller structure and parameters (validated, extra keys are errors)."""

    model_config = ConfigDict(extra="forbid")

    controller: ControllerKind = "pid"
    pid: PIDGains = Field(default_factory=PIDGains)
    healthy: FOPIDParams = Field(default_factory=lambda: preset("healthy"))
    faulty: FOPIDParams = Field(default_factory=lambda: preset("faulty"))
    fopid_order: int = Field(default=2, ge=2, le=4)
    healthy_derivative_weight: float = Field(
        default=1.0, ge=0.0, le=1.0, description="setpoint weight of U_H's derivative (1: on the error, 0: on v)")
    faulty_derivative_weight: float = Field(
        default=1.0, ge=0.0, le=1.0, description="setpoint weight of U_F's derivative (1: on the error, 0: on v)")
    u_limit: float = Field(default=6.4, gt=0, le=10.0, description="motor command bound [V]")
    velocity_window: int = Field(default=100, ge=2, le=5000, description="regression length N (eq 32)")
    hysteresis_pa: float = Field(default=DEFAULT_OMEGA, ge=0, description="valve hysteresis Omega [Pa]")
    alpha_ab: float = Field(default=0.75, gt=0, lt=1, description="area ratio A_b/A_a")
    joystick_v_max: float = Field(default=0.07, gt=0, le=0.5, description="full-scale joystick reference [m/s]")
    arbiter: ArbiterConfig = Field(default_factory=ArbiterConfig)
    latch_hold_s: float = Field(default=20.0, gt=0, description="continuous indication before DoF_set latches [s]")
    latch_severity: Literal["thesis", "track"] = Field(
        default="thesis", description="thesis: latch the DoF that completes the hold, then the detector sleeps "
        "(section 5.4.2); track: latch the hold's median DoF, then follow the median of the fault's episode, "
        "restarted when a hold's median shows the fault grew (eha.control.arbiter.DofLatch)")
    ftc_tracking: bool = Field(default=True, description="both FOPIDs track the blended output (bumpless latch)")


@dataclass(frozen=True)
class LoopOutput:
    u: float
    sol_y: bool
    sol_z: bool
    velocity: float
    reference: float
    error: float
    u_h: float
    u_f: float
    weights: tuple[float, float]
    dof_set: float
    latched: bool


class VelocityLoop:
    """Stateful velocity loop for one actuator at a fixed sample rate."""

    def __init__(self, settings: LoopSettings, rate_hz: float) -> None:
        self.settings = settings
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self._bp = settings.arbiter.as_array()
        self.latch = DofLatch(settings.latch_hold_s, severity=settings.latch_severity)
        self.mode: str = "idle"
        self.reset()

    def _fopid(self, params: FOPIDParams, derivative_weight: float) -> FOPID:
        return FOPID(params, self.rate_hz, order=self.settings.fopid_order, u_limit=self.settings.u_limit,
                     derivative_weight=derivative_weight)

    def reset(self) -> None:
        s = self.settings
        self._buf, self._reg = regression_state(s.velocity_window)
        self.pid = PID(s.pid.model_copy(update={"u_limit": s.u_limit}))
        self.fo_h = self._fopid(s.healthy, s.healthy_derivative_weight)
        self.fo_f = self._fopid(s.faulty, s.faulty_derivative_weight)
        self.sol_y = False
        self.sol_z = False
        self.u_last = 0.0
        self.velocity = 0.0

    def restart_measurement(self) -> None:
        """Forget the velocity window (its source restarted); the controllers keep their state."""
        self._buf, self._reg = regression_state(self.settings.velocity_window)
        self.velocity = 0.0

    # -- run-time changes --------------------------------------------------------
    def set_mode(self, mode: str) -> None:
        if mode not in MODES:
            raise ValueError(f"unknown mode {mode!r}; one of {', '.join(MODES)}")
        self.mode = mode

    def set_controller(self, kind: ControllerKind) -> None:
        self.settings = self.settings.model_copy(update={"controller": kind})

    def set_gains(self, *, pid: PIDGains | None = None, healthy: FOPIDParams | None = None,
                  faulty: FOPIDParams | None = None) -> None:
        """Change parameter sets bumplessly (each controller rebases its own state)."""
        if pid is not None:
            self.pid.set_gains(pid.model_copy(update={"u_limit": self.settings.u_limit}))
            self.settings = self.settings.model_copy(update={"pid": pid})
        if healthy is not None:
            self.fo_h.set_params(healthy)
            self.settings = self.settings.model_copy(update={"healthy": healthy})
        if faulty is not None:
            self.fo_f.set_params(faulty)
            self.settings = self.settings.model_copy(update={"faulty": faulty})

    def maintenance_done(self) -> None:
        self.latch.maintenance_done()

    # -- per sample --------------------------------------------------------------
    def _track_pid(self, u_applied: float, error: float) -> None:
        """Make the PID reproduce ``u_applied`` on its next sample (bumpless transfer)."""
        g, s = self.pid.kernel_data
        s[S_INIT] = 0.0  # derivative restarts from the next sample
        s[S_E_LAST] = error
        s[S_I] = u_applied - g[G_KP] * error
        s[S_U_LAST] = u_applied

    def _track_fopids(self, u_applied: float, error: float, ref: float) -> None:
        """Make both FOPIDs reproduce ``u_applied`` from filters at equilibrium."""
        for c in (self.fo_h, self.fo_f):
            st = c.state_vector
            st[S_ELAST] = error
            st[S_ULAST] = u_applied
            st[S_RLAST] = ref
            st[N_SCALAR_STATES:] = 0.0
            fopid_rebase(*c.kernel_data, st)

    def step(self, t: float, dt: float, x: float, p_a: float, p_b: float, *, command: float = 0.0,
             joystick: float = 0.0, dof: float = 0.0, detected: bool = False,
             decidable: bool = True) -> LoopOutput:
        """One sample at time ``t``: measured position ``x`` [m], pressures [Pa].

        ``command`` is the profile value at ``t`` (V in ``input`` mode, m/s in
        ``reference`` mode); ``joystick`` is in [-1, 1]; ``dof``/``detected``
        are the detector's latest output, fed to the DoF_set latch, and
        ``decidable`` whether that output is a decision at all (see
        :meth:`~eha.control.arbiter.DofLatch.step`).
        """
        s = self.settings
        self.velocity = v = float(regression_step(self._buf, self._reg, float(x), float(dt)))
        latch = self.latch.step(t, dt, dof, detected, decidable)
        jog = min(max(float(joystick), -1.0), 1.0)  # scalars: np.clip costs microseconds a call
        mode = self.mode
        if mode == "reference":
            ref = float(command)
        elif mode == "joystick-reference":
            ref = jog * s.joystick_v_max
        else:
            ref = 0.0
        error = ref - v
        u_h = u_f = 0.0
        w = (1.0, 0.0)
        if mode in CLOSED_LOOP_MODES:
            if s.controller == "pid":
                u = self.pid.step(t, dt, ref, v)
                u_h = u
                self._track_fopids(u, error, ref)
            else:
                # "fopid" is the pair at DoF_set 0 (U = U_H exactly); U_F tracks it,
                # so that a switch to "ftc" starts without a jump.
                ftc = s.controller == "ftc"
                u, u_h, u_f, w_f = ftc_step(*self.fo_h.kernel_data, self.fo_h.state_vector,
                                            *self.fo_f.kernel_data, self.fo_f.state_vector,
                                            error, ref, latch.dof_set if ftc else 0.0, self._bp,
                                            s.ftc_tracking or not ftc)
                w = (1.0 - float(w_f), float(w_f))
                self._track_pid(u, error)
        else:
            if mode == "input":
                u = float(command)
            elif mode == "joystick-input":
                u = jog * s.u_limit
            else:
                u = 0.0
            u = min(max(float(u), -s.u_limit), s.u_limit)
            self._track_pid(u, error)
            self._track_fopids(u, error, ref)
        self.sol_y, self.sol_z = valve_update(p_a - s.alpha_ab * p_b, self.sol_y, self.sol_z, s.hysteresis_pa,
                                              p_a - p_b)
        self.u_last = u
        return LoopOutput(
            u=float(u), sol_y=bool(self.sol_y), sol_z=bool(self.sol_z), velocity=v, reference=ref,
            error=error, u_h=float(u_h), u_f=float(u_f), weights=w, dof_set=float(latch.dof_set),
            latched=bool(latch.latched),
        )


def warm_up(rate_hz: float = 1000.0) -> None:
    """Run every kernel of the loop once on a scratch instance.

    numba compiles (or loads from its cache) a kernel at its first call, which
    can take a second: a service calls this before announcing itself, so that
    the first sample of a run is not the one that pays.
    """
    for kind in ("pid", "fopid", "ftc"):
        scratch = VelocityLoop(LoopSettings(controller=kind), rate_hz)
        for mode in MODES:
            scratch.set_mode(mode)
            for k in range(3):
                scratch.step(k / rate_hz, 1.0 / rate_hz, 1e-4 * k, 1.0e6, 0.6e6, command=0.01, joystick=0.1)
