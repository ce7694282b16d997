"""Planner evaluation: retrieval metrics, rollouts, the eval CLI end to end."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.cli import main
from rbfm_sdk.motion import CHUNK_LEN, N_BUF, PREFIX_LEN
from rbfm_sdk.training import evaluation as V
from rbfm_sdk.training import evaluator as E
from rbfm_sdk.training.corpus import single_label, write_corpus

pytestmark = pytest.mark.usefixtures("one_torch_thread")


def test_fid_and_retrieval_metrics_on_known_embeddings():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(400, 8))
    assert E.fid(a, a) == pytest.approx(0.0, abs=1e-6)
    assert E.fid(a, a + 1.0) == pytest.approx(8.0, rel=0.05)  # |Δμ|² with equal covariances
    z = rng.normal(size=(40, 8)) * 5
    actions = [f"a{i}" for i in range(40)]
    assert E.r_precision(z, z, actions)["R@1"] == 1.0
    assert E.mm_dist(z, z) == 0.0
    far = E.r_precision(z, -z, actions)
    assert far["R@3"] < 0.5


class HoldPlanner:
    """Repeats the newest prefix frame (a stand-still planner), counting calls."""

    prefix_len, chunk_len, text_dim = PREFIX_LEN, CHUNK_LEN, 4

    def __init__(self) -> None:
        self.calls = 0

    def plan(self, prefix_h, text_emb, target_h, seed=0):
        self.calls += 1
        np.testing.assert_allclose(prefix_h[-1, :2], 0.0, atol=1e-5)  # ego-centric reset
        return np.tile(prefix_h[-1], (self.chunk_len, 1)).astype(np.float64)


def test_rollout_replans_every_chunk_minus_buffer():
    pre = np.zeros((PREFIX_LEN, 36))
    pre[:, 0] = 3.0
    pre[:, 2] = 0.75
    pre[:, 3:7] = math3d.from_yaw(np.full(PREFIX_LEN, 0.7))
    p = HoldPlanner()
    s = V.rollout(p, pre, None, None, n_frames=200, seed=0)
    assert s.shape == (PREFIX_LEN + 200, 36)
    assert p.calls == -(-200 // (CHUNK_LEN - N_BUF))
    np.testing.assert_allclose(s[-1, :3], [3.0, 0.0, 0.75], atol=1e-9)  # back in the world


SINK_M = 0.013  # per frame: 0.75 - 0.013·(j + 1) <= 0.45 first at generated frame j = 23


class FallOrStandPlanner(HoldPlanner):
    """Holds the newest prefix frame, or for a text embedding with a positive first entry
    lowers the pelvis by :data:`SINK_M` every frame (a fall)."""

    def plan(self, prefix_h, text_emb, target_h, seed=0):
        chunk = super().plan(prefix_h, text_emb, target_h, seed)
        if text_emb[0] > 0:
            chunk[:, 2] -= SINK_M * np.arange(1, self.chunk_len + 1)
        return chunk


def _standing_batch(robot, texts):
    from rbfm_sdk.training.windows import WindowBatch

    n = len(texts)
    pre = np.zeros((n, PREFIX_LEN, 36), np.float32)
    pre[..., 2], pre[..., 3], pre[..., 7:] = 0.75, 1.0, robot.default_q
    return WindowBatch(prefix=pre, future=np.zeros((n, CHUNK_LEN, 36), np.float32),
                       texts=[[t] for t in texts], actions=[[t] for t in texts],
                       target=np.zeros((n, 1, 3), np.float32),
                       has_target=np.zeros((n, 1), bool), transition=np.zeros(n, bool))


@pytest.mark.parametrize(("texts", "survival", "time_to_failure_s"), [
    (["stand", "stand"], 1.0, 2.0),
    (["fall", "fall"], 0.0, 23 / 50),
    (["fall", "stand"], 0.5, (23 / 50 + 2.0) / 2),
])
def test_rollout_survival_of_known_standing_and_falling_rollouts(robot, texts, survival,
                                                                 time_to_failure_s):
    from rbfm_sdk.training.curation import Curator

    def lookup(ts):
        return np.array([[1.0 if t == "fall" else -1.0, 0, 0, 0] for t in ts])

    cfg = V.EvalConfig(n_rollouts=2, rollout_s=2.0, perturb_joint_rad=0.0, perturb_height_m=0.0)
    res = V.rollout_metrics(FallOrStandPlanner(), _standing_batch(robot, texts), lookup, robot,
                            Curator(robot), cfg)
    assert res["rollouts"] == 2
    assert res["survival"] == survival
    assert res["mean_time_to_failure_s"] == pytest.approx(time_to_failure_s, abs=1e-12)


def test_eval_cli_end_to_end(tmp_path, robot):
    from rbfm_sdk.training.planner_recipe import PlannerTrainer, hash_encoder
    from tests.test_planner_recipe import TINY, _motion, _recipe

    rng = np.random.default_rng(0)
    motions = [single_label(f"w{i}", _motion("w", 200, 0.5, 0.0, rng), "walk",
                            ("walk forward",), "t") for i in range(6)]
    motions += [single_label(f"t{i}", _motion("t", 200, 0.0, 0.8, rng), "turn",
                             ("turn left",), "t") for i in range(6)]
    corpus = tmp_path / "corpus"
    write_corpus(motions, corpus, name="tiny")
    PlannerTrainer(corpus, tmp_path / "run", _recipe(steps=2), TINY, hash_encoder()).run()
    out = tmp_path / "eval.json"
    assert main(["eval", "planner", "--checkpoint", str(tmp_path / "run" / "planner.pt"),
                 "--corpus", str(corpus), "--windows", "8", "--rollouts", "1", "--seconds",
                 "1", "--evaluator-steps", "5", "--text-encoder", "hash", "--out",
                 str(out)]) == 0
    res = json.loads(out.read_text())
    gen = res["rows"]["planner"]
    assert np.isfinite(gen["FID"]) and gen["rollouts"] == 1
    # one 1 s rollout: it survived exactly when it never failed before the end
    assert gen["survival"] in (0.0, 1.0)
    assert (gen["survival"] == 1.0) == (gen["mean_time_to_failure_s"] == pytest.approx(1.0))
    # the FID the CLI reports, on the evaluator it trained: real windows against other real
    # windows of the corpus stay closer than the same windows with the joints moved
    from rbfm_sdk.training.corpus import load_corpus
    from rbfm_sdk.training.windows import WindowSampler

    ev = E.load_evaluator(corpus / "evaluator.pt")
    batch = WindowSampler(load_corpus(corpus), None).sample(96, np.random.default_rng(1))
    a, b = batch.future[:48], batch.future[48:]
    moved = a.copy()
    moved[..., 7:] += 0.3 + np.random.default_rng(2).normal(0.0, 0.05, size=moved[..., 7:].shape)
    za = ev.embed_motion(a)
    real_vs_real, real_vs_moved = E.fid(za, ev.embed_motion(b)), E.fid(za, ev.embed_motion(moved))
    assert real_vs_moved > 2.0 * real_vs_real, (real_vs_real, real_vs_moved)


def test_contact_sheet_is_a_png_of_the_requested_size(tmp_path, robot):
    import zlib

    from rbfm_sdk.training.render import render_rows

    frames = np.zeros((10, 36))
    frames[:, 2] = robot.initial_root_pos_m[2]
    frames[:, 3] = 1.0
    frames[:, 7:] = robot.default_q
    out = render_rows(robot, [frames, frames], ["stand", "stand"], tmp_path / "s.png",
                      n_cols=3, height=40, width=50, target_w=[None, np.array([0.3, 0, 1])])
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n"
    w, h = int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    assert (w, h) == (150, 80)
    idat = data[data.index(b"IDAT") + 4:data.index(b"IEND") - 8]
    pixels = np.frombuffer(zlib.decompress(idat), np.uint8).reshape(80, 1 + 150 * 3)[:, 1:]
    assert pixels.std() > 5  # something was drawn
