"""The command guard: disarmed by default, bounded, watched, latched."""

from __future__ import annotations

import math

from hypothesis import given, strategies as st

from eha.safety import CommandGuard, GuardSettings


def test_starts_disarmed_and_ignores_commands():
    g = CommandGuard()
    assert not g.accept(0.0, 2.0, True, False)
    out = g.output(0.0)
    assert (out.u, out.sol_y, out.sol_z, out.armed) == (0.0, False, False, False)


def test_armed_passes_valid_commands_and_clamps():
    g = CommandGuard(GuardSettings(u_limit=6.4, timeout_s=0.05))
    g.arm(0.0)
    assert g.accept(0.001, 9.0, True, False)
    out = g.output(0.002)
    assert out.u == 6.4 and out.sol_y and not out.sol_z and g.counters["clamped"] == 1


def test_both_solenoids_and_nan_are_rejected():
    g = CommandGuard()
    g.arm(0.0)
    assert not g.accept(0.001, 1.0, True, True)
    assert not g.accept(0.001, math.nan, False, True)
    assert g.output(0.002).u == 0.0
    assert g.counters["rejected_both_solenoids"] == 1 and g.counters["rejected_nonfinite"] == 1


def test_watchdog_trips_and_latches_until_rearmed():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0)
    g.accept(0.01, 3.0, False, True)
    assert g.output(0.05).u == 3.0
    out = g.output(0.0601)
    assert out.tripped and out.u == 0.0 and not out.sol_z
    # A fresh command does not clear a trip: re-arming does.
    assert not g.accept(0.07, 3.0, False, True)
    assert g.output(0.071).u == 0.0
    g.arm(0.08)
    assert g.accept(0.081, 3.0, False, True) and g.output(0.082).u == 3.0


@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True), st.booleans(), st.booleans()),
                max_size=50))
def test_output_is_always_bounded_and_never_both_solenoids(commands):
    g = CommandGuard(GuardSettings(u_limit=6.4))
    g.arm(0.0)
    for i, (u, y, z) in enumerate(commands):
        g.accept(i * 1e-3, u, y, z)
        out = g.output(i * 1e-3)
        assert abs(out.u) <= 6.4 and math.isfinite(out.u)
        assert not (out.sol_y and out.sol_z)


def test_explicit_trip_is_latched():
    g = CommandGuard()
    g.arm(0.0)
    g.accept(0.0, 2.0, True, False)
    g.trip("lock-step command missing")
    out = g.output(0.001)
    assert out.tripped and out.u == 0.0 and out.reason == "lock-step command missing"
    assert not g.accept(0.002, 2.0, True, False)


def test_only_the_armer_nonce_moves_the_machine():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    assert g.arm(0.0, "a1")
    assert not g.accept(0.01, 3.0, False, True, nonce="b2")
    assert not g.accept(0.01, 3.0, False, True)  # no nonce is foreign too
    assert g.counters["rejected_foreign"] == 2
    # Foreign commands feed no watchdog: the armer's silence still trips the guard.
    assert g.output(0.0501).tripped
    g.arm(0.06, "a1")
    assert g.accept(0.061, 3.0, False, True, nonce="a1") and g.output(0.062).u == 3.0


def test_a_second_armer_cannot_take_over_a_live_guard():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    assert g.arm(0.0, "first")
    assert not g.arm(0.01, "second") and g.owner == "first"
    assert g.arm(0.01, "first")  # the same instance re-arms (next run)
    assert g.counters["arm_refused_owned"] == 1
    g.disarm("operator")  # disarm is always allowed: it is the safe direction
    assert g.owner is None and g.arm(0.02, "second")


def test_a_tripped_guard_may_be_rearmed_by_another_instance():
    g = CommandGuard(GuardSettings(timeout_s=0.05))
    g.arm(0.0, "first")
    assert g.output(0.06).tripped
    assert g.arm(0.07, "second") and g.accept(0.071, 1.0, False, False, nonce="second")


@given(st.lists(st.tuples(st.sampled_from(["own", "other", None]), st.floats(-10, 10)), max_size=40))
def test_foreign_commands_never_reach_the_output(commands):
    g = CommandGuard(GuardSettings(timeout_s=1.0))
    g.arm(0.0, "own")
    applied = 0.0
    for i, (nonce, u) in enumerate(commands):
        if g.accept(i * 1e-3, u, False, False, nonce=nonce):
            applied = max(-6.4, min(6.4, u))
        assert g.output(i * 1e-3).u == applied
