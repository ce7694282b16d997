"""MIT-mode ("Mini-Cheetah") CAN frames: command and reply pack/unpack, special frames.

Layout (bgkatz/motorcontrol ``can.c``; bit widths p 16, v 12, kp 12, kd 12, t 12; byte 0 first):

command, host → motor, arbitration id = motor id, DLC 8::

    p[15:8] p[7:0] v[11:4] v[3:0]|kp[11:8] kp[7:0] kd[11:4] kd[3:0]|t[11:8] t[7:0]

reply, motor → host, arbitration id = the bus's master id, DLC 8 — the CubeMars AK variant
(bgkatz's 6-byte reply plus temperature and error code)::

    id  p[15:8] p[7:0] v[11:4] v[3:0]|t[11:8] t[7:0] temp_c+40 error

Quantisation: ``x`` is clamped into ``[lo, hi]`` and mapped linearly onto ``0 .. 2**bits-1``.
We round to nearest where bgkatz truncates: the motor decodes the integer the same way either
way, and rounding halves the worst error to half a step, ``(hi-lo)/(2**bits-1)/2``.

Two forms of each codec: scalar (pure Python, one frame, used per frame by the motor bank) and
vectorised (numpy over all joints into a preallocated ``(n, 8)`` uint8 buffer, used by the
backend's tick). Tests check they agree.
"""

from __future__ import annotations

import enum
from typing import NamedTuple

import numpy as np

from rbfm_sdk.errors import HalError
from rbfm_sdk.hal.can_config import MitRanges

P_BITS, V_BITS, KP_BITS, KD_BITS, T_BITS = 16, 12, 12, 12, 12
TEMP_OFFSET_C = 40  # reply byte 6 = temperature in °C + 40 (decodes to -40 .. 215 °C)
SPECIAL_PREFIX = b"\xff" * 7


class Special(enum.IntEnum):
    """Special frames: bytes 0..6 = 0xFF, byte 7 = the code (bgkatz ``stm32f4xx_it.c``)."""

    ENABLE = 0xFC  # enter motor mode
    DISABLE = 0xFD  # exit motor mode
    ZERO = 0xFE  # set the current position as zero


class MotorErrorCode(enum.IntEnum):
    """Reply byte 7, CubeMars AK-series MIT-mode feedback (0 = healthy)."""

    NONE = 0
    MOTOR_OVER_TEMPERATURE = 1
    OVER_CURRENT = 2
    OVER_VOLTAGE = 3
    UNDER_VOLTAGE = 4
    ENCODER = 5
    MOSFET_OVER_TEMPERATURE = 6
    MOTOR_LOCKED = 7


OVER_TEMPERATURE_CODES = (MotorErrorCode.MOTOR_OVER_TEMPERATURE,
                          MotorErrorCode.MOSFET_OVER_TEMPERATURE)


class CanFrameError(HalError):
    """A frame could not be encoded or decoded (wrong DLC, unknown id, out of range)."""


class MitCommand(NamedTuple):
    q_rad: float
    dq_rad_s: float
    kp_nm_per_rad: float
    kd_nm_s_per_rad: float
    tau_ff_nm: float


class MitReply(NamedTuple):
    motor_id: int
    q_rad: float
    dq_rad_s: float
    tau_nm: float
    temp_c: int
    error: int


def step(lo: float, hi: float, bits: int) -> float:
    """One quantisation step of a ``bits``-wide field over ``[lo, hi]``."""
    return (hi - lo) / ((1 << bits) - 1)


def special_frame(code: Special) -> bytes:
    return SPECIAL_PREFIX + bytes([code])


def special_code(data: bytes | bytearray) -> Special | None:
    """The special code of ``data`` if it is a special frame, else None."""
    if len(data) == 8 and data[:7] == SPECIAL_PREFIX and data[7] in Special._value2member_map_:
        return Special(data[7])
    return None


# --------------------------------------------------------------------------- scalar


def to_uint(x: float, lo: float, hi: float, bits: int) -> int:
    span = (1 << bits) - 1
    x = min(max(x, lo), hi)
    return int(round((x - lo) * (span / (hi - lo))))


