"""Jerk-limited joint-space transitions (29 DoF) with ruckig, joint limits clamped here.

ruckig's community edition ignores ``min_position``/``max_position`` (a trajectory limited to
1.0 can peak at 1.57 when it starts moving towards the limit), so :class:`JointRamp` clamps
every sample into the firmware limits itself and zeroes the velocity of a clamped joint.

The generator and its input/output objects are built once; :meth:`JointRamp.step` is the
per-tick call (one ruckig ``update``, no large allocations)::

    ramp = JointRamp(robot)                           # dt = robot.control_dt_s
    ramp.start(state.q_rad, state.dq_rad_s, robot.default_q)
    while True:
        q, dq, done = ramp.step()                     # send q (and dq) with standby gains
        if done:
            break

Input errors are raised at the edge (:meth:`start`, naming the field and joint); ruckig's
status code of the last tick is :attr:`JointRamp.status`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, RbfmError

DEFAULT_MAX_VEL_RAD_S = 1.0
DEFAULT_MAX_ACC_RAD_S2 = 4.0
DEFAULT_MAX_JERK_RAD_S3 = 20.0


class RampError(RbfmError, RuntimeError):
    """ruckig refused the transition (invalid input or a failed calculation)."""


class RampSample(NamedTuple):
    """One tick of the ramp: positions and velocities (n,) in SDK order; ``done`` once the
    target is reached (then the samples stay at the target)."""

    q_rad: np.ndarray
    dq_rad_s: np.ndarray
    done: bool


class JointRamp:
    """Time-synchronised jerk-limited transition of every joint to a target pose.

    Limits are scalars or per-joint arrays (n,); velocity limits are capped at the config's
    ``dq_max_rad_s``. ``dt_s`` defaults to the control period.
    """

    def __init__(
        self,
        robot: RobotConfig,
        dt_s: float | None = None,
        max_vel_rad_s: float | np.ndarray = DEFAULT_MAX_VEL_RAD_S,
        max_acc_rad_s2: float | np.ndarray = DEFAULT_MAX_ACC_RAD_S2,
        max_jerk_rad_s3: float | np.ndarray = DEFAULT_MAX_JERK_RAD_S3,
    ) -> None:
        import ruckig

        self.robot = robot
        self.dt_s = float(robot.control_dt_s if dt_s is None else dt_s)
        if not self.dt_s > 0:
            raise ConfigError(f"JointRamp.dt_s = {dt_s}: must be > 0")
        n = robot.n_joints
        self.max_vel = np.minimum(self._limit("max_vel_rad_s", max_vel_rad_s), robot.dq_max)
        self.max_acc = self._limit("max_acc_rad_s2", max_acc_rad_s2)
        self.max_jerk = self._limit("max_jerk_rad_s3", max_jerk_rad_s3)
        self._ruckig = ruckig
        self._otg = ruckig.Ruckig(n, self.dt_s)
        self._inp = ruckig.InputParameter(n)
        self._out = ruckig.OutputParameter(n)
        self._traj = ruckig.Trajectory(n)
        self._inp.max_velocity = self.max_vel.tolist()
        self._inp.max_acceleration = self.max_acc.tolist()
        self._inp.max_jerk = self.max_jerk.tolist()
        self._target = robot.default_q.copy()
        self._zeros = np.zeros(n)
        self.status = ruckig.Result.Finished
        self.done = True
        self.clamped = 0  # joint-samples clamped into the limits since start()

    def _limit(self, name: str, value: float | np.ndarray) -> np.ndarray:
        n = self.robot.n_joints
        arr = np.broadcast_to(np.asarray(value, dtype=np.float64), (n,)).copy()
        bad = ~np.isfinite(arr) | (arr <= 0)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ConfigError(f"JointRamp.{name}[{i}] ({self.robot.joint_names[i]}) = "
                              f"{arr[i]}: must be a finite number > 0")
        return arr

    @property
    def duration_s(self) -> float:
        """Duration of the transition planned by the last :meth:`start`."""
        return float(self._traj.duration)

    @property
    def target(self) -> np.ndarray:
        return self._target.copy()

    def start(self, q_now: np.ndarray, dq_now: np.ndarray, q_target: np.ndarray) -> float:
        """Plan from ``(q_now, dq_now)`` (at rest acceleration) to ``q_target`` at rest; both
        positions are clamped into the joint limits, and the start velocity into the ramp's
        own velocity limit (a measured 10 rad/s on a swinging arm braked at 4 rad/s² would
        otherwise overshoot by metres of joint travel and stretch the ramp to many seconds).
        Returns the duration (s)."""
        q0 = np.clip(self._vector("q_now", q_now), self.robot.q_min, self.robot.q_max)
        dq0 = np.clip(self._vector("dq_now", dq_now), -self.max_vel, self.max_vel)
        target = np.clip(self._vector("q_target", q_target), self.robot.q_min, self.robot.q_max)
        inp = self._inp
        inp.current_position = q0.tolist()
        inp.current_velocity = dq0.tolist()
        inp.current_acceleration = self._zeros.tolist()
        inp.target_position = target.tolist()
        inp.target_velocity = self._zeros.tolist()
        inp.target_acceleration = self._zeros.tolist()
        result = self._otg.calculate(inp, self._traj)
        if result not in (self._ruckig.Result.Working, self._ruckig.Result.Finished):
            raise RampError(f"ruckig could not plan the ramp: {result!r}")
        self._target = target
        self.status = result
        self.done = False
        self.clamped = 0
        self._otg.reset()
        return self.duration_s

    def _vector(self, name: str, value: np.ndarray) -> np.ndarray:
        arr = np.asarray(value, dtype=np.float64)
        n = self.robot.n_joints
        if arr.shape != (n,):
            raise ConfigError(f"JointRamp.start: {name} has shape {arr.shape}, expected ({n},)")
        bad = ~np.isfinite(arr)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            raise ConfigError(f"JointRamp.start: {name}[{i}] ({self.robot.joint_names[i]}) = "
                              f"{arr[i]}: not finite")
        return arr

    def step(self) -> RampSample:
        """Advance one ``dt_s``: the next (clamped) sample of the transition."""
        if self.done:
            return RampSample(self._target.copy(), self._zeros.copy(), True)
        result = self._otg.update(self._inp, self._out)
        self.status = result
        if result not in (self._ruckig.Result.Working, self._ruckig.Result.Finished):
            raise RampError(f"ruckig update failed: {result!r}")
        self._out.pass_to_input(self._inp)
        q = np.asarray(self._out.new_position)
        dq = np.asarray(self._out.new_velocity)
        outside = (q < self.robot.q_min) | (q > self.robot.q_max)
        if outside.any():
            self.clamped += int(outside.sum())
            q = np.clip(q, self.robot.q_min, self.robot.q_max)
            dq = np.where(outside, 0.0, dq)
        self.done = result == self._ruckig.Result.Finished
        return RampSample(q, dq, self.done)
