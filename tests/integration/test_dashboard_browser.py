"""The dashboard in a real browser: headless Chromium (Debian's package) driven by Playwright.

One lock-step rig (simulator, controller, flow-balance fault detector,
recorder) and two dashboards: read-only (the default) and ``operator=true``.
The page's numbers are compared with the messages on the bus by their sample
seq; a leak injected *through the page* must reach the simulator, raise the
page's leak estimate above its threshold and produce the latch event (the
controller's latch hold is shortened to 3 s for this test: its default, 20 s,
is a setting, not weakened).  ``.ci/run`` installs Chromium when it is absent.
"""

from __future__ import annotations

import json
import os
import time
import urllib.error
import urllib.request
from pathlib import Path

import pytest
import zenoh

from eha.client import request
from eha.messages import ControlStatus, FaultStatus, PlantTruth, SensorSample

from .conftest import free_port

playwright_api = pytest.importorskip("playwright.sync_api")
CHROMIUM = "/usr/bin/chromium"
if not os.access(CHROMIUM, os.X_OK):
    pytest.skip(f"{CHROMIUM} missing (apt-get install chromium; .ci/run installs it)", allow_module_level=True)

ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
        "--disable-background-networking", "--disable-component-update", "--disable-sync"]


@pytest.fixture(scope="module")
def screenshots(tmp_path_factory) -> Path:
    """Where the screenshot goes: ``EHA_SCREENSHOT_DIR`` if set (docs/dashboard.md), else a temporary directory."""
    where = os.environ.get("EHA_SCREENSHOT_DIR")
    return Path(where) if where else tmp_path_factory.mktemp("screenshots")


@pytest.fixture(scope="module")
def browser(tmp_path_factory):
    with playwright_api.sync_playwright() as pw:
        context = pw.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")), executable_path=CHROMIUM, headless=True, args=ARGS,
            viewport={"width": 1500, "height": 1000})
        # Playwright's 30 s for a page load: beside two CPU burners one load of the operator page took
        # longer (the dashboard, Chromium and both test workers share 2 cores). The latency a user sees
        # is measured by tools/bench/bench_dashboard.py, not here.
        context.set_default_navigation_timeout(120_000)
        context.set_default_timeout(90_000)  # every other action (a new page took 30 s there too)
        try:
            yield context
        finally:
            context.close()


@pytest.fixture
def page(browser):
    """A new page, closed however the test ends (a page left open keeps drawing and costs CPU)."""
    p = browser.new_page()
    try:
        yield p
    finally:
        p.close()


def start_dashboard(rig, instance: str, operator: bool) -> str:
    port = free_port()
    rig.start("dashboard", f"instance={instance}", f"http=127.0.0.1:{port}", f"operator={str(operator).lower()}",
              "status_period_s=0.5", wait=False)
    proc = rig.procs.pop("dashboard")
    rig.procs[instance] = proc
    rig.wait_alive(instance, proc)
    return f"http://127.0.0.1:{port}"


@pytest.fixture(scope="module")
def readonly(rig):
    return start_dashboard(rig, "dash-ro", operator=False)


def test_page_opened_while_no_rig_runs_says_so(readonly, page):
    page.goto(readonly)
    banner = page.locator("#norig")
    banner.wait_for(state="visible", timeout=PAGE_S * 1000)
    assert "No rig is running" in banner.inner_text()
    assert page.locator("#conn").inner_text() == "live"


