"""The tracker's observation: what it is (:class:`ObsSpec`, stored in the bundle manifest)
and how it is built each tick (:class:`ObservationBuilder`, preallocated ring buffers).

Proprioceptive terms (each a slice of one proprio token, times its ``scale``):

==================  ======  ====================================================
``joint_pos_rel``   n       ``q − default_q`` (rad)
``joint_vel``       n       ``dq`` (rad/s), default scale 0.05
``gravity_b``       3       unit gravity direction in the pelvis IMU frame
``gyro_b``          3       pelvis angular velocity (rad/s), default scale 0.25
``last_action``     n       the previous raw action ``a`` (optional: the action tokens
                            already carry it)
==================  ======  ====================================================

Scales follow the usual G1 policy conventions (unitree_rl_gym: dof_vel 0.05, ang_vel 0.25).

Goal frames (one task token each, appendix "Model Architecture"): the reference frame at
each offset in ``goal_offsets`` (ticks ahead of now), expressed **relative to the current
root in its heading frame**: ``[Rz(−yaw)·(p_goal − p_root) (3), first two columns of
Rz(−yaw)·R_goal (6), q_goal − default_q (n)]``.

The action history holds raw actions ``a``; the joint target is
``q_target = default_q + action_scale · a`` (``feedforward = "none"``) or
``q_target = default_q + action_scale · a + tau_ff / kp`` (``"inverse_dynamics"``), where
``tau_ff`` is the inverse dynamics of the reference frames at ticks 0, 1, 2 on the SDK's G1
model (:mod:`rbfm_sdk.dynamics`): a model-based feed-forward computed by the runtime, so the
network only learns the feedback.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.math3d import yaw as quat_yaw
from rbfm_sdk.models.config_io import config_from_dict, config_to_dict
from rbfm_sdk.motion import FPS, FRAME_DIM

TERM_NAMES = ("joint_pos_rel", "joint_vel", "gravity_b", "gyro_b", "last_action")
GOAL_FRAME = "root_heading"  # goals relative to the current root, in its heading frame
GOAL_FEATURES = "pos3_rot6_qrel"
FEEDFORWARDS = ("none", "inverse_dynamics")
FEEDFORWARD_OFFSETS = (0, 1, 2)  # the reference frames the inverse dynamics is taken over


@dataclass(frozen=True, kw_only=True)
class ProprioTerm:
    name: str
    scale: float = 1.0

    def __post_init__(self) -> None:
        if self.name not in TERM_NAMES:
            raise ValueError(f"proprio term {self.name!r} unknown; valid: {', '.join(TERM_NAMES)}")
        if not math.isfinite(self.scale) or self.scale == 0.0:
            raise ValueError(f"proprio term {self.name}.scale = {self.scale}: must be finite, != 0")


DEFAULT_PROPRIO = (
    ProprioTerm(name="joint_pos_rel", scale=1.0),
    ProprioTerm(name="joint_vel", scale=0.05),
    ProprioTerm(name="gravity_b", scale=1.0),
    ProprioTerm(name="gyro_b", scale=0.25),
)


@dataclass(frozen=True, kw_only=True)
class ObsSpec:
    """Everything needed to rebuild the tracker's inputs from robot state and goals.

    ``goal_offsets`` default to 1–5 ticks plus 8: the paper's (commented-out) controller
    table lists a future window N = 6 with offsets 1–5 and one more further ahead; 8 keeps
    every goal inside the N_buf = 10 frames the runtime always has buffered (§3.2).
    """

    n_joints: int = 29
    proprio: tuple[ProprioTerm, ...] = field(default=DEFAULT_PROPRIO)
    history_len: int = 4
    goal_offsets: tuple[int, ...] = (1, 2, 3, 4, 5, 8)
    goal_frame: str = GOAL_FRAME
    goal_features: str = GOAL_FEATURES
    action_scale: float = 0.25
    fps: int = FPS
    feedforward: str = "none"

    def __post_init__(self) -> None:
        if self.n_joints < 1 or self.history_len < 2 or self.fps < 1:
            raise ValueError(
                f"ObsSpec: n_joints = {self.n_joints} (>= 1), history_len = {self.history_len} "
                f"(>= 2), fps = {self.fps} (>= 1)"
            )
        names = [t.name for t in self.proprio]
        if not names or len(set(names)) != len(names):
            raise ValueError(f"ObsSpec.proprio = {names}: must be non-empty, without repeats")
        offs = self.goal_offsets
        if not offs or offs[0] < 0 or any(b <= a for a, b in zip(offs, offs[1:], strict=False)):
            raise ValueError(f"ObsSpec.goal_offsets = {offs}: must be >= 0, strictly increasing")
        if self.goal_frame != GOAL_FRAME or self.goal_features != GOAL_FEATURES:
            raise ValueError(
                f"ObsSpec goal representation {self.goal_frame}/{self.goal_features}: "
                f"this SDK builds {GOAL_FRAME}/{GOAL_FEATURES}"
            )
        if not math.isfinite(self.action_scale) or self.action_scale <= 0:
            raise ValueError(f"ObsSpec.action_scale = {self.action_scale}: must be > 0")
        if self.feedforward not in FEEDFORWARDS:
            raise ValueError(f"ObsSpec.feedforward = {self.feedforward!r}: valid "
                             f"{', '.join(FEEDFORWARDS)}")

    @property
    def tracker_offsets(self) -> tuple[int, ...]:
        """The reference ticks the tracker needs: the goals, plus the feed-forward's."""
        extra = FEEDFORWARD_OFFSETS if self.feedforward == "inverse_dynamics" else ()
        return tuple(sorted(set(self.goal_offsets) | set(extra)))

    def term_dim(self, name: str) -> int:
        return 3 if name in ("gravity_b", "gyro_b") else self.n_joints

    @property
    def proprio_dim(self) -> int:
        return sum(self.term_dim(t.name) for t in self.proprio)

    @property
    def goal_dim(self) -> int:
        return 9 + self.n_joints

    @property
    def n_goals(self) -> int:
        return len(self.goal_offsets)

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "obs spec") -> ObsSpec:
        return config_from_dict(cls, data, source)


