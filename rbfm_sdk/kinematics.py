"""Forward kinematics of the project's G1 model: feet, hand points, centre of mass, soles.

One :class:`G1ForwardKinematics` owns an ``MjModel`` (from :func:`rbfm_sdk.g1_model.build_model`)
and an ``MjData``; :meth:`~G1ForwardKinematics.set_frame` writes a pose into that data, so an
instance is not thread-safe. Poses are 36-dim frames (root pos, root quat wxyz, 29 joints SDK
order), world z up.

The runtime uses it to score reaching (:mod:`rbfm_sdk.runtime.reach_score`); the motion
generators' inverse kinematics (:class:`rbfm_sdk.training.ik.G1Kinematics`) build on it.
"""

from __future__ import annotations

import numpy as np

from rbfm_sdk.config import RobotConfig

FEET = ("left_ankle_roll_link", "right_ankle_roll_link")
HANDS = ("left_wrist_yaw_link", "right_wrist_yaw_link")
HAND_POINT_M = np.array([0.08, 0.0, 0.0])  # palm, in the wrist-yaw link frame


class G1ForwardKinematics:
    """FK / CoM on the project's G1 MJCF."""

    def __init__(self, robot: RobotConfig) -> None:
        import mujoco

        from rbfm_sdk.g1_model import build_model

        self._mj = mujoco
        self.robot = robot
        self.model = build_model(robot)
        self.data = mujoco.MjData(self.model)
        self._foot_ids = [self.model.body(n).id for n in FEET]
        self._hand_ids = [self.model.body(n).id for n in HANDS]

    def set_frame(self, frame: np.ndarray) -> None:
        self.data.qpos[:] = frame
        self._mj.mj_kinematics(self.model, self.data)
        self._mj.mj_comPos(self.model, self.data)  # subtree CoM; cdof for the Jacobians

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
