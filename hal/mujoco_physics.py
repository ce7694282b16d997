"""The emulator's physics: the motor driver's law as MuJoCo evaluates it, and the pieces of
the physics step that are not the backend's bookkeeping (pushes, the elastic band, bodies,
poses).

The motor driver's law ``tau = clip(kp(q* − q) + kd(dq* − dq) + tau_ff, ±tau_max)`` is evaluated
by MuJoCo at **every physics step** (see :mod:`rbfm_sdk.g1_model`): an affine ``general``
actuator per joint carries ``kp(q* − q) + kd·dq* + tau_ff`` (``biasprm = [0, −kp, 0]``,
``ctrl = kp·q* + kd·dq* + tau_ff``) and the ``−kd·dq`` term is joint damping, which
``implicitfast`` integrates implicitly; before every step the actuator's force range is set to
``±tau_max + kd·dq`` so the *total* torque is clamped to ``±tau_max`` as the driver clamps it.
(The single-actuator form, ``biasprm = [0, −kp, −kd]``, is implicit only while unsaturated:
in damping mode a wrist moving at 4 rad/s saturates it and limit-cycles at ±25 N·m.)
``tau_est_nm`` is that total torque.

Physics rate: 2 ms (500 Hz) by default. It is the G1's low-level command rate used by
unitree_rl_gym's MuJoCo deploy (sim dt 0.002), ≥ 200 Hz as in the paper, gives 10 PD updates per
20 ms control tick, and keeps the stiffest joint (ankle pitch, kp 300 on ~0.008 kg·m² incl.
armature, ω·dt ≈ 0.4) well inside the stable range; 5 ms also works (``timestep_s``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import mujoco
import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, HalError
from rbfm_sdk.hal.mujoco_options import ElasticBand


@dataclass
class Push:
    """A force on a body's centre of mass until physics step ``end_step``."""

    body_id: int
    force_n: np.ndarray
    end_step: int


def band_force(model: Any, data: Any, band: ElasticBand | None, body: int) -> np.ndarray:
    """The elastic band's force (3,) N, world frame, on ``body``'s centre of mass now."""
    assert band is not None
    rope = np.asarray(band.anchor_m) - data.xipos[body]
    dist = float(np.linalg.norm(rope))
    if dist <= band.rest_length_m or dist < 1e-9:
        return np.zeros(3)
    u = rope / dist
    vel = np.zeros(6)
    mujoco.mj_objectVelocity(model, data, mujoco.mjtObj.mjOBJ_BODY, body, vel, 0)
    along = float(u @ vel[3:])
    return (band.stiffness_n_per_m * (dist - band.rest_length_m)
            - band.damping_n_s_per_m * along) * u


def feet_on_floor_z(model: Any, data: Any, soles: np.ndarray, q: np.ndarray,
                    quat: np.ndarray) -> float:
    """Pelvis height at which the lowest sole sphere (geoms ``soles``) touches the floor
    plane z = 0 (overwrites ``data.qpos`` and the kinematics)."""
    data.qpos[:] = np.concatenate([[0.0, 0.0, 0.0], quat, q])
    mujoco.mj_kinematics(model, data)
    return float(-(data.geom_xpos[soles, 2] - model.geom_size[soles, 0]).min())


def checked_q(robot: RobotConfig, q_rad: Sequence[float] | np.ndarray, what: str) -> np.ndarray:
    """``q_rad`` as float64 in SDK order, or a :class:`ConfigError` naming ``what``, the
    joint and its range."""
    q = np.asarray(q_rad, dtype=np.float64)
    r = robot
    if q.shape != (r.n_joints,):
        raise ConfigError(f"{what}: shape {q.shape}, expected ({r.n_joints},) in SDK order")
    bad = ~np.isfinite(q) | (q < r.q_min) | (q > r.q_max)
    if bad.any():
        i = int(np.flatnonzero(bad)[0])
        raise ConfigError(f"{what}[{i}] ({r.joint_names[i]}) = {q[i]:.6g}: outside "
                          f"[{r.q_min[i]:.6g}, {r.q_max[i]:.6g}]")
    return q


def checked_root(robot: RobotConfig, nv: int,
                 root_pos_m: Sequence[float] | np.ndarray | None,
                 root_quat_wxyz: Sequence[float] | np.ndarray | None,
                 qvel: Sequence[float] | np.ndarray | None,
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A reset's pelvis position, unit quaternion and ``nv`` velocities as float64 (``None``:
    the config's pose, at rest), or a :class:`HalError` naming the bad argument."""
    quat = np.asarray(robot.initial_root_quat_wxyz if root_quat_wxyz is None
                      else root_quat_wxyz, dtype=np.float64)
    pos = np.asarray(robot.initial_root_pos_m if root_pos_m is None else root_pos_m,
                     dtype=np.float64)
    if pos.shape != (3,) or quat.shape != (4,) or not np.isfinite([*pos, *quat]).all():
        raise HalError("mujoco.reset: root_pos_m must be 3 and root_quat_wxyz 4 finite "
                       f"numbers, got {root_pos_m!r}, {root_quat_wxyz!r}")
    quat = quat / np.linalg.norm(quat)
    vel = np.zeros(nv) if qvel is None else np.asarray(qvel, dtype=np.float64)
    if vel.shape != (nv,) or not np.isfinite(vel).all():
        raise HalError(f"mujoco.reset: qvel must be {nv} finite numbers, "
                       f"got shape {vel.shape}")
    return pos, quat, vel


def body_id(model: Any, name: str) -> int:
    """The id of body ``name``, or a :class:`HalError` listing the valid names."""
    bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, name)
    if bid <= 0:
        valid = [model.body(i).name for i in range(1, model.nbody)]
        raise HalError(f"mujoco: no body {name!r}; valid: {', '.join(valid)}")
    return bid
