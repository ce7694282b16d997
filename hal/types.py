"""Values that cross the HAL boundary: :class:`RobotState` in, :class:`JointCommand` out.

Arrays are float64, shape ``(n_joints,)`` in Unitree SDK motor order unless stated.
Quaternions are w, x, y, z. Timestamps are seconds in the backend's clock domain
(``RobotBackend.clock_s()``): ``time.monotonic()`` on hardware, simulated time in lockstep.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import CommandError


class Fault(enum.IntFlag):
    """Fault flags a backend reports in :attr:`RobotState.faults` (0 = healthy)."""

    NONE = 0
    STALE = enum.auto()  # the state was not refreshed since the previous read
    NON_FINITE = enum.auto()  # a sensor value is NaN/inf
    MOTOR_ERROR = enum.auto()  # a motor reported an error code
    MISSING_REPLY = enum.auto()  # a motor did not answer within the tick deadline
    BUS_ERROR = enum.auto()  # error frames on the bus
    BUS_OFF = enum.auto()  # the bus controller went bus-off
    OVER_TEMPERATURE = enum.auto()  # a motor is above its temperature limit
    COMMAND_DROPPED = enum.auto()  # a command did not reach the motors
    FOREIGN_COMMANDER = enum.auto()  # another node commands the motors (e.g. on rt/lowcmd)
    MOTOR_MISSING = enum.auto()  # a motor stopped answering: marked missing, no longer awaited
    EMULATOR_UNSTABLE = enum.auto()  # a simulator's physics broke down (RobotState.fault_detail)


@dataclass(frozen=True, kw_only=True)
class RootPose:
    """Pelvis pose in the world frame (z up). ``ground_truth`` marks simulator truth;
    ``held``: the source has lost the pelvis and holds its last pose, so the velocities
    read zero because they are unknown, not because the robot stands still."""

    pos_m: np.ndarray  # (3,)
    quat_wxyz: np.ndarray  # (4,)
    lin_vel_m_s: np.ndarray  # (3,) world frame
    ang_vel_rad_s: np.ndarray  # (3,) world frame
    ground_truth: bool
    held: bool = False


@dataclass(frozen=True, kw_only=True)
class RobotState:
    """One proprioceptive sample. ``root`` is only present where the backend knows it."""

    timestamp_s: float
    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    tau_est_nm: np.ndarray
    imu_quat_wxyz: np.ndarray  # (4,) pelvis IMU orientation
    gyro_rad_s: np.ndarray  # (3,) pelvis IMU frame
    accel_m_s2: np.ndarray  # (3,) pelvis IMU frame, includes gravity reaction
    motor_temp_c: np.ndarray
    faults: Fault = Fault.NONE
    fault_joints: tuple[int, ...] = ()  # SDK indices the fault flags refer to, where known
    fault_detail: str = ""  # what the backend knows about its fault flags, in one line
    root: RootPose | None = None
    imu: bool = True  # False: the IMU fields are placeholders (no IMU source: no tilt check)

    @property
    def finite(self) -> bool:
        return bool(
            np.all(np.isfinite(self.q_rad))
            and np.all(np.isfinite(self.dq_rad_s))
            and np.all(np.isfinite(self.imu_quat_wxyz))
            and np.all(np.isfinite(self.gyro_rad_s))
        )


#: the fields :meth:`JointCommand.validate` checks, in the order it reports them
_COMMAND_FIELDS = ("q_rad", "dq_rad_s", "kp_nm_per_rad", "kd_nm_s_per_rad", "tau_ff_nm")
_LIMITS: dict[int, tuple[RobotConfig, np.ndarray, np.ndarray]] = {}


def _command_limits(robot: RobotConfig) -> tuple[np.ndarray, np.ndarray]:
    """``(lo, hi)``, each ``(5, n)``: the limits of :data:`_COMMAND_FIELDS` for ``robot``
    (cached by identity; the entry holds the config, so its id is not reused). A limit that
    is not finite is NaN here, so that the fast check of :meth:`JointCommand.validate`,
    which relies on finite limits to refuse +-inf, fails and the exact check decides."""
    entry = _LIMITS.get(id(robot))
    if entry is None or entry[0] is not robot:
        n = robot.n_joints
        lo = np.array([robot.q_min, -robot.dq_max, np.zeros(n), np.zeros(n), -robot.tau_max])
        hi = np.array([robot.q_max, robot.dq_max, robot.kp_max, robot.kd_max, robot.tau_max])
        lo[~np.isfinite(lo)] = np.nan
        hi[~np.isfinite(hi)] = np.nan
        entry = _LIMITS[id(robot)] = (robot, lo, hi)
    return entry[1], entry[2]


@dataclass(frozen=True, kw_only=True)
class JointCommand:
    """Per-joint MIT-style targets: ``tau = kp·(q − q_meas) + kd·(dq − dq_meas) + tau_ff``."""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    kp_nm_per_rad: np.ndarray
    kd_nm_s_per_rad: np.ndarray
    tau_ff_nm: np.ndarray

    @staticmethod
    def position(
        robot: RobotConfig,
        q_rad: np.ndarray,
        kp: np.ndarray | None = None,
        kd: np.ndarray | None = None,
    ) -> JointCommand:
        """Position targets with zero velocity/feed-forward; gains default to the config's."""
        n = robot.n_joints
        return JointCommand(
            q_rad=np.asarray(q_rad, dtype=np.float64),
            dq_rad_s=np.zeros(n),
            kp_nm_per_rad=np.asarray(robot.kp if kp is None else kp, dtype=np.float64),
            kd_nm_s_per_rad=np.asarray(robot.kd if kd is None else kd, dtype=np.float64),
            tau_ff_nm=np.zeros(n),
        )

    @staticmethod
    def damping(robot: RobotConfig, q_meas_rad: np.ndarray | None = None) -> JointCommand:
        """The safe stop: kp 0, kd from the config's damping mode, no feed-forward.

        ``q`` is irrelevant at kp 0; it is set to the measured position (clamped into the
        limits) so that the command validates and nothing outside the limits is ever sent.
        """
        n = robot.n_joints
        q = robot.default_q if q_meas_rad is None else np.nan_to_num(q_meas_rad, nan=0.0)
        return JointCommand(
            q_rad=np.clip(q, robot.q_min, robot.q_max),
            dq_rad_s=np.zeros(n),
            kp_nm_per_rad=np.zeros(n),
            kd_nm_s_per_rad=np.full(n, robot.damping_mode.kd_nm_s_per_rad),
            tau_ff_nm=np.zeros(n),
        )

    def validate(self, robot: RobotConfig) -> None:
        """Raise :class:`CommandError` naming the field, joint and valid range of the first
        bad value (wrong length, NaN/inf, position/velocity/torque outside limits, gains
        outside ``[0, robot.kp_max / kd_max]``). A command that fails is never sent.

        Every tick sends one: a command whose fields all have shape ``(n,)`` is checked in
        one comparison of its stacked fields against the robot's stacked limits (made once
        per robot); only a failing one is walked field by field for the message."""
        n = robot.n_joints
        values = [np.asarray(getattr(self, f)) for f in _COMMAND_FIELDS]
        if all(v.shape == (n,) and v.dtype.kind in "fiub" for v in values):
            lo, hi = _command_limits(robot)
            stacked = np.array(values, dtype=np.float64)
            ok = stacked >= lo  # False for NaN; with finite limits also for +-inf
            ok &= stacked <= hi
            if ok.all():
                return
        limits: dict[str, tuple[np.ndarray, np.ndarray]] = {
            "q_rad": (robot.q_min, robot.q_max),
            "dq_rad_s": (-robot.dq_max, robot.dq_max),
            "kp_nm_per_rad": (np.zeros(n), robot.kp_max),
            "kd_nm_s_per_rad": (np.zeros(n), robot.kd_max),
            "tau_ff_nm": (-robot.tau_max, robot.tau_max),
        }
        for field, (lo, hi) in limits.items():
            value = np.asarray(getattr(self, field))
            if value.shape != (n,):
                raise CommandError(
                    f"JointCommand.{field}: shape {value.shape}, expected ({n},) "
                    f"in SDK order ({robot.joint_names[0]} … {robot.joint_names[-1]})"
                )
            bad = ~np.isfinite(value) | (value < lo) | (value > hi)
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                raise CommandError(
                    f"JointCommand.{field}[{i}] ({robot.joint_names[i]}) = {value[i]:.6g}: "
                    f"outside the valid range [{lo[i]:.6g}, {hi[i]:.6g}]"
                )
