"""Keys, certificates, the role table and the generated access control (no network)."""

from __future__ import annotations

import datetime as dt
import json

import pytest
from typer.testing import CliRunner

from eha import security
from eha.cli.main import app
from eha.keys import COMMANDS
from eha.zenoh_config import SecuritySettings, ZenohSettings

runner = CliRunner()


@pytest.fixture(scope="module")
def keydir(tmp_path_factory):
    d = tmp_path_factory.mktemp("secure")
    security.init_directory(d, {"workstation": ["10.77.0.1", "ws.lab"], "pi": ["10.77.0.2"]}, rig="t")
    return d


def test_init_writes_private_files_0600_and_a_dictionary_per_role(keydir):
    for path in [keydir / security.CA_KEY, keydir / security.DICTIONARY,
                 security.host_key(keydir, "pi"), *(security.password_file(keydir, r) for r in security.ROLES)]:
        assert path.stat().st_mode & 0o777 == 0o600, path
    users = dict(line.split(":", 1) for line in (keydir / security.DICTIONARY).read_text().splitlines())
    assert set(users) == set(security.ROLES)
    assert len(set(users.values())) == len(users) and all(len(p) >= 32 for p in users.values())
    assert security.check_directory(keydir)[0] == []


def test_host_certificates_name_their_host_and_addresses(keydir):
    from cryptography import x509

    cert = x509.load_pem_x509_certificate(security.host_cert(keydir, "workstation").read_bytes())
    san = cert.extensions.get_extension_for_class(x509.SubjectAlternativeName).value
    assert {"workstation", "ws.lab", "localhost"} <= set(san.get_values_for_type(x509.DNSName))
    assert {str(a) for a in san.get_values_for_type(x509.IPAddress)} == {"10.77.0.1", "127.0.0.1"}
    ca = x509.load_pem_x509_certificate((keydir / security.CA_CERT).read_bytes())
    cert.verify_directly_issued_by(ca)


def test_init_never_overwrites_without_force(keydir):
    before = (keydir / security.DICTIONARY).read_bytes()
    with pytest.raises(FileExistsError, match="--force"):
        security.init_directory(keydir, {"pi": []})
    assert (keydir / security.DICTIONARY).read_bytes() == before
    result = runner.invoke(app, ["secure", "init", str(keydir), "--hosts", "pi"])
    assert result.exit_code == 2 and "--force" in result.output


def test_force_replaces_and_the_cli_checks(tmp_path):
    assert runner.invoke(app, ["secure", "init", str(tmp_path), "--hosts", "pi=10.0.0.2"]).exit_code == 0
    old = (tmp_path / security.DICTIONARY).read_text()
    result = runner.invoke(app, ["secure", "init", str(tmp_path), "--hosts", "pi=10.0.0.2", "--force"])
    assert result.exit_code == 0 and (tmp_path / security.DICTIONARY).read_text() != old
    result = runner.invoke(app, ["secure", "check", str(tmp_path)])
    assert result.exit_code == 0 and "ok" in result.output and "keep it offline" in result.output


def test_check_reports_permissions_expiry_and_foreign_certificates(tmp_path):
    security.init_directory(tmp_path, {"pi": []}, days=10)
    security.host_key(tmp_path, "pi").chmod(0o644)
    other = tmp_path / "other"
    security.init_directory(other, {"pi": []})
    security.host_cert(tmp_path, "pi").write_bytes(security.host_cert(other, "pi").read_bytes())
    errors, warnings = security.check_directory(tmp_path)
    text = "\n".join(map(str, errors))
    assert "chmod 600" in text and "not signed by this directory's CA" in text and "does not match" in text
    assert any("expires on" in str(w) for w in warnings)
    later = dt.datetime.now(dt.timezone.utc) + dt.timedelta(days=11)
    assert any("expired on" in str(e) for e in security.check_directory(tmp_path, now=later)[0])
    result = runner.invoke(app, ["secure", "check", str(tmp_path)])
    assert result.exit_code == 1 and "chmod 600" in result.output


def test_check_names_a_missing_directory(tmp_path):
    errors, _ = security.check_directory(tmp_path)
    assert "not a directory written by `eha secure init`" in str(errors[0])


