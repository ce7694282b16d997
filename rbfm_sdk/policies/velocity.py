"""Velocity commands as references, and references as velocity commands.

A velocity-command policy and the planner–tracker pair go through the same loop, chunk
buffer and supervisor: the command ``[vx, vy, wz]`` (heading frame, m/s and rad/s) becomes a
36-dim reference — the commanded twist integrated as a unicycle from the robot's pose,
joints at the policy's default pose — and :class:`~rbfm_sdk.policies.tracker.PolicyTracker`
reads the twist back out of the reference window (:func:`twist_from_frames`). The same
estimate turns a *planner* chunk into the loco expert's command (issue 13: the expert labels
planner chunks from their root velocity in the heading frame).

:class:`VelocityReference` stands in for the planner's
:class:`~rbfm_sdk.runtime.replan.Replanner` (``due`` / ``submit`` / ``collect``). Chunks
continue the previous chunk's integrated pose, not the measured one, so the reference is one
continuous trajectory: a robot that under- or overshoots its command never sees the
reference jump back to it (crossfading chunks anchored at different poses would read as a
spurious velocity). A command change is planned at once (the chunk buffer's crossfade then
blends the old twist into the new one).
"""

from __future__ import annotations

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.motion import CHUNK_LEN, FPS, FRAME_DIM, JOINTS, N_BUF, ROOT_QUAT
from rbfm_sdk.runtime.commands import CommandState
from rbfm_sdk.runtime.planner_worker import PlanReply
from rbfm_sdk.runtime.replan import Delivery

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


class VelocityReference:
    """The replanner interface, planning the commanded twist (see the module docstring).
    ``default_q``: the joints of every frame (the policy's default pose, SDK order);
    ``height_m``: the pelvis height of every frame (the policy ignores it). ``lookahead``:
    how far ahead of the current tick the tracker reads the reference; chunks are planned
    ``n_buf`` frames before that runs out (past the buffer's end the window repeats the last
    frame, which would read as a stop: one such tick reset the gait clock and bent a 0.5 m/s
    walk 45° off its course)."""

    def __init__(self, commands: CommandState, default_q: np.ndarray, height_m: float,
                 n_buf: int = N_BUF, lookahead: int = 0) -> None:
        self.commands = commands
        self._q = np.asarray(default_q, dtype=np.float64)
        self._z = float(height_m)
        self._n_buf = n_buf + lookahead
        self._last: tuple[int, np.ndarray] | None = None  # (first tick, poses (CHUNK_LEN, 3))
        self._planned_seq = -1
        self._pending: PlanReply | None = None
        self.requests = 0
        self.late_replies = 0
        self.dead = False

    @property
    def in_flight(self) -> bool:
        return self._pending is not None

    def due(self, k: int, remaining: int, cmd_seq: int) -> bool:
        return self._pending is None and (remaining < self._n_buf
                                          or cmd_seq != self._planned_seq)

    def _pose_at(self, k: int, prefix_w: np.ndarray) -> tuple[float, float, float]:
        if self._last is not None:
            first, poses = self._last
            i = k - first
            if 0 <= i < len(poses):
                return float(poses[i, 0]), float(poses[i, 1]), float(poses[i, 2])
        newest = prefix_w[-1]
        return (float(newest[0]), float(newest[1]), float(math3d.yaw(newest[ROOT_QUAT])))

    def submit(self, k0: int, prefix_w: np.ndarray, text: str | None,
               target_w: np.ndarray | None, cmd_seq: int) -> None:
        """The commanded twist for ticks ``k0+1 … k0+CHUNK_LEN``, continuing the previous
        chunk's pose at ``k0`` (the measured pose when there is none)."""
        x, y, yaw = self._pose_at(k0, prefix_w)
        poses = integrate_twist(x, y, yaw, self.commands.cmd_vel, CHUNK_LEN)
        chunk = np.zeros((CHUNK_LEN, FRAME_DIM))
        chunk[:, 0] = poses[:, 0]
        chunk[:, 1] = poses[:, 1]
        chunk[:, 2] = self._z
        chunk[:, ROOT_QUAT] = math3d.from_yaw(poses[:, 2])
        chunk[:, JOINTS] = self._q
        self._last = (k0 + 1, poses)
        self._planned_seq = cmd_seq
        self.requests += 1
        self._pending = PlanReply(seq=self.requests, k0=k0, cmd_seq=cmd_seq, chunk_w=chunk)

    def collect(self, k: int) -> tuple[Delivery | None, str | None]:
        reply, self._pending = self._pending, None
        if reply is None:
            return None, None
        return Delivery(reply=reply, latency_s=0.0, latency_ticks=0), None
