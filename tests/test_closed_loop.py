"""Fast closed loop: reproducibility, consistency with the per-sample parts."""

import numpy as np
import pytest

from eha.control.fopid import FOPID
from eha.control.gains import preset
from eha.control.profiles import dig_and_dump, step_profile
from eha.plant import PlantParams, SensorConfig, SensorModel
from eha.sim import FaultEvent, run_closed_loop


def test_same_seed_bit_identical_different_seed_differs():
    prof = step_profile(0.05, 0.5, 1.0)
    a = run_closed_loop(prof, seed=3)
    b = run_closed_loop(prof, seed=3)
    c = run_closed_loop(prof, seed=4)
    for name in ("x", "v_est", "p_a_meas", "u"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.p_a_meas, c.p_a_meas)


def test_measured_pressures_match_sample_by_sample_sensor_model():
    prof = step_profile(0.05, 0.2, 0.5)
    r = run_closed_loop(prof, seed=11)
    s = SensorModel(SensorConfig(), seed=11)
    for k in range(r.t.size):
        ca, cb, n = s.sample(r.t[k], r.p_a[k], r.p_b[k], r.x[k])
        pa, pb, x = s.to_physical(ca, cb, n)
        assert (pa, pb, x) == (r.p_a_meas[k], r.p_b_meas[k], r.x_meas[k])


@pytest.mark.parametrize("m_load", [0.0, 367.0])
def test_thesis_pid_tracks_four_pulse_profile(m_load):
    r = run_closed_loop(dig_and_dump(), PlantParams(m_load=m_load))
    m = r.metrics
    assert m["max_abs_u"] < 6.4  # never saturates
    assert m["saturated_fraction"] == 0.0
    assert m["ripple_pp"] < 0.02  # no sustained oscillation
    assert m["rmse_est"] < 0.03
    assert abs(m["final_x"]) < 0.02  # back near home
    assert not np.any(r.sol_y & r.sol_z)


def test_fopid_plugs_in_and_leakage_fault_changes_response():
    prof = step_profile(0.05, 0.5, 3.0)
    fo = FOPID(preset("healthy"), rate_hz=1000.0)
    healthy = run_closed_loop(prof, PlantParams(m_load=163.0), controller=fo)
    assert healthy.metrics["max_abs_u"] < 6.4
    leaky = run_closed_loop(prof, PlantParams(m_load=163.0), controller=fo,
                            faults=[FaultEvent(1.0, "leakage_lpm", 7.0, 3e6)])
    np.testing.assert_array_equal(healthy.u[:1000], leaky.u[:1000])
    assert not np.array_equal(healthy.u[1000:], leaky.u[1000:])
    # The controller compensates the leak with more pump flow.
    assert leaky.u[3000:3500].mean() > healthy.u[3000:3500].mean()


def test_rate_100hz_runs():
    r = run_closed_loop(step_profile(0.05, 1.0, 3.0), rate_hz=100.0, window=10)
    assert r.t.size == 500
    assert np.isfinite(r.x).all()


def test_saturation_is_reported():
    r = run_closed_loop(step_profile(0.12, 0.2, 2.5), PlantParams(m_load=367.0))
    assert r.metrics["max_abs_u"] == pytest.approx(6.4)
    assert r.metrics["saturated_fraction"] > 0.0


def test_kernel_plant_equals_per_step_plant():
    # Replaying the kernel's inputs through EHAPlant.step reproduces its states
    # bit for bit (same integrator, sub-steps and valve-opening lag).
    from eha.plant import EHAPlant

    prof = dig_and_dump()
    params = PlantParams(m_load=163.0)
    r = run_closed_loop(prof, params, duration=8.0)
    plant = EHAPlant(params)
    for k in range(r.t.size):
        assert plant.position == r.x[k] and plant.p_b == r.p_b[k]
        plant.step(r.t[k], 1e-3, r.u[k], bool(r.sol_y[k]), bool(r.sol_z[k]))


@pytest.mark.parametrize("kind", ["pid", "fopid"])
def test_light_load_retraction_does_not_reach_relief(kind):
    # Seed 8 at 0 kg: the measured load pressure stays inside +-Omega until the
    # first retraction; with the valve left de-energised the rod side was
    # compressed to the relief pressure (6.72 MPa) on that stroke.  With one
    # path open the excess flow of the retraction leaves through the
    # flow-control orifice (about 2 MPa on the rod side if it is side a).
    ctrl = None if kind == "pid" else FOPID(preset("healthy"), 1000.0)
    r = run_closed_loop(dig_and_dump(), PlantParams(m_load=0.0), controller=ctrl, seed=8)
    assert np.all(r.sol_y != r.sol_z)
    assert max(r.p_a.max(), r.p_b.max()) < 0.5 * PlantParams().p_relief
