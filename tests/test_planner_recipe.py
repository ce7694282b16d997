"""The planner recipe: schedule, heading-frame maths, losses, exact resume, CLI."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from rbfm_sdk import math3d
from rbfm_sdk.cli import main
from rbfm_sdk.models.checkpoint import load_planner_checkpoint
from rbfm_sdk.models.planner import PlannerConfig
from rbfm_sdk.training import torch_frames as tf
from rbfm_sdk.training.corpus import Motion, Segment, single_label, to_heading_batch, write_corpus
from rbfm_sdk.training.planner_recipe import PlannerTrainer, RecipeConfig, hash_encoder

pytestmark = pytest.mark.usefixtures("one_torch_thread")

TINY = PlannerConfig(n_layers=1, d_model=32, n_heads=4)


def _motion(name: str, n: int, speed: float, turn: float, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) / 50.0
    yaw = turn * t
    f = np.zeros((n, 36), np.float32)
    f[:, 0] = np.cumsum(speed * np.cos(yaw)) / 50.0
    f[:, 1] = np.cumsum(speed * np.sin(yaw)) / 50.0
    f[:, 2] = 0.75
    f[:, 3:7] = math3d.from_yaw(yaw)
    f[:, 7:] = 0.2 * np.sin(2.0 * t[:, None] + rng.normal(size=29))
    return f


@pytest.fixture(scope="module")
def corpus_dir(tmp_path_factory):
    rng = np.random.default_rng(0)
    out = tmp_path_factory.mktemp("corpus")
    motions = [single_label(f"walk{i}", _motion("w", 200, 0.6, 0.0, rng), "walk",
                            ("walk forward", "go ahead"), "test") for i in range(8)]
    motions += [single_label(f"turn{i}", _motion("t", 200, 0.0, 0.8, rng), "turn",
                             ("turn left",), "test") for i in range(8)]
    f = _motion("r", 220, 0.0, 0.0, rng)
    motions.append(Motion(name="reach", frames=f, source="test", segments=(
        Segment(start=0, end=220, action="reach", texts=("reach it",), target_w=(0.4, 0.2, 1.0)),
    )))
    write_corpus(motions, out, name="tiny")
    return out


def _recipe(**kw) -> RecipeConfig:
    base = dict(steps=8, batch_size=4, teacher_frac=0.25, decay_frac=0.25, p_gt_min=0.0,
                ckpt_every=4, log_every=1, val_windows=8, rollout_sample_steps=1)
    base.update(kw)
    return RecipeConfig(**base)


def test_schedule_warms_up_then_decays_linearly():
    r = RecipeConfig(steps=1000, teacher_frac=0.3, decay_frac=0.4, p_gt_min=0.5)
    assert r.p_gt(0) == r.p_gt(300) == 1.0
    assert r.p_gt(500) == pytest.approx(0.75)
    assert r.p_gt(700) == r.p_gt(999) == pytest.approx(0.5)
    assert dataclasses.replace(r, rollout_chunks=1).p_gt(999) == 1.0  # teacher forcing only
    with pytest.raises(ValueError, match="p_gt_min"):
        RecipeConfig(p_gt_min=1.5)


def test_torch_heading_frames_match_numpy_and_invert():
    rng = np.random.default_rng(1)
    frames = rng.normal(size=(3, 5, 36))
    frames[..., 3:7] = math3d.normalize(math3d.mul(
        math3d.from_yaw(rng.uniform(-3, 3, size=(3, 5))),
        math3d.from_axis_angle(np.array([1.0, 0, 0]), rng.uniform(-0.3, 0.3, size=(3, 5)))))
    ref = frames[:, 2]
    expect = to_heading_batch(frames, ref)
    got = tf.to_heading(torch.from_numpy(frames), torch.from_numpy(ref)).numpy()
    np.testing.assert_allclose(got, expect, atol=1e-9)
    back = tf.from_heading(torch.from_numpy(got), torch.from_numpy(ref)).numpy()
    same = np.sign(np.sum(back[..., 3:7] * frames[..., 3:7], axis=-1, keepdims=True))
    np.testing.assert_allclose(back[..., :3], frames[..., :3], atol=1e-9)
    np.testing.assert_allclose(back[..., 3:7] * same, frames[..., 3:7], atol=1e-9)
    p = torch.from_numpy(rng.normal(size=(3, 3)))
    r = torch.from_numpy(ref)
    np.testing.assert_allclose(tf.point_from_heading(tf.point_to_heading(p, r), r), p, atol=1e-9)


def test_rollout_prefix_is_canonical_and_losses_are_finite(corpus_dir, tmp_path):
    tr = PlannerTrainer(corpus_dir, tmp_path, _recipe(), TINY, hash_encoder())
    batch = tr.sampler.sample(4, np.random.default_rng(0))
    pre = tr._rollout_prefix(batch, 2)
    assert pre.shape == (4, 20, 36)
    np.testing.assert_allclose(pre[:, -1, :2].numpy(), 0.0, atol=1e-5)
    np.testing.assert_allclose(tf.quat_yaw(pre[:, -1, 3:7]).numpy(), 0.0, atol=1e-5)
    out = tr.losses(batch, 2, torch.tensor([True, False, True, False]), torch.full((4,), 0.05))
    assert all(torch.isfinite(v) for v in out.values())
    assert out["loss"] >= out["l_diff"]


def test_training_reduces_the_loss(corpus_dir, tmp_path):
    tr = PlannerTrainer(corpus_dir, tmp_path, _recipe(steps=30, ckpt_every=30, lr=5e-3,
                                                      lr_warmup_steps=3, teacher_frac=1.0),
                        TINY, hash_encoder())
    before = tr.val_loss()
    tr.run()
    assert tr.val_loss() < 0.7 * before


def test_resume_reproduces_an_uninterrupted_run(corpus_dir, tmp_path):
    straight = PlannerTrainer(corpus_dir, tmp_path / "a", _recipe(), TINY, hash_encoder())
    straight.run()
    first = PlannerTrainer(corpus_dir, tmp_path / "b", _recipe(), TINY, hash_encoder())
    first.run(minutes=0.0)  # stops (and checkpoints) after one step
    assert first.step == 1
    again = PlannerTrainer(corpus_dir, tmp_path / "b", _recipe(), TINY, hash_encoder())
    again.resume()
    again.run()
    for (name, a), (_, b) in zip(straight.net.state_dict().items(),
                                 again.net.state_dict().items(), strict=True):
        assert torch.equal(a, b), name
    rows = again.log.rows()
    assert [int(r["step"]) for r in rows] == list(range(1, 9))
    cfg, sampler = load_planner_checkpoint(tmp_path / "b" / "planner.pt")
    assert cfg == TINY
    out = sampler(torch.zeros(20, 36) + torch.tensor([0, 0, 0.75, 1] + [0] * 32),
                  torch.zeros(384), torch.zeros(3), False, False, 0, 1.0, 1.0)
    assert out.shape == (40, 36) and torch.isfinite(out).all()


def test_resume_refuses_a_different_recipe(corpus_dir, tmp_path):
    PlannerTrainer(corpus_dir, tmp_path, _recipe(), TINY, hash_encoder()).run(minutes=0.0)
    other = PlannerTrainer(corpus_dir, tmp_path, _recipe(lr=1e-2), TINY, hash_encoder())
    with pytest.raises(ValueError, match=r"recipe differs .*'lr'"):
        other.resume()


def test_cli_trains_resumes_and_reports_missing_recipes(corpus_dir, tmp_path, capsys,
                                                        monkeypatch):
    args = ["train", "planner", "--corpus", str(corpus_dir), "--out", str(tmp_path / "run"),
            "--steps", "3", "--batch-size", "2", "--ckpt-every", "2", "--size", "tiny",
            "--text-encoder", "hash"]
    assert main(args) == 0
    assert (tmp_path / "run" / "planner.pt").exists()
    assert main(args) == 2  # refuses to overwrite without --resume
    assert main(args + ["--resume", "--steps", "3"]) == 0
    assert "done at step 3" in capsys.readouterr().out
    from rbfm_sdk.commands import train

    monkeypatch.setitem(train.RECIPES, "tracker", "rbfm_sdk.training._no_such_recipe")
    assert main(["train", "tracker"]) == 2
    assert "tracker: not available in this build" in capsys.readouterr().err


def test_dense_representation_ablation_trains_and_plans_compact_frames(corpus_dir, tmp_path):
    from rbfm_sdk.training.dense import DENSE_DIM, DensePlanner, to_compact, to_dense

    seq = torch.from_numpy(np.stack([_motion("w", 30, 0.5, 0.4, np.random.default_rng(2))]))
    d = to_dense(seq)
    assert d.shape == (1, 30, DENSE_DIM)
    torch.testing.assert_close(to_compact(d), seq)
    np.testing.assert_allclose(d[0, 5:, 36].numpy(), 0.5 * np.cos(0.4 * np.arange(4, 29) / 50),
                               atol=2e-3)  # heading-frame x velocity of the root
    np.testing.assert_allclose(d[0, 5:, 41].numpy(), 0.4, atol=1e-3)  # yaw rate (body z)
    cfg = dataclasses.replace(TINY, frame_dim=DENSE_DIM)
    tr = PlannerTrainer(corpus_dir, tmp_path, _recipe(steps=2, representation="dense"), cfg,
                        hash_encoder())
    tr.run()
    _, sampler = load_planner_checkpoint(tmp_path / "planner.pt")
    out = DensePlanner(sampler, cfg).plan(tr.val_batch.prefix[0], None, None, seed=1)
    assert out.shape == (40, 36) and np.all(np.isfinite(out))


def test_resume_accepts_a_run_saved_before_a_recipe_field_existed(corpus_dir, tmp_path):
    PlannerTrainer(corpus_dir, tmp_path, _recipe(), TINY, hash_encoder()).run(minutes=0.0)
    path = tmp_path / "train_state.pt"
    st = torch.load(path, weights_only=True)
    del st["recipe"]["representation"]  # as written by an older recipe
    torch.save(st, path)
    again = PlannerTrainer(corpus_dir, tmp_path, _recipe(), TINY, hash_encoder())
    again.resume()
    assert again.step == 1


def test_a_run_saved_before_the_contact_loss_resumes_only_without_it(corpus_dir, tmp_path):
    PlannerTrainer(corpus_dir, tmp_path, _recipe(), TINY, hash_encoder()).run(minutes=0.0)
    path = tmp_path / "train_state.pt"
    st = torch.load(path, weights_only=True)
    del st["recipe"]["w_contact"], st["recipe"]["start_stop_weight"]  # an older run's recipe
    torch.save(st, path)
    now = PlannerTrainer(corpus_dir, tmp_path, _recipe(), TINY, hash_encoder())
    with pytest.raises(ValueError, match=r"'start_stop_weight', 'w_contact'"):
        now.resume()
    old = PlannerTrainer(corpus_dir, tmp_path, _recipe(w_contact=0.0, start_stop_weight=1.0),
                         TINY, hash_encoder())
    old.resume()
    assert old.step == 1 and old.feet is None


def test_init_from_fine_tunes_from_a_checkpoint_and_refuses_another_size(corpus_dir, tmp_path):
    base = PlannerTrainer(corpus_dir, tmp_path / "base", _recipe(), TINY, hash_encoder())
    base.run()
    ft = PlannerTrainer(corpus_dir, tmp_path / "ft", _recipe(seed=7), TINY, hash_encoder())
    ft.init_from(tmp_path / "base" / "planner.pt")
    assert ft.step == 0
    for (name, a), (_, b) in zip(base.net.state_dict().items(), ft.net.state_dict().items(),
                                 strict=True):
        assert torch.equal(a, b), name
    wider = PlannerTrainer(corpus_dir, tmp_path / "w", _recipe(), dataclasses.replace(
        TINY, d_model=64), hash_encoder())
    with pytest.raises(ValueError, match="model config"):
        wider.init_from(tmp_path / "base" / "planner.pt")


def test_init_from_renormalizes_only_the_dimensions_the_new_data_moves_away(corpus_dir,
                                                                            tmp_path):
    """Fine-tuning on data whose last joint sits 1 rad off the checkpoint's data (the demo
    planner's wrists on the expert corpora): that dimension takes the new data's statistics,
    every other keeps the checkpoint's."""
    base = PlannerTrainer(corpus_dir, tmp_path / "base", _recipe(), TINY, hash_encoder())
    base.run()
    rng = np.random.default_rng(1)
    shifted = []
    for i in range(8):
        f = _motion("w", 200, 0.6, 0.0, rng)
        f[:, 35] += 1.0
        shifted.append(single_label(f"walk{i}", f, "walk", ("walk forward",), "test"))
    write_corpus(shifted, tmp_path / "shifted", name="shifted")
    ft = PlannerTrainer(tmp_path / "shifted", tmp_path / "ft", _recipe(), TINY, hash_encoder())
    ft.init_from(tmp_path / "base" / "planner.pt")
    assert ft.renormalized == [35]
    old_mean, new_mean = base.net.state_mean, ft.net.state_mean
    assert torch.equal(old_mean[:35], new_mean[:35])
    assert torch.equal(base.net.state_std[:35], ft.net.state_std[:35])
    assert abs(float(new_mean[35] - old_mean[35]) - 1.0) < 0.1
    same = PlannerTrainer(corpus_dir, tmp_path / "same", _recipe(), TINY, hash_encoder())
    same.init_from(tmp_path / "base" / "planner.pt")
    assert same.renormalized == []