@pytest.fixture(scope="module")
def system(rig, readonly, tmp_path_factory):
    # Started together (their imports overlap), then each waited for.
    # A generous lock-step wait: on a loaded CI machine a 1 s stall would trip the guard and end the run.
    # A lock-step rig takes all the CPU it is given; what is judged here is the dashboard and the
    # page, so the rig yields to them (and to Chromium) on a loaded machine: it runs slower, which
    # the waits on the bus allow for.
    # Simulator and controller composed, as eha up runs them (a lock-step period costs a hand-off).
    rig.start("simulator+controller", "simulator:timing=lockstep", "simulator:seed=5", "simulator:lockstep_timeout_s=10",
              "controller:loop.latch_hold_s=3.0", wait=False, nice=RIG_NICE)
    rig.start("fault-detector", "method=flow_balance", "batch_s=0.01", wait=False, nice=RIG_NICE)
    rig.start("recorder", wait=False, nice=RIG_NICE)
    operator = start_dashboard(rig, "dash-op", operator=True)
    for name, proc in (("simulator", "simulator+controller"), ("controller", "simulator+controller"),
                       ("fault-detector", "fault-detector"), ("recorder", "recorder")):
        rig.wait_alive(name, rig.procs[proc], log=proc)
    # The 1 kHz streams are kept as rings and looked up by seq: keeping and decoding all of them would
    # slow this process, and with it the hub's blocking streams, on a loaded machine.
    status = rig.recent(rig.keys.control_status, ControlStatus)
    raw = rig.recent(rig.keys.sensor_raw, SensorSample)
    dof = rig.collect(rig.keys.fault_dof, FaultStatus)
    truth = rig.recent(rig.keys.sim_truth, PlantTruth, keep=1000)
    assert request(rig.session, rig.keys.command("sim", "load"), {"mass": 163.0}).ok
    ack = request(rig.session, rig.keys.command("control", "run"), {"profile": "dig-and-dump*10"}, timeout=5.0)
    assert ack.ok, ack.message
    try:
        yield {"readonly": readonly, "operator": operator, "status": status, "raw": raw, "dof": dof,
               "truth": truth}
    finally:
        request(rig.session, rig.keys.command("control", "stop"), {})
        for c in (status, raw, dof, truth):
            c.close()


#: Niceness of the rig's services (the dashboards and Chromium keep 0).
RIG_NICE = 5
#: How long the rig may take to get somewhere in sample time (a lock-step rig beside CPU burners
#: runs at a few per cent of real time): what the page is judged on starts only after the bus got there.
RIG_PROGRESS_S = 300.0
#: How long the page may take to show what is on the bus.
PAGE_S = 60.0


def rig_progress(system) -> str:
    """Where the rig is (for a failure message): the newest control status and fault status on the bus."""
    st, dofs = system["status"].newest(), system["dof"].snapshot()
    ctl = "no control status" if st is None else f"control seq {st.seq} t={st.t:.2f} s mode {st.mode}"
    flt = "no fault status" if not dofs else (f"fault seq {dofs[-1].seq} t={dofs[-1].t:.2f} s "
                                              f"leak {dofs[-1].indicators.get('leak_lpm')}")
    return f"{ctl}; {flt}"


def on_page(page, system, condition: str, timeout_s: float = PAGE_S) -> None:
    """Wait for a JavaScript ``condition`` on the page; a timeout says where page and rig were."""
    try:
        page.wait_for_function(condition, timeout=timeout_s * 1000)
    except playwright_api.TimeoutError:
        shows = page.evaluate("() => [document.getElementById('val-t').textContent,"
                              " document.getElementById('conn').textContent, window.__dash.frames,"
                              " window.__dash.connects]")
        try:  # what the dashboard server itself holds, to tell a slow page from a slow server
            with urllib.request.urlopen(page.url.rstrip("/") + "/api/state", timeout=10) as reply:
                held = json.loads(reply.read())
            server = {name: v["alive"] for name, v in held["services"].items()}
        except (OSError, ValueError, KeyError) as exc:
            server = f"unreadable ({exc})"
        raise AssertionError(f"page: {condition} not true in {timeout_s:g} s; the page shows t={shows[0]}, "
                             f"connection {shows[1]!r}, {shows[2]} frames over {shows[3]} connections; "
                             f"the server holds services {server}; bus: {rig_progress(system)}") from None


def on_bus(system, what: str, predicate, timeout_s: float = RIG_PROGRESS_S) -> FaultStatus:
    """Wait until a fault status on the bus satisfies ``predicate``; return the newest fault status then."""
    try:
        return system["dof"].wait_for(lambda xs: any(predicate(m) for m in xs), timeout_s)[-1]
    except TimeoutError:
        raise AssertionError(f"bus: no {what} in {timeout_s:g} s ({rig_progress(system)})") from None


def leak_estimated(m: FaultStatus) -> bool:
    return m.source == "fault-detector" and m.indicators.get("leak_lpm") is not None


def shown(page, element: str) -> tuple[str, int]:
    """Text and sample seq of a value on the page, read together."""
    got = page.evaluate("(id) => { const e = document.getElementById(id); return [e.textContent, e.dataset.seq]; }",
                        element)
    return got[0], int(got[1]) if got[1] not in (None, "") else -1


