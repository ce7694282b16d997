"""Bad input is refused at the door: every hostile flag of ``rbfm-sdk run`` and ``stand`` is
one line on stderr naming the flag (and the valid range), exit status 2, no traceback, before
any model loads or the robot starts; and the exit status of a run tells a clean run (0) from
one that ended in a fault (1)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from rbfm_sdk.cli import main

# (argv, text the one line must hold: the flag, and the valid range or the valid names)
RUN_REFUSALS = [
    (["--n-buf", "0"], ["--n-buf", ">= 1"]),
    (["--duration", "inf"], ["--duration", "(0, 86400]"]),
    (["--duration", "-1"], ["--duration", "(0, 86400]"]),
    (["--duration", "nan"], ["--duration", "finite"]),
    (["--act-m", "nan"], ["--act-m", "[-10, 10]"]),
    (["--latency-ticks", "0"], ["--latency-ticks", ">= 1", "measured"]),
    (["--latency-ticks", "soon"], ["--latency-ticks", ">= 1"]),
    (["--planner-timeout", "0"], ["--planner-timeout", "> 0"]),
    (["--planner-timeout", "inf"], ["--planner-timeout", "finite"]),
    (["--port", "99999"], ["--port", "[0, 65535]"]),
    (["--port", "-1"], ["--port", "[0, 65535]"]),
    (["--out", "/proc/nope"], ["--out", "/proc/nope", "cannot write"]),
    (["--seed", "-1"], ["--seed", "[0, 4294967295]"]),
    (["--seed", "1.5"], ["--seed", "invalid int"]),
    (["--threads", "0"], ["--threads", "[1, 256]"]),
    (["--rt-priority", "100"], ["--rt-priority", "[0, 99]", "normal scheduling"]),
    (["--rt-priority", "-1"], ["--rt-priority", "[0, 99]"]),
    (["--reach-radius", "0"], ["--reach-radius", "(0, 10] m"]),
    (["--reach-radius", "nan"], ["--reach-radius", "finite"]),
    (["--reach-within", "inf"], ["--reach-within", "(0, 86400] s"]),
    (["--dropout", "nan:1"], ["--dropout", "finite", "START in [0, 10)"]),
    (["--dropout", "1:inf"], ["--dropout", "DURATION > 0"]),
    (["--dropout", "20:1"], ["--dropout", "START in [0, 10)"]),
    (["--push", "3:no_such_body:100,0,0"], ["--push", "no body 'no_such_body'", "torso_link",
                                            "pelvis"]),
    (["--push", "3:torso_lnik"], ["--push", "did you mean torso_link"]),
    (["--push", "1:torso_link:nan,0,0"], ["--push", "force_n", "[-2000, 2000] N"]),
    (["--push", "1:torso_link:1e308,0,0"], ["--push", "force_n", "[-2000, 2000] N"]),
    (["--push", "1:torso_link:0,0,-2001"], ["--push", "force_n", "[-2000, 2000] N"]),
    (["--push", "1:torso_link:100,0,0:inf"], ["--push", "duration_s", "(0, 1] s"]),
    (["--push", "1:torso_link:100,0,0:0"], ["--push", "duration_s", "(0, 1] s"]),
    (["--push", "nan"], ["--push 'nan'", "t_s", "finite"]),
    (["--push", "-1"], ["--push", "t_s", ">= 0"]),
    (["--push", "10"], ["--push", "within the run", "[0, 10)"]),
    (["--push", "soon"], ["--push", "T[:BODY[:FX,FY,FZ[:DUR]]]"]),
    (["--target", "static:x=1e308,y=0,z=1"], ["--target", "±100 m"]),
    (["--target", "circle:radius=500"], ["--target", "±100 m"]),
    (["--target", "circle:radius=abc"], ["--target", "radius='abc'", "float"]),
    (["--cmd-vel", "9,0,0", "--policy", "holosoma-loco"], ["cmd_vel", "[-5, 5]"]),
    (["--script", "x:walk"], ["--script entry 0 'x:walk'", "SECONDS >= 0"]),
    (["--script", "0:walk;1e308:turn left"], ["--script", "1e+308 s", "within the run"]),
    (["--text", "x" * 501], ["--text", "at most 500 characters"]),
]


@pytest.fixture
def nothing_starts(monkeypatch):
    """Records every attempt to load models, build a runtime or create a backend."""
    import rbfm_sdk.runtime.runner as runner

    calls: list[str] = []

    def refuse(name: str):
        def called(*args, **kwargs):
            calls.append(name)
            raise AssertionError(f"{name} called for refused input")
        return called

    monkeypatch.setattr(runner, "resolve_bundle", refuse("resolve_bundle"))
    monkeypatch.setattr(runner, "create_backend", refuse("create_backend"))
    monkeypatch.setattr(runner.Runtime, "__init__", refuse("Runtime"))
    import rbfm_sdk.hal as hal

    monkeypatch.setattr(hal, "create_backend", refuse("hal.create_backend"))
    return calls


def _refused(argv: list[str], out: Path, capsys) -> str:
    rc = main(argv)
    err = capsys.readouterr().err
    assert rc == 2, err
    assert err.count("\n") == 1 and err.endswith("\n"), f"not one line: {err!r}"
    assert "Traceback" not in err
    assert not out.exists(), "a run directory was made for refused input"
    return err


@pytest.mark.parametrize(("argv", "expected"), RUN_REFUSALS,
                         ids=[" ".join(a)[:60] for a, _ in RUN_REFUSALS])
def test_run_refuses_a_bad_flag_in_one_line_before_anything_starts(argv, expected, tmp_path,
                                                                   capsys, nothing_starts):
    out = tmp_path / "run"
    given = ["--out", str(out)] if "--out" not in argv else []
    # --no-listen: the default command port may be held by another run on this machine
    err = _refused(["run", "--hal", "mujoco", "--lockstep", "--no-listen", *given, *argv], out,
                   capsys)
    assert err.startswith("rbfm-sdk run: error: ")
    for part in expected:
        assert part in err, err
    assert nothing_starts == []


@pytest.mark.parametrize(("argv", "expected"), [
    (["--push", "1"], ["--push", "backend 'mock' cannot push", "--hal mujoco"]),
])
def test_a_push_on_a_backend_that_cannot_push_is_refused_before_it_starts(
        argv, expected, tmp_path, capsys, nothing_starts):
    out = tmp_path / "run"
    err = _refused(["run", "--hal", "mock", "--lockstep", "--no-listen", "--out", str(out),
                    *argv], out, capsys)
    for part in expected:
        assert part in err
    assert nothing_starts == []


@pytest.mark.parametrize(("argv", "expected"), [
    (["--duration", "inf"], ["--duration", "(0, 86400]"]),
    (["--duration", "0"], ["--duration", "(0, 86400]"]),
    (["--max-vel", "nan"], ["--max-vel", "> 0"]),
    (["--max-vel", "0"], ["--max-vel", "> 0"]),
    (["--video-fps", "500"], ["--video-fps", "(0, 50]"]),
    (["--out", "/proc/nope"], ["--out", "cannot write"]),
])
def test_stand_refuses_a_bad_flag_in_one_line_before_the_robot_starts(
        argv, expected, tmp_path, capsys, nothing_starts):
    out = tmp_path / "stand"
    given = ["--out", str(out)] if "--out" not in argv else []
    err = _refused(["stand", "--hal", "mujoco", *given, *argv], out, capsys)
    assert err.startswith("rbfm-sdk stand: error: ")
    for part in expected:
        assert part in err
    assert nothing_starts == []


def test_an_unknown_flag_or_verb_is_one_line_too(tmp_path, capsys):
    for argv, part in ((["run", "--n-bufs", "3"], "unrecognized arguments: --n-bufs"),
                       (["fly"], "invalid choice: 'fly'")):
        err = _refused(argv, tmp_path / "none", capsys)
        assert part in err


def test_the_config_dataclasses_refuse_with_the_field_named():
    """The same ranges hold for code that builds the configs itself (no CLI): each error is
    a ConfigError (the CLI's one line, not a traceback) naming the field."""
    import math

    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.chunks import EnsembleConfig
    from rbfm_sdk.runtime.replan import ReplanConfig
    from rbfm_sdk.runtime.run_config import Push, RunConfig
    from rbfm_sdk.runtime.safety import SupervisorConfig
    from rbfm_sdk.stand import StandConfig

    cases = [
        (ReplanConfig, {"n_buf": 0}, "ReplanConfig.n_buf"),
        (ReplanConfig, {"timeout_s": math.inf}, "ReplanConfig.timeout_s"),
        (ReplanConfig, {"startup_timeout_s": -1.0}, "ReplanConfig.startup_timeout_s"),
        (ReplanConfig, {"retry_ticks": -1}, "ReplanConfig.retry_ticks"),
        (ReplanConfig, {"seed": True}, "ReplanConfig.seed"),
        (ReplanConfig, {"replan_on_command": 1}, "ReplanConfig.replan_on_command"),
        (EnsembleConfig, {"mode": "blend"}, "EnsembleConfig.mode"),
        (EnsembleConfig, {"act_m": -math.inf}, "EnsembleConfig.act_m"),
        (EnsembleConfig, {"max_predictions": 10_000}, "EnsembleConfig.max_predictions"),
        (EnsembleConfig, {"crossfade_ticks": 1.5}, "EnsembleConfig.crossfade_ticks"),
        (SupervisorConfig, {"starvation_damping_s": math.nan},
         "SupervisorConfig.starvation_damping_s"),
        (SupervisorConfig, {"watchdog_ticks": 0.5}, "SupervisorConfig.watchdog_ticks"),
        (SupervisorConfig, {"watchdog_ticks": math.inf}, "SupervisorConfig.watchdog_ticks"),
        (SupervisorConfig, {"require_imu": "no"}, "SupervisorConfig.require_imu"),
        (StandConfig, {"duration_s": math.inf}, "StandConfig.duration_s"),
        (StandConfig, {"max_jerk_rad_s3": 0.0}, "StandConfig.max_jerk_rad_s3"),
        (Push, {"t_s": 1.0, "force_n": (0.0, 0.0)}, "Push.force_n"),
        (Push, {"t_s": 1.0, "duration_s": 2.0}, "Push.duration_s"),
        (RunConfig, {"pushes": (Push(t_s=10.0),)}, "RunConfig.pushes"),
        (RunConfig, {"target_w": (1e308, 0.0, 1.0)}, "RunConfig.target_w"),
        (RunConfig, {"port": 65536}, "RunConfig.port"),
        (RunConfig, {"loop_torch_threads": -1}, "RunConfig.loop_torch_threads"),
        (RunConfig, {"replan": {"n_buf": 3}}, "RunConfig.replan"),
    ]
    for cls, kwargs, field in cases:
        with pytest.raises(ConfigError, match=rf"^{field} = "):
            cls(**kwargs)
    assert SupervisorConfig(watchdog_ticks=0).watchdog_ticks == 0  # 0: off
    assert ReplanConfig(lockstep_latency_ticks=None).lockstep_latency_ticks is None


def _cli(*argv: str, cwd: Path) -> subprocess.CompletedProcess:
    """The real ``rbfm-sdk`` entry point (installed beside this interpreter)."""
    exe = Path(sys.executable).with_name("rbfm-sdk")
    assert exe.exists(), f"no rbfm-sdk entry point beside {sys.executable}"
    env = {**os.environ, "MUJOCO_GL": "egl"}
    return subprocess.run([str(exe), *argv], cwd=cwd, env=env, capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize(("argv", "expected"), [
    (["run", "--n-buf", "0"], "--n-buf 0: must be an integer >= 1"),
    (["run", "--push", "3:no_such_body:100,0,0"], "no body 'no_such_body'"),
    (["run", "--target", "circle:radius=abc"], "radius='abc'"),
    (["run", "--port", "99999"], "argument --port: '99999': must be an integer in [0, 65535]"),
])
def test_the_entry_point_exits_2_with_one_line(argv, expected, tmp_path):
    proc = _cli(*argv, "--no-listen", "--out", str(tmp_path / "run"), cwd=tmp_path)
    assert proc.returncode == 2, proc.stderr
    assert proc.stderr.count("\n") == 1 and expected in proc.stderr, proc.stderr
    assert "Traceback" not in proc.stderr and proc.stdout == ""
    assert not (tmp_path / "run").exists()


@pytest.fixture(scope="module")
def bundle(robot, tmp_path_factory):
    from tests.test_export import make_tiny_bundle

    out = tmp_path_factory.mktemp("refusals") / "bundle"
    make_tiny_bundle(robot, out)
    return str(out)


def _run(out: Path, *argv: str) -> tuple[int, dict]:
    rc = main(["run", "--lockstep", "--no-listen", "--worker", "thread", "--out", str(out),
               *argv])
    return rc, json.loads((out / "summary.json").read_text())


def test_a_clean_run_exits_0(bundle, tmp_path, capsys):
    rc, s = _run(tmp_path / "clean", "--hal", "mock", "--duration", "1", "--bundle", bundle)
    assert s["faults"] == 0 and s["falls"] == 0 and s["final_mode"] == "DAMPING"
    assert s["transitions"][0] == "PASSIVE->RAMP"  # engaged
    assert s["transitions"][-1] == "STOPPING->DAMPING"  # the end of the run, not a fault
    assert rc == 0


def test_a_run_that_ends_in_a_fault_without_a_fall_exits_1(tmp_path, capsys):
    """The velocity expert on the mock HAL (the ideal servo): its jump to the first targets
    is a joint-velocity fault, and the robot is damped — no fall, yet not a clean run."""
    rc, s = _run(tmp_path / "fault", "--hal", "mock", "--duration", "1", "--policy",
                 "holosoma-loco", "--cmd-vel", "0.3,0,0")
    assert s["fault_kinds"] == ["joint_velocity"] and s["falls"] == 0
    assert s["final_mode"] == "DAMPING"
    assert rc == 1
    assert "faults 1 ['joint_velocity']; falls 0" in capsys.readouterr().out


def test_a_run_the_supervisor_never_engaged_is_not_clean(robot, tmp_path):
    """Motors above ``safety.motor_temp_exit_c`` from the first state: the supervisor
    refuses to engage, the run stays PASSIVE with no fault, and its status is 1."""
    import dataclasses

    import numpy as np

    from rbfm_sdk.commands.run import EXIT_FAULT, exit_status
    from rbfm_sdk.hal.mock import MockBackend
    from rbfm_sdk.runtime.runner import RunConfig, Runtime
    from tests.fixtures.models import write_fixture_models

    hot_c = robot.safety.motor_temp_exit_c + 5.0

    class HotMotors(MockBackend):
        def _state(self, q, dq, root):  # noqa: ANN001, ANN202
            state = super()._state(q, dq, root)
            return dataclasses.replace(state, motor_temp_c=np.full(len(state.q_rad), hot_c))

    models = write_fixture_models(tmp_path / "models", robot)
    config = RunConfig(hal="mock", lockstep=True, worker="thread", duration_s=0.5)
    with Runtime(config, models, backend=HotMotors(robot), robot=robot) as rt:
        s = rt.run()
        refused = [e for e in rt.recorder.events if e["kind"] == "engage_refused"]
    assert s["faults"] == 0 and s["transitions"] == ["PASSIVE->DAMPING"] and len(refused) == 1
    assert exit_status(s) == EXIT_FAULT


def test_the_exit_statuses_are_in_the_help(capsys):
    for verb, lines in (("run", ("0    a clean run", "1    the run ended in a fault",
                                 "2    refused input")),
                        ("stand", ("0    the stand ran its duration", "1    it ended early",
                                   "2    refused input"))):
        with pytest.raises(SystemExit):
            main([verb, "--help"])
        text = capsys.readouterr().out
        assert "exit status (docs/exit_codes.md)" in text
        for line in lines:
            assert line in text
