"""Solenoid logic with hysteresis."""

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from eha.control.valve import SolenoidLogic, load_pressure, valve_update


@settings(deadline=None)  # the first call may compile the kernel
@given(p=st.lists(st.tuples(st.floats(-1e6, 1e6), st.floats(-1e6, 1e6)), min_size=1, max_size=200),
       omega=st.floats(0.0, 0.5e6))
def test_one_solenoid_on_and_switch_only_past_omega(p, omega):
    y, z = False, False
    for k, (pl, dp) in enumerate(p):
        ny, nz = valve_update(pl, y, z, omega, dp)
        assert ny != nz  # exactly one energised
        if k == 0 and abs(pl) <= omega:
            assert ny == (dp > 0.0)  # first choice inside the band: the lower chamber
        elif (ny, nz) != (y, z):
            assert abs(pl) > omega
            assert ny == (pl > 0)
        y, z = ny, nz


@settings(deadline=None)
@given(pl=st.floats(-0.2e6, 0.2e6), dp=st.floats(-1e6, 1e6), omega=st.floats(0.2e6, 0.5e6))
def test_de_energised_start_opens_the_lower_chamber_inside_the_band(pl, dp, omega):
    # Both off is the disarmed safe state, not an operating one: with it a
    # retraction traps the area-ratio flow (docs/control.md section 7).
    assert valve_update(pl, False, False, omega, dp) == (dp > 0.0, dp <= 0.0)


def test_de_energised_start_beyond_the_band_follows_p_l():
    assert valve_update(0.3e6, False, False, 0.2e6, -1e6) == (True, False)
    assert valve_update(-0.3e6, False, False, 0.2e6, 1e6) == (False, True)


def test_rest_pressures_at_home_open_side_a():
    # At rest at home without load p_a is the charge pressure and p_b = p_a / alpha:
    # p_L = 0 (its sign is noise) and side a is the one already at charge pressure.
    v = SolenoidLogic(omega=0.2e6)
    assert v.update_pressures(0.5516e6, 0.5516e6 / 0.75) == (False, True)


def test_zero_hysteresis_follows_sign():
    v = SolenoidLogic(omega=0.0)
    assert v.update(1.0) == (True, False)
    assert v.update(-1.0) == (False, True)
    assert v.update(0.0) == (False, True)  # keeps the latch at exactly zero


def test_hysteresis_band_keeps_state():
    v = SolenoidLogic(omega=0.2e6)
    seq = [0.3e6, 0.1e6, -0.1e6, -0.19e6, -0.21e6, 0.0, 0.19e6, 0.25e6]
    out = [v.update(p) for p in seq]
    ys = [s[0] for s in out]
    assert ys == [True, True, True, True, False, False, False, True]


def test_invalid_latch_resolved_and_load_pressure():
    assert valve_update(0.0, True, True, 0.2e6, -1.0) == (True, False)
    assert valve_update(-1.0, True, True, 0.2e6, 1.0) == (False, True)
    assert np.isclose(load_pressure(1e6, 1e6), 0.25e6)
