"""The target lead (``PlannerConfig.target_lead_s``): a moving target is asked for where it
will be, at the velocity seen between two requests (``runtime.replan.lead_point``); the
expert corpus labels its follow clips with the same point (``--follow-lead-s``)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk.localization.targets import Circle
from rbfm_sdk.runtime.replan import (
    LEAD_BASELINE_S,
    LEAD_MAX_SPEED_M_S,
    ReplanConfig,
    Replanner,
    lead_point,
)
from rbfm_sdk.training.expert_corpus import corpus_follow_lead_s
from tests.test_bench_ego_reset import Collect


def test_a_target_moving_in_the_plane_is_led_by_its_velocity_and_keeps_its_height():
    led = lead_point(np.array([1.0, 0.5, 0.9]), np.array([0.7, 0.5, 0.7]), 0.6, 1.0)
    np.testing.assert_allclose(led, [1.5, 0.5, 0.9])  # 0.5 m/s along x; z not extrapolated


def test_a_jump_faster_than_a_walk_is_not_led():
    jump = LEAD_MAX_SPEED_M_S * 0.6 + 0.05
    led = lead_point(np.array([jump, 0.0, 1.0]), np.zeros(3), 0.6, 2.0)
    np.testing.assert_allclose(led, [jump, 0.0, 1.0])


def test_the_lead_of_the_1m_circle_lands_near_where_the_target_will_be():
    c = Circle(radius=1.0, period=20.0)  # 0.31 m/s
    for t in np.linspace(0.0, 20.0, 9):
        led = lead_point(c.position_at(t), c.position_at(t - LEAD_BASELINE_S),
                         LEAD_BASELINE_S, 1.0)
        unled = np.linalg.norm(c.position_at(t) - c.position_at(t + 1.0))
        # the chord's velocity lags the tangent, and the circle curves away: 8 cm of 31
        assert np.linalg.norm(led - c.position_at(t + 1.0)) < 0.3 * unled


def _requests(lead_s: float, steps: list[tuple[int, np.ndarray | None, int]]) -> list:
    worker = Collect()
    rp = Replanner(worker, ReplanConfig(), dt_s=0.02, lockstep=True, target_lead_s=lead_s)
    prefix = np.zeros((20, 36))
    for k0, target, seq in steps:
        rp.submit(k0, prefix, None, target, seq)
        rp._in_flight = None
    return [r.target_w for r in worker.requests]


def test_the_replanner_leads_a_moving_target_from_its_second_request_on():
    a, b, c = np.array([1.0, 0.0, 0.9]), np.array([1.0, 0.3, 0.9]), np.array([1.0, 0.6, 0.9])
    got = _requests(1.2, [(0, a, 1), (30, b, 1), (60, c, 1)])
    np.testing.assert_allclose(got[0], a)  # nothing to estimate a velocity from yet
    np.testing.assert_allclose(got[1], [1.0, 0.9, 0.9])  # 0.5 m/s over 0.6 s, led 1.2 s
    np.testing.assert_allclose(got[2], [1.0, 1.2, 0.9])
    # the same requests, a planner without a lead: the targets as given
    for g, t in zip(_requests(0.0, [(0, a, 1), (30, b, 1), (60, c, 1)]), (a, b, c),
                    strict=True):
        np.testing.assert_allclose(g, t)


def test_a_new_command_a_long_gap_or_no_target_starts_the_estimate_again():
    a, b = np.array([1.0, 0.0, 0.9]), np.array([1.0, 0.3, 0.9])
    np.testing.assert_allclose(_requests(1.0, [(0, a, 1), (30, b, 2)])[1], b)  # new command
    np.testing.assert_allclose(_requests(1.0, [(0, a, 1), (200, b, 1)])[1], b)  # 4 s later
    got = _requests(1.0, [(0, a, 1), (30, None, 1), (60, b, 1)])
    assert got[1] is None
    np.testing.assert_allclose(got[2], b)


def _card(path, generator: str, moving: float, lead: float | None) -> str:
    path.mkdir()
    rand = {"moving_fraction": moving, **({} if lead is None else {"follow_lead_s": lead})}
    (path / "card.json").write_text(json.dumps(
        {"curation": {"generator": generator, "randomisation": rand}}))
    return str(path)


def test_a_planner_trained_on_led_follow_clips_takes_their_lead(tmp_path):
    syn = _card(tmp_path / "syn", "synthetic", 0.0, None)
    old = _card(tmp_path / "old", "expert", 1.0, None)  # a card from before the option
    led = _card(tmp_path / "led", "expert", 1.0, 1.0)
    still = _card(tmp_path / "still", "expert", 0.0, 2.0)  # no follow clips: no labels led
    assert corpus_follow_lead_s([syn, led, still]) == 1.0
    assert corpus_follow_lead_s([syn, old]) == 0.0
    with pytest.raises(ValueError, match="follow_lead_s=0.*follow_lead_s=1"):
        corpus_follow_lead_s([old, led])
