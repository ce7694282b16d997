"""The command channel's wire format: one JSON object per line in, one JSON line out.

:func:`decode_line` turns received bytes into a JSON value without ever raising anything
but :class:`ValueError` (no RecursionError, OverflowError or UnicodeDecodeError on hostile
input); :func:`validate_message` turns the value into a
:class:`~rbfm_sdk.runtime.command_model.Command`, naming the field and its valid range on
error. :func:`accepted` and :func:`refused` are the two shapes of an answer.
"""

from __future__ import annotations

import json
import math
import os
import time
from typing import Any

from rbfm_sdk.runtime.command_model import CMD_VEL_MAX, MAX_TEXT_LEN, TARGET_MAX_M, Command

DEFAULT_PORT = 47811
MAX_LINE_BYTES = 4096  # a valid message is < 700 bytes
MAX_DEPTH = 4  # JSON nesting (a valid message has 2: an object holding a list)
MAX_INT_DIGITS = 20
DEADLINE_MAX_S = 60.0  # the longest a sender may say it waits for its answer
DEFAULT_DEADLINE_S = 2.0  # what the channel assumes of a sender that does not say
TOKEN_ENV = "RBFM_COMMAND_TOKEN"  # the shared token of `rbfm-sdk run` and `rbfm-sdk send`
FIELDS = ("text", "target", "cmd_vel", "stop", "deadline_s", "token")


def accepted(seq: int, applied: tuple[int, int] | None, dt_s: float | None) -> dict[str, Any]:
    """The answer to an accepted command: its live ``seq`` and, once the loop has applied
    it, ``tick`` (it takes effect there: the plan request of the new command is posted at
    that tick), ``cmd_seq`` (the command's number in the run's telemetry) and ``t_s`` (the
    run time of that tick)."""
    out: dict[str, Any] = {"ok": True, "seq": seq}
    if applied is not None:
        out["tick"], out["cmd_seq"] = applied
        if dt_s is not None:
            out["t_s"] = round(applied[0] * dt_s, 4)
    return out


def refused(error: str) -> dict[str, Any]:
    return {"ok": False, "error": error}


def command_token(token_env: str | None = TOKEN_ENV) -> str | None:
    """The shared token from ``token_env`` (``None`` when unset or empty), like the pose
    stream's ``StreamConfig.token``."""
    return (os.environ.get(token_env) or None) if token_env else None


class _BigInt:
    """A JSON integer of more than :data:`MAX_INT_DIGITS` digits, kept unconverted (Python
    refuses > 4300 digits, and a float of it overflows) so the validator can name its field."""

    def __init__(self, digits: str) -> None:
        self.n_digits = len(digits.lstrip("-"))

    def __repr__(self) -> str:
        return f"<{self.n_digits}-digit integer>"


def _parse_int(digits: str) -> int | _BigInt:
    return _BigInt(digits) if len(digits.lstrip("-")) > MAX_INT_DIGITS else int(digits)


def _no_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for key, value in pairs:
        if key in out:
            raise ValueError(f"{key!r}: given twice")
        out[key] = value
    return out


def _nesting(text: str) -> int:
    """The deepest ``[``/``{`` nesting of JSON ``text`` (brackets inside strings skipped)."""
    depth = peak = 0
    in_string = escaped = False
    for ch in text:
        if in_string:
            if escaped:
                escaped = False
            elif ch == "\\":
                escaped = True
            elif ch == '"':
                in_string = False
        elif ch == '"':
            in_string = True
        elif ch in "[{":
            depth += 1
            peak = max(peak, depth)
            if peak > MAX_DEPTH:
                return peak
        elif ch in "]}":
            depth -= 1
    return peak


def decode_line(line: bytes) -> Any:
    """One received line → its JSON value; :class:`ValueError` names what is wrong (never
    RecursionError, OverflowError or UnicodeDecodeError). NaN/Infinity literals decode to
    floats and are refused, naming their field, by :func:`validate_message`."""
    if len(line) > MAX_LINE_BYTES:
        raise ValueError(f"line: {len(line)} bytes, at most {MAX_LINE_BYTES}")
    if not line.strip():
        raise ValueError("blank line: send one JSON object per line")
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError as exc:
        raise ValueError(f"line: not UTF-8 (byte {exc.start}); send one JSON object per "
                         f"line") from None
    if _nesting(text) > MAX_DEPTH:
        raise ValueError(f"line: JSON nested deeper than {MAX_DEPTH} levels")
    try:
        return json.loads(text, parse_int=_parse_int, object_pairs_hook=_no_duplicates)
    except RecursionError:  # unreachable after _nesting; kept as a last guard
        raise ValueError(f"line: JSON nested deeper than {MAX_DEPTH} levels") from None
    except json.JSONDecodeError as exc:
        raise ValueError(f"line: not JSON: {exc}") from None


