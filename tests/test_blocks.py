"""``sensor/block``: the builder, the message's checks and the rows a consumer gets back."""

from __future__ import annotations

import doctest

import msgpack
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import eha.blocks
from eha.blocks import BlockBuilder, block_rows, decode_rows, feed_key
from eha.codec import Decoder, decode_strict, encode
from eha.keys import Keys
from eha.messages import MAX_BLOCK_ROWS, SensorBlock, SensorSample

DT = 1e-3


def sample(seq: int, source: str = "sim", dt: float = DT, **kw) -> SensorSample:
    fields = dict(p_a=1e6 + seq, p_b=2e6 - seq, x=1e-4 * seq, adc_a=seq % 7 or None, adc_b=3, encoder=-seq,
                  applied_u=0.01 * seq, applied_sol_y=seq % 2 == 0, applied_sol_z=seq % 3 == 0,
                  applied_reply_to=seq - 1 if seq % 5 else None, armed=seq % 4 != 0, tripped=seq % 11 == 0)
    fields.update(kw)
    return SensorSample(source=source, seq=seq, t=seq * dt, dt=dt, **fields)


def run(builder: BlockBuilder, samples) -> list[SensorBlock]:
    out = [b for s in samples for b in builder.add(s)]
    last = builder.flush()
    return out + ([last] if last is not None else [])


# Streams with gaps, restarts (seq backwards), another source and another dt.
streams = st.lists(st.tuples(st.integers(0, 3), st.sampled_from(["sim", "rig"]), st.sampled_from([DT, 1e-2])),
                   min_size=1, max_size=120)


def samples_of(steps) -> list[SensorSample]:
    out, seq = [], 0
    for jump, source, dt in steps:
        seq = max(seq + jump - 1, 0) if jump != 3 else max(seq - 5, 0)  # 1: next, 0: repeat, 2: gap, 3: back
        out.append(sample(seq, source, dt))
        seq += 1
    return out


@settings(max_examples=60, deadline=None)
@given(streams, st.integers(1, 12))
def test_blocks_carry_every_sample_once_in_order_and_each_holds_consecutive_samples(steps, rows):
    samples = samples_of(steps)
    blocks = run(BlockBuilder(rows), samples)
    back = [r for b in blocks for r in block_rows(decode_strict(SensorBlock, encode(b)))]
    assert [r._asdict() for r in back] == [s.model_dump(exclude={"schema_", "version"}) for s in samples]
    for b in blocks:
        assert 1 <= len(b) <= rows
        assert b.times[0] == b.t
    # A block ends early only where the next sample does not continue it.
    for b, nxt in zip(blocks, blocks[1:]):
        if len(b) < rows:
            assert (nxt.source, nxt.dt, nxt.seq) != (b.source, b.dt, b.seq + len(b))


def test_a_full_block_is_returned_by_the_sample_that_fills_it():
    builder = BlockBuilder(3)
    assert builder.add(sample(0)) == () and builder.add(sample(1)) == ()
    (block,) = builder.add(sample(2))
    assert (block.seq, len(block), len(builder)) == (0, 3, 0)
    assert builder.flush() is None
    # One-row blocks: an interruption and the new sample's own block come back together.
    one = BlockBuilder(1)
    assert [b.seq for b in one.add(sample(5))] == [5]
    assert [b.seq for b in one.add(sample(9))] == [9]


def test_the_builder_refuses_an_impossible_size():
    for rows in (0, MAX_BLOCK_ROWS + 1):
        with pytest.raises(ValueError, match="rows"):
            BlockBuilder(rows)


def block_map(**change) -> dict:
    data = msgpack.unpackb(encode(run(BlockBuilder(4), [sample(k) for k in range(4)])[0]))
    data.update(change)
    return data


@pytest.mark.parametrize("change, reason", [
    ({"p_a": [1.0, 2.0, 3.0]}, "p_a"),
    ({"times": [0.5, 0.001, 0.002, 0.003]}, "times[0]"),
    ({"x": [0.0, float("nan"), 0.0, 0.0]}, "finite"),
    ({"applied_reply_to": [None, -1, 1, 2]}, "applied_reply_to"),
    ({"times": [], "p_a": [], "p_b": [], "x": [], "adc_a": [], "adc_b": [], "encoder": [], "applied_u": [],
      "applied_sol_y": [], "applied_sol_z": [], "applied_reply_to": [], "armed": [], "tripped": []}, "rows"),
    ({"schema": "sensor.sample"}, "schema"),
])
def test_an_inconsistent_block_is_dropped_with_its_reason(change, reason):
    decoder = Decoder()
    key = Keys("b").sensor_block
    assert decode_rows(decoder, key, "block", msgpack.packb(block_map(**change))) == []
    assert decoder.dropped[key] == 1 and decoder.received[key] == 0
    with pytest.raises(ValueError, match=reason.replace("[", r"\[")):
        decode_strict(SensorBlock, msgpack.packb(block_map(**change)))


def test_decode_rows_of_each_feed():
    keys, decoder = Keys("b"), Decoder()
    assert feed_key(keys, "block") == "eha/b/sensor/block" and feed_key(keys, "sample") == "eha/b/sensor/raw"
    block = run(BlockBuilder(4), [sample(k) for k in range(10, 14)])[0]
    rows = decode_rows(decoder, keys.sensor_block, "block", encode(block))
    assert [r.seq for r in rows] == [10, 11, 12, 13] and rows[2].applied_u == pytest.approx(0.12)
    (one,) = decode_rows(decoder, keys.sensor_raw, "sample", encode(sample(3)))
    assert one == sample(3)
    assert decode_rows(decoder, keys.sensor_raw, "sample", encode(block)) == []  # a block is not a sample
    assert decoder.dropped[keys.sensor_raw] == 1


def test_docstring_examples():
    assert doctest.testmod(eha.blocks).failed == 0
