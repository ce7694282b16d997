"""Unitree HG (G1) LowCmd / LowState: the mapping to and from the HAL values, the packed
layout and the CRC-32 — pure Python, testable without DDS or a robot.

IDL (``unitree_hg::msg::dds_``)::

    LowCmd_   { uint8 mode_pr; uint8 mode_machine; MotorCmd_ motor_cmd[35]; uint32 reserve[4];
                uint32 crc; }
    MotorCmd_ { uint8 mode; float32 q, dq, tau, kp, kd; uint32 reserve; }
    LowState_ { uint32 version[2]; uint8 mode_pr; uint8 mode_machine; uint32 tick;
                IMUState_ imu_state; MotorState_ motor_state[35]; uint8 wireless_remote[40];
                uint32 reserve[4]; uint32 crc; }
    IMUState_ { float32 quaternion[4] (w, x, y, z); float32 gyroscope[3], accelerometer[3],
                rpy[3]; int16 temperature; }
    MotorState_ { uint8 mode; float32 q, dq, ddq, tau_est; int16 temperature[2]; float32 vol;
                  uint32 sensor[2]; uint32 motorstate; uint32 reserve[4]; }

Semantics: the first 29 of the 35 motor slots are the G1's joints in SDK order; ``mode = 1``
enables a motor (0 disables); the motor applies ``tau + kp(q − q_meas) + kd(dq − dq_meas)``;
``mode_machine`` is read from LowState and copied into every LowCmd; ``mode_pr`` 0 (PR) is the
serial pitch/roll joint space this SDK's joint table describes (1 = raw A/B ankle/waist motors).

CRC: ``crc32_core`` of the message as packed little-endian C structs (LowCmd ``<2B2x`` +
``B3x5fI`` × 35 + ``5I`` = 1004 bytes) over every 32-bit word but the last (the crc itself),
each word MSB first — CRC-32/MPEG-2 (poly 0x04C11DB7, init 0xFFFFFFFF, no reflection, no final
xor) of the words written big-endian.

The functions take any object with the IDL's attribute names: the plain mirrors below (tests,
tools) or the DDS types of :mod:`rbfm_sdk.hal.unitree_backend`.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState

NUM_MOTOR_SLOTS = 35
MODE_ENABLE, MODE_DISABLE = 1, 0
MODE_PR, MODE_AB = 0, 1

LOWCMD_LAYOUT = struct.Struct("<2B2x" + "B3x5fI" * NUM_MOTOR_SLOTS + "5I")
LOWSTATE_LAYOUT = struct.Struct("<2I2B2xI" + "13fh2x" + "B3x4f2hf7I" * NUM_MOTOR_SLOTS + "40B5I")
assert LOWCMD_LAYOUT.size == 1004 and LOWSTATE_LAYOUT.size == 2092


# --------------------------------------------------------------------------- CRC


def _crc_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte << 24
        for _ in range(8):
            crc = ((crc << 1) ^ 0x04C11DB7) if crc & 0x80000000 else crc << 1
        table.append(crc & 0xFFFFFFFF)
    return tuple(table)


_TABLE = _crc_table()


def crc32_mpeg2(data: bytes) -> int:
    """CRC-32/MPEG-2 of ``data`` (check value of b"123456789": 0x0376E6E7)."""
    crc = 0xFFFFFFFF
    for b in data:
        crc = ((crc << 8) & 0xFFFFFFFF) ^ _TABLE[(crc >> 24) ^ b]
    return crc


def crc32_words(packed: bytes) -> int:
    """Unitree's ``crc32_core`` over the little-endian words of ``packed`` except the last."""
    n = len(packed) // 4 - 1
    words = struct.unpack_from(f"<{n}I", packed)
    return crc32_mpeg2(struct.pack(f">{n}I", *words))


# --------------------------------------------------------------------------- plain mirrors


@dataclass
class MotorCmd:
    mode: int = 0
    q: float = 0.0
    dq: float = 0.0
    tau: float = 0.0
    kp: float = 0.0
    kd: float = 0.0
    reserve: int = 0


@dataclass
class LowCmd:
    mode_pr: int = MODE_PR
    mode_machine: int = 0
    motor_cmd: list[MotorCmd] = field(
        default_factory=lambda: [MotorCmd() for _ in range(NUM_MOTOR_SLOTS)])
    reserve: list[int] = field(default_factory=lambda: [0] * 4)
    crc: int = 0


@dataclass
class IMUState:
    quaternion: list[float] = field(default_factory=lambda: [1.0, 0.0, 0.0, 0.0])
    gyroscope: list[float] = field(default_factory=lambda: [0.0] * 3)
    accelerometer: list[float] = field(default_factory=lambda: [0.0, 0.0, 9.81])
    rpy: list[float] = field(default_factory=lambda: [0.0] * 3)
    temperature: int = 0


@dataclass
class MotorState:
    mode: int = 0
    q: float = 0.0
    dq: float = 0.0
    ddq: float = 0.0
    tau_est: float = 0.0
    temperature: list[int] = field(default_factory=lambda: [0, 0])
    vol: float = 0.0
    sensor: list[int] = field(default_factory=lambda: [0, 0])
    motorstate: int = 0
    reserve: list[int] = field(default_factory=lambda: [0] * 4)


