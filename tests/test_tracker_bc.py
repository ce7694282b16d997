"""Demo-tracker training: the privileged teacher balances where plain PD falls; DAgger rolls
out, labels, trains, checkpoints and resumes; the evaluation applies the paper's failures."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk.hal.mujoco_backend import MujocoBackend
from rbfm_sdk.models.checkpoint import load_tracker_checkpoint
from rbfm_sdk.models.configs import TrackerConfig
from rbfm_sdk.training.tracker_bc import TrackerBCConfig, run_episode, train_tracker
from rbfm_sdk.training.tracker_eval import (
    PassthroughTracker,
    TeacherTracker,
    track_reference,
)


def standing(robot, ticks=150):
    ref = np.zeros((ticks, 36))
    ref[:, 0:3] = robot.initial_root_pos_m
    ref[:, 3] = 1.0
    ref[:, 7:] = robot.default_q
    return ref


def test_teacher_survives_pushes_that_fell_plain_pd(robot):
    """100 N / 0.1 s standing pushes in 8 directions on torso and pelvis. Measured: plain PD
    fails 9 of 16; the teacher 2 (the sagittal torso pushes, forward and back: without a hip
    strategy or a step its ankles cannot take 0.3 m/s of CoM velocity)."""
    failed = {"plain": [], "teacher": []}
    with MujocoBackend(robot) as backend:
        trackers = {"plain": PassthroughTracker(robot), "teacher": TeacherTracker(robot, backend)}
        for body in ("torso_link", "pelvis"):
            for k in range(8):
                a = k * np.pi / 4
                push = (25, body, 100.0 * np.array([np.cos(a), np.sin(a), 0.0]))
                for name, tracker in trackers.items():
                    r = track_reference(robot, backend, tracker, standing(robot), push=push)
                    if not r.success:
                        failed[name].append((body, k))
    assert len(failed["plain"]) >= 7, failed
    assert set(failed["teacher"]) <= {("torso_link", 0), ("torso_link", 4)}, failed


def test_episode_labels_every_visited_state(robot):
    spec = TrackerConfig.demo().obs
    ep = run_episode(robot, standing(robot, 60), spec, rng=np.random.default_rng(0),
                     cfg=TrackerBCConfig(max_command_latency_s=0.0), push=False)
    assert ep.labels.shape == (60, robot.n_joints) and not ep.fell
    assert ep.proprio.shape == (60, spec.history_len, spec.proprio_dim)
    assert ep.goals.shape == (60, spec.n_goals, spec.goal_dim)
    # the demo spec's feed-forward is computed outside the network: standing still, the
    # labels (the network's part) are the reference everywhere but the balanced ankles
    assert spec.feedforward == "inverse_dynamics"
    ankles = [robot.joint_index(f"{s}_ankle_{j}_joint") for s in ("left", "right")
              for j in ("pitch", "roll")]
    assert np.allclose(np.delete(ep.labels[-1], ankles), 0.0, atol=1e-6)
    assert 0.0 < np.abs(ep.labels[-1][ankles]).max() < 1.0


def test_feedforward_is_the_standing_torque_over_kp(robot):
    """The runtime-side feed-forward equals the torques the emulated robot needs to stand
    (measured by plain PD at rest), over kp."""
    from rbfm_sdk.dynamics import ReferenceDynamics

    tau = ReferenceDynamics(robot).frame(standing(robot, 3)).tau_nm
    with MujocoBackend(robot) as backend:
        track_reference(robot, backend, PassthroughTracker(robot), standing(robot, 100))
        needed = backend.read_state().tau_est_nm
    arms = [i for i, n in enumerate(robot.joint_names) if "shoulder" in n or "elbow" in n]
    np.testing.assert_allclose(tau[arms], needed[arms], atol=0.3)
    assert np.abs(tau[arms]).max() > 1.0  # gravity on the arms is not nothing
    knees = [robot.joint_index("left_knee_joint"), robot.joint_index("right_knee_joint")]
    np.testing.assert_allclose(tau[knees], needed[knees], rtol=0.3)


def test_feedforward_fades_a_lifting_foot_out_of_the_support(robot):
    """A foot a few millimetres above the other still carries weight, fading to none at
    SUPPORT_FADE_M: the feed-forward changes continuously with the height (a hard 5 mm
    contact cut moved the whole weight onto one leg at once), and a foot lifted clear of
    the fade is a swing foot."""
    from rbfm_sdk.dynamics import SUPPORT_FADE_M, ReferenceDynamics
    from rbfm_sdk.training.ik import G1Kinematics

    kin, dyn = G1Kinematics(robot), ReferenceDynamics(robot)
    frame = standing(robot, 1)[0]
    kin.set_frame(frame)
    feet = np.array([kin.foot_pose(s)[0] for s in (0, 1)])

    def lifted(dz_m: float) -> np.ndarray:
        pos = feet.copy()
        pos[1, 2] += dz_m
        ik = kin.solve_legs(frame[:3], frame[3:7], frame[7:], pos, np.zeros(2), iters=20)
        assert ik.err_m < 1e-4
        return np.tile(np.concatenate([frame[:7], ik.q]), (3, 1))

    rolls = [robot.joint_index(n) for n in ("left_hip_roll_joint", "left_ankle_roll_joint")]
    heights = np.arange(0.0, SUPPORT_FADE_M + 0.006, 0.002)
    tau = np.array([dyn.frame(lifted(h)).tau_nm[rolls] for h in heights])
    change = np.abs(tau[-1] - tau[0])
    assert change.max() > 20.0  # N·m, from double to single support...
    assert np.all(np.abs(np.diff(tau, axis=0)) <= 0.25 * change + 0.5)  # ...over >= 4 steps
    np.testing.assert_allclose(tau[-1], tau[-2], atol=0.5)  # past the fade: the same swing
    assert dyn.frame(lifted(0.008)).stance.tolist() == [True, False]  # kinematics: 5 mm cut


def test_feedforward_removes_the_stiff_pd_sag(robot):
    """Holding the standing pose, plain PD sags under gravity; the teacher's inverse-dynamics
    offset holds the reference's angles on the joints its balance feedback leaves alone."""
    ref = standing(robot, 100)
    free = [i for i, name in enumerate(robot.joint_names)
            if not name.endswith(("hip_pitch_joint", "ankle_pitch_joint", "ankle_roll_joint"))]
    err = {}
    with MujocoBackend(robot) as backend:
        for name, tracker in (("pd", PassthroughTracker(robot)),
                              ("teacher", TeacherTracker(robot, backend))):
            track_reference(robot, backend, tracker, ref)
            err[name] = np.abs(backend.read_state().q_rad - robot.default_q)[free].mean()
    assert err["teacher"] < 0.2 * err["pd"], err


