"""``rbfm-sdk teleop``: the key map (pure) and the verb in a real pseudo-terminal driving a
real-time emulated run through its real command socket."""

from __future__ import annotations

import os
import pty
import select
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.runtime.commands import CMD_VEL_MAX, validate_message
from rbfm_sdk.runtime.runner import RunConfig, Runtime
from rbfm_sdk.teleop import STOP_KEY, TEXT_KEYS, Teleop, parse_preset
from tests.fixtures.models import write_fixture_models


def test_every_text_key_sends_a_valid_text_and_x_stops():
    t = Teleop()
    for key, text in TEXT_KEYS.items():
        msg = t.message(key)
        assert msg == {"text": text}
        assert validate_message(msg).text == text  # what the channel accepts
    assert t.message(STOP_KEY) == {"stop": True}
    assert t.message("z") is None and t.message("\t") is None


def test_velocity_keys_step_and_clamp_to_the_channel_range():
    rng = np.random.default_rng(0)
    t = Teleop(mode="velocity", step=0.7)
    want = np.zeros(3)
    for key in rng.choice(list("wsadqe zk"), size=400):
        msg = t.message(str(key))
        if key in "zk":
            assert msg is None
            continue
        axis = {"w": 0, "s": 0, "a": 1, "d": 1, "q": 2, "e": 2}.get(str(key))
        if axis is None:
            want[:] = 0.0
        else:
            want[axis] += 0.7 if key in "waq" else -0.7
            want[axis] = np.clip(want[axis], -CMD_VEL_MAX, CMD_VEL_MAX)
        assert msg is not None
        np.testing.assert_allclose(msg["cmd_vel"], want, atol=1e-6)
        assert validate_message(msg).cmd_vel is not None  # always inside the channel's range
    assert np.max(np.abs(want)) <= CMD_VEL_MAX


@pytest.mark.parametrize("spec", ["6", "=walk", "66=walk", "6=  ", f"{STOP_KEY}=walk"])
def test_bad_presets_are_refused_by_name(spec):
    with pytest.raises(ConfigError, match="--preset"):
        parse_preset(spec)


def test_bad_mode_or_step_is_refused():
    with pytest.raises(ConfigError, match="--mode"):
        Teleop(mode="joystick")
    with pytest.raises(ConfigError, match="--step"):
        Teleop(mode="velocity", step=0.0)


def _read_until(fd: int, needle: bytes, timeout_s: float) -> bytes:
    out = b""
    deadline = time.monotonic() + timeout_s
    while needle not in out and time.monotonic() < deadline:
        ready, _, _ = select.select([fd], [], [], 0.1)
        if ready:
            try:
                chunk = os.read(fd, 4096)
            except OSError:  # the child closed the terminal
                break
            if not chunk:
                break
            out += chunk
    return out


def test_teleop_in_a_terminal_drives_a_real_time_emulated_run(robot, tmp_path):
    """Keys typed into a pseudo-terminal (no Enter: cbreak mode) reach a real-time MuJoCo run:
    'w' is applied as "walk forward", 'x' stops the run long before its duration."""
    models = write_fixture_models(tmp_path / "m", robot)
    cfg = RunConfig(hal="mujoco", hal_options={"process": False}, lockstep=False,
                    worker="thread", duration_s=60.0, text="stand still", port=0,
                    rt_priority=None, idle_spinner=False)
    result: dict = {}
    with Runtime(cfg, models, robot=robot) as rt:
        port = rt.server.port

        def drive() -> None:
            pid, fd = pty.fork()
            if pid == 0:  # the child: the real CLI on the terminal's slave side
                os.execv(sys.executable, [sys.executable, "-m", "rbfm_sdk.cli", "teleop",
                                          "--port", str(port), "--timeout", "10"])
            try:
                result["help"] = _read_until(fd, b"leave teleop", 120.0)
                os.write(fd, b"w")
                result["walk"] = _read_until(fd, b"accepted", 60.0)
                os.write(fd, b"x")
                result["stop"] = _read_until(fd, b"stop=True", 60.0)
            finally:
                _, status = os.waitpid(pid, 0)
                result["exit"] = os.waitstatus_to_exitcode(status)
                os.close(fd)

        driver = threading.Thread(target=drive)
        driver.start()
        summary = rt.run()
        driver.join(timeout=180.0)
        events = list(rt.recorder.events)
    assert not driver.is_alive()
    assert b"w  walk forward" in result["help"]
    assert b"text=walk forward: accepted" in result["walk"], result["walk"]
    assert b"stop=True: accepted" in result["stop"], result["stop"]
    assert result["exit"] == 0
    applied = [a for e in events if e["kind"] == "command" for a in e["applied"]]
    assert [a["text"] for a in applied if a["live"] and a["text"]] == ["walk forward"]
    assert any(a["stop"] for a in applied if a["live"])
    assert summary["ticks"] < 50 * cfg.duration_s  # stopped by the key, not by the clock


def test_teleop_without_a_run_says_so(capsys):
    proc = subprocess.run([sys.executable, "-m", "rbfm_sdk.cli", "teleop", "--port", "1"],
                          input=b"w", capture_output=True, timeout=120)
    assert proc.returncode == 1
    assert b"no run is listening on 127.0.0.1:1" in proc.stderr
