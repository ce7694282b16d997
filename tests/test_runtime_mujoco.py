"""The runtime on the real emulator (lockstep), and the ``run`` / ``send`` verbs."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk.cli import main
from rbfm_sdk.runtime.commands import CommandServer, CommandState
from rbfm_sdk.runtime.runner import Push, RunConfig, Runtime
from tests.fixtures.models import write_fixture_models


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("fixture_models"), robot)


def run_mujoco(robot, models, pushes=()):
    cfg = RunConfig(hal="mujoco", worker="thread", duration_s=2.5, text="wave right hand",
                    pushes=pushes)
    with Runtime(cfg, models, robot=robot) as rt:
        s = rt.run()
    return rt, s


def test_mujoco_lockstep_run_stands_and_replans(robot, models):
    rt, s = run_mujoco(robot, models)
    a = rt.recorder.arrays()
    assert s["falls"] == 0 and s["faults"] == 0 and s["final_mode"] == "DAMPING"
    assert s["transitions"][-2:] == ["ACTIVE->STOPPING", "STOPPING->DAMPING"]
    assert s["replans"] >= 4 and np.all(np.abs(a["measured"][:, 2] - 0.78) < 0.02)


def test_a_push_that_topples_the_robot_is_caught_as_a_fall(robot, models):
    """The fixture tracker is a stiff joint PD with no balance: 100 N for 0.1 s on the torso
    topples it, and the supervisor damps on the tick the tilt passes 1 rad."""
    rt, s = run_mujoco(robot, models, (Push(t_s=1.0, body="torso_link",
                                             force_n=(100.0, 0.0, 0.0), duration_s=0.1),))
    a = rt.recorder.arrays()
    assert [e["tick"] for e in rt.recorder.events if e["kind"] == "push"] == [50]
    assert s["falls"] == 1 and s["final_mode"] == "DAMPING"
    fall = [e for e in rt.recorder.events if e["kind"] == "fault"][0]
    assert "tilt" in fall["detail"] and fall["tick"] > 50
    i = int(np.flatnonzero(a["tick"] == fall["tick"])[0])
    assert a["mode"][i] == 5 and a["mode"][i - 1] == 3  # ACTIVE, then DAMPING that tick


def test_cli_run_writes_a_run_directory_and_a_video(robot, tmp_path):
    from tests.test_export import make_tiny_bundle

    make_tiny_bundle(robot, tmp_path / "bundle")
    out = tmp_path / "run"
    rc = main(["run", "--hal", "mujoco", "--bundle", str(tmp_path / "bundle"), "--lockstep",
               "--duration", "1", "--worker", "thread", "--no-listen", "--out", str(out),
               "--video", str(tmp_path / "run.mp4"), "--push", "0.5:pelvis:50,0,0:0.1"])
    summary = json.loads((out / "summary.json").read_text())
    # the tiny bundle's tracker is untrained: a run that ends in any fault exits 1
    assert rc == (0 if not summary["faults"] else 1)
    assert summary["meta"]["worker"] == "thread" and summary["ticks"] > 0
    assert (tmp_path / "run.mp4").stat().st_size > 1000


def test_cli_run_without_a_bundle_says_how_to_make_one(tmp_path, capsys):
    rc = main(["run", "--hal", "mock", "--bundle", str(tmp_path / "nope"), "--lockstep"])
    err = capsys.readouterr().err
    assert rc == 2 and str(tmp_path / "nope") in err and "rbfm-sdk export" in err


def test_cli_push_spec_errors_name_the_format(tmp_path, capsys):
    rc = main(["run", "--push", "soon", "--bundle", str(tmp_path)])
    assert rc == 2 and "T[:BODY[:FX,FY,FZ[:DUR]]]" in capsys.readouterr().err


def test_cli_send_changes_a_running_command(capsys):
    state = CommandState()
    with CommandServer(state, port=0) as server:
        assert main(["send", "--port", str(server.port), "wave right hand"]) == 0
        assert main(["send", "--port", str(server.port), "--target", "1", "2", "0.8"]) == 0
        assert main(["send", "--port", str(server.port)]) == 2  # nothing to send
    out = capsys.readouterr().out.splitlines()
    assert json.loads(out[0]) == {"ok": True, "seq": 1}
    state.poll(0.0, 0)
    assert state.text == "wave right hand" and list(state.target_w) == [1.0, 2.0, 0.8]
