"""Ego-centric reset: the same scene translated and rotated gives the same plan up to that
transform (the fixture planner is not invariant itself: its text walk goes along its +x)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rbfm_sdk import math3d
from rbfm_sdk.errors import PlannerError
from rbfm_sdk.motion import JOINTS, ROOT_POS, ROOT_QUAT
from rbfm_sdk.runtime.egocentric import plan_world
from tests.fixtures.models import FixtureHashTextEncoder, write_fixture_models


@pytest.fixture(scope="module")
def planner(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("ego"), robot).load_planner()[0]


def walking_prefix(robot, yaw0: float, speed: float) -> np.ndarray:
    t = np.arange(20)
    f = np.zeros((20, 36))
    heading = yaw0 + 0.01 * t
    f[:, 0] = 0.3 + speed * np.cumsum(np.cos(heading))
    f[:, 1] = -0.2 + speed * np.cumsum(np.sin(heading))
    f[:, 2] = 0.78
    f[:, ROOT_QUAT] = math3d.from_yaw(heading)
    f[:, JOINTS] = robot.default_q + 0.05 * np.sin(t[:, None] * 0.3 + np.arange(29))
    return f


def transform(frames: np.ndarray, yaw: float, shift: np.ndarray) -> np.ndarray:
    return math3d.frames_from_heading(frames, shift, yaw)  # rotate by yaw, then translate


@settings(max_examples=25, deadline=None)
@given(yaw=st.floats(-np.pi, np.pi), dx=st.floats(-20, 20), dy=st.floats(-20, 20),
       text=st.booleans(), target=st.booleans())
def test_plans_are_equivariant_under_planar_rigid_motions(robot, planner, yaw, dx, dy, text,
                                                          target):
    prefix = walking_prefix(robot, 0.4, 0.01)
    goal = np.array([2.0, 1.0, 0.9]) if target else None
    emb = FixtureHashTextEncoder().encode("walk forward") if text else None
    shift = np.array([dx, dy, 0.0])
    a = plan_world(planner, prefix, emb, goal, seed=1)
    b = plan_world(planner, transform(prefix, yaw, shift), emb,
                   None if goal is None else transform(
                       np.concatenate([goal, [1, 0, 0, 0], np.zeros(29)])[None], yaw, shift
                   )[0, :3], seed=1)
    want = transform(a, yaw, shift)
    np.testing.assert_allclose(b[:, ROOT_POS], want[:, ROOT_POS], atol=1e-8)
    np.testing.assert_allclose(np.abs(np.sum(b[:, ROOT_QUAT] * want[:, ROOT_QUAT], axis=1)), 1.0,
                               atol=1e-10)
    np.testing.assert_allclose(b[:, JOINTS], want[:, JOINTS], atol=1e-10)


def test_without_the_reset_the_fixture_planner_is_not_equivariant(robot, planner):
    """The check above has teeth: planning directly in the world frame breaks it."""
    prefix = walking_prefix(robot, 0.4, 0.01)
    emb = FixtureHashTextEncoder().encode("walk forward")
    yaw, shift = 1.2, np.array([3.0, -1.0, 0.0])
    a = planner.plan(prefix, emb, None)
    b = planner.plan(transform(prefix, yaw, shift), emb, None)
    assert np.max(np.abs(b[:, ROOT_POS] - transform(a, yaw, shift)[:, ROOT_POS])) > 0.01


def test_the_planner_sees_its_own_origin_and_heading(robot, planner):
    seen = {}

    class Spy:
        prefix_len, chunk_len, text_dim = 20, 40, 16

        def plan(self, prefix_h, text_emb, target_h, seed=0):
            seen["prefix"], seen["target"] = prefix_h, target_h
            return np.tile(prefix_h[-1], (40, 1))

    prefix = walking_prefix(robot, 2.0, 0.02)
    plan_world(Spy(), prefix, None, prefix[-1, :3] + np.array([1.0, 0.0, 0.0]))
    newest = seen["prefix"][-1]
    np.testing.assert_allclose(newest[:2], 0.0, atol=1e-12)
    assert float(math3d.yaw(newest[ROOT_QUAT])) == pytest.approx(0.0, abs=1e-12)
    assert newest[2] == pytest.approx(0.78)  # height is kept
    np.testing.assert_allclose(np.linalg.norm(seen["target"][:2]), 1.0)


def test_bad_planner_output_is_a_planner_error(robot):
    class Broken:
        prefix_len, chunk_len, text_dim = 20, 40, 16

        def plan(self, prefix_h, text_emb, target_h, seed=0):
            return np.full((40, 36), np.nan)

    with pytest.raises(PlannerError, match="non-finite"):
        plan_world(Broken(), walking_prefix(robot, 0.0, 0.0), None, None)


@given(yaw=st.floats(-np.pi, np.pi), x=st.floats(-3, 3), y=st.floats(-3, 3))
@settings(max_examples=50, deadline=None)
def test_a_point_goes_into_the_heading_frame_and_back(yaw, x, y):
    origin = np.array([x, y, 0.0])
    p = np.array([1.0 + x, -0.5, 0.9])
    h = math3d.point_to_heading(p, origin, yaw)
    np.testing.assert_allclose(math3d.point_from_heading(h, origin, yaw), p, atol=1e-12)
    ahead = math3d.point_from_heading(np.array([1.0, 0.0, 0.0]), origin, yaw)
    np.testing.assert_allclose(ahead[:2] - origin[:2], [np.cos(yaw), np.sin(yaw)], atol=1e-12)
