"""MIT codec: property round trips over every shipped motor model's full ranges, the bit
layout against hand-computed frames, special frames and decode errors."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.hal import can_codec as codec
from rbfm_sdk.hal.can_config import MitRanges, load_can_map

BITS = {"position_rad": codec.P_BITS, "velocity_rad_s": codec.V_BITS,
        "kp_nm_per_rad": codec.KP_BITS, "kd_nm_s_per_rad": codec.KD_BITS,
        "torque_nm": codec.T_BITS}
CMD_KEYS = ("position_rad", "velocity_rad_s", "kp_nm_per_rad", "kd_nm_s_per_rad", "torque_nm")
G1_5020 = MitRanges(position_rad=(-12.5, 12.5), velocity_rad_s=(-40.0, 40.0),
                    kp_nm_per_rad=(0.0, 500.0), kd_nm_s_per_rad=(0.0, 10.0),
                    torque_nm=(-30.0, 30.0))


@pytest.fixture(scope="module")
def can_map(robot):
    return load_can_map(robot)


def _shipped_models() -> list[MitRanges]:
    """Every motor model the shipped map uses (strategies are built at collection time)."""
    return sorted({m.ranges for m in load_can_map(load_robot_config()).motors}, key=repr)


MODELS = st.sampled_from(_shipped_models())
UNIT = st.floats(0.0, 1.0, allow_nan=False)


def _at(r: MitRanges, key: str, u: float) -> float:
    lo, hi = getattr(r, key)
    return lo + u * (hi - lo)


def _half_step(r: MitRanges, key: str) -> float:
    lo, hi = getattr(r, key)
    return codec.step(lo, hi, BITS[key]) / 2 * (1 + 1e-9) + 1e-12


@settings(max_examples=300, deadline=None)
@given(MODELS, st.tuples(UNIT, UNIT, UNIT, UNIT, UNIT))
def test_command_round_trip_is_within_half_a_step(r, us):
    c = codec.MitCommand(*(_at(r, k, u) for k, u in zip(CMD_KEYS, us, strict=True)))
    ints = [codec.to_uint(x, *getattr(r, k), BITS[k]) for k, x in zip(CMD_KEYS, c, strict=True)]
    if ints[:4] == [0xFFFF, 0xFFF, 0xFFF, 0xFFF] and ints[4] >> 8 == 0xF:
        with pytest.raises(codec.CanFrameError, match="special frame"):  # FF x 7: ambiguous
            codec.encode_command(r, c)
        return
    data = codec.encode_command(r, c)
    assert len(data) == 8
    back = codec.decode_command(r, data)
    for key, x, y in zip(CMD_KEYS, c, back, strict=True):
        assert abs(x - y) <= _half_step(r, key), key
        lo, hi = getattr(r, key)
        assert lo <= y <= hi + 1e-12


@settings(max_examples=200, deadline=None)
@given(MODELS, st.floats(-1e4, 1e4, allow_nan=False), st.floats(-1e4, 1e4, allow_nan=False))
def test_values_outside_the_range_are_clamped_to_its_edge(r, q, tau):
    back = codec.decode_command(r, codec.encode_command(r, codec.MitCommand(q, 0.0, 10.0, 1.0,
                                                                            tau)))
    for key, x, y in (("position_rad", q, back.q_rad), ("torque_nm", tau, back.tau_ff_nm)):
        lo, hi = getattr(r, key)
        assert abs(y - min(max(x, lo), hi)) <= _half_step(r, key)


@settings(max_examples=300, deadline=None)
@given(MODELS, st.tuples(UNIT, UNIT, UNIT), st.integers(1, 0xFF), st.integers(-40, 215),
       st.integers(0, 0xFF))
def test_reply_round_trip_is_within_half_a_step(r, us, motor_id, temp_c, error):
    q, dq, tau = (_at(r, k, u) for k, u in zip(("position_rad", "velocity_rad_s", "torque_nm"),
                                                us, strict=True))
    back = codec.decode_reply(r, codec.encode_reply(r, codec.MitReply(motor_id, q, dq, tau,
                                                                      temp_c, error)))
    assert (back.motor_id, back.temp_c, back.error) == (motor_id, temp_c, error)
    assert abs(back.q_rad - q) <= _half_step(r, "position_rad")
    assert abs(back.dq_rad_s - dq) <= _half_step(r, "velocity_rad_s")
    assert abs(back.tau_nm - tau) <= _half_step(r, "torque_nm")


@settings(max_examples=50, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_vectorised_codec_agrees_with_the_scalar_one(can_map, seed):
    rng_np = np.random.default_rng(seed)
    rng = can_map.range_arrays()
    n = len(can_map.motors)
    x = {k: rng_np.uniform(rng[k][:, 0] * 1.1 - 1, rng[k][:, 1] * 1.1 + 1) for k in CMD_KEYS}
    out = np.zeros((n, 8), np.uint8)
    codec.encode_commands(rng, *(x[k] for k in CMD_KEYS), out)
    replies = np.zeros((n, 8), np.uint8)
    for j, m in enumerate(can_map.motors):
        scalar = codec.encode_command(m.ranges, codec.MitCommand(*(x[k][j] for k in CMD_KEYS)))
        assert out[j].tobytes() == scalar
        replies[j] = np.frombuffer(codec.encode_reply(m.ranges, codec.MitReply(
            m.can_id, x["position_rad"][j], x["velocity_rad_s"][j], x["torque_nm"][j], 30, 0)),
            np.uint8)
    q, dq, tau, temp, err = codec.decode_replies(rng, replies)
    for j, m in enumerate(can_map.motors):
        one = codec.decode_reply(m.ranges, replies[j].tobytes())
        assert (q[j], dq[j], tau[j], temp[j], err[j]) == (one.q_rad, one.dq_rad_s, one.tau_nm,
                                                          one.temp_c, one.error)


def test_command_bit_layout_matches_hand_computed_frames():
    # all fields at an edge: p 0xFFFF, v 0x000, kp 0x000, kd 0xFFF, t 0xFFF
    edges = codec.MitCommand(12.5, -40.0, 0.0, 10.0, 30.0)
    assert codec.encode_command(G1_5020, edges).hex() == "ffff000000ffffff"
    # q 1.0: 13.5 * 65535/25 = 35388.9 -> 35389 = 0x8a3d; v 10: 50 * 4095/80 = 2559.4 -> 0x9ff;
    # kp 100: 819 = 0x333; kd 2.5: 1023.75 -> 1024 = 0x400; t -7.5: 22.5 * 4095/60 = 1535.6
    # -> 1536 = 0x600
    mid = codec.MitCommand(1.0, 10.0, 100.0, 2.5, -7.5)
    assert codec.encode_command(G1_5020, mid).hex() == "8a3d" + "9f" + "f3" + "33" + "40" + "06" \
        + "00"


def test_reply_bit_layout_matches_a_hand_computed_frame():
    # id 7, q 1.0 -> 0x8a3d, v 10 -> 0x9ff, t -7.5 -> 0x600, 45 °C -> 85, error 2
    data = codec.encode_reply(G1_5020, codec.MitReply(7, 1.0, 10.0, -7.5, 45, 2))
    assert data.hex() == "07" + "8a3d" + "9f" + "f6" + "00" + "55" + "02"


def test_special_frames_are_recognised_and_commands_never_look_like_one():
    for code in codec.Special:
        frame = codec.special_frame(code)
        assert frame[:7] == b"\xff" * 7 and codec.special_code(frame) is code
    assert codec.special_code(codec.encode_command(G1_5020, codec.MitCommand(0, 0, 0, 0, 0))) \
        is None
    with pytest.raises(codec.CanFrameError, match="special frame"):
        codec.encode_command(G1_5020, codec.MitCommand(12.5, 40.0, 500.0, 10.0, 30.0))


def test_decoding_refuses_wrong_dlc_and_encoding_refuses_nan():
    with pytest.raises(codec.CanFrameError, match="DLC 5, expected 8"):
        codec.decode_reply(G1_5020, bytes(5))
    with pytest.raises(codec.CanFrameError, match="DLC 9, expected 8"):
        codec.decode_command(G1_5020, bytes(9))
    with pytest.raises(codec.CanFrameError, match="q_rad = nan"):
        codec.encode_command(G1_5020, codec.MitCommand(float("nan"), 0, 0, 0, 0))
