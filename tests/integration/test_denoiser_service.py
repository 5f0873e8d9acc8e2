"""The denoiser service as a real process: raw samples published here come back denoised.

The module's denoiser takes ``sensor/raw`` one sample at a time (``feed=sample``), whose
robustness the tests go through sample by sample; the last test replaces it with the default,
``sensor/block``, as the simulator and the io-bridge publish it.
"""

from __future__ import annotations

import doctest
import time

import msgpack
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eha.services.denoiser.pipeline as pipeline_module
from eha.conditioning.derivatives import SavitzkyGolayDerivative
from eha.conditioning.regression import regression_velocity
from eha.conditioning.streaming import StreamingDenoiser

from eha.client import request, service_status
from eha.blocks import BlockBuilder
from eha.codec import encode
from eha.messages import SCHEMA_VERSION, DenoisedSample, Request, SensorSample
from eha.services.denoiser.pipeline import ConditioningConfig, ConditioningPipeline, SampleLimits, bad_sample_reason

from .conftest import wait_until

pytestmark = pytest.mark.integration

# Small windows keep the streams short; the defaults are exercised by the unit tests.
START = {"window": 256, "hop": 32, "delay": 48, "velocity_window": 40, "derivative_window": 41}
DT = 1e-3


@pytest.fixture(scope="module")
def den(rig):
    rig.start("denoiser", "feed=sample", *(f"conditioning.{k}={v}" for k, v in START.items()))
    return rig


def signal(n: int, seed: int):
    rng = np.random.default_rng(seed)
    t = np.arange(n) * DT
    p_a = 2e6 + 0.5e6 * np.sin(2 * np.pi * 1.3 * t) + 0.2e6 * rng.standard_normal(n)
    p_b = 1e6 + 0.3e6 * np.cos(2 * np.pi * 0.7 * t) + 0.2e6 * rng.standard_normal(n)
    x = 0.1 + 0.05 * np.sin(2 * np.pi * 0.9 * t) + 3e-5 * np.round(rng.standard_normal(n))
    return t, p_a, p_b, x


def payload(source: str, seq: int, t: float, p_a: float, p_b: float, x: float) -> bytes:
    if np.isfinite([p_a, p_b, x]).all():
        return encode(SensorSample(source=source, seq=seq, t=t, p_a=p_a, p_b=p_b, x=x, dt=DT))
    # pydantic refuses to build a NaN sample: write the map as a faulty bridge would.
    return msgpack.packb({"schema": "sensor.sample", "version": SCHEMA_VERSION, "source": source, "seq": seq, "t": t,
                          "p_a": p_a, "p_b": p_b, "x": x, "dt": DT})


def publish(rig, payloads: list[bytes], key: str | None = None) -> None:
    import zenoh

    # BLOCK: on a loaded machine the default (DROP) may lose samples, which these tests count exactly.
    pub = rig.session.declare_publisher(key or rig.keys.sensor_raw, congestion_control=zenoh.CongestionControl.BLOCK)
    try:
        for i, p in enumerate(payloads):
            pub.put(p)
            if i % 20 == 19:
                time.sleep(0.01)  # ~2 kHz: a paced stream, not a burst
    finally:
        pub.undeclare()


def expected(cfg: ConditioningConfig, seq0: int, t, p_a, p_b, x):
    out = ConditioningPipeline(cfg, DT).push(seq0 + np.arange(t.size), t, p_a, p_b, x)
    return {int(s): row for s, *row in zip(*out)}


def counters(rig) -> dict[str, int]:
    return next(s.counters for s in service_status(rig.session, rig.keys) if s.service == "denoiser")


def receive(rig, payloads, n_expected: int, settle: float = 0.3, key: str | None = None) -> list[DenoisedSample]:
    """Publish, wait until the service has published ``n_expected`` rows (its own count), collect.

    The count is exact; the service publishes with congestion control BLOCK
    (``eha.keys.LOSSLESS_STREAMS``), so this session receives every row.
    """
    out = rig.collect(rig.keys.sensor_denoised, DenoisedSample)
    try:
        before = counters(rig).get("published", 0)
        publish(rig, payloads, key)
        deadline = time.monotonic() + 20.0
        while (done := counters(rig).get("published", 0) - before) < n_expected:
            assert time.monotonic() < deadline, f"service published {done} of {n_expected} rows"
            time.sleep(0.1)
        time.sleep(settle)
        assert counters(rig).get("published", 0) - before == n_expected, "published more rows than expected"
        return out.snapshot()
    finally:
        out.close()


