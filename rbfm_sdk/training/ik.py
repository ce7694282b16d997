"""Kinematics of the project's G1 model for the motion generators: FK, CoM, leg and hand IK.

The forward pieces (FK, CoM, :data:`HANDS`, :data:`HAND_POINT_M`) and the hand IK live beside
the robot model in :mod:`rbfm_sdk.kinematics`, which the runtime uses; they are re-exported here.
One :class:`G1Kinematics` owns an ``MjModel`` (from :func:`rbfm_sdk.g1_model.build_model`)
and an ``MjData``; every solve writes the pose into that data, so calls are not thread-safe.
Poses are 36-dim frames (root pos, root quat wxyz, 29 joints SDK order), world z up.

Leg IK: damped least squares on both ankle-roll frames (6D each: position + flat
orientation with a given yaw) over the 12 leg joints, warm-started from the previous frame.
Hand IK: 3D position of a point on the wrist-yaw link over waist yaw/pitch + 4 arm joints,
regularised toward a posture.
"""

from __future__ import annotations

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.kinematics import ARM_JOINTS, FEET, HAND_POINT_M, HANDS, G1HandKinematics, IkResult

__all__ = ["ANKLE_HEIGHT_M", "ARM_JOINTS", "FEET", "HAND_POINT_M", "HANDS", "LEG_JOINTS",
           "G1Kinematics", "IkResult"]

ANKLE_HEIGHT_M = 0.035  # ankle-roll origin above the floor with the sole flat (G1_FACTS §1.5)
LEG_JOINTS = np.arange(12)


class G1Kinematics(G1HandKinematics):
    """FK / CoM / hand IK (:class:`rbfm_sdk.kinematics.G1HandKinematics`) and leg IK on the
    project's G1 MJCF."""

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