def goal_features(
    goals_w: np.ndarray, root_pos_w: np.ndarray, root_quat_w: np.ndarray,
    default_q: np.ndarray, out: np.ndarray,
) -> None:
    """Write the features of goal frames ``goals_w`` ``(N, 36)`` (world) into ``out``
    ``(N, 9 + n)``, relative to the root pose in its heading frame (see module doc)."""
    heading = float(quat_yaw(root_quat_w))
    c, s = math.cos(heading), math.sin(heading)
    d = goals_w[:, 0:3] - root_pos_w
    out[:, 0] = c * d[:, 0] + s * d[:, 1]
    out[:, 1] = -s * d[:, 0] + c * d[:, 1]
    out[:, 2] = d[:, 2]
    w, x, y, z = (goals_w[:, 3 + i] for i in range(4))
    inv = 1.0 / (w * w + x * x + y * y + z * z)  # tolerate slightly non-unit inputs
    for col, (cx, cy, cz) in enumerate((
        (1 - 2 * (y * y + z * z) * inv, 2 * (x * y + w * z) * inv, 2 * (x * z - w * y) * inv),
        (2 * (x * y - w * z) * inv, 1 - 2 * (x * x + z * z) * inv, 2 * (y * z + w * x) * inv),
    )):
        out[:, 3 + 3 * col] = c * cx + s * cy
        out[:, 4 + 3 * col] = -s * cx + c * cy
        out[:, 5 + 3 * col] = cz
    out[:, 9:] = goals_w[:, 7:] - default_q


class ObservationBuilder:
    """Preallocated history ring buffers for one tracker.

    ``proprio`` ``(L, P)``, ``actions`` ``(L−1, n)`` and ``goals`` ``(N, 9+n)`` are float32
    arrays updated in place (oldest row first), so a model engine can wrap them once.
    """

    def __init__(self, spec: ObsSpec, default_q: np.ndarray, action_scale: np.ndarray) -> None:
        n = spec.n_joints
        self.spec = spec
        self.default_q = np.array(default_q, dtype=np.float64).reshape(n)
        self.action_scale = np.array(action_scale, dtype=np.float64).reshape(n)
        self.proprio = np.zeros((spec.history_len, spec.proprio_dim), dtype=np.float32)
        self.actions = np.zeros((spec.history_len - 1, n), dtype=np.float32)
        self.goals = np.zeros((spec.n_goals, spec.goal_dim), dtype=np.float32)
        self.last_action = np.zeros(n, dtype=np.float64)
        self._goal_buf = np.zeros((spec.n_goals, spec.goal_dim), dtype=np.float64)
        self._slices = []
        start = 0
        for term in spec.proprio:
            dim = spec.term_dim(term.name)
            self._slices.append((term.name, slice(start, start + dim), term.scale))
            start += dim

    def hold_action(self, q_rad: np.ndarray) -> np.ndarray:
        """The raw action whose target is ``q_rad`` (what a hold of the pose would send)."""
        return (np.asarray(q_rad, dtype=np.float64) - self.default_q) / self.action_scale

    def reset(self, state: RobotState) -> None:
        """Fill the whole history with the current state, holding the measured pose."""
        self.last_action[:] = self.hold_action(state.q_rad)
        self._write_proprio(state, self.proprio[-1])
        self.proprio[:-1] = self.proprio[-1]
        self.actions[:] = self.last_action

    def observe(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> None:
        """Push this tick's proprio row and write the goal features."""
        if goals_w.shape != (self.spec.n_goals, FRAME_DIM):
            raise ValueError(
                f"goals_w shape {goals_w.shape}: expected ({self.spec.n_goals}, {FRAME_DIM}) "
                f"for goal_offsets {self.spec.goal_offsets}"
            )
        self.proprio[:-1] = self.proprio[1:]
        self._write_proprio(state, self.proprio[-1])
        goal_features(goals_w, root.pos_m, root.quat_wxyz, self.default_q, self._goal_buf)
        self.goals[:] = self._goal_buf

    def record_action(self, action: np.ndarray) -> None:
        """Append the raw action executed this tick."""
        self.actions[:-1] = self.actions[1:]
        self.actions[-1] = action
        self.last_action[:] = action

    def _write_proprio(self, state: RobotState, row: np.ndarray) -> None:
        for name, sl, scale in self._slices:
            if name == "joint_pos_rel":
                row[sl] = (state.q_rad - self.default_q) * scale
            elif name == "joint_vel":
                row[sl] = state.dq_rad_s * scale
            elif name == "gravity_b":
                row[sl] = _gravity_body(state.imu_quat_wxyz) * scale
            elif name == "gyro_b":
                row[sl] = state.gyro_rad_s * scale
            else:  # last_action
                row[sl] = self.last_action * scale


def _gravity_body(q: np.ndarray) -> np.ndarray:
    """World gravity direction ``(0, 0, −1)`` in the body frame of unit quaternion ``q``."""
    w, x, y, z = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    return np.array(
        [-2.0 * (x * z - w * y), -2.0 * (y * z + w * x), -(1.0 - 2.0 * (x * x + y * y))]
    )
