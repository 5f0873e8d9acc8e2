"""Fast in-process closed loop of the EHA velocity controller.

One numba kernel runs, per loop sample ``k`` (time ``t_k = k dt``):

1. the sensor chain on the true state (:func:`eha.plant.sensors.sense`):
   ADC codes and encoder count, converted back to physical units exactly as
   the I/O bridge does;
2. the regression velocity (:func:`eha.conditioning.regression.regression_step`)
   on the measured position;
3. the controller on ``v_ref - v_est``: the discrete PID of eq 34
   (:func:`eha.control.pid.pid_step`), the fractional-order PID
   (:func:`eha.control.fopid.fopid_step`), or the fault-tolerant pair of two
   FOPIDs blended by the fuzzy arbiter of eq 62 on a per-sample ``DoF_set``
   input (:func:`eha.control.loop.ftc_step`), each a separate njit step over
   its own state arrays;
4. the solenoid logic with hysteresis on the *measured* load pressure
   (:func:`eha.control.valve.valve_update`; the first sample energises a
   solenoid, the loop never runs with both off);
5. the valve paths' openings toward the solenoid commands (switching lag,
   :func:`eha.plant.model.valve_opening`) and the plant over ``[t_k, t_k + dt]``
   with the inputs held (RK4 sub-steps, :func:`eha.plant.model.rk4_advance`),
   exactly as :meth:`eha.plant.EHAPlant.step` does.

Faults (leakage, bulk modulus, load mass) are scheduled as parameter-slot
changes at given samples.  The sensor noise is drawn up front from a seeded
:class:`numpy.random.Generator` in the same order as
:class:`eha.plant.sensors.SensorModel` draws it, so the loop publishes the
same codes a sample-by-sample simulation with the same seed would.

The loop is resumable: :class:`ClosedLoopSim` keeps the plant, estimator,
valve, noise and controller states between calls of
:meth:`ClosedLoopSim.advance`, so a caller can run it in chunks and change the
``DoF_set`` input between them (the online fault-detection path of
:mod:`eha.sim.scenario`).  Chunked runs are bit-identical to one long run.

Adding another controller means adding one step kernel and one branch in
:func:`_loop_kernel` (numba cannot cache kernels that take functions as
arguments, and caching keeps the compile cost out of every run).  numba's
cache of :func:`_loop_kernel` is keyed on the content of this file only: a
change to a kernel it calls from another module is not seen until this file
changes or ``__pycache__`` is cleared (the cached loop keeps the old code).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numba import njit

from eha.conditioning.regression import regression_step
from eha.control.arbiter import ArbiterConfig
from eha.control.fopid import FOPID, fopid_step
from eha.control.loop import ftc_step
from eha.control.pid import G_ULIM, N_PID_STATE, PID, PIDGains, pid_step
from eha.control.valve import DEFAULT_OMEGA, valve_update
from eha.plant.model import (
    DEFAULT_MAX_SUBSTEP,
    n_substeps,
    rest_state,
    rk4_advance,
    stable_substep,
    valve_gain,
    valve_opening,
)
from eha.plant.truth import TruthParams, transducer_step, truth_initial, truth_sample_step, truth_substep
from eha.plant.params import (
    P_BETA,
    P_GRAV_FORCE,
    P_KL,
    P_INV_M_EQ,
    PlantParams,
    leakage_coeff_from_lpm,
)
from eha.plant.sensors import (
    SensorConfig,
    code_to_pressure,
    count_to_position,
    sense,
)

# Columns of the trace matrix returned by the kernel.
T_REF = 0
T_X = 1
T_V = 2
T_VEST = 3
T_PA = 4
T_PB = 5
T_PA_MEAS = 6
T_PB_MEAS = 7
T_U = 8
T_SOL_Y = 9
T_SOL_Z = 10
T_X_MEAS = 11
T_UH = 12
T_UF = 13
T_WF = 14
T_DOF = 15
N_TRACES = 16

CTRL_PID = 0
CTRL_FOPID = 1
CTRL_FTC = 2

# Loop state vector (besides the estimator, noise and controller states).
L_XP, L_VP, L_PA, L_PB, L_OM, L_SOLY, L_SOLZ, L_OPENY, L_OPENZ = range(9)
N_LOOP_STATE = 9


@njit(cache=True, error_model="numpy")
def _loop_kernel(ls, buf, st, pink_a, pink_b, k0, p, n_sub, dt, v_gain, c, normals, ref, dof, kind,
                 pid_g, pid_s, fh_par, fh_sos_f, fh_sos_d, fh_s, ff_par, ff_sos_f, ff_sos_d, ff_s,
                 bp, tracking, omega, alpha_ab, fault_step, fault_slot, fault_value, truth, tq, ts, tnorm):
    n = ref.shape[0]
    stv = np.empty(5)
    out = np.empty((n, N_TRACES))
    x_p, v_p, p_a, p_b, om = ls[L_XP], ls[L_VP], ls[L_PA], ls[L_PB], ls[L_OM]
    sol_y = ls[L_SOLY] != 0.0
    sol_z = ls[L_SOLZ] != 0.0
    open_y = ls[L_OPENY]
    open_z = ls[L_OPENZ]
    nf = fault_step.shape[0]
    jf = 0
    while jf < nf and fault_step[jf] < k0:  # applied by an earlier call
        jf += 1
    for k in range(n):
        while jf < nf and fault_step[jf] <= k0 + k:
            p[fault_slot[jf]] = fault_value[jf]
            jf += 1
        if truth:
            pa_s, pb_s = transducer_step(ts, p_a, p_b, tq, dt)
            ca, cb, cnt = sense(pa_s, pb_s, x_p, normals[k], pink_a, pink_b, c)
        else:
            ca, cb, cnt = sense(p_a, p_b, x_p, normals[k], pink_a, pink_b, c)
        pa_m = code_to_pressure(ca, c)
        pb_m = code_to_pressure(cb, c)
        x_m = count_to_position(cnt, c)
        v_est = regression_step(buf, st, x_m, dt)
        u_f = 0.0
        w_f = 0.0
        if kind == CTRL_PID:
            u = pid_step(pid_g, pid_s, ref[k], v_est, dt)
            u_h = u
        elif kind == CTRL_FOPID:
            u = fopid_step(fh_par, fh_sos_f, fh_sos_d, fh_s, ref[k] - v_est, ref[k])
            u_h = u
        else:
            u, u_h, u_f, w_f = ftc_step(fh_par, fh_sos_f, fh_sos_d, fh_s, ff_par, ff_sos_f, ff_sos_d,
                                        ff_s, ref[k] - v_est, ref[k], dof[k], bp, tracking)
        sol_y, sol_z = valve_update(pa_m - alpha_ab * pb_m, sol_y, sol_z, omega, pa_m - pb_m)
        row = out[k]
        row[T_REF] = ref[k]
        row[T_X] = x_p
        row[T_V] = v_p
        row[T_VEST] = v_est
        row[T_PA] = p_a
        row[T_PB] = p_b
        row[T_PA_MEAS] = pa_m
        row[T_PB_MEAS] = pb_m
        row[T_U] = u
        row[T_SOL_Y] = 1.0 if sol_y else 0.0
        row[T_SOL_Z] = 1.0 if sol_z else 0.0
        row[T_X_MEAS] = x_m
        row[T_UH] = u_h
        row[T_UF] = u_f
        row[T_WF] = w_f
        row[T_DOF] = dof[k]
        if truth:
            stv[0], stv[1], stv[2], stv[3], stv[4] = x_p, v_p, p_a, p_b, om
            truth_sample_step((k0 + k) * dt, dt, stv, ts, u, sol_y, sol_z, p, tq, n_sub, tnorm[k])
            x_p, v_p, p_a, p_b, om = stv[0], stv[1], stv[2], stv[3], stv[4]
            continue
        open_y = valve_opening(open_y, row[T_SOL_Y], v_gain)
        open_z = valve_opening(open_z, row[T_SOL_Z], v_gain)
        x_p, v_p, p_a, p_b, om = rk4_advance(
            x_p, v_p, p_a, p_b, om, u, open_y, open_z, p, dt, n_sub
        )
    ls[L_XP], ls[L_VP], ls[L_PA], ls[L_PB], ls[L_OM] = x_p, v_p, p_a, p_b, om
    ls[L_SOLY] = 1.0 if sol_y else 0.0
    ls[L_SOLZ] = 1.0 if sol_z else 0.0
    ls[L_OPENY] = open_y
    ls[L_OPENZ] = open_z
    return out


@dataclass(frozen=True)
class FaultTolerantPair:
    """The fault-tolerant controller of Fig 5.7 for the fast loop.

    Two FOPIDs designed for the loop rate (``healthy`` gives ``U_H``,
    ``faulty`` gives ``U_F``) blended by the fuzzy arbiter of eq 62 on the
    ``DoF_set`` input.  ``tracking`` feeds the blended output back to both
    integrators (see :mod:`eha.control.loop`).  The objects are not changed
    by a run: their states are copied.
    """

    healthy: FOPID
    faulty: FOPID
    arbiter: ArbiterConfig = field(default_factory=ArbiterConfig)
    tracking: bool = True


@dataclass(frozen=True)
class FaultEvent:
    """A change of a fault parameter at time ``t`` (s).

    ``kind`` is ``"leakage_lpm"`` (``value`` L/min at ``dp_pa``),
    ``"leakage_coeff"`` (K_l), ``"bulk_modulus"`` (Pa) or ``"load_mass"`` (kg).
    """

    t: float
    kind: Literal["leakage_lpm", "leakage_coeff", "bulk_modulus", "load_mass"]
    value: float
    dp_pa: float = 3e6


def _fault_arrays(faults, params: PlantParams, rate_hz: float, leak_coeff=leakage_coeff_from_lpm):
    """Slot changes of the fault schedule and every parameter set it passes through.

    ``leak_coeff(q_lpm, dp_pa)`` converts a leak in L/min to the plant's coefficient.
    """
    steps, slots, values = [], [], []
    current = params
    visited = [params]
    for ev in sorted(faults, key=lambda e: e.t):
        k = int(round(ev.t * rate_hz))
        if ev.kind == "leakage_lpm":
            current = current.model_copy(update={"K_l": leak_coeff(ev.value, ev.dp_pa)})
            changes = [(P_KL, current.K_l)]
        elif ev.kind == "leakage_coeff":
            current = current.model_copy(update={"K_l": float(ev.value)})
            changes = [(P_KL, current.K_l)]
        elif ev.kind == "bulk_modulus":
            current = current.model_copy(update={"beta_e": float(ev.value)})
            changes = [(P_BETA, current.beta_e)]
        elif ev.kind == "load_mass":
            current = current.model_copy(update={"m_load": float(ev.value)})
            changes = [
                (P_INV_M_EQ, 1.0 / current.reflected_mass),
                (P_GRAV_FORCE, current.gravity_moment / current.l1),
            ]
        else:
            raise ValueError(f"unknown fault kind {ev.kind!r}")
        visited.append(PlantParams(**current.model_dump()))  # validates the faulted set
        for slot, val in changes:
            steps.append(k)
            slots.append(slot)
            values.append(val)
    return (np.asarray(steps, dtype=np.int64), np.asarray(slots, dtype=np.int64),
            np.asarray(values, dtype=np.float64), visited)


@dataclass(frozen=True)
class ClosedLoopResult:
    """Traces and figures of one closed-loop run (SI units, volts).

    ``u_h``, ``u_f`` are the outputs of the healthy and faulty controllers
    (``u_h = u`` and ``u_f = 0`` for a single controller), ``w_f`` the
    arbiter weight of ``u_f`` and ``dof_set`` the arbiter input per sample.
    """

    t: np.ndarray
    reference: np.ndarray
    x: np.ndarray
    v_true: np.ndarray
    v_est: np.ndarray
    p_a: np.ndarray
    p_b: np.ndarray
    p_a_meas: np.ndarray
    p_b_meas: np.ndarray
    u: np.ndarray
    sol_y: np.ndarray
    sol_z: np.ndarray
    x_meas: np.ndarray
    u_h: np.ndarray
    u_f: np.ndarray
    w_f: np.ndarray
    dof_set: np.ndarray
    rate_hz: float
    metrics: dict = field(default_factory=dict)

    @property
    def rmse(self) -> float:
        """RMSE of the estimated (controlled) velocity against the reference, m/s."""
        return self.metrics["rmse_est"]


def _metrics(r: np.ndarray, tr: np.ndarray, rate_hz: float, u_limit: float) -> dict:
    v = tr[:, T_V]
    ve = tr[:, T_VEST]
    u = tr[:, T_U]
    # Ripple: peak-to-peak of the true velocity over the last 40 % of every
    # constant-reference segment longer than 0.5 s (sustained oscillation
    # shows up here, the transient after a reference edge does not).
    edges = np.flatnonzero(np.diff(r) != 0.0) + 1
    bounds = np.concatenate([[0], edges, [r.size]])
    ripple = 0.0
    for a, b in zip(bounds[:-1], bounds[1:]):
        if b - a > 0.5 * rate_hz:
            seg = v[a + int(0.6 * (b - a)):b]
            ripple = max(ripple, float(seg.max() - seg.min()))
    switches = int(np.count_nonzero(np.diff(tr[:, T_SOL_Y]) != 0.0)
                   + np.count_nonzero(np.diff(tr[:, T_SOL_Z]) != 0.0))
    return {
        "rmse_est": float(np.sqrt(np.mean((ve - r) ** 2))),
        "rmse_true": float(np.sqrt(np.mean((v - r) ** 2))),
        "max_abs_u": float(np.max(np.abs(u))),
        "saturated_fraction": float(np.mean(np.abs(u) >= u_limit * (1.0 - 1e-12))),
        "p_a_range": (float(tr[:, T_PA].min()), float(tr[:, T_PA].max())),
        "p_b_range": (float(tr[:, T_PB].min()), float(tr[:, T_PB].max())),
        "x_range": (float(tr[:, T_X].min()), float(tr[:, T_X].max())),
        "final_x": float(tr[-1, T_X]),
        "ripple_pp": ripple,
        "valve_switches": switches,
    }


def _controller_arrays(controller, pid_gains, rate_hz):
    """Kernel inputs ``(kind, pid_g, pid_s, fh..., ff..., bp, tracking, u_limit)`` (copies)."""
    dummy1 = np.zeros(1)
    dummy2 = np.zeros((1, 3))
    none_fo = (dummy1, dummy2, dummy2, dummy1)
    bp = ArbiterConfig().as_array()

    def fo_arrays(c):
        if not isinstance(c, FOPID):
            raise TypeError(f"expected a FOPID, got {type(c).__name__}")
        if abs(c.rate_hz - rate_hz) > 1e-9 * rate_hz:
            raise ValueError("FOPID was designed for a different rate")
        par, sos_f, sos_d = c.kernel_data
        return par.copy(), sos_f.copy(), sos_d.copy(), c.state_vector.copy()

    if isinstance(controller, FaultTolerantPair):
        fh, ff = fo_arrays(controller.healthy), fo_arrays(controller.faulty)
        u_limit = min(controller.healthy.u_limit, controller.faulty.u_limit)
        return (CTRL_FTC, dummy1, dummy1, *fh, *ff, controller.arbiter.as_array(),
                bool(controller.tracking), u_limit)
    if isinstance(controller, FOPID):
        return (CTRL_FOPID, dummy1, dummy1, *fo_arrays(controller), *none_fo, bp, False,
                controller.u_limit)
    if isinstance(controller, PID):
        g, s = controller.kernel_data
        pid_g, pid_s = g.copy(), s.copy()
    elif controller is None:
        pid_g = (pid_gains if pid_gains is not None else PIDGains()).to_array()
        pid_s = np.zeros(N_PID_STATE)
    else:
        raise TypeError(f"unknown controller {type(controller).__name__}")
    return (CTRL_PID, pid_g, pid_s, *none_fo, *none_fo, bp, False, float(pid_g[G_ULIM]))


class ClosedLoopSim:
    """Resumable fast closed loop: :meth:`advance` runs the next samples.

    Parameters are those of :func:`run_closed_loop` (without the profile).
    The fault schedule is in absolute time from the start of the run; the
    sensor noise is drawn chunk by chunk from one seeded generator, so any
    chunking gives the same samples as one call.

    Examples
    --------
    >>> import numpy as np
    >>> sim = ClosedLoopSim(seed=1)
    >>> a = sim.advance(np.full(300, 0.02))
    >>> b = sim.advance(np.full(200, 0.02))
    >>> whole = ClosedLoopSim(seed=1).advance(np.full(500, 0.02))
    >>> bool(np.array_equal(np.vstack([a, b]), whole))
    True
    """

    def __init__(
        self,
        plant_params: PlantParams | None = None,
        pid_gains: PIDGains | None = None,
        *,
        controller: PID | FOPID | FaultTolerantPair | None = None,
        rate_hz: float = 1000.0,
        seed: int | None = 0,
        faults=(),
        sensors: SensorConfig | None = None,
        window: int = 100,
        omega: float = DEFAULT_OMEGA,
        x0=None,
        max_substep: float = DEFAULT_MAX_SUBSTEP,
        truth: TruthParams | None = None,
    ) -> None:
        if truth is not None and plant_params is not None:
            raise ValueError("give plant_params (design plant) or truth (truth plant), not both")
        self.truth = truth
        self.params = truth.plant if truth is not None else (
            plant_params if plant_params is not None else PlantParams())
        self.sensors = sensors if sensors is not None else SensorConfig()
        if truth is not None:
            self.sensors = truth.sensors(self.sensors)
        self.rate_hz = float(rate_hz)
        self.dt = 1.0 / self.rate_hz
        self.omega = float(omega)
        self._rng = np.random.default_rng(seed)
        x_init = rest_state(self.params) if x0 is None else np.asarray(x0, dtype=np.float64)
        if truth is not None:
            self._tq = truth.to_array()
            self._ts = truth_initial(truth)[1]
            self._ts[3:5] = x_init[2:4]
            # The leak turbulence has its own stream, so the sensor noise is that of the seed.
            self._leak_rng = np.random.default_rng([0x6C65_616B, 0 if seed is None else int(seed)])
        else:
            self._tq, self._ts, self._leak_rng = np.zeros(1), np.zeros(1), None
        self._ls = np.zeros(N_LOOP_STATE)
        self._ls[:5] = x_init
        self._buf, self._st = np.zeros(int(window)), np.zeros(5)
        self._pink_a, self._pink_b = np.zeros(7), np.zeros(7)
        (self.kind, self._pid_g, self._pid_s, *fo, self._bp, self._tracking,
         self.u_limit) = _controller_arrays(controller, pid_gains, self.rate_hz)
        self._fh, self._ff = tuple(fo[:4]), tuple(fo[4:])
        leak = truth.leak_coeff if truth is not None else leakage_coeff_from_lpm
        self._f_step, self._f_slot, self._f_val, visited = _fault_arrays(faults, self.params, self.rate_hz, leak)
        # One sub-step for the whole run, stable for the stiffest faulted set.
        if truth is not None:
            h = min(truth_substep(truth.model_copy(update={"plant": q}), max_substep) for q in visited)
        else:
            h = min(stable_substep(q, max_substep) for q in visited)
        self._n_sub = n_substeps(self.dt, h)
        self._p = self.params.to_array()
        self._c = self.sensors.to_array()
        self._v_gain = valve_gain(self.dt, self.params.valve_tau)
        self.k = 0  # samples run so far

    @property
    def t(self) -> float:
        """Time of the next sample, s."""
        return self.k * self.dt

    def advance(self, ref, dof_set=0.0) -> np.ndarray:
        """Run ``len(ref)`` samples; return their trace matrix ``(n, N_TRACES)``.

        Parameters
        ----------
        ref : array_like, shape (n,)
            Velocity reference per sample, m/s.
        dof_set : float or array_like, shape (n,)
            Arbiter input per sample (used by the fault-tolerant pair only).
        """
        ref = np.ascontiguousarray(ref, dtype=np.float64)
        n = ref.size
        dof = np.ascontiguousarray(np.broadcast_to(np.asarray(dof_set, dtype=np.float64), (n,)))
        normals = self._rng.standard_normal((n, 4))
        tnorm = self._leak_rng.standard_normal(n) if self._leak_rng is not None else np.zeros(n)
        tr = _loop_kernel(
            self._ls, self._buf, self._st, self._pink_a, self._pink_b, self.k, self._p,
            self._n_sub, self.dt, self._v_gain, self._c, normals, ref, dof, self.kind,
            self._pid_g, self._pid_s, *self._fh, *self._ff, self._bp, self._tracking,
            self.omega, self.params.alpha_ab, self._f_step, self._f_slot, self._f_val,
            self.truth is not None, self._tq, self._ts, tnorm,
        )
        self.k += n
        return tr

    def result(self, tr: np.ndarray, t0: float = 0.0) -> ClosedLoopResult:
        """:class:`ClosedLoopResult` of a trace matrix starting at ``t0``."""
        ref = tr[:, T_REF]
        return ClosedLoopResult(
            t=t0 + np.arange(ref.size) * self.dt, reference=ref, x=tr[:, T_X], v_true=tr[:, T_V],
            v_est=tr[:, T_VEST], p_a=tr[:, T_PA], p_b=tr[:, T_PB], p_a_meas=tr[:, T_PA_MEAS],
            p_b_meas=tr[:, T_PB_MEAS], u=tr[:, T_U], sol_y=tr[:, T_SOL_Y] > 0.5,
            sol_z=tr[:, T_SOL_Z] > 0.5, x_meas=tr[:, T_X_MEAS], u_h=tr[:, T_UH], u_f=tr[:, T_UF],
            w_f=tr[:, T_WF], dof_set=tr[:, T_DOF], rate_hz=self.rate_hz,
            metrics=_metrics(ref, tr, self.rate_hz, self.u_limit),
        )


def run_closed_loop(
    profile,
    plant_params: PlantParams | None = None,
    pid_gains: PIDGains | None = None,
    *,
    controller: PID | FOPID | FaultTolerantPair | None = None,
    rate_hz: float = 1000.0,
    seed: int | None = 0,
    faults=(),
    sensors: SensorConfig | None = None,
    window: int = 100,
    omega: float = DEFAULT_OMEGA,
    x0=None,
    duration: float | None = None,
    max_substep: float = DEFAULT_MAX_SUBSTEP,
    dof_set=0.0,
    truth: TruthParams | None = None,
) -> ClosedLoopResult:
    """Simulate the velocity loop and return traces and figures.

    Parameters
    ----------
    profile : callable
        Reference ``v_ref(t)`` with a ``duration`` attribute (see
        :mod:`eha.control.profiles`), or an array sampled at ``rate_hz``.
    plant_params : PlantParams, optional
        Plant (default :class:`PlantParams`).
    pid_gains : PIDGains, optional
        Gains of the eq-34 PID (default Kp 4, Ki 80, Kd 0.1).  Ignored when
        ``controller`` is given.
    controller : PID, FOPID or FaultTolerantPair, optional
        A controller object; its state is copied, the object is not changed.
        FOPIDs must be designed for ``rate_hz``.
    rate_hz : float
        Loop rate (sensor sampling, estimator, controller), Hz.
    seed : int or None
        Seed of the sensor noise.
    faults : iterable of FaultEvent
        Scheduled parameter changes.
    sensors : SensorConfig, optional
        Measurement chain (default :class:`SensorConfig`).
    window : int
        Regression length N of the velocity estimator.
    omega : float
        Valve hysteresis, Pa (0 disables).
    x0 : array_like, optional
        Initial plant state (default: at rest at home, charge pressure).
    duration : float, optional
        Length of the run, s (default ``profile.duration``).
    max_substep : float
        Largest RK4 sub-step of the plant for accuracy, s; lowered to the
        stability limit of the stiffest parameter set of the run.
    dof_set : float or array_like
        Arbiter input of a :class:`FaultTolerantPair`, constant or one value
        per sample.
    truth : TruthParams, optional
        Run the truth-model plant (:mod:`eha.plant.truth`) instead of the
        design model (then ``plant_params`` must be None).
    """
    dt = 1.0 / rate_hz
    if callable(profile):
        total = duration if duration is not None else profile.duration
        t = np.arange(int(round(total * rate_hz))) * dt
        ref = np.asarray(profile(t), dtype=np.float64)
    else:
        ref = np.asarray(profile, dtype=np.float64)
    sim = ClosedLoopSim(plant_params, pid_gains, controller=controller, rate_hz=rate_hz, seed=seed,
                        faults=faults, sensors=sensors, window=window, omega=omega, x0=x0,
                        max_substep=max_substep, truth=truth)
    return sim.result(sim.advance(ref, dof_set))