def test_training_checkpoints_and_resumes(robot, tmp_path):
    cfg = TrackerBCConfig(iterations=2, episodes_per_iteration=1, episode_s=0.6,
                          epochs_per_iteration=1, push_prob=0.0)
    refs = [standing(robot, 40)]
    train_tracker(robot, refs, tmp_path, cfg=cfg, resume=False, progress=lambda _: None)
    assert json.loads((tmp_path / "state.json").read_text())["next_iteration"] == 2
    assert (tmp_path / "curve.png").exists()
    lines = (tmp_path / "curve.csv").read_text().splitlines()
    assert len(lines) == 3
    more = TrackerBCConfig(**{**cfg.__dict__, "iterations": 3})
    train_tracker(robot, refs, tmp_path, cfg=more, resume=True, progress=lambda _: None)
    assert len((tmp_path / "curve.csv").read_text().splitlines()) == 4
    tcfg, net = load_tracker_checkpoint(tmp_path / "tracker.pt")
    assert tcfg == TrackerConfig.demo()


def test_root_relative_mpjpe_ignores_where_the_robot_stands_and_faces(robot):
    from rbfm_sdk import math3d
    from rbfm_sdk.kinematics import TrackedBodies

    with MujocoBackend(robot) as backend:
        fk = TrackedBodies(backend.model)
        ref = standing(robot, 1)[0]
        moved = ref.copy()
        moved[0:3] += [1.5, -2.0, 0.0]
        moved[3:7] = math3d.mul(math3d.from_yaw(2.0), ref[3:7])
        assert np.allclose(fk.local(ref), fk.local(moved), atol=1e-9)
        bent = ref.copy()
        bent[7 + robot.joint_index("left_elbow_joint")] += 0.5
        err = np.linalg.norm(fk.local(bent) - fk.local(ref), axis=-1)
        assert err.argmax() == list(fk.ids).index(backend.model.body("left_wrist_yaw_link").id)
        assert 0.0 < err.max() < 0.2


