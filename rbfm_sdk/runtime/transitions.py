"""Bounded seams: what a new chunk may ask of the tracker where it meets the reference.

A replan's first frame is meant to continue the measured prefix, and the ensemble
(:mod:`rbfm_sdk.runtime.chunks`) blends it in over a few ticks. After a command change the
demo planner does not continue its prefix: switched from "wave right hand" to "raise both
arms" its first frame has the left shoulder 2.42 rad from where the robot is, and the
crossfade's 8 ticks turn that into a 13.5 rad/s arm whip that the tracker overshoots
(21.7 rad/s measured) and the body's reaction trips the knee's velocity limit
(``docs/transitions.md``).

:class:`SeamLimiter` replaces such a seam with a jerk-limited transition (ruckig, all joints
time-synchronised) from the reference's own state at the seam — the position and velocity
of the last executed ticks, their acceleration clipped into the bound — to the new chunk's
state a few ticks later: its position and velocity there, at rest acceleration. Where the
new chunk moves faster than the bound (a walk's knee), a joint's velocity bound is raised to
what the chunk itself asks at the landing, so a transition never brakes a motion that the
planner plans. A transition that would leave the span of its start and the chunk by more
than braking from the start velocity takes is refused (``ValueError``; the buffer then
blends the seam as it comes and counts it). A transition
longer than the chunk lands on its last frame; the chunk covers the first part, and the
next replan (planned from the robot mid-way) meets a reference that still moves: its own
seam is bounded from there on, its velocity continuous.

Which seams: those whose disagreement the ensemble could not absorb within the velocity
bound, ``|Δq_j| > max_vel_rad_s · (crossfade_ticks + 1) · dt`` on some joint (the
crossfade's added velocity), and for the first chunk of a new command (its tag differs
from the prediction it meets) within ``switch_vel_rad_s``. The demo planner's replans of one
command disagree by < 0.1 rad standing and up to 0.39 rad walking, under the first bound,
so runs without a command change are unchanged.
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
    # the most the first chunk of a new command may add to a joint's velocity under the
    # crossfade before its seam is bounded (a replan of the same command: max_vel_rad_s).
    # The demo walk's own replans disagree by up to 0.39 rad (2.2 rad/s under the
    # crossfade), so a same-command seam is left alone below 3 rad/s; stand still -> walk
    # to a target, a 0.36 rad seam (2 rad/s) blended as it came, threw the robot up 9 cm
    # under the BFM and it fell (docs/transitions.md)
    switch_vel_rad_s: float = 1.5

    def __post_init__(self) -> None:
        for name in ("max_vel_rad_s", "max_acc_rad_s2", "max_jerk_rad_s3",
                     "switch_vel_rad_s"):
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

    def needed(self, jump: np.ndarray, crossfade_ticks: int, switch: bool = False) -> bool:
        """Whether a seam disagreeing by ``jump`` ``(n,)`` rad needs a transition: the
        crossfade over ``crossfade_ticks`` would add more than the velocity bound (for the
        first chunk of a new command, ``switch``: more than ``switch_vel_rad_s``)."""
        c = self.config
        v = min(c.switch_vel_rad_s, c.max_vel_rad_s) if switch else c.max_vel_rad_s
        return bool(np.max(np.abs(jump)) > v * (crossfade_ticks + 1) * self.dt_s)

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
        self._check_span(q0, dq0, chunk, out[:m])
        if ticks == land + 1:
            out[land] = chunk[land]  # lands exactly (not to ruckig's rounding)
        return m

    def _check_span(self, q0: np.ndarray, dq0: np.ndarray, chunk: np.ndarray,
                    path: np.ndarray) -> None:
        """Raise ``ValueError`` if ``path`` leaves the span of ``q0`` and ``chunk`` by more
        than braking from ``dq0`` can take (with margin): a transition that runs away. A
        joint stretched to the others' duration ``T`` may brake gently, over up to
        ``v·T/2`` (its velocity falling linearly over the whole transition), ``v`` the
        start speed plus what the start acceleration (at most the bound) adds before the
        jerk bound brings it down."""
        c = self.config
        v = np.abs(dq0) + c.max_acc_rad_s2 ** 2 / (2.0 * c.max_jerk_rad_s3)
        t_s = self.last_duration_s
        slack = v * (0.5 * t_s + v / c.max_acc_rad_s2 + 2.0 * c.max_acc_rad_s2
                     / c.max_jerk_rad_s3) + 0.05
        lo = np.minimum(q0, chunk.min(axis=0)) - slack
        hi = np.maximum(q0, chunk.max(axis=0)) + slack
        if not (np.all(np.isfinite(path)) and np.all(path >= lo) and np.all(path <= hi)):
            raise ValueError("the seam's transition leaves the span of its start and chunk")

    def _calculate(self, q0: np.ndarray, dq0: np.ndarray, ddq0: np.ndarray,
                   q1: np.ndarray, dq1: np.ndarray, min_duration_s: float) -> float:
        c, inp = self.config, self._inp
        # a joint already moving faster (or a chunk that plans it so) keeps its own pace
        vmax = np.maximum(c.max_vel_rad_s, 1.05 * np.maximum(np.abs(dq0), np.abs(dq1)))
        # the start acceleration within the bound: a 50 Hz reference's second difference
        # is noisy (a walk's knee: hundreds of rad/s²), and braking 250 rad/s² at the jerk
        # bound takes 1.7 s, over which the joint runs away by tens of radians
        a_lim = c.max_acc_rad_s2
        inp.current_position = q0.tolist()
        inp.current_velocity = dq0.tolist()
        inp.current_acceleration = np.clip(ddq0, -a_lim, a_lim).tolist()
        inp.target_position = q1.tolist()
        inp.target_velocity = dq1.tolist()
        inp.target_acceleration = self._zeros
        inp.max_velocity = vmax.tolist()
        inp.max_acceleration = [a_lim] * self.n
        inp.max_jerk = [c.max_jerk_rad_s3] * self.n
        inp.minimum_duration = min_duration_s if min_duration_s > 0 else None
        result = self._otg.calculate(inp, self._traj)
        if result not in (self._ruckig.Result.Working, self._ruckig.Result.Finished):
            raise ValueError(f"ruckig could not plan the seam's transition: {result!r}")
        return float(self._traj.duration)
