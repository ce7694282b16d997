"""Unitree LowCmd/LowState mapping, layout and CRC — no DDS, no robot.

The CRC is checked against vectors computed independently: the CRC-32/MPEG-2 check value,
zlib's CRC-32 (the reflected twin of MPEG-2, undone by bit reversal), and a bit-by-bit
transcription of Unitree's word-wise ``crc32_core``.
"""

from __future__ import annotations

import binascii
import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rbfm_sdk.hal import Fault, JointCommand
from rbfm_sdk.hal import unitree_mapping as um


def _reflect(x: int, bits: int) -> int:
    return int(f"{x:0{bits}b}"[::-1], 2)


def crc32_mpeg2_via_zlib(data: bytes) -> int:
    """MPEG-2 = the reflected ISO-HDLC CRC (zlib) run on bit-reversed bytes, output reversed
    and with zlib's final xor undone."""
    flipped = bytes(_reflect(b, 8) for b in data)
    return _reflect(binascii.crc32(flipped) ^ 0xFFFFFFFF, 32)


def unitree_crc32_core(words: list[int]) -> int:
    """Unitree's crc32_core, bit by bit: each 32-bit word MSB first."""
    crc, poly = 0xFFFFFFFF, 0x04C11DB7
    for data in words:
        for bit in range(31, -1, -1):
            top = crc & 0x80000000
            crc = (crc << 1) & 0xFFFFFFFF
            if top:
                crc ^= poly
            if data >> bit & 1:
                crc ^= poly
    return crc


def test_crc_check_value():
    assert um.crc32_mpeg2(b"123456789") == 0x0376E6E7
    assert crc32_mpeg2_via_zlib(b"123456789") == 0x0376E6E7


@settings(max_examples=100, deadline=None)
@given(st.binary(min_size=0, max_size=64))
def test_crc_agrees_with_zlib(data):
    assert um.crc32_mpeg2(data) == crc32_mpeg2_via_zlib(data)


def hand_built_lowcmd() -> um.LowCmd:
    msg = um.LowCmd(mode_pr=0, mode_machine=5)
    for i, m in enumerate(msg.motor_cmd[:29]):
        m.mode, m.q, m.dq, m.tau, m.kp, m.kd = 1, 0.01 * i, -0.5, 0.25, 40.0 + i, 1.5
    msg.reserve = [1, 2, 3, 4]
    return msg


def test_lowcmd_layout_is_the_1004_byte_c_struct():
    packed = um.pack_lowcmd(hand_built_lowcmd())
    assert len(packed) == 1004
    assert packed[:4] == bytes([0, 5, 0, 0])  # mode_pr, mode_machine, 2 pad
    slot = 4 + 28 * 7  # motor_cmd[7]: mode, 3 pad, q dq tau kp kd, reserve
    assert packed[slot:slot + 4] == bytes([1, 0, 0, 0])
    assert struct.unpack_from("<5fI", packed, slot + 4) == pytest.approx(
        (np.float32(0.07), -0.5, 0.25, 47.0, 1.5, 0))
    assert struct.unpack_from("<4I", packed, 4 + 28 * 35) == (1, 2, 3, 4)
    assert packed[4 + 28 * 29] == 0  # unused slots stay disabled


def test_lowcmd_crc_matches_unitree_crc32_core_on_a_hand_built_message():
    msg = hand_built_lowcmd()
    packed = um.pack_lowcmd(msg)
    words = list(struct.unpack("<251I", packed))
    expected = unitree_crc32_core(words[:250])  # every word but the crc itself
    assert um.lowcmd_crc(msg) == expected
    msg.crc = expected
    assert um.crc32_words(um.pack_lowcmd(msg)) == expected  # the crc word is not hashed
    words_be = struct.pack(">250I", *words[:250])
    assert crc32_mpeg2_via_zlib(words_be) == expected


def test_fill_lowcmd_enables_29_motors_copies_mode_machine_and_signs(robot):
    cmd = JointCommand.position(robot, robot.default_q)
    msg = um.fill_lowcmd(um.LowCmd(), cmd, mode_machine=5)
    assert (msg.mode_pr, msg.mode_machine) == (um.MODE_PR, 5)
    assert [m.mode for m in msg.motor_cmd] == [1] * 29 + [0] * 6
    for i in range(29):
        m = msg.motor_cmd[i]
        assert (m.q, m.dq, m.tau, m.kp, m.kd) == (robot.default_q[i], 0.0, 0.0, robot.kp[i],
                                                  robot.kd[i])
    assert all(m.kp == 0 and m.q == 0 for m in msg.motor_cmd[29:])
    words = list(struct.unpack("<251I", um.pack_lowcmd(msg)))
    assert msg.crc == unitree_crc32_core(words[:250])
    damp = um.fill_lowcmd(msg, JointCommand.damping(robot), mode_machine=6)
    assert damp.mode_machine == 6 and all(m.kp == 0 and m.kd == 8 for m in damp.motor_cmd[:29])
    assert damp.crc != words[250]


