"""Observation terms read from the reference window, for reference-driven (tracking) policies.

The control loop hands every tracker the reference frames at its ``goal_offsets`` (ticks
ahead of now, 36-dim world-frame frames: root position, root quaternion wxyz, 29 joints in
SDK order). A tracking policy reads its command from one of them, ``ahead_ticks`` ahead (a
policy trained on a reference published ahead of the state, as TWIST2's 0.02 s, wants that
frame), and the velocities by central differences of the frames one tick either side of it
(one-sided when it is the current frame). :class:`ReferenceTerms` keeps those values,
recomputed once per tick by :meth:`ReferenceTerms.update`.

Frames and conventions: linear and angular velocities are expressed in the reference root's
own frame (its full orientation, not only its heading); roll and pitch are the Z-Y-X Euler
angles of the root quaternion (as :func:`roll_pitch` says); the angular velocity is the
rotation vector of ``q(k+1) q(k-1)^-1`` over the span, rotated into the root frame.
"""

from __future__ import annotations

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.motion import FPS, JOINTS, ROOT_POS, ROOT_QUAT


def roll_pitch(q_wxyz: np.ndarray, out: np.ndarray) -> np.ndarray:
    """Roll and pitch (rad) of a wxyz quaternion into ``out`` (2,): the Z-Y-X (yaw, pitch,
    roll) Euler angles, pitch clipped to ±π/2 where the quaternion is not quite unit."""
    w, x, y, z = (float(v) for v in q_wxyz)
    out[0] = np.arctan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    out[1] = np.arcsin(min(1.0, max(-1.0, 2.0 * (w * y - z * x))))
    return out


def rotation_vector(q_wxyz: np.ndarray) -> np.ndarray:
    """The rotation vector (axis × angle, rad) of a unit wxyz quaternion, the short way."""
    w, v = float(q_wxyz[0]), np.asarray(q_wxyz[1:4], dtype=np.float64)
    if w < 0.0:
        w, v = -w, -v
    s = float(np.linalg.norm(v))
    if s < 1e-9:
        return 2.0 * v
    return v * (2.0 * np.arctan2(s, w) / s)


def anchor_ori_6d(q_robot_wxyz: np.ndarray, q_ref_wxyz: np.ndarray, out: np.ndarray) -> None:
    """The reference orientation in the robot's frame, ``R(q_robot^-1 q_ref)``, as the first
    two columns of its rotation matrix row by row (``[m00, m01, m10, m11, m20, m21]``)."""
    m = math3d.to_matrix(math3d.mul(math3d.conj(q_robot_wxyz), q_ref_wxyz))
    out[:] = m[:, :2].reshape(6)


def window_offsets(ahead_ticks: int) -> tuple[int, int, int]:
    """The goal offsets a policy reading the frame ``ahead_ticks`` ahead needs: the tick
    before it (the frame itself at 0), it, and the tick after it."""
    return max(ahead_ticks - 1, 0), ahead_ticks, ahead_ticks + 1


class ReferenceTerms:
    """The reference-derived values of one tick (see the module docstring). ``joint_idx``:
    the policy's joints as SDK indices (``ref_dof_pos`` / ``ref_dof_vel`` are in policy
    order). Arrays are preallocated and overwritten by :meth:`update`."""

    def __init__(self, ahead_ticks: int, joint_idx: np.ndarray, dt_s: float = 1.0 / FPS) -> None:
        self.ahead_ticks = int(ahead_ticks)
        self.offsets = window_offsets(self.ahead_ticks)
        lo, _, hi = self.offsets
        self._span_s = (hi - lo) * dt_s
        self._idx = np.asarray(joint_idx)
        n = len(self._idx)
        self.quat_wxyz = np.array([1.0, 0.0, 0.0, 0.0])
        self.lin_vel_b = np.zeros(3)  # m/s, reference root frame
        self.ang_vel_b = np.zeros(3)  # rad/s, reference root frame
        self.height = np.zeros(1)  # m
        self.roll_pitch = np.zeros(2)  # rad
        self.dof_pos = np.zeros(n)  # rad, policy order
        self.dof_vel = np.zeros(n)  # rad/s, policy order

    def update(self, goals_w: np.ndarray) -> None:
        """Recompute from this tick's window ``goals_w`` ``(3, 36)`` at :attr:`offsets`."""
        before, frame, after = goals_w[0], goals_w[1], goals_w[2]
        q = frame[ROOT_QUAT]
        self.quat_wxyz[:] = q / np.linalg.norm(q)
        q_inv = math3d.conj(self.quat_wxyz)
        v_w = (after[ROOT_POS] - before[ROOT_POS]) / self._span_s
        self.lin_vel_b[:] = math3d.rotate(q_inv, v_w)
        dq_w = math3d.mul(after[ROOT_QUAT], math3d.conj(before[ROOT_QUAT]))
        w_w = rotation_vector(dq_w / np.linalg.norm(dq_w)) / self._span_s
        self.ang_vel_b[:] = math3d.rotate(q_inv, w_w)
        self.height[0] = frame[2]
        roll_pitch(self.quat_wxyz, self.roll_pitch)
        joints = frame[JOINTS]
        self.dof_pos[:] = joints[self._idx]
        self.dof_vel[:] = (after[JOINTS][self._idx] - before[JOINTS][self._idx]) / self._span_s
