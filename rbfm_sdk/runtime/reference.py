"""Plan sources without a planner: a given motion, or a velocity command.

:class:`ReferencePlayer` — open-loop tracking of a given motion: the paper's open-loop
baseline, and a tool for checking your own tracker (``rbfm-sdk run --reference motion.npz``).
It stands in for the :class:`~rbfm_sdk.runtime.replan.Replanner`: no planner runs. The first
request anchors the motion so that its first frame's heading frame (xy, yaw) coincides with
the robot's at that moment, and the motion plays from the next tick; every request then
delivers the next ``CHUNK_LEN`` frames by absolute tick, like a planner would. A ``blend_s``
lead-in (smoothstep on joints and position, slerp on orientation) takes the robot from its
measured pose to the motion's first frame, so the start is never a jump. After its last
frame the player repeats it (the robot holds the end pose).

:class:`VelocityReference` — a velocity policy's command ``[vx, vy, wz]`` as a reference
(``rbfm-sdk run --policy``): the commanded twist integrated as a unicycle from the robot's
pose, joints at the policy's default pose (:mod:`rbfm_sdk.policies.velocity`). Chunks
continue the previous chunk's integrated pose, not the measured one, so the reference is one
continuous trajectory: a robot that under- or overshoots its command never sees the
reference jump back to it (crossfading chunks anchored at different poses would read as a
spurious velocity). A command change is planned at once (the chunk buffer's crossfade then
blends the old twist into the new one).

Both answer a request at once (:class:`_Immediate`): the reply is collected on the next tick.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import CHUNK_LEN, FPS, FRAME_DIM, JOINTS, N_BUF, ROOT_QUAT
from rbfm_sdk.policies.velocity import integrate_twist
from rbfm_sdk.runtime.commands import CommandState
from rbfm_sdk.runtime.planner_worker import PlanReply
from rbfm_sdk.runtime.replan import Delivery


def load_reference(path: str | Path, *, fps: float | None = None,
                   quat_order: str | None = None) -> np.ndarray:
    """Frames ``(T, 36)`` (50 fps, world frame, wxyz, SDK joint order) from an ``.npz``
    holding ``frames`` — the corpus format (``rbfm-sdk train corpus``) — or any motion file
    the importers read (LAFAN1 CSV, GMR pickle, BeyondMimic npz), resampled to 50 fps and
    checked for plausibility before the robot plays it (finite, unit quaternions, joints
    within the robot's ranges, speeds, an upright start:
    :mod:`rbfm_sdk.motion_plausibility`). ``fps``, ``quat_order``: ``--fps`` and
    ``--quat-order``, what the user states of the file (else a sidecar ``FILE.json``, the
    file, the format's convention). Errors: :class:`ConfigError` naming ``--reference``."""
    from rbfm_sdk.motion_files import read_motion_frames

    try:
        return read_motion_frames(Path(path), fps=fps, quat_order=quat_order)
    except ValueError as exc:  # MotionFileError: the file, the frame, the value, the fix
        raise ConfigError(f"--reference {exc}") from exc


class _Immediate:
    """A plan source that answers each request at once: counters, the pending reply and
    ``collect`` of the :class:`~rbfm_sdk.runtime.replan.PlanSource` interface."""

    def __init__(self, n_buf: int) -> None:
        self._n_buf = n_buf
        self._pending: PlanReply | None = None
        self.requests = 0
        self.late_replies = 0
        self.dead = False

    @property
    def in_flight(self) -> bool:
        return self._pending is not None

    def _reply(self, k0: int, cmd_seq: int, chunk_w: np.ndarray) -> None:
        self.requests += 1
        self._pending = PlanReply(seq=self.requests, k0=k0, cmd_seq=cmd_seq, chunk_w=chunk_w)

    def collect(self, k: int) -> tuple[Delivery | None, str | None]:
        reply, self._pending = self._pending, None
        if reply is None:
            return None, None
        return Delivery(reply=reply, latency_s=0.0, latency_ticks=0), None


class ReferencePlayer(_Immediate):
    """Plays ``frames_w`` (see the module docstring)."""

    def __init__(self, frames_w: np.ndarray, n_buf: int = N_BUF, blend_s: float = 1.0) -> None:
        super().__init__(n_buf)
        self._frames = np.asarray(frames_w, dtype=np.float64)
        self._blend = max(1, int(round(blend_s * FPS)))
        self._start_tick: int | None = None  # the tick that plays frame 0

    def due(self, k: int, remaining: int, cmd_seq: int) -> bool:
        return self._pending is None and remaining < self._n_buf

    def submit(self, k0: int, prefix_w: np.ndarray, text: str | None,
               target_w: np.ndarray | None, cmd_seq: int) -> None:
        """The motion's frames for ticks ``k0+1 … k0+CHUNK_LEN`` (the first call anchors the
        motion at the newest measured frame's heading frame and starts it at ``k0+1``)."""
        if self._start_tick is None:
            origin, yaw = math3d.heading_frame(prefix_w[-1, 0:3], prefix_w[-1, 3:7])
            first_origin, first_yaw = math3d.heading_frame(self._frames[0, 0:3],
                                                           self._frames[0, 3:7])
            local = math3d.frames_to_heading(self._frames, first_origin, first_yaw)
            motion = math3d.frames_from_heading(local, origin, yaw)
            self._frames = np.concatenate([_lead_in(prefix_w[-1], motion[0], self._blend),
                                           motion])
            self._start_tick = k0 + 1
        first = k0 + 1 - self._start_tick
        idx = np.minimum(np.arange(first, first + CHUNK_LEN), len(self._frames) - 1)
        self._reply(k0, cmd_seq, self._frames[idx])


class VelocityReference(_Immediate):
    """Plans the commanded twist of ``commands.cmd_vel`` (see the module docstring).
    ``default_q``: the joints of every frame (the policy's default pose, SDK order);
    ``height_m``: the pelvis height of every frame (the policy ignores it). ``lookahead``:
    how far ahead of the current tick the tracker reads the reference; chunks are planned
    ``n_buf`` frames before that runs out (past the buffer's end the window repeats the last
    frame, which would read as a stop: one such tick reset the gait clock and bent a 0.5 m/s
    walk 45° off its course)."""

    def __init__(self, commands: CommandState, default_q: np.ndarray, height_m: float,
                 n_buf: int = N_BUF, lookahead: int = 0) -> None:
        super().__init__(n_buf + lookahead)
        self.commands = commands
        self._q = np.asarray(default_q, dtype=np.float64)
        self._z = float(height_m)
        self._last: tuple[int, np.ndarray] | None = None  # (first tick, poses (CHUNK_LEN, 3))
        self._planned_seq = -1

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
        self._reply(k0, cmd_seq, chunk)


def _lead_in(start: np.ndarray, end: np.ndarray, n: int) -> np.ndarray:
    """``n`` frames from ``start`` towards ``end`` (exclusive), smoothstep-timed."""
    u = np.arange(n) / n
    w = u * u * (3.0 - 2.0 * u)
    frames = (1.0 - w)[:, None] * start + w[:, None] * end
    frames[:, ROOT_QUAT] = math3d.slerp(np.broadcast_to(start[ROOT_QUAT], (n, 4)),
                                        np.broadcast_to(end[ROOT_QUAT], (n, 4)), w)
    return frames
