"""CLI: eha mode/profile/gains/maintenance/joystick/scenario (CliRunner; requests mocked)."""

import json

import pytest
from hypothesis import given, strategies as st
from typer.testing import CliRunner

from eha.cli import operate_cmd
from eha.cli.main import app
from eha.cli.operate_cmd import apply_key, read_trace
from eha.messages import Ack

runner = CliRunner()


@pytest.fixture
def sent(monkeypatch):
    calls = []

    def fake_send(ctx, domain, verb, args=None, timeout=3.0):
        calls.append((domain, verb, args))
        return Ack(ok=True, service="controller", message="ok")

    monkeypatch.setattr(operate_cmd, "send", fake_send)
    return calls


def test_mode_profile_maintenance(sent, tmp_path):
    assert runner.invoke(app, ["mode", "joystick-reference"]).exit_code == 0
    assert runner.invoke(app, ["mode", "fly"]).exit_code == 2
    assert runner.invoke(app, ["profile", "dig-and-dump-0.07"]).exit_code == 0
    csv = tmp_path / "p.csv"
    csv.write_text("time,velocity\n0,0\n1,0.05\n")
    assert runner.invoke(app, ["profile", str(csv)]).exit_code == 0
    assert runner.invoke(app, ["profile", str(tmp_path / "missing.csv")]).exit_code == 2
    assert runner.invoke(app, ["maintenance", "done"]).exit_code == 0
    assert runner.invoke(app, ["maintenance", "later"]).exit_code == 2
    assert sent == [("control", "mode", {"mode": "joystick-reference"}),
                    ("control", "profile", {"profile": "dig-and-dump-0.07"}),
                    ("control", "profile", {"profile": str(csv.resolve())}),
                    ("control", "maintenance", None)]


def test_gains(sent):
    assert runner.invoke(app, ["gains", "--set", "faulty", "--kp", "12", "--lam", "0.75"]).exit_code == 0
    assert runner.invoke(app, ["gains", "--controller", "ftc"]).exit_code == 0
    assert runner.invoke(app, ["gains", "--set", "pid", "--mu", "0.5"]).exit_code == 2
    assert runner.invoke(app, ["gains", "--set", "pid"]).exit_code == 2
    assert runner.invoke(app, ["gains", "--set", "pid", "--controller", "pid", "--kp", "1"]).exit_code == 2
    assert runner.invoke(app, ["gains", "--controller", "lqr"]).exit_code == 2
    assert runner.invoke(app, ["gains", "--set", "healthy", "--mu", "1.5"]).exit_code == 2
    assert sent == [("control", "gains", {"set": "faulty", "kp": 12.0, "lam": 0.75}),
                    ("control", "gains", {"set": "controller", "kind": "ftc"})]


def test_unreachable_hub_is_reported():
    result = runner.invoke(app, ["--hub", "tcp/127.0.0.1:9", "mode", "idle"])
    assert result.exit_code == 1


@given(start=st.floats(-1.0, 1.0), keys=st.lists(st.sampled_from(["+", "-", "\x1b[A", "\x1b[B", "x", "k", "j"]),
                                                  max_size=60))
def test_apply_key_stays_in_range_and_on_the_grid(start, keys):
    v = start
    for k in keys:
        v = apply_key(v, k, 0.05)
        assert -1.0 <= v <= 1.0
    if any(k != "x" for k in keys):
        assert abs(v / 0.05 - round(v / 0.05)) < 1e-9


def test_apply_key_known_values():
    assert apply_key(0.0, "+") == 0.05
    assert apply_key(0.05, "\x1b[B") == 0.0
    assert apply_key(-0.99, "-") == -1.0
    assert apply_key(0.7, " ") == 0.0
    assert apply_key(0.3, "z") == 0.3
    assert apply_key(0.3, "q") is None
    with pytest.raises(ValueError):
        apply_key(0.0, "+", 0.0)


def test_read_trace():
    t, v = read_trace("time,value\n0,0\n0.5,1\n1.0,-0.5\n")
    assert t.tolist() == [0.0, 0.5, 1.0] and v.tolist() == [0.0, 1.0, -0.5]
    for bad in ("0,0\n", "0,0\n1,2\n", "0.1,0\n1,0\n", "0,0\n0,1\n", "0,a\n1,0\n"):
        with pytest.raises(ValueError):
            read_trace(bad)


def test_joystick_script_rejects_bad_files(tmp_path):
    f = tmp_path / "j.csv"
    f.write_text("0,0\n1,3\n")
    assert runner.invoke(app, ["joystick", "script", str(f)]).exit_code == 2


def test_scenario_cli_list_and_run(tmp_path):
    out = runner.invoke(app, ["scenario", "list"])
    assert out.exit_code == 0 and "ftc-leak-7" in out.output
    spec = tmp_path / "s.json"
    spec.write_text(json.dumps({"name": "cli", "profile": "step-0.05", "loads": [0.0],
                                "controller": {"kind": "fopid"}, "detection": {"enabled": False}}))
    res = runner.invoke(app, ["scenario", "run", str(spec), "--out", str(tmp_path / "o"), "--no-plots", "--json"])
    assert res.exit_code == 0, res.output
    summary = json.loads(res.stdout.splitlines()[0])  # the progress bar goes to stderr
    assert summary["scenario"]["name"] == "cli" and len(summary["runs"]) == 1
    assert (tmp_path / "o" / "cli.npz").is_file() and not list((tmp_path / "o").glob("*.png"))
    assert runner.invoke(app, ["scenario", "run", "nope"]).exit_code == 2
    bad = tmp_path / "b.json"
    bad.write_text('{"colour": 1}')
    assert runner.invoke(app, ["scenario", "run", str(bad)]).exit_code == 2
