"""Commands: the --script schedule, message validation, and the live JSON-lines channel on
a real loopback socket changing the command of a running loop."""

from __future__ import annotations

import json
import socket

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.hal.mock import MockBackend
from rbfm_sdk.runtime.commands import (
    Command,
    CommandServer,
    CommandState,
    parse_script,
    send_command,
    validate_message,
)
from rbfm_sdk.runtime.runner import RunConfig, Runtime, first_tick_reflecting
from tests.fixtures.models import write_fixture_models


def test_parse_script_sorts_and_names_bad_entries():
    assert parse_script("5:turn left; 0:walk forward;2:cmd_vel=0.5,0,-0.25") == [
        (0.0, Command(text="walk forward")), (2.0, Command(cmd_vel=(0.5, 0.0, -0.25))),
        (5.0, Command(text="turn left"))]
    for bad in ("walk", "x:walk", "-1:walk", "3:", "nan:walk", "1:cmd_vel=1,2",
                "1:cmd_vel=1,nan,0", "1:cmd_vel=a,b,c"):
        with pytest.raises(ConfigError, match="--script entry 0"):
            parse_script(bad)


@pytest.mark.parametrize(("msg", "error"), [
    ([], "JSON object"), ({}, "JSON object"), ({"txt": "hi"}, "unknown key"),
    ({"text": ""}, "non-empty"), ({"text": 3}, "non-empty"), ({"target": [1, 2]}, "x, y, z"),
    ({"target": [1, 2, float("nan")]}, "finite"), ({"target": [1, True, 2]}, "x, y, z"),
    ({"stop": "yes"}, "true or false"), ({"cmd_vel": [0.5, 0]}, "vx, vy, wz"),
    ({"cmd_vel": [0.5, 0, float("inf")]}, "finite"), ({"cmd_vel": "0.5,0,0"}, "vx, vy, wz"),
])
def test_invalid_messages_say_what_is_wrong(msg, error):
    with pytest.raises(ValueError, match=error):
        validate_message(msg)


def test_schedule_and_live_commands_update_the_state():
    state = CommandState(text="stand", schedule=parse_script("1:walk forward"))
    assert not state.poll(0.5, 25) and state.text == "stand" and state.seq == 0
    assert state.poll(1.0, 50) and state.text == "walk forward" and state.seq == 1
    state.push(validate_message({"target": [1.0, 2.0, 0.5]}))
    assert state.poll(1.02, 51) and state.seq == 2
    np.testing.assert_allclose(state.target_w, [1.0, 2.0, 0.5])
    state.push(validate_message({"cmd_vel": [0.4, -0.1, 0.3]}))
    assert state.poll(1.04, 52) and state.seq == 3
    np.testing.assert_allclose(state.cmd_vel, [0.4, -0.1, 0.3])
    state.push(validate_message({"target": None}))
    assert state.poll(1.04, 52) and state.target_w is None


def test_socket_channel_answers_every_line_and_counts_malformed():
    state = CommandState()
    with CommandServer(state, port=0) as server:
        assert send_command({"text": "wave right hand"}, port=server.port) == {"ok": True,
                                                                             "seq": 1}
        with socket.create_connection(("127.0.0.1", server.port), timeout=2) as sock:
            sock.sendall(b"not json\n{\"target\": [1, 2, 3]}\n{\"stop\": 1}\n")
            f = sock.makefile("rb")
            answers = [json.loads(f.readline()) for _ in range(3)]
        assert answers[0]["ok"] is False and answers[1] == {"ok": True, "seq": 2}
        assert answers[2]["ok"] is False and "true or false" in answers[2]["error"]
        assert server.malformed == 2 and server.accepted == 2
    state.poll(0.0, 0)
    assert state.text == "wave right hand" and state.seq == 2


def test_send_without_a_run_names_the_port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # bound, not listening: the connection is refused
        with pytest.raises(RbfmError, match=f"no run is listening on 127.0.0.1:{port}"):
            send_command({"text": "hi"}, port=port, timeout_s=0.5)


def test_a_command_sent_mid_run_reaches_the_plan(robot, tmp_path):
    models = write_fixture_models(tmp_path / "m", robot)
    cfg = RunConfig(hal="mock", worker="thread", duration_s=6.0, text="stand still", port=0)
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        loop = rt.loop
        loop.clock.start()
        while loop.tick < 100:
            loop.step(cfg.duration_s)
        answer = send_command({"text": "wave right hand"}, port=rt.server.port)
        while loop.tick < 130:
            loop.step(cfg.duration_s)
        arrays = rt.recorder.arrays()
    assert answer["ok"]
    applied = [a for a in loop.commands.applied if a[0] == answer["seq"]][0]
    _, cmd_seq, tick_applied, _ = applied
    assert tick_applied == 101  # picked up on the next tick
    i = first_tick_reflecting(arrays, cmd_seq)
    # replan_on_command: asked at once, 3 modelled ticks of latency, executed on arrival
    assert int(arrays["tick"][i]) == tick_applied + 3
    requests = [e for e in rt.recorder.events if e["kind"] == "replan" and e["cmd_seq"] == cmd_seq]
    assert requests and requests[0]["k0"] == tick_applied


def test_a_script_changes_the_text_on_time(robot, tmp_path):
    from tests.fixtures.runs import events, mock_run

    models = write_fixture_models(tmp_path / "m", robot)
    rt, s = mock_run(robot, models, duration_s=2.0, script="0:stand still;1:wave right hand")
    cmds = events(rt, "command")
    assert [(e["tick"], e["text"]) for e in cmds] == [(0, "stand still"), (50, "wave right hand")]
    asked = [e for e in events(rt, "replan") if e["cmd_seq"] == 2]
    assert asked and asked[0]["k0"] == 50  # replanned at once on the new text


def test_state_history_keeps_the_last_frames_oldest_first():
    from rbfm_sdk.runtime.loop import StateHistory

    h = StateHistory(4)
    h.push(np.full(36, 1.0))
    assert np.all(h.snapshot() == 1.0)  # padded with the first frame
    for v in range(2, 8):
        h.push(np.full(36, float(v)))
    np.testing.assert_array_equal(h.snapshot()[:, 0], [4.0, 5.0, 6.0, 7.0])
