"""Commands: the --script schedule, message validation, and the live JSON-lines channel on
a real loopback socket changing the command of a running loop; the channel's limits (line
length, connection cap, idle timeout, shared token) on real sockets."""

from __future__ import annotations

import json
import socket
import time

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.hal.mock import MockBackend
from rbfm_sdk.runtime.commands import (
    MAX_LINE_BYTES,
    MAX_RATE_HZ,
    TOKEN_ENV,
    Command,
    CommandServer,
    CommandState,
    decode_line,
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
    ({"target": [1, 2, 1000]}, r"'target'\[2\] = 1000.0: out of range.*\[-100, 100\]"),
    ({"cmd_vel": [9, 0, 0]}, r"'cmd_vel'\[0\].*\[-5, 5\]"), ({"text": "a\x00b"}, "printable"),
    ({"text": "x" * 501}, "at most 500"), ({"token": "t"}, "JSON object"),
])
def test_invalid_messages_say_what_is_wrong(msg, error):
    with pytest.raises(ValueError, match=error):
        validate_message(msg)


@pytest.mark.parametrize(("line", "error"), [
    (b'{"target": [1, 2, ' + b"9" * 4000 + b"]}", r"'target'\[2\] = <4000-digit integer>.*"
     r"\[-100, 100\]"),
    (b'{"target": [1, 2, ' + b"9" * 5000 + b"]}", "line: 5020 bytes, at most 4096"),
    (b'{"cmd_vel": [0, -' + b"1" * 30 + b', 0]}', r"'cmd_vel'\[1\] = <30-digit integer>"),
    (b'{"target": [NaN, 0, 0]}', r"'target'\[0\] = nan: not finite"),
    (b'{"cmd_vel": [0, 0, -Infinity]}', r"'cmd_vel'\[2\] = -inf: not finite"),
    (b'{"target": [1e400, 0, 0]}', r"'target'\[0\] = inf: not finite"),
    (b"[" * 2000 + b"]" * 2000, "nested deeper than 4"),
    (b'{"target": [[[[[1]]]], 0, 0]}', "nested deeper than 4"),
    (b'{"target": [[1], 0, 0]}', r"'target'\[0\] = a JSON array of 1"),
    (b'{"text": "' + b"[" * 50 + b'"}', None),  # brackets inside a string are not nesting
    (b'{"text": "\xff\xfe"}', r"not UTF-8 \(byte 10\)"),
    (b'{"text": "\\ud800"}', "lone surrogates"),
    (b'{"text": "a", "text": "b"}', "'text': given twice"),
    (b"42", "JSON object.*got 42"), (b'"stop"', "JSON object"), (b"null", "got null"),
    (b'{"text": "hi"', "not JSON"), (b'{"stop": true, "exec": "rm -rf /"}', "unknown key.*'exec'"),
])
def test_hostile_lines_are_refused_naming_the_field(line, error):
    """Each of these raised RecursionError / OverflowError / UnicodeDecodeError (killing the
    connection's handler without an answer) or was silently accepted."""
    if error is None:
        assert validate_message(decode_line(line)).text == "[" * 50
        return
    with pytest.raises(ValueError, match=error):
        validate_message(decode_line(line))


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


class _Conn:
    """A client connection and its reader, both closed on exit."""

    def __init__(self, port: int) -> None:
        self.sock = socket.create_connection(("127.0.0.1", port), timeout=3)
        self.f = self.sock.makefile("rb")

    def __enter__(self) -> tuple[socket.socket, object]:
        return self.sock, self.f

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        self.f.close()
        self.sock.close()


def _ask(sock: socket.socket, f, line: bytes) -> dict:
    sock.sendall(line + b"\n")
    return json.loads(f.readline())


def test_an_over_long_line_is_answered_with_the_limit_and_closed():
    state = CommandState()
    with CommandServer(state, port=0, token_env=None) as server:
        for payload in (b"x" * (MAX_LINE_BYTES + 1),  # no newline at all: not buffered forever
                        b'{"text": "' + b"a" * 20_000 + b'"}\n',
                        b"7" * 3_000_000):  # the client is still sending when the server closes
            with _Conn(server.port) as (sock, f):
                try:
                    sock.sendall(payload)
                except OSError:
                    pass  # the server stopped reading: its answer is still there
                answer = json.loads(f.readline())
                assert answer["ok"] is False and f"{MAX_LINE_BYTES} bytes" in answer["error"]
                assert f.readline() == b""  # closed
        assert server.stats().too_long == 3 and server.malformed == 3
        assert send_command({"text": "still here"}, port=server.port, token_env=None)["ok"]


