"""Numpy-facing :class:`~rbfm_sdk.interfaces.Planner` / :class:`~rbfm_sdk.interfaces.Tracker`
implementations over an engine's call.

An engine (eager torch, TorchScript, ONNX Runtime...) only supplies two callables on
float32 numpy arrays:

* ``SampleFn(prefix (P, 36), text (D,), target (3,), has_text, has_target, seed, w_text,
  w_target) → (C, 36)`` — the whole sampling loop of
  :class:`~rbfm_sdk.models.planner.PlannerSampler`;
* ``StepFn(proprio (L, P), actions (L−1, n), goals (N, G)) → a (n,)`` — one tracker forward.

:func:`torch_sample_fn` / :func:`torch_step_fn` make them from any torch module with those
signatures (an ``nn.Module`` or a loaded ``ScriptModule``).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from rbfm_sdk.errors import PlannerError
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.interfaces import (
    GoalPreparing,
    Infer,
    Staged,
    StageLapping,
    TrackerLaps,
    run_staged,
)
from rbfm_sdk.models.observation import FEEDFORWARD_OFFSETS, ObservationBuilder
from rbfm_sdk.motion import FRAME_DIM

SampleFn = Callable[[np.ndarray, np.ndarray, np.ndarray, bool, bool, int, float, float],
                    np.ndarray]
StepFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


class ModelPlanner:
    """A :class:`~rbfm_sdk.interfaces.Planner` over a :data:`SampleFn`."""

    def __init__(
        self, sample: SampleFn, *, prefix_len: int, chunk_len: int, text_dim: int,
        guidance_text: float, guidance_target: float,
    ) -> None:
        self._sample = sample
        self.prefix_len = prefix_len
        self.chunk_len = chunk_len
        self.text_dim = text_dim
        self.guidance_text = guidance_text
        self.guidance_target = guidance_target
        self._zero_text = np.zeros(text_dim, dtype=np.float32)
        self._zero_target = np.zeros(3, dtype=np.float32)

    def plan(
        self, prefix_h: np.ndarray, text_emb: np.ndarray | None, target_h: np.ndarray | None,
        seed: int = 0,
    ) -> np.ndarray:
        """``(prefix_len, 36)`` heading-frame prefix → ``(chunk_len, 36)`` float64 future."""
        prefix = _checked("prefix_h", prefix_h, (self.prefix_len, FRAME_DIM))
        text = self._zero_text if text_emb is None else _checked(
            "text_emb", text_emb, (self.text_dim,))
        target = self._zero_target if target_h is None else _checked("target_h", target_h, (3,))
        out = self._sample(prefix, text, target, text_emb is not None, target_h is not None,
                           int(seed), self.guidance_text, self.guidance_target)
        out = np.asarray(out, dtype=np.float64)
        if out.shape != (self.chunk_len, FRAME_DIM) or not np.all(np.isfinite(out)):
            raise PlannerError(
                f"planner output: shape {out.shape} (expected ({self.chunk_len}, {FRAME_DIM})), "
                f"{int(np.sum(~np.isfinite(out)))} non-finite values"
            )
        return out


class ModelTracker(GoalPreparing, StageLapping):
    """A :class:`~rbfm_sdk.interfaces.Tracker` over a :data:`StepFn` and an observation
    builder. Non-finite outputs are passed on: the runtime's safety filter refuses them.

    ``dynamics`` (a :class:`~rbfm_sdk.dynamics.ReferenceDynamics`) is required when the
    observation spec asks for the inverse-dynamics feed-forward, and unused otherwise."""

    def __init__(
        self, step: StepFn, builder: ObservationBuilder, *, kp_nm_per_rad: np.ndarray,
        kd_nm_s_per_rad: np.ndarray, dynamics=None,
    ) -> None:
        spec = builder.spec
        if spec.feedforward == "inverse_dynamics" and dynamics is None:
            raise ValueError("ModelTracker: the observation spec's feedforward is "
                             "'inverse_dynamics'; pass dynamics=ReferenceDynamics(robot)")
        self._step = step
        self._obs = builder
        self._dynamics = dynamics if spec.feedforward == "inverse_dynamics" else None
        self.goal_offsets = spec.tracker_offsets
        # the network's goals and the feed-forward's frames, picked out of goals_w into
        # preallocated rows (no per-tick allocation)
        self._goal_rows = np.array([self.goal_offsets.index(o) for o in spec.goal_offsets])
        self._ff_rows = np.array([self.goal_offsets.index(o) for o in FEEDFORWARD_OFFSETS
                                  if o in self.goal_offsets])
        self._goals = np.zeros((len(self._goal_rows), FRAME_DIM))
        self._ff_frames = np.zeros((len(self._ff_rows), FRAME_DIM))
        # the feed-forward is a function of its frames alone: kept with the frames it was
        # computed for (prepare() computes it ahead of the tick that uses it)
        self._ff = np.zeros(len(kp_nm_per_rad))
        self._ff_of = np.full_like(self._ff_frames, np.nan)  # NaN: equal to no frames
        self.kp_nm_per_rad = np.array(kp_nm_per_rad, dtype=np.float64)
        self.kd_nm_s_per_rad = np.array(kd_nm_s_per_rad, dtype=np.float64)
        self.kp_nm_per_rad.flags.writeable = False
        self.kd_nm_s_per_rad.flags.writeable = False
        self._laps: TrackerLaps | None = None

    def set_laps(self, laps: TrackerLaps | None) -> None:
        """Mark observe / infer / feedforward on ``laps`` in every :meth:`act` (the control
        loop's profiler, ``rbfm-sdk run --profile``); ``None``: stop marking."""
        self._laps = laps

    @property
    def observation(self) -> ObservationBuilder:
        return self._obs

    def forward_raw(self, proprio: np.ndarray, actions: np.ndarray,
                    goals: np.ndarray) -> np.ndarray:
        """The bare network call on float32 inputs (no history update): raw action ``a``."""
        return self._step(proprio, actions, goals)

    def reset(self, state: RobotState, root: RootPose) -> None:
        self._obs.reset(state)

    def feedforward(self, goals_w: np.ndarray) -> np.ndarray:
        """The joint-target offset ``tau_ff / kp`` ``(n,)`` for reference frames at
        :attr:`goal_offsets` (zeros without the inverse-dynamics feed-forward)."""
        if self._dynamics is None:
            return np.zeros_like(self.kp_nm_per_rad)
        return self._feedforward(goals_w).copy()

    def prepare(self, goals_w: np.ndarray) -> None:
        """Work that depends on the reference alone, done ahead of the tick whose window
        ``goals_w`` is (:class:`~rbfm_sdk.interfaces.Tracker`): the inverse-dynamics
        feed-forward. :meth:`act` uses it when it is given the same frames."""
        if self._dynamics is not None:
            self._feedforward(goals_w)

    def _feedforward(self, goals_w: np.ndarray) -> np.ndarray:
        """``tau_ff / kp`` in a reused buffer, computed only for frames it was not
        computed for last (one comparison of three frames, ~2 µs, against ~0.3 ms)."""
        assert self._dynamics is not None
        frames = self._ff_frames
        np.take(np.asarray(goals_w, dtype=np.float64), self._ff_rows, axis=0, out=frames)
        if not np.array_equal(frames, self._ff_of):
            np.divide(self._dynamics.torques(frames), self.kp_nm_per_rad, out=self._ff)
            self._ff_of[:] = frames
        return self._ff

    def act(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> np.ndarray:
        """Joint targets ``(n,)`` rad for reference frames ``goals_w`` ``(N, 36)`` (world)
        at :attr:`goal_offsets`."""
        return run_staged(self.act_staged(state, root, goals_w))

    def act_staged(self, state: RobotState, root: RootPose, goals_w: np.ndarray) -> Staged:
        """:meth:`act` split at its network call (:class:`~rbfm_sdk.interfaces.Infer`; the
        call's ``batch`` is the step's own, where the engine's step takes a batch)."""
        obs, laps = self._obs, self._laps
        if laps is not None:
            laps.lap_other()
        if self._dynamics is None:  # the goals are all of goals_w
            obs.observe(state, root, goals_w)
        else:
            np.take(np.asarray(goals_w, dtype=np.float64), self._goal_rows, axis=0,
                    out=self._goals)
            obs.observe(state, root, self._goals)
        if laps is not None:
            laps.lap_observe()
        action = yield Infer(self._step, self._step, (obs.proprio, obs.actions, obs.goals),
                             getattr(self._step, "batch", None))
        obs.record_action(action)
        q = obs.default_q + obs.action_scale * obs.last_action
        if laps is not None:
            laps.lap_infer()
        if self._dynamics is not None:
            q += self._feedforward(goals_w)
            if laps is not None:
                laps.lap_feedforward()
        return q


def _checked(name: str, value: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value, dtype=np.float32)
    if arr.shape != shape:
        raise PlannerError(f"planner input {name}: shape {arr.shape}, expected {shape}")
    if not np.all(np.isfinite(arr)):
        raise PlannerError(f"planner input {name}: {int(np.sum(~np.isfinite(arr)))} non-finite")
    return arr


def torch_sample_fn(module: Callable) -> SampleFn:
    """A :data:`SampleFn` calling a torch planner sampler (eager or TorchScript)."""
    import torch

    def sample(prefix, text, target, has_text, has_target, seed, w_text, w_target):
        # torch.tensor copies: inputs may be read-only (cached text embeddings), which
        # torch.from_numpy warns about; a few KB per replan, off the 50 Hz path
        with torch.inference_mode():
            out = module(torch.tensor(prefix), torch.tensor(text), torch.tensor(target),
                         has_text, has_target, seed, w_text, w_target)
        return out.numpy()

    return sample


class TorchStep:
    """A :data:`StepFn` calling a torch tracker (eager or TorchScript); :meth:`batch` runs
    ``B`` rows in one call (``(B, L, P)``, ``(B, L−1, n)``, ``(B, N, G)`` → ``(B, n)``)."""

    def __init__(self, module: Callable) -> None:
        import torch

        self.module = module
        self._torch = torch

    def __deepcopy__(self, memo: dict) -> TorchStep:
        return self  # stateless: copies of a tracker share its network

    def __call__(self, proprio: np.ndarray, actions: np.ndarray,
                 goals: np.ndarray) -> np.ndarray:
        torch = self._torch
        with torch.inference_mode():
            out = self.module(torch.from_numpy(proprio).unsqueeze(0),
                              torch.from_numpy(actions).unsqueeze(0),
                              torch.from_numpy(goals).unsqueeze(0))
        return out[0].numpy()

    def batch(self, proprio: np.ndarray, actions: np.ndarray, goals: np.ndarray) -> np.ndarray:
        torch = self._torch
        with torch.inference_mode():
            out = self.module(torch.from_numpy(proprio), torch.from_numpy(actions),
                              torch.from_numpy(goals))
        return out.numpy()


def torch_step_fn(module: Callable) -> StepFn:
    """A :data:`StepFn` calling a torch tracker (eager or TorchScript); it takes a batch
    (:class:`TorchStep`)."""
    return TorchStep(module)
