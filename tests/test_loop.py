"""Per-sample velocity loop and the fault-tolerant kernels: arbiter endpoints, tracking, latch timing."""

import numpy as np
import pytest
from hypothesis import given, settings, strategies as st

from eha.control.arbiter import ArbiterConfig
from eha.control.fopid import FOPID
from eha.control.gains import preset
from eha.control.loop import LoopSettings, VelocityLoop, ftc_step
from eha.control.profiles import dig_and_dump, step_profile
from eha.plant import PlantParams
from eha.sim import FaultEvent, FaultTolerantPair, run_closed_loop
from eha.sim.closed_loop import ClosedLoopSim

RATE = 1000.0
BP = ArbiterConfig().as_array()


def _pair(tracking=True):
    return FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE), tracking


def _ftc_run(dof, errors, tracking):
    h, f, _ = _pair()
    out = []
    for e in errors:
        out.append(ftc_step(*h.kernel_data, h.state_vector, *f.kernel_data, f.state_vector, e, 0.0, dof, BP, tracking))
    return np.array(out)


@pytest.mark.parametrize("tracking", [True, False])
def test_kernel_endpoints_give_the_single_controllers(tracking):
    errors = 0.02 * np.sin(np.arange(400) * 0.03)
    single_h, single_f = FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE)
    u_h = np.array([single_h.step(0.0, 1e-3, e) for e in errors])
    u_f = np.array([single_f.step(0.0, 1e-3, e) for e in errors])
    at0 = _ftc_run(0.0, errors, tracking)
    at1 = _ftc_run(1.0, errors, tracking)
    nan = _ftc_run(float("nan"), errors, tracking)
    np.testing.assert_allclose(at0[:, 0], u_h, rtol=0, atol=1e-12)   # DoF_set 0 -> U_H
    np.testing.assert_allclose(at1[:, 0], u_f, rtol=0, atol=1e-12)   # DoF_set >= 1 -> U_F
    np.testing.assert_array_equal(nan[:, 0], at0[:, 0])             # no information -> U_H
    assert np.all(at0[:, 3] == 0.0) and np.all(at1[:, 3] == 1.0)


def test_kernel_endpoints_in_the_fast_loop():
    prof = step_profile(0.05, 0.5, 1.5)
    plant = PlantParams(m_load=163.0)
    h = run_closed_loop(prof, plant, controller=FOPID(preset("healthy"), RATE), seed=2)
    f = run_closed_loop(prof, plant, controller=FOPID(preset("faulty"), RATE), seed=2)
    pair = FaultTolerantPair(FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE))
    p0 = run_closed_loop(prof, plant, controller=pair, seed=2, dof_set=0.0)
    p1 = run_closed_loop(prof, plant, controller=pair, seed=2, dof_set=2.5)
    np.testing.assert_allclose(p0.u, h.u, atol=1e-12)
    np.testing.assert_allclose(p1.u, f.u, atol=1e-12)
    np.testing.assert_array_equal(p1.w_f, 1.0)
    assert not np.allclose(h.u, f.u)


def test_tracking_equals_literal_blend_for_constant_weights_without_clamping():
    # Eq 62 on two linear controllers equals the blend of their increments.
    errors = 0.004 * np.sin(np.arange(2000) * 0.01)
    a = _ftc_run(0.15, errors, True)
    b = _ftc_run(0.15, errors, False)
    assert np.max(np.abs(b[:, 0])) < 6.0
    np.testing.assert_allclose(a[:, 0], b[:, 0], rtol=0, atol=1e-9)


def test_tracking_makes_the_latch_switch_bumpless():
    # Healthy controller in the loop for 3 s, then DoF_set jumps 0 -> 0.8.
    prof = step_profile(0.05, 0.5, 5.0, duration=6.0)
    dof = np.where(np.arange(6000) >= 3000, 0.8, 0.0)
    jumps = {}
    for tracking in (True, False):
        pair = FaultTolerantPair(FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE), tracking=tracking)
        r = run_closed_loop(prof, PlantParams(m_load=367.0), controller=pair, seed=0, dof_set=dof)
        jumps[tracking] = abs(r.u[3000] - r.u[2999])
    # Measured: 2.5 mV with tracking (U_F's own increment), 0.12 V without.
    assert jumps[True] < 0.01
    assert jumps[False] > 10 * jumps[True]


def test_chunked_run_is_bit_identical_to_one_run():
    prof = dig_and_dump()
    t, ref = prof.sample(RATE)
    ref = ref[:4000]
    faults = [FaultEvent(1.2, "leakage_lpm", 7.0)]
    dof = np.where(np.arange(ref.size) >= 2100, 0.8, 0.0)

    def make():
        return ClosedLoopSim(PlantParams(m_load=163.0), seed=5, faults=faults,
                             controller=FaultTolerantPair(FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE)))

    whole = make().advance(ref, dof)
    sim = make()
    parts = [sim.advance(ref[a:a + 512], dof[a:a + 512]) for a in range(0, ref.size, 512)]
    np.testing.assert_array_equal(np.vstack(parts), whole)


# -- VelocityLoop ----------------------------------------------------------------

def _drive(loop, n, mode, x0=0.0, v=0.02, **kw):
    loop.set_mode(mode)
    out = []
    for k in range(n):
        t = k * loop.dt
        out.append(loop.step(t, loop.dt, x0 + v * t, 1.0e6, 0.6e6, **kw))
    return out


