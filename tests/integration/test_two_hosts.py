"""Two hosts, really: a "workstation" and a "pi" network namespace joined by a veth pair.

The hub (TLS, mTLS, usrpwd, generated access control), controller, denoiser,
fault detector, tuner and recorder run in "workstation"; the simulator in
"pi". Everything crosses the veth link over TLS with authentication. Test
clients run inside the namespaces through ``netns_agent.py``. Addresses are a
private 10.x subnet that exists only inside the two namespaces.

If the namespaces cannot be created the tests fail with the reason: a
deployment test that silently skips proves nothing.
"""

from __future__ import annotations

import functools
import json
import os
import random
import subprocess
import sys
import time
import uuid
from pathlib import Path

import numpy as np
import pytest

from eha import security
from eha.control.catalog import resolve_profile
from eha.keys import Keys
from eha.plant import PlantParams
from eha.processes import stop_processes
from eha.sim.closed_loop import run_closed_loop

pytestmark = pytest.mark.integration

AGENT = Path(__file__).with_name("netns_agent.py")
PORT = 7447  # the namespaces are private: no other helper or service can hold this port there
SEED = 3
#: Out 0.1 m and back (about): every run starts near home, like the in-process reference.
THERE_AND_BACK = "t,v\n0,0\n0.5,0\n0.6,0.05\n1.9,0.05\n2.0,0\n2.1,-0.05\n3.4,-0.05\n3.5,0\n4.0,0\n"


def _ip(*args: str) -> None:
    result = subprocess.run(["ip", *args], capture_output=True, text=True, timeout=10)
    if result.returncode != 0:
        pytest.fail(f"cannot build the two-namespace network: `ip {' '.join(args)}` failed: "
                    f"{result.stderr.strip() or result.returncode} (needs root and iproute2)", pytrace=False)


class Agent:
    """A Zenoh client inside a namespace, driven line by line."""

    def __init__(self, ns: str, log: Path) -> None:
        self.log = open(log, "ab")
        self.proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, str(AGENT)], text=True,
                                     stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=self.log)

    def __call__(self, op: str, **job):
        self.proc.stdin.write(json.dumps({"op": op, **job}) + "\n")
        self.proc.stdin.flush()
        line = self.proc.stdout.readline()
        if not line:
            raise RuntimeError(f"agent exited: {self.proc.wait()}")
        answer = json.loads(line)
        if "exception" in answer:
            raise RuntimeError(answer["exception"])
        return answer

    def close(self) -> None:
        if self.proc.poll() is None:
            try:
                self.proc.stdin.write('{"op": "quit"}\n')
                self.proc.stdin.flush()
                self.proc.wait(10)
            except (OSError, subprocess.TimeoutExpired):
                self.proc.kill()
                self.proc.wait()
        for pipe in (self.proc.stdin, self.proc.stdout):
            try:
                pipe.close()
            except OSError:  # the agent died with data unread: nothing left to release
                pass
        self.log.close()