def to_float(u: int, lo: float, hi: float, bits: int) -> float:
    return u * ((hi - lo) / ((1 << bits) - 1)) + lo


def _pack(x: float, rng: tuple[float, float], bits: int) -> int:
    """:func:`to_uint` against one ``(min, max)`` range of :class:`MitRanges`."""
    return to_uint(x, rng[0], rng[1], bits)


def _unpack(u: int, rng: tuple[float, float], bits: int) -> float:
    """:func:`to_float` against one ``(min, max)`` range of :class:`MitRanges`."""
    return to_float(u, rng[0], rng[1], bits)


def encode_command(r: MitRanges, c: MitCommand) -> bytes:
    """One command frame's 8 data bytes; values are clamped into ``r`` first."""
    for name, value in zip(MitCommand._fields, c, strict=True):
        if value != value or value in (float("inf"), float("-inf")):
            raise CanFrameError(f"MIT command {name} = {value}: not a finite number")
    p = _pack(c.q_rad, r.position_rad, P_BITS)
    v = _pack(c.dq_rad_s, r.velocity_rad_s, V_BITS)
    kp = _pack(c.kp_nm_per_rad, r.kp_nm_per_rad, KP_BITS)
    kd = _pack(c.kd_nm_s_per_rad, r.kd_nm_s_per_rad, KD_BITS)
    t = _pack(c.tau_ff_nm, r.torque_nm, T_BITS)
    data = bytes([p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (kp >> 8), kp & 0xFF,
                  kd >> 4, ((kd & 0xF) << 4) | (t >> 8), t & 0xFF])
    if data[:7] == SPECIAL_PREFIX:
        raise CanFrameError("MIT command would read as a special frame (all fields at max)")
    return data


def decode_command(r: MitRanges, data: bytes | bytearray) -> MitCommand:
    if len(data) != 8:
        raise CanFrameError(f"MIT command: DLC {len(data)}, expected 8")
    p = (data[0] << 8) | data[1]
    v = (data[2] << 4) | (data[3] >> 4)
    kp = ((data[3] & 0xF) << 8) | data[4]
    kd = (data[5] << 4) | (data[6] >> 4)
    t = ((data[6] & 0xF) << 8) | data[7]
    return MitCommand(_unpack(p, r.position_rad, P_BITS), _unpack(v, r.velocity_rad_s, V_BITS),
                      _unpack(kp, r.kp_nm_per_rad, KP_BITS),
                      _unpack(kd, r.kd_nm_s_per_rad, KD_BITS), _unpack(t, r.torque_nm, T_BITS))


def encode_reply(r: MitRanges, reply: MitReply) -> bytes:
    """One reply frame (CubeMars 8-byte variant); q, dq, tau clamped into ``r``."""
    if not 0 <= reply.motor_id <= 0xFF or not 0 <= reply.error <= 0xFF:
        raise CanFrameError(f"MIT reply: motor id {reply.motor_id} / error {reply.error} "
                            "must fit a byte")
    p = _pack(reply.q_rad, r.position_rad, P_BITS)
    v = _pack(reply.dq_rad_s, r.velocity_rad_s, V_BITS)
    t = _pack(reply.tau_nm, r.torque_nm, T_BITS)
    temp = min(max(int(round(reply.temp_c)) + TEMP_OFFSET_C, 0), 255)
    return bytes([reply.motor_id, p >> 8, p & 0xFF, v >> 4, ((v & 0xF) << 4) | (t >> 8),
                  t & 0xFF, temp, reply.error])


def decode_reply(r: MitRanges, data: bytes | bytearray) -> MitReply:
    if len(data) != 8:
        raise CanFrameError(f"MIT reply: DLC {len(data)}, expected 8")
    p = (data[1] << 8) | data[2]
    v = (data[3] << 4) | (data[4] >> 4)
    t = ((data[4] & 0xF) << 8) | data[5]
    return MitReply(data[0], _unpack(p, r.position_rad, P_BITS),
                    _unpack(v, r.velocity_rad_s, V_BITS), _unpack(t, r.torque_nm, T_BITS),
                    data[6] - TEMP_OFFSET_C, data[7])


# --------------------------------------------------------------------------- vectorised


