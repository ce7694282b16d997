"""World frame anchored at the initial footprint, and the pelvis tracker's mounting offset."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.localization.emulator import TrackerRig
from rbfm_sdk.localization.so3 import Transform, quat_angle
from rbfm_sdk.localization.world import (
    CalibrationConfig,
    CalibrationError,
    WorldCalibration,
    footprint_transform,
)


def _random_transform(rng: np.random.Generator, yaw_only: bool = False) -> Transform:
    if yaw_only:
        return Transform.of(rng.normal(0, 2, 3) * [1, 1, 0], math3d.from_yaw(rng.uniform(-3, 3)))
    return Transform.of(rng.normal(0, 0.2, 3), math3d.normalize(rng.normal(size=4)))


@pytest.mark.parametrize("seed", range(5))
def test_calibration_recovers_the_robot_world(seed):
    """Noise-free tracker poses of a robot standing at the robot-world origin (heading +x,
    slightly tilted) through a random tracker world and mount → the identity mapping back."""
    rng = np.random.default_rng(seed)
    T_tw_rw = _random_transform(rng, yaw_only=True)
    mount = _random_transform(rng)
    rig = TrackerRig(T_tw_rw, mount)
    tilt = math3d.from_axis_angle(np.array([0.0, 1.0, 0.0]), 0.05)
    pelvis0 = (np.array([0.0, 0.0, 0.78]), tilt)
    cal = WorldCalibration(mount, CalibrationConfig(samples=5))
    for _ in range(5):
        cal.add(*rig.tracker_poses(pelvis0, None)["pelvis"])
    assert cal.done
    pos, quat = cal.pelvis_in_robot_world(*rig.tracker_poses(pelvis0, None)["pelvis"])
    np.testing.assert_allclose(pos, pelvis0[0], atol=1e-9)
    assert quat_angle(quat, tilt) < 1e-9
    # any later pose and any other tracker map back to their robot-world values
    later = (np.array([1.2, -0.4, 0.7]), math3d.from_yaw(1.0))
    target = np.array([0.8, 0.5, 1.1])
    poses = rig.tracker_poses(later, target)
    pos, quat = cal.pelvis_in_robot_world(*poses["pelvis"])
    np.testing.assert_allclose(pos, later[0], atol=1e-9)
    assert quat_angle(quat, later[1]) < 1e-9
    hand, _ = cal.tracker_in_robot_world(*poses["hand"], Transform.identity())
    np.testing.assert_allclose(hand, target, atol=1e-9)


def test_origin_is_the_footprint_and_x_the_heading():
    pelvis = Transform.of([3.0, 1.0, 0.9], math3d.from_yaw(0.7))
    T_rw_tw = footprint_transform(pelvis, floor_z_m=0.1)
    p = T_rw_tw @ pelvis
    np.testing.assert_allclose(p.pos_m, [0.0, 0.0, 0.8], atol=1e-12)
    assert abs(float(math3d.yaw(p.quat_wxyz))) < 1e-12
    # the heading frame of the first state is then the world frame (ego-centric reset)
    origin, yaw = math3d.heading_frame(p.pos_m, p.quat_wxyz)
    np.testing.assert_allclose(origin, 0.0, atol=1e-12)
    assert abs(yaw) < 1e-12


def test_the_mount_offset_matters():
    """A tracker 0.1 m behind the pelvis: ignoring the offset would misplace the pelvis."""
    mount = Transform.of([-0.1, 0.0, 0.0], [1.0, 0.0, 0.0, 0.0])
    cal = WorldCalibration(mount, CalibrationConfig(samples=1))
    cal.add(np.array([-0.1, 0.0, 0.78]), np.array([1.0, 0.0, 0.0, 0.0]))
    turned = math3d.from_yaw(np.pi / 2)  # the pelvis turned left in place: tracker swings
    pos, _ = cal.pelvis_in_robot_world(np.array([0.0, -0.1, 0.78]), turned)
    np.testing.assert_allclose(pos, [0.0, 0.0, 0.78], atol=1e-12)


def test_motion_restarts_the_window_and_uncalibrated_access_says_why():
    cal = WorldCalibration(Transform.identity(), CalibrationConfig(samples=3, max_motion_m=0.02))
    q = np.array([1.0, 0.0, 0.0, 0.0])
    with pytest.raises(CalibrationError, match="0/3 still pelvis samples"):
        _ = cal.T_rw_tw
    assert not cal.add(np.zeros(3), q)
    assert not cal.add(np.array([0.5, 0.0, 0.0]), q)  # moved: restart
    assert cal.restarts == 1
    assert not cal.add(np.array([0.5, 0.0, 0.0]), q)
    assert cal.add(np.array([0.5, 0.0, 0.0]), q)
    np.testing.assert_allclose(cal.T_rw_tw.apply(np.array([0.5, 0.0, 0.0])), 0.0, atol=1e-12)