class TwoHosts:
    def __init__(self, tmp: Path) -> None:
        tag = uuid.uuid4().hex[:6]
        self.ws, self.pi = f"eha-ws-{tag}", f"eha-pi-{tag}"
        net = random.randrange(1, 254)
        self.ws_addr, self.pi_addr = f"10.213.{net}.1", f"10.213.{net}.2"
        self.hub = f"tls/{self.ws_addr}:{PORT}"
        self.keys = Keys(f"two{tag}")
        self.tmp = tmp
        self.dir = tmp / "secure"
        self.other_ca = tmp / "other-ca"
        self.procs: dict[str, subprocess.Popen] = {}
        self.agents: list[Agent] = []
        self.namespaces: list[str] = []

    # -- network ---------------------------------------------------------------
    def build(self) -> None:
        veth_ws, veth_pi = f"{self.ws[-6:]}w", f"{self.ws[-6:]}p"
        for ns in (self.ws, self.pi):
            _ip("netns", "add", ns)
            self.namespaces.append(ns)
        _ip("link", "add", veth_ws, "netns", self.ws, "type", "veth", "peer", "name", veth_pi, "netns", self.pi)
        for ns, dev, addr in ((self.ws, veth_ws, self.ws_addr), (self.pi, veth_pi, self.pi_addr)):
            _ip("-n", ns, "addr", "add", f"{addr}/24", "dev", dev)
            _ip("-n", ns, "link", "set", "lo", "up")
            _ip("-n", ns, "link", "set", dev, "up")

    def teardown(self) -> None:
        for agent in self.agents:
            agent.close()
        stop_processes(self.procs.values())
        for ns in self.namespaces:  # deleting a namespace deletes its end of the veth pair, and so the pair
            subprocess.run(["ip", "netns", "del", ns], capture_output=True, timeout=10)

    # -- processes ----------------------------------------------------------------
    def _spawn(self, name: str, ns: str, args: list[str]) -> subprocess.Popen:
        with open(self.tmp / f"{name}.log", "ab") as log:
            proc = subprocess.Popen(["ip", "netns", "exec", ns, sys.executable, *args], stdout=log,
                                    stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL)
        self.procs[name] = proc
        return proc

    def start_hub(self) -> None:
        self._spawn("hub", self.ws, ["-c", "from eha.cli.main import app; app()", "--rig", self.keys.rig, "--hub", self.hub,
                                     "--secure-dir", str(self.dir), "--secure-host", "workstation", "hub"])

    def start(self, service: str, ns: str, host: str, *overrides: str) -> None:
        args = ["-m", f"eha.services.{service.replace('-', '_')}", "--connect", self.hub, "--rig", self.keys.rig,
                *security.service_overrides(self.dir, host, service)]
        for item in overrides:
            args += ["--set", item]
        self._spawn(service, ns, args)

    def settings(self, user: str, host: str = "workstation") -> dict:
        return {"rig": self.keys.rig, "mode": "client", "connect": [self.hub], "listen": [],
                "security": {"enabled": True, "directory": str(self.dir), "host": host, "user": user}}

    def agent(self, ns: str, user: str | None, host: str = "workstation") -> Agent:
        agent = Agent(ns, self.tmp / f"agent-{len(self.agents)}.log")
        self.agents.append(agent)
        if user is not None:
            opened = agent("open", settings=self.settings(user, host))
            assert opened["opened"], opened
        return agent

    def wait_alive(self, client: Agent, names: list[str], timeout: float = 300.0) -> None:
        deadline = time.monotonic() + timeout
        while True:
            alive = client("alive")["alive"]
            if all(n in alive for n in names):
                return
            dead = [n for n, p in self.procs.items() if p.poll() is not None]
            if dead:
                logs = {n: (self.tmp / f"{n}.log").read_text()[-1500:] for n in dead}
                raise RuntimeError(f"exited: {logs}")
            if time.monotonic() > deadline:
                raise TimeoutError(f"not alive after {timeout} s: {sorted(set(names) - set(alive))}")
            time.sleep(0.2)