def test_connections_over_the_cap_get_the_reserved_stop_slot_then_a_refusal():
    state = CommandState()
    # the reserved slot's deadline (2 s by default) well beyond what the test takes on a
    # loaded machine: the slot must still be held when the 4th connection comes
    with CommandServer(state, port=0, token_env=None, max_connections=2,
                       reserved_timeout_s=120.0) as server:
        held = [_Conn(server.port) for _ in range(2)]
        for c in held:  # admitted: each is served
            assert _ask(c.sock, c.f, b'{"text": "hi"}')["ok"]
        with _Conn(server.port) as (sock, f):  # the reserved slot: a stop only
            answer = _ask(sock, f, b'{"text": "hi"}')
            assert answer["ok"] is False and "reserved slot takes only" in answer["error"]
            assert f.readline() == b""
        reserved = _Conn(server.port)  # holds the reserved slot (sends nothing)
        deadline = time.monotonic() + 3
        while server.stats().reserved < 2 and time.monotonic() < deadline:
            time.sleep(0.01)
        with _Conn(server.port) as (sock, f):
            answer = json.loads(f.readline())
            assert answer["ok"] is False and "too many connections (at most 2" in answer["error"]
            assert f.readline() == b""
        assert server.stats().refused == 2  # the text on the reserved slot, the 4th connection
        reserved.close()
        held[0].close()
        deadline = time.monotonic() + 3
        while True:  # the handler sees the close at once; the slot is free a moment later
            answer = send_command({"text": "again"}, port=server.port, token_env=None)
            if answer["ok"] or time.monotonic() > deadline:
                break
            time.sleep(0.02)
        assert answer["ok"], answer
        assert _ask(held[1].sock, held[1].f, b'{"stop": false}')["ok"]
        held[1].close()
    state.poll(0.0, 0)
    assert not state.stop_requested


def test_an_idle_or_trickling_connection_is_closed():
    with CommandServer(CommandState(), port=0, token_env=None, idle_timeout_s=0.3) as server:
        with _Conn(server.port) as (sock, f):
            t0 = time.monotonic()
            answer = json.loads(f.readline())
            assert answer["ok"] is False and "idle: no command accepted in 0.3 s" in \
                answer["error"]
            assert f.readline() == b"" and 0.25 < time.monotonic() - t0 < 2.0
        # one byte every 0.1 s keeps no connection open
        with _Conn(server.port) as (sock, f):
            t0 = time.monotonic()
            try:
                for _ in range(30):
                    sock.sendall(b" ")
                    time.sleep(0.1)
            except OSError:
                pass
            assert time.monotonic() - t0 < 2.0
            assert "idle" in json.loads(f.readline())["error"]
        with _Conn(server.port) as (sock, f):  # a client whose commands are accepted stays
            for _ in range(5):
                time.sleep(0.15)
                assert _ask(sock, f, b'{"text": "hi"}')["ok"]
        assert server.stats().idle_closed == 2


def test_blank_and_refused_lines_are_answered_and_counted_but_keep_no_connection_open():
    with CommandServer(CommandState(), port=0, token_env=None, idle_timeout_s=0.5) as server:
        with _Conn(server.port) as (sock, f):
            answers = []
            t0 = time.monotonic()
            try:
                for _ in range(40):  # 4 s of blank lines and junk, every 0.1 s
                    sock.sendall(b"\n" if len(answers) % 2 else b"junk\n")
                    answers.append(json.loads(f.readline()))
                    time.sleep(0.1)
            except (OSError, ValueError):
                pass
            closing = [a for a in answers if "idle" in a.get("error", "")]
            assert closing and time.monotonic() - t0 < 3.0
            blank = [a for a in answers if a["error"].startswith("blank line")]
            assert blank and all(a["ok"] is False for a in answers)
        stats = server.stats()
        assert stats.idle_closed == 1 and stats.blank == len(blank)
        assert stats.malformed == len(answers) - len(closing)  # every line counted


def test_a_line_begun_must_end_within_the_line_deadline():
    with CommandServer(CommandState(), port=0, token_env=None, idle_timeout_s=30.0,
                       line_timeout_s=0.3) as server:
        with _Conn(server.port) as (sock, f):
            assert _ask(sock, f, b'{"text": "hi"}')["ok"]
            sock.sendall(b'{"te')
            t0 = time.monotonic()
            answer = json.loads(f.readline())
            assert "line: not complete within 0.3 s" in answer["error"]
            assert f.readline() == b"" and time.monotonic() - t0 < 5.0
        assert server.stats().line_timeouts == 1


