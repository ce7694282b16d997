"""Forward kinematics of the project's G1 model: feet, hand points, centre of mass, soles.

One :class:`G1ForwardKinematics` owns an ``MjModel`` (from :func:`rbfm_sdk.g1_model.build_model`)
and an ``MjData``; :meth:`~G1ForwardKinematics.set_frame` writes a pose into that data, so an
instance is not thread-safe. Poses are 36-dim frames (root pos, root quat wxyz, 29 joints SDK
order), world z up.

The runtime uses it to score reaching (:mod:`rbfm_sdk.runtime.reach_score`) and, with the
hand IK of :class:`G1HandKinematics`, to refine reaches (:mod:`rbfm_sdk.runtime.reach_refine`);
the motion generators' inverse kinematics (:class:`rbfm_sdk.training.ik.G1Kinematics`) build
on it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbfm_sdk.config import RobotConfig

FEET = ("left_ankle_roll_link", "right_ankle_roll_link")
HANDS = ("left_wrist_yaw_link", "right_wrist_yaw_link")
HAND_POINT_M = np.array([0.08, 0.0, 0.0])  # palm, in the wrist-yaw link frame
# hand IK joints per side (0 left, 1 right): the waist yaw / pitch and the arm's shoulder and elbow
ARM_JOINTS = {0: np.array([12, 14, 15, 16, 17, 18]), 1: np.array([12, 14, 22, 23, 24, 25])}
# BeyondMimic's tracked bodies for the G1 (flat_env_cfg.py), by name: the tracking metrics'
TRACKED_BODIES = (
    "pelvis", "left_hip_roll_link", "right_hip_roll_link", "left_knee_link", "right_knee_link",
    "left_ankle_roll_link", "right_ankle_roll_link", "torso_link", "left_shoulder_roll_link",
    "right_shoulder_roll_link", "left_elbow_link", "right_elbow_link", "left_wrist_yaw_link",
    "right_wrist_yaw_link",
)


def heading_local(xpos: np.ndarray, root_pos: np.ndarray, root_quat: np.ndarray) -> np.ndarray:
    """World points ``(k, 3)`` relative to the root, in its heading frame (yaw only, so a
    slow yaw drift is not an error)."""
    w, x, y, z = root_quat
    yaw = np.arctan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    c, s = np.cos(yaw), np.sin(yaw)
    d = xpos - root_pos
    return np.stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]], axis=-1)


class TrackedBodies:
    """Root-relative positions of :data:`TRACKED_BODIES` for a 36-dim frame, by FK on
    ``model`` (the emulator's, or :func:`rbfm_sdk.g1_model.build_model`'s); own MjData."""

    def __init__(self, model) -> None:  # noqa: ANN001 - a mujoco.MjModel
        import mujoco

        self._mj, self.model = mujoco, model
        self.data = mujoco.MjData(model)
        self.ids = np.array([model.body(b).id for b in TRACKED_BODIES])

    def local(self, frame: np.ndarray) -> np.ndarray:
        self.data.qpos[:] = frame
        self._mj.mj_kinematics(self.model, self.data)
        return heading_local(self.data.xpos[self.ids], self.data.qpos[:3], self.data.qpos[3:7])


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


@dataclass(frozen=True, kw_only=True)
class IkResult:
    q: np.ndarray  # (29,) joints, SDK order
    err_m: float  # worst position error
    err_rad: float  # worst orientation error (legs only; 0 for hands)


class G1HandKinematics(G1ForwardKinematics):
    """FK / CoM and hand IK (the runtime's reach refinement, the motion generators)."""

    def __init__(self, robot: RobotConfig) -> None:
        super().__init__(robot)
        self.q_min = np.array(robot.q_min)
        self.q_max = np.array(robot.q_max)
        self._jacp = np.zeros((3, self.model.nv))
        self._jacr = np.zeros((3, self.model.nv))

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
