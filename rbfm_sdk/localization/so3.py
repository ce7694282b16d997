"""Rotation-vector maps and rigid transforms (quaternions **w, x, y, z**, as in
:mod:`rbfm_sdk.math3d`). Single poses only: ``(3,)`` positions, ``(4,)`` quaternions.

The per-sample path (4 samples per 50 Hz tick) uses the scalar :func:`qmul` / :func:`qrot`
here: :mod:`rbfm_sdk.math3d` broadcasts over batches and costs ~10× more per single pose.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a ⊗ b`` of two (4,) quaternions."""
    aw, ax, ay, az = (float(v) for v in a)
    bw, bx, by, bz = (float(v) for v in b)
    return np.array([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ])


def qconj(q: np.ndarray) -> np.ndarray:
    return np.array([q[0], -q[1], -q[2], -q[3]], dtype=np.float64)


def qnormalize(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    n = float(np.sqrt(q @ q))
    if n < 1e-12:
        raise ValueError("cannot normalise a zero quaternion")
    return q / n


def qrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Rotate a (3,) vector by a unit (4,) quaternion."""
    w, x, y, z = (float(c) for c in q)
    vx, vy, vz = (float(c) for c in v)
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)
    return np.array([vx + w * tx + y * tz - z * ty,
                     vy + w * ty + z * tx - x * tz,
                     vz + w * tz + x * ty - y * tx])


def quat_exp(rotvec: np.ndarray) -> np.ndarray:
    """Unit quaternion of the rotation vector ``rotvec`` (axis × angle, rad), ``(4,)``."""
    rotvec = np.asarray(rotvec, dtype=np.float64)
    angle = float(np.linalg.norm(rotvec))
    if angle < 1e-12:
        q = np.array([1.0, *(0.5 * rotvec)])
        return q / np.linalg.norm(q)
    half = 0.5 * angle
    return np.array([np.cos(half), *(np.sin(half) / angle * rotvec)])


def quat_log(q: np.ndarray) -> np.ndarray:
    """Rotation vector ``(3,)`` of unit quaternion ``q`` along the shorter arc (|angle| ≤ π)."""
    q = np.asarray(q, dtype=np.float64)
    if q[0] < 0.0:
        q = -q
    s = float(np.linalg.norm(q[1:]))
    if s < 1e-12:
        return 2.0 * q[1:]
    angle = 2.0 * np.arctan2(s, q[0])
    return angle / s * q[1:]


def quat_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (rad) of the rotation taking ``b`` to ``a``."""
    return float(np.linalg.norm(quat_log(qmul(a, qconj(b)))))


@dataclass(frozen=True, kw_only=True)
class Transform:
    """Rigid transform ``T_a_b`` (pose of frame b in frame a): ``p_a = R·p_b + pos_m``."""

    pos_m: np.ndarray  # (3,)
    quat_wxyz: np.ndarray  # (4,)

    @staticmethod
    def identity() -> Transform:
        return Transform(pos_m=np.zeros(3), quat_wxyz=np.array([1.0, 0.0, 0.0, 0.0]))

    @staticmethod
    def of(pos_m: object, quat_wxyz: object) -> Transform:
        return Transform(
            pos_m=np.asarray(pos_m, dtype=np.float64).reshape(3),
            quat_wxyz=qnormalize(np.asarray(quat_wxyz, dtype=np.float64).reshape(4)),
        )

    def __matmul__(self, other: Transform) -> Transform:
        """``T_a_b @ T_b_c = T_a_c``."""
        return Transform(
            pos_m=self.pos_m + qrot(self.quat_wxyz, other.pos_m),
            quat_wxyz=qnormalize(qmul(self.quat_wxyz, other.quat_wxyz)),
        )

    def inverse(self) -> Transform:
        q_inv = qconj(self.quat_wxyz)
        return Transform(pos_m=-qrot(q_inv, self.pos_m), quat_wxyz=q_inv)

    def apply(self, p: np.ndarray) -> np.ndarray:
        """Map point(s) ``(..., 3)`` from frame b into frame a."""
        return math3d.rotate(self.quat_wxyz, p) + self.pos_m

    def rotate(self, v: np.ndarray) -> np.ndarray:
        """Map free vector(s) ``(..., 3)`` (velocities) from frame b into frame a."""
        return math3d.rotate(self.quat_wxyz, v)
