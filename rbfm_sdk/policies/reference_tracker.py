"""A reference-driven RL policy (a universal motion tracker such as TWIST2) as the loop's
:class:`~rbfm_sdk.interfaces.Tracker`.

The loop already prepares, every tick, the reference frames at the tracker's
``goal_offsets``; :class:`SpecTracker` asks for the window its spec's ``reference.ahead_ticks``
needs (:func:`~rbfm_sdk.policies.reference_terms.window_offsets`) and hands it to the policy,
which reads its ``ref_*`` terms from it. Nothing in the loop changes to host it: open loop it
tracks a motion file (``rbfm-sdk run --reference FILE --tracker twist2``), under the planner
it tracks the planned chunks (``--text``). Its gains are the spec's and reach the HAL with
every command, after the supervisor's clamp of the targets into the joint limits.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.interfaces import Staged, StageLapping, TrackerLaps, run_staged
from rbfm_sdk.policies.onnx_policy import OnnxPolicy
from rbfm_sdk.policies.spec import PolicySpec, load_spec


class SpecTracker(StageLapping):
    """:class:`~rbfm_sdk.interfaces.Tracker` over an :class:`OnnxPolicy` whose spec reads
    the reference (see the module docstring). Velocity-command policies go through
    :class:`~rbfm_sdk.policies.tracker.PolicyTracker` instead."""

    def __init__(self, policy: OnnxPolicy) -> None:
        if policy.ref is None:
            raise ConfigError(f"policy {policy.spec.name!r} ({policy.spec.source_file}) reads "
                              f"no reference term (ref_*): it is a velocity policy; run it "
                              f"with --policy, not as a tracker")
        self.policy = policy
        self.goal_offsets: tuple[int, ...] = policy.goal_offsets
        self.kp_nm_per_rad = policy.kp_nm_per_rad
        self.kd_nm_s_per_rad = policy.kd_nm_s_per_rad
        self.default_q = policy.default_q
        self._no_cmd = np.zeros(3)
        self._laps: TrackerLaps | None = None

    @classmethod
    def load(cls, spec: str | Path | PolicySpec, robot: RobotConfig,
             model: str | Path | None = None) -> SpecTracker:
        """The spec (a shipped name, a YAML path or a parsed spec) with its model from
        ``model`` when given (the user's copy), checked: sha256, tensor shapes, joints,
        gains within the robot's limits."""
        s = spec if isinstance(spec, PolicySpec) else load_spec(spec)
        if model is not None:
            s = s.with_model(model)
        tracker = cls(OnnxPolicy(s, robot))
        robot.check_gains(tracker.kp_nm_per_rad, tracker.kd_nm_s_per_rad,
                          f"policy {s.name!r} gains ({s.source_file})")
        return tracker

    def reset(self, state: RobotState, root: RootPose) -> None:
        """A new engagement: the policy's history and last action forgotten."""
        self.policy.reset()

    def act(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> np.ndarray:
        return run_staged(self.act_staged(state, root, goals_w))

    def set_laps(self, laps: TrackerLaps | None) -> None:
        """Stage marks while the loop profiles (``rbfm-sdk run --profile``): observe, infer."""
        self._laps = laps

    def act_staged(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> Staged:
        """:meth:`act` split at the policy's network call (a batched engine's round)."""
        laps = self._laps
        if laps is not None:
            laps.lap_other()
        steps = self.policy.step_staged(state, root, self._no_cmd, goals_w)
        call = next(steps)  # the reference terms and the observation
        if laps is not None:
            laps.lap_observe()
        raw = yield call
        if laps is not None:
            laps.lap_infer()
        try:
            steps.send(raw)
        except StopIteration as done:
            return done.value
        raise AssertionError("a policy step makes one network call")