def test_latch_timing_in_the_loop():
    loop = VelocityLoop(LoopSettings(controller="ftc", latch_hold_s=0.5), RATE)
    loop.set_mode("reference")
    outs = []
    for k in range(800):
        detected = 100 <= k
        outs.append(loop.step(k * 1e-3, 1e-3, 0.0, 1e6, 0.6e6, command=0.0, dof=0.3 if detected else 0.0,
                              detected=detected))
    latched = [o.latched for o in outs]
    # 500 indications (samples 100..599) latch on the last of them.
    assert latched.index(True) == 599
    assert outs[599].dof_set == 0.3 and outs[598].dof_set == 0.0
    assert outs[700].weights[1] == pytest.approx(0.5 * (0.8 - 0.3) / (0.8 - 0.15) + (0.3 - 0.15) / (0.8 - 0.15))
    loop.maintenance_done()
    assert not loop.step(0.8, 1e-3, 0.0, 1e6, 0.6e6, dof=0.3, detected=True).latched


def test_fopid_kind_ignores_the_latch_and_ftc_uses_it():
    for kind, expect_wf in (("fopid", 0.0), ("ftc", 1.0)):
        loop = VelocityLoop(LoopSettings(controller=kind, latch_hold_s=0.01), RATE)
        out = _drive(loop, 50, "reference", command=0.01, dof=0.9, detected=True)[-1]
        assert out.latched and out.weights[1] == expect_wf
        assert out.u == pytest.approx(out.u_f if expect_wf else out.u_h)


@settings(max_examples=25, deadline=None)
@given(u_applied=st.floats(-6.0, 6.0), kind=st.sampled_from(["pid", "fopid", "ftc"]),
       mode=st.sampled_from(["reference", "joystick-reference"]))
def test_open_to_closed_loop_switch_starts_from_the_applied_voltage(u_applied, kind, mode):
    loop = VelocityLoop(LoopSettings(controller=kind), RATE)
    _drive(loop, 200, "input", command=u_applied)
    # Reference 0 keeps the error the one tracked in open loop (-0.02 m/s): the
    # first closed-loop output is the applied voltage plus one integration step.
    first = _drive(loop, 1, mode, x0=0.02 * 0.2, command=0.0, joystick=0.0)[0]
    assert abs(first.u - u_applied) < 0.01


def test_modes_inputs():
    s = LoopSettings()
    loop = VelocityLoop(s, RATE)
    assert _drive(loop, 5, "idle", command=3.0)[-1].u == 0.0
    assert _drive(loop, 5, "input", command=9.0)[-1].u == s.u_limit
    assert _drive(loop, 5, "joystick-input", joystick=-0.5)[-1].u == -0.5 * s.u_limit
    out = _drive(loop, 5, "joystick-reference", joystick=2.0)[-1]
    assert out.reference == s.joystick_v_max
    with pytest.raises(ValueError):
        loop.set_mode("fly")


@pytest.mark.parametrize("kind", ["pid", "fopid", "ftc"])
def test_service_loop_reproduces_the_fast_kernel(kind):
    # Replay the kernel's measured signals through VelocityLoop: same kernels, same outputs.
    prof = dig_and_dump()
    t, ref = prof.sample(RATE)
    n = 6000
    ctrl = {"pid": None, "fopid": FOPID(preset("healthy"), RATE),
            "ftc": FaultTolerantPair(FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE))}[kind]
    r = run_closed_loop(ref[:n], PlantParams(m_load=367.0), controller=ctrl, seed=4, dof_set=0.8,
                        faults=[FaultEvent(1.0, "leakage_lpm", 7.0)])
    loop = VelocityLoop(LoopSettings(controller=kind, latch_hold_s=1e-3), RATE)
    loop.set_mode("reference")
    u = np.empty(n)
    for k in range(n):
        out = loop.step(t[k], 1e-3, r.x_meas[k], r.p_a_meas[k], r.p_b_meas[k], command=ref[k], dof=0.8,
                        detected=True)
        u[k] = out.u
        assert (out.sol_y, out.sol_z) == (r.sol_y[k], r.sol_z[k])
    np.testing.assert_allclose(u, r.u, rtol=0, atol=1e-12)


def test_service_loop_energises_a_solenoid_from_the_first_sample():
    loop = VelocityLoop(LoopSettings(controller="ftc"), 1000.0)
    out = loop.step(0.0, 1e-3, 0.0, 0.55e6, 0.75e6)  # p_L = -0.0125 MPa, inside +-Omega
    assert (out.sol_y, out.sol_z) == (False, True)


def test_service_loop_derivative_weight_matches_the_fast_kernel():
    prof = dig_and_dump()
    t, ref = prof.sample(RATE)
    n = 5000
    pair = FaultTolerantPair(FOPID(preset("healthy"), RATE), FOPID(preset("faulty"), RATE, derivative_weight=0.0))
    r = run_closed_loop(ref[:n], PlantParams(m_load=163.0), controller=pair, seed=2, dof_set=0.8)
    loop = VelocityLoop(LoopSettings(controller="ftc", latch_hold_s=1e-3, faulty_derivative_weight=0.0), RATE)
    loop.set_mode("reference")
    u = [loop.step(t[k], 1e-3, r.x_meas[k], r.p_a_meas[k], r.p_b_meas[k], command=ref[k], dof=0.8,
                   detected=True).u for k in range(n)]
    np.testing.assert_allclose(u, r.u, rtol=0, atol=1e-12)
    assert r.metrics["saturated_fraction"] == 0.0  # no kick at the 2 s reference edge
