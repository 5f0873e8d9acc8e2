"""The eha command line: errors are clear and non-zero, without a running system."""

from __future__ import annotations

import ast
import re
import socket
import subprocess
import sys

import pytest
from click.testing import CliRunner as ClickRunner
from typer.testing import CliRunner

from eha.cli.main import app, cli
from eha.cli.up import available_services, parse_fault

runner = CliRunner()


def _closed_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture
def nobody():
    return ["--hub", f"tcp/127.0.0.1:{_closed_port()}"]


def test_version_and_help():
    assert runner.invoke(app, ["--version"]).exit_code == 0
    out = runner.invoke(app, ["--help"]).output
    for cmd in ("up", "run", "status", "inject", "load", "hub"):
        assert cmd in out


@pytest.mark.parametrize("args", [["status"], ["load", "100"], ["inject", "clear"], ["arm"]])
def test_unreachable_hub_is_a_clear_error(nobody, args):
    result = runner.invoke(app, nobody + args)
    assert result.exit_code == 1
    assert "cannot reach" in result.output


@pytest.mark.parametrize("args", [["load", "500"], ["load", "-1"], ["inject", "leakage", "-2"],
                                  ["inject", "bulk-modulus", "5"], ["inject", "nonsense"]])
def test_out_of_range_values_are_refused_before_sending(nobody, args):
    result = runner.invoke(app, nobody + args)
    assert result.exit_code == 2
    assert "No such option" not in result.output  # a negative number is a value, out of range


def test_importing_the_cli_loads_no_numerics_and_no_transport():
    """`eha --version` / `eha --help` stay fast: the sub-commands import their numerics when they run."""
    code = ("import sys\n"
            "sys.argv = ['eha', '--help']\n"
            "from eha.cli.main import run\n"
            "try:\n    run()\nexcept SystemExit:\n    pass\n"
            "print(sorted(m.split('.')[0] for m in sys.modules), file=sys.stderr)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True, timeout=120)
    loaded = set(ast.literal_eval(out.stderr.strip().splitlines()[-1]))
    heavy = {"numpy", "scipy", "numba", "pywt", "matplotlib", "pydantic", "zenoh", "msgpack", "rich"}
    assert not loaded & heavy, loaded & heavy
    assert "Commands:" in out.stdout


def test_help_uses_one_placeholder_style_and_run_lists_the_services():
    help_runner = ClickRunner()
    for args in (["--help"], ["up", "--help"], ["inject", "leakage", "--help"], ["maintenance", "--help"],
                 ["analyze", "--help"], ["scenario", "run", "--help"]):
        out = help_runner.invoke(cli(), args, prog_name="eha").output
        assert out.startswith("Usage: eha ")
        assert not re.search(r"<(str|bool|int|float|path)[^>]*>", out), (args, out)
        assert not re.search(r"\{[a-z]", out), (args, out)  # placeholders are upper case
    out = help_runner.invoke(cli(), ["run", "--help"]).output
    words = re.sub(r"-\s+", "-", " ".join(out.split()))  # undo the wrapping
    for name in available_services():
        assert f" {name} " in words


def test_bad_hub_endpoint_is_refused():
    result = runner.invoke(app, ["--hub", "127.0.0.1:7447", "status"])
    assert result.exit_code != 0 and "tcp/" in result.output


def test_run_unknown_service():
    result = runner.invoke(app, ["run", "no-such-service"])
    assert result.exit_code == 2 and "available" in result.output


def test_up_needs_simulator_and_controller(nobody):
    assert "simulator" in available_services() and "controller" in available_services()
    result = runner.invoke(app, nobody + ["up", "--services", "simulator"])
    assert result.exit_code == 2 and "controller" in result.output
    assert runner.invoke(app, nobody + ["up", "--timing", "sometimes"]).exit_code != 0
    bad_pacing = runner.invoke(app, nobody + ["up", "--pacing", "hope"])
    assert bad_pacing.exit_code == 2 and "pacing must be sleep, spin or timerfd" in bad_pacing.output


def test_fault_schedule_parsing():
    assert parse_fault("30:leakage=7") == (30.0, "fault", {"kind": "leakage", "lpm": 7.0, "dp_pa": 3.0e6})
    assert parse_fault("5:bulk-modulus=1378e6")[2] == {"kind": "bulk_modulus", "value": 1378e6}
    assert parse_fault("1:load=163") == (1.0, "load", {"mass": 163.0})
    assert parse_fault("2:clear")[2] == {"kind": "clear"}
    for bad in ("x:leakage=1", "3:leak=2", "3:clear=1", "nocolon"):
        with pytest.raises(Exception):
            parse_fault(bad)


def test_every_service_package_is_runnable():
    """Each service under eha.services can be started with `eha run NAME`."""
    import pkgutil

    import eha.services

    packages = {m.name.replace("_", "-") for m in pkgutil.iter_modules(eha.services.__path__) if m.ispkg}
    assert packages <= set(available_services())
    result = runner.invoke(app, ["run", "no-such-service"])
    assert "tuner" in result.output


def test_up_refuses_an_occupied_hub_port(tmp_path):
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        endpoint = f"tcp/127.0.0.1:{s.getsockname()[1]}"
        result = runner.invoke(app, ["--hub", endpoint, "up", "--log-dir", str(tmp_path)])
    assert result.exit_code == 1
    assert f"{endpoint} is in use" in result.output and "--hub" in result.output
    assert not any(tmp_path.iterdir())  # refused before any service started
