"""The dynamically verified corpus: clips recorded from the MuJoCo physics under the real
holosoma expert, starting and ending at a standstill, written and read back as a corpus."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.training import expert_corpus
from rbfm_sdk.training.corpus import load_corpus
from rbfm_sdk.training.expert_corpus import (
    ExpertCorpusConfig,
    ExpertRecorder,
    build_expert_corpus,
    pursuit_command,
    velocity_program,
)


def test_a_velocity_program_starts_and_ends_still():
    cmd = velocity_program(np.array([0.5, 0.0, 0.2]), stand0=50, hold=100, stand1=60)
    assert np.all(cmd[:50] == 0) and np.all(cmd[-60:] == 0)
    np.testing.assert_allclose(cmd[50 + 30 + 10], [0.5, 0.0, 0.2])
    assert np.all(np.abs(np.diff(cmd, axis=0)) < 0.05)  # ramped, no step


def test_pursuit_turns_towards_the_target_and_stops_at_it():
    left = pursuit_command(np.zeros(2), 0.0, np.array([0.0, 2.0]), 0.45)
    assert left[2] > 0 and left[0] < 0.05  # facing away: turn first
    ahead = pursuit_command(np.zeros(2), 0.0, np.array([2.0, 0.0]), 0.45)
    assert ahead[0] > 0.3 and abs(ahead[2]) < 1e-9
    assert not pursuit_command(np.zeros(2), 0.0, np.array([0.3, 0.1]), 0.45).any()


@pytest.mark.slow
def test_recorded_clips_are_the_physics_and_start_and_end_at_rest(robot, tmp_path):
    card = build_expert_corpus(robot, tmp_path / "c", hours=0.012,
                               cfg=ExpertCorpusConfig(seed=3, push_fraction=0.5))
    corpus = load_corpus(tmp_path / "c")
    assert card["curation"]["generator"] == "expert" and card["motions"] >= 3
    for i in range(len(corpus.records)):
        f = corpus.motion_frames(i).astype(np.float64)
        speed = np.hypot(*np.diff(f[:, :2], axis=0).T) * 50
        assert speed[:10].max() < 0.1 and speed[-10:].max() < 0.15  # from and to rest
        assert 0.6 < f[:, 2].min() and f[:, 2].max() < 0.9  # standing height: no fall
        segs = corpus.segments(i)
        assert segs[0].action == "stand"
        assert segs[-1].action in ("stand", "reach_left", "reach_right")  # a reach holds still


@pytest.mark.slow
def test_walking_forward_under_the_expert_moves_forward(robot):
    rec = ExpertRecorder(robot, ExpertCorpusConfig(friction_range=(1.0, 1.0),
                                                   mass_scale_range=(1.0, 1.0)))
    program = velocity_program(np.array([0.5, 0.0, 0.0]), stand0=50, hold=200, stand1=50)
    out = rec.record(program, np.random.default_rng(0))
    assert out is not None
    frames, sent = out
    np.testing.assert_allclose(sent, program)
    d = frames[-1, :2] - frames[0, :2]
    assert d[0] > 1.2 and abs(d[1]) < 0.5, d  # measured 1.85 m ahead, 0.33 m right
    assert abs(float(math3d.wrap_angle(math3d.yaw(frames[-1, 3:7])))) < 0.3


def test_a_reach_holds_the_pose_where_the_pursuit_stopped():
    hold = np.array([1.0, 0.0, 0.0])
    assert not expert_corpus.hold_command(np.array([1.02, 0.01]), 0.05, hold).any()  # deadband
    back = expert_corpus.hold_command(np.array([1.2, 0.0]), 0.0, hold)
    assert back[0] < -0.2 and back[1] == 0.0  # stepped 0.2 m past it: walk back
    side = expert_corpus.hold_command(np.array([1.0, 0.0]), np.pi / 2, np.array([1.0, 0.2, 0.0]))
    assert side[0] > 0.2 and abs(side[1]) < 1e-9  # facing +y: the hold point is ahead
    assert side[2] < -0.5 + 1e-9  # and turn back to the heading it stopped at


@pytest.mark.slow
def test_walk_and_reach_puts_the_palm_on_the_target(robot):
    """The PhysHSI-style clip: pursue, stop at arm's length, reach with the left hand, hold.
    The palm is read back from the recorded (measured) frames by forward kinematics."""
    from rbfm_sdk.training.ik import G1Kinematics

    rec = ExpertRecorder(robot, ExpertCorpusConfig(friction_range=(1.0, 1.0),
                                                   mass_scale_range=(1.0, 1.0)))
    target = np.array([1.2, 0.5, 0.9])
    reach = expert_corpus.ReachPlan(side=0, settle=15, reach=60, hold=75)
    out = rec.record(None, np.random.default_rng(0), target_w=target, max_ticks=1000,
                     pursue_from=50, reach=reach)
    assert out is not None
    frames, _ = out
    kin = G1Kinematics(robot)
    palm = []
    for f in frames[-reach.ticks:]:
        kin.set_frame(f.astype(np.float64))
        palm.append(np.linalg.norm(kin.hand_pos(0) - target))
    assert palm[0] > 0.15 and palm[-1] < 0.03, (palm[0], palm[-1])  # from afar onto it
    arrived = np.hypot(*(target[:2] - frames[-1, :2]))
    assert 0.25 < arrived < 0.4  # at arm's length, where the pursuit stopped
    assert frames[:, 2].min() > 0.65  # standing throughout


def test_following_feeds_the_targets_velocity_forward_and_holds_the_standoff():
    v = np.array([0.0, 0.2])  # the target, 0.36 m ahead, moves to the left at 0.2 m/s
    at = expert_corpus.follow_command(np.zeros(2), 0.0, np.array([0.36, 0.0]), v, 0.36)
    assert abs(at[0]) < 1e-9 and at[1] == pytest.approx(0.2)  # side-step along with it
    assert at[2] == pytest.approx(0.2 / 0.36)  # and keep facing it
    far = expert_corpus.follow_command(np.zeros(2), 0.0, np.array([1.0, 0.0]), np.zeros(2), 0.36)
    assert far[0] > 0.4 and far[1] == 0.0 and far[2] == 0.0  # close in
    near = expert_corpus.follow_command(np.zeros(2), 0.0, np.array([0.2, 0.0]), np.zeros(2), 0.36)
    assert near[0] < 0.0  # too close: step back
    behind = expert_corpus.follow_command(np.zeros(2), 0.0, np.array([-1.0, 0.1]), np.zeros(2),
                                          0.36)
    assert behind[0] <= 0.1 and abs(behind[2]) == pytest.approx(0.8)  # turn before walking


@pytest.mark.slow
def test_follow_and_reach_keeps_the_palm_on_a_moving_target(robot):
    """The follow clip: the target circles at 0.3 m/s; the robot walks after it and keeps
    its palm on it while walking. A drawn follow clip relabels the target as it moves."""
    from rbfm_sdk.localization.targets import Circle
    from rbfm_sdk.training.ik import G1Kinematics

    rec = ExpertRecorder(robot, ExpertCorpusConfig(friction_range=(1.0, 1.0),
                                                   mass_scale_range=(1.0, 1.0)))
    circle = Circle(radius=1.0, period=2 * np.pi / 0.3, z=0.9)
    reach = expert_corpus.ReachPlan(side=1, settle=15, reach=60, hold=200)
    out = rec.record_follow(circle.position_at, np.random.default_rng(0), pursue_from=50,
                            reach=reach)
    assert out is not None
    frames, targets, near_at = out
    assert near_at < 50 + 6 * 50  # closed in within 6 s
    kin = G1Kinematics(robot)
    err = []
    for f, t in zip(frames[near_at + reach.settle + reach.reach:],
                    targets[near_at + reach.settle + reach.reach:], strict=True):
        kin.set_frame(f.astype(np.float64))
        err.append(np.linalg.norm(kin.hand_pos(1) - t))
    assert np.mean(err) < 0.08 and np.max(err) < 0.2, (np.mean(err), np.max(err))
    travel = np.linalg.norm(frames[-1, :2] - frames[near_at, :2])
    assert travel > 0.5  # it walked along with the target while reaching
    assert frames[:, 2].min() > 0.65

    m = expert_corpus._follow_clip(rec, 0, np.random.default_rng(4), 50, ("stand still",))
    assert m is not None  # (a drawn target; most clips are kept)
    segs = [s for s in m.segments if s.action.startswith("reach_")]
    assert segs[0].start == 50 and segs[-1].end == m.n_frames
    assert all(s.end - s.start <= expert_corpus.FOLLOW_SEGMENT_TICKS for s in segs)
    moved = np.linalg.norm(np.subtract(segs[-1].target_w, segs[0].target_w))
    assert moved > 0.5  # relabelled as the target moved

    # the same draw with its labels led 1 s (--follow-lead-s): the same target path (the
    # motion may differ: the emulator is shared), each label ahead by the target's velocity
    # (0.1-0.35 m/s) for 1 s, at the same height
    led_rec = ExpertRecorder(robot, replace(rec.cfg, follow_lead_s=1.0))
    led = expert_corpus._follow_clip(led_rec, 0, np.random.default_rng(4), 50, ("stand still",))
    assert led is not None
    n = min(len(led.segments), len(m.segments))
    ahead = [np.subtract(a.target_w, b.target_w) for a, b in zip(
        led.segments[10:n], m.segments[10:n], strict=True)]  # past the first 0.6 s of labels
    assert len(ahead) > 20
    assert all(0.05 < np.hypot(d[0], d[1]) < 0.4 and d[2] == 0.0 for d in ahead), ahead


def test_follow_targets_start_at_any_bearing_and_some_within_arms_reach():
    """Follow clips' targets: ahead only taught a planner to let a target that passed it go,
    and walking targets only to walk into one within reach."""
    rng = np.random.default_rng(0)
    starts = np.array([expert_corpus.moving_target(rng)(0.0) for _ in range(300)])
    bearing = np.arctan2(starts[:, 1], starts[:, 0])
    dist = np.hypot(starts[:, 0], starts[:, 1])
    assert np.mean(np.abs(bearing) > 2.0) > 0.1  # behind the robot
    near = dist < 0.65
    assert 0.15 < np.mean(near) < 0.45
    speeds = [np.linalg.norm(expert_corpus.moving_target(np.random.default_rng(s))(1.0)
                             - expert_corpus.moving_target(np.random.default_rng(s))(0.9)) / 0.1
              for s in range(100)]
    assert min(speeds) > 0.02 and max(speeds) < 0.5
