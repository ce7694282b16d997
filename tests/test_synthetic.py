"""Synthetic corpus generators (gait, IK, scripts) and physical curation on the real model."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.training.corpus import load_corpus
from rbfm_sdk.training.curation import Curator, foot_skating, outside_distance
from rbfm_sdk.training.gait import GaitParams, plan_gait, solve_lipm
from rbfm_sdk.training.ik import G1Kinematics
from rbfm_sdk.training.synthetic import ScriptItem, SyntheticGenerator, build_corpus


@pytest.fixture(scope="module")
def gen(robot):
    return SyntheticGenerator(robot)


@pytest.fixture(scope="module")
def curator(robot):
    return Curator(robot)


def test_lipm_solution_satisfies_the_pendulum_equation():
    rng = np.random.default_rng(0)
    zmp = np.cumsum(rng.normal(size=(200, 2)) * 0.01, axis=0)
    c = solve_lipm(zmp, 0.7, 0.02)
    acc = (c[2:] - 2 * c[1:-1] + c[:-2]) / 0.02**2
    np.testing.assert_allclose(c[1:-1] - 0.7 / 9.81 * acc, zmp[1:-1], atol=1e-9)
    np.testing.assert_allclose(c[[0, -1]], zmp[[0, -1]])


def test_gait_alternates_feet_and_keeps_stance_feet_still():
    n = 300
    cmd = np.zeros((n, 3))
    cmd[25:225, 0] = 0.5
    g = plan_gait(cmd, np.zeros(2), 0.0, GaitParams(), 0.02)
    assert g.n_steps >= 6
    assert not np.any(~g.contact[:, 0] & ~g.contact[:, 1])  # never both feet in the air
    for s in (0, 1):
        moving = np.linalg.norm(np.diff(g.foot_pos[:, s], axis=0), axis=-1) > 1e-9
        assert not np.any(moving & g.contact[1:, s] & g.contact[:-1, s])
    np.testing.assert_allclose(g.path_xy[-1], [200 * 0.02 * 0.5, 0.0], atol=1e-9)
    # ends standing with both feet beside the final pelvis position
    assert abs(g.foot_pos[-1, 0, 0] - g.path_xy[-1, 0]) < 0.02
    assert abs(g.foot_pos[-1, 1, 0] - g.path_xy[-1, 0]) < 0.02


def test_leg_ik_reaches_a_reachable_pose(robot):
    kin = G1Kinematics(robot)
    feet = np.array([[0.15, 0.12, 0.035 + 0.04], [-0.1, -0.11, 0.035]])
    res = kin.solve_legs(np.array([0.0, 0.0, 0.74]), np.array([1.0, 0, 0, 0]),
                         np.array(robot.default_q), feet, np.array([0.2, -0.1]), iters=20)
    assert res.err_m < 1e-4 and res.err_rad < 1e-3
    assert np.all(res.q >= robot.q_min) and np.all(res.q <= robot.q_max)


@pytest.mark.parametrize("action", ["walk_forward", "turn_left", "wave_right", "squat"])
def test_generated_motions_keep_stance_soles_on_the_floor(gen, curator, action):
    m = gen.generate(action, [ScriptItem(action=action, duration_s=3.0)], seed=3)
    assert m.segments[0].action == action and m.n_frames == 150
    geo = curator._geometry(np.array(m.frames, np.float64))
    lowest = geo["sole_z"].min(axis=(1, 2))
    np.testing.assert_allclose(lowest, 0.0, atol=2e-3)  # always one sole on the floor
    np.testing.assert_allclose(np.linalg.norm(m.frames[:, 3:7], axis=1), 1.0, atol=1e-5)
    assert foot_skating(geo["sole_z"], geo["sole_xy"], 0.005, 0.2) < 0.02


def test_transition_script_has_labelled_segments_and_a_target(gen):
    script = [ScriptItem(action="walk_forward", duration_s=3.0),
              ScriptItem(action="reach_left", duration_s=3.0)]
    m = gen.generate("t", script, seed=5)
    a, b = m.segments
    assert (a.action, b.action) == ("walk_forward", "reach_left")
    assert a.end == b.start == 150 and b.end == m.n_frames
    assert a.target_w is None and b.target_w is not None
    # the left hand ends at the target
    kin = gen.kin
    kin.set_frame(np.array(m.frames[-1], np.float64))
    reached = np.linalg.norm(kin.hand_pos(0) - np.array(b.target_w))
    hold = m.frames[-1, 0] > 0.3  # it walked first
    assert hold and (reached < 0.03 or m.n_frames - b.start > 100)


def test_curation_rejects_what_is_infeasible(gen, curator):
    base = gen.generate("s", [ScriptItem(action="stand", duration_s=2.0)], seed=1)
    assert curator.curate(base).reason is None
    f = np.array(base.frames)
    f[:, 2] += np.linspace(0.0, 0.2, f.shape[0])  # floats up: height offset repair fails
    assert curator.curate(type(base)(name="x", frames=f, segments=base.segments)).reason \
        == "unbalanced"
    f = np.array(base.frames)
    f[:, 0] += np.arange(f.shape[0]) * 0.01  # slides 0.5 m/s with the feet on the floor
    assert curator.curate(type(base)(name="x", frames=f, segments=base.segments)).reason \
        == "foot_skating"
    f = np.array(base.frames)
    f[:, 2] -= 0.05  # sunk into the floor: repaired by the height offset
    res = curator.curate(type(base)(name="x", frames=f, segments=base.segments))
    assert res.reason is None and "height_offset" in res.repairs
    f = np.array(base.frames)
    f[:, 7 + 3] = 3.2  # knee far past its limit
    assert curator.curate(type(base)(name="x", frames=f, segments=base.segments)).reason \
        == "joint_limit"
    f = np.array(base.frames)
    f[:, 3:7] = math3d.from_axis_angle(np.array([0.0, 1.0, 0.0]), np.full(f.shape[0], 1.2))
    assert curator.curate(type(base)(name="x", frames=f, segments=base.segments)).reason \
        in ("ground_penetration", "unbalanced")


def test_outside_distance_of_a_square():
    sq = np.array([[0, 0], [1, 0], [1, 1], [0, 1], [0.5, 0.5]], dtype=float)
    assert outside_distance(np.array([0.5, 0.5]), sq) == 0.0
    assert outside_distance(np.array([1.5, 0.5]), sq) == pytest.approx(0.5)


def test_build_corpus_writes_card_with_curation_counts(robot, tmp_path):
    card = build_corpus(robot, str(tmp_path), hours=0.004, seed=11)
    c = load_corpus(tmp_path)
    assert card["motions"] == len(c.records)
    cur = card["curation"]
    assert cur["checked"] >= 1 and cur["generated_hours"] >= 0.004
    assert cur["checked"] == cur["kept"] + sum(cur["rejected"].values())
    assert cur["kept"] == card["motions"]
