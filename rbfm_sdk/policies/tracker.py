"""An RL velocity policy behind the runtime's :class:`~rbfm_sdk.interfaces.Tracker` interface.

The loop hands every tracker the reference window ``goals_w`` at ``goal_offsets``;
:class:`PolicyTracker` turns the window into the policy's velocity command
(:func:`~rbfm_sdk.policies.velocity.twist_from_frames` across the window, averaged over one
gait period, see :class:`PolicyTracker`) and runs the policy. So one loop, one supervisor
and one chunk buffer drive both the planner + BFM tracker pair and an RL expert: with
:class:`~rbfm_sdk.runtime.reference.VelocityReference` the reference *is* the velocity
command (``rbfm-sdk run --policy holosoma-loco --cmd-vel``); with the planner it is the
expert following planned root motion.
"""

from __future__ import annotations

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.interfaces import Staged, run_staged
from rbfm_sdk.motion import FPS
from rbfm_sdk.policies.onnx_policy import OnnxPolicy
from rbfm_sdk.policies.spec import PolicySpec, load_spec
from rbfm_sdk.policies.velocity import twist_from_frames

TWIST_WINDOW = 10  # ticks (0.2 s) the command reads ahead of the current reference frame
TWIST_FILTER_S = 0.1  # first-order low-pass on the command read from the reference
STAND_HOLD_S = 0.5  # the twist stays below ``stand_below`` this long before the expert stands


class PolicyTracker:
    """:class:`~rbfm_sdk.interfaces.Tracker` over an :class:`OnnxPolicy`. ``last_twist``:
    the twist read from the latest window; ``fast_twist``: that low-passed with ``filter_s``
    (a planner's chunks wobble tick to tick — ±0.16 m/s measured on the demo planner's "walk
    forward" — and a single tick read as a stop would reset the gait clock); it is what the
    gait blend decides on, and without a gait clock also ``twist``, the command's basis.
    ``stand_below = (v_m_s, wz_rad_s)``: a filtered twist below both is sent as an exact zero,
    the expert's stand mode (a planner's standing chunks drift by a few cm/s, which would
    otherwise keep the expert stepping in place). While the reference steps
    (``reference_steps``, set by the gait blend from the planned soles) only once the twist
    has stayed below them for ``STAND_HOLD_S``: a planner's slow sidestep reads 0.0–0.15 m/s
    from second to second, and sent as zero whenever it dipped, the expert toggled between
    its stand and its gait about once a second and "walk to the left", commanded left
    throughout, drifted 1.3 m right. A reference that has stopped stepping stands at once:
    held for 0.5 s too, the 0.04–0.06 m/s that a "stop" chunk drifts kept the expert stepping,
    the planner saw the robot move and planned on, and the robot never stopped (the sidestep
    lifts a foot in 99 % of its ticks, the stop in 3 %).
    The policy is sent ``twist`` times ``follow``, by default the spec's
    ``command.follow_gain``: the reference says how the robot should move, the gain how much
    to ask of this policy for that (the gait blend lowers the turn's share: its
    ``turn_follow``).

    For a policy with a phase clock, ``twist`` is instead the mean of one gait period of
    readings (a boxcar of ``period_s``): a walking pelvis sways
    sideways once per gait cycle, and a planner trained on the expert's own walks plans that
    sway. Low-passed over 0.1 s it came back as a lateral command swinging from −0.41 to
    +0.38 m/s within 0.2 s; the expert followed it, amplified it, and "walk to the left"
    walked right. Over a whole period the sway cancels, for ~0.4 s more lag. (A chord over
    the period through the reference frames of earlier ticks does not work: each replan
    re-anchors the chunks at the measured pose, the chord then reads the robot's own tracking
    error as a command, and a slight right turn fed itself.)
    """

    goal_offsets: tuple[int, ...] = (0, TWIST_WINDOW)

    def __init__(self, policy: OnnxPolicy, filter_s: float = TWIST_FILTER_S) -> None:
        self.policy = policy
        self.kp_nm_per_rad = policy.kp_nm_per_rad
        self.kd_nm_s_per_rad = policy.kd_nm_s_per_rad
        self.default_q = policy.default_q
        self.last_twist = np.zeros(3)
        self.twist = np.zeros(3)
        self.fast_twist = np.zeros(3)
        self._gain = 1.0 / (1.0 + filter_s * FPS)
        self._fresh = True
        self.stand_below: tuple[float, float] | None = None
        self._zero = np.zeros(3)
        self.follow = np.array(policy.spec.follow_gain, dtype=np.float64)
        self._sent = np.zeros(3)  # the command sent: twist × follow
        period_s = policy.spec.phase.period_s if policy.spec.phase is not None else 0.0
        self._readings = np.zeros((round(period_s * FPS), 3))  # a ring of the last twists
        self._n_read = 0  # readings since the last reset
        self._stand_hold = round(STAND_HOLD_S * FPS)
        self._below = self._stand_hold  # consecutive ticks with the twist below stand_below
        self.reference_steps = False  # set by the gait blend: the reference lifts a foot

    @classmethod
    def load(cls, spec: str | PolicySpec, robot: RobotConfig) -> PolicyTracker:
        return cls(OnnxPolicy(load_spec(spec) if isinstance(spec, str) else spec, robot))

    def reset(self, state: RobotState, root: RootPose) -> None:
        self.policy.reset()
        self._fresh = True
        self._n_read = 0
        self._below = self._stand_hold  # a reset robot stands until the reference moves

    def act(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> np.ndarray:
        return run_staged(self.act_staged(state, root, goals_w))

    def act_staged(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> Staged:
        """:meth:`act` split at the policy's network call (a batched engine's round)."""
        self.last_twist = twist_from_frames(goals_w[0], goals_w[-1], TWIST_WINDOW / FPS)
        ring = self._readings
        if len(ring):
            ring[self._n_read % len(ring)] = self.last_twist
            self._n_read += 1
            np.mean(ring[:min(self._n_read, len(ring))], axis=0, out=self.twist)
        if self._fresh:
            self.fast_twist[:] = self.last_twist
            self._fresh = False
        else:
            self.fast_twist += self._gain * (self.last_twist - self.fast_twist)
        if not len(ring):
            self.twist[:] = self.fast_twist
        sb = self.stand_below
        below = sb is not None and np.hypot(self.twist[0], self.twist[1]) < sb[0] \
            and abs(self.twist[2]) < sb[1]
        self._below = self._below + 1 if below else 0
        if below and (not self.reference_steps or self._below >= self._stand_hold):
            self._sent[:] = 0.0
            return (yield from self.policy.step_staged(state, root, self._zero))
        return (yield from self.policy.step_staged(
            state, root, np.multiply(self.twist, self.follow, out=self._sent)))
