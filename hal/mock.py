"""The ``mock`` backend: a scripted robot for your own tests — product code, not a test helper.

It serves states from a script (a list of :class:`RobotState`, a recorded ``.npz`` from a
run directory, or an ideal servo that jumps to each commanded position), records every
command it accepts, and injects faults on cue::

    robot = create_backend("mock", cfg)
    robot.inject(MockFault.READ_TIMEOUT, at_read=10)      # 11th read raises HalTimeoutError
    robot.inject(MockFault.NAN_STATE, at_read=20, count=3)
    with robot:
        ...
    robot.commands          # every JointCommand that reached the "motors"

Time is simulated (``lockstep``): ``advance(dt_s)`` moves the clock the timestamps are in.
"""

from __future__ import annotations

import enum
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, HalTimeoutError
from rbfm_sdk.hal.base import BackendOptions, RobotBackend
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState, RootPose


class MockFault(enum.Enum):
    READ_TIMEOUT = "read_timeout"  # read_state() raises HalTimeoutError
    STALE_STATE = "stale_state"  # read_state() repeats the previous sample (old timestamp)
    NAN_STATE = "nan_state"  # q and dq come back NaN, flagged NON_FINITE
    DROP_COMMAND = "drop_command"  # write_command() is accepted but never applied
    MOTOR_ERROR = "motor_error"  # a motor reports an error code (flag MOTOR_ERROR)
    FALL = "fall"  # the pelvis lies on the floor (root z = 0.1, tilted 90°)


@dataclass(frozen=True, kw_only=True)
class MockOptions(BackendOptions):
    """``script``: states to serve in order (the last repeats); ``recording``: an ``.npz``
    with arrays ``q`` (T, n), ``dq`` (T, n) and optionally ``root_pos`` (T, 3),
    ``root_quat`` (T, 4), served at ``dt_s``. With neither, the mock is an ideal servo:
    each accepted command's ``q`` becomes the measured ``q`` at the next ``advance``."""

    script: Sequence[RobotState] | None = None
    recording: str | None = None
    dt_s: float = 0.02
    initial_q_rad: Sequence[float] | None = None


@dataclass
class _Cue:
    fault: MockFault
    at: int  # read or write index (0-based) at which it starts
    count: int