def validate_message(raw: Any) -> Command:
    """A decoded JSON message → :class:`Command`; :class:`ValueError` names the field and
    its valid range. ``token`` and ``deadline_s`` are allowed (the channel reads them:
    :func:`message_deadline_s`) and not part of the command."""
    if not isinstance(raw, dict) or not (set(raw) - {"token", "deadline_s"}):
        raise ValueError(f"expected a JSON object with 'text', 'target', 'cmd_vel' or 'stop', "
                         f"got {_describe(raw)}")
    unknown = sorted(set(raw) - set(FIELDS))
    if unknown:
        names = ", ".join(repr(k)[:40] for k in unknown[:5])
        raise ValueError(f"unknown key(s) {names}; valid: {', '.join(FIELDS)}")
    message_deadline_s(raw)
    clear: list[str] = []
    text = raw.get("text")
    if "text" in raw and text is None:
        clear.append("text")
    elif text is not None and (not isinstance(text, str) or not text.strip()
                               or len(text) > MAX_TEXT_LEN
                               or not text.isprintable()):
        raise ValueError(f"'text' must be a non-empty string of at most {MAX_TEXT_LEN} "
                         f"printable chars (no control characters or lone surrogates), got "
                         f"{_describe(text)}")
    target = raw.get("target")
    target_w = None
    if "target" in raw and target is None:
        clear.append("target")
    elif target is not None:
        target_w = _three("target", target, "[x, y, z]", TARGET_MAX_M, "m, world")
    vel = raw.get("cmd_vel")
    cmd_vel = None
    if vel is not None:
        cmd_vel = _three("cmd_vel", vel, "[vx, vy, wz]", CMD_VEL_MAX,
                         "m/s, m/s, rad/s, heading frame")
    stop = raw.get("stop", False)
    if not isinstance(stop, bool):
        raise ValueError(f"'stop' must be true or false, got {_describe(stop)}")
    return Command(text=text.strip() if isinstance(text, str) else None, target_w=target_w,
                   cmd_vel=cmd_vel, clear=tuple(clear), stop=stop, received_s=time.monotonic(),
                   source="socket")


def message_deadline_s(raw: dict[str, Any]) -> float:
    """How long the sender waits for the answer (``deadline_s``; default
    :data:`DEFAULT_DEADLINE_S`); :class:`ValueError` outside ``(0, DEADLINE_MAX_S]``."""
    d = raw.get("deadline_s", DEFAULT_DEADLINE_S)
    if (isinstance(d, bool) or not isinstance(d, int | float) or not math.isfinite(float(d))
            or not 0 < float(d) <= DEADLINE_MAX_S):
        raise ValueError(f"'deadline_s' = {_describe(d)}: the seconds the sender waits for "
                         f"its answer, a number in (0, {DEADLINE_MAX_S:g}]")
    return float(d)


def _describe(v: Any) -> str:
    if isinstance(v, _BigInt):
        return repr(v)
    if isinstance(v, str):
        return f"a string of {len(v)} chars" if len(v) > 40 else repr(v)
    if isinstance(v, dict | list):
        return f"a JSON {'object' if isinstance(v, dict) else 'array'} of {len(v)}"
    return "null" if v is None else repr(v)[:40]


def _three(name: str, v: Any, shape: str, limit: float,
           unit: str) -> tuple[float, float, float]:
    valid = f"three finite numbers in [-{limit:g}, {limit:g}] ({unit})"
    if not isinstance(v, list) or len(v) != 3:
        raise ValueError(f"'{name}' must be {shape}: {valid}, got {_describe(v)}")
    out = []
    for i, x in enumerate(v):
        if isinstance(x, bool) or not isinstance(x, int | float):
            raise ValueError(f"'{name}'[{i}] = {_describe(x)}: {name} must be {shape}, "
                             f"{valid}")
        f = float(x)  # |int| < 10**20 here: never overflows
        if not math.isfinite(f) or abs(f) > limit:
            what = "not finite" if not math.isfinite(f) else "out of range"
            raise ValueError(f"'{name}'[{i}] = {f!r}: {what}; {name} must be {shape}, {valid}")
        out.append(f)
    return out[0], out[1], out[2]
