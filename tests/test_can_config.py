"""The CAN motor map loader: the shipped map is valid and covers the robot; every kind of
mistake is refused with the file, key and joint named."""

from __future__ import annotations

import copy

import pytest
import yaml

from rbfm_sdk.config import config_path
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.can_config import SYNC_ID, load_can_map, parse_can_map


@pytest.fixture(scope="module")
def raw():
    return yaml.safe_load(config_path("g1_29dof_can").read_text())


def _parse(raw, robot):
    return parse_can_map(raw, robot, source="map.yaml")


def test_shipped_map_maps_every_joint_once_in_sdk_order(robot):
    m = load_can_map(robot)
    assert [s.joint for s in m.motors] == list(robot.joint_names)
    assert [s.joint_index for s in m.motors] == list(range(robot.n_joints))
    assert m.channels == ("can0", "can1", "can2", "can3")
    assert {s.channel for s in m.motors[:6]} == {"can0"}  # left leg on its own bus
    for s in m.motors:  # the ranges hold every joint limit and the damping mode's kd
        j = robot.joints[s.joint_index]
        assert s.ranges.position_rad[0] <= j.q_min_rad and j.q_max_rad <= s.ranges.position_rad[1]
        assert s.ranges.velocity_rad_s[1] >= j.dq_max_rad_s
        assert s.ranges.torque_nm[1] >= j.tau_max_nm
        assert s.ranges.kd_nm_s_per_rad[1] >= max(j.kd_nm_s_per_rad,
                                                   robot.damping_mode.kd_nm_s_per_rad)


def test_bus_load_at_the_control_rate(robot):
    load = load_can_map(robot).bus_load(2 / robot.control_dt_s)  # 2 exchanges per 50 Hz tick
    assert load["can2"] == pytest.approx(10 * 2 * 130 * 100 / 1e6)  # 10 motors: 26 %
    assert max(load.values()) < 0.5


def test_unknown_key_is_named(raw, robot):
    bad = copy.deepcopy(raw)
    bad["motors"][3]["gear"] = 9
    with pytest.raises(ConfigError, match=r"map.yaml: unknown key\(s\) gear in motors\[3\] "
                                          r"\(left_knee_joint\)"):
        _parse(bad, robot)


def test_duplicate_id_on_one_bus_names_both_joints(raw, robot):
    bad = copy.deepcopy(raw)
    bad["motors"][1]["id"] = 1
    with pytest.raises(ConfigError, match=r"motors\[1\] \(left_hip_roll_joint\).id = 1 repeats "
                                          r"motors\[0\] \(left_hip_pitch_joint\) on bus can0"):
        _parse(bad, robot)


def test_same_id_on_different_buses_is_fine(raw, robot):
    m = _parse(raw, robot)
    assert m.motors[0].can_id == m.motors[6].can_id == 1
    assert m.motors[0].channel != m.motors[6].channel


def test_range_not_covering_a_joint_is_named(raw, robot):
    bad = copy.deepcopy(raw)
    bad["motors"][3]["model"] = "AK80-9"  # kd 0..5 cannot carry the damping kd 8 (and tau 18)
    with pytest.raises(ConfigError, match=r"motors\[3\] \(left_knee_joint\).model = 'AK80-9': "
                                          r"kd_nm_s_per_rad \[0, 5\] does not cover \[0, 10\]"):
        _parse(bad, robot)
    bad = copy.deepcopy(raw)
    bad["motor_models"]["4010"]["torque_nm"] = [-4, 4]
    with pytest.raises(ConfigError, match=r"motors\[20\] \(left_wrist_pitch_joint\).model = "
                                          r"'4010': torque_nm \[-4, 4\] does not cover \[-5, 5\]"):
        _parse(bad, robot)
    bad = copy.deepcopy(raw)
    bad["motor_models"]["7520-22"]["kd_nm_s_per_rad"] = [0, 7]  # hip roll kd 5, damping kd 8
    with pytest.raises(ConfigError, match=r"left_hip_roll_joint.*kd_nm_s_per_rad \[0, 7\] does "
                                          r"not cover \[0, 8\].*damping_mode"):
        _parse(bad, robot)


@pytest.mark.parametrize("edit, match", [
    (lambda r: r["motors"].pop(28), r"no motor for joint\(s\) right_wrist_yaw_joint"),
    (lambda r: r["motors"][2].update(joint="left_hip_pitch_joint"),
     r"motors\[2\] \(left_hip_pitch_joint\): joint left_hip_pitch_joint is already mapped"),
    (lambda r: r["motors"][2].update(joint="left_hip_yeet"), r"not a joint of .*valid: left_hip"),
    (lambda r: r["motors"][2].update(channel="can9"), r"channel = 'can9'; declared buses: can0"),
    (lambda r: r["motors"][2].update(model="M99"), r"model = 'M99'; motor_models: 7520-14"),
    (lambda r: r["motors"][2].update(id=SYNC_ID), r"id = 128: must be not 0, not the bus master"),
    (lambda r: r["motors"][2].update(id=0x800), r"id = 2048: must be a standard 11-bit id"),
    (lambda r: r["motor_models"]["5020"].update(kp_nm_per_rad=[100, 10]),
     r"motor_models.5020.kp_nm_per_rad = \[100.0, 10.0\]: must be \[min, max\]"),
    (lambda r: r["buses"].append(dict(r["buses"][0])), r"buses\[4\].channel = 'can0' is declared "
                                                         r"twice"),
    (lambda r: r.update(robot_id="h1"), r"robot_id = 'h1' but the robot config"),
])
def test_malformed_maps_are_refused(raw, robot, edit, match):
    bad = copy.deepcopy(raw)
    edit(bad)
    with pytest.raises(ConfigError, match=match):
        _parse(bad, robot)