def test_cli_references_split_stationary_from_locomotion(robot, tmp_path):
    from rbfm_sdk.training.corpus import Motion, Segment, load_corpus, write_corpus
    from rbfm_sdk.training.tracker_cli import references

    frames = standing(robot, 20).astype(np.float32)
    travels = frames.copy()
    travels[:, 0] += np.linspace(0.0, 0.5, 20)  # a "reach" that walks to its target
    motions = [Motion(name=f"m{i}", frames=f, split="train",
                      segments=(Segment(start=0, end=20, action=a, texts=(a,)),))
               for i, (a, f) in enumerate((("wave_left", frames), ("walk_forward", frames),
                                           ("turn_left", frames), ("squat", frames),
                                           ("reach_left", travels)))]
    write_corpus(motions, tmp_path, name="tiny")
    corpus = load_corpus(tmp_path)
    assert len(references(corpus, "train")) == 5
    assert len(references(corpus, "train", "stationary")) == 2
    assert len(references(corpus, "train", "locomotion")) == 3
    with pytest.raises(ValueError, match="valid all, stationary, locomotion"):
        references(corpus, "train", "walking")


def test_teacher_walks_a_synthetic_walk_that_plain_pd_falls_on(robot):
    """Feed-forward + CoM feedback over the reference's stance feet track a 4 s walk in the
    emulator's physics (the teacher the demo tracker is distilled from)."""
    from rbfm_sdk.training.synthetic import ScriptItem, SyntheticGenerator

    walk = SyntheticGenerator(robot).generate(
        "w", [ScriptItem(action="walk_forward", duration_s=4.0)], seed=2).frames
    ref = np.asarray(walk, dtype=np.float64)
    assert ref[-1, 0] - ref[0, 0] > 0.5  # it does go somewhere
    with MujocoBackend(robot) as backend:
        plain = track_reference(robot, backend, PassthroughTracker(robot), ref)
        taught = track_reference(robot, backend, TeacherTracker(robot, backend), ref)
        end = backend.read_state().root.pos_m
    assert not plain.success
    assert taught.success and taught.mpjpe_m < 0.03, taught
    assert np.linalg.norm(end[:2] - ref[-1, :2]) < 0.3


@pytest.mark.parametrize("action", ["walk_forward", "turn_left"])
def test_shipped_demo_tracker_walks_a_fresh_synthetic_motion(robot, action):
    """The network in the shipped bundle (with the runtime's feed-forward) tracks a walk and a
    turn it never saw, open loop in the emulator, under the paper's failure definition."""
    from pathlib import Path

    import rbfm_sdk
    from rbfm_sdk.bundle import load_bundle
    from rbfm_sdk.training.synthetic import ScriptItem, SyntheticGenerator

    _, tracker, _ = load_bundle(Path(rbfm_sdk.__file__).parent / "bundles" / "demo", robot)
    tracker = tracker.skills  # the BFM network itself, without the bundle's gait blend
    ref = np.asarray(SyntheticGenerator(robot).generate(
        "m", [ScriptItem(action=action, duration_s=4.0)], seed=3).frames, dtype=np.float64)
    with MujocoBackend(robot) as backend:
        result = track_reference(robot, backend, tracker, ref)
        end = backend.read_state().root
    assert result.success and result.mpjpe_m < 0.03, result
    assert np.linalg.norm(end.pos_m[:2] - ref[-1, :2]) < 0.3
