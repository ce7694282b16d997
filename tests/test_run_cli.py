"""``rbfm-sdk run``: the shared HAL arguments (mock, the emulated CAN motor bank), target specs,
localisation options and the reaching section of the run summary."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk.cli import build_parser, main
from rbfm_sdk.commands.run import build_config
from rbfm_sdk.runtime.runner import Runtime
from tests.fixtures.models import write_fixture_models


@pytest.fixture(scope="module")
def bundle(robot, tmp_path_factory):
    from tests.test_export import make_tiny_bundle

    out = tmp_path_factory.mktemp("run_cli") / "bundle"
    make_tiny_bundle(robot, out)
    return str(out)


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("run_cli_models"), robot)


def _args(*argv: str):
    return build_parser().parse_args(["run", *argv])


def _run(bundle: str, out, *argv: str) -> tuple[int, dict]:
    rc = main(["run", "--bundle", bundle, "--worker", "thread", "--no-listen",
               "--out", str(out), *argv])
    return rc, json.loads((out / "summary.json").read_text())


def test_run_on_the_emulated_can_bank_ends_in_damping(bundle, tmp_path):
    rc, s = _run(bundle, tmp_path / "can", "--hal", "can", "--lockstep", "--duration", "2")
    assert s["meta"]["hal"] == "can" and s["meta"]["lockstep"] is True
    assert s["final_mode"] == "DAMPING" and s["ticks"] > 50
    assert rc == (0 if s["faults"] == 0 else 1)  # the tiny bundle's tracker is untrained


def test_can_options_from_the_cli_drive_mit_frames_on_a_virtual_bus(robot, models, tmp_path):
    """The CLI's backend options with the fixture models: a clean run through the
    emulated motor bank, ending STOPPING → DAMPING without a fault."""
    config = build_config(_args("--hal", "can", "--duration", "2", "--no-listen",
                                "--worker", "thread", "--out", str(tmp_path / "run")))
    assert config.lockstep is True  # the virtual bus runs in lockstep by default
    assert config.hal_options["interface"] == "virtual"
    assert config.hal_options["emulator"] == "mujoco"
    with Runtime(config, models, robot=robot) as rt:
        s = rt.run()
        frames = rt.backend.bank.command_frames
    assert s["faults"] == 0 and s["falls"] == 0 and s["final_mode"] == "DAMPING"
    assert s["transitions"][-2:] == ["ACTIVE->STOPPING", "STOPPING->DAMPING"]
    assert frames >= 29 * s["ticks"] * 0.9


def test_can_on_the_virtual_bus_refuses_real_time(bundle, capsys):
    rc = main(["run", "--hal", "can", "--realtime", "--bundle", bundle])
    assert rc == 2 and "lockstep" in capsys.readouterr().err


def test_run_on_the_mock_hal(bundle, tmp_path):
    rc, s = _run(bundle, tmp_path / "mock", "--hal", "mock", "--lockstep", "--duration", "1")
    assert rc == 0 and s["meta"]["hal"] == "mock" and s["final_mode"] == "DAMPING"


@pytest.mark.parametrize(("target", "expected"), [
    ("circle:radius=-1", ["--target", "radius=-1.0", "> 0"]),
    ("circle:speed=2", ["unknown parameter 'speed'", "radius (default 1.0)", "period"]),
    ("blob:x=1", ["unknown target kind 'blob'", "circle", "figure8", "random_walk", "static"]),
    ("figure8:size=big", ["size='big'", "float"]),
    ("recorded:path=/nonexistent/hand.csv", ["path=", "cannot read"]),
])
def test_target_spec_errors_name_the_parameter(target, expected, capsys):
    rc = main(["run", "--target", target, "--bundle", "/nonexistent"])
    err = capsys.readouterr().err
    assert rc == 2
    for part in expected:
        assert part in err


@pytest.mark.parametrize(("argv", "expected"), [
    (["--localization", "tcp:nohost"], ["--localization 'tcp:nohost'", "tcp:HOST:PORT"]),
    (["--localization", "gps"], ["auto, off, emulated"]),
    (["--localization", "tcp:127.0.0.1:7301", "--lockstep"], ["--realtime"]),
    (["--dropout", "soon"], ["--dropout 'soon'", "START:DURATION"]),
    (["--dropout", "3:0"], ["DURATION > 0"]),
])
def test_localization_option_errors(argv, expected, capsys):
    rc = main(["run", *argv, "--bundle", "/nonexistent"])
    err = capsys.readouterr().err
    assert rc == 2
    for part in expected:
        assert part in err


def test_target_specs_build_the_reaching_config():
    assert build_config(_args("--out", "")).reaching is None
    r = build_config(_args("--target", "circle:radius=1,period=20", "--dropout", "20:1",
                           "--duration", "30", "--reach-radius", "0.2", "--seed", "3",
                           "--out", "")).reaching
    assert r.resolved()[0] == "emulated" and r.radius_m == 0.2 and r.seed == 3
    assert [(d.start_s, d.duration_s) for d in r.dropouts] == [(20.0, 1.0)]
    assert build_config(_args("--target", "static:x=1", "--out", "")).reaching.resolved()[0] \
        == "off"
    assert build_config(_args("--target", "static:x=1", "--localization", "emulated",
                              "--out", "")).reaching.resolved()[0] == "emulated"


def test_cli_moving_target_run_writes_the_reaching_summary(bundle, tmp_path, capsys):
    rc, s = _run(bundle, tmp_path / "reach", "--hal", "mujoco", "--lockstep", "--duration",
                 "1.5", "--target", "figure8:size=0.8,period=16", "--dropout", "0.6:0.3")
    out = capsys.readouterr().out
    r = s["reaching"]
    assert r["target"] == "figure8:size=0.8,period=16" and r["localization"] == "emulated"
    assert r["scored"] is True and r["stream"]["calibrated"] is True
    assert s["meta"]["reaching"]["dropouts"] == [{"start_s": 0.6, "duration_s": 0.3,
                                                 "trackers": []}]
    assert "reaching figure8:size=0.8,period=16 (localisation emulated)" in out
    log = np.load(tmp_path / "reach" / "reaching.npz")
    assert log["ee_w"].shape == (len(log["t_s"]), 3) and len(log["t_s"]) > 10
    (loss,) = r["losses"]  # stale 0.1 s into the gap, back just after it
    assert 0.68 <= loss["start_s"] <= 0.72 and 0.9 < loss["end_s"] <= 0.96


@pytest.mark.parametrize(("argv", "expected"), [
    (["--policy", "holosoma-loco", "--cmd-vel", "0.5,0"], ["cmd_vel '0.5,0'", "VX,VY,WZ"]),
    (["--policy", "holosoma-loco", "--text", "walk"], ["not --text"]),
    (["--policy", "nope"], ["no such policy", "holosoma-loco"]),
    (["--cmd-vel", "0.5,0,0"], ["add --policy"]),
])
def test_policy_option_errors(argv, expected, capsys):
    rc = main(["run", "--hal", "mock", "--lockstep", "--no-listen", *argv])
    err = capsys.readouterr().err
    assert rc == 2
    for part in expected:
        assert part in err


def test_policy_run_on_the_mock_hal_sends_the_policy_gains_then_damps(robot, tmp_path):
    """The expert through the CLI path on the mock HAL (the ideal servo): ACTIVE sends the
    policy's own gains; the servo's jump to the first targets reads as a joint-velocity
    fault, and the fault path ends in damping."""
    from rbfm_sdk.hal.mock import MockBackend

    args = _args("--hal", "mock", "--lockstep", "--no-listen", "--duration", "1",
                 "--policy", "holosoma-loco", "--cmd-vel", "0.3,0,0", "--out", str(tmp_path))
    cfg = build_config(args)
    mock = MockBackend(robot)
    with Runtime(cfg, backend=mock, robot=robot) as rt:
        summary = rt.run()
        meta = rt.recorder.meta
    assert meta["policy"] == "holosoma-loco" and meta["cmd_vel"] == [0.3, 0.0, 0.0]
    assert "HOLD->ACTIVE" in summary["transitions"]
    assert summary["fault_kinds"] == ["joint_velocity"] and summary["final_mode"] == "DAMPING"
    hip = robot.joint_index("left_hip_roll_joint")
    kps = [c.kp_nm_per_rad[hip] for c in mock.commands]
    assert any(kp == pytest.approx(99.098427777) for kp in kps)  # the ONNX metadata's gain
    assert kps[-1] == 0.0 and mock.commands[-1].kd_nm_s_per_rad[hip] > 0  # damping


def test_the_idle_spinner_is_on_unless_turned_off():
    assert build_config(_args("--out", "")).idle_spinner is True
    assert build_config(_args("--no-idle-spinner", "--out", "")).idle_spinner is False
