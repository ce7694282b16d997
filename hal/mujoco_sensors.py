"""What the emulator's sensors say: a raw physics sample made a :class:`RobotState` (with the
options' sensor noise), and the motors' thermal model.

A raw sample (:meth:`MujocoBackend.sample <rbfm_sdk.hal.mujoco_backend.MujocoBackend.sample>`)
is one float64 array ``[step, instability code, info, step, qpos, qvel, sensordata, kd]``
(:data:`RAW_HEAD` leading words). :func:`build_state` is shared by the in-process backend and
the loop's side of the emulator process, so both draw the same noise from the same seed.
"""

from __future__ import annotations

import collections
import math

import mujoco
import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.hal.mujoco_options import MujocoOptions
from rbfm_sdk.hal.mujoco_stability import describe
from rbfm_sdk.hal.types import Fault, RobotState, RootPose

RAW_HEAD = 4  # a raw sample's leading words: step, instability code, info and step
_THERMAL_TAU_S = 120.0  # first-order motor thermal time constant (simple model, not measured)
_THERMAL_RISE_C = 60.0  # steady-state rise above ambient at sustained peak torque


class ThermalModel:
    """First-order motor temperatures heated by the driver's clamped torque, so they
    saturate at ambient + :data:`_THERMAL_RISE_C` however hard the robot is pushed."""

    def __init__(self, ambient_c: float, n_joints: int) -> None:
        self.ambient_c = ambient_c
        self.temp_c = np.full(n_joints, ambient_c)  # live: updated in place

    def heat(self, tau_nm: np.ndarray, tau_max_nm: np.ndarray, dt_s: float) -> None:
        """Advance ``dt_s`` under motor torques ``tau_nm`` (clamped to ``tau_max_nm``)."""
        load = np.minimum(np.abs(tau_nm) / tau_max_nm, 1.0) ** 2
        target = self.ambient_c + _THERMAL_RISE_C * load
        # the exact first-order step: never past the target, whatever dt_s
        self.temp_c += (target - self.temp_c) * -math.expm1(-dt_s / _THERMAL_TAU_S)


class StateDelay:
    """The state latency: the raw samples of the last ``steps`` + 1 physics steps, so that a
    read sees the one ``steps`` old (the oldest kept while fewer have been recorded)."""

    def __init__(self, steps: int) -> None:
        self.steps = steps
        self._samples: collections.deque[tuple[int, np.ndarray]] = collections.deque()

    def __len__(self) -> int:
        return len(self._samples)

    def record(self, step: int, raw: np.ndarray) -> None:
        self._samples.append((step, raw))
        while len(self._samples) > self.steps + 1:
            self._samples.popleft()

    def read(self, step: int) -> np.ndarray:
        """The sample a read at physics step ``step`` sees."""
        target = step - self.steps
        for recorded, raw in self._samples:
            if recorded >= target:
                return raw
        return self._samples[-1][1]

    def clear(self) -> None:
        self._samples.clear()


def build_state(robot: RobotConfig, o: MujocoOptions, rng: np.random.Generator, nq: int,
                nv: int, raw: np.ndarray, temp_c: np.ndarray, stamp_s: float) -> RobotState:
    """The :class:`RobotState` of a raw sample (:meth:`MujocoBackend.sample`) with the
    options' sensor noise drawn from ``rng``; ``temp_c`` becomes the state's (not copied).
    Shared by the in-process backend and the loop's side of the emulator process."""
    n, h = robot.n_joints, RAW_HEAD
    qpos, qvel, sens = raw[h:h + nq], raw[h + nq:h + nq + nv], raw[h + nq + nv:-n]
    kd = raw[-n:]
    quat = sens[3 * n:3 * n + 4]
    if o.quat_noise_rad > 0:
        quat = _perturb(quat, rng.normal(0.0, o.quat_noise_rad, 3))
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, qpos[3:7])
    hot = temp_c > robot.safety.motor_temp_enter_c
    any_hot = bool(hot.any())
    faults = Fault.OVER_TEMPERATURE if any_hot else Fault.NONE
    detail = ""
    if raw[1]:  # the emulator's physics broke down (mujoco_stability): it says what, here
        faults |= Fault.EMULATOR_UNSTABLE
        detail = describe(raw[1], raw[2], raw[3], o.timestep_s, robot.joint_names)
    return RobotState(
        timestamp_s=stamp_s,
        q_rad=sens[:n] + _noise(rng, o.q_noise_rad, n),
        dq_rad_s=sens[n:2 * n] + _noise(rng, o.dq_noise_rad_s, n),
        tau_est_nm=sens[2 * n:3 * n] - kd * sens[n:2 * n],  # actuator + implicit kd part
        imu_quat_wxyz=quat,
        gyro_rad_s=sens[3 * n + 4:3 * n + 7] + _noise(rng, o.gyro_noise_rad_s, 3),
        accel_m_s2=sens[3 * n + 7:3 * n + 10] + _noise(rng, o.accel_noise_m_s2, 3),
        motor_temp_c=temp_c,
        faults=faults,
        fault_joints=tuple(np.flatnonzero(hot).tolist()) if any_hot else (),
        fault_detail=detail,
        root=RootPose(pos_m=qpos[:3].copy(), quat_wxyz=qpos[3:7].copy(),
                      lin_vel_m_s=qvel[:3].copy(),
                      ang_vel_rad_s=rot.reshape(3, 3) @ qvel[3:6], ground_truth=True),
    )


def _noise(rng: np.random.Generator, std: float, n: int) -> np.ndarray | float:
    return rng.normal(0.0, std, n) if std > 0 else 0.0


def _perturb(quat: np.ndarray, rotvec: np.ndarray) -> np.ndarray:
    dq = np.zeros(4)
    mujoco.mju_axisAngle2Quat(dq, rotvec / (np.linalg.norm(rotvec) + 1e-300),
                              float(np.linalg.norm(rotvec)))
    out = np.zeros(4)
    mujoco.mju_mulQuat(out, quat, dq)
    return out
