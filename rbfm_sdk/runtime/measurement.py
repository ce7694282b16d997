"""A tick's read of the HAL and its measured frame: the state, the root pose (localisation,
the state's ground truth, or the IMU's attitude at the last measured position) and the
36-dim frame the state history and telemetry keep."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import HalError
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.motion import FRAME_DIM, JOINTS, ROOT_POS, ROOT_QUAT
from rbfm_sdk.runtime.telemetry import RunRecorder

RootSource = Callable[[RobotState], RootPose]


class Measurement:
    """Reads ``backend`` once a tick (:meth:`read`) and measures a state into
    :attr:`frame` (:meth:`measure`). ``root_source(state)``: the root pose of every state,
    preferred to the state's own ground truth. A read that fails is said once as a
    ``hal_read_error`` event (and its recovery as ``hal_read_recovered``); the supervisor
    judges the staleness."""

    def __init__(self, robot: RobotConfig, backend: RobotBackend, recorder: RunRecorder,
                 root_source: RootSource | None = None) -> None:
        self.backend, self.rec, self.root_source = backend, recorder, root_source
        self.frame = np.zeros(FRAME_DIM)  # the last measured frame (the initial pose before)
        self.frame[ROOT_POS] = robot.initial_root_pos_m
        self.frame[ROOT_QUAT] = robot.initial_root_quat_wxyz
        self.state: RobotState | None = None  # the last state read
        self.root_held = False  # the last measured root was held (localisation lost)
        self._read_errors = 0

    def read(self, tick: int) -> RobotState | None:
        try:
            state = self.backend.read_state()
        except HalError as exc:  # HalTimeoutError included: the supervisor judges staleness
            self._read_errors += 1
            if self._read_errors == 1:
                self.rec.emit("hal_read_error", tick, error=str(exc))
            return None
        if self._read_errors:
            self.rec.emit("hal_read_recovered", tick, errors=self._read_errors)
            self._read_errors = 0
        self.state = state
        return state

    def root_of(self, state: RobotState) -> RootPose:
        if self.root_source is not None:
            return self.root_source(state)
        if state.root is not None:
            return state.root
        return RootPose(pos_m=self.frame[ROOT_POS].copy(), quat_wxyz=state.imu_quat_wxyz,
                        lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3), ground_truth=False)

    def measure(self, state: RobotState) -> None:
        root = self.root_of(state)
        self.root_held = root.held
        self.frame[ROOT_POS] = root.pos_m
        self.frame[ROOT_QUAT] = root.quat_wxyz
        self.frame[JOINTS] = state.q_rad
