"""Bounded seams: what a new chunk may ask of the tracker where it meets the reference.

A replan's first frame is meant to continue the measured prefix, and the ensemble
(:mod:`rbfm_sdk.runtime.chunks`) blends it in over a few ticks. After a command change the
demo planner does not continue its prefix: switched from "wave right hand" to "raise both
arms" its first frame has the left shoulder 2.42 rad from where the robot is, and the
crossfade's 8 ticks turn that into a 13.5 rad/s arm whip that the tracker overshoots
(21.7 rad/s measured) and the body's reaction trips the knee's velocity limit
(``docs/transitions.md``).

:class:`SeamLimiter` replaces such a seam with a jerk-limited transition (ruckig, all joints
time-synchronised) from the reference's own state at the seam — position, velocity and
acceleration of the last executed ticks — to the new chunk's state a few ticks later: its
position and velocity there, at rest acceleration. Where the new chunk moves faster than the
bounds (a walk's knee), a joint's bound is raised to what the chunk itself asks at the
landing, so a transition never brakes a motion that the planner plans. A transition
longer than the chunk lands on its last frame; the chunk covers the first part, and the
next replan (planned from the robot mid-way) meets a reference that still moves: its own
seam is bounded from there on, with velocity and acceleration continuous.

Which seams: those whose disagreement the ensemble could not absorb within the velocity
bound, ``|Δq_j| > max_vel_rad_s · (crossfade_ticks + 1) · dt`` on some joint (the
crossfade's added velocity). The demo planner's ordinary replans disagree by < 0.1 rad
(0.5 rad/s under the crossfade), so runs without a command change are unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rbfm_sdk import config_checks as check
from rbfm_sdk.motion import FPS


@dataclass(frozen=True, kw_only=True)
class TransitionConfig:
    """Bounds of a seam's transition, per joint (rad/s, rad/s², rad/s³). Defaults: the
    demo planner's own chunks move a joint at up to 1-4 rad/s (its "raise both arms"
    lifts the arms at ~1.2 rad/s, a walk's knee swings at ~4); 3 rad/s and 15 rad/s²
    bring the arms down from a raise (2.5 rad) in ~1 s, which the demo tracker follows
    without a fault; ``docs/transitions.md`` has the measurements."""

    max_vel_rad_s: float = 3.0
    max_acc_rad_s2: float = 15.0
    max_jerk_rad_s3: float = 150.0

    def __post_init__(self) -> None:
        for name in ("max_vel_rad_s", "max_acc_rad_s2", "max_jerk_rad_s3"):
            check.real("TransitionConfig", name, getattr(self, name), lo=0.0, lo_open=True)


class SeamLimiter:
    """Plans a seam's transition for ``n`` joints (see the module docstring). The ruckig
    generator and its input/trajectory objects are built once; :meth:`plan` is called
    only at a seam that needs it (a replan, never a tick)."""

    def __init__(self, n: int, config: TransitionConfig | None = None,
                 dt_s: float = 1.0 / FPS) -> None:
        import ruckig

        self.config = config if config is not None else TransitionConfig()
        self.n, self.dt_s = n, float(dt_s)
        self._ruckig = ruckig
        self._otg = ruckig.Ruckig(n)
        self._inp = ruckig.InputParameter(n)
        self._traj = ruckig.Trajectory(n)
        self._zeros = [0.0] * n
        self.last_duration_s = 0.0  # the last plan's transition (s)

    def needed(self, jump: np.ndarray, crossfade_ticks: int) -> bool:
        """Whether a seam disagreeing by ``jump`` ``(n,)`` rad needs a transition: the
        crossfade over ``crossfade_ticks`` would add more than the velocity bound."""
        limit = self.config.max_vel_rad_s * (crossfade_ticks + 1) * self.dt_s
        return bool(np.max(np.abs(jump)) > limit)

    def plan(self, q0: np.ndarray, dq0: np.ndarray, ddq0: np.ndarray,
             chunk: np.ndarray, out: np.ndarray) -> int:
        """The transition from ``(q0, dq0, ddq0)`` ``(n,)`` at the tick before the seam onto
        ``chunk`` ``(T, n)`` (the new joint frames, row 0 the seam's tick), written into
        ``out[:m]`` (``out`` ``(T, n)``); returns ``m``, the rows replaced: the landing row
        is ``m − 1``, where ``out`` equals ``chunk`` (or, for a transition longer than the
        chunk, ``m = T`` rows of it, still on the way)."""
        t_rows = chunk.shape[0]
        vel = np.gradient(chunk, self.dt_s, axis=0) if t_rows > 1 else np.zeros_like(chunk)
        land = 0
        need = 0
        for _ in range(8):  # the landing moves with the chunk: a few fixed-point steps
            duration = self._calculate(q0, dq0, ddq0, chunk[land], vel[land], 0.0)
            need = max(1, math.ceil(duration / self.dt_s - 1e-9))  # ticks, landing included
            if need <= land + 1 or land == t_rows - 1:
                break
            land = min(need - 1, t_rows - 1)
        ticks = max(need, land + 1)
        duration = self._calculate(q0, dq0, ddq0, chunk[land], vel[land], ticks * self.dt_s)
        self.last_duration_s = duration
        m = min(ticks, t_rows)
        for j in range(m):
            pos, _, _ = self._traj.at_time((j + 1) * self.dt_s)
            out[j] = pos
        if ticks == land + 1:
            out[land] = chunk[land]  # lands exactly (not to ruckig's rounding)
        return m

    def _calculate(self, q0: np.ndarray, dq0: np.ndarray, ddq0: np.ndarray,
                   q1: np.ndarray, dq1: np.ndarray, min_duration_s: float) -> float:
        c, inp = self.config, self._inp
        # a joint already moving faster (or a chunk that plans it so) keeps its own pace
        vmax = np.maximum(c.max_vel_rad_s, 1.05 * np.maximum(np.abs(dq0), np.abs(dq1)))
        amax = np.maximum(c.max_acc_rad_s2, 1.05 * np.abs(ddq0))
        inp.current_position = q0.tolist()
        inp.current_velocity = dq0.tolist()
        inp.current_acceleration = ddq0.tolist()
        inp.target_position = q1.tolist()
        inp.target_velocity = dq1.tolist()
        inp.target_acceleration = self._zeros
        inp.max_velocity = vmax.tolist()
        inp.max_acceleration = amax.tolist()
        inp.max_jerk = [c.max_jerk_rad_s3] * self.n
        inp.minimum_duration = min_duration_s if min_duration_s > 0 else None
        result = self._otg.calculate(inp, self._traj)
        if result not in (self._ruckig.Result.Working, self._ruckig.Result.Finished):
            raise ValueError(f"ruckig could not plan the seam's transition: {result!r}")
        return float(self._traj.duration)
