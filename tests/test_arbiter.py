"""Fuzzy arbiter (eq 62) and the DoF_set latch (section 5.4.2)."""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from eha.control.arbiter import (
    ArbiterConfig,
    DofLatch,
    FuzzyArbiter,
    arbiter_blend,
    arbiter_weights,
    time_median,
)

dofs = st.floats(0.0, 5.0)
volts = st.floats(-6.4, 6.4)


@st.composite
def configs(draw):
    """Random valid breakpoint sets."""
    pos_start, pos_peak, pos_end = sorted(draw(st.lists(st.floats(0.0, 1.0), min_size=3, max_size=3)))
    assume(pos_start < pos_peak < pos_end and pos_peak - pos_start > 1e-3 and pos_end - pos_peak > 1e-3)
    # overlapping supports: neg_end > pos_start and pp_start < pos_end
    neg_end = draw(st.floats(pos_start + 1e-3, 1.0))
    pp_start = draw(st.floats(0.0, pos_end - 1e-3))
    pp_full = draw(st.floats(pp_start + 1e-3, 1.0))
    return ArbiterConfig(
        neg_end=neg_end, pos_start=pos_start, pos_peak=pos_peak, pos_end=pos_end,
        pp_start=pp_start, pp_full=pp_full,
    )


def test_default_weights_at_latched_values():
    arb = FuzzyArbiter()
    _, w_f = arb.weights([0.0, 0.07, 0.15, 0.8, 1.0, 3.0])
    np.testing.assert_allclose(w_f, [0.0, 0.07 / 0.15 / 2, 0.5, 1.0, 1.0, 1.0], rtol=1e-12)
    # Ruspini partition: memberships sum to one
    m = arb.memberships(np.linspace(0, 2, 101))
    np.testing.assert_allclose(m.sum(axis=-1), 1.0)


@settings(deadline=None)
@given(volts, volts)
def test_boundary_outputs(u_h, u_f):
    arb = FuzzyArbiter()
    bp = arb.breakpoints
    assert arb(0.0, u_h, u_f) == pytest.approx(u_h, abs=1e-12)
    assert arb(-0.5, u_h, u_f) == pytest.approx(u_h, abs=1e-12)
    for d in (1.0, 1.5, np.inf):
        assert arb(d, u_h, u_f) == pytest.approx(u_f, abs=1e-12)
        assert arbiter_blend(d, u_h, u_f, bp) == pytest.approx(u_f, abs=1e-12)
    assert arbiter_blend(0.0, u_h, u_f, bp) == pytest.approx(u_h, abs=1e-12)


@given(configs(), volts, volts)
def test_any_valid_config_gives_uh_at_0_and_uf_at_1(cfg, u_h, u_f):
    arb = FuzzyArbiter(cfg)
    assert arb(0.0, u_h, u_f) == pytest.approx(u_h, abs=1e-9)
    assert arb(1.0, u_h, u_f) == pytest.approx(u_f, abs=1e-9)


@given(configs())
def test_memberships_never_sum_to_zero(cfg):
    arb = FuzzyArbiter(cfg)
    d = np.concatenate([np.linspace(0.0, 1.2, 2401), list(cfg.as_array())])
    assert np.all(arb.memberships(d).sum(axis=-1) > 0)


@given(dofs, st.floats(1e-9, 1e-3), volts, volts)
def test_continuity_of_default_arbiter(d, h, u_h, u_f):
    # w_F is piecewise linear with slope at most 0.5 / 0.15 for the defaults
    arb = FuzzyArbiter()
    lipschitz = 0.5 / 0.15
    du = abs(arb(d + h, u_h, u_f) - arb(d, u_h, u_f))
    assert du <= lipschitz * h * abs(u_h - u_f) + 1e-12


@settings(deadline=None)
@given(configs(), dofs, volts, volts)
def test_kernel_matches_vectorised(cfg, d, u_h, u_f):
    arb = FuzzyArbiter(cfg)
    w_h, w_f = arbiter_weights(d, cfg.as_array())
    ref_h, ref_f = arb.weights(d)
    assert w_h == pytest.approx(float(ref_h), abs=1e-12)
    assert w_f == pytest.approx(float(ref_f), abs=1e-12)
    assert arbiter_blend(d, u_h, u_f, cfg.as_array()) == pytest.approx(float(arb(d, u_h, u_f)), abs=1e-9)


def test_nan_dof():
    bp = ArbiterConfig().as_array()
    assert arbiter_weights(np.nan, bp) == (1.0, 0.0)
    with pytest.raises(ValueError):
        FuzzyArbiter().weights([0.1, np.nan])


@pytest.mark.parametrize(
    "kwargs",
    [
        dict(pos_start=0.2, neg_end=0.15),  # gap between mu- and mu+
        dict(pp_start=0.85),  # gap between mu+ and mu++
        dict(pos_peak=0.9),  # peak beyond pos_end
        dict(pp_full=0.1),  # pp_full below pp_start
        dict(pos_end=1.2),  # mu+ non-zero at DoF = 1
        dict(extra=1.0),
    ],
)
def test_config_validation(kwargs):
    with pytest.raises(ValueError):
        ArbiterConfig(**kwargs)