def to_uints(x: np.ndarray, rng: np.ndarray, bits: int) -> np.ndarray:
    """``x`` (n,) against ranges ``rng`` (n, 2) → int64 (n,), clamped and rounded."""
    lo, hi = rng[:, 0], rng[:, 1]
    scaled = (np.clip(x, lo, hi) - lo) * (((1 << bits) - 1) / (hi - lo))
    return np.rint(scaled).astype(np.int64)


def to_floats(u: np.ndarray, rng: np.ndarray, bits: int) -> np.ndarray:
    lo, hi = rng[:, 0], rng[:, 1]
    return u * ((hi - lo) / ((1 << bits) - 1)) + lo


class CommandEncoder:
    """Packs n commands per tick into a preallocated ``(n, 8)`` uint8 buffer; the five fields
    are quantised in one stacked pass (``rng`` from ``CanMap.range_arrays()``)."""

    KEYS = ("position_rad", "velocity_rad_s", "kp_nm_per_rad", "kd_nm_s_per_rad", "torque_nm")
    NAMES = ("q", "dq", "kp", "kd", "tau")

    def __init__(self, rng: dict[str, np.ndarray]) -> None:
        bits = np.array([P_BITS, V_BITS, KP_BITS, KD_BITS, T_BITS])[:, None]
        self.lo = np.stack([rng[k][:, 0] for k in self.KEYS])  # (5, n)
        self.hi = np.stack([rng[k][:, 1] for k in self.KEYS])
        self.scale = ((1 << bits) - 1) / (self.hi - self.lo)
        n = self.lo.shape[1]
        self._x = np.empty((5, n))
        self._u = np.empty((5, n), np.int64)

    def encode(self, q: np.ndarray, dq: np.ndarray, kp: np.ndarray, kd: np.ndarray,
               tau: np.ndarray, out: np.ndarray) -> None:
        x = self._x
        x[0], x[1], x[2], x[3], x[4] = q, dq, kp, kd, tau
        if not np.all(np.isfinite(x)):
            field, joint = np.argwhere(~np.isfinite(x))[0]
            raise CanFrameError(f"MIT command {self.NAMES[field]}: non-finite value at joint "
                                f"{joint}")
        np.clip(x, self.lo, self.hi, out=x)
        x -= self.lo
        x *= self.scale
        np.rint(x, out=x)
        u = self._u
        u[:] = x
        p, v, kpi, kdi, t = u
        out[:, 0], out[:, 1] = p >> 8, p & 0xFF
        out[:, 2], out[:, 3], out[:, 4] = v >> 4, ((v & 0xF) << 4) | (kpi >> 8), kpi & 0xFF
        out[:, 5], out[:, 6], out[:, 7] = kdi >> 4, ((kdi & 0xF) << 4) | (t >> 8), t & 0xFF
        if (p == 0xFFFF).any() and np.all(out[:, :7] == 0xFF, axis=1).any():
            raise CanFrameError("MIT command would read as a special frame (all fields at max)")


def encode_commands(rng: dict[str, np.ndarray], q: np.ndarray, dq: np.ndarray, kp: np.ndarray,
                    kd: np.ndarray, tau: np.ndarray, out: np.ndarray) -> None:
    """Pack n commands into ``out`` (n, 8) uint8 (one-off; a tick loop keeps a
    :class:`CommandEncoder`)."""
    CommandEncoder(rng).encode(q, dq, kp, kd, tau, out)


def decode_replies(rng: dict[str, np.ndarray], data: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Unpack n replies from ``data`` (n, 8) uint8 → q, dq, tau, temp_c, error (each (n,))."""
    d = data.astype(np.int64)
    p = (d[:, 1] << 8) | d[:, 2]
    v = (d[:, 3] << 4) | (d[:, 4] >> 4)
    t = ((d[:, 4] & 0xF) << 8) | d[:, 5]
    return (to_floats(p, rng["position_rad"], P_BITS), to_floats(v, rng["velocity_rad_s"], V_BITS),
            to_floats(t, rng["torque_nm"], T_BITS), (d[:, 6] - TEMP_OFFSET_C).astype(np.float64),
            d[:, 7])