def assert_rows(got: list[DenoisedSample], want: dict, source: str, delay: int) -> None:
    seqs = [m.seq for m in got]
    assert seqs == sorted(set(seqs)) and set(seqs) <= set(want), "wrong set or order of sequence numbers"
    assert len(got) == len(want), f"only {len(got)} of {len(want)} rows arrived"
    for m in got:
        t, p_a, p_b, x, v, a, j = want[m.seq]
        assert m.source == source and m.delay == delay
        assert m.t == t and m.x == x
        np.testing.assert_allclose([m.p_a, m.p_b, m.velocity, m.acceleration, m.jerk], [p_a, p_b, v, a, j],
                                   rtol=1e-12, atol=1e-9)


def test_raw_samples_come_back_denoised_in_order_with_the_configured_delay(den):
    cfg = ConditioningConfig(**START)
    t, p_a, p_b, x = signal(700, seed=1)
    want = expected(cfg, 1000, t, p_a, p_b, x)
    assert len(want) == 700 - cfg.output_delay - cfg.warmup
    got = receive(den, [payload("bench", 1000 + k, t[k], p_a[k], p_b[k], x[k]) for k in range(t.size)], len(want))
    assert_rows(got, want, "bench", cfg.output_delay)
    # Denoising did something: the output is closer to the noise-free pressure than the input.
    clean = 2e6 + 0.5e6 * np.sin(2 * np.pi * 1.3 * np.array([m.t for m in got]))
    raw = p_a[[m.seq - 1000 for m in got]]
    assert np.std([m.p_a for m in got] - clean) < 0.6 * np.std(raw - clean)


def test_config_change_is_acknowledged_and_takes_effect(den):
    key = den.keys.command("denoiser", "config")
    ack = request(den.session, key, {"delay": 100, "method": "soft", "level": 4})
    assert ack.ok, ack.message
    assert ack.state["delay"] == 100 and ack.state["method"] == "soft" and ack.state["output_delay"] == 100
    assert ack.state["window"] == START["window"]  # fields not given are kept
    for bad, why in (({"hop": 0}, "hop"), ({"delay": 5000}, "delay"), ({"bogus": 1}, "bogus"),
                     ({"wavelet": "nope"}, "wavelet")):
        refused = request(den.session, key, bad)
        assert not refused.ok and why in refused.message
        assert refused.state["delay"] == 100  # nothing changed
    cfg = ConditioningConfig(**{**START, "delay": 100, "method": "soft", "level": 4})
    t, p_a, p_b, x = signal(500, seed=2)
    want = expected(cfg, 0, t, p_a, p_b, x)
    got = receive(den, [payload("cfg", k, t[k], p_a[k], p_b[k], x[k]) for k in range(t.size)], len(want))
    assert_rows(got, want, "cfg", 100)
    # A put of the same request applies a change too (acknowledged through the status).
    den.session.put(key, encode(Request(args={"alpha": 0.5})))
    deadline = time.monotonic() + 5.0
    while request(den.session, key, {}).state["alpha"] != 0.5:
        assert time.monotonic() < deadline, "config put not applied"
        time.sleep(0.05)
    status = next(s for s in service_status(den.session, den.keys) if s.service == "denoiser")
    assert status.config["conditioning"]["alpha"] == 0.5
    assert request(den.session, key, START | {"method": "fuzzy", "level": 5, "alpha": 0.75}).ok


def test_malformed_and_bad_samples_are_counted_not_fatal_not_published(den):
    cfg = ConditioningConfig(**START)
    n, nan_at, hot_at = 900, 400, 650
    t, p_a, p_b, x = signal(n, seed=3)
    payloads = []
    for k in range(n):
        if k % 100 == 50:
            payloads += [b"\x93garbage", msgpack.packb({"schema": "sensor.sample"}), b""]
        pa = np.nan if k == nan_at else 30e6 if k == hot_at else p_a[k]
        payloads.append(payload("faulty", k, t[k], pa, p_b[k], x[k]))
    # Segments between the bad samples restart from scratch (a bad sample is a hole in the stream).
    want = {}
    for a, b in ((0, nan_at), (nan_at + 1, hot_at), (hot_at + 1, n)):
        want |= expected(cfg, a, t[a:b], p_a[a:b], p_b[a:b], x[a:b])
    before = counters(den)
    got = receive(den, payloads, len(want))
    after = counters(den)
    assert_rows(got, want, "faulty", cfg.output_delay)
    assert nan_at not in {m.seq for m in got} and hot_at not in {m.seq for m in got}

    def delta(name):
        return after.get(name, 0) - before.get(name, 0)

    raw = f"dropped:{den.keys.sensor_raw}"
    assert delta(raw) == 3 * 9 + 1  # the garbage and the NaN sample, which fails decoding
    assert delta("bad:non_finite") == 1 and delta("bad:out_of_range") == 1 and delta("bad_samples") == 2
    assert delta("sequence_gaps") == 2
    assert delta("discarded") == 2 * cfg.output_delay
    assert "denoiser" in den.alive()