def test_lowstate_layout_and_crc():
    s = um.LowState(mode_machine=5, tick=1234)
    s.motor_state[3].q = 0.5
    s.wireless_remote[0] = 7
    packed = um.pack_lowstate(s)
    assert len(packed) == 2092
    head, imu, motor = 16, 56, 56
    assert struct.unpack_from("<f", packed, head + imu + 3 * motor + 4) == (0.5,)
    assert packed[head + imu + 35 * motor] == 7
    words = list(struct.unpack("<523I", packed))
    assert um.lowstate_crc(s) == unitree_crc32_core(words[:522])


def test_state_from_lowstate_maps_the_first_29_slots(robot):
    s = um.LowState(mode_machine=5)
    s.imu_state.quaternion = [0.0, 0.0, 0.0, 2.0]  # w, x, y, z; float32 on the wire, renormed
    s.imu_state.gyroscope = [0.1, 0.2, 0.3]
    for i, m in enumerate(s.motor_state):
        m.q, m.dq, m.tau_est, m.temperature = 0.01 * i, -0.1 * i, 2.0 * i, [30 + i, 60 - i]
    state = um.state_from_lowstate(s, robot, timestamp_s=12.5, faults=Fault.STALE)
    assert state.q_rad.shape == (29,) and state.q_rad[28] == pytest.approx(0.28)
    assert state.dq_rad_s[5] == pytest.approx(-0.5) and state.tau_est_nm[2] == 4.0
    assert state.motor_temp_c[0] == 60 and state.motor_temp_c[28] == 58
    np.testing.assert_allclose(state.imu_quat_wxyz, [0, 0, 0, 1])
    np.testing.assert_allclose(state.gyro_rad_s, [0.1, 0.2, 0.3])
    assert state.timestamp_s == 12.5 and state.faults == Fault.STALE and state.root is None


def _healthy_lowstate(robot) -> um.LowState:
    s = um.LowState(mode_machine=5)
    for i, m in enumerate(s.motor_state[:robot.n_joints]):
        m.q, m.temperature = float(robot.default_q[i]), [40, 41]
    return s


def test_a_motor_error_word_becomes_a_fault_flag_naming_the_joint(robot):
    s = _healthy_lowstate(robot)
    assert um.state_from_lowstate(s, robot, timestamp_s=0.0).faults == Fault.NONE
    s.motor_state[3].motorstate = 0x0000_0020  # left knee
    s.motor_state[30].motorstate = 0xFFFF  # an unused slot: not a joint of this robot
    state = um.state_from_lowstate(s, robot, timestamp_s=0.0, faults=Fault.STALE)
    assert state.faults == Fault.MOTOR_ERROR | Fault.STALE and state.fault_joints == (3,)
    assert um.motor_errors(s, robot.n_joints) == [(3, 0x20)]
    # bits outside the configured error mask are not errors
    masked = um.state_from_lowstate(s, robot, timestamp_s=0.0, error_mask=0x0F)
    assert masked.faults == Fault.NONE and masked.fault_joints == ()


def test_the_supervisor_damps_on_a_lowstate_motor_error_and_an_over_temperature(robot):
    from rbfm_sdk.runtime.safety import Mode, Supervisor

    def supervised(msg):
        events = []
        sup = Supervisor(robot, emit=lambda kind, tick, **f: events.append((kind, f)))
        state = um.state_from_lowstate(msg, robot, timestamp_s=1.0)
        sup.begin_tick(0)
        fresh = sup.check_state(state, 1.0)
        return fresh, sup.mode, [f["fault"] for kind, f in events if kind == "fault"], events

    s = _healthy_lowstate(robot)
    assert supervised(s)[:3] == (True, Mode.PASSIVE, [])
    s.motor_state[3].motorstate = 0x20
    assert supervised(s)[:3] == (False, Mode.DAMPING, ["fault_flags"])
    s = _healthy_lowstate(robot)
    s.motor_state[9].temperature = [70, 91]  # right knee, hotter sensor 91 > enter 90 °C
    fresh, mode, kinds, events = supervised(s)
    assert (fresh, mode, kinds) == (False, Mode.DAMPING, ["over_temperature"])
    assert "right_knee_joint 91.0 °C (limit 90.0 °C)" in events[0][1]["detail"]
