"""DAgger from a reference-driven spec policy (TWIST2's contract, on a generated ONNX model
of the same shape) into the BFM: the label of a known state against one computed by hand,
and a tiny iteration end to end in the MuJoCo emulator that checkpoints and resumes."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest
import torch

from rbfm_sdk.dynamics import ReferenceDynamics
from rbfm_sdk.models.checkpoint import load_tracker_checkpoint
from rbfm_sdk.models.configs import TrackerConfig
from rbfm_sdk.models.observation import FEEDFORWARD_OFFSETS, ObservationBuilder
from rbfm_sdk.policies.reference_tracker import SpecTracker
from rbfm_sdk.policies.spec import load_spec
from rbfm_sdk.training import tracker_distill as td
from rbfm_sdk.training.tracker_bc import cached_emulator, reference_window, start_at_reference
from tests.test_policies_reference import ACT, OBS, spec_for, write_linear_onnx


@pytest.fixture(scope="module")
def twist2_like(tmp_path_factory):
    """A TWIST2-contract model whose target is the reference's joints plus a constant
    offset (raw = 2 (ref_dof_pos − default) + 0.1): its own gains (TWIST2's), not the
    robot's, so the torque matching is exercised."""
    spec = load_spec("twist2")
    default = np.array([spec.default_q_rad[n] for n in spec.joint_names or ()])
    w = np.zeros((OBS, ACT))
    w[6 + np.arange(ACT), np.arange(ACT)] = 2.0
    tmp = tmp_path_factory.mktemp("distill")
    model = write_linear_onnx(tmp / "twist2_like.onnx", w, -2.0 * default + 0.1)
    return spec_for(model, tmp), model


def _wave(robot, seconds: float) -> np.ndarray:
    t = np.arange(int(seconds * 50)) / 50
    frames = np.zeros((len(t), 36))
    frames[:, 0:3] = robot.initial_root_pos_m
    frames[:, 3] = 1.0
    frames[:, 7:] = robot.default_q
    sh = robot.joint_index("right_shoulder_pitch_joint")
    frames[:, 7 + sh] = -0.3 * (1 - np.cos(2 * np.pi * 0.5 * t))
    return frames


def test_the_label_is_the_torque_matched_teacher_target_minus_the_feedforward(
        robot, twist2_like):
    spec_path, model = twist2_like
    ref = _wave(robot, 1.0)
    ref[:, 7:] += 0.05 * np.sin(np.arange(29))  # not the default pose
    obs = TrackerConfig.demo().obs
    cfg = td.DistillConfig(episode_s=0.02, push_prob=0.0, max_command_latency_s=0.0)
    teacher = td.TeacherPolicy(SpecTracker.load(spec_path, robot, model))
    ep = td.run_distill_episode(robot, ref, obs, teacher, rng=np.random.default_rng(0),
                                cfg=cfg, push=False)
    assert ep.labels.shape == (1, 29)

    # the same state by hand: the reference's first frame, its velocity
    backend, _, _ = cached_emulator(robot, 0.0)
    start_at_reference(backend, ref)
    state = backend.read_state()
    fresh = SpecTracker.load(spec_path, robot, model)
    q_t = fresh.act(state, state.root, reference_window(ref, 0, fresh.goal_offsets))
    np.testing.assert_allclose(q_t, ref[1, 7:] + 0.05, atol=1e-5)  # frame 0.02 s ahead
    kp_t, kd_t = fresh.kp_nm_per_rad, fresh.kd_nm_s_per_rad
    q, dq = state.q_rad, state.dq_rad_s
    tau_teacher = kp_t * (q_t - q) - kd_t * dq
    q_s = q + (tau_teacher + robot.kd * dq) / robot.kp  # the same torque under kp_s, kd_s
    ff = ReferenceDynamics(robot).frame(reference_window(ref, 0, FEEDFORWARD_OFFSETS)).tau_nm
    expected = (np.clip(q_s, robot.q_min, robot.q_max) - ff / robot.kp - robot.default_q) \
        / obs.action_scale
    assert np.abs(ff / robot.kp).max() > 0.01  # the feed-forward matters here
    assert not np.allclose(kp_t, robot.kp)
    np.testing.assert_allclose(ep.labels[0], expected, atol=1e-4)


def test_distill_label_maps_gains_then_removes_the_feedforward(robot):
    obs = TrackerConfig.demo().obs
    b = ObservationBuilder(obs, robot.default_q, np.full(29, obs.action_scale))
    rng = np.random.default_rng(1)
    from tests.test_policies_reference import _state

    state = _state(rng, robot)
    q_t = state.q_rad + 0.1
    kp_t, kd_t = 0.5 * robot.kp, 0.5 * robot.kd
    ff = np.full(29, 0.02)
    got = td.distill_label(b, q_t, state, (kp_t, kd_t), (robot.kp, robot.kd), ff,
                           robot.q_min - 10, robot.q_max + 10)
    # half the stiffness: half the offset; half the damping: + 0.5 kd dq / kp
    q_s = state.q_rad + 0.05 + 0.5 * robot.kd / robot.kp * state.dq_rad_s
    np.testing.assert_allclose(got, (q_s - ff - robot.default_q) / obs.action_scale,
                               atol=1e-9)


def test_one_iteration_checkpoints_and_a_second_call_resumes(robot, twist2_like, tmp_path):
    spec_path, model = twist2_like
    teacher = td.TeacherPolicy(SpecTracker.load(spec_path, robot, model))
    sources = [td.MotionSource("wave", [_wave(robot, 2.0)])]
    cfg = td.DistillConfig(iterations=1, episodes_per_iteration=1, episode_s=0.4,
                           steps_per_iteration=3, batch_size=8, push_prob=0.0)
    out = tmp_path / "run"
    said: list[str] = []
    ckpt = td.train_distill(robot, sources, teacher, out, cfg=cfg, progress=said.append)
    assert "fine-tuning" in said[0]
    assert json.loads((out / "state.json").read_text()) == {"next_iteration": 1}
    _, first = load_tracker_checkpoint(ckpt)
    _, demo = load_tracker_checkpoint(td.DEFAULT_INIT)
    moved = [not torch.equal(a, b) for a, b in zip(first.state_dict().values(),
                                                    demo.state_dict().values(), strict=True)]
    assert any(moved)  # three steps of fine-tuning changed the demo weights

    # resumed: iteration 1, from the checkpoint's weights (no steps: they stay as loaded)
    cfg2 = td.DistillConfig(iterations=2, episodes_per_iteration=1, episode_s=0.4,
                            steps_per_iteration=0, batch_size=8, push_prob=0.0)
    said.clear()
    td.train_distill(robot, sources, teacher, out, cfg=cfg2, progress=said.append)
    assert said[0].startswith("resuming at iteration 1")
    assert json.loads((out / "state.json").read_text()) == {"next_iteration": 2}
    _, second = load_tracker_checkpoint(out / "tracker_it001.pt")
    for a, b in zip(first.state_dict().values(), second.state_dict().values(), strict=True):
        assert torch.equal(a, b)
    with (out / "curve.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [int(r["iteration"]) for r in rows] == [0, 1]
    assert all(int(r["samples"]) == 20 for r in rows)  # 0.4 s at 50 Hz, no fall
    with np.load(out / "data_001.npz") as z:
        assert z["labels"].shape == (20, 29) and np.isfinite(z["labels"]).all()
