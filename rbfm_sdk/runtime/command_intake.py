"""What the command channel does with one received line: token, validation, rate limit,
the text's embedding, the queue into the loop and the answer naming the tick.

:class:`CommandIntake` is the channel without its sockets (:mod:`command_server` owns
those): :meth:`CommandIntake.answer` takes a line and returns the answer and whether to
close the connection; it never raises. Every line is counted in :attr:`CommandIntake.counts`.

A text command enters the loop's :class:`~rbfm_sdk.runtime.command_state.CommandState`
only with its embedding (:class:`~rbfm_sdk.runtime.command_text.TextService`), computed
here, on the connection's thread, within the sender's ``deadline_s``: meanwhile the planner
goes on planning the current command. A text that cannot be encoded in time is refused
with the reason. An accepted command is answered once the loop has applied it, naming the
tick (the plan request of the new command is posted there); a loop that is not ticking
gets the answer at once, without a tick. A ``stop`` never waits for the encoder.
"""

from __future__ import annotations

import dataclasses
import threading
import time
from typing import Any

from rbfm_sdk.runtime.command_model import Command
from rbfm_sdk.runtime.command_state import CommandState
from rbfm_sdk.runtime.command_text import TextRefused, TextService
from rbfm_sdk.runtime.command_wire import (
    TOKEN_ENV,
    accepted,
    decode_line,
    message_deadline_s,
    refused,
    validate_message,
)
from rbfm_sdk.shared_token import same_token

MAX_RATE_HZ = 200.0  # accepted commands per second, all connections (a burst of as many)
APPLY_WAIT_S = 0.5  # the longest an answer waits for the loop to apply its command
ANSWER_MARGIN_S = 0.3  # kept of the sender's deadline for the answer's way back (a busy
# machine took the answer 0.15-0.2 s to reach a sender at normal priority)
COUNTS = ("accepted", "malformed", "too_long", "unauthorized", "busy", "blank",
          "text_refused", "refused", "reserved", "idle_closed", "line_timeouts",
          "connections", "handler_errors")


class CommandIntake:
    """See the module docstring. ``texts``: the run's text service (``None``: texts are
    queued bare and the planner's worker encodes them). ``dt_s``: the loop's tick, for the
    answer's ``t_s``."""

    def __init__(self, state: CommandState, *, token: str | None,
                 texts: TextService | None = None, dt_s: float | None = None) -> None:
        self.state = state
        self.token = token
        self.texts = texts
        self.dt_s = dt_s
        self._lock = threading.Lock()
        self.counts = dict.fromkeys(COUNTS, 0)
        self._allowance = MAX_RATE_HZ  # token bucket: a flood cannot swamp the loop's poll
        self._allowance_t = time.monotonic()

    def snapshot(self) -> dict[str, int]:
        """A copy of :attr:`counts`, taken under the lock."""
        with self._lock:
            return dict(self.counts)

    def count(self, *keys: str) -> None:
        with self._lock:
            for key in keys:
                self.counts[key] += 1

    def answer(self, line: bytes, *, stop_only: bool = False) -> tuple[dict[str, Any], bool]:
        """``(answer, close the connection)`` for one received line. ``stop_only``: the
        reserved slot, which takes a stop and nothing else."""
        t0 = time.monotonic()
        try:
            raw = decode_line(line)
            if self.token is not None and isinstance(raw, dict) and not same_token(
                    raw.get("token"), self.token):
                self.count("malformed", "unauthorized")
                return refused("'token': missing or wrong (this run requires the shared "
                               f"token: rbfm-sdk send --token or {TOKEN_ENV}); closing"), True
            cmd = validate_message(raw)
            deadline_s = message_deadline_s(raw)
        except ValueError as exc:
            self.count("malformed", *(("blank",) if str(exc).startswith("blank") else ()))
            return refused(str(exc)), stop_only
        except Exception as exc:  # noqa: BLE001 - a bug here must not kill the channel
            self.count("malformed", "handler_errors")
            return refused(f"internal error: {type(exc).__name__}"), stop_only
        if stop_only and not cmd.stop:
            self.count("refused")
            return refused("too many connections: every command slot is in use; this "
                           "reserved slot takes only {\"stop\": true}; closing"), True
        if not cmd.stop and not self._take_allowance():  # a stop is never "busy"
            self.count("malformed", "busy")
            return refused(f"busy: more than {MAX_RATE_HZ:g} commands/s; slow down"), False
        end = t0 + deadline_s - ANSWER_MARGIN_S
        if cmd.stop:  # a stop never waits for the encoder: its text, if any, is dropped
            cmd = dataclasses.replace(cmd, text=None)
        elif cmd.text is not None and self.texts is not None:
            try:
                cmd = dataclasses.replace(cmd, text_emb=self.texts.encode(
                    cmd.text, end - time.monotonic()))
            except TextRefused as exc:
                self.count("text_refused")
                return refused(f"refused {cmd.text!r}: {exc}"), stop_only
        self.count("accepted")
        return self._queue(cmd, end), stop_only

    def _queue(self, cmd: Command, end_s: float) -> dict[str, Any]:
        seq = self.state.push(cmd)
        applied = None
        if self.state.ticking:
            applied = self.state.wait_applied(
                seq, min(APPLY_WAIT_S, max(0.0, end_s - time.monotonic())))
        return accepted(seq, applied, self.dt_s)

    def _take_allowance(self) -> bool:
        with self._lock:
            now = time.monotonic()
            self._allowance = min(MAX_RATE_HZ, self._allowance
                                  + (now - self._allowance_t) * MAX_RATE_HZ)
            self._allowance_t = now
            if self._allowance < 1.0:
                return False
            self._allowance -= 1.0
            return True
