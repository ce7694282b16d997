"""The two model interfaces the runtime consumes. Bundles (``rbfm_sdk.bundle``) return
objects that satisfy them; tests use small deterministic fixtures that do too.

Shapes and frames are stated per argument. Implementations must be deterministic for a
given ``seed`` and must not keep references to the arrays they are given.
"""

from __future__ import annotations

from collections.abc import Callable, Generator
from typing import Protocol, runtime_checkable

import numpy as np

from rbfm_sdk.hal.types import RobotState, RootPose


@runtime_checkable
class TextEncoder(Protocol):
    """Free-form text → a fixed-size embedding. Called off the 50 Hz path, results cached."""

    name: str
    dim: int

    def encode(self, text: str) -> np.ndarray:  # (dim,) float32
        ...


@runtime_checkable
class Planner(Protocol):
    """The auto-regressive motion diffusion planner (paper §3.1), one call per chunk.

    ``prefix_h``: ``(prefix_len, 36)`` the last measured frames **in the heading frame** of
    the newest one (ego-centric reset; the runtime moves frames in and out).
    ``text_emb``: ``(text_dim,)`` or ``None`` (no text condition → masked / CFG-dropped).
    ``target_h``: ``(3,)`` target position in the same heading frame, or ``None``.
    Returns ``(chunk_len, 36)`` future frames in the heading frame, quaternions unit-norm.
    """

    prefix_len: int
    chunk_len: int
    text_dim: int

    def plan(
        self,
        prefix_h: np.ndarray,
        text_emb: np.ndarray | None,
        target_h: np.ndarray | None,
        seed: int = 0,
    ) -> np.ndarray: ...


@runtime_checkable
class Tracker(Protocol):
    """The behaviour-foundation-model tracker: reference frames + proprioception → targets.

    ``goal_offsets``: the future ticks (relative to now, 0 = this tick) whose reference
    frames the tracker wants; the runtime passes them as ``goals_w`` ``(len(goal_offsets),
    36)`` in the world frame. ``root``: the pelvis pose (localisation or ground truth).
    Returns joint position targets ``(29,)`` in SDK order; the runtime sends them with the
    tracker's ``kp`` / ``kd`` after the safety filter has clamped them.

    Optional capabilities, each declared by naming its Protocol among the tracker's bases
    (the runtime asks once, at assembly):

    * :class:`GoalPreparing`: ``prepare(goals_w)``, work on the reference alone. After a
      tick's command is written the control loop reads the next tick's window and calls
      ``prepare`` with it; the next tick's ``act`` usually gets the same frames (not when a
      plan arrived in between), and may use what ``prepare`` computed once it has checked
      they are. The bundle's tracker computes its inverse-dynamics feed-forward there, off
      the path from the state's read to the command's write.
    * :class:`ArmSharing`: ``free_arm_share() -> float`` in [0, 1], the share of the
      robot's balance held now by a controller that keeps it while an arm is driven from
      outside. The runtime's reach refinement (:mod:`rbfm_sdk.runtime.reach_refine`) drives
      the reaching arm only to that share, and leaves the arms of a tracker without it as
      planned. The gait blend answers its RL expert's share: the demo BFM alone lost its
      balance when its arm was driven (a stationary reach stepped off and fell), the
      expert, whose corpus reaches were recorded that way, does not.
    * :class:`TargetAware`: ``set_target(active: bool)``, called with each planner request
      posted: whether it carries a target (the gait blend then sends its expert the planned
      turn whole).
    * :class:`StageLapping`: ``set_laps(laps)``, stage marks while the loop profiles.
    """

    goal_offsets: tuple[int, ...]
    kp_nm_per_rad: np.ndarray
    kd_nm_s_per_rad: np.ndarray

    def reset(self, state: RobotState, root: RootPose) -> None: ...

    def act(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> np.ndarray: ...


# The tracker's optional capabilities (see :class:`Tracker`). A tracker declares the ones it
# has by naming them among its bases; the runtime asks ``isinstance`` once, when it assembles
# the loop, never per tick (a runtime-checkable Protocol's check walks its members).


@runtime_checkable
class GoalPreparing(Protocol):
    """A tracker with ``prepare(goals_w)``: reference-only work on the next tick's window,
    done after this tick's write (see :class:`Tracker`)."""

    def prepare(self, goals_w: np.ndarray) -> None: ...


@runtime_checkable
class TargetAware(Protocol):
    """A tracker told, with each planner request posted, whether it carries a target."""

    def set_target(self, active: bool) -> None: ...


@runtime_checkable
class ArmSharing(Protocol):
    """A tracker that answers the share of the balance held while an arm is driven from
    outside (``free_arm_share``, in [0, 1]); the reach refinement needs it."""

    def free_arm_share(self) -> float: ...


@runtime_checkable
class StageLapping(Protocol):
    """A tracker that marks its own stages when the loop profiles (``set_laps``, see
    :class:`TrackerLaps`)."""

    def set_laps(self, laps: TrackerLaps | None) -> None: ...


class TrackerLaps(Protocol):
    """Stage marks inside :meth:`Tracker.act` while the control loop profiles its ticks
    (:mod:`rbfm_sdk.runtime.profile`). Each call closes a stage: the time since the previous
    mark is that stage's. A tracker that splits its call takes them through
    ``set_laps(laps | None)`` and calls ``lap_other()`` on entry (closing whatever a
    composite tracker did before it), then ``lap_observe()``, ``lap_infer()`` and, with a
    feed-forward, ``lap_feedforward()``."""

    def lap_other(self) -> None: ...

    def lap_observe(self) -> None: ...

    def lap_infer(self) -> None: ...

    def lap_feedforward(self) -> None: ...


class Infer:
    """One network call that a staged tracker (:meth:`StagedTracker.act_staged`) waits on.

    ``fn(*args)`` computes it for this one caller. ``key`` names the network: calls with
    equal keys run the same weights, so a batched engine
    (:class:`rbfm_sdk.bench.engine.BatchedEngine`) may stack their ``args`` on a new first
    axis and make one ``batch(*stacked)`` call (row ``i`` of its result for caller ``i``);
    ``batch`` is ``None`` for a network that takes one row only (e.g. an ONNX file exported
    with a fixed batch of 1)."""

    __slots__ = ("key", "fn", "args", "batch")

    def __init__(self, key: object, fn: Callable[..., np.ndarray], args: tuple[np.ndarray, ...],
                 batch: Callable[..., np.ndarray] | None = None) -> None:
        self.key, self.fn, self.args, self.batch = key, fn, args, batch


Staged = Generator[Infer, np.ndarray, np.ndarray]


@runtime_checkable
class StagedTracker(Protocol):
    """A :class:`Tracker` whose :meth:`act` is split at its network calls: ``act_staged``
    is a generator that yields an :class:`Infer` for each network call, is sent that call's
    output and returns what :meth:`act` returns. ``act`` is :func:`run_staged` of it, so
    the one-at-a-time loop and a batched engine run the same code."""

    def act_staged(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> Staged: ...


def run_staged(steps: Staged) -> np.ndarray:
    """Drive a staged act to its result, making each network call as it is asked for."""
    try:
        call = next(steps)
        while True:
            call = steps.send(call.fn(*call.args))
    except StopIteration as done:
        return done.value
