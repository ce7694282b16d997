"""Replanning smoothness (paper §4 "Evaluation & Metrics": the mean root-relative MPJPE of the
first frame across replanning cycles): the chunk buffer reports each replan's seam, the
bench turns the seams into ``smoothness_mm`` (the planner's new first frame against its
previous plan) and ``ref_jump_mm`` (the executed, ensembled reference against the previous
plan)."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.bench.engine import BatchedEngine
from rbfm_sdk.bench.suite import aggregate, episode_metrics, seam_metrics
from rbfm_sdk.g1_model import build_model
from rbfm_sdk.kinematics import TrackedBodies
from rbfm_sdk.motion import FRAME_DIM
from rbfm_sdk.runtime.chunks import ChunkBuffer, EnsembleConfig, EnsembleMode
from rbfm_sdk.runtime.replan import ReplanConfig
from rbfm_sdk.runtime.runner import RunConfig, resolve_bundle

L_SHOULDER_PITCH = 7 + 15  # frame index: joints from 7, SDK order (15: left shoulder pitch)


@pytest.fixture(scope="module")
def fk(robot):
    return TrackedBodies(build_model(robot))


def _stand(robot, n: int) -> np.ndarray:
    f = np.concatenate([robot.initial_root_pos_m, robot.initial_root_quat_wxyz,
                        robot.default_q])
    return np.tile(f, (n, 1))


def test_the_buffer_reports_a_seam_only_where_a_chunk_meets_an_earlier_plan(robot):
    buf = ChunkBuffer(EnsembleConfig(max_predictions=2))
    seams: list[tuple[int, np.ndarray, np.ndarray]] = []
    buf.insert(np.zeros((40, FRAME_DIM)), 1, now_tick=0)  # nothing before it: no seam
    assert seams == []
    buf.on_seam = lambda k, new, old: seams.append((k, new.copy(), old.copy()))
    out = np.zeros(FRAME_DIM)
    for k in range(1, 21):
        buf.take(k, out)
    a = np.arange(40 * FRAME_DIM, dtype=float).reshape(40, FRAME_DIM)
    buf.insert(a, 18, now_tick=21)  # ticks 18..20 executed: its first frame used is tick 21
    assert [s[0] for s in seams] == [21]
    np.testing.assert_array_equal(seams[0][1], a[3])
    np.testing.assert_array_equal(seams[0][2], np.zeros(FRAME_DIM))
    # a third plan: slot 25 holds two predictions (max 2), the newest is evicted-shifted;
    # the seam compares against the newest one before the shift (a), not the oldest
    buf.insert(a + 1.0, 25, now_tick=25)
    assert [s[0] for s in seams] == [21, 25]
    np.testing.assert_array_equal(seams[1][1], a[0] + 1.0)
    np.testing.assert_array_equal(seams[1][2], a[25 - 18])
    buf.insert(a, 1, now_tick=30)  # ticks 1..29 late: its first frame used is tick 30
    assert [s[0] for s in seams] == [21, 25, 30]
    buf.insert(a[:5], 1, now_tick=30)  # every frame already executed: no chunk adopted
    assert len(seams) == 3
    buf.clear()  # HOLD: the next plan starts afresh, no previous plan to meet
    buf.insert(a, 31, now_tick=31)
    assert len(seams) == 3


def test_seam_metrics_measure_the_jump_and_ignore_seams_after_a_fault(robot, fk):
    frames = _stand(robot, 3)
    moved = frames[0].copy()
    moved[L_SHOULDER_PITCH] += 0.3
    expect = float(np.linalg.norm(fk.local(moved) - fk.local(frames[0]), axis=-1).mean()) * 1e3
    assert expect > 5.0  # the left arm's bodies move by centimetres
    arrays = {"tick": np.array([10, 11, 12]), "reference": np.stack([frames[0], moved,
                                                                      frames[0]])}
    seams = [(11, moved, frames[0]), (12, frames[0], frames[0])]
    m = seam_metrics(arrays, seams, fk)
    # a continuous seam is 0, a jumping one is its MPJPE: the mean of the two
    assert m["smoothness_mm"] == pytest.approx(expect / 2, rel=1e-12) and m["seams"] == 2
    # executed reference: tick 11 executed `moved` (a jump), tick 12 the old plan's frame
    assert m["ref_jump_mm"] == pytest.approx(expect / 2, rel=1e-12)
    assert seam_metrics(arrays, seams, fk, fault_tick=12) == {
        "smoothness_mm": pytest.approx(expect), "ref_jump_mm": pytest.approx(expect),
        "seams": 1}
    assert seam_metrics(arrays, [], fk)["smoothness_mm"] is None


class _Contradicting:
    """The demo planner, but every other chunk has the left shoulder 0.2 rad further
    forward: a planner that disagrees with its previous plan at every seam."""

    def __init__(self, inner) -> None:
        self.inner, self.calls = inner, 0
        for name in ("prefix_len", "chunk_len", "text_dim"):
            setattr(self, name, getattr(inner, name))

    def plan(self, prefix_h, text_emb, target_h, seed=0):
        chunk = np.array(self.inner.plan(prefix_h, text_emb, target_h, seed))
        self.calls += 1
        if self.calls % 2 == 0:
            chunk[:, L_SHOULDER_PITCH] -= 0.2
        return chunk


@pytest.mark.usefixtures("one_torch_thread")
def test_closed_loop_smoothness_is_small_and_catches_jumps(robot, fk):
    """Real closed loop (demo bundle, MuJoCo, 3 s, "wave right hand"): the demo planner's
    seams are a few mm; ``latest`` executes each seam's jump whole, ``crossfade`` a ninth
    of it; a planner contradicting itself at every seam scores more than the jump it
    injects (measured: 5.5 mm demo, 12.9 mm contradicting, 8.3 mm injected)."""
    models = resolve_bundle(None, engine="torchscript")
    configs = [RunConfig(hal="mujoco", duration_s=3.0, text="wave right hand",
                         replan=ReplanConfig(seed=0), ensemble=EnsembleConfig(mode=mode))
               for mode in (EnsembleMode.CROSSFADE, EnsembleMode.LATEST)]
    engine = BatchedEngine(models, robot=robot, batch_models=False)
    eps = engine.run(configs)
    m = {ep.config.ensemble.mode: episode_metrics(ep.recorder.arrays(), ep.recorder.events,
                                                  fk, 3.0, robot.control_dt_s, ep.seams)
         for ep in eps}
    print({k.value: (v["smoothness_mm"], v["ref_jump_mm"], v["seams"]) for k, v in m.items()})
    for v in m.values():
        assert v["fault"] is None and v["seams"] >= 3  # replans every ~0.6 s, after the first
        assert 0.5 < v["smoothness_mm"] < 50.0
    lat, cf = m[EnsembleMode.LATEST], m[EnsembleMode.CROSSFADE]
    assert lat["ref_jump_mm"] == pytest.approx(lat["smoothness_mm"], rel=1e-9)
    assert cf["ref_jump_mm"] < 0.3 * cf["smoothness_mm"]  # 1/9 of the blend's difference
    agg = aggregate([lat, cf])
    assert agg["smoothness_mm_ci"][0] <= agg["smoothness_mm"] <= agg["smoothness_mm_ci"][1]

    engine._load(1)
    assert engine._pool is not None
    server = engine._pool.server
    server.planner = _Contradicting(server.planner)
    ep = engine.run(configs[:1])[0]
    bad = episode_metrics(ep.recorder.arrays(), ep.recorder.events, fk, 3.0,
                          robot.control_dt_s, ep.seams)
    stand = _stand(robot, 1)[0]
    shifted = stand.copy()
    shifted[L_SHOULDER_PITCH] -= 0.2
    injected = seam_metrics({"tick": np.array([0]), "reference": stand[None]},
                            [(0, shifted, stand)], fk)["smoothness_mm"]  # 8.3 mm standing
    print("contradicting planner:", bad["smoothness_mm"], bad["seams"], "injected", injected)
    assert bad["seams"] >= 3
    assert bad["smoothness_mm"] > max(injected, 2.0 * cf["smoothness_mm"])
