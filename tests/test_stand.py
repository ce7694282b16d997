from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk.cli import main
from rbfm_sdk.hal import create_backend
from rbfm_sdk.hal.mock import MockBackend, MockFault
from rbfm_sdk.stand import StandConfig, run_stand


def test_g1_stands_up_from_the_zero_pose_in_lockstep(robot, tmp_path):
    sim = create_backend("mujoco", robot, initial_q_rad=np.zeros(robot.n_joints))
    with sim:
        summary = run_stand(sim, StandConfig(duration_s=5.0), tmp_path)
        assert np.all(sim.last_command.kp_nm_per_rad == 0)  # damping, still connected
    assert summary.falls == 0 and summary.stop_reason == "duration reached"
    assert summary.ticks == 250 and summary.duration_s == pytest.approx(5.0)
    assert summary.ramp_s == pytest.approx(1.42, abs=0.2)  # elbows 0 -> 0.97 at 1 rad/s
    assert summary.min_pelvis_height_m > 0.75
    assert summary.final_max_joint_error_rad < 0.1
    assert summary.ended_in_damping
    on_disk = json.loads((tmp_path / "summary.json").read_text())
    assert on_disk["min_pelvis_height_m"] == pytest.approx(summary.min_pelvis_height_m)
    ticks = np.load(tmp_path / "stand_ticks.npz")
    assert ticks["q_cmd_rad"].shape == (250, robot.n_joints)
    np.testing.assert_allclose(ticks["q_cmd_rad"][0], 0.0, atol=0.01)  # the ramp starts at q0
    np.testing.assert_allclose(ticks["q_cmd_rad"][-1], robot.default_q)


def test_a_fall_stops_the_stand_and_damps(robot, tmp_path):
    mock = MockBackend(robot)
    mock.inject(MockFault.FALL, at_read=10, count=100)
    with mock:
        summary = run_stand(mock, StandConfig(duration_s=2.0), tmp_path)
        last = mock.commands[-1]
    assert summary.falls == 1 and summary.stop_reason == "fell"
    assert summary.fell_at_s == pytest.approx(10 * robot.control_dt_s)
    assert np.all(last.kp_nm_per_rad == 0) and summary.ended_in_damping


def test_an_error_still_damps_and_writes_the_summary(robot, tmp_path):
    class Broken(MockBackend):
        def _read_state(self):
            if self.reads == 5:
                raise RuntimeError("driver crashed")
            return super()._read_state()

    mock = Broken(robot)
    with mock:
        with pytest.raises(RuntimeError, match="driver crashed"):
            run_stand(mock, StandConfig(duration_s=2.0), tmp_path)
        assert np.all(mock.commands[-1].kp_nm_per_rad == 0)
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["stop_reason"].startswith("error: RuntimeError")
    assert summary["ticks"] == 5 and summary["ended_in_damping"]


@pytest.mark.parametrize(("fault", "kind"), [(MockFault.NAN_STATE, "non_finite_state"),
                                             (MockFault.MOTOR_ERROR, "fault_flags")])
def test_stand_goes_through_the_supervisor_nan_or_a_fault_flag_damps(robot, tmp_path, fault,
                                                                      kind):
    mock = MockBackend(robot)
    mock.inject(fault, at_read=20)
    with mock:
        summary = run_stand(mock, StandConfig(duration_s=2.0), tmp_path)
        stiff = [bool(np.any(c.kp_nm_per_rad)) for c in mock.commands]
        assert stiff == [True] * 20 + [False]  # on the faulty state (read 20): damping only
        assert np.all(np.isfinite(mock.commands[-1].q_rad))
    assert summary.stop_reason.startswith(f"fault: {kind}") and summary.ended_in_damping
    assert summary.ticks == 20 and summary.falls == 0
    from rbfm_sdk.commands.stand import exit_code

    assert exit_code(summary) == 1  # a damped stand is not a success, though nothing fell


def test_stand_rides_out_a_short_read_timeout_and_damps_a_long_one(robot, tmp_path):
    mock = MockBackend(robot)
    mock.inject(MockFault.READ_TIMEOUT, at_read=10, count=3)  # 60 ms < stale_state_s
    with mock:
        summary = run_stand(mock, StandConfig(duration_s=1.0), tmp_path)
    assert summary.stop_reason == "duration reached" and summary.ticks == 47
    mock = MockBackend(robot)
    mock.inject(MockFault.STALE_STATE, at_read=10, count=1000)
    with mock:
        summary = run_stand(mock, StandConfig(duration_s=2.0), tmp_path)
        assert np.all(mock.commands[-1].kp_nm_per_rad == 0)
    assert summary.stop_reason.startswith("fault: stale_state") and summary.ticks == 10


def test_cli_stand_writes_a_run_directory(tmp_path, capsys):
    rc = main(["stand", "--hal", "mock", "--duration", "0.5", "--out", str(tmp_path / "run")])
    assert rc == 0  # ran its duration
    assert "falls 0" in capsys.readouterr().out
    assert json.loads((tmp_path / "run" / "summary.json").read_text())["ticks"] == 25


def test_cli_refuses_realtime_on_a_lockstep_only_backend(tmp_path, capsys):
    rc = main(["stand", "--hal", "mock", "--realtime", "--out", str(tmp_path)])
    assert rc == 2
    assert "--realtime: backend 'mock' has no lockstep option" in capsys.readouterr().err


def test_stand_can_write_an_offscreen_video(robot, tmp_path):
    from PIL import Image

    with create_backend("mujoco", robot) as sim:
        run_stand(sim, StandConfig(duration_s=0.4, video_fps=10), tmp_path)
    with Image.open(tmp_path / "stand.gif") as gif:
        assert gif.n_frames == 4 and gif.size == (320, 240)


def test_stand_refuses_to_stiffen_a_robot_without_an_imu(robot, tmp_path):
    from dataclasses import replace

    blind = replace(MockBackend(robot).__enter__().read_state(), imu=False, root=None)
    mock = MockBackend(robot, MockBackend.Options(script=[blind]))
    with mock:
        summary = run_stand(mock, StandConfig(duration_s=1.0), tmp_path)
        assert all(np.all(c.kp_nm_per_rad == 0) for c in mock.commands)  # damping only
    assert summary.stop_reason.startswith("refused: the backend has no IMU source")
