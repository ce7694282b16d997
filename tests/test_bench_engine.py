"""The batched lockstep engine (issue 15): an episode run beside others, with one network
call per round for all of them, gives what ``rbfm-sdk run --lockstep`` gives on its own."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest
import torch

from rbfm_sdk.bench.engine import BatchedEngine, clone_tracker
from rbfm_sdk.interfaces import Infer, StagedTracker
from rbfm_sdk.runtime.replan import ReplanConfig
from rbfm_sdk.runtime.runner import Push, RunConfig, Runtime, resolve_bundle
from tests.fixtures.models import FixtureModels, write_fixture_models

DURATION_S = 2.5


class StagedPassThrough:
    """The fixture pass-through tracker, staged: its network (reference joints of goal
    offset 0, plus a per-joint gain that is 1) takes a batch, so the engine's rounds, the
    stacking and the routing of rows back to their episodes are exercised. Exact in batch:
    a row's output is its own input's."""

    goal_offsets = (0, 5, 10)

    def __init__(self, kp: np.ndarray, kd: np.ndarray) -> None:
        self.kp_nm_per_rad, self.kd_nm_s_per_rad = kp, kd
        self._net = _JointsOf()

    def reset(self, state, root) -> None:
        pass

    def act(self, state, root, goals_w):
        from rbfm_sdk.interfaces import run_staged

        return run_staged(self.act_staged(state, root, goals_w))

    def act_staged(self, state, root, goals_w):
        q = yield Infer(self._net, self._net, (np.array(goals_w[0]),), self._net.batch)
        return q


class _JointsOf:
    calls = 0
    rows = 0

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        return self.batch(frame[None])[0]

    def batch(self, frames: np.ndarray) -> np.ndarray:
        type(self).calls += 1
        type(self).rows += len(frames)
        return frames[:, 7:36] * np.ones(29)

    def __deepcopy__(self, memo):
        return self


@dataclass(frozen=True, kw_only=True)
class StagedFixtureModels(FixtureModels):
    def load_tracker(self):
        return StagedPassThrough(np.array(self.kp), np.array(self.kd))


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("fixture_models"), robot)


def _configs(duration_s: float = DURATION_S) -> list[RunConfig]:
    """Three episodes with different commands, seeds and a push; the first is the one
    compared against the one-at-a-time runtime."""
    base = RunConfig(hal="mujoco", worker="thread", duration_s=duration_s)
    return [
        RunConfig(**{**base.__dict__, "text": "wave right hand",
                     "replan": ReplanConfig(seed=3)}),
        RunConfig(**{**base.__dict__, "text": "walk forward", "replan": ReplanConfig(seed=1),
                     "pushes": (Push(t_s=1.0, force_n=(60.0, 0.0, 0.0)),)}),
        RunConfig(**{**base.__dict__, "target_w": (1.0, 0.5, 0.9),
                     "replan": ReplanConfig(seed=2)}),
    ]


def _alone(config: RunConfig, models, robot) -> dict[str, np.ndarray]:
    with Runtime(config, models, robot=robot) as rt:
        rt.run()
    return rt.recorder.arrays()


def _same_run(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    for key in ("tick", "mode", "measured", "command_q", "reference", "cmd_seq",
                "n_predictions", "remaining"):
        np.testing.assert_array_equal(a[key], b[key], err_msg=key)


def test_each_batched_episode_equals_its_runtime_lockstep_run(robot, models):
    """Fixture models: the plain tracker (one act per episode) and the planner pool. Every
    one of the three episodes — first, middle (pushed) and last — is bit-identical to its
    run alone; so the episodes neither share state nor swap replies."""
    episodes = BatchedEngine(models, robot=robot).run(_configs())
    for ep in episodes:
        _same_run(ep.recorder.arrays(), _alone(ep.config, models, robot))
    kinds = [e["kind"] for e in episodes[1].recorder.events]
    assert "push" in kinds and "push" not in [e["kind"] for e in episodes[0].recorder.events]
    measured = [ep.recorder.arrays()["measured"] for ep in episodes]
    assert not np.array_equal(measured[0], measured[2])  # different commands, different runs
    assert all(ep.summary["final_mode"] == "DAMPING" for ep in episodes)
    assert all(ep.summary["planner_requests"] > 3 for ep in episodes)


def test_a_staged_tracker_is_called_once_per_tick_for_all_episodes(robot, models):
    staged = StagedFixtureModels(**models.__dict__)
    assert isinstance(staged.load_tracker(), StagedTracker)
    _JointsOf.calls = _JointsOf.rows = 0
    engine = BatchedEngine(staged, robot=robot)
    episodes = engine.run(_configs())
    calls, rows = _JointsOf.calls, _JointsOf.rows
    st = engine.stats
    tracked = [int(np.count_nonzero(ep.recorder.arrays()["tracker_s"] > 0)) for ep in episodes]
    assert st.tracker_rows["_JointsOf"] == sum(tracked)  # every tracked tick, one row
    # one call per tick for all episodes that tracked on it: as many calls as the ticks of
    # the longest-tracking episode (they all start tracking at the same tick)
    assert st.tracker_calls["_JointsOf"] == max(tracked)
    assert st.tracker_calls["_JointsOf"] < 0.5 * st.tracker_rows["_JointsOf"]
    assert 0.0 < st.step_cpu_s and st.episode_ticks == sum(
        len(ep.recorder.arrays()["tick"]) for ep in episodes)
    # the warm-up calls (3 per episode, through act) carry one row each
    assert rows - calls == st.tracker_rows["_JointsOf"] - st.tracker_calls["_JointsOf"]
    _JointsOf.calls = _JointsOf.rows = 0
    for ep in episodes:
        _same_run(ep.recorder.arrays(), _alone(ep.config, staged, robot))


class _BrokenBatch(_JointsOf):
    """Single rows (the runtime's warm-up) work; the batched call raises."""

    def __call__(self, frame: np.ndarray) -> np.ndarray:
        return frame[7:36] * np.ones(29)

    def batch(self, frames: np.ndarray) -> np.ndarray:
        raise RuntimeError("injected batch failure")


def test_a_failing_batched_call_damps_its_episodes_through_the_supervisor(robot, models):
    """A batched call that raises fails each of its callers as a tracker exception does in
    the runtime (the supervisor damps, naming the error); the engine does not crash."""
    engine = BatchedEngine(StagedFixtureModels(**models.__dict__), robot=robot)
    engine._load(1)
    engine._proto._net = _BrokenBatch()
    episodes = engine.run(_configs(1.5)[:2])
    for ep in episodes:
        damped = [e for e in ep.recorder.events if e["kind"] == "state"
                  and e.get("to") == "DAMPING"]
        assert damped and "injected batch failure" in damped[0]["reason"], damped
        assert ep.summary["final_mode"] == "DAMPING"


def test_clones_share_networks_not_state(robot):
    models = resolve_bundle(None, engine="torchscript")
    proto = models.load_tracker()
    a, b = clone_tracker(proto), clone_tracker(proto)
    assert a.skills._step is b.skills._step is proto.skills._step
    assert a.expert.policy._session is proto.expert.policy._session
    assert a.expert.policy._hist is not b.expert.policy._hist
    assert a.skills.observation is not b.skills.observation


@pytest.mark.usefixtures("one_torch_thread")
def test_demo_bundle_episode_in_a_batch_matches_its_runtime_run(robot):
    """The demo bundle (TorchScript: the BFM tracker takes a batch, the RL expert's ONNX
    file does not, the planner plans one request a call). Unbatched calls: bit-identical.
    Batched: the BFM network's batched matmuls round some float32 outputs differently from
    its single-row call (measured up to 9.5e-7 rad on random inputs); the closed loop
    carries that on, and after 3 s the measured states differ by the bound below."""
    models = resolve_bundle(None, engine="torchscript")
    configs = [RunConfig(hal="mujoco", worker="thread", duration_s=3.0, text=text,
                         replan=ReplanConfig(seed=s))
               for s, text in ((0, "wave right hand"), (1, "raise both arms"))]
    alone = _alone(configs[0], models, robot)
    exact = BatchedEngine(models, robot=robot, batch_models=False).run(configs)
    _same_run(exact[0].recorder.arrays(), alone)
    engine = BatchedEngine(models, robot=robot, batch_models=True)
    batched = engine.run(configs)
    assert engine.stats.tracker_calls["tracker (torchscript)"] < \
        engine.stats.tracker_rows["tracker (torchscript)"]
    got = batched[0].recorder.arrays()
    np.testing.assert_array_equal(got["tick"], alone["tick"])
    diff = float(np.abs(got["measured"] - alone["measured"]).max())
    print(f"demo bundle, batched vs alone, 3 s: max |measured diff| = {diff:.3g}")
    assert diff < 1e-3
    assert torch.get_num_threads() == 1
