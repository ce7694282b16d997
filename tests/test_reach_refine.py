"""The reach refinement (:mod:`rbfm_sdk.runtime.reach_refine`): arm IK from the measured
body, blended into the tracker's goals and command to the tracker's free-arm share.

Real parts: the project's G1 model for the kinematics; for the closed loop the shipped demo
bundle (BFM + holosoma's walking expert in the gait blend), MuJoCo physics in lockstep, the
planner in its process, and the reaching session's palms from the emulator's bodies."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.types import RobotState
from rbfm_sdk.kinematics import G1HandKinematics
from rbfm_sdk.runtime.reach_refine import ARM, ReachRefineConfig, ReachRefiner

ROBOT = load_robot_config("g1_29dof")
DT = ROBOT.control_dt_s


def _stand() -> np.ndarray:
    return np.concatenate([ROBOT.initial_root_pos_m, ROBOT.initial_root_quat_wxyz,
                           ROBOT.default_q])


def _refiner(target: np.ndarray | None, share: float = 1.0,
             **cfg: float) -> tuple[ReachRefiner, list[np.ndarray | None], list[float]]:
    seen, shares = [target], [share]
    refiner = ReachRefiner(ROBOT, ReachRefineConfig(**cfg), lambda state: seen[0],
                           lambda: shares[0], DT)
    return refiner, seen, shares


STATE = object.__new__(RobotState)  # update() hands the state only to target_now


def _settle(refiner: ReachRefiner, frame: np.ndarray, ticks: int) -> None:
    for _ in range(ticks):
        refiner.update(STATE, frame)


def test_a_target_in_reach_puts_the_solved_palm_on_it_and_touches_only_that_arm():
    frame = _stand()
    kin = G1HandKinematics(ROBOT)
    kin.set_frame(frame)
    target = kin.hand_pos(1) + np.array([0.3, 0.1, 0.25])  # right hand, up and ahead
    refiner, _, _ = _refiner(target)
    _settle(refiner, frame, 100)
    assert refiner.side == 1 and refiner.share == pytest.approx(1.0)
    solved = frame.copy()
    solved[7:][ARM[1]] = refiner._q
    kin.set_frame(solved)
    assert np.linalg.norm(kin.hand_pos(1) - target) < 0.01

    goals = np.tile(frame, (3, 1))
    refiner.apply(goals)
    changed = np.flatnonzero(np.any(goals != frame, axis=0))
    assert set(changed) <= set(7 + ARM[1]) and changed.size > 0
    q = frame[7:].copy()
    refiner.command(q)
    changed = np.flatnonzero(q != frame[7:])
    assert set(changed) <= set(ARM[1]) and changed.size > 0
    assert np.all(q >= np.asarray(ROBOT.q_min)) and np.all(q <= np.asarray(ROBOT.q_max))


def test_the_arm_moves_no_faster_than_its_bound_and_the_weight_ramps():
    frame = _stand()
    refiner, _, _ = _refiner(np.array([0.35, -0.25, 1.15]), max_speed_rad_s=2.0,
                             rate_per_s=2.0)
    last = frame[7:][ARM[1]].copy()
    weights = []
    for _ in range(30):
        refiner.update(STATE, frame)
        assert np.max(np.abs(refiner._q - last)) <= 2.0 * DT + 1e-12
        last = refiner._q.copy()
        weights.append(refiner.weight)
    assert np.all(np.diff(weights) <= 2.0 * DT + 1e-12) and weights[-1] == 1.0


def test_nothing_changes_beyond_reach_beside_without_a_target_or_a_free_arm():
    frame = _stand()
    goals0 = np.tile(frame, (2, 1))
    for target, share in ((np.array([2.0, 0.0, 1.0]), 1.0), (None, 1.0),
                          (np.array([0.35, -0.25, 1.1]), 0.0),
                          (np.array([0.0, -0.45, 1.0]), 1.0)):  # in reach, but beside
        refiner, _, _ = _refiner(target, share)
        _settle(refiner, frame, 50)
        goals, q = goals0.copy(), frame[7:].copy()
        refiner.apply(goals)
        refiner.command(q)
        assert np.array_equal(goals, goals0) and np.array_equal(q, frame[7:])


def test_a_lost_target_lets_the_arm_go_at_the_weights_rate():
    frame = _stand()
    refiner, seen, _ = _refiner(np.array([0.35, -0.25, 1.1]), rate_per_s=2.0)
    _settle(refiner, frame, 40)
    assert refiner.weight == 1.0
    seen[0] = None
    _settle(refiner, frame, 10)
    assert refiner.weight == pytest.approx(1.0 - 10 * 2.0 * DT) and refiner.share == 0.0
    _settle(refiner, frame, 20)
    assert refiner.weight == 0.0


def test_a_released_arm_is_let_go_at_the_weights_rate():
    """The loop releases the arm on ticks it does not track the plan (HOLD, STOPPING)."""
    frame = _stand()
    refiner, _, _ = _refiner(np.array([0.35, -0.25, 1.1]), rate_per_s=2.0)
    _settle(refiner, frame, 40)
    shares = []
    for _ in range(30):
        refiner.release()
        shares.append(refiner.share)
    assert shares[0] == pytest.approx(1.0 - 2.0 * DT) and shares[-1] == 0.0
    assert np.all(np.diff(shares) >= -2.0 * DT - 1e-12)


def test_the_nearer_hand_takes_over_only_after_the_other_let_go():
    frame = _stand()
    refiner, seen, _ = _refiner(np.array([0.35, -0.25, 1.1]))
    _settle(refiner, frame, 40)
    assert refiner.side == 1
    seen[0] = np.array([0.35, 0.25, 1.1])  # now beside the left shoulder
    sides = []
    for _ in range(60):
        refiner.update(STATE, frame)
        sides.append((refiner.side, refiner.weight))
    switch = next(i for i, (side, _) in enumerate(sides) if side == 0)
    assert sides[switch - 1][1] == 0.0  # the right arm was let go first
    assert sides[-1] == (0, 1.0)


@pytest.mark.parametrize("field,value", [("reach_m", 0.0), ("fade_m", -1.0),
                                         ("iters", 0), ("switch_m", -0.1),
                                         ("bias_max_rad", 0.0)])
def test_a_bad_config_names_the_field(field, value):
    with pytest.raises(ConfigError, match=field):
        ReachRefineConfig(**{field: value})


def test_the_demo_bundle_reaches_a_target_it_walks_to_only_with_the_refinement():
    """The demo planner walks to a target 1.5 m ahead, its palm never within 0.15 m of it;
    with the arm driven while holosoma's expert walks, the palm reaches it."""
    pytest.importorskip("onnxruntime")
    from rbfm_sdk.runtime.reaching import ReachingConfig
    from rbfm_sdk.runtime.runner import RunConfig, Runtime

    within = {}
    for refine in (True, False):
        config = RunConfig(hal="mujoco", lockstep=True, duration_s=12.0,
                           text="go and reach the target",
                           reaching=ReachingConfig(target="static:x=1.5,z=1.0",
                                                   localization="off"),
                           reach_refine=ReachRefineConfig() if refine else None)
        with Runtime(config) as rt:
            summary = rt.run()
            assert (rt.loop.refiner is not None) == refine
        assert summary["falls"] == 0
        assert ("reach_refine" in summary) == refine
        within[refine] = summary["reaching"]["time_within_s"]
    assert within[True] >= 0.5 and within[False] == 0.0
