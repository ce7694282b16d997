"""The rbfm-pose/1 line protocol: round trips, field-named errors, and a parser fuzz."""

from __future__ import annotations

import math

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from rbfm_sdk.errors import RbfmError
from rbfm_sdk.localization.protocol import (
    FIELDS,
    MAX_LINE_BYTES,
    PoseSample,
    ProtocolError,
    encode_hello,
    encode_sample,
    parse_hello,
    parse_line,
    parse_reply,
)

FUZZ = settings(max_examples=300, database=None, deadline=None,
                suppress_health_check=[HealthCheck.too_slow])
GOOD = "P,1000,7,pelvis,1,0.5,-1.25,0.78,1.0,0.0,0.0,0.0"

finite = st.floats(allow_nan=False, allow_infinity=False, width=64)
vec3 = st.tuples(finite, finite, finite)


@st.composite
def unit_quats(draw: st.DrawFn) -> tuple[float, float, float, float]:
    q = draw(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4))
    n = math.sqrt(sum(v * v for v in q))
    if n < 1e-3:
        return (1.0, 0.0, 0.0, 0.0)
    return tuple(v / n for v in q)  # type: ignore[return-value]


@st.composite
def samples(draw: st.DrawFn) -> PoseSample:
    with_vel = draw(st.booleans())
    return PoseSample(
        t_ns=draw(st.integers(0, 2**63 - 1)),
        seq=draw(st.integers(0, 2**64 - 1)),
        tracker=draw(st.from_regex(r"[A-Za-z0-9_-]{1,32}", fullmatch=True)),
        valid=draw(st.booleans()),
        pos_m=draw(vec3),
        quat_wxyz=draw(unit_quats()),
        lin_vel_m_s=draw(vec3) if with_vel else None,
        ang_vel_rad_s=draw(vec3) if with_vel else None,
    )


def test_parse_a_good_line():
    s = parse_line(GOOD + "\r\n")
    assert (s.t_ns, s.seq, s.tracker, s.valid) == (1000, 7, "pelvis", True)
    assert s.pos_m == (0.5, -1.25, 0.78) and s.quat_wxyz == (1.0, 0.0, 0.0, 0.0)
    assert s.lin_vel_m_s is None and s.t_s == pytest.approx(1e-6)


def test_protocol_error_is_an_rbfm_value_error():
    with pytest.raises(RbfmError):
        parse_line("garbage")
    with pytest.raises(ValueError):
        parse_line("garbage")


@pytest.mark.parametrize(
    ("index", "bad", "field"),
    [
        (0, "Q", "tag"), (1, "-5", "t_ns"), (1, "1_000", "t_ns"), (2, "x", "seq"),
        (3, "pel vis", "tracker"), (3, "", "tracker"), (4, "2", "valid"), (4, "true", "valid"),
        (5, "nan", "px"), (6, "inf", "py"), (7, "1e999", "pz"), (7, " 1.0", "pz"),
        (8, "0.5", "qw"), (9, "0x10", "qx"),
    ],
)
def test_errors_name_the_field(index, bad, field):
    parts = GOOD.split(",")
    parts[index] = bad
    with pytest.raises(ProtocolError) as info:
        parse_line(",".join(parts))
    assert info.value.field == field
    assert repr(field) in str(info.value)


def test_structure_errors():
    for line, field in ((GOOD + ",1.0", "line"), ("P," * 300, "line"), ("P,1,2", "line"),
                        (GOOD.replace("pelvis", "pélvis"), "line"), (GOOD + "\nP", "line")):
        with pytest.raises(ProtocolError) as info:
            parse_line(line)
        assert info.value.field == field
    assert len(GOOD) < MAX_LINE_BYTES


def test_invalid_samples_skip_the_norm_check():
    s = parse_line("P,1,2,hand,0,0,0,0,0,0,0,0")
    assert not s.valid


def test_encoder_refuses_what_the_parser_would():
    base = parse_line(GOOD)
    for change, field in (({"tracker": "a,b"}, "tracker"), ({"pos_m": (math.nan, 0.0, 0.0)}, "px"),
                          ({"quat_wxyz": (2.0, 0.0, 0.0, 0.0)}, "qw"), ({"seq": -1}, "seq"),
                          ({"lin_vel_m_s": (0.0, 0.0, 0.0)}, "vx")):
        with pytest.raises(ProtocolError) as info:
            encode_sample(PoseSample(**{**base.__dict__, **change}))
        assert info.value.field == field


def test_handshake_lines():
    assert parse_hello(encode_hello("s3cret-Token")).token == "s3cret-Token"
    assert parse_hello(encode_hello(None)).token == ""
    assert parse_reply(b"WELCOME,1\n") == (True, "")
    assert parse_reply(b"DENIED,bad token\n") == (False, "bad token")
    with pytest.raises(ProtocolError):
        encode_hello("has space")
    with pytest.raises(ProtocolError) as info:
        parse_reply(b"WELCOME,2\n")
    assert info.value.field == "version"


@FUZZ
@given(samples())
def test_round_trip(sample):
    assert parse_line(encode_sample(sample)) == sample


@FUZZ
@given(st.binary(max_size=700))
def test_arbitrary_bytes_only_raise_protocol_errors(data):
    try:
        sample = parse_line(data)
    except ProtocolError as exc:
        assert exc.field in FIELDS + ("line",)
    else:  # whatever parses must survive a round trip
        assert parse_line(encode_sample(sample)) == sample


@FUZZ
@given(st.lists(st.text(alphabet="0123456789.,-+eEPnaif_ x", max_size=30), max_size=20))
def test_near_miss_lines_only_raise_protocol_errors(parts):
    for line in (",".join(parts), "P," + ",".join(parts)):
        try:
            parse_line(line)
        except ProtocolError:
            pass
        try:
            parse_hello(line)
        except ProtocolError:
            pass


@FUZZ
@given(samples(), st.integers(0, 11), st.text(max_size=12))
def test_a_mutated_field_is_named_or_still_valid(sample, index, junk):
    parts = encode_sample(sample).decode().rstrip("\n").split(",")
    parts[index] = junk
    line = ",".join(parts)
    try:
        parse_line(line)
    except ProtocolError as exc:
        if "," not in junk and "\n" not in junk and "\r" not in junk and junk.isascii():
            # the failure is blamed on the field we broke (or the quaternion it unbalanced)
            assert exc.field in (FIELDS[index], "qw", "line")
