"""Truth-model plant: every effect against a hand calculation (docs/model.md, "Truth model")."""

import math

import numpy as np
import pytest

from eha.plant import PlantParams
from eha.plant.params import LPM, P_KL
from eha.plant.truth import (
    N_TS,
    P_ATM,
    Q_AIR,
    Q_K_EL,
    Q_K_IL,
    Q_TURB_I,
    Q_VISC,
    S_PF_A,
    TruthParams,
    TruthPlant,
    beta_eff,
    drive_accel,
    friction,
    leak_flow,
    sample_truth,
    spool_opening,
    transducer_step,
    truth_rhs,
    truth_sample_step,
    viscosity_ratio,
)


def test_bulk_modulus_with_air_hand_calculation():
    assert beta_eff(1e6, 689e6, 0.0, 1.2) == 689e6
    # X0 = 0.3 % at 1 atm, isothermal-ish n = 1.2, at 0.55 MPa gauge
    p_abs = 0.55e6 + P_ATM
    x = 0.003 * (P_ATM / p_abs) ** (1 / 1.2)
    hand = 689e6 / (1 + 689e6 * x / (1.2 * p_abs))
    assert beta_eff(0.55e6, 689e6, 0.003, 1.2) == pytest.approx(hand, rel=1e-12)
    # falls at low pressure, recovers at high pressure
    assert beta_eff(0.55e6, 689e6, 0.003, 1.2) < 0.7 * 689e6
    assert beta_eff(6e6, 689e6, 0.003, 1.2) > 0.95 * 689e6


def test_leak_path_laminar_to_turbulent():
    truth = TruthParams(leak_transition_pa=2e5)
    k = truth.leak_coeff(7.0, 3e6)
    c = math.sqrt(2e5 / 2)
    # the stated flow at the stated pressure: dp = R_lam Q + R_turb Q^2
    q = leak_flow(3e6, k, c, 1.0)
    assert q == pytest.approx(7.0 * LPM, rel=1e-12)
    assert (c / k) * q + q * q / k**2 == pytest.approx(3e6, rel=1e-12)
    # laminar at small dp: Q = dp k / c; turbulent at large dp: Q -> k sqrt(dp)
    assert leak_flow(10.0, k, c, 1.0) == pytest.approx(10.0 * k / c, rel=1e-4)
    assert leak_flow(1e9, k, c, 1.0) / (k * math.sqrt(1e9)) == pytest.approx(1.0, abs=0.01)
    assert leak_flow(-3e6, k, c, 1.0) == -q
    # a warmer (thinner) oil passes more through the laminar part
    assert leak_flow(1e5, k, c, 0.5) > leak_flow(1e5, k, c, 1.0)
    assert leak_flow(1e5, 0.0, c, 1.0) == 0.0


def test_friction_coulomb_stribeck():
    assert friction(0.0, 900.0, 150.0, 195.0, 5e-3, 1e-3) == 0.0
    # far above the Stribeck velocity: viscous + Coulomb
    assert friction(0.05, 900.0, 150.0, 195.0, 5e-3, 1e-3) == pytest.approx(900 * 0.05 + 150.0, rel=1e-9)
    # at the Stribeck velocity: Coulomb + (static - Coulomb)/e
    hand = 900 * 5e-3 + (150 + 45 / math.e) * math.tanh(5.0)
    assert friction(5e-3, 900.0, 150.0, 195.0, 5e-3, 1e-3) == pytest.approx(hand, rel=1e-12)
    assert friction(-0.05, 900.0, 150.0, 195.0, 5e-3, 1e-3) == -friction(0.05, 900.0, 150.0, 195.0, 5e-3, 1e-3)


def test_drive_torque_limit():
    j2pi = 2 * math.pi * 1e-3
    a, limited = drive_accel(50.0, 1e6, 8e-6, j2pi, 9.0)
    assert a == 50.0 and not limited
    # at 6 MPa the pump takes 8e-6 * 6e6 / 2 pi = 7.64 N m: 1.36 N m left to accelerate
    a, limited = drive_accel(500.0, 6e6, 8e-6, j2pi, 9.0)
    assert limited
    assert a == pytest.approx((9.0 - 8e-6 * 6e6 / (2 * math.pi)) / j2pi, rel=1e-12)


