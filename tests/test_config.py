"""The firmware config loader: the shipped G1 file, and clear errors for bad files."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from rbfm_sdk.config import config_path, load_robot_config
from rbfm_sdk.errors import ConfigError

SDK_ORDER_ENDS = ("left_hip_pitch_joint", "right_wrist_yaw_joint")


def test_shipped_g1_config(robot):
    assert robot.robot_id == "unitree_g1_29dof_rev_1_0"
    assert robot.mode_machine == 5
    assert robot.n_joints == 29
    assert (robot.joint_names[0], robot.joint_names[-1]) == SDK_ORDER_ENDS
    assert robot.joint_index("waist_yaw_joint") == 12
    assert np.all(robot.q_min < robot.q_max)
    assert np.all((robot.q_min <= robot.default_q) & (robot.default_q <= robot.q_max))
    # rev_1_0: hip roll is the 7520-22 at 139 N·m (the older g1_29dof had 88)
    assert robot.tau_max[robot.joint_index("left_hip_roll_joint")] == 139
    assert robot.safety.fall_height_m == 0.3


def test_arrays_are_read_only(robot):
    with pytest.raises(ValueError):
        robot.q_min[0] = 0.0


def test_unknown_joint_lists_valid_names(robot):
    with pytest.raises(ConfigError, match="unknown joint 'left_knee'; valid: left_hip_pitch"):
        robot.joint_index("left_knee")


@pytest.fixture
def raw():
    return yaml.safe_load(config_path().read_text())


def _write(tmp_path, raw):
    path = tmp_path / "bad.yaml"
    path.write_text(yaml.safe_dump(raw))
    return path


def test_round_trip_of_the_shipped_file(tmp_path, raw, robot):
    again = load_robot_config(_write(tmp_path, raw))
    assert again.joints == robot.joints


def test_malformed_yaml_names_the_file(tmp_path):
    path = tmp_path / "broken.yaml"
    path.write_text("joints: [1, 2\nsafety: {")
    with pytest.raises(ConfigError, match="broken.yaml: not valid YAML"):
        load_robot_config(path)


@pytest.mark.parametrize(
    "mutate, match",
    [
        (lambda r: r["joints"][3].update(q_min_rad=3.0),
         r"bad.yaml: joints\[3\] \(left_knee_joint\).q_min_rad = 3.0 > q_max_rad = 2.8798"),
        (lambda r: r["joints"][20].update(kp_nm_per_rad=float("nan")),
         r"joints\[20\] \(left_wrist_pitch_joint\).kp_nm_per_rad = nan: expected a finite"),
        (lambda r: r["joints"][5].update(torque=3),
         r"unknown key\(s\) torque in joints\[5\] \(left_ankle_roll_joint\); valid: "),
        (lambda r: r.update(initial_root_pos_m=[0.0, 0.8]),
         r"initial_root_pos_m: expected a list of 3 numbers, got 2"),
        (lambda r: r["safety"].update(fall_height_m=-1),
         r"safety.fall_height_m = -1.0: must be > 0"),
        (lambda r: r["joints"][0].update(default_q_rad=9.0),
         r"joints\[0\] \(left_hip_pitch_joint\).default_q_rad = 9.0: must be in \[-2.5307"),
        (lambda r: r.update(schema_version=7), r"schema_version = 7; this SDK reads 1"),
        (lambda r: r["joints"][1].update(name="left_hip_pitch_joint"),
         r"joints\[1\].name = 'left_hip_pitch_joint' repeats joints\[0\]"),
        (lambda r: r.pop("safety"), r"bad.yaml: safety is missing"),
        (lambda r: r["joints"][7].pop("tau_max_nm"),
         r"joints\[7\] \(right_hip_roll_joint\).tau_max_nm is missing"),
        (lambda r: r["joints"][3].update(kp_nm_per_rad=1e9),
         r"bad.yaml: joints: kp_nm_per_rad\[3\] \(left_knee_joint\) = 1e\+09: outside the "
         r"valid range \[0, 6950\]"),
        (lambda r: r["joints"][21].update(kd_nm_s_per_rad=50),
         r"kd_nm_s_per_rad\[21\] \(left_wrist_yaw_joint\) = 50: outside the valid range "
         r"\[0, 10\]"),
    ],
)
def test_bad_config_names_file_key_and_joint(tmp_path, raw, mutate, match):
    mutate(raw)
    with pytest.raises(ConfigError, match=match):
        load_robot_config(_write(tmp_path, raw))


def test_unknown_shipped_name_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="no robot config 'h1'; shipped: .*g1_29dof"):
        load_robot_config("h1")


def test_import_rbfm_sdk_and_the_cli_load_no_heavy_module():
    import subprocess
    import sys

    code = ("import sys, rbfm_sdk, rbfm_sdk.config, rbfm_sdk.hal, rbfm_sdk.cli;"
            "rbfm_sdk.cli.build_parser();"  # every verb's module, as `rbfm-sdk --help` loads them
            "print([m for m in ('torch', 'mujoco', 'can') if m in sys.modules])")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]"


def test_gain_bounds_follow_each_joint_torque_limit(robot):
    knee, wrist = robot.joint_index("left_knee_joint"), robot.joint_index("left_wrist_pitch_joint")
    assert robot.kp_max[knee] == pytest.approx(139 / 0.02)
    assert robot.kp_max[wrist] == pytest.approx(5 / 0.02) and robot.kd_max[wrist] == 10
    assert np.all(robot.kp <= robot.kp_max) and np.all(robot.kd <= robot.kd_max)
    kp = robot.kp.copy()
    kp[wrist] = 0.0  # a tracker's kp 0: limp, and the feed-forward tau / kp divides by zero
    with pytest.raises(ConfigError, match=r"tracker X: kp_nm_per_rad\[20\] "
                       r"\(left_wrist_pitch_joint\) = 0: outside the valid range \(0, 250\].*"
                       r"divides by zero"):
        robot.check_gains(kp, robot.kd, "tracker X")
    robot.check_gains(kp, robot.kd, "damping-capable", positive_kp=False)  # kp 0 allowed
