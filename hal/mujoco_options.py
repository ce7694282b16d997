"""What the emulator (:mod:`~rbfm_sdk.hal.mujoco_backend`) accepts: its options, the elastic
band it can hang the robot on, and the check of a push's arguments (shared by the in-process
backend and the emulator process, so both refuse the same pushes with the same words)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from rbfm_sdk.errors import ConfigError, HalError
from rbfm_sdk.g1_model import DEFAULT_BODIES
from rbfm_sdk.hal.base import BackendOptions


@dataclass(frozen=True, kw_only=True)
class ElasticBand:
    """A virtual rope from ``anchor_m`` (world) to ``body``'s centre of mass, as in Unitree's
    simulator: force ``k·(d − L) − c·v`` along the rope, pulling only when ``d > L``."""

    body: str = "torso_link"
    anchor_m: tuple[float, float, float] = (0.0, 0.0, 3.0)
    rest_length_m: float = 0.0
    stiffness_n_per_m: float = 200.0
    damping_n_s_per_m: float = 100.0


@dataclass(frozen=True, kw_only=True)
class MujocoOptions(BackendOptions):
    """Emulator options. Noise values are standard deviations; latencies round to steps."""

    timestep_s: float = 0.002
    lockstep: bool = True
    elastic_band: ElasticBand | None = None
    q_noise_rad: float = 0.0
    dq_noise_rad_s: float = 0.0
    gyro_noise_rad_s: float = 0.0
    accel_noise_m_s2: float = 0.0
    quat_noise_rad: float = 0.0
    state_latency_s: float = 0.0
    command_latency_s: float = 0.0
    seed: int = 0
    initial_q_rad: Sequence[float] | None = None  # default: the config's standing pose
    initial_root_pos_m: Sequence[float] | None = None  # default: the config's
    initial_root_quat_wxyz: Sequence[float] | None = None
    ambient_temp_c: float = 35.0
    thermal_model: bool = True
    viewer: bool = False  # the passive viewer (needs a DISPLAY)
    body_table: str = DEFAULT_BODIES
    process: bool = True  # real time: physics in its own process (False: a thread in this one)

    def __post_init__(self) -> None:
        for name in ("lockstep", "process"):
            if not isinstance(getattr(self, name), bool):
                raise ConfigError(f"mujoco.{name} = {getattr(self, name)!r}: must be True or "
                                  "False")
        if not 0 < self.timestep_s <= 0.005:
            raise ConfigError(f"mujoco.timestep_s = {self.timestep_s}: must be in (0, 0.005] "
                              "(physics at >= 200 Hz)")
        for name in ("q_noise_rad", "dq_noise_rad_s", "gyro_noise_rad_s", "accel_noise_m_s2",
                     "quat_noise_rad", "state_latency_s", "command_latency_s"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"mujoco.{name} = {value}: must be a finite number >= 0")


def checked_push(force_n: Sequence[float], duration_s: float) -> np.ndarray:
    """A push's force (3,) N as floats, or a :class:`HalError` naming the bad argument (the
    in-process backend and the emulator process check pushes alike)."""
    force = np.asarray(force_n, dtype=np.float64)
    if force.shape != (3,) or not np.all(np.isfinite(force)):
        raise HalError(f"mujoco.push: force_n must be 3 finite numbers (N), got {force_n!r}")
    if not duration_s > 0:
        raise HalError(f"mujoco.push: duration_s = {duration_s}: must be > 0")
    return force