def _allowed(block, role, message, flow, key):
    """Whether the block lets ``role`` do ``message`` on the literal ``key`` in ``flow`` (wildcards: * and **)."""
    import re

    def matches(pattern: str) -> bool:
        rx = "/".join(".*" if c == "**" else "[^/]+" if c == "*" else re.escape(c) for c in pattern.split("/"))
        return re.fullmatch(rx, key) is not None

    policy = next(p for p in block["policies"] if p["id"] == role)
    rules = [r for r in block["rules"] if r["id"] in policy["rules"]]
    return any(message in r["messages"] and flow in r["flows"] and any(map(matches, r["key_exprs"]))
               for r in rules)


@pytest.mark.parametrize("message,flow,key,who", [
    ("put", "ingress", "eha/t/actuator/command", {"controller"}),
    ("put", "ingress", "eha/t/sensor/raw", {"actuator"}),
    ("put", "ingress", "eha/t/sensor/block", {"actuator"}),
    ("put", "ingress", "eha/t/actuator/state", {"actuator"}),
    ("put", "ingress", "eha/t/fault/dof", {"processing"}),
    ("declare_queryable", "ingress", "eha/t/actuator/cmd/arm", {"actuator"}),
    ("declare_queryable", "ingress", "eha/t/control/cmd/gains", {"controller"}),
    ("query", "ingress", "eha/t/actuator/cmd/arm", {"controller", "operator"}),
    ("query", "ingress", "eha/t/control/cmd/gains", {"tuner", "operator"}),
    ("query", "ingress", "eha/t/sim/cmd/fault", {"operator"}),
    ("query", "ingress", "eha/t/tuner/cmd/start", {"operator"}),
    ("query", "ingress", "eha/t/recorder/cmd/start", {"operator"}),
])
def test_only_the_named_roles_may_touch_a_key(message, flow, key, who):
    block = security.access_control("t")
    assert {r for r in security.ROLES if _allowed(block, r, message, flow, key)} == who


def test_the_observer_reads_but_never_commands():
    block = security.access_control("t")
    assert _allowed(block, "observer", "put", "egress", "eha/t/fault/dof")
    assert _allowed(block, "observer", "put", "egress", "eha/t/sensor/raw")
    for domain, verbs in COMMANDS.items():
        for verb in verbs:
            assert not _allowed(block, "observer", "query", "ingress", f"eha/t/{domain}/cmd/{verb}")
    assert not any(_allowed(block, "observer", "put", "ingress", f"eha/t/{k}")
                   for k in ("actuator/command", "sensor/raw", "sensor/block", "operator/joystick",
                             "control/cmd/gains"))


def test_generated_acl_is_default_deny_and_verified():
    block = security.access_control("t")
    security.verify_access_control(block)
    assert block["default_permission"] == "deny"
    assert {s["usernames"][0] for s in block["subjects"]} == set(security.ROLES)
    for part in ("rules", "subjects", "policies"):
        broken = {**block, part: []}
        with pytest.raises(security.InsecureConfig, match=part):
            security.verify_access_control(broken)
    with pytest.raises(security.InsecureConfig, match="deny"):
        security.verify_access_control({**block, "default_permission": "allow"})
    with pytest.raises(security.InsecureConfig, match="not enabled"):
        security.verify_access_control({**block, "enabled": False})


def test_the_zenoh_config_carries_the_acl_tls_and_credentials(keydir):
    hub = ZenohSettings(rig="t", mode="router", connect=[], listen=["tls/10.77.0.1:7447"],
                        security=SecuritySettings(enabled=True, directory=keydir, host="workstation"))
    from eha.zenoh_config import to_zenoh_config

    conf = to_zenoh_config(hub)
    parsed = json.loads(conf.get_json("access_control"))
    assert security.acl_digest(parsed) == security.acl_digest(security.access_control("t"))
    assert len(parsed["rules"]) == len(security.access_control("t")["rules"])
    tls = json.loads(conf.get_json("transport/link/tls"))
    assert tls["enable_mtls"] is True and tls["root_ca_certificate"].endswith("ca.pem")
    client = ZenohSettings(rig="t", mode="client", connect=["tls/10.77.0.1:7447"], listen=[],
                           security=SecuritySettings(enabled=True, directory=keydir, host="pi", user="actuator"))
    auth = json.loads(to_zenoh_config(client).get_json("transport/auth/usrpwd"))
    assert auth["user"] == "actuator" and auth["password"] == security.password_file(keydir, "actuator").read_text().strip()


