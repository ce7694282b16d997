"""Velocity commands as references, and references as velocity commands.

A velocity-command policy and the planner–tracker pair go through the same loop, chunk
buffer and supervisor: the command ``[vx, vy, wz]`` (heading frame, m/s and rad/s) becomes a
36-dim reference — the commanded twist integrated as a unicycle from the robot's pose,
joints at the policy's default pose — and :class:`~rbfm_sdk.policies.tracker.PolicyTracker`
reads the twist back out of the reference window (:func:`twist_from_frames`). The same
estimate turns a *planner* chunk into the loco expert's command (issue 13: the expert labels
planner chunks from their root velocity in the heading frame).

:class:`~rbfm_sdk.runtime.reference.VelocityReference` (the runtime's side) plans the
command as chunks with :func:`integrate_twist`.
"""

from __future__ import annotations

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.motion import FPS, ROOT_QUAT

DT_S = 1.0 / FPS


def twist_from_frames(first: np.ndarray, last: np.ndarray, dt_s: float) -> np.ndarray:
    """``[vx, vy, wz]`` in the heading frame from two 36-dim frames ``dt_s`` apart, exact
    for a constant twist (the chord of a circular arc is rotated by half the turn and
    shortened by ``sinc``)."""
    yaw0 = float(math3d.yaw(first[ROOT_QUAT]))
    turn = float(math3d.wrap_angle(float(math3d.yaw(last[ROOT_QUAT])) - yaw0))
    d = last[0:2] - first[0:2]
    c, s = np.cos(yaw0 + 0.5 * turn), np.sin(yaw0 + 0.5 * turn)
    chord = np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])
    half = 0.5 * turn
    sinc = 1.0 if abs(half) < 1e-9 else np.sin(half) / half
    out = np.empty(3)
    out[:2] = chord / (dt_s * sinc)
    out[2] = turn / dt_s
    return out


def integrate_twist(x: float, y: float, yaw: float, twist: np.ndarray, n: int,
                    dt_s: float = DT_S) -> np.ndarray:
    """Poses ``(n, 3)`` ``[x, y, yaw]`` after 1 … n steps of a constant heading-frame twist
    (exact arcs, so :func:`twist_from_frames` recovers ``twist``)."""
    vx, vy, wz = (float(v) for v in twist)
    k = np.arange(1, n + 1) * dt_s
    yaws = yaw + wz * k
    if abs(wz) < 1e-9:
        c, s = np.cos(yaw), np.sin(yaw)
        px = x + (c * vx - s * vy) * k
        py = y + (s * vx + c * vy) * k
    else:  # ∫ R(yaw + wz t) v dt
        s1, c1 = np.sin(yaws) - np.sin(yaw), np.cos(yaws) - np.cos(yaw)
        px = x + (vx * s1 + vy * c1) / wz
        py = y + (-vx * c1 + vy * s1) / wz
    return np.stack([px, py, yaws], axis=1)