def test_sequence_gap_restarts_the_windows(den):
    cfg = ConditioningConfig(**START)
    t, p_a, p_b, x = signal(800, seed=4)
    keep = np.r_[0:300, 310:800]  # seqs 300..309 never arrive
    want = expected(cfg, 0, t[:300], p_a[:300], p_b[:300], x[:300])
    want |= expected(cfg, 310, t[310:], p_a[310:], p_b[310:], x[310:])
    before = counters(den)
    got = receive(den, [payload("gappy", int(k), t[k], p_a[k], p_b[k], x[k]) for k in keep], len(want))
    after = counters(den)
    assert_rows(got, want, "gappy", cfg.output_delay)
    assert after.get("sequence_gaps", 0) - before.get("sequence_gaps", 0) == 1
    # The first row after the gap is the first with full velocity/derivative windows.
    assert min(s for s in want if s >= 310) == 310 + cfg.warmup
    # A duplicate is dropped without a restart; a stream that starts over is followed.
    restarts = after.get("restarts", 0)
    dup = [payload("gappy", 900, 0.9, 2e6, 1e6, 0.1), payload("gappy", 900, 0.9, 2e6, 1e6, 0.1)]
    publish(den, dup + [payload("gappy", 5, 0.005, 2e6, 1e6, 0.1)])
    final = wait_until(lambda: counters(den), lambda c: c.get("restarts", 0) - restarts >= 2
                       and c.get("duplicates", 0) > after.get("duplicates", 0), 20.0, "duplicate and two restarts")
    assert final.get("duplicates", 0) - after.get("duplicates", 0) == 1
    assert final.get("stream_restarts", 0) - after.get("stream_restarts", 0) == 1
    assert final["restarts"] - restarts == 2  # the jump to 900 and the start-over


def blocks_of(source: str, seqs, t, p_a, p_b, x, rows: int = 10) -> list[bytes]:
    """The ``sensor/block`` payloads an actuator side publishes for these samples."""
    builder, out = BlockBuilder(rows), []
    for k in seqs:
        out += builder.add(SensorSample(source=source, seq=int(k), t=t[k], p_a=p_a[k], p_b=p_b[k], x=x[k], dt=DT))
    return [encode(b) for b in (*out, builder.flush()) if b is not None]


def test_the_default_feed_takes_blocks_with_the_same_rows_gaps_and_bad_samples(den):
    # Last of the rig tests: replaces the module's sample-fed denoiser with the default one.
    den.stop("denoiser")
    den.start("denoiser", *(f"conditioning.{k}={v}" for k, v in START.items()))
    cfg = ConditioningConfig(**START)
    n, hot_at = 900, 650
    t, p_a, p_b, x = signal(n, seed=5)
    p_hot = p_a.copy()
    p_hot[hot_at] = 30e6
    keep = np.r_[0:300, 310:n]  # seqs 300..309 never arrive: the block before them ends early
    payloads = blocks_of("blocky", keep, t, p_hot, p_b, x)
    payloads.insert(5, b"\x93garbage")
    payloads.insert(9, msgpack.packb({"schema": "sensor.block", "version": SCHEMA_VERSION, "source": "blocky"}))
    want = {}
    for a, b in ((0, 300), (310, hot_at), (hot_at + 1, n)):
        want |= expected(cfg, a, t[a:b], p_a[a:b], p_b[a:b], x[a:b])
    before = counters(den)
    got = receive(den, payloads, len(want), key=den.keys.sensor_block)
    after = counters(den)
    assert_rows(got, want, "blocky", cfg.output_delay)

    def delta(name):
        return after.get(name, 0) - before.get(name, 0)

    assert delta(f"dropped:{den.keys.sensor_block}") == 2 and delta(f"received:{den.keys.sensor_block}") == 89
    assert delta("bad:out_of_range") == 1 and delta("sequence_gaps") == 2 and delta("samples") == n - 10 - 1