def test_a_flood_of_valid_commands_is_rate_limited():
    state = CommandState()
    with CommandServer(state, port=0, token_env=None) as server:
        with _Conn(server.port) as (sock, f):
            t0 = time.monotonic()
            sock.sendall(b'{"cmd_vel": [0.1, 0, 0]}\n' * 2000)  # pipelined: one burst
            answers = [json.loads(f.readline()) for _ in range(2000)]
            elapsed = time.monotonic() - t0
        ok = sum(a["ok"] for a in answers)
        busy = [a for a in answers if not a["ok"]]
        assert 200 <= ok <= 200 + MAX_RATE_HZ * elapsed + 1
        assert busy and all("busy: more than 200 commands/s" in a["error"] for a in busy)
        assert server.stats().busy == len(busy) == server.malformed and server.accepted == ok
        assert send_command({"stop": True}, port=server.port, token_env=None)["ok"]  # never busy
        time.sleep(0.05)  # the bucket refills: served again
        assert send_command({"text": "after"}, port=server.port, token_env=None)["ok"]
    state.poll(0.0, 0)
    assert len(state.applied) == ok + 1  # only accepted commands reach the loop
    assert state.stop_requested


def test_a_shared_token_is_required_when_configured(monkeypatch, capsys):
    from rbfm_sdk.cli import main

    state = CommandState()
    monkeypatch.delenv(TOKEN_ENV, raising=False)
    with CommandServer(state, port=0, token="s3cret-Token") as server:
        port = server.port
        for given in (None, "wrong", "s3cret-Tokex"):
            answer = send_command({"stop": True}, port=port, token=given)
            assert answer["ok"] is False and "'token': missing or wrong" in answer["error"]
        # a wrong token ends the connection: no guessing on one connection
        with _Conn(port) as (sock, f):
            assert not _ask(sock, f, b'{"stop": true, "token": 5}')["ok"]
            assert f.readline() == b""
        assert send_command({"text": "ok"}, port=port, token="s3cret-Token") == {"ok": True,
                                                                              "seq": 1}
        assert main(["send", "--port", str(port), "--token", "s3cret-Token", "--timeout",
                     "-1", "wave"]) == 2  # a bad flag: named, nothing sent
        assert main(["send", "--port", str(port), "--token", "s3cret-Token", "wave"]) == 0
        assert main(["send", "--port", str(port), "--stop"]) == 1
        err = capsys.readouterr().err
        assert "--timeout = -1.0: seconds to wait" in err and "missing or wrong" in err
        monkeypatch.setenv(TOKEN_ENV, "s3cret-Token")  # the client side reads the variable
        assert main(["send", "--port", str(port), "walk"]) == 0
        assert server.stats().unauthorized == 5 and server.accepted == 3
    state.poll(0.0, 0)
    assert not state.stop_requested and state.text == "walk"
    # the run side reads the same variable: a server made as the runner makes it
    with CommandServer(CommandState(), port=0) as server:
        assert server.token == "s3cret-Token"
        assert not send_command({"text": "x"}, port=server.port, token="nope")["ok"]
        assert send_command({"text": "x"}, port=server.port)["ok"]
    monkeypatch.setenv(TOKEN_ENV, "has space")
    with pytest.raises(ConfigError, match=f"{TOKEN_ENV}: must match"):
        CommandServer(CommandState(), port=0)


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


def test_a_run_requires_the_token_of_its_environment(robot, tmp_path, monkeypatch):
    """The run side of the token: `rbfm-sdk run` under RBFM_COMMAND_TOKEN (no other set-up)."""
    models = write_fixture_models(tmp_path / "m", robot)
    monkeypatch.setenv(TOKEN_ENV, "run-token")
    cfg = RunConfig(hal="mock", worker="thread", duration_s=4.0, text="stand still", port=0)
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        port = rt.server.port
        refused = send_command({"stop": True}, port=port, token_env=None)
        accepted = send_command({"text": "wave right hand"}, port=port)
        rt.loop.clock.start()
        rt.loop.step(cfg.duration_s)
        stats = rt.server.stats()
    assert refused["ok"] is False and "'token'" in refused["error"] and accepted["ok"]
    assert stats.unauthorized == 1 and stats.accepted == 1
    assert not rt.loop.commands.stop_requested and rt.loop.commands.text == "wave right hand"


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