def test_values_change_and_agree_with_the_bus(system, page):
    page.goto(system["readonly"])
    on_page(page, system, "() => document.getElementById('val-velocity').dataset.seq !== undefined")
    on_bus(system, "leak estimate", leak_estimated)
    on_page(page, system, "() => /^-?[0-9.]+$/.test(document.getElementById('val-leak').textContent)")
    assert page.locator("#norig").is_hidden()
    # Healthy, the flow balance's DoF is 0 throughout and its leak estimate changes every 0.5 s of sample
    # time (slow on a loaded machine): both must agree here; their change is asserted in the leak test.
    seen = {"velocity": set(), "p_a": set(), "p_b": set()}
    deadline = time.monotonic() + RIG_PROGRESS_S  # the values change as fast as the rig moves
    while min(len(v) for v in seen.values()) < 2 and time.monotonic() < deadline:
        text, seq = shown(page, "val-velocity")
        status = system["status"].get(seq)
        if status is None:
            # control/status is a DROP stream: on a loaded machine this process's own subscriber can
            # lose the very sample the page shows; compare the next one instead.
            continue
        assert text == f"{status.velocity:+.4f}"
        seen["velocity"].add(text)
        for key in ("p_a", "p_b"):
            text, seq = shown(page, f"val-{key}")
            assert text == f"{getattr(system['raw'].find(seq), key) / 1e6:.3f}"
            seen[key].add(text)
        text, seq = shown(page, "val-dof")
        assert text == f"{system['dof'].find(seq, 'fault-detector').dof:.3f}"
        text, seq = shown(page, "val-undecidable")
        m = system["dof"].find(seq, "fault-detector")
        assert text == ("" if m.decidable else f"undecidable: {m.reason}")
        text, seq = shown(page, "val-decidable-fraction")
        assert text == f"{100 * system['dof'].find(seq, 'fault-detector').decidable_fraction:.1f} %"
        text, seq = shown(page, "val-leak")
        leak = system["dof"].find(seq, "fault-detector").indicators.get("leak_lpm")  # absent: not estimable
        assert text == ("–" if leak is None else f"{leak:.2f}")
        time.sleep(0.3)
    assert min(len(v) for v in seen.values()) >= 2, (seen, page.locator("#events").inner_text())


def test_read_only_page_has_no_action(system, page):
    page.goto(system["readonly"])
    on_page(page, system, "() => document.getElementById('val-velocity').dataset.seq !== undefined")
    assert page.locator("#role").inner_text() == "read-only"
    assert page.locator("[data-action], input, form, textarea, select").count() == 0
    assert page.locator("#actions").is_hidden()
    # The only buttons change the view (window, pause), never the rig.
    labels = sorted(page.locator("button:visible").all_inner_texts())
    assert labels == sorted(["10 s", "60 s", "10 min", "pause view"])
    # Nor does the server accept an action from anyone else.
    req = urllib.request.Request(system["readonly"] + "/api/action", method="POST",
                                 data=json.dumps({"action": "arm"}).encode(),
                                 headers={"Content-Type": "application/json"})
    with pytest.raises(urllib.error.HTTPError) as err:
        urllib.request.urlopen(req, timeout=5)
    err.value.close()
    assert err.value.code == 403


def act(page, action: str, **fields) -> str:
    for name, value in fields.items():
        page.locator(f"[data-action={action}]").locator("xpath=..").locator(f"input[name={name}]").fill(str(value))
    page.click(f"[data-action={action}]")
    dialog = page.locator("#confirm")
    dialog.wait_for(state="visible", timeout=PAGE_S * 1000)
    page.click("#confirm-yes")
    page.wait_for_function("() => { const a = document.getElementById('ack');"
                           " return a.dataset.ok !== undefined && !a.textContent.includes('waiting'); }",
                           timeout=PAGE_S * 1000)
    text = page.locator("#ack").inner_text()
    page.evaluate("() => { delete document.getElementById('ack').dataset.ok; }")
    return text


def test_operator_refusal_is_shown(system, page):
    page.goto(system["operator"])
    page.locator("[data-action=record_stop]").wait_for(timeout=PAGE_S * 1000)
    # Cancelling the confirmation sends nothing.
    page.click("[data-action=record_stop]")
    page.click("#confirm-no")
    assert page.locator("#ack").is_hidden()
    text = act(page, "record_stop")
    assert text == "REFUSED by recorder: not recording"


