"""Fuzz of the live command channel over a real loopback socket: a seeded generator of
malformed and hostile lines (random bytes, non-UTF-8, huge integers, deep nesting, NaN/inf,
non-object JSON, unknown/duplicate keys, wrong types, out-of-range values, truncated JSON,
over-long lines, bad tokens). The server must answer every line (over-long lines and bad
tokens: answer, then close), count every rejection, never die, and keep serving a valid
command afterwards."""

from __future__ import annotations

import json
import random
import socket
import threading
import time

import pytest

from rbfm_sdk.runtime.commands import MAX_LINE_BYTES, CommandServer, CommandState, send_command

TOKEN = "fuzz-token.1"
N_LINES = 600
FIELDS = ("text", "target", "cmd_vel", "stop")


def _num(rng: random.Random) -> str:
    """A JSON number or literal that no field accepts (each is out of range or not finite)."""
    return rng.choice([
        "9" * rng.randint(21, 3000), "-" + "1" * rng.randint(21, 400), "1e400", "-1e309",
        "NaN", "Infinity", "-Infinity", "1e3", "-250.5", str(rng.uniform(101, 1e300)),
    ])


def _hostile(rng: random.Random) -> tuple[str, bytes, str | None]:
    """``(kind, line without its newline, a field the error must name or None)``; every line
    is invalid by construction (and carries the right token unless the kind is bad_token)."""
    kind = rng.choice(["bytes", "utf8", "bigint", "nesting", "nonfinite", "non_object",
                       "unknown", "types", "duplicate", "truncated", "too_long", "bad_token",
                       "text"])
    tok = f'"token": "{TOKEN}"'
    vec = rng.choice(["target", "cmd_vel"])
    if kind == "bytes":
        body = bytes(rng.randrange(256) for _ in range(rng.randint(1, 300)))
        line = b"\x80" + body.replace(b"\n", b"\xff").replace(b"\r", b"\xfe")
        return kind, line, None
    if kind == "utf8":
        bad = rng.choice([b"\xff", b"\xc3\x28", b"\xed\xa0\x80", b"\xf8\x88\x80\x80\x80"])
        return kind, b'{"text": "walk ' + bad + b'", ' + tok.encode() + b"}", None
    if kind in ("bigint", "nonfinite"):
        values = ["0", "0", "0"]
        i = rng.randrange(3)
        values[i] = (_num(rng) if kind == "bigint"
                     else rng.choice(["NaN", "Infinity", "-Infinity", "1e400"]))
        return kind, f'{{"{vec}": [{", ".join(values)}], {tok}}}'.encode(), f"'{vec}'[{i}]"
    if kind == "nesting":
        depth = rng.randint(5, 1500)
        opener, closer = rng.choice([("[", "]"), ('{"a":', "}")])
        inner = opener * depth + "1" + closer * depth
        line = rng.choice([inner, f'{{"{vec}": {inner}, {tok}}}'])
        return kind, line[:MAX_LINE_BYTES].encode(), None
    if kind == "non_object":
        return kind, rng.choice(["42", '"stop"', "null", "true", "[1, 2, 3]", "[]",
                                 f"{{{tok}}}", "-0.5", '"' + "a" * 50 + '"']).encode(), None
    if kind == "unknown":
        name = rng.choice(["exec", "__class__", "Text", "stop ", "", "target_w", "\\u0000"])
        return kind, f'{{"{name}": 1, "text": "hi", {tok}}}'.encode(), "unknown key"
    if kind == "types":
        field = rng.choice(FIELDS)
        value = rng.choice({"text": ["3", "[]", "{}", "true", '""', '"   "'],
                            "target": ["1", '"1,2,3"', "[1, 2]", "[1, 2, 3, 4]", "[1, true, 2]",
                                       '[1, "2", 3]', "{}", "[null, 0, 0]"],
                            "cmd_vel": ["0.5", "[0.5]", "[[0.5], 0, 0]", "[0, false, 0]",
                                        "true", "[]"],
                            "stop": ["1", '"yes"', "[]", "null", "0"]}[field])
        return kind, f'{{"{field}": {value}, {tok}}}'.encode(), f"'{field}'"
    if kind == "duplicate":
        field = rng.choice(FIELDS)
        value = {"text": '"a"', "target": "[0, 0, 1]", "cmd_vel": "[0, 0, 0]",
                 "stop": "false"}[field]
        return kind, f'{{"{field}": {value}, "{field}": {value}, {tok}}}'.encode(), f"'{field}'"
    if kind == "truncated":
        good = f'{{"text": "wave right hand", "target": [1, 2, 0.5], {tok}}}'
        return kind, good[:rng.randint(1, len(good) - 1)].encode(), None
    if kind == "too_long":
        n = rng.randint(MAX_LINE_BYTES + 1, 4 * MAX_LINE_BYTES)
        return kind, (b'{"text": "' + b"w" * n + b'"}')[:n], None
    if kind == "bad_token":
        given = rng.choice(['"wrong"', '""', "null", "5", f'"{TOKEN}x"', f'"{TOKEN[:-1]}"',
                            "[1]"])
        line = rng.choice([f'{{"stop": true, "token": {given}}}', '{"stop": true}'])
        return kind, line.encode(), "'token'"
    # text: control characters, lone surrogates, too long, empty
    text = rng.choice(['"\\u0000"', '"a\\nb"', '"\\ud800"', '"\\x"', '"' + "t" * 501 + '"',
                       '""', '"\t"', '"\x07bell"'])
    return kind, f'{{"text": {text}, {tok}}}'.encode(), None


