"""Composition: which services share a process, and what must agree between them."""

from __future__ import annotations

import os

import pytest

from eha.cli.up import OBSERVER_NICE, UP_SERVICES, loop_core, process_groups, process_overrides
from eha.compose import main, parse_names, service_classes
from eha.service import _one_process_settings
from eha.settings import ServiceSettings, known_services
from eha.zenoh_config import ZenohSettings


def test_every_service_can_be_composed():
    for name in known_services():
        cls, settings_cls = service_classes(name)
        assert cls.name == name and issubclass(settings_cls, ServiceSettings)


def test_layouts_split_the_up_services_into_processes():
    names = list(UP_SERVICES)
    assert process_groups(names, "none") == [[n] for n in names]
    fast = process_groups(names, "fast-loop")
    assert fast[0] == ["simulator", "controller"] and sorted(sum(fast, [])) == sorted(names)
    assert process_groups(names, "all") == [names]
    # A layout naming a service that is not started composes nothing of it.
    assert process_groups(["simulator", "recorder"], "fast-loop") == [["simulator"], ["recorder"]]


def test_only_processes_off_the_loop_path_run_nicer():
    nicer = ["--set", f"nice={OBSERVER_NICE}"]
    fast = process_groups(list(UP_SERVICES), "fast-loop")
    assert [process_overrides(g, fast, 1) for g in fast] == [[]] + [nicer] * (len(fast) - 1)
    apart = process_groups(list(UP_SERVICES), "none")
    assert [process_overrides(g, apart) for g in apart] == [
        [] if n in ("simulator", "controller") else nicer for n in UP_SERVICES]
    assert process_overrides(list(UP_SERVICES), [list(UP_SERVICES)], 1) == []  # --compose all
    assert process_overrides(["io-bridge"], [["io-bridge"]], 1) == []


def test_a_loop_split_over_two_processes_shares_one_core_and_yields():
    one_core = ["--set", "cpu_affinity=[1]", "--set", "yield_after_loop_message=true"]
    apart = process_groups(list(UP_SERVICES), "none")
    assert [process_overrides(g, apart, 1) for g in apart] == [
        one_core if n in ("simulator", "controller") else ["--set", f"nice={OBSERVER_NICE}"] for n in UP_SERVICES]
    # Without a controller of its own process there is no split loop to place.
    alone = [["simulator"], ["denoiser"]]
    assert process_overrides(["simulator"], alone, 1) == []
    assert loop_core() in (None, max(os.sched_getaffinity(0)))


def test_names_are_joined_by_plus_once_each():
    assert parse_names("simulator+controller") == ["simulator", "controller"]
    for bad in ("", "simulator+simulator", "+"):
        with pytest.raises(ValueError):
            parse_names(bad)


def test_bad_compositions_exit_2_before_opening_a_session(capsys):
    assert main(["simulator+controler"]) == 2
    assert "no such service" in capsys.readouterr().out
    assert main([]) == 2


def test_process_settings_must_agree():
    a = ServiceSettings(zenoh=ZenohSettings(rig="a"))
    b = ServiceSettings(zenoh=ZenohSettings(rig="b"))
    cls, _ = service_classes("controller")
    with pytest.raises(ValueError, match="zenoh"):
        _one_process_settings([(cls, a), (cls, b)])
    with pytest.raises(ValueError, match="cpu_affinity"):
        _one_process_settings([(cls, a), (cls, a.model_copy(update={"cpu_affinity": [0]}))])
    with pytest.raises(ValueError, match="nice"):
        _one_process_settings([(cls, a), (cls, a.model_copy(update={"nice": 10}))])
