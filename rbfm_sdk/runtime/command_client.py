"""The client side of the command channel: :func:`send_command` sends one message to a
running ``rbfm-sdk run`` and returns its answer; :func:`describe_answer` says it in a line."""

from __future__ import annotations

import json
import math
import socket
from typing import Any

from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.runtime.command_wire import (
    DEADLINE_MAX_S,
    DEFAULT_PORT,
    MAX_LINE_BYTES,
    TOKEN_ENV,
    command_token,
)


def check_timeout(timeout_s: object, name: str = "timeout_s") -> float:
    """``timeout_s`` as a float in ``(0, DEADLINE_MAX_S]``; :class:`ConfigError` naming
    ``name`` otherwise."""
    ok = (isinstance(timeout_s, int | float) and not isinstance(timeout_s, bool)
          and math.isfinite(float(timeout_s)) and 0 < float(timeout_s) <= DEADLINE_MAX_S)
    if not ok:
        raise ConfigError(f"{name} = {timeout_s!r}: seconds to wait for the answer, a number "
                          f"in (0, {DEADLINE_MAX_S:g}]")
    return float(timeout_s)  # type: ignore[arg-type]  # checked above


def check_port(port: object, name: str = "port") -> int:
    if isinstance(port, bool) or not isinstance(port, int) or not 1 <= port <= 65535:
        raise ConfigError(f"{name} = {port!r}: the run's command port, an integer in "
                          f"[1, 65535] (its status line shows it)")
    return port


def send_command(message: dict[str, Any], *, port: int = DEFAULT_PORT,
                 timeout_s: float = 2.0, token: str | None = None,
                 token_env: str | None = TOKEN_ENV) -> dict[str, Any]:
    """Send one JSON message to a running ``rbfm-sdk run`` and return its answer.
    ``token`` (default: the ``token_env`` variable) is added as the message's ``token``, and
    ``timeout_s`` as its ``deadline_s``: the run answers within it (a text it cannot encode
    in time is refused, saying so)."""
    timeout_s = check_timeout(timeout_s)
    port = check_port(port)
    token = token or command_token(token_env)
    message = {**message, "deadline_s": timeout_s}
    if token is not None:
        message["token"] = token
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
            sock.sendall((json.dumps(message) + "\n").encode())
            with sock.makefile("rb") as f:
                line = f.readline(MAX_LINE_BYTES + 1)
    except TimeoutError as exc:
        raise RbfmError(f"127.0.0.1:{port} did not answer within {timeout_s:g} s") from exc
    except OSError as exc:
        raise RbfmError(f"no run is listening on 127.0.0.1:{port} ({exc}); start one with "
                        f"`rbfm-sdk run` (its status line shows the port)") from exc
    if not line:
        raise RbfmError(f"127.0.0.1:{port} closed the connection without an answer")
    try:
        answer = json.loads(line)
    except ValueError:
        answer = None
    if not isinstance(answer, dict):
        raise RbfmError(f"127.0.0.1:{port} answered {line[:80]!r}: not an rbfm-sdk run")
    return answer


def describe_answer(answer: dict[str, Any]) -> str:
    """One line for a person: ``accepted (seq 3): takes effect at tick 301 (6.02 s of run
    time)``, ``accepted (seq 3): queued (...)`` or ``refused: <why>``."""
    if not answer.get("ok"):
        return f"refused: {answer.get('error')}"
    seq = answer.get("seq")
    tick = answer.get("tick")
    if tick is None:
        return (f"accepted (seq {seq}): queued; the run's loop had not applied it when the "
                f"answer left (not ticking yet?)")
    t_s = answer.get("t_s")
    at = f" ({t_s:.2f} s of run time)" if isinstance(t_s, int | float) else ""
    return f"accepted (seq {seq}): takes effect at tick {tick}{at}"
