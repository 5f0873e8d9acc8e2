"""Message contract: round trips, schema/version checks, counted rejection of bad payloads."""

from __future__ import annotations

import math

import msgpack
import pytest
from hypothesis import given, settings, strategies as st

from eha.codec import Decoder, decode_strict, encode
from eha.keys import LOSSLESS_STREAMS, STREAM_QOS, Keys, validate_segment
from eha.messages import (
    DERIVED_STREAMS,
    SCHEMA_VERSION,
    STREAMS,
    Ack,
    ActuatorCommand,
    ControlStatus,
    FaultStatus,
    Request,
    SensorSample,
)


def sensor(**kw):
    base = dict(source="sim", seq=3, t=0.003, p_a=0.55e6, p_b=0.6e6, x=0.01, dt=1e-3)
    base.update(kw)
    return SensorSample(**base)


def test_round_trip_preserves_every_field():
    msg = sensor(adc_a=1234, adc_b=2345, encoder=-7)
    back = decode_strict(SensorSample, encode(msg))
    assert back == msg
    raw = msgpack.unpackb(encode(msg))
    assert raw["schema"] == "sensor.sample" and raw["version"] == SCHEMA_VERSION
    assert raw["source"] == "sim" and raw["seq"] == 3 and raw["t"] == 0.003


def test_every_stream_declares_source_seq_time():
    for model in (*STREAMS.values(), *DERIVED_STREAMS.values()):
        fields = model.model_fields
        assert {"source", "seq", "t", "version"} <= set(fields), model.__name__


@pytest.mark.parametrize(
    "change, reason",
    [
        ({"t": math.nan}, "finite"),
        ({"p_a": math.inf}, "finite"),
        ({"seq": -1}, "seq"),
        ({"dt": 0.0}, "dt"),
        ({"bogus": 1}, "bogus"),
        ({"version": 99}, "version"),
        ({"schema": "actuator.command"}, "schema"),
    ],
)
def test_invalid_payloads_are_rejected_with_a_reason(change, reason):
    data = msgpack.unpackb(encode(sensor()))
    data.update(change)
    with pytest.raises(ValueError, match=reason):
        decode_strict(SensorSample, msgpack.packb(data))


def test_decoder_counts_and_never_raises(caplog):
    dec = Decoder()
    assert dec.decode("k", SensorSample, b"\xc1garbage") is None
    assert dec.decode("k", SensorSample, msgpack.packb([1, 2, 3])) is None
    assert dec.decode("k", ActuatorCommand, encode(sensor())) is None
    assert dec.decode("k", SensorSample, encode(sensor())) is not None
    counters = dec.counters()
    assert counters["dropped:k"] == 3 and counters["received:k"] == 1
    assert "dropped message on k" in caplog.text


@settings(max_examples=300, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash_the_decoder(payload):
    dec = Decoder(log_interval_s=1e9)
    for model in (SensorSample, ActuatorCommand, ControlStatus, FaultStatus, Request):
        dec.decode("fuzz", model, payload)
    c = dec.counters()
    assert c.get("dropped:fuzz", 0) + c.get("received:fuzz", 0) == 5


json_like = st.recursive(
    st.none() | st.booleans() | st.integers(-(2**40), 2**40) | st.floats() | st.text(max_size=8),
    lambda children: st.lists(children, max_size=4) | st.dictionaries(st.text(max_size=6), children, max_size=4),
    max_leaves=12,
)


@settings(max_examples=300, deadline=None)
@given(st.dictionaries(st.sampled_from(["schema", "version", "source", "seq", "t", "u", "sol_y", "sol_z",
                                        "reply_to", "x"]), json_like, max_size=10))
def test_malformed_maps_are_dropped_or_valid(data):
    dec = Decoder(log_interval_s=1e9)
    msg = dec.decode("fuzz", ActuatorCommand, msgpack.packb(data))
    if msg is not None:
        assert math.isfinite(msg.u) and math.isfinite(msg.t) and msg.seq >= 0


def test_ack_and_request_round_trip():
    req = Request(args={"kind": "leakage", "lpm": 3.2})
    assert decode_strict(Request, encode(req)).args == {"kind": "leakage", "lpm": 3.2}
    ack = Ack(ok=True, service="simulator", message="ok", state={"k": 1.0})
    assert decode_strict(Ack, encode(ack)) == ack


def test_keys_follow_the_documented_form():
    k = Keys("bench2")
    assert k.sensor_raw == "eha/bench2/sensor/raw"
    assert k.fault_dof == "eha/bench2/fault/dof"
    assert k.command("sim", "fault") == "eha/bench2/sim/cmd/fault"
    assert k.alive("controller") == "eha/bench2/alive/controller"
    assert k.service_of_alive_key("eha/bench2/alive/fault-detector") == "fault-detector"
    for bad in ("a/b", "*", "", "x y", "$x"):
        with pytest.raises(ValueError):
            validate_segment(bad)
    with pytest.raises(ValueError):
        Keys("rig/with/slash")
    assert k.claim("simulator", "0189abcd") == "eha/bench2/claim/simulator/0189abcd"
    assert k.claim("simulator") == "eha/bench2/claim/simulator/*"
    assert k.stream("sensor/raw") == k.sensor_raw
    with pytest.raises(ValueError):
        k.claim("simulator", "a/b")


def test_every_stream_has_its_qos_and_the_loop_outranks_telemetry():
    import zenoh

    from eha.service import publisher_options

    k = Keys("q")
    assert {k.stream(suffix) for suffix in STREAM_QOS} == {getattr(k, name) for name in (*STREAMS, *DERIVED_STREAMS)}
    qos = {suffix: publisher_options(k, k.stream(suffix)) for suffix in STREAM_QOS}
    for options in qos.values():
        assert options["express"] is True
    rank = {suffix: int(options["priority"]) for suffix, options in qos.items()}  # lower is more urgent
    loop = max(rank["sensor/raw"], rank["actuator/command"])
    assert loop == int(zenoh.Priority.REAL_TIME)
    assert all(rank[s] > loop for s in STREAM_QOS if s not in ("sensor/raw", "actuator/command"))
    blocking = {s for s, o in qos.items() if o["congestion_control"] == zenoh.CongestionControl.BLOCK}
    assert blocking == set(LOSSLESS_STREAMS) == {"sensor/raw", "sensor/block", "actuator/command", "sensor/denoised",
                                                 "fault/dof"}
    assert "priority" not in publisher_options(k, "eha/q/some/other")
