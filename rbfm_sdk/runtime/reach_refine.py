"""Reach refinement: the last decimetres of a reach closed by arm IK from the measured body.

The paper's planner alone brings the hand to the target (§3.2); ours brings it near: on the
1 m circle of ``bench_reaching`` a follow-tuned planner's palm came no nearer than
0.23–0.26 m without this stage (4 runs). It is not in the paper. When the target is within
``reach_m + fade_m`` of a shoulder, it moves that arm's
joints in the tracker's goal window toward an inverse-kinematics solution that puts the palm
(:data:`~rbfm_sdk.kinematics.HAND_POINT_M`) on the target, solved from the *measured* frame:
the body the arm hangs from as it is, not as planned, so a walk that lags its plan still
reaches. docs/reaching.md ("Reach refinement") has what it does to the reaching benchmarks.

Each tick, after the command is written, the loop calls :meth:`ReachRefiner.update` with the
measured frame and the target seen then; :meth:`ReachRefiner.apply` changes the goal
window of the next tick (the prefetched one, and an inline one alike: ``apply`` only reads
what ``update`` left, so the tracker's prepared work stays valid). The arm's weight is 1
within ``reach_m`` of the shoulder and 0 beyond ``reach_m + fade_m``, and it changes by at
most ``rate_per_s``; the solution moves by at most ``max_speed_rad_s`` per joint. Only the
shoulder and elbow joints of the nearer hand are touched (hysteresis ``switch_m``), inside
the joint limits, so the safety filter's clamp has nothing new to do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.types import RobotState
from rbfm_sdk.kinematics import G1HandKinematics
from rbfm_sdk.motion import FRAME_DIM

#: Per side (0 left, 1 right): shoulder pitch / roll / yaw and elbow, SDK order.
ARM = {0: np.array([15, 16, 17, 18]), 1: np.array([22, 23, 24, 25])}
SHOULDERS = ("left_shoulder_pitch_link", "right_shoulder_pitch_link")


@dataclass(frozen=True, kw_only=True)
class ReachRefineConfig:
    """``reach_m``: shoulder-to-target distance up to which the arm is fully refined (the
    G1's palm is 0.46 m from the shoulder pitch joint with the arm straight);
    ``fade_m``: the weight falls to 0 over this much farther. ``iters``: IK iterations per
    tick (warm-started from the last tick's solution). ``bearing_rad``: the target's bearing
    from the pelvis heading up to which the arm is fully refined, falling to 0 over
    ``bearing_fade_rad`` more: a target that passes to the side is for the planner to turn
    to (a palm held on it from the side let the demo planners stop turning and the target
    get away). ``bias_gain`` / ``bias_max_rad``: the
    share of the measured arm's IK step integrated per tick into the command, and its bound
    (the arm's PD sags under gravity; the expert corpus's reaches are recorded the same way)."""

    reach_m: float = 0.5
    fade_m: float = 0.2
    rate_per_s: float = 2.0
    max_speed_rad_s: float = 3.0
    switch_m: float = 0.08
    bearing_rad: float = 0.8
    bearing_fade_rad: float = 0.4
    iters: int = 3
    bias_gain: float = 0.05
    bias_max_rad: float = 0.4

    def __post_init__(self) -> None:
        for name in ("reach_m", "fade_m", "rate_per_s", "max_speed_rad_s", "bias_gain",
                     "bias_max_rad", "bearing_rad", "bearing_fade_rad"):
            value = getattr(self, name)
            if not (isinstance(value, (int, float)) and value > 0):
                raise ConfigError(f"ReachRefineConfig.{name} = {value!r}: must be > 0")
        if not (isinstance(self.switch_m, (int, float)) and self.switch_m >= 0):
            raise ConfigError(f"ReachRefineConfig.switch_m = {self.switch_m!r}: must be >= 0")
        if not (isinstance(self.iters, int) and 1 <= self.iters <= 20):
            raise ConfigError(f"ReachRefineConfig.iters = {self.iters!r}: must be in [1, 20]")


class ReachRefiner:
    """See the module docstring. ``target_now(state)``: the target seen at that state
    (world, (3,)) or ``None``. ``free_arm_share()``: the tracker's (its optional
    ``free_arm_share``, :class:`~rbfm_sdk.interfaces.Tracker`); the arm is driven to the
    refinement's weight times it."""

    def __init__(self, robot: RobotConfig, config: ReachRefineConfig,
                 target_now: Callable[[RobotState], np.ndarray | None],
                 free_arm_share: Callable[[], float], dt_s: float) -> None:
        self.config, self.target_now, self.free_arm_share = config, target_now, free_arm_share
        self.kin = G1HandKinematics(robot)
        self._shoulder_ids = [self.kin.model.body(n).id for n in SHOULDERS]
        self._dw = config.rate_per_s * dt_s
        self._dq = config.max_speed_rad_s * dt_s
        self.side = -1  # the refined arm, -1 before the first target in reach
        self.weight = 0.0  # by distance
        self.share = 0.0  # the weight times the tracker's free-arm share: what is applied
        self._q = np.zeros(ARM[0].size)  # the arm's kinematic solution (for self.side)
        self._bias = np.zeros(ARM[0].size)  # integrated measured error (for self.side)
        self._out = np.zeros(ARM[0].size)  # the arm's command: solution + bias, in limits
        self._lo, self._hi = np.asarray(robot.q_min), np.asarray(robot.q_max)
        self._posture = np.zeros(ARM[0].size)  # the plan's arm, as last applied
        self._f = np.zeros(FRAME_DIM)  # the measured frame with the solved arm
        self._pull = np.zeros(FRAME_DIM - 7)  # the IK's posture: the measured joints, plan's arm
        self.max_weight = 0.0  # the run's largest applied share (the summary's)

    def update(self, state: RobotState, frame: np.ndarray) -> None:
        """After the write: the target seen now against the measured ``frame`` (36-dim)."""
        target = self.target_now(state)
        cfg, kin = self.config, self.kin
        self.share = 0.0
        if target is None:
            self.weight = max(0.0, self.weight - self._dw)
            return
        kin.set_frame(frame)
        d = [float(np.linalg.norm(target - kin.data.xpos[b])) for b in self._shoulder_ids]
        near = int(np.argmin(d))
        handing_over = self.side >= 0 and near != self.side and \
            d[near] + cfg.switch_m < d[self.side]
        if self.side < 0 or (handing_over and self.weight <= 0.0):
            self.side = near  # the nearer arm takes over once the other is let go
            self._q[:] = frame[7:][ARM[near]]
            self._posture[:] = self._q
            self._bias[:] = 0.0
            handing_over = False
        side = self.side
        goal_w = 0.0 if handing_over else \
            float(np.clip((cfg.reach_m + cfg.fade_m - d[side]) / cfg.fade_m, 0.0, 1.0))
        bearing = abs(float(math3d.wrap_angle(
            np.arctan2(target[1] - frame[1], target[0] - frame[0]) - math3d.yaw(frame[3:7]))))
        goal_w *= float(np.clip((cfg.bearing_rad + cfg.bearing_fade_rad - bearing)
                                / cfg.bearing_fade_rad, 0.0, 1.0))
        self.weight += float(np.clip(goal_w - self.weight, -self._dw, self._dw))
        if self.weight <= 0.0:
            self._q[:] = frame[7:][ARM[side]]
            self._bias[:] = 0.0
            return
        self.share = self.weight * min(max(float(self.free_arm_share()), 0.0), 1.0)
        self.max_weight = max(self.max_weight, self.share)
        f = self._f
        np.copyto(f, frame)
        cols = ARM[side]
        f[7:][cols] = self._q
        posture = self._pull
        np.copyto(posture, frame[7:])
        posture[cols] = self._posture
        q = kin.solve_hand(f, side, target, posture, iters=cfg.iters, joints=cols).q[cols]
        self._q += np.clip(q - self._q, -self._dq, self._dq)
        # the measured arm's own step to the target, integrated: the PD sags under gravity
        measured = frame[7:][cols]
        step = kin.solve_hand(frame, side, target, posture, iters=cfg.iters, joints=cols).q[cols]
        self._bias = np.clip(self._bias + cfg.bias_gain * (step - measured),
                             -cfg.bias_max_rad, cfg.bias_max_rad)
        np.clip(self._q + self._bias, self._lo[cols], self._hi[cols], out=self._out)

    def release(self) -> None:
        """A tick the loop does not track the plan (HOLD, STOPPING): the arm is let go at the
        weight's rate, never dropped in one tick."""
        self.weight = max(0.0, self.weight - self._dw)
        self.share = min(self.share, self.weight)

    def apply(self, goals: np.ndarray) -> None:
        """The goal window ``(n, 36)`` with the refined arm blended in (in place)."""
        if self.side < 0:
            return
        cols = 7 + ARM[self.side]
        self._posture[:] = goals[0, cols]
        if self.share > 0.0:
            goals[:, cols] += self.share * (self._q - goals[:, cols])

    def command(self, q: np.ndarray) -> None:
        """The tracker's joint targets ``(29,)`` with the arm's command blended in (in
        place): the arm is driven to the solution, not left to the tracker's reading of it."""
        if self.side >= 0 and self.share > 0.0:
            cols = ARM[self.side]
            q[cols] += self.share * (self._out - q[cols])