# -- latch --------------------------------------------------------------


def _feed(latch, t0, dt, n, dof=0.5, detected=True):
    states = []
    for i in range(n):
        states.append(latch.step(t0 + i * dt, dt, dof, detected))
    return states


@pytest.mark.parametrize("dt", [1e-3, 0.01, 0.512, 0.5])
def test_latch_exact_hold_time(dt):
    latch = DofLatch(hold_s=20.0)
    _feed(latch, 0.0, dt, 37, detected=False)  # healthy prelude
    n_needed = int(np.ceil(20.0 / dt - 1e-9))
    states = _feed(latch, 37 * dt, dt, n_needed)
    assert not any(s.latched for s in states[:-1])
    assert states[-1].latched and states[-1].detector_dormant
    assert states[-1].held_s == pytest.approx(n_needed * dt)
    assert states[-2].held_s < 20.0


def test_latch_restarts_on_drop_and_on_zero_dof():
    latch = DofLatch(hold_s=2.0)
    dt = 0.1
    _feed(latch, 0.0, dt, 19)
    assert latch.step(1.9, dt, 0.4, False).held_s == 0.0  # drop
    _feed(latch, 2.0, dt, 19)
    s = latch.step(3.9, dt, 0.0, True)  # detected but DoF back to 0
    assert not s.latched and s.held_s == 0.0
    states = _feed(latch, 4.0, dt, 20, dof=0.15)
    assert [s.latched for s in states].index(True) == 19
    assert states[-1].dof_set == 0.15


def test_latch_holds_value_and_ignores_inputs_until_maintenance():
    latch = DofLatch(hold_s=1.0)
    assert latch.state.dof_set == 0.0 and not latch.state.detector_dormant
    dofs_in = np.linspace(0.5, 0.8, 10)
    for i, d in enumerate(dofs_in):
        s = latch.step(0.1 * i, 0.1, float(d), True)
    assert s.latched and s.dof_set == dofs_in[-1]  # the value at the hold mark
    for d, det in [(0.0, False), (0.3, True), (np.nan, False)]:
        s = latch.step(5.0, 0.1, d, det)
        assert s.latched and s.dof_set == dofs_in[-1] and s.detector_dormant
    latch.maintenance_done()
    s = latch.state
    assert not s.latched and not s.detector_dormant and s.dof_set == 0.0 and s.held_s == 0.0
    # detection is live again and needs a fresh full hold
    assert not latch.step(6.0, 0.5, 0.2, True).latched
    assert latch.step(6.5, 0.5, 0.2, True).latched


def test_latch_rejects_bad_arguments():
    with pytest.raises(ValueError):
        DofLatch(hold_s=0.0)
    with pytest.raises(ValueError):
        DofLatch().step(0.0, 0.0, 0.1, True)
    # a non-finite DoF is no indication
    latch = DofLatch(hold_s=0.2)
    assert latch.step(0.0, 0.1, np.nan, True).held_s == 0.0


def test_latch_feeds_arbiter():
    latch = DofLatch(hold_s=0.3)
    arb = FuzzyArbiter()
    u = [arb(latch.step(0.1 * i, 0.1, 0.8, True).dof_set, 1.0, 3.0) for i in range(4)]
    assert u[:2] == [1.0, 1.0] and u[2] == pytest.approx(3.0) and u[3] == pytest.approx(3.0)