@pytest.mark.parametrize("seed", [0, 1])
def test_the_command_channel_survives_hostile_input(seed):
    rng = random.Random(seed)
    state = CommandState()
    threads_before = threading.active_count()
    with CommandServer(state, port=0, token=TOKEN, token_env=None) as server:
        sock = f = None
        counts = {"answered": 0, "closed": 0, "too_long": 0, "unauthorized": 0}
        try:
            for i in range(N_LINES):
                kind, line, field = _hostile(rng)
                assert b"\n" not in line and line.strip(), (kind, line[:80])
                if rng.random() < 0.05:  # blank lines are lines too: answered and counted
                    kind, line, field = "blank", rng.choice([b"", b" ", b"\t", b"\r"]), "blank"
                if sock is None:
                    sock = socket.create_connection(("127.0.0.1", server.port), timeout=5)
                    f = sock.makefile("rb")
                try:
                    sock.sendall(line + b"\n")
                except OSError:
                    pass  # an over-long line: the server may stop reading before its end
                raw = f.readline()
                assert raw.endswith(b"\n"), f"line {i} ({kind}) got no answer: {line[:120]!r}"
                answer = json.loads(raw)
                assert answer["ok"] is False, f"line {i} ({kind}) accepted: {line[:120]!r}"
                assert isinstance(answer["error"], str) and answer["error"]
                if field is not None:
                    assert field in answer["error"], (kind, line[:120], answer["error"])
                counts["answered"] += 1
                if kind in ("too_long", "bad_token"):
                    counts["too_long" if kind == "too_long" else "unauthorized"] += 1
                    assert f.readline() == b"", f"line {i} ({kind}): connection left open"
                    counts["closed"] += 1
                    f.close()
                    sock.close()
                    sock = f = None
        finally:
            if sock is not None:
                f.close()
                sock.close()
        assert server._thread.is_alive()  # the accept loop never died
        stats = server.stats()
        assert stats.malformed == counts["answered"] == N_LINES
        assert stats.too_long == counts["too_long"] > 0
        assert stats.unauthorized == counts["unauthorized"] > 0
        assert stats.accepted == 0 and not state.poll(0.0, 0) and not state.stop_requested
        # still serving: a valid command goes through and reaches the state
        answer = send_command({"text": "wave right hand", "target": [1.0, 0.5, 0.8]},
                              port=server.port, token=TOKEN, token_env=None)
        assert answer == {"ok": True, "seq": 1}
    assert state.poll(0.0, 0) and state.text == "wave right hand"
    assert server.intake.snapshot()["handler_errors"] == 0  # every line took a deliberate path
    deadline = time.monotonic() + 3.0  # no handler thread is left behind
    while threading.active_count() > threads_before and time.monotonic() < deadline:
        time.sleep(0.02)
    assert threading.active_count() <= threads_before
