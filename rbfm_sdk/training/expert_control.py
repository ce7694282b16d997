"""The expert corpus's command programs and controllers: what the RL expert is told each
tick (heading-frame ``[vx, vy, wz]``) — velocity programs that start and end at a
standstill, a pursuit of a target, a hold of the pose where it stopped, a follow of a moving
target — and the moving targets a follow clip draws."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.motion import FPS

RAMP_S = 0.6  # command ramps up and down (smoothstep) over this long


def _smoothstep(u: np.ndarray) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * (3.0 - 2.0 * u)


def velocity_program(cmd: np.ndarray, stand0: int, hold: int, stand1: int,
                     cmd2: np.ndarray | None = None) -> np.ndarray:
    """Per-tick commands ``(T, 3)``: still, ramp up, hold (``cmd2`` from halfway), ramp down,
    still."""
    ramp = int(round(RAMP_S * FPS))
    n = stand0 + ramp + hold + ramp + stand1
    t = np.arange(n)
    env = (_smoothstep((t - stand0) / ramp)
           * (1.0 - _smoothstep((t - stand0 - ramp - hold) / ramp)))
    out = env[:, None] * cmd[None, :]
    if cmd2 is not None:
        half = stand0 + ramp + hold // 2
        blend = _smoothstep((t - half) / ramp)[:, None]
        out = env[:, None] * ((1.0 - blend) * cmd + blend * cmd2)
    return out


def pursuit_command(pos_xy: np.ndarray, yaw: float, target_xy: np.ndarray,
                    stop_radius_m: float) -> np.ndarray:
    """Heading-frame ``[vx, vy, wz]`` towards the target: turn towards it, walk while roughly
    facing it, slow down inside 1 m, zero within ``stop_radius_m``."""
    d = target_xy - pos_xy
    dist = float(np.hypot(*d))
    if dist < stop_radius_m:
        return np.zeros(3)
    bearing = float(math3d.wrap_angle(np.arctan2(d[1], d[0]) - yaw))
    wz = float(np.clip(1.5 * bearing, -0.8, 0.8))
    vx = float(np.clip(0.6 * (dist - stop_radius_m) + 0.15, 0.0, 0.5)) * max(
        0.0, np.cos(bearing))
    return np.array([vx, 0.0, wz])


def hold_command(pos_xy: np.ndarray, yaw: float, hold: np.ndarray) -> np.ndarray:
    """Heading-frame ``[vx, vy, wz]`` back to the pose ``hold`` = (x, y, yaw) where the
    pursuit stopped: a reaching arm shifts the balance, and the expert, left at a zero
    command, stepped away from the target (0.33 → 0.46–0.70 m in 3 trial clips, 3 s after
    the stop)."""
    d = hold[:2] - pos_xy
    c, s = np.cos(yaw), np.sin(yaw)
    v = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    if np.hypot(*v) < 0.05:
        v[:] = 0.0
    wz = float(math3d.wrap_angle(hold[2] - yaw))
    if abs(wz) < 0.15:
        wz = 0.0
    return np.array([*np.clip(1.5 * v, -0.3, 0.3), np.clip(1.5 * wz, -0.5, 0.5)])


def follow_command(pos_xy: np.ndarray, yaw: float, target_xy: np.ndarray,
                   target_vel_xy: np.ndarray, standoff_m: float) -> np.ndarray:
    """Heading-frame ``[vx, vy, wz]`` that keeps the pelvis ``standoff_m`` from a moving
    target and faces it: the target's velocity fed forward, the distance error fed back
    along the bearing, the heading turned to the bearing plus the bearing's own rate. While
    the target is well off to the side, the robot turns before it walks on."""
    d = target_xy - pos_xy
    dist = max(float(np.hypot(*d)), 1e-6)
    u = d / dist
    bearing = float(math3d.wrap_angle(np.arctan2(d[1], d[0]) - yaw))
    wz_ff = float(d[0] * target_vel_xy[1] - d[1] * target_vel_xy[0]) / dist ** 2
    wz = float(np.clip(1.5 * bearing + wz_ff, -0.8, 0.8))
    v_w = target_vel_xy + float(np.clip(0.8 * (dist - standoff_m), -0.3, 0.5)) * u
    c, s = np.cos(yaw), np.sin(yaw)
    vx = float(np.clip(c * v_w[0] + s * v_w[1], -0.3, 0.6))
    vy = float(np.clip(-s * v_w[0] + c * v_w[1], -0.35, 0.35))
    if abs(bearing) > 0.8:
        vx = min(vx, 0.1)
    return np.array([vx, vy, wz])


def moving_target(rng: np.random.Generator) -> Callable[[float], np.ndarray]:
    """A follow clip's target, ``t_s -> (3,)`` in the robot world of the clip's start (robot
    at the origin facing +x): a circle around the start, either way round (radius 0.8–1.5
    m, moving at 0.1–0.35 m/s), starting at any bearing (the robot turns to it first:
    targets only ahead taught a planner to let a target that passed it go); a small circle
    within arm's reach in front (centre 0.25–0.4 m ahead, radius 0.1–0.2 m, 0.03–0.1 m/s:
    the robot keeps its standoff and reaches, as ``bench_reaching``'s in-reach case asks; a
    planner that had only walking targets walked into it); or a random walk 1–2 m away
    (0.1–0.3 m/s) at any bearing."""
    from rbfm_sdk.localization.targets import Circle, RandomWalk

    z = float(rng.uniform(0.8, 1.1))
    kind = rng.uniform()
    if kind < 0.45 or kind >= 0.7:
        near = kind >= 0.7
        radius = float(rng.uniform(0.1, 0.2) if near else rng.uniform(0.8, 1.5))
        speed = float(rng.uniform(0.03, 0.1) if near else rng.uniform(0.1, 0.35))
        circle = Circle(radius=radius, period=2.0 * np.pi * radius / speed, z=z,
                        cx=float(rng.uniform(0.25, 0.4)) if near else 0.0,
                        phase=float(rng.uniform(-np.pi, np.pi)))
        sign = 1.0 if rng.uniform() < 0.5 else -1.0
        return lambda t_s: circle.position_at(sign * t_s)
    dist, ang = rng.uniform(1.0, 2.0), rng.uniform(-np.pi, np.pi)
    return RandomWalk(speed=float(rng.uniform(0.1, 0.3)), radius=0.6, z=z,
                      cx=float(dist * np.cos(ang)), cy=float(dist * np.sin(ang)),
                      seed=int(rng.integers(2 ** 31))).position_at
