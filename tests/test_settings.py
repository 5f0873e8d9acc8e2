"""Settings: layered, validated, unknown keys are errors."""

from __future__ import annotations

import pytest
from pydantic import ValidationError

from eha.settings import ServiceSettings, load_settings, parse_override
from eha.zenoh_config import ZenohSettings, hub_settings


def test_defaults_are_loopback_peer_without_multicast():
    z = ZenohSettings()
    assert z.mode == "peer" and not z.multicast_scouting
    assert all("127.0.0.1" in e for e in z.connect + z.listen)


def test_file_env_cli_layering(tmp_path, monkeypatch):
    f = tmp_path / "s.toml"
    f.write_text('log_level = "DEBUG"\n[zenoh]\nrig = "filerig"\nmode = "client"\n')
    assert load_settings(ServiceSettings, f).zenoh.rig == "filerig"
    monkeypatch.setenv("EHA_ZENOH__RIG", "envrig")
    s = load_settings(ServiceSettings, f)
    assert s.zenoh.rig == "envrig" and s.zenoh.mode == "client" and s.log_level == "DEBUG"
    s = load_settings(ServiceSettings, f, ["zenoh.rig=clirig"])
    assert s.zenoh.rig == "clirig"


@pytest.mark.parametrize("override", ["nope=1", "zenoh.nope=1", "zenoh.mode=satellite",
                                      'zenoh.connect=["127.0.0.1:7447"]', "zenoh.rig=a/b"])
def test_bad_settings_are_errors(override):
    with pytest.raises((ValidationError, ValueError)):
        load_settings(ServiceSettings, None, [override])


def test_unknown_key_in_file_is_an_error(tmp_path):
    f = tmp_path / "s.toml"
    f.write_text("[zenoh]\nrgi = 'typo'\n")
    with pytest.raises(ValidationError, match="rgi"):
        load_settings(ServiceSettings, f)


def test_parse_override_json_and_strings():
    assert parse_override("a.b=1.5") == (["a", "b"], 1.5)
    assert parse_override("a=hello") == (["a"], "hello")
    assert parse_override('a=["x"]') == (["a"], ["x"])
    with pytest.raises(ValueError):
        parse_override("novalue")


def test_hub_is_a_router_listening_on_the_hub_endpoint():
    hub = hub_settings(ZenohSettings(), "tcp/127.0.0.1:7500")
    assert hub.mode == "router" and hub.listen == ["tcp/127.0.0.1:7500"] and hub.connect == []


def test_deploy_files_are_valid_settings():
    from pathlib import Path

    deploy = Path(__file__).resolve().parent.parent / "deploy"
    files = sorted(deploy.glob("*.toml"))
    assert {f.name for f in files} >= {"local.toml", "pi.toml", "workstation.toml"}
    for f in files:
        s = load_settings(ServiceSettings, f)
        assert not s.zenoh.multicast_scouting and s.zenoh.connect, f.name


def test_deploy_files_are_valid_for_every_service_that_reads_them():
    from pathlib import Path

    from eha.services.io_bridge.service import IoBridgeSettings
    from eha.services.simulator.service import SimulatorSettings

    pi = Path(__file__).resolve().parent.parent / "deploy" / "pi.toml"
    bridge = load_settings(IoBridgeSettings, pi, service="io-bridge")
    assert bridge.hardware == "pi" and bridge.zenoh.rig == "bench"
    sim = load_settings(SimulatorSettings, pi, service="simulator")  # the bridge's table is not its business
    assert sim.zenoh.rig == "bench"
    from eha.settings import process_services

    assert process_services(pi) == ["io-bridge", "controller"]  # the loop stays on the Pi, in one process


def test_service_sections_apply_to_their_service_only(tmp_path):
    from eha.services.io_bridge.service import IoBridgeSettings

    f = tmp_path / "rig.toml"
    f.write_text('[zenoh]\nrig = "r1"\n[services.io-bridge]\nrate_hz = 50.0\n[services.io-bridge.zenoh]\nrig = "r2"\n')
    s = load_settings(IoBridgeSettings, f, ["rate_hz=80"], service="io-bridge")
    assert s.rate_hz == 80.0 and s.zenoh.rig == "r2"  # section beats the file's top level, --set beats both
    assert load_settings(ServiceSettings, f, service="controller").zenoh.rig == "r1"


def test_unknown_service_section_or_key_is_an_error(tmp_path):
    from eha.services.io_bridge.service import IoBridgeSettings

    typo = tmp_path / "typo.toml"
    typo.write_text("[services.io_bridge]\nrate_hz = 50.0\n")
    with pytest.raises(ValueError, match="no such service"):
        load_settings(IoBridgeSettings, typo, service="io-bridge")
    bad = tmp_path / "bad.toml"
    bad.write_text("[services.io-bridge]\nrate = 50.0\n")
    with pytest.raises(ValueError):
        load_settings(IoBridgeSettings, bad, service="io-bridge")


def test_cpu_affinity_is_applied_to_the_process():
    import os
    import subprocess
    import sys

    cpu = sorted(os.sched_getaffinity(0))[-1]
    code = (
        "import os; from eha.settings import ServiceSettings; from eha.service import apply_scheduling; "
        f"apply_scheduling(ServiceSettings(cpu_affinity=[{cpu}])); print(sorted(os.sched_getaffinity(0)))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == f"[{cpu}]"


def test_nice_is_added_to_the_process_and_validated():
    import os
    import subprocess
    import sys

    code = ("import os; from eha.settings import ServiceSettings; from eha.service import apply_scheduling; "
            "apply_scheduling(ServiceSettings(nice=3)); print(os.nice(0))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert int(out) == min(os.nice(0) + 3, 19)
    for bad in (-1, 20):  # lowering niceness needs privilege; 19 is the POSIX ceiling
        with pytest.raises(ValueError):
            ServiceSettings(nice=bad)


def test_scoped_overrides_apply_to_the_named_service_only():
    from eha.services.simulator.service import SimulatorSettings

    overrides = ["simulator:rate_hz=500", "zenoh.connect=[\"tcp/127.0.0.1:7999\"]"]
    sim = load_settings(SimulatorSettings, None, overrides, service="simulator")
    assert sim.rate_hz == 500.0 and sim.zenoh.connect == ["tcp/127.0.0.1:7999"]
    other = load_settings(ServiceSettings, None, overrides, service="controller")  # rate_hz is not its key
    assert other.zenoh.connect == ["tcp/127.0.0.1:7999"]
    with pytest.raises(ValueError, match="no such service"):
        load_settings(SimulatorSettings, None, ["simulatr:rate_hz=500"], service="simulator")


def test_process_table_names_the_composed_services_and_configures_none(tmp_path):
    from eha.settings import process_services

    f = tmp_path / "rig.toml"
    f.write_text('[process]\nservices = ["simulator", "controller"]\n[zenoh]\nrig = "r1"\n')
    assert process_services(f) == ["simulator", "controller"]
    assert load_settings(ServiceSettings, f, service="controller").zenoh.rig == "r1"
    f.write_text('[process]\nservices = ["simulator", "controler"]\n')
    with pytest.raises(ValueError, match="no such service"):
        process_services(f)
