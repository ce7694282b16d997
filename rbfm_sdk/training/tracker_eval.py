"""Tracking evaluation in the emulator with the paper's failure definition (appendix "Metrics"):
an episode fails if the pelvis drops to ≤ 0.3 m (a fall: :func:`rbfm_sdk.falls.is_fallen` at
``safety.fall_height_m``), any frame's root-relative MPJPE is ≥ 100 mm, or the global xy
drift from the reference is ≥ 3 m.

Root-relative MPJPE: the tracked bodies' positions minus the pelvis position, both rotated
into their own heading frame (so a slow yaw drift is not counted), against the same
quantity of the reference pose; mean over bodies, in metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.falls import is_fallen
from rbfm_sdk.hal.types import JointCommand
from rbfm_sdk.kinematics import TrackedBodies, heading_local
from rbfm_sdk.motion import JOINTS
from rbfm_sdk.training.tracker_bc import PUSH_BODIES, reference_window, start_at_reference

MPJPE_FAIL_M = 0.1
DRIFT_FAIL_M = 3.0


@dataclass(frozen=True, kw_only=True)
class TrackResult:
    success: bool
    fell: bool
    reason: str  # "", "fall", "mpjpe", "drift"
    mpjpe_m: float  # mean root-relative MPJPE over the executed frames
    ticks: int


def track_reference(robot: RobotConfig, backend, tracker, ref: np.ndarray, *,
                    push: tuple[int, str, np.ndarray] | None = None) -> TrackResult:
    """Track ``ref`` ``(T, 36)`` with ``tracker`` (a :class:`~rbfm_sdk.interfaces.Tracker`) on
    a connected lockstep emulator, from the reference's first frame and velocity.
    ``push``: (tick, body, force_n) for a 0.1 s push."""
    fk = TrackedBodies(backend.model)
    start_at_reference(backend, ref)
    state = backend.read_state()
    tracker.reset(state, state.root)
    errs = []
    dt = 1.0 / 50
    for k in range(len(ref) - 1):
        if push is not None and k == push[0]:
            backend.push(push[1], push[2], 0.1)
        q = tracker.act(state, state.root, reference_window(ref, k, tracker.goal_offsets))
        q = np.clip(np.nan_to_num(q, nan=0.0), robot.q_min, robot.q_max)
        backend.write_command(JointCommand.position(robot, q, kp=tracker.kp_nm_per_rad,
                                                    kd=tracker.kd_nm_s_per_rad))
        backend.advance(dt)
        state = backend.read_state()
        root = state.root
        actual = heading_local(backend.data.xpos[fk.ids], root.pos_m, root.quat_wxyz)
        err = float(np.linalg.norm(actual - fk.local(ref[k + 1]), axis=-1).mean())
        errs.append(err)
        reason = ""
        if is_fallen(root.pos_m[2], robot.safety.fall_height_m):
            reason = "fall"
        elif err >= MPJPE_FAIL_M:
            reason = "mpjpe"
        elif np.linalg.norm(root.pos_m[:2] - ref[k + 1, :2]) >= DRIFT_FAIL_M:
            reason = "drift"
        if reason:
            return TrackResult(success=False, fell=_falls(backend, robot, tracker, reason),
                               reason=reason, mpjpe_m=float(np.mean(errs)), ticks=k + 1)
    return TrackResult(success=True, fell=False, reason="", mpjpe_m=float(np.mean(errs)),
                       ticks=len(ref) - 1)


def _falls(backend, robot: RobotConfig, tracker, reason: str) -> bool:
    """A failure by MPJPE or drift may still end upright: hold the last targets 2 s and see."""
    if reason == "fall":
        return True
    for _ in range(100):
        backend.advance(0.02)
        if is_fallen(backend.read_state().root.pos_m[2], robot.safety.fall_height_m):
            return True
    return False


def evaluate(robot: RobotConfig, tracker, references: list[np.ndarray], *, pushes: bool,
             seed: int = 0, push_force_n: float = 100.0) -> dict:
    """Success rate, fall rate and mean MPJPE over ``references`` (one episode each).

    ``tracker`` is a Tracker, or a factory ``backend -> Tracker`` for trackers that need the
    emulator itself (the privileged teacher baseline)."""
    from rbfm_sdk.hal.mujoco_backend import MujocoBackend

    rng = np.random.default_rng(seed)
    results = []
    with MujocoBackend(robot) as backend:
        if not hasattr(tracker, "act"):
            tracker = tracker(backend)
        for ref in references:
            push = None
            if pushes:
                ang = rng.uniform(0, 2 * np.pi)
                force = push_force_n * np.array([math.cos(ang), math.sin(ang), 0.0])
                push = (int(rng.integers(25, max(26, len(ref) - 50))),
                        PUSH_BODIES[int(rng.integers(2))], force)
            results.append(track_reference(robot, backend, tracker, ref, push=push))
    n = max(1, len(results))
    return {
        "episodes": len(results),
        "success_rate": sum(r.success for r in results) / n,
        "fall_rate": sum(r.fell for r in results) / n,
        "mpjpe_mm": 1000.0 * float(np.mean([r.mpjpe_m for r in results])) if results else 0.0,
        "failures": {k: sum(r.reason == k for r in results) for k in ("fall", "mpjpe", "drift")},
    }


class PassthroughTracker:
    """Baseline: send the next reference frame's joints with the config's stiff PD gains."""

    goal_offsets: tuple[int, ...] = (1,)

    def __init__(self, robot: RobotConfig) -> None:
        self.kp_nm_per_rad, self.kd_nm_s_per_rad = robot.kp, robot.kd

    def reset(self, state, root) -> None:
        pass

    def act(self, state, root, goals_w: np.ndarray) -> np.ndarray:
        return goals_w[0, JOINTS]


class TeacherTracker(PassthroughTracker):
    """Baseline: the privileged teacher (feed-forward + CoM feedback; needs the emulator)."""

    def __init__(self, robot: RobotConfig, backend) -> None:
        from rbfm_sdk.training.tracker_bc import BalanceTeacher

        super().__init__(robot)
        self._teacher = BalanceTeacher(robot, backend)
        self.goal_offsets = BalanceTeacher.goal_offsets

    def act(self, state, root, goals_w: np.ndarray) -> np.ndarray:
        return self._teacher.target(goals_w)
