"""The flow-balance detector on the identified plant simulator (packaged calibration, held-out seeds)."""

import numpy as np
import pytest

from eha.detection.flow_balance import FlowDecision, default_model, flow_blocks, flow_estimates
from eha.detection.simrig import flow_record, simulate

pytestmark = pytest.mark.slow


def decisions(load, seed, duration, faults=()):
    m = default_model()
    rec = flow_record(simulate(load, seed, duration, faults))
    return FlowDecision(m).run(flow_estimates(flow_blocks(**rec, dt=1e-3, settings=m.settings), m.settings))


@pytest.mark.parametrize("load", [0.0, 367.0])
def test_healthy_held_out_run_is_not_detected(load):
    d = decisions(load, 50, 120.0)
    assert sum(x.ready for x in d) > 100  # of 239 blocks (0 kg: fewer blocks with a closed chamber above charge)
    assert not any(x.detected for x in d)


@pytest.mark.parametrize("lpm", [1.2, 7.0])
def test_leak_is_detected_quickly_and_estimated(lpm):
    d = decisions(163.0, 51, 60.0, [(20.0, "leakage_lpm", lpm)])
    after = [x for x in d if x.t > 20.0]
    first = next(x.t for x in after if x.detected) - 20.0
    assert first <= 15.0
    late = [x for x in after if x.t > 35.0]
    assert all(x.fault_type == "internal_leakage" for x in late)
    assert np.median([x.leak_lpm for x in late]) == pytest.approx(lpm, rel=0.1)


def test_bulk_modulus_change_is_not_reported_as_leakage():
    d = decisions(367.0, 52, 90.0, [(20.0, "bulk_modulus", 344.5e6)])
    late = [x for x in d if x.t > 60.0]
    assert not any(x.fault_type == "internal_leakage" for x in d)
    assert sum(x.fault_type == "bulk_modulus" for x in late) > 0.8 * len(late)
