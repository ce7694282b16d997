"""The unified world frame: tracker world → robot world, anchored at the initial footprint.

Frames (all right-handed, z up, quaternions wxyz):

* ``tw`` — the tracker (mocap) world the stream is in, as mapped by its own calibration;
* ``rw`` — the robot world of the planner and tracker (paper §3.2 "Temporal Ensembling and
  Spatial Alignment": one world frame "anchored at the robot's initial footprint"): origin on
  the floor below the pelvis at start, x along the initial heading (the pelvis x axis
  projected on the floor), z up. This is the frame :func:`rbfm_sdk.math3d.heading_frame`
  gives for the first state, and the frame the emulator starts the robot in.

The pelvis tracker is mounted rigidly on the robot (paper appendix: "the rear of the robot's
pelvis"); its fixed pose in the pelvis frame, ``T_pelvis_tracker``, is configuration
(``firmware_configs/g1_29dof_localization.yaml``). A pelvis pose follows from a tracker pose
as ``T_tw_pelvis = T_tw_tracker · T_pelvis_tracker⁻¹``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.errors import RbfmError
from rbfm_sdk.localization.so3 import Transform


class CalibrationError(RbfmError, RuntimeError):
    """The world frame is not calibrated yet (or cannot be)."""


@dataclass(frozen=True, kw_only=True)
class CalibrationConfig:
    samples: int = 20  # valid pelvis samples averaged (0.2 s at 100 Hz)
    max_motion_m: float = 0.02  # largest distance of a sample from their mean
    floor_z_m: float = 0.0  # floor height in the tracker world


def footprint_transform(T_tw_pelvis: Transform, floor_z_m: float = 0.0) -> Transform:
    """``T_rw_tw`` such that the given pelvis pose lies above the robot-world origin,
    heading along +x: ``T_tw_rw`` = translation to (pelvis x, pelvis y, floor), yaw only."""
    origin = np.array([T_tw_pelvis.pos_m[0], T_tw_pelvis.pos_m[1], floor_z_m])
    heading = math3d.from_yaw(math3d.yaw(T_tw_pelvis.quat_wxyz))
    return Transform(pos_m=origin, quat_wxyz=heading).inverse()


class WorldCalibration:
    """Collects the first still pelvis samples and fixes ``T_rw_tw`` from their mean.

    Feed tracker-world pelvis *tracker* poses to :meth:`add` until :attr:`done`; a sample
    farther than ``max_motion_m`` from the running mean restarts the window (the robot must
    stand still while the world is anchored).
    """

    def __init__(self, T_pelvis_tracker: Transform, config: CalibrationConfig | None = None):
        self.config = config or CalibrationConfig()
        self.T_tracker_pelvis = T_pelvis_tracker.inverse()
        self._pos: list[np.ndarray] = []
        self._quat: list[np.ndarray] = []
        self.restarts = 0
        self._T_rw_tw: Transform | None = None

    @property
    def done(self) -> bool:
        return self._T_rw_tw is not None

    @property
    def T_rw_tw(self) -> Transform:
        if self._T_rw_tw is None:
            raise CalibrationError(
                f"world frame not calibrated: {len(self._pos)}/{self.config.samples} still "
                "pelvis samples so far"
            )
        return self._T_rw_tw

    def add(self, pos_tw_m: np.ndarray, quat_tw_wxyz: np.ndarray) -> bool:
        """Add one pelvis-tracker pose (tracker world); returns :attr:`done`."""
        if self.done:
            return True
        pelvis = Transform.of(pos_tw_m, quat_tw_wxyz) @ self.T_tracker_pelvis
        if self._pos:
            mean = np.mean(self._pos, axis=0)
            if np.linalg.norm(pelvis.pos_m - mean) > self.config.max_motion_m:
                self._pos.clear()
                self._quat.clear()
                self.restarts += 1
        self._pos.append(pelvis.pos_m)
        self._quat.append(pelvis.quat_wxyz)
        if len(self._pos) >= self.config.samples:
            quats = np.array(self._quat)
            mean_pose = Transform(
                pos_m=np.mean(self._pos, axis=0),
                quat_wxyz=math3d.weighted_mean(quats, np.ones(len(quats))),
            )
            self._T_rw_tw = footprint_transform(mean_pose, self.config.floor_z_m)
        return self.done

    def pelvis_in_robot_world(
        self, pos_tw_m: np.ndarray, quat_tw_wxyz: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """A pelvis-tracker pose (tracker world) → the pelvis pose in the robot world."""
        T = self.T_rw_tw @ Transform.of(pos_tw_m, quat_tw_wxyz) @ self.T_tracker_pelvis
        return T.pos_m, T.quat_wxyz

    def tracker_in_robot_world(
        self, pos_tw_m: np.ndarray, quat_tw_wxyz: np.ndarray, T_body_tracker: Transform
    ) -> tuple[np.ndarray, np.ndarray]:
        """Any other tracker (e.g. the hand) → its body pose in the robot world."""
        T = self.T_rw_tw @ Transform.of(pos_tw_m, quat_tw_wxyz) @ T_body_tracker.inverse()
        return T.pos_m, T.quat_wxyz