@pytest.fixture(scope="module")
def hosts(tmp_path_factory):
    if os.geteuid() != 0:
        pytest.fail("the two-namespace test needs root (ip netns add)", pytrace=False)
    h = TwoHosts(tmp_path_factory.mktemp("two-hosts"))
    try:
        h.profile = str(h.tmp / "there-and-back.csv")
        Path(h.profile).write_text(THERE_AND_BACK)
        h.build()
        security.init_directory(h.dir, {"workstation": [h.ws_addr], "pi": [h.pi_addr]}, rig=h.keys.rig)
        security.init_directory(h.other_ca, {"workstation": [h.ws_addr], "pi": [h.pi_addr]}, rig="other")
        h.start_hub()
        h.operator = h.agent(h.ws, None)
        deadline = time.monotonic() + 120  # a busy 2-core machine takes tens of seconds to import eha
        while not (opened := h.operator("open", settings=h.settings("operator")))["opened"]:
            if time.monotonic() > deadline or h.procs["hub"].poll() is not None:
                raise RuntimeError(f"hub not reachable: {opened}; {(h.tmp / 'hub.log').read_text()[-1500:]}")
            time.sleep(0.3)
        # Lock-step: the result does not depend on the machine's load; a round trip that takes
        # longer than a second on a busy 2-core machine must not trip the guard.
        h.start("simulator", h.pi, "pi", "timing=lockstep", f"seed={SEED}", "lockstep_timeout_s=30")
        for name in ("controller", "denoiser", "fault-detector", "tuner", "recorder"):
            h.start(name, h.ws, "workstation")
        h.wait_alive(h.operator, ["simulator", "controller", "denoiser", "fault-detector", "tuner", "recorder"])
        for key in (h.keys.actuator_state, h.keys.sim_truth, h.keys.control_status):
            h.operator("collect", key=key)
        yield h
    finally:
        h.teardown()


def snapshot(h: TwoHosts) -> dict:
    """What an attack must not change: guard, gains, plant faults, tuner, recorder, commands seen."""
    op = h.operator
    time.sleep(0.15)  # let actuator/state (every 10 samples) and sim/truth report the present
    state = op("collected", key=h.keys.actuator_state)["last"]
    truth = op("collected", key=h.keys.sim_truth)["last"]
    gains = op("request", key=h.keys.command("control", "gains"), args={"set": "healthy"})["ack"]
    tuner = op("request", key=h.keys.command("tuner", "status"))["ack"]
    status = {s["service"]: s["counters"] for s in op("status")["status"]}
    sim = status["simulator"]
    return {
        "guard": (state["armed"], state["tripped"], state["u"]),
        "plant": (truth["leakage_coeff"], truth["bulk_modulus"], truth["load_mass"]),
        "gains": gains["state"],
        "tuner": tuner["message"],
        "recordings": status["recorder"].get("recordings", 0),
        "commands_seen": {k: v for k, v in sim.items() if k.startswith("guard_") or "command" in k},
    }


def assert_unchanged(h: TwoHosts, baseline: dict) -> None:
    after = snapshot(h)
    changed = {k: (baseline[k], after[k]) for k in baseline if after[k] != baseline[k]}
    if "commands_seen" in changed:
        b, a = changed.pop("commands_seen")
        changed["commands_seen"] = {k: (b.get(k), a.get(k)) for k in set(a) | set(b) if a.get(k) != b.get(k)}
    assert not changed, f"changed (before, after): {changed}"


# -- the loop across the two hosts ------------------------------------------------------------------

def run_profile(h: TwoHosts, tracer: Agent, timeout: float = 180.0) -> np.ndarray:
    """Run the profile from the operator; the run's [reference, velocity] rows as seen by ``tracer``."""
    since = tracer("trace", key=h.keys.control_status, since=10**9)["count"]
    ack = h.operator("request", key=h.keys.command("control", "run"), args={"profile": h.profile}, timeout=10.0)
    assert ack["ack"] and ack["ack"]["ok"], ack
    return wait_done(h, tracer, since, timeout)


def wait_done(h: TwoHosts, tracer: Agent, since: int, timeout: float = 300.0) -> np.ndarray:
    deadline = time.monotonic() + timeout
    while not (out := tracer("trace", key=h.keys.control_status, since=since))["done"]:
        if time.monotonic() > deadline:
            state = h.operator("collected", key=h.keys.actuator_state)["last"]
            counters = {s["service"]: s["counters"] for s in h.operator("status")["status"]}
            pytest.fail(f"run not done after {timeout} s: {len(out['rows'])} rows, actuator {state}, "
                        f"counters {counters}")
        time.sleep(0.5)
    assert not out["latched"], "the fault latch engaged during a healthy run"
    assert not out["note"], f"the run ended early: {out['note']}"
    assert len(out["rows"]) >= 0.99 * rmse_in_process(h.profile)[1], f"{len(out['rows'])} rows"
    return np.array(out["rows"])