def test_latch_track_intermittent_latches_the_median_of_the_hold():
    # 5 s on / 5 s off at the detector's 0.5 s cadence, with a window-averaged DoF that
    # alternates between two levels: the thesis latch takes the phase at the hold's end.
    dofs = [0.8 if (k // 10) % 2 == 0 else 0.3 for k in range(80)]
    ends = {}
    for mode in ("thesis", "track"):
        for shift in range(0, 20, 3):
            latch = DofLatch(hold_s=20.0, severity=mode)
            for k, d in enumerate(dofs[shift:] + dofs[:shift]):
                st = latch.step(k * 0.5, 0.5, d, True)
            ends.setdefault(mode, set()).add(round(st.dof_set, 6))
    assert len(ends["thesis"]) == 2  # 0.3 or 0.8 depending on the phase
    assert ends["track"] == {0.55}  # the median of the hold, whatever the phase


def test_latch_track_follows_a_growing_fault_monotonically():
    latch = DofLatch(hold_s=20.0, severity="track")
    t = 0.0
    sets = []
    for k in range(600):  # DoF ramps 0 -> 0.9 over 300 s
        d = 0.9 * k / 600
        st = latch.step(t, 0.5, d, d > 0.05)
        t += 0.5
        sets.append(st.dof_set)
    assert st.latched and not st.detector_dormant
    # the latched value stays within one hold (20 s = 0.06 DoF) plus the raise margin of the indication
    assert sets[-1] > 0.7
    assert all(b >= a for a, b in zip(sets, sets[1:]))
    st = latch.step(t, 0.5, 0.1, True)
    assert st.dof_set == sets[-1]
    latch.maintenance_done()
    assert latch.state.dof_set == 0.0 and not latch.state.latched


def _hold(latch, dof, seconds, dt=0.5):
    for _ in range(int(round(seconds / dt))):
        st = latch.step(0.0, dt, dof, True)
    return st


def test_latch_track_settles_on_the_median_of_the_episode_not_on_its_highest_hold():
    # Hold medians that jump about, as an intermittent leak's do: only a hold more than
    # 25 % above the episode's median restarts the episode; the others join it.
    latch = DofLatch(hold_s=20.0, severity="track")
    sets = [_hold(latch, d, 20.0).dof_set for d in (0.2, 0.6, 0.3, 0.5)]
    # 0.2 latched; 0.6 > 1.25 x 0.2 restarts; {0.6, 0.3} -> 0.45; 0.5 < 1.25 x 0.45 joins: {0.6, 0.3, 0.5} -> 0.5
    assert sets == pytest.approx([0.2, 0.6, 0.45, 0.5])


def test_latch_track_counts_indications_cut_short_by_their_share_of_the_episode():
    latch = DofLatch(hold_s=20.0, severity="track")
    assert _hold(latch, 0.4, 20.0).dof_set == pytest.approx(0.4)
    _hold(latch, 0.05, 0.5)  # one low reading, then a healthy decision
    assert latch.step(0.0, 0.5, 0.0, False).dof_set == pytest.approx(0.4)  # {0.4: 20 s, 0.05: 0.5 s}
    sets = []
    for _ in range(2):  # 10 s of 0.2 twice, each ended by a healthy decision
        _hold(latch, 0.2, 10.0)
        sets.append(latch.step(0.0, 0.5, 0.0, False).dof_set)
    # {0.05: 0.5 s, 0.2: 10 s, 0.4: 20 s}: 0.4 still holds more than half the time;
    # {0.05: 0.5 s, 0.2: 20 s, 0.4: 20 s}: now 0.2 and below do
    assert latch.state.latched and sets == pytest.approx([0.4, 0.2])


def test_latch_track_episode_memory_is_bounded():
    rng = np.random.default_rng(3)
    latch = DofLatch(hold_s=1.0, severity="track")
    for d in rng.uniform(0.01, 1.0, 50_000):  # a day's worth of distinct DoF values
        latch.step(0.0, 0.5, float(d), True)
    assert latch.state.latched and 0.01 <= latch.state.dof_set <= 1.0
    assert len(latch._episode) <= 10 ** DofLatch.EPISODE_DECIMALS + 1


def test_latch_thesis_mode_unchanged():
    latch = DofLatch(hold_s=1.0)
    for k in range(4):
        st = latch.step(k * 0.5, 0.5, 0.2 + 0.1 * k, True)
    assert st.latched and st.dof_set == pytest.approx(0.3) and st.detector_dormant
    with pytest.raises(ValueError):
        DofLatch(severity="other")


def test_latch_undecidable_time_pauses_and_counts_only_when_the_fault_is_seen_again():
    dt = 0.5
    latch = DofLatch(hold_s=4.0)
    for _ in range(2):
        latch.step(0.0, dt, 0.8, True)  # 1 s seen
    for _ in range(4):
        st = latch.step(0.0, dt, 0.0, False, decidable=False)  # 2 s unseen: neither clears nor latches
        assert not st.latched and st.held_s == pytest.approx(1.0)
    st = latch.step(0.0, dt, 0.8, True)  # seen again: the unseen 2 s count, 3.5 s in all
    assert st.held_s == pytest.approx(3.5) and not st.latched
    assert latch.step(0.0, dt, 0.8, True).latched  # 4 s: latched on a decided indication

    fresh = DofLatch(hold_s=4.0)
    fresh.step(0.0, dt, 0.8, True)
    for _ in range(20):
        fresh.step(0.0, dt, 0.0, False, decidable=False)
    st = fresh.step(0.0, dt, 0.0, False)  # decided healthy: the unseen time is dropped with the hold
    assert st.held_s == 0.0 and not st.latched
    assert fresh.step(0.0, dt, 0.8, True).held_s == pytest.approx(dt)

    blind = DofLatch(hold_s=1.0)
    for _ in range(100):  # undecidable from the start: never latches, holds nothing
        st = blind.step(0.0, dt, 0.9, True, decidable=False)
    assert not st.latched and st.held_s == 0.0


@given(st.lists(st.sampled_from([0.0, 0.07, 0.15, 0.3, 0.55, 0.8]), min_size=1, max_size=60),
       st.sampled_from([1e-3, 0.5]))
def test_time_median_of_equal_samples_is_the_median(dofs, dt):
    runs = []
    for d in dofs:  # run-length coded, as the latch keeps them
        if runs and runs[-1][0] == d:
            runs[-1][1] += dt
        else:
            runs.append([d, dt])
    assert time_median(runs) == pytest.approx(float(np.median(dofs)), abs=1e-12)
