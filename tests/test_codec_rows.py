"""encode_rows: the payloads of many messages without building the models, byte for byte encode's."""

import pytest
from hypothesis import given
from hypothesis import strategies as st

from eha.codec import decode_strict, encode, encode_rows
from eha.messages import DenoisedSample, SensorSample

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
COLUMNS = ("seq", "t", "p_a", "p_b", "x", "velocity", "acceleration", "jerk")


@st.composite
def denoised_rows(draw):
    n = draw(st.integers(0, 12))
    cols = {c: draw(st.lists(finite, min_size=n, max_size=n)) for c in COLUMNS[1:]}
    cols["seq"] = draw(st.lists(st.integers(0, 2**62), min_size=n, max_size=n))
    return {c: cols[c] for c in COLUMNS}


@given(denoised_rows(), st.text(min_size=1, max_size=64), st.integers(0, 10_000))
def test_rows_encode_as_their_models_do(cols, source, delay):
    payloads = encode_rows(DenoisedSample, {"source": source, "delay": delay}, cols)
    models = [DenoisedSample(source=source, delay=delay, **dict(zip(cols, row))) for row in zip(*cols.values())]
    assert payloads == [encode(m) for m in models]
    assert [decode_strict(DenoisedSample, p) for p in payloads] == models


def test_fields_left_out_take_their_defaults():
    (p,) = encode_rows(SensorSample, {"source": "sim", "dt": 1e-3},
                       {"seq": [7], "t": [0.007], "p_a": [2e6], "p_b": [1e6], "x": [0.1]})
    assert p == encode(SensorSample(source="sim", seq=7, t=0.007, p_a=2e6, p_b=1e6, x=0.1, dt=1e-3))


def test_unknown_and_missing_fields_are_refused():
    with pytest.raises(ValueError, match="no fields"):
        encode_rows(DenoisedSample, {"source": "s", "delay": 0, "colour": "red"}, {})
    with pytest.raises(ValueError, match="needs the fields"):
        encode_rows(DenoisedSample, {"source": "s"}, {"seq": [1], "t": [0.0]})


def test_doctests():
    import doctest

    import eha.codec

    assert doctest.testmod(eha.codec).failed == 0