def rmse_of_run(trace: np.ndarray, n: int) -> float:
    """RMSE over the run's last ``n`` rows.

    The controller engages provisionally from the sample after ``control/cmd/run`` until
    the actuator's arm acknowledgement arrives (a round trip through the hub, tens of
    samples over TLS on a loaded machine); those rows precede the run proper.
    """
    run = trace[-n:]
    return float(np.sqrt(np.mean((run[:, 0] - run[:, 1]) ** 2)))


@functools.cache
def rmse_in_process(profile: str) -> tuple[float, int]:
    inproc = run_closed_loop(resolve_profile(profile), PlantParams(), seed=SEED)
    return float(np.sqrt(np.mean((inproc.reference - inproc.v_est) ** 2))), inproc.t.size


@pytest.fixture(scope="module")
def tracer(hosts):
    agent = hosts.agent(hosts.ws, "observer")
    agent("collect", key=hosts.keys.control_status)
    return agent


def test_loop_closes_over_tls_across_the_namespaces_like_the_in_process_loop(hosts, tracer):
    trace = run_profile(hosts, tracer)
    rmse_ref, n = rmse_in_process(hosts.profile)
    rmse = rmse_of_run(trace, n)
    # Same kernels, same plant, same seed: only the transport differs (TLS, a hub hop, a veth link).
    assert rmse == pytest.approx(rmse_ref, rel=0.05)


def test_a_second_controller_cannot_arm_or_fight_the_running_loop(hosts, tracer):
    """An impostor with valid ``controller`` credentials: its arm is refused, its commands rejected and counted."""
    impostor = hosts.agent(hosts.ws, "controller")
    counters = lambda: next(s["counters"] for s in hosts.operator("status")["status"] if s["service"] == "simulator")
    foreign_before = counters().get("guard_rejected_foreign", 0)
    since = tracer("trace", key=hosts.keys.control_status, since=10**9)["count"]
    ack = hosts.operator("request", key=hosts.keys.command("control", "run"), args={"profile": hosts.profile}, timeout=10.0)
    assert ack["ack"]["ok"], ack
    arm = impostor("request", key=hosts.keys.command("actuator", "arm"), args={"nonce": "impostor"})["ack"]
    assert arm is not None and not arm["ok"] and "another controller" in arm["message"]
    evil = {"schema": "actuator.command", "source": "controller", "seq": 0, "t": 0.0, "u": 6.4, "sol_y": True,
            "nonce": "impostor"}
    impostor("flood", key=hosts.keys.actuator_command, message=evil, rate_hz=200.0, duration=2.0)
    trace = wait_done(hosts, tracer, since)
    rejected = counters().get("guard_rejected_foreign", 0) - foreign_before
    assert rejected >= 100, rejected  # most of the ~400 flooded commands arrived while the run was armed
    rmse_ref, n = rmse_in_process(hosts.profile)
    rmse = rmse_of_run(trace, n)
    assert rmse == pytest.approx(rmse_ref, rel=0.05)


# -- a hostile client on the lab network -------------------------------------------------------------

@pytest.fixture(scope="module")
def baseline(hosts):
    # After the runs above: disarmed, healthy plant, default gains, no tuning, no recording.
    return snapshot(hosts)


@pytest.mark.parametrize("attack", ["no credentials", "wrong password", "certificate from another CA",
                                    "plain TCP to the TLS port"])
