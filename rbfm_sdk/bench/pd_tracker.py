"""The PD row of the tracker evaluation: no policy, the reference's joints sent straight to
the joint PD controller.

:class:`PDTracker` answers every tick with the joint positions of the reference frame of
that tick (``goals_w[0]``), sent with the robot config's own gains (``kp_nm_per_rad`` /
``kd_nm_s_per_rad``, the standby set); the safety filter clamps them to the joint limits
as it does any tracker's. Nothing keeps the balance or the root's position: it is the
floor a learned tracker is measured against (the paper's tracking table compares trackers
with it, appendix "Metrics"). :class:`PDModels` is the model source that hosts it in the
runtime (its planner is the bundle's, never loaded for an open-loop reference).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rbfm_sdk.config import RobotConfig, load_robot_config
from rbfm_sdk.motion import JOINTS
from rbfm_sdk.runtime.models_source import TrackerOverride

if TYPE_CHECKING:
    from rbfm_sdk.hal.types import RobotState, RootPose
    from rbfm_sdk.interfaces import Tracker


class PDTracker:
    """:class:`~rbfm_sdk.interfaces.Tracker` that returns the reference frame's joints."""

    goal_offsets: tuple[int, ...] = (0,)

    def __init__(self, robot: RobotConfig) -> None:
        self.kp_nm_per_rad = robot.kp.copy()
        self.kd_nm_s_per_rad = robot.kd.copy()

    def reset(self, state: RobotState, root: RootPose) -> None:
        """Nothing to forget: the PD row holds no state."""

    def act(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> np.ndarray:
        return np.array(goals_w[0, JOINTS], dtype=np.float64)


@dataclass(frozen=True, kw_only=True)
class PDModels(TrackerOverride):
    """A bundle's planner with :class:`PDTracker` as the tracker (picklable)."""

    def load_tracker(self) -> Tracker:
        return PDTracker(load_robot_config(self.robot))
