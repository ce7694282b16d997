"""Quaternion and planar-frame helpers. Quaternions are **w, x, y, z** (as MuJoCo), unit norm.

All functions broadcast over leading axes: ``q`` is ``(..., 4)``, ``v`` is ``(..., 3)``.
Conversion to other conventions (xyzw files) happens only at I/O edges via
:func:`xyzw_to_wxyz` / :func:`wxyz_to_xyzw`.
"""

from __future__ import annotations

import mujoco
import numpy as np

FloatArray = np.ndarray
ScalarOrArray = FloatArray | float
"""An angle or interpolation parameter: a plain float or an array broadcasting over leading axes."""


def normalize(q: FloatArray) -> FloatArray:
    """Unit quaternion(s); raises on zero norm."""
    q = np.asarray(q, dtype=np.float64)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    if np.any(n < 1e-12):
        raise ValueError("cannot normalise a zero quaternion")
    return q / n


def conj(q: FloatArray) -> FloatArray:
    """Conjugate (the inverse of a unit quaternion)."""
    q = np.asarray(q, dtype=np.float64)
    return q * np.array([1.0, -1.0, -1.0, -1.0])


def mul(a: FloatArray, b: FloatArray) -> FloatArray:
    """Hamilton product ``a ⊗ b`` (apply ``b`` first, then ``a``)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = _components(a)
    bw, bx, by, bz = _components(b)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def _components(q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """``w, x, y, z`` of quaternion(s) ``q`` (views; ``np.moveaxis`` cost ~90 µs a call here)."""
    return q[..., 0], q[..., 1], q[..., 2], q[..., 3]


def rotate(q: FloatArray, v: FloatArray) -> FloatArray:
    """Rotate vector(s) ``v`` by unit quaternion(s) ``q``. One vector by one quaternion (the
    control tick's case: gravity and velocity into the body frame) goes through MuJoCo's
    ``mju_rotVecQuat`` (6 µs here, against 170 µs for two ``np.cross`` calls)."""
    q = np.asarray(q, dtype=np.float64)
    v = np.asarray(v, dtype=np.float64)
    if q.shape == (4,) and v.shape == (3,):
        out = np.empty(3)
        mujoco.mju_rotVecQuat(out, v, q)
        return out
    w = q[..., :1]
    u = q[..., 1:]
    t = 2.0 * _cross(u, v)
    return v + w * t + _cross(u, t)


def _cross(a: FloatArray, b: FloatArray) -> FloatArray:
    """``np.cross`` over the last axis, written out (np.cross spends ~80 µs a call in axis
    bookkeeping here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)


def from_axis_angle(axis: FloatArray, angle_rad: ScalarOrArray) -> FloatArray:
    axis = np.asarray(axis, dtype=np.float64)
    axis = axis / np.linalg.norm(axis, axis=-1, keepdims=True)
    half = 0.5 * np.asarray(angle_rad, dtype=np.float64)[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def from_yaw(yaw_rad: ScalarOrArray) -> FloatArray:
    """Rotation about world z by ``yaw_rad``."""
    half = 0.5 * np.asarray(yaw_rad, dtype=np.float64)
    z = np.zeros_like(half)
    return np.stack([np.cos(half), z, z, np.sin(half)], axis=-1)


def yaw(q: FloatArray) -> FloatArray:
    """Heading angle (rad) of the body x axis projected on the world xy plane."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = _components(q)
    return np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def wrap_angle(a: ScalarOrArray) -> FloatArray:
    """Angles (rad) wrapped into [−π, π)."""
    return (np.asarray(a, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


def tilt(q: FloatArray) -> FloatArray:
    """Angle (rad) between the body z axis and world z (0 upright, π upside down)."""
    q = np.asarray(q, dtype=np.float64)
    w, x, y, z = _components(q)
    cos_tilt = 1.0 - 2.0 * (x * x + y * y)
    return np.arccos(np.clip(cos_tilt, -1.0, 1.0))


def to_matrix(q: FloatArray) -> FloatArray:
    """Rotation matrix/matrices ``(..., 3, 3)``."""
    q = normalize(q)
    w, x, y, z = _components(q)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def slerp(a: FloatArray, b: FloatArray, t: ScalarOrArray) -> FloatArray:
    """Spherical interpolation from ``a`` (t=0) to ``b`` (t=1) along the shorter arc."""
    a = normalize(a)
    b = normalize(b)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(a * b, axis=-1, keepdims=True)
    b = np.where(dot < 0.0, -b, b)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin_theta = np.sin(theta)
    near = sin_theta < 1e-6
    safe = np.where(near, 1.0, sin_theta)
    wa = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(near, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def weighted_mean(quats: FloatArray, weights: FloatArray) -> FloatArray:
    """Weighted mean of quaternions ``(N, 4)``: sign-aligned to the first, summed, normalised.

    Accurate for the nearby orientations that overlapping plan chunks produce.
    """
    quats = np.asarray(quats, dtype=np.float64)
    weights = np.asarray(weights, dtype=np.float64)
    signs = np.where(quats @ quats[0] < 0.0, -1.0, 1.0)
    return normalize(np.sum((weights * signs)[:, None] * quats, axis=0))


def xyzw_to_wxyz(q: FloatArray) -> FloatArray:
    q = np.asarray(q)
    return np.concatenate([q[..., 3:4], q[..., :3]], axis=-1)


def wxyz_to_xyzw(q: FloatArray) -> FloatArray:
    q = np.asarray(q)
    return np.concatenate([q[..., 1:4], q[..., :1]], axis=-1)


# ----------------------------------------------------------------- planar (heading) frames


def heading_frame(root_pos_w: FloatArray, root_quat_w: FloatArray) -> tuple[FloatArray, float]:
    """The robot's heading frame: origin at the root's xy (z = 0), rotated by its yaw.

    Returns ``(origin_w (3,), yaw_rad)``. This is the frame the planner sees at each
    replan (the paper's ego-centric reset, §3 "Zero-Shot Dynamic Target Reaching").
    """
    origin = np.array([root_pos_w[0], root_pos_w[1], 0.0])
    return origin, float(yaw(root_quat_w))


def frames_to_heading(frames_w: FloatArray, origin_w: FloatArray, yaw_rad: float) -> FloatArray:
    """Move 36-dim motion frames ``(T, 36)`` from the world into a heading frame."""
    q_inv = from_yaw(-yaw_rad)
    out = np.array(frames_w, dtype=np.float64, copy=True)
    out[..., 0:3] = rotate(q_inv, out[..., 0:3] - origin_w)
    out[..., 3:7] = mul(q_inv, out[..., 3:7])
    return out


def frames_from_heading(frames_h: FloatArray, origin_w: FloatArray, yaw_rad: float) -> FloatArray:
    """Inverse of :func:`frames_to_heading`."""
    q = from_yaw(yaw_rad)
    out = np.array(frames_h, dtype=np.float64, copy=True)
    out[..., 0:3] = rotate(q, out[..., 0:3]) + origin_w
    out[..., 3:7] = mul(q, out[..., 3:7])
    return out


def point_to_heading(p_w: FloatArray, origin_w: FloatArray, yaw_rad: float) -> FloatArray:
    """Move point(s) ``(..., 3)`` from the world into a heading frame."""
    return rotate(from_yaw(-yaw_rad), np.asarray(p_w, dtype=np.float64) - origin_w)


def point_from_heading(p_h: FloatArray, origin_w: FloatArray, yaw_rad: float) -> FloatArray:
    """Inverse of :func:`point_to_heading`."""
    return rotate(from_yaw(yaw_rad), np.asarray(p_h, dtype=np.float64)) + origin_w