class MockBackend(RobotBackend):
    """Scripted backend; see the module docstring."""

    name = "mock"
    Options = MockOptions
    lockstep = True
    options: MockOptions

    def __init__(self, robot: RobotConfig, options: MockOptions | None = None) -> None:
        super().__init__(robot, options)
        self.commands: list[JointCommand] = []  # every command that reached the "motors"
        self.dropped_commands = 0
        self.reads = 0
        self.writes = 0
        self._cues: list[_Cue] = []
        self._time_s = 0.0
        self._last: RobotState | None = None
        self._dropping = False
        self._recorded = self._load_recording() if self.options.recording else None
        q0 = self.options.initial_q_rad
        self._servo_q = np.array(robot.default_q if q0 is None else q0, dtype=np.float64)
        if self._servo_q.shape != (robot.n_joints,):
            raise ConfigError(
                f"mock.initial_q_rad: {self._servo_q.shape} values, expected ({robot.n_joints},)"
            )
        self._servo_prev = self._servo_q.copy()

    # ------------------------------------------------------------------ fault cues

    def inject(self, fault: MockFault, *, at_read: int | None = None,
               at_write: int | None = None, count: int = 1) -> None:
        """Schedule ``fault`` for ``count`` reads (or writes) from the given index on."""
        if (at_read is None) == (at_write is None):
            raise ValueError("give exactly one of at_read / at_write")
        if fault is MockFault.DROP_COMMAND and at_write is None:
            raise ValueError("DROP_COMMAND is cued by at_write")
        at = at_read if at_read is not None else at_write
        assert at is not None  # exactly one of at_read / at_write was given (checked above)
        self._cues.append(_Cue(fault, at, count))

    def _active(self, fault: MockFault, index: int) -> bool:
        return any(c.fault is fault and c.at <= index < c.at + c.count for c in self._cues)

    # ------------------------------------------------------------------ hooks

    def _connect(self) -> None:
        self._time_s = 0.0

    def _close(self, was_connected: bool) -> None:
        if was_connected:  # like a real backend: the last thing the motors get is damping
            self.commands.append(JointCommand.damping(self.robot, self._servo_q))

    def clock_s(self) -> float:
        return self._time_s

    def advance(self, dt_s: float) -> None:
        self._servo_prev = self._servo_q.copy()
        if self.commands and not self._dropping:
            self._servo_q = np.asarray(self.commands[-1].q_rad, dtype=np.float64).copy()
        self._time_s += dt_s


    def _read_state(self) -> RobotState:
        index = self.reads
        self.reads += 1
        if self._active(MockFault.READ_TIMEOUT, index):
            raise HalTimeoutError(f"mock: read {index} timed out (injected)")
        if self._active(MockFault.STALE_STATE, index) and self._last is not None:
            return replace(self._last, faults=self._last.faults | Fault.STALE)
        state = self._scripted(index)
        if self._active(MockFault.NAN_STATE, index):
            nan = np.full(self.robot.n_joints, np.nan)
            state = replace(state, q_rad=nan, dq_rad_s=nan, faults=state.faults | Fault.NON_FINITE)
        if self._active(MockFault.MOTOR_ERROR, index):
            state = replace(state, faults=state.faults | Fault.MOTOR_ERROR, fault_joints=(3,))
        if self._active(MockFault.FALL, index):
            fallen = math3d.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.pi / 2)
            root = _root(np.array([0.0, 0.0, 0.1]), fallen)
            state = replace(state, root=root, imu_quat_wxyz=fallen)
        self._last = state
        return state

    def _write_command(self, command: JointCommand) -> None:
        index = self.writes
        self.writes += 1
        self._dropping = self._active(MockFault.DROP_COMMAND, index)
        if self._dropping:
            self.dropped_commands += 1
            return
        self.commands.append(command)

    # ------------------------------------------------------------------ states

    def _scripted(self, index: int) -> RobotState:
        if self.options.script:
            script = self.options.script
            return replace(script[min(index, len(script) - 1)], timestamp_s=self._time_s)
        if self._recorded is not None:
            q, dq, pos, quat = self._recorded
            k = min(int(round(self._time_s / self.options.dt_s)), len(q) - 1)
            return self._state(q[k], dq[k], _root(pos[k], quat[k]))
        dt = max(self.options.dt_s, 1e-9)
        dq = (self._servo_q - self._servo_prev) / dt
        init = self.robot
        return self._state(self._servo_q, dq, _root(np.array(init.initial_root_pos_m),
                                                     np.array(init.initial_root_quat_wxyz)))

    def _state(self, q: np.ndarray, dq: np.ndarray, root: RootPose) -> RobotState:
        n = self.robot.n_joints
        return RobotState(
            timestamp_s=self._time_s,
            q_rad=np.array(q, dtype=np.float64),
            dq_rad_s=np.array(dq, dtype=np.float64),
            tau_est_nm=np.zeros(n),
            imu_quat_wxyz=root.quat_wxyz.copy(),
            gyro_rad_s=np.zeros(3),
            accel_m_s2=np.array([0.0, 0.0, 9.81]),
            motor_temp_c=np.full(n, 35.0),
            root=root,
        )

    def _load_recording(self) -> tuple[np.ndarray, ...]:
        path = Path(str(self.options.recording))
        try:
            data = np.load(path)
        except (OSError, ValueError) as exc:
            raise ConfigError(f"mock.recording: cannot read {path}: {exc}") from exc
        n = self.robot.n_joints
        for key in ("q", "dq"):
            if key not in data or data[key].ndim != 2 or data[key].shape[1] != n:
                raise ConfigError(f"mock.recording {path.name}: '{key}' must be (T, {n})")
        q, dq = data["q"], data["dq"]
        t = len(q)
        pos = data["root_pos"] if "root_pos" in data else np.tile(self.robot.initial_root_pos_m,
                                                                  (t, 1))
        quat = data["root_quat"] if "root_quat" in data else np.tile(
            self.robot.initial_root_quat_wxyz, (t, 1))
        return q, dq, pos, quat


def _root(pos: np.ndarray, quat: np.ndarray) -> RootPose:
    return RootPose(pos_m=np.asarray(pos, dtype=np.float64),
                    quat_wxyz=np.asarray(quat, dtype=np.float64),
                    lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3), ground_truth=True)