@pytest.mark.parametrize("endpoints,mode,match", [
    (["tcp/10.77.0.1:7447"], "client", "clear text"),
    (["tcp/0.0.0.0:7447"], "client", "clear text"),
    (["tls/10.77.0.1:7447"], "peer", "not 'peer'"),
])
def test_security_refuses_clear_text_beyond_loopback_and_peer_mode(keydir, endpoints, mode, match):
    sec = SecuritySettings(enabled=True, directory=keydir, host="pi", user="actuator")
    with pytest.raises(ValueError, match=match):
        ZenohSettings(rig="t", mode=mode, connect=endpoints, listen=[], security=sec)
    # Loopback tcp/ stays possible (still authenticated and filtered by the hub).
    ZenohSettings(rig="t", mode="client", connect=["tcp/127.0.0.1:7447"], listen=[], security=sec)


def test_a_copy_that_skips_validation_is_checked_again(keydir):
    from eha.zenoh_config import to_zenoh_config

    sec = SecuritySettings(enabled=True, directory=keydir, host="pi", user="actuator")
    ok = ZenohSettings(rig="t", mode="client", connect=["tls/10.77.0.1:7447"], listen=[], security=sec)
    with pytest.raises(ValueError, match="clear text"):
        to_zenoh_config(ok.model_copy(update={"connect": ["tcp/10.77.0.1:7447"]}))


def test_a_readable_password_file_is_refused(tmp_path):
    security.init_directory(tmp_path, {"pi": []}, roles=["actuator"])
    security.password_file(tmp_path, "actuator").chmod(0o640)
    from eha.zenoh_config import to_zenoh_config

    sec = SecuritySettings(enabled=True, directory=tmp_path, host="pi", user="actuator")
    with pytest.raises(security.InsecureConfig, match="chmod 600"):
        to_zenoh_config(ZenohSettings(rig="t", mode="client", connect=["tls/10.0.0.1:7447"], listen=[],
                                      security=sec))


def test_security_is_off_by_default_and_needs_its_files_when_on():
    assert ZenohSettings().security.enabled is False
    with pytest.raises(ValueError, match="ca, cert, key"):
        SecuritySettings(enabled=True)
    with pytest.raises(ValueError, match="no role"):
        SecuritySettings(enabled=True, ca="a", cert="b", key="c", user="root")


def test_every_service_has_a_role_and_the_acl_cli_prints_it():
    from eha.keys import SERVICES

    assert set(security.SERVICE_ROLES) == set(SERVICES)
    result = runner.invoke(app, ["secure", "acl", "--rig", "t"])
    assert result.exit_code == 0 and json.loads(result.output) == security.access_control("t")


def test_deploy_profiles_are_secure_and_compose_uses_them():
    from pathlib import Path

    import yaml

    from eha.services.io_bridge.service import IoBridgeSettings
    from eha.settings import ServiceSettings, load_settings

    root = Path(__file__).resolve().parent.parent
    for name in ("workstation-secure.toml", "pi-secure.toml", "container-secure.toml"):
        s = load_settings(ServiceSettings, root / "deploy" / name)
        assert s.zenoh.security.enabled and s.zenoh.mode == "client", name
        assert all(e.startswith("tls/") for e in s.zenoh.connect) and not s.zenoh.listen, name
    bridge = load_settings(IoBridgeSettings, root / "deploy" / "pi-secure.toml", service="io-bridge")
    assert bridge.hardware == "pi" and bridge.zenoh.security.host == "pi"
    compose = yaml.safe_load((root / "docker" / "compose.yaml").read_text())
    hub = compose["services"]["hub"]
    assert "tls/0.0.0.0:7447" in hub["command"] and "ports" not in hub
    for name, svc in compose["services"].items():
        if name not in ("hub", "operator"):
            assert svc["command"][:2] == ["run", name] and "/app/deploy/container-secure.toml" in svc["command"]
    unit = (root / "deploy" / "systemd" / "eha-io-bridge.service").read_text()
    assert "SupplementaryGroups=i2c gpio" in unit and "Restart=always" in unit


def test_a_pi_copy_without_the_dictionary_and_ca_key_checks_clean(keydir, tmp_path):
    import shutil

    pi = tmp_path / "pi"
    for rel in ("ca.pem", "hosts/pi.pem", "hosts/pi.key", "users/actuator.password"):
        (pi / rel).parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(keydir / rel, pi / rel)
    errors, warnings = security.check_directory(pi)
    assert errors == [] and any("hub's host only" in str(w) for w in warnings)