def test_a_client_without_valid_credentials_cannot_connect(hosts, baseline, attack):
    h = hosts
    observer = h.settings("observer", host="pi")
    other = {f"transport/link/tls/{k}": str(v) for k, v in (
        ("root_ca_certificate", h.other_ca / security.CA_CERT),
        ("connect_certificate", security.host_cert(h.other_ca, "pi")),
        ("connect_private_key", security.host_key(h.other_ca, "pi")))}
    settings, json5 = {
        "no credentials": (observer, {"transport/auth/usrpwd": {}}),
        "wrong password": (observer, {"transport/auth/usrpwd/password": "not-the-password"}),
        "certificate from another CA": (observer, other),
        "plain TCP to the TLS port": ({"rig": h.keys.rig, "mode": "client", "listen": [],
                                       "connect": [f"tcp/{h.ws_addr}:{PORT}"]}, {}),
    }[attack]
    attacker = h.agent(h.pi, None)
    result = attacker("open", settings=settings, json5=json5)
    assert not result["opened"], result
    assert_unchanged(h, baseline)


def _observer(h: TwoHosts) -> Agent:
    if not hasattr(h, "observer"):
        h.observer = h.agent(h.pi, "observer", host="pi")
    return h.observer


ATTACKS = {
    "arm": ("actuator", "arm", {"nonce": "evil"}),
    "disarm": ("actuator", "disarm", {}),
    "inject fault": ("sim", "fault", {"kind": "leakage", "lpm": 7.0}),
    "change load": ("sim", "load", {"mass": 367.0}),
    "set gains": ("control", "gains", {"set": "healthy", "kp": 99.0}),
    "start a run": ("control", "run", {"profile": "step-0.05"}),
    "start tuning": ("tuner", "start", {}),
    "start recording": ("recorder", "start", {}),
    "stop recording": ("recorder", "stop", {}),
}


@pytest.mark.parametrize("attack", list(ATTACKS))
def test_an_observer_cannot_command(hosts, baseline, attack):
    domain, verb, args = ATTACKS[attack]
    answer = _observer(hosts)("request", key=hosts.keys.command(domain, verb), args=args, timeout=1.0)
    assert answer["ack"] is None and "no service answered" in answer["error"], answer
    assert_unchanged(hosts, baseline)


def test_an_observer_cannot_put_an_actuator_command(hosts, baseline):
    cmd = {"schema": "actuator.command", "source": "controller", "seq": 0, "t": 0.0, "u": 6.4, "sol_y": True}
    _observer(hosts)("put", key=hosts.keys.actuator_command, message=cmd)
    assert_unchanged(hosts, baseline)  # commands_seen unchanged: the guard never even saw it


def test_the_same_put_from_the_controller_role_does_reach_the_guard(hosts, baseline):
    """The check above can fail: a put that passes the hub shows up in the simulator's counters."""
    impostor = hosts.agent(hosts.ws, "controller")
    cmd = {"schema": "actuator.command", "source": "controller", "seq": 0, "t": 0.0, "u": 0.0}
    impostor("put", key=hosts.keys.actuator_command, message=cmd)
    deadline = time.monotonic() + 5
    while (after := snapshot(hosts))["commands_seen"] == baseline["commands_seen"]:
        assert time.monotonic() < deadline, "the controller role's put never reached the simulator"
    assert after["guard"] == baseline["guard"]  # disarmed: ignored and counted, nothing moved
    assert after["commands_seen"].get("guard_ignored_not_armed", 0) > \
        baseline["commands_seen"].get("guard_ignored_not_armed", 0)


def test_an_observer_receives_fault_status_and_raw_samples(hosts):
    observer = _observer(hosts)
    for key in (hosts.keys.fault_dof, hosts.keys.sensor_raw):
        observer("collect", key=key)
    deadline = time.monotonic() + 20
    while not all(observer("collected", key=k)["count"] > 0 for k in (hosts.keys.fault_dof, hosts.keys.sensor_raw)):
        assert time.monotonic() < deadline, "observer received no fault/dof or sensor/raw"
        time.sleep(0.2)
    assert observer("collected", key=hosts.keys.sensor_raw)["last"]["schema"] == "sensor.sample"


def test_the_hub_vouches_for_its_access_control(hosts):
    status = {s["service"]: s for s in hosts.operator("status")["status"]}
    assert status["hub"]["config"] == {"access_control": "enforced",
                                       "acl_digest": security.acl_digest(security.access_control(hosts.keys.rig))}