def test_torch_foot_kinematics_match_the_emulator_model_and_have_gradients(robot):
    from rbfm_sdk.training.curation import Curator
    from rbfm_sdk.training.torch_fk import FootKinematics

    rng = np.random.default_rng(3)
    frames = np.zeros((6, 36))
    frames[:, 0:3] = [0.3, -0.2, 0.78]
    frames[:, 3:7] = math3d.normalize(rng.normal(size=(6, 4)) * [1, 0.1, 0.1, 1] + [3, 0, 0, 0])
    frames[:, 7:] = np.clip(robot.default_q + rng.normal(0, 0.3, (6, 29)), robot.q_min,
                            robot.q_max)
    geo = Curator(robot)._geometry(frames)
    x = torch.from_numpy(frames).requires_grad_()
    soles = FootKinematics(robot)(x)
    np.testing.assert_allclose(soles[..., 2].detach().numpy(), geo["sole_z"], atol=1e-9)
    np.testing.assert_allclose(soles[..., :2].detach().numpy(), geo["sole_xy"], atol=1e-9)
    soles[:, 0, :, 2].sum().backward()  # the left soles' height: left leg joints and root
    grad = x.grad.numpy()
    assert np.all(grad[:, 2] == 4.0) and np.abs(grad[:, 7:13]).sum() > 0
    np.testing.assert_array_equal(grad[:, 13:19], 0.0)  # not the right leg


def test_contact_loss_prices_sliding_stance_feet_only(corpus_dir, tmp_path, robot):
    tr = PlannerTrainer(corpus_dir, tmp_path, _recipe(), TINY, hash_encoder())
    stand = np.tile(np.concatenate([[0.0, 0.0, robot.initial_root_pos_m[2], 1, 0, 0, 0],
                                    robot.default_q]), (1, 41, 1))
    gt = torch.from_numpy(stand)
    assert float(tr._contact_loss(gt[:, :1], gt[:, 1:], gt[:, 1:])) == 0.0
    slide = gt.clone()
    slide[:, 1:, 0] += 0.006 * torch.arange(1, 41, dtype=slide.dtype)  # 0.3 m/s, feet down
    loss = float(tr._contact_loss(gt[:, :1], gt[:, 1:], slide[:, 1:]))
    assert loss == pytest.approx(0.3**2, rel=1e-6)
    # a ground truth that walks the same way has no stance feet to price
    assert float(tr._contact_loss(slide[:, :1], slide[:, 1:], gt[:, 1:])) == 0.0