def test_motor_second_order_steady_state_and_lag():
    truth = TruthParams(plant=PlantParams(m_load=163.0), coulomb_n=0.0, air_fraction=0.0,
                        pump_leak_lpm_7mpa=0.0, case_drain_lpm_7mpa=0.0, motor_zeta=1.0)
    plant = TruthPlant(truth)
    w = []
    for k in range(4000):
        plant.step(k * 1e-3, 1e-3, 3.0, True, False)
        w.append(plant.omega_m)
    assert w[-1] == pytest.approx(5.8 * 3.0, rel=1e-3)
    # critically damped, 2 zeta / w_n = tau_m: w(t) = W (1 - (1 + w_n t) e^{-w_n t}), w_n = 6 rad/s
    wn = 2.0 / truth.plant.tau_m
    t = 0.5
    assert w[499] == pytest.approx(17.4 * (1 - (1 + wn * t) * math.exp(-wn * t)), rel=0.02)


def test_spool_overlap():
    assert spool_opening(0.05, 0.1) == 0.0
    assert spool_opening(0.55, 0.1) == pytest.approx(0.5)
    assert spool_opening(1.0, 0.1) == 1.0


def test_viscosity_drift():
    q = TruthParams(temp_rise_k=10.0, temp_tau_s=1000.0, visc_lambda=0.03).to_array()
    assert viscosity_ratio(0.0, q) == 1.0
    assert viscosity_ratio(1000.0, q) == pytest.approx(math.exp(-0.3 * (1 - math.exp(-1))), rel=1e-12)
    assert viscosity_ratio(1e7, q) == pytest.approx(math.exp(-0.3), rel=1e-9)


def test_transducer_bandwidth_offset_gain():
    q = TruthParams(transducer_tau=3e-4, offset_a=2e4, gain_a=0.01).to_array()
    ts = np.zeros(N_TS)
    pa, _ = transducer_step(ts, 1e6, 0.0, q, 1e-3)
    g = 1 - math.exp(-1e-3 / 3e-4)
    assert ts[S_PF_A] == pytest.approx(1e6 * g, rel=1e-12)
    assert pa == pytest.approx(1.01 * 1e6 * g + 2e4, rel=1e-12)


def test_pump_and_case_leakage_hand_calculation():
    truth = TruthParams(air_fraction=0.0, pump_leak_lpm_7mpa=0.3, case_drain_lpm_7mpa=0.1)
    p = truth.plant.to_array()
    q = truth.to_array()
    q[Q_VISC] = 1.0
    pa, pb = 3e6, 1e6
    d = truth_rhs(0.0, 0.0, pa, pb, 0.0, 0.0, 0.0, 0.0, 0.0, p, q)
    k_il, k_el = 0.3 * LPM / 7e6, 0.1 * LPM / 7e6
    assert q[Q_K_IL] == pytest.approx(k_il) and q[Q_K_EL] == pytest.approx(k_el)
    hand_a = 689e6 / 1.29e-3 * (-k_il * (pa - pb) - k_el * pa)
    hand_b = 689e6 / 1.094e-3 * (k_il * (pa - pb) - k_el * pb)
    assert d[2] == pytest.approx(hand_a, rel=1e-12)
    assert d[3] == pytest.approx(hand_b, rel=1e-12)
    # a thinner oil leaks more (laminar gaps, Q ~ 1/mu)
    q[Q_VISC] = 0.5
    assert truth_rhs(0.0, 0.0, pa, pb, 0.0, 0.0, 0.0, 0.0, 0.0, p, q)[2] == pytest.approx(2 * hand_a, rel=1e-12)


