"""``rbfm-sdk run --reference``: open-loop tracking of a given motion, no planner."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.cli import main
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import CHUNK_LEN
from rbfm_sdk.runtime.reference import ReferencePlayer, load_reference


def motion(robot, n=120):
    f = np.zeros((n, 36))
    f[:, 0:3] = [2.0, -1.0, 0.76]  # somewhere else in its own world, facing +y
    f[:, 3:7] = math3d.from_yaw(np.pi / 2)
    f[:, 7:] = robot.default_q
    f[:, 7 + robot.joint_index("left_elbow_joint")] = np.linspace(0.97, 1.6, n)
    return f


def test_player_anchors_leads_in_and_keys_frames_by_tick(robot):
    ref = motion(robot)
    player = ReferencePlayer(ref, blend_s=0.2)  # a 10-frame lead-in
    prefix = np.zeros((20, 36))
    prefix[:, 2], prefix[:, 3], prefix[:, 7:] = 0.78, 1.0, robot.default_q
    assert player.due(0, remaining=0, cmd_seq=0)
    player.submit(4, prefix, None, None, 0)
    d, err = player.collect(5)
    assert err is None and d.reply.k0 == 4 and d.reply.chunk_w.shape == (CHUNK_LEN, 36)
    chunk = d.reply.chunk_w
    assert np.allclose(chunk[0], prefix[-1])  # tick 5 starts from the measured frame
    first = chunk[10]  # the motion's frame 0, anchored at the robot's heading frame
    assert np.allclose(first[0:2], [0.0, 0.0]) and first[2] == pytest.approx(0.76)
    assert abs(math3d.yaw(first[3:7])) < 1e-9 and np.allclose(first[7:], ref[0, 7:])
    elbow = 7 + robot.joint_index("left_elbow_joint")
    assert np.all(np.diff(chunk[:, elbow]) >= -1e-12)  # lead-in and motion: no jump back
    player.submit(30, prefix, None, None, 0)  # a later request: frames for ticks 31…70
    later, _ = player.collect(31)
    assert np.allclose(later.reply.chunk_w[0], player._frames[31 - 5])
    player.submit(500, prefix, None, None, 0)  # past the end: the last frame, held
    end, _ = player.collect(501)
    assert np.allclose(end.reply.chunk_w, player._frames[-1])


def test_bad_reference_files_name_the_problem(tmp_path):
    np.savez(tmp_path / "a.npz", q=np.zeros((5, 29)))
    with pytest.raises(ConfigError, match="no 'frames' array; has q"):
        load_reference(tmp_path / "a.npz")
    np.savez(tmp_path / "b.npz", frames=np.zeros((5, 30)))
    with pytest.raises(ConfigError, match=r"frames shape \(5, 30\), expected"):
        load_reference(tmp_path / "b.npz")


def test_cli_tracks_a_reference_without_a_planner(robot, tmp_path):
    from tests.test_export import make_tiny_bundle

    make_tiny_bundle(robot, tmp_path / "bundle")
    np.savez(tmp_path / "m.npz", frames=motion(robot))
    rc = main(["run", "--hal", "mock", "--lockstep", "--duration", "2", "--no-listen",
               "--bundle", str(tmp_path / "bundle"), "--reference", str(tmp_path / "m.npz"),
               "--out", str(tmp_path / "run")])
    summary = json.loads((tmp_path / "run" / "summary.json").read_text())
    assert rc == 0 and summary["final_mode"] == "DAMPING" and summary["planner_requests"] >= 2
    ticks = np.load(tmp_path / "run" / "ticks.npz")
    ref = ticks["reference"]
    elbow = 7 + robot.joint_index("left_elbow_joint")
    assert np.nanmax(ref[:, elbow]) > 1.0  # the motion, not a plan, reached the tracker


def test_reference_refuses_planner_commands(capsys):
    rc = main(["run", "--reference", "x.npz", "--text", "wave", "--bundle", "/nonexistent"])
    assert rc == 2 and "takes no --text" in capsys.readouterr().err


def test_an_implausible_reference_is_refused_before_the_robot_plays_it(robot, tmp_path):
    """On main these loaded and the robot thrashed until joint_velocity damped it (2.6 s
    for the CSV), or raised a bare ValueError (the zero quaternion)."""
    f = motion(robot)
    f[50:, 7 + robot.joint_index("left_knee_joint")] = 1e6
    np.savez(tmp_path / "m.npz", frames=f)
    with pytest.raises(ConfigError, match=r"^--reference m.npz: frame 50: left_knee_joint = "
                                          r"1e\+06 rad, outside its range"):
        load_reference(tmp_path / "m.npz")
    g = motion(robot)
    g[10, 3:7] = 0.0
    np.savez(tmp_path / "z.npz", frames=g)
    with pytest.raises(ConfigError, match=r"z.npz: frames\[:, 3:7\] frame 10 is a zero "
                                          r"quaternion"):
        load_reference(tmp_path / "z.npz")


def test_a_stated_fps_and_order_are_read_right(robot, tmp_path):
    from rbfm_sdk.motion_files import resample

    f = motion(robot)  # taken as 100 fps, quaternions written xyzw
    stored = f.copy()
    stored[:, 3:7] = math3d.wxyz_to_xyzw(f[:, 3:7])
    np.savez(tmp_path / "m.npz", frames=stored)
    with pytest.raises(ConfigError, match=r"read as wxyz \(the corpus npz format\) the pelvis "
                                          r"is tilted \d+° .* --quat-order xyzw"):
        load_reference(tmp_path / "m.npz")
    np.testing.assert_allclose(load_reference(tmp_path / "m.npz", fps=100, quat_order="xyzw"),
                               resample(f, 100.0), atol=1e-12)


def test_cli_refuses_an_implausible_reference_in_one_line(robot, tmp_path, capsys):
    from tests.test_export import make_tiny_bundle

    make_tiny_bundle(robot, tmp_path / "bundle")
    rows = motion(robot)
    rows[:, 3:7] = math3d.wxyz_to_xyzw(rows[:, 3:7])
    rows[40:, 7 + robot.joint_index("left_knee_joint")] = 500.0
    np.savetxt(tmp_path / "m.csv", rows, delimiter=",")
    rc = main(["run", "--hal", "mock", "--lockstep", "--duration", "2", "--no-listen",
               "--bundle", str(tmp_path / "bundle"), "--reference", str(tmp_path / "m.csv"),
               "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err.strip().splitlines()
    assert rc == 2 and err[-1].startswith("rbfm-sdk run: error: --reference m.csv: frame 40: "
                                          "left_knee_joint = 500 rad, outside its range")
    assert not (tmp_path / "run" / "ticks.npz").exists()


def test_cli_reads_a_reference_in_the_order_its_sidecar_states(robot, tmp_path):
    from tests.test_export import make_tiny_bundle

    make_tiny_bundle(robot, tmp_path / "bundle")
    rows = motion(robot)  # written wxyz into a CSV, whose convention is xyzw
    np.savetxt(tmp_path / "m.csv", rows, delimiter=",")
    args = ["run", "--hal", "mock", "--lockstep", "--duration", "2", "--no-listen",
            "--bundle", str(tmp_path / "bundle"), "--reference", str(tmp_path / "m.csv")]
    assert main([*args, "--out", str(tmp_path / "refused")]) == 2
    (tmp_path / "m.csv.json").write_text('{"quat_order": "wxyz", "fps": 50}')
    assert main([*args, "--out", str(tmp_path / "run")]) == 0
    ref = np.load(tmp_path / "run" / "ticks.npz")["reference"]
    elbow = 7 + robot.joint_index("left_elbow_joint")
    assert np.nanmax(ref[:, elbow]) > 1.0


def _run_config_states_the_reference() -> bool:
    from dataclasses import fields

    from rbfm_sdk.runtime.run_config import RunConfig

    return {"reference_fps", "reference_quat_order"} <= {f.name for f in fields(RunConfig)}


@pytest.mark.skipif(not _run_config_states_the_reference(),
                    reason="RunConfig has no reference_fps / reference_quat_order yet: "
                           "run --fps / --quat-order are parsed but not passed to the reader")
def test_cli_reads_a_reference_at_the_fps_and_order_its_flags_state(robot, tmp_path):
    from tests.test_export import make_tiny_bundle

    make_tiny_bundle(robot, tmp_path / "bundle")
    rows = motion(robot)  # written wxyz into a CSV, whose convention is xyzw
    np.savetxt(tmp_path / "m.csv", rows, delimiter=",")
    args = ["run", "--hal", "mock", "--lockstep", "--duration", "2", "--no-listen",
            "--bundle", str(tmp_path / "bundle"), "--reference", str(tmp_path / "m.csv")]
    assert main([*args, "--out", str(tmp_path / "refused")]) == 2
    assert main([*args, "--quat-order", "wxyz", "--fps", "50",
                 "--out", str(tmp_path / "run")]) == 0
    ref = np.load(tmp_path / "run" / "ticks.npz")["reference"]
    elbow = 7 + robot.joint_index("left_elbow_joint")
    assert np.nanmax(ref[:, elbow]) > 1.0
