"""A service's status lists its declared counters from the start."""

from eha.services.controller.service import ControllerService, ControllerSettings


def test_the_controller_reports_its_robustness_counters_at_zero_before_any_event():
    counters = ControllerService(ControllerSettings(), session=None).status().counters
    assert {name: counters[name] for name in ControllerService.counter_names} == dict.fromkeys(
        ControllerService.counter_names, 0)


def test_the_fault_detector_reports_its_counters_at_zero_before_any_sample():
    from eha.services.fault_detector.service import FaultDetectorService, FaultDetectorSettings

    counters = FaultDetectorService(FaultDetectorSettings(), session=None).status().counters
    assert {name: counters[name] for name in FaultDetectorService.counter_names} == dict.fromkeys(
        FaultDetectorService.counter_names, 0)
    assert {"samples", "published", "undecidable", "sequence_gaps"} <= set(FaultDetectorService.counter_names)