def test_leak_turbulence_volume_exchange():
    truth = TruthParams(air_fraction=0.0, turb_intensity=0.05, turb_tc=1e-5, temp_rise_k=0.0)
    p = truth.plant.to_array()
    p[P_KL] = truth.leak_coeff(7.0, 3e6)
    q = truth.to_array()

    def run(normal):
        st = np.array([0.0, 0.0, 3.5e6, 0.5e6, 0.0])
        ts = np.zeros(N_TS)
        truth_sample_step(0.0, 1e-3, st, ts, 0.0, False, False, p, q, 2, normal)
        return st

    a, b = run(1.0), run(0.0)
    ql = leak_flow(a[2] - a[3], p[P_KL], q[13], 1.0)  # after the deterministic step
    dv = 0.05 * abs(ql) * math.sqrt(2 * 1e-5 * 1e-3)
    assert b[2] - a[2] == pytest.approx(689e6 / 1.29e-3 * dv, rel=1e-3)
    assert a[3] - b[3] == pytest.approx(689e6 / 1.094e-3 * dv, rel=1e-3)
    q[Q_TURB_I] = 0.0
    assert np.array_equal(run(1.0), run(0.0))


def test_sample_truth_ranges_and_determinism():
    base = PlantParams()
    rigs = [sample_truth(s) for s in range(40)]
    assert sample_truth(3) == sample_truth(3)
    for r in rigs:
        for name in ("K_m", "V_d", "tau_m", "A_a", "V_oa", "V_ob", "beta_e"):
            assert 0.95 <= getattr(r.plant, name) / getattr(base, name) <= 1.05
        assert 0.0 <= r.plant.m_load <= 400.0
        assert abs(r.offset_a) <= 3e4 and abs(r.offset_b) <= 3e4
        assert 0.5 <= r.noise_scale <= 2.0
        assert 0.0 <= r.to_array()[Q_AIR] <= 0.005
    assert len({r.plant.K_m for r in rigs}) == 40
    assert sample_truth(1, load=100.0).plant.m_load == 100.0
    # A given load changes the load only: the same rig otherwise (scenario and simulator pass their load).
    for s in (1, 10003):
        free = sample_truth(s)
        fixed = sample_truth(s, load=100.0)
        assert fixed.model_copy(update={"plant": fixed.plant.model_copy(update={"m_load": free.plant.m_load})}) == free


def test_truth_closed_loop_tracks_and_faults_apply():
    from eha.control.profiles import dig_and_dump
    from eha.sim import FaultEvent, run_closed_loop

    truth = sample_truth(5, load=163.0)
    r = run_closed_loop(dig_and_dump(), truth=truth, seed=1)
    assert r.metrics["rmse_est"] < 0.04 and r.metrics["max_abs_u"] < 6.4
    leak = run_closed_loop(dig_and_dump(), truth=truth, seed=1, faults=[FaultEvent(0.0, "leakage_lpm", 7.0)])
    assert leak.metrics["max_abs_u"] > r.metrics["max_abs_u"] + 0.3
    with pytest.raises(ValueError):
        run_closed_loop(dig_and_dump(), PlantParams(), truth=truth)


def test_the_simulator_service_runs_the_truth_rig_of_its_seed_at_its_load():
    from eha.services.simulator.service import SimulatorService, SimulatorSettings
    from fakes import RecordingSession

    settings = SimulatorSettings(timing="free", plant_model="truth", truth_seed=10003,
                                 plant=PlantParams(m_load=163.0))
    sim = SimulatorService(settings, RecordingSession())
    rig = sample_truth(10003, load=163.0)
    assert isinstance(sim.plant, TruthPlant)
    assert sim.plant.truth == rig and sim.plant.params.m_load == 163.0
    assert sim.plant.truth.air_fraction == sample_truth(10003).air_fraction


def test_a_truth_scenario_runs_its_rig_and_differs_from_the_design_model():
    from eha.sim.scenario import ControllerSpec, DetectionSpec, ScenarioSpec, run_scenario

    base = ScenarioSpec(profile="dig-and-dump", loads=(163.0,), controller=ControllerSpec(kind="fopid"),
                        detection=DetectionSpec(enabled=False))
    design = run_scenario(base).runs[0].metrics["whole"]
    truth = [run_scenario(base.model_copy(update={"plant": "truth", "plant_seed": s})).runs[0].metrics["whole"]
             for s in (3, 4)]
    for m in truth:
        assert m["rmse"] < 0.04  # the healthy FOPID still tracks a rig within the plate-data tolerances
    assert len({design["rmse"], truth[0]["rmse"], truth[1]["rmse"]}) == 3
