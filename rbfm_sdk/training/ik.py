"""Kinematics of the project's G1 model for the motion generators: FK, CoM, leg and hand IK.

One :class:`G1Kinematics` owns an ``MjModel`` (from :func:`rbfm_sdk.g1_model.build_model`)
and an ``MjData``; every solve writes the pose into that data, so calls are not thread-safe.
Poses are 36-dim frames (root pos, root quat wxyz, 29 joints SDK order), world z up.

Leg IK: damped least squares on both ankle-roll frames (6D each: position + flat
orientation with a given yaw) over the 12 leg joints, warm-started from the previous frame.
Hand IK: 3D position of a point on the wrist-yaw link over waist yaw/pitch + 4 arm joints,
regularised toward a posture.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig

FEET = ("left_ankle_roll_link", "right_ankle_roll_link")
HANDS = ("left_wrist_yaw_link", "right_wrist_yaw_link")
HAND_POINT_M = np.array([0.08, 0.0, 0.0])  # palm, in the wrist-yaw link frame
ANKLE_HEIGHT_M = 0.035  # ankle-roll origin above the floor with the sole flat (G1_FACTS §1.5)
LEG_JOINTS = np.arange(12)
ARM_JOINTS = {0: np.array([12, 14, 15, 16, 17, 18]), 1: np.array([12, 14, 22, 23, 24, 25])}


@dataclass(frozen=True, kw_only=True)
class IkResult:
    q: np.ndarray  # (29,) joints, SDK order
    err_m: float  # worst position error
    err_rad: float  # worst orientation error (legs only; 0 for hands)


class G1Kinematics:
    """FK / CoM / IK on the project's G1 MJCF."""

    def __init__(self, robot: RobotConfig) -> None:
        import mujoco

        from rbfm_sdk.g1_model import build_model

        self._mj = mujoco
        self.robot = robot
        self.model = build_model(robot)
        self.data = mujoco.MjData(self.model)
        self.q_min = np.array(robot.q_min)
        self.q_max = np.array(robot.q_max)
        self._foot_ids = [self.model.body(n).id for n in FEET]
        self._hand_ids = [self.model.body(n).id for n in HANDS]
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))

    # ------------------------------------------------------------------ forward

    def set_frame(self, frame: np.ndarray) -> None:
        self.data.qpos[:] = frame
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_comPos(self.model, self.data)  # cdof: needed by the Jacobians

    def foot_pose(self, side: int) -> tuple[np.ndarray, np.ndarray]:
        b = self._foot_ids[side]
        return self.data.xpos[b].copy(), self.data.xquat[b].copy()

    def hand_pos(self, side: int) -> np.ndarray:
        b = self._hand_ids[side]
        return self.data.xpos[b] + self.data.xmat[b].reshape(3, 3) @ HAND_POINT_M

    def com(self) -> np.ndarray:
        return self.data.subtree_com[1].copy()

    def sole_points_w(self) -> np.ndarray:
        """World positions ``(2, 4, 3)`` of the sole sphere centres of (left, right)."""
        out = np.zeros((2, 4, 3))
        for side, prefix in enumerate(("left", "right")):
            for k in range(4):
                out[side, k] = self.data.geom(f"{prefix}_sole_{k}").xpos
        return out

    # ------------------------------------------------------------------ inverse

    def solve_legs(self, root_pos: np.ndarray, root_quat: np.ndarray, q0: np.ndarray,
                   foot_pos: np.ndarray, foot_yaw: np.ndarray, iters: int = 6) -> IkResult:
        """Leg joints putting the ankle frames at ``foot_pos`` ``(2, 3)`` with flat soles
        and yaw ``foot_yaw`` ``(2,)``; other joints are kept from ``q0``."""
        q = np.array(q0, dtype=np.float64)
        target_q = math3d.from_yaw(foot_yaw)
        frame = np.concatenate([root_pos, root_quat, q])
        err_p = err_r = 0.0
        for _ in range(iters):
            frame[7:] = q
            self.set_frame(frame)
            rows, jac = [], []
            err_p = err_r = 0.0
            for side in (0, 1):
                p, quat = self.foot_pose(side)
                dp = foot_pos[side] - p
                dq = math3d.mul(target_q[side], math3d.conj(quat))
                dr = 2.0 * np.sign(dq[0] if dq[0] != 0 else 1.0) * dq[1:]
                err_p, err_r = max(err_p, np.linalg.norm(dp)), max(err_r, np.linalg.norm(dr))
                self._mj.mj_jacBody(self.model, self.data, self._jacp, self._jacr,
                                    self._foot_ids[side])
                cols = 6 + 6 * side + np.arange(6)
                block = np.zeros((6, 12))
                block[:3, 6 * side:6 * side + 6] = self._jacp[:, cols]
                block[3:, 6 * side:6 * side + 6] = self._jacr[:, cols]
                rows.append(np.concatenate([dp, dr]))
                jac.append(block)
            if err_p < 1e-4 and err_r < 1e-3:
                break
            j = np.concatenate(jac)
            e = np.concatenate(rows)
            dq_legs = np.linalg.solve(j.T @ j + 1e-5 * np.eye(12), j.T @ e)
            q[LEG_JOINTS] = np.clip(q[LEG_JOINTS] + dq_legs, self.q_min[:12], self.q_max[:12])
        return IkResult(q=q, err_m=float(err_p), err_rad=float(err_r))

    def solve_hand(self, frame: np.ndarray, side: int, target_w: np.ndarray,
                   posture: np.ndarray, iters: int = 8, reg: float = 0.02,
                   joints: np.ndarray | None = None) -> IkResult:
        """Joints of ``frame`` moving hand ``side`` (0 left, 1 right) toward ``target_w``:
        the waist and that arm (:data:`ARM_JOINTS`), or only ``joints``."""
        cols_q = ARM_JOINTS[side] if joints is None else joints
        f = np.array(frame, dtype=np.float64)
        err = 0.0
        for _ in range(iters):
            self.set_frame(f)
            e = target_w - self.hand_pos(side)
            err = float(np.linalg.norm(e))
            if err < 1e-3:
                break
            self._mj.mj_jac(self.model, self.data, self._jacp, self._jacr,
                            self.hand_pos(side), self._hand_ids[side])
            j = self._jacp[:, 6 + cols_q]
            pull = reg * (posture[cols_q] - f[7 + cols_q])
            h = j.T @ j + reg * np.eye(cols_q.size)
            step = np.linalg.solve(h, j.T @ e + reg * pull)
            f[7 + cols_q] = np.clip(f[7 + cols_q] + step, self.q_min[cols_q], self.q_max[cols_q])
        return IkResult(q=f[7:].copy(), err_m=err, err_rad=0.0)
