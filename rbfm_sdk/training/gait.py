"""Kinematic gait planning for the synthetic corpus: footsteps, swing feet, ZMP and CoM.

Given a per-frame body-frame velocity command ``(vx, vy, wz)`` the planner integrates a
nominal pelvis path, places alternating footsteps where that path will be at the landing
foot's mid-stance, interpolates swing feet (min-jerk horizontally, a smooth bump in
height, zero velocity at lift-off and touchdown), and derives the CoM from the zero-moment
point reference by the linear inverted pendulum ``c − (z_c / g) c̈ = p`` solved as a
boundary-value problem (Kajita et al. 2003, the offline form of preview control). With the
CoM over the support this way, the curation's inverse dynamics find most walks balanced.

All arrays are world frame, z up; ``N`` frames at ``dt_s``; feet are the ankle-roll frames.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d

G = 9.81
SOLE_CENTER_X_M = 0.035  # sole centre ahead of the ankle (sole spans -0.055..0.125)


@dataclass(frozen=True, kw_only=True)
class GaitParams:
    step_s: float = 0.45  # one step: double support + swing
    swing_frac: float = 0.75
    half_width_m: float = 0.1185  # lateral foot offset from the pelvis path
    swing_height_m: float = 0.07
    com_height_m: float = 0.68


@dataclass(frozen=True, kw_only=True)
class GaitPlan:
    foot_pos: np.ndarray  # (N, 2, 3) ankle frames (left, right)
    foot_yaw: np.ndarray  # (N, 2)
    contact: np.ndarray  # (N, 2) bool
    com_xy: np.ndarray  # (N, 2)
    zmp_xy: np.ndarray  # (N, 2) reference
    yaw: np.ndarray  # (N,) nominal heading
    path_xy: np.ndarray  # (N, 2) nominal pelvis path
    n_steps: int


def integrate_path(cmd: np.ndarray, start_xy: np.ndarray, start_yaw: float,
                   dt_s: float) -> tuple[np.ndarray, np.ndarray]:
    """Unicycle integration of body-frame ``cmd`` ``(N, 3)`` → ``(xy (N, 2), yaw (N,))``."""
    yaw = start_yaw + np.concatenate([[0.0], np.cumsum(cmd[:-1, 2]) * dt_s])
    c, s = np.cos(yaw), np.sin(yaw)
    vel = np.stack([c * cmd[:, 0] - s * cmd[:, 1], s * cmd[:, 0] + c * cmd[:, 1]], axis=-1)
    xy = start_xy + np.concatenate([[[0.0, 0.0]], np.cumsum(vel[:-1], axis=0) * dt_s])
    return xy, yaw


def _stance_xy(xy: np.ndarray, yaw: float, side: int, half_width: float) -> np.ndarray:
    lateral = half_width if side == 0 else -half_width
    return xy + np.array([-np.sin(yaw) * lateral, np.cos(yaw) * lateral])


def _sole_center(xy: np.ndarray, yaw: float, dx: float = SOLE_CENTER_X_M) -> np.ndarray:
    return xy + dx * np.array([np.cos(yaw), np.sin(yaw)])


def solve_lipm(zmp: np.ndarray, com_height_m: float, dt_s: float) -> np.ndarray:
    """CoM ``(N, 2)`` with ``c − (z/g) c̈ = zmp`` and ``c = zmp`` at both ends (Thomas)."""
    n = zmp.shape[0]
    a = com_height_m / (G * dt_s * dt_s)
    if n < 3:
        return zmp.copy()
    lower = np.full(n, -a)
    diag = np.full(n, 1.0 + 2.0 * a)
    upper = np.full(n, -a)
    rhs = zmp.astype(np.float64).copy()
    diag[0] = diag[-1] = 1.0
    upper[0] = lower[-1] = 0.0
    cp = np.zeros(n)
    dp = np.zeros_like(rhs)
    cp[0], dp[0] = upper[0] / diag[0], rhs[0] / diag[0]
    for i in range(1, n):
        m = diag[i] - lower[i] * cp[i - 1]
        cp[i] = upper[i] / m
        dp[i] = (rhs[i] - lower[i] * dp[i - 1]) / m
    out = np.zeros_like(rhs)
    out[-1] = dp[-1]
    for i in range(n - 2, -1, -1):
        out[i] = dp[i] - cp[i] * out[i + 1]
    return out


def _active(cmd: np.ndarray) -> np.ndarray:
    return (np.abs(cmd[:, 0]) + np.abs(cmd[:, 1]) > 0.02) | (np.abs(cmd[:, 2]) > 0.05)


def plan_gait(cmd: np.ndarray, start_xy: np.ndarray, start_yaw: float, params: GaitParams,
              dt_s: float, first_foot: int = 0) -> GaitPlan:
    """Footsteps, swing feet, ZMP and CoM for the command ``(N, 3)``."""
    n = cmd.shape[0]
    xy, yaw = integrate_path(cmd, np.asarray(start_xy, np.float64), start_yaw, dt_s)
    active = _active(cmd)
    n_ds = max(1, round(params.step_s * (1.0 - params.swing_frac) / dt_s))
    n_sw = max(2, round(params.step_s * params.swing_frac / dt_s))
    w = params.half_width_m
    feet = [(_stance_xy(xy[0], yaw[0], s, w), float(yaw[0])) for s in (0, 1)]
    foot_xy = np.zeros((n, 2, 2))
    foot_yaw = np.zeros((n, 2))
    foot_z = np.zeros((n, 2))
    contact = np.ones((n, 2), dtype=bool)
    mid0 = 0.5 * (_sole_center(*feet[0]) + _sole_center(*feet[1]))
    keys: list[tuple[int, np.ndarray]] = [(0, mid0)]
    filled = [0, 0]  # next frame to fill per foot
    i, side, n_steps, walking = 0, first_foot, 0, False

    def settled(k: int) -> bool:
        return all(np.linalg.norm(feet[s][0] - _stance_xy(xy[k], yaw[k], s, w)) < 0.015
                   and abs(math3d.wrap_angle(feet[s][1] - yaw[k])) < 0.05 for s in (0, 1))

    while i < n - n_ds - n_sw:
        window = active[i:i + n_ds + n_sw].any()
        if not window and settled(i):
            if walking:  # move the ZMP back between the feet
                mid = 0.5 * (_sole_center(*feet[0]) + _sole_center(*feet[1]))
                keys.append((min(n - 1, i + 2 * n_ds), mid))
                walking = False
            nxt = np.flatnonzero(active[i:])
            if nxt.size == 0:
                break
            i += int(nxt[0])
            side = _lead_foot(cmd[i], first_foot)
            continue
        if not walking:
            keys.append((i, keys[-1][1]))
            walking = True
        lift, land = i + n_ds, i + n_ds + n_sw
        stance = 1 - side
        keys.append((lift, _sole_center(*feet[stance], dx=0.01)))
        keys.append((land, _sole_center(*feet[stance], dx=0.06)))
        m = min(n - 1, land + n_ds + n_sw // 2)
        new = (_stance_xy(xy[m], yaw[m], side, w), float(yaw[m]))
        for s in (0, 1):  # hold feet up to lift-off
            foot_xy[filled[s]:lift, s] = feet[s][0]
            foot_yaw[filled[s]:lift, s] = feet[s][1]
            filled[s] = lift
        u = (np.arange(lift, land) - lift + 1) / n_sw
        blend = u ** 3 * (10 - 15 * u + 6 * u * u)
        foot_xy[lift:land, side] = (1 - blend)[:, None] * feet[side][0] + blend[:, None] * new[0]
        turn = math3d.wrap_angle(new[1] - feet[side][1])
        foot_yaw[lift:land, side] = feet[side][1] + blend * turn
        foot_z[lift:land, side] = params.swing_height_m * 16 * u * u * (1 - u) ** 2
        contact[lift:land - 1, side] = False
        filled[side] = land
        feet[side] = (new[0], feet[side][1] + math3d.wrap_angle(new[1] - feet[side][1]))
        side, i, n_steps = stance, land, n_steps + 1
    for s in (0, 1):
        foot_xy[filled[s]:, s] = feet[s][0]
        foot_yaw[filled[s]:, s] = feet[s][1]
    if walking:
        keys.append((min(n - 1, i + 2 * n_ds),
                     0.5 * (_sole_center(*feet[0]) + _sole_center(*feet[1]))))
    zmp = _interp_keys(keys, n)
    com = solve_lipm(zmp, params.com_height_m, dt_s)
    pos = np.concatenate([foot_xy, foot_z[..., None]], axis=-1)
    return GaitPlan(foot_pos=pos, foot_yaw=foot_yaw, contact=contact, com_xy=com, zmp_xy=zmp,
                    yaw=yaw, path_xy=xy, n_steps=n_steps)


def _lead_foot(c: np.ndarray, default: int) -> int:
    if abs(c[1]) > 0.05:
        return 0 if c[1] > 0 else 1
    if abs(c[2]) > 0.1:
        return 0 if c[2] > 0 else 1
    return default


def _interp_keys(keys: list[tuple[int, np.ndarray]], n: int) -> np.ndarray:
    idx = np.array([k for k, _ in keys], dtype=np.float64)
    val = np.stack([v for _, v in keys])
    order = np.argsort(idx, kind="stable")
    idx, val = idx[order], val[order]
    t = np.arange(n, dtype=np.float64)
    return np.stack([np.interp(t, idx, val[:, d]) for d in range(2)], axis=-1)


def heading_quat(yaw: np.ndarray, pitch: np.ndarray | float = 0.0,
                 roll: np.ndarray | float = 0.0) -> np.ndarray:
    """Pelvis orientation ``(N, 4)`` wxyz: yaw, then pitch about the body y, roll about x."""
    yaw = np.asarray(yaw, np.float64)
    qy = math3d.from_yaw(yaw)
    qp = math3d.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.broadcast_to(pitch, yaw.shape))
    qr = math3d.from_axis_angle(np.array([1.0, 0.0, 0.0]), np.broadcast_to(roll, yaw.shape))
    return math3d.mul(qy, math3d.mul(qp, qr))
