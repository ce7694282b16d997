"""A tracker that hands locomotion to an RL expert: the BFM tracker for whole-body skills,
the loco expert while the reference walks or turns, blended across the switch.

The demo BFM tracker was distilled on a CPU from a model-based teacher that cannot step
(README, "What the demo bundle can and cannot do"): it holds gestures, raises, squats and
bows, but every closed-loop walk fell within seconds. holosoma's RL policy walks, turns and
absorbs pushes, but only knows velocity commands. :class:`GaitBlendTracker` runs both on
every tick (so each keeps its own history and clock) and mixes their commands by how much
the reference moves — the planned root twist in the heading frame, read over the next
0.2 s (:class:`~rbfm_sdk.policies.tracker.PolicyTracker`):

* the weight ``α`` of the expert rises towards 1 once the filtered twist has been above
  ``walk_on_m_s`` / ``turn_on_rad_s`` — or the reference has stepped: a planned sole
  ``step_on_m`` above the other, at the current frame or ``TWIST_WINDOW`` ahead, within the
  last ``step_hold_s`` — for ``engage_s`` (a stationary skill's chunk that lurches for a tick
  is not a walk). Speed alone missed slow sidesteps: the planner's "walk to the left" from a
  standstill steps at 0.05 m/s, under ``walk_on_m_s``, and the BFM's own sidestep stumbled
  right. ``α`` falls towards 0 only once the reference has been
  below the ``off`` share of them *and* the pelvis speed below ``settled_m_s`` for
  ``settle_s`` (stopping a walk is locomotion too: handing a still-moving robot to the BFM
  at the end of a 20 s "walk forward" felled it in STOPPING), at ``1 / fade_s`` per second;
* a robot whose pelvis moves faster than ``rescue_m_s`` while the expert is not in charge is
  stumbling (a push, or the BFM losing its balance): the expert takes over at once with a
  zero command — its stand mode steps to catch the robot — fading in over ``rescue_fade_s``
  instead of ``fade_s`` (a slow hand-over let a drifting robot fall), and hands back once settled
  (not in the first ``rescue_after_s`` after a reset: the demo BFM's engagement from the
  start-up ramp moves the pelvis at up to ~0.3 m/s for a few ticks, and is no stumble).
  The rescue is checked whatever the reference does: handed back from the expert's crouched
  stand, the BFM lurched forward just as the planner's next chunk began to move, and waiting
  ``engage_s`` for that walk felled the robot (1 m circle bench, seed 5, 22 s).
  The pelvis speed is low-passed over ``speed_filter_s``: with the emulated mocap stream the
  localised velocity is off by 0.07 m/s (p50) / 0.19 m/s (p99) from the truth, and raw it
  triggered false rescues (the expert then held the arms down: 2 of 10 in-reach runs
  failed). The speed is the root source's (the emulator's truth, or localisation); a robot
  with neither reports zero, and then only the reference decides. While the source has
  lost the pelvis (``RootPose.held``) the speed is unknown: it keeps its last value and
  the expert is not handed back;
* with ``arms="tracker"`` (the default) the arm joints (shoulders, elbows, wrists) stay
  with the skills tracker whatever ``α`` is, and the expert observes its own last arm
  targets at rest in place of the measured arms (as the recorded expert reaches do: an arm
  the policy never saw move must not make it react); ``"expert"`` blends every joint;
* the two PD laws are blended in torque, not in targets (they have different gains):
  ``kp = α kp_e + (1−α) kp_t``, ``kd`` likewise, ``q* = (α kp_e q_e + (1−α) kp_t q_t) / kp``,
  so the commanded torque is exactly the blend of the two controllers' torques.

This is the label source issue 13 asks DAgger to distil into one BFM (the expert labels
locomotion frames, the BFM / teacher the stationary ones). Until that distillation exists,
bundles opt into the blend with a ``locomotion_expert`` entry in their manifest.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import cast

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.dynamics import ReferenceDynamics
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.interfaces import (
    ArmSharing,
    GoalPreparing,
    Staged,
    StagedTracker,
    StageLapping,
    TargetAware,
    Tracker,
    TrackerLaps,
    run_staged,
)
from rbfm_sdk.motion import FPS, FRAME_DIM
from rbfm_sdk.policies.tracker import PolicyTracker


@dataclass(frozen=True, kw_only=True)
class BlendConfig:
    """When the expert takes over. Defaults: the demo planner's standing chunks wobble at
    a few cm/s of root speed; its walking chunks move at 0.2–0.3 m/s, its approach to a
    target at ~0.1 m/s (which the BFM alone cannot walk: at 0.12 the robot shuffled under
    the BFM towards a 1 m target and fell sideways)."""

    walk_on_m_s: float = 0.08
    turn_on_rad_s: float = 0.3
    off: float = 0.5  # the stationary threshold as a share of the "on" thresholds
    fade_s: float = 0.4
    engage_s: float = 0.3
    settle_s: float = 1.0
    rescue_m_s: float = 0.3
    rescue_after_s: float = 0.5
    rescue_fade_s: float = 0.1
    settled_m_s: float = 0.15
    speed_filter_s: float = 0.1
    step_on_m: float = 0.03  # the demo planner's standing chunks keep the soles within 1 cm
    step_hold_s: float = 0.5  # a step's double support is still a walk
    # Who holds the arms while the expert walks: "tracker" or "expert". Measured on the demo
    # bundle: with "tracker" the closed loop moved as asked in 33/33 runs (31/33 with
    # "expert": "raise both arms" drifted) and open-loop corpus walks with pushes passed
    # 18/20 over two fresh corpora (the first: 10/10, against 7/10 with the expert's own arm
    # swing, which failed the 100 mm MPJPE criterion).
    arms: str = "tracker"
    # The share of the reference's turn the expert is asked for, on top of the spec's
    # calibrated follow_gain. The planner continues the turn it sees in the measured prefix,
    # so the turn is a loop: sent the whole of it, the robot's small planned turns grew
    # ("walk to the left" turned 2.3-3.2 rad in 20 s, "walk forward" curved out of its
    # ±60° cone in 1 of 3 runs). Measured, `benchmarks/bench_closed_loop.py`: 0.6 turns the
    # robot at ~0.6 of the reference and every walk and turn moved as asked (15/15).
    turn_follow: float = 0.6
    # The share while the planner is given a target. The target's bearing closes the turn
    # (the planner turns to where the target is, not on from its prefix), so the expert is
    # sent the planned turn whole. Measured on the 1 m circle (`benchmarks/bench_reaching.py`,
    # 10 runs, the demo planner): 0.6 trailed the target by more than the arm reaches.
    turn_follow_target: float = 1.0

    def __post_init__(self) -> None:
        for name in ("walk_on_m_s", "turn_on_rad_s", "fade_s", "engage_s", "settle_s",
                     "rescue_m_s", "rescue_after_s", "rescue_fade_s", "settled_m_s",
                     "speed_filter_s", "step_on_m", "step_hold_s"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and v > 0):
                raise ConfigError(f"locomotion_expert.{name} = {v!r}: must be a number > 0")
        if not 0 < self.off < 1:
            raise ConfigError(f"locomotion_expert.off = {self.off!r}: must be in (0, 1)")
        for name in ("turn_follow", "turn_follow_target"):
            v = getattr(self, name)
            if not (isinstance(v, int | float) and 0 < v <= 1):
                raise ConfigError(f"locomotion_expert.{name} = {v!r}: must be in (0, 1]")
        if self.arms not in ("expert", "tracker"):
            raise ConfigError(f"locomotion_expert.arms = {self.arms!r}: must be 'expert' or "
                              "'tracker'")


class GaitBlendTracker(GoalPreparing, TargetAware, ArmSharing, StageLapping):
    """See the module docstring. ``alpha``: the expert's weight on the latest tick."""

    def __init__(self, skills: Tracker, expert: PolicyTracker,
                 config: BlendConfig | None = None, *, feet: ReferenceDynamics) -> None:
        self.skills, self.expert, self._feet = skills, expert, feet
        # once, not per tick: a runtime-checkable Protocol's isinstance walks its members
        self._skills_staged = isinstance(skills, StagedTracker)
        self.config = config if config is not None else BlendConfig()
        for name, kp in (("tracker", skills.kp_nm_per_rad), ("expert", expert.kp_nm_per_rad)):
            if not np.all(np.asarray(kp) > 0):
                raise ConfigError(f"locomotion_expert: the {name}'s kp must be > 0 on every "
                                  f"joint (the torque blend divides by the blended stiffness)")
        offsets = sorted(set(skills.goal_offsets) | set(expert.goal_offsets))
        self.goal_offsets = tuple(offsets)
        self._skills_rows = np.array([offsets.index(o) for o in skills.goal_offsets])
        self._expert_rows = np.array([offsets.index(o) for o in expert.goal_offsets])
        self.kp_nm_per_rad = np.array(skills.kp_nm_per_rad, dtype=np.float64)
        self.kd_nm_s_per_rad = np.array(skills.kd_nm_s_per_rad, dtype=np.float64)
        self._q = np.zeros_like(self.kp_nm_per_rad)
        self._tmp = np.zeros_like(self.kp_nm_per_rad)
        self._skills_goals = np.zeros((len(skills.goal_offsets), FRAME_DIM))
        self._expert_goals = np.zeros((len(expert.goal_offsets), FRAME_DIM))
        self._step = 1.0 / (FPS * self.config.fade_s)
        self._rescue_step = 1.0 / (FPS * self.config.rescue_fade_s)
        self.rescuing = False
        self._settle = round(self.config.settle_s * FPS)
        self._engage = round(self.config.engage_s * FPS)
        self._moving = 0  # consecutive ticks with the reference moving
        self._rescue_from = round(self.config.rescue_after_s * FPS)
        self._ticks = 0  # since the last reset
        self._step_hold = round(self.config.step_hold_s * FPS)
        self._stepped = 0  # ticks left of the last reference step's hold
        self._speed = 0.0  # low-passed pelvis speed (m/s)
        self._speed_gain = 1.0 / (1.0 + self.config.speed_filter_s * FPS)
        self.alpha = 0.0
        self.walking = False
        self._still = 0  # consecutive ticks with reference and robot still
        c = self.config
        expert.stand_below = (c.off * c.walk_on_m_s, c.off * c.turn_on_rad_s)
        self._follow = {active: np.array(expert.policy.spec.follow_gain)
                        * [1.0, 1.0, c.turn_follow_target if active else c.turn_follow]
                        for active in (False, True)}
        expert.follow = self._follow[False].copy()
        # the expert's share per joint: the arms stay with the tracker when configured so
        names = expert.policy.robot.joint_names
        self._arm_joints = np.array([i for i, n in enumerate(names)
                                     if any(k in n for k in ("shoulder", "elbow", "wrist"))])
        self._expert_share = np.ones_like(self.kp_nm_per_rad)
        if c.arms == "tracker":
            self._expert_share[self._arm_joints] = 0.0
        self._a = np.zeros_like(self.kp_nm_per_rad)
        self._b = np.zeros_like(self.kp_nm_per_rad)
        self._arm_seen = np.zeros(self._arm_joints.size)  # the expert's own last arm targets
        self._seen_valid = False  # _arm_seen holds a tick's targets (not right after a reset)
        self._view_q = np.zeros_like(self.kp_nm_per_rad)  # the expert's view, reused per tick
        self._view_dq = np.zeros_like(self.kp_nm_per_rad)
        # prepare(): the skills tracker's own, and the planned soles' lift kept with the
        # frames it was read from (NaN: equal to no frames)
        self._skills_prepare = skills.prepare if isinstance(skills, GoalPreparing) else None
        self._prepared_goals = np.zeros_like(self._skills_goals)
        self._lift_frames = np.zeros_like(self._expert_goals)
        self._lift_of = np.full_like(self._expert_goals, np.nan)
        self._lifted = False

    @classmethod
    def with_expert(cls, skills: Tracker, policy: str, robot: RobotConfig,
                    config: BlendConfig | None = None) -> GaitBlendTracker:
        return cls(skills, PolicyTracker.load(policy, robot), config,
                   feet=ReferenceDynamics(robot))

    def set_laps(self, laps: TrackerLaps | None) -> None:
        """The profiler's stage marks (``rbfm-sdk run --profile``) go to the skills tracker,
        which splits its call; the expert and the blend count as the tracker's other work."""
        if isinstance(self.skills, StageLapping):
            self.skills.set_laps(laps)

    def reset(self, state: RobotState, root: RootPose) -> None:
        self.skills.reset(state, root)
        self.expert.reset(state, root)
        self.alpha, self.walking, self._still, self._moving = 0.0, False, 0, 0
        self._ticks, self.rescuing, self._speed, self._stepped = 0, False, 0.0, 0
        self._seen_valid = False

    def prepare(self, goals_w: np.ndarray) -> None:
        """The reference-only work of the tick whose window ``goals_w`` is, ahead of it
        (:class:`~rbfm_sdk.interfaces.Tracker`): the skills tracker's (its feed-forward) and
        whether the planned soles lift."""
        if self._skills_prepare is not None:
            np.take(goals_w, self._skills_rows, axis=0, out=self._prepared_goals)
            self._skills_prepare(self._prepared_goals)
        np.take(goals_w, self._expert_rows, axis=0, out=self._lift_frames)
        self._lifts(self._lift_frames)

    def _lifts(self, frames: np.ndarray) -> bool:
        """Whether the reference lifts a foot in ``frames`` (the expert's goals: now and
        ``TWIST_WINDOW`` ahead); two FK calls for frames it was not asked about last."""
        if not np.array_equal(frames, self._lift_of):
            self._lifted = any(self._feet.sole_lift_m(f) > self.config.step_on_m
                               for f in frames)
            self._lift_of[:] = frames
        return self._lifted

    def _steps(self) -> bool:
        """Whether the reference has lifted a foot within the last ``step_hold_s`` (read on
        this tick's expert goals)."""
        lifted = self._lifts(self._expert_goals)
        self._stepped = self._step_hold if lifted else max(0, self._stepped - 1)
        return self._stepped > 0

    def _update_alpha(self, root: RootPose, stepping: bool) -> None:
        c = self.config
        vx, vy, wz = self.expert.fast_twist  # the gait-period mean keeps a start-up lurch
        # of the first chunk for a second: it engaged the expert for a reach (seed 0 of the
        # in-reach bench), where this low-pass lets it pass
        speed, turn = float(np.hypot(vx, vy)), abs(float(wz))
        if not root.held:  # a lost pelvis reads zero speed: unknown, not still
            raw = float(np.hypot(root.lin_vel_m_s[0], root.lin_vel_m_s[1]))
            self._speed += self._speed_gain * (raw - self._speed)
        robot_speed = self._speed
        self._ticks += 1
        if speed > c.walk_on_m_s or turn > c.turn_on_rad_s or stepping:
            self._moving, self._still = self._moving + 1, 0
            self.walking |= self._moving >= self._engage
        else:
            self._moving = 0
            still = (speed < c.off * c.walk_on_m_s and turn < c.off * c.turn_on_rad_s
                     and robot_speed < c.settled_m_s and not root.held)
            self._still = self._still + 1 if still else 0
            self.walking &= self._still < self._settle
        if (not self.walking and robot_speed > c.rescue_m_s
                and self._ticks >= self._rescue_from):
            # checked whatever the reference does: a reference that starts to move while
            # the BFM already stumbles must not wait ``engage_s`` for the expert
            self.walking = self.rescuing = True
        self.rescuing &= self.walking
        self._fade()

    def _fade(self) -> None:
        target = 1.0 if self.walking else 0.0
        up = self._rescue_step if self.rescuing else self._step
        self.alpha += min(max(target - self.alpha, -self._step), up)  # (scalar: not np.clip)

    def _expert_view(self, state: RobotState) -> RobotState:
        """What the expert observes: with the arms held by the tracker, its own arm targets
        at rest in place of the measured arms — the arms move as the skill asks, and the
        expert, which never saw its arms do anything but swing, does not react to them."""
        if not self._seen_valid:
            return state
        q, dq = self._view_q, self._view_dq
        np.copyto(q, state.q_rad)
        np.copyto(dq, state.dq_rad_s)
        q[self._arm_joints], dq[self._arm_joints] = self._arm_seen, 0.0
        return replace(state, q_rad=q, dq_rad_s=dq)

    def set_target(self, active: bool) -> None:
        """Whether the planner is now given a target (:class:`~rbfm_sdk.interfaces.Tracker`'s
        optional method): the expert's turn share is then ``turn_follow_target``."""
        np.copyto(self.expert.follow, self._follow[bool(active)])

    def free_arm_share(self) -> float:
        """The expert's share α (:class:`~rbfm_sdk.interfaces.Tracker`'s optional method):
        it balances with an arm driven from outside, the skills tracker does not."""
        return self.alpha

    def act(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> np.ndarray:
        return run_staged(self.act_staged(state, root, goals_w))

    def act_staged(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> Staged:
        """:meth:`act` split at its network calls: the expert's, then the skills
        tracker's (where it is staged; else its plain ``act``)."""
        np.take(goals_w, self._expert_rows, axis=0, out=self._expert_goals)
        np.take(goals_w, self._skills_rows, axis=0, out=self._skills_goals)
        stepping = self._steps()
        self.expert.reference_steps = stepping
        q_e = yield from self.expert.act_staged(self._expert_view(state), root,
                                                self._expert_goals)
        if self.config.arms == "tracker":
            np.take(q_e, self._arm_joints, out=self._arm_seen)
            self._seen_valid = True
        if self._skills_staged:
            staged = cast(StagedTracker, self.skills)
            q_t = np.asarray((yield from staged.act_staged(state, root, self._skills_goals)))
        else:
            q_t = np.asarray(self.skills.act(state, root, self._skills_goals))
        self._update_alpha(root, stepping)
        a, b = np.multiply(self.alpha, self._expert_share, out=self._a), self._b
        np.subtract(1.0, a, out=b)
        kp_e, kp_t, kp, q = (self.expert.kp_nm_per_rad, self.skills.kp_nm_per_rad,
                             self.kp_nm_per_rad, self._q)
        np.multiply(a, kp_e, out=kp)  # kp = a·kp_e + b·kp_t
        kp += np.multiply(b, kp_t, out=self._tmp)
        np.multiply(a, self.expert.kd_nm_s_per_rad, out=self.kd_nm_s_per_rad)
        self.kd_nm_s_per_rad += np.multiply(b, self.skills.kd_nm_s_per_rad, out=self._tmp)
        np.multiply(kp_e, q_e, out=q)  # q* = (a·kp_e·q_e + b·kp_t·q_t) / kp
        q *= a
        np.multiply(kp_t, q_t, out=self._tmp)
        self._tmp *= b
        q += self._tmp
        q /= kp  # kp > 0: both trackers hold every joint with a positive stiffness
        return q