# -- the pipeline in process (no rig needed) ------------------------------------------------------
def test_every_field_of_a_row_refers_to_the_same_raw_sample():
    cfg = ConditioningConfig(**START)
    n = 900
    t, p_a, p_b, x = signal(n, seed=5)
    out = ConditioningPipeline(cfg, DT).push(np.arange(n), t, p_a, p_b, x)
    j = out.seq
    assert np.array_equal(j, np.arange(cfg.warmup, n - cfg.output_delay))
    assert np.array_equal(out.t, t[j]) and np.array_equal(out.x, x[j])
    # Each estimator, run alone, gives the row's value `its own lag` samples after sample j.
    den = StreamingDenoiser(window=256, hop=32, delay=48).push(np.column_stack((p_a, p_b)))
    np.testing.assert_array_equal(np.column_stack((out.p_a, out.p_b)), den[j])
    v = regression_velocity(x, DT, cfg.velocity_window)
    np.testing.assert_allclose(out.velocity, v[j + cfg.velocity_lag], rtol=1e-9, atol=1e-12)
    acc = SavitzkyGolayDerivative(2, DT, cfg.derivative_window, cfg.polyorder).process(x)
    jerk = SavitzkyGolayDerivative(3, DT, cfg.derivative_window, cfg.polyorder).process(x)
    np.testing.assert_allclose(out.acceleration, acc[j + cfg.derivative_lag], rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(out.jerk, jerk[j + cfg.derivative_lag], rtol=1e-9, atol=1e-6)


def test_derivatives_of_a_polynomial_are_exact_at_the_row_sample():
    cfg = ConditioningConfig(window=128, hop=16, delay=20, velocity_window=41, derivative_window=41)
    k = np.arange(400)
    tt = k * DT
    x = 0.1 + 0.02 * tt + 0.3 * tt**2 - 0.5 * tt**3  # exact for the cubic Savitzky-Golay fit
    out = ConditioningPipeline(cfg, DT).push(k, tt, np.full(400, 1e6), np.full(400, 1e6), x)
    ts = out.t
    np.testing.assert_allclose(out.acceleration, 0.6 - 3.0 * ts, atol=1e-6)
    np.testing.assert_allclose(out.jerk, np.full(ts.size, -3.0), atol=1e-4)
    # The regression slope of a centred odd window: exact for the quadratic part, O(N^2 dt^2) for the cubic.
    np.testing.assert_allclose(out.velocity, 0.02 + 0.6 * ts - 1.5 * ts**2, atol=1e-3 * 0.5)


@settings(max_examples=25, deadline=None)
@given(st.lists(st.integers(0, 300), min_size=1, max_size=12))
def test_rows_do_not_depend_on_how_the_stream_is_split(chunks):
    cfg = ConditioningConfig(**START)
    t, p_a, p_b, x = signal(sum(chunks), seed=6)
    k = np.arange(t.size)
    whole = ConditioningPipeline(cfg, DT).push(k, t, p_a, p_b, x)
    pipe = ConditioningPipeline(cfg, DT)
    parts, pos = [], 0
    for c in chunks:
        parts.append(pipe.push(k[pos:pos + c], t[pos:pos + c], p_a[pos:pos + c], p_b[pos:pos + c], x[pos:pos + c]))
        pos += c
    for field, ref in zip(whole._fields, whole):
        got = np.concatenate([getattr(p, field) for p in parts])
        np.testing.assert_allclose(got, ref, rtol=1e-12, atol=1e-9, err_msg=field)


def test_reset_discards_the_held_rows_and_starts_over():
    cfg = ConditioningConfig(**START)
    t, p_a, p_b, x = signal(400, seed=7)
    pipe = ConditioningPipeline(cfg, DT)
    pipe.push(np.arange(30), t[:30], p_a[:30], p_b[:30], x[:30])
    assert pipe.reset() == 30 - cfg.warmup  # rows 0..warmup-1 would never have been published
    pipe.push(np.arange(400), t, p_a, p_b, x)
    assert pipe.reset() == cfg.output_delay and pipe.pushed == 0
    again = pipe.push(np.arange(400), t, p_a, p_b, x)
    fresh = ConditioningPipeline(cfg, DT).push(np.arange(400), t, p_a, p_b, x)
    np.testing.assert_array_equal(again.p_a, fresh.p_a)
    np.testing.assert_array_equal(again.velocity, fresh.velocity)


def test_config_validation_and_derived_delays():
    cfg = ConditioningConfig()
    assert (cfg.output_delay, cfg.velocity_lag, cfg.derivative_lag, cfg.warmup) == (96, 50, 50, 50)
    assert ConditioningConfig(hop=32, delay=31).output_delay == 50  # the regression is then the slowest
    for bad in ({"hop": 0}, {"delay": 10}, {"delay": 1024}, {"polyorder": 2}, {"derivative_window": 3},
                {"wavelet": "db99"}, {"method": "median"}, {"extra": 1}):
        with pytest.raises(ValueError):
            ConditioningConfig(**bad)


def test_bad_sample_limits():
    lim = SampleLimits()
    assert bad_sample_reason(-1e6, 25e6, -1.0, lim) is None  # the limits themselves are allowed
    assert bad_sample_reason(-1.01e6, 0.0, 0.0, lim) == "out_of_range"
    assert bad_sample_reason(0.0, 0.0, 1.001, lim) == "out_of_range"
    assert bad_sample_reason(0.0, float("inf"), 0.0, lim) == "non_finite"


def test_pipeline_docstring_examples():
    assert doctest.testmod(pipeline_module).failed == 0