@dataclass
class LowState:
    version: list[int] = field(default_factory=lambda: [0, 0])
    mode_pr: int = MODE_PR
    mode_machine: int = 0
    tick: int = 0
    imu_state: IMUState = field(default_factory=IMUState)
    motor_state: list[MotorState] = field(
        default_factory=lambda: [MotorState() for _ in range(NUM_MOTOR_SLOTS)])
    wireless_remote: list[int] = field(default_factory=lambda: [0] * 40)
    reserve: list[int] = field(default_factory=lambda: [0] * 4)
    crc: int = 0


# --------------------------------------------------------------------------- packing


def pack_lowcmd(msg: Any) -> bytes:
    """The 1004-byte little-endian C layout the CRC is computed over."""
    values: list[Any] = [msg.mode_pr, msg.mode_machine]
    for m in msg.motor_cmd:
        values += [m.mode, m.q, m.dq, m.tau, m.kp, m.kd, m.reserve]
    return LOWCMD_LAYOUT.pack(*values, *msg.reserve, msg.crc)


def pack_lowstate(msg: Any) -> bytes:
    """The 2092-byte little-endian C layout of LowState_."""
    imu = msg.imu_state
    values: list[Any] = [*msg.version, msg.mode_pr, msg.mode_machine, msg.tick,
                         *imu.quaternion, *imu.gyroscope, *imu.accelerometer, *imu.rpy,
                         imu.temperature]
    for m in msg.motor_state:
        values += [m.mode, m.q, m.dq, m.ddq, m.tau_est, *m.temperature, m.vol, *m.sensor,
                   m.motorstate, *m.reserve]
    return LOWSTATE_LAYOUT.pack(*values, *msg.wireless_remote, *msg.reserve, msg.crc)


def lowcmd_crc(msg: Any) -> int:
    return crc32_words(pack_lowcmd(msg))


def lowstate_crc(msg: Any) -> int:
    return crc32_words(pack_lowstate(msg))


# --------------------------------------------------------------------------- mapping


def fill_lowcmd(msg: Any, command: JointCommand, *, mode_machine: int,
                mode_pr: int = MODE_PR) -> Any:
    """Write ``command`` (validated, SDK order) into LowCmd ``msg``: the first n slots enabled
    (``mode = 1``), the unused slots disabled and zeroed; ``mode_machine`` as read from
    LowState; the CRC last. Returns ``msg``."""
    n = len(command.q_rad)
    if n > NUM_MOTOR_SLOTS:
        raise ValueError(f"LowCmd has {NUM_MOTOR_SLOTS} motor slots; the command has {n}")
    msg.mode_pr, msg.mode_machine = mode_pr, mode_machine
    fields = (command.q_rad, command.dq_rad_s, command.tau_ff_nm, command.kp_nm_per_rad,
              command.kd_nm_s_per_rad)
    rows = np.stack(fields, axis=1).tolist()  # (n, 5) python floats
    for i, m in enumerate(msg.motor_cmd):
        if i < n:
            m.mode = MODE_ENABLE
            m.q, m.dq, m.tau, m.kp, m.kd = rows[i]
        else:
            m.mode, m.q, m.dq, m.tau, m.kp, m.kd = MODE_DISABLE, 0.0, 0.0, 0.0, 0.0, 0.0
    msg.crc = lowcmd_crc(msg)
    return msg


def motor_errors(msg: Any, n: int, *, error_mask: int = 0xFFFFFFFF) -> list[tuple[int, int]]:
    """``(slot, motorstate)`` of each of the first ``n`` motors of LowState ``msg`` whose
    ``motorstate`` word has a bit of ``error_mask`` set (0 is a healthy motor)."""
    return [(i, int(m.motorstate)) for i, m in enumerate(msg.motor_state[:n])
            if int(m.motorstate) & error_mask]


def state_from_lowstate(msg: Any, robot: RobotConfig, *, timestamp_s: float,
                        faults: Fault = Fault.NONE,
                        error_mask: int = 0xFFFFFFFF) -> RobotState:
    """LowState ``msg`` → :class:`RobotState` (the first n motor slots; temperature is the
    hotter of the motor's two sensors; the IMU quaternion is already w, x, y, z). A motor
    whose ``motorstate`` has a bit of ``error_mask`` set is flagged MOTOR_ERROR and named in
    ``fault_joints`` (:func:`motor_errors`); temperatures are judged by the safety supervisor
    against ``safety.motor_temp_enter_c``, as for every backend."""
    n = robot.n_joints
    motors = msg.motor_state[:n]
    errors = motor_errors(msg, n, error_mask=error_mask)
    if errors:
        faults |= Fault.MOTOR_ERROR
    imu = msg.imu_state
    quat = np.array(imu.quaternion, dtype=np.float64)
    norm = float(np.linalg.norm(quat))
    if norm > 0:
        quat /= norm  # float32 on the wire
    return RobotState(
        timestamp_s=timestamp_s,
        q_rad=np.array([m.q for m in motors], dtype=np.float64),
        dq_rad_s=np.array([m.dq for m in motors], dtype=np.float64),
        tau_est_nm=np.array([m.tau_est for m in motors], dtype=np.float64),
        imu_quat_wxyz=quat,
        gyro_rad_s=np.array(imu.gyroscope, dtype=np.float64),
        accel_m_s2=np.array(imu.accelerometer, dtype=np.float64),
        motor_temp_c=np.array([max(m.temperature) for m in motors], dtype=np.float64),
        faults=faults,
        fault_joints=tuple(i for i, _ in errors),
    )
