from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.ramp import JointRamp

DT = 0.02
VEL, ACC, JERK = 1.0, 4.0, 20.0


def _run(ramp: JointRamp, max_ticks: int = 2000) -> np.ndarray:
    qs = []
    for _ in range(max_ticks):
        q, _, done = ramp.step()
        qs.append(q)
        if done:
            return np.array(qs)
    raise AssertionError("ramp did not finish")


def _random_pose(robot, rng) -> np.ndarray:
    return rng.uniform(robot.q_min, robot.q_max)


@pytest.mark.parametrize("seed", range(5))
def test_reaches_the_target_within_velocity_acceleration_and_jerk_limits(robot, seed):
    rng = np.random.default_rng(seed)
    ramp = JointRamp(robot, DT, VEL, ACC, JERK)
    q0 = _random_pose(robot, rng)
    target = _random_pose(robot, rng)
    duration = ramp.start(q0, np.zeros(robot.n_joints), target)
    qs = np.vstack([q0, _run(ramp)])
    np.testing.assert_allclose(qs[-1], target, atol=1e-9)
    assert len(qs) - 1 == pytest.approx(duration / DT, abs=1.01)
    vel = np.diff(qs, axis=0) / DT  # finite differences of the samples sent to the motors
    acc = np.diff(vel, axis=0) / DT
    jerk = np.diff(acc, axis=0) / DT
    assert np.abs(vel).max() <= VEL * (1 + 1e-6)
    assert np.abs(acc).max() <= ACC * (1 + 1e-6)
    assert np.abs(jerk).max() <= JERK * (1 + 1e-6)
    assert np.all((qs >= robot.q_min) & (qs <= robot.q_max))


def test_all_joints_arrive_together(robot):
    ramp = JointRamp(robot, DT, VEL, ACC, JERK)
    target = robot.default_q.copy()
    ramp.start(np.zeros(robot.n_joints), np.zeros(robot.n_joints), target)
    qs = _run(ramp)
    moved = np.abs(target) > 0.05
    # time-synchronised: no moving joint is at its target long before the end
    halfway = qs[len(qs) // 2]
    assert np.all(np.abs(halfway - target)[moved] > 1e-3)


def test_positions_are_clamped_into_the_joint_limits(robot):
    """ruckig ignores position limits: starting fast towards a limit overshoots it."""
    knee = robot.joint_index("left_knee_joint")
    q0 = robot.default_q.copy()
    q0[knee] = robot.q_max[knee] - 0.05
    dq0 = np.zeros(robot.n_joints)
    dq0[knee] = 5.0  # towards the upper limit
    target = q0.copy()
    ramp = JointRamp(robot, DT, 5.0, ACC, JERK)
    ramp.start(q0, dq0, target)
    qs = _run(ramp)
    assert ramp.clamped > 0  # the unclamped trajectory went past q_max
    assert qs[:, knee].max() == robot.q_max[knee]
    assert np.all((qs >= robot.q_min) & (qs <= robot.q_max))
    np.testing.assert_allclose(qs[-1], target, atol=1e-9)


def test_targets_outside_the_limits_are_clamped(robot):
    target = robot.default_q.copy()
    target[0] = 10.0
    ramp = JointRamp(robot)
    ramp.start(robot.default_q, np.zeros(robot.n_joints), target)
    assert ramp.target[0] == robot.q_max[0]


def test_after_done_the_ramp_holds_the_target(robot):
    ramp = JointRamp(robot)
    ramp.start(robot.default_q + 0.01, np.zeros(robot.n_joints), robot.default_q)
    _run(ramp)
    q, dq, done = ramp.step()
    assert done and np.all(dq == 0)
    np.testing.assert_allclose(q, robot.default_q)


def test_bad_inputs_name_the_field_and_joint(robot):
    with pytest.raises(ConfigError, match=r"max_jerk_rad_s3\[0\] \(left_hip_pitch_joint\) = 0"):
        JointRamp(robot, max_jerk_rad_s3=0.0)
    ramp = JointRamp(robot)
    q = robot.default_q.copy()
    q[18] = np.nan
    with pytest.raises(ConfigError, match=r"q_now\[18\] \(left_elbow_joint\) = nan"):
        ramp.start(q, np.zeros(robot.n_joints), robot.default_q)
    with pytest.raises(ConfigError, match=r"q_target has shape \(12,\)"):
        ramp.start(robot.default_q, np.zeros(robot.n_joints), np.zeros(12))


def test_velocity_limits_are_capped_at_the_motor_limits(robot):
    ramp = JointRamp(robot, max_vel_rad_s=100.0)
    np.testing.assert_array_equal(ramp.max_vel, robot.dq_max)


def test_a_fast_start_velocity_does_not_stretch_the_ramp(robot):
    from rbfm_sdk.ramp import JointRamp

    ramp = JointRamp(robot)
    q0 = robot.default_q.copy()
    q0[22] -= 1.2  # right shoulder pitch, raised, swinging away from the target at 10 rad/s
    dq0 = np.zeros(robot.n_joints)
    dq0[22] = -10.0
    calm = JointRamp(robot).start(q0, np.zeros(robot.n_joints), robot.default_q)
    assert ramp.start(q0, dq0, robot.default_q) < calm + 1.0  # bounded, not many seconds