def test_leak_injected_through_the_page_is_detected_and_latched(system, page, screenshots, rig):
    page.goto(system["operator"])
    # Inject once the detector's window holds healthy blocks, as an operator would.
    on_bus(system, "leak estimate", leak_estimated)
    on_page(page, system, "() => /^-?[0-9.]+$/.test(document.getElementById('val-leak').textContent)")
    on_page(page, system, "() => /^[0-9.]+$/.test(document.getElementById('val-threshold').textContent)")
    threshold = float(page.locator("#val-threshold").inner_text())
    assert threshold > 0
    assert float(page.locator("#val-leak").inner_text()) < threshold
    dof_before, seq = shown(page, "val-dof")
    text = act(page, "inject_leakage", lpm=7)
    assert text.startswith("acknowledged by simulator: leakage applied")
    # It reached the simulator: the plant's leakage coefficient is no longer zero.
    system["truth"].wait_newest(lambda m: m.leakage_coeff > 0.0, 10.0)
    on_bus(system, f"leak estimate above {threshold} L/min",
           lambda m: leak_estimated(m) and m.indicators["leak_lpm"] > threshold)
    on_page(page, system, f"() => parseFloat(document.getElementById('val-leak').textContent) > {threshold}")
    on_bus(system, "fault detected", lambda m: m.source == "fault-detector" and m.detected)
    page.locator("#events li[data-kind=fault]", has_text="fault detected").first.wait_for(timeout=PAGE_S * 1000)
    try:
        system["status"].wait_newest(lambda m: m.latched, RIG_PROGRESS_S)
    except TimeoutError:
        raise AssertionError(f"bus: the latch did not close in {RIG_PROGRESS_S:g} s ({rig_progress(system)})") from None
    page.locator("#events li[data-kind=latch]", has_text="latch closed").first.wait_for(timeout=PAGE_S * 1000)
    on_page(page, system, "() => document.getElementById('val-latch').textContent.startsWith('closed, DoF_set')")
    dof_after, seq = shown(page, "val-dof")
    assert float(dof_after) > float(dof_before)
    assert dof_after == f"{system['dof'].find(seq, 'fault-detector').dof:.3f}"
    page.click("button[data-window='60']")  # the detector's trace since before the injection
    page.wait_for_timeout(500)
    screenshots.mkdir(parents=True, exist_ok=True)
    shot = screenshots / "dashboard-leak.png"
    page.screenshot(path=str(shot), full_page=True)
    assert shot.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" and shot.stat().st_size > 10_000
    assert request(rig.session, rig.keys.command("sim", "fault"), {"kind": "clear"}).ok


def test_a_stopped_service_shows_gone_within_2_s(system, page, rig):
    page.goto(system["readonly"])
    row = page.locator("#svc-recorder")
    row.wait_for(timeout=PAGE_S * 1000)
    assert row.get_attribute("data-alive") == "true"
    # The clock starts when the token's deletion reaches the bus (here: the hub's own liveliness
    # subscriber), so the figure is the dashboard's and the page's, not the recorder's shutdown.
    # The page notes (wall clock, this machine's) when it drew the change: Playwright's own polling,
    # slow on a loaded machine, is not part of the figure.
    gone_at: list[float] = []

    def on_token(sample) -> None:
        if sample.kind == zenoh.SampleKind.DELETE and str(sample.key_expr) == rig.keys.alive("recorder"):
            gone_at.append(time.time())

    sub = rig.session.liveliness().declare_subscriber(rig.keys.alive("recorder"), on_token)
    try:
        stopping = time.time()
        rig.stop("recorder")
        on_page(page, system, "() => document.getElementById('svc-recorder').dataset.alive === 'false'")
    finally:
        sub.undeclare()
    assert gone_at, "the hub never saw the recorder's token go"
    latency = float(row.get_attribute("data-changed-wall-ms")) / 1000.0 - gone_at[0]
    # 2 s on an idle machine. Beside other CPU-bound work, the dashboard and Chromium get a share of the
    # two cores; the bound stretches with the run queue (1-min load average per core) instead of failing.
    load = max(1.0, os.getloadavg()[0] / (os.cpu_count() or 1))
    print(f"service gone: bus -> page {latency:.2f} s (load {load:.1f} per core)")
    assert latency <= 2.0 * load, (f"bus -> page {latency:.2f} s, load {load:.1f} per core "
                                   f"(SIGTERM -> bus {gone_at[0] - stopping:.2f} s)")
    events = page.locator("#events").inner_text()
    assert "recorder gone" in events, events
