"""The current command as the loop sees it: :class:`CommandState`, fed by a schedule
(``--script``), a live queue (the command channel) and injected commands (``replay``).

The loop reads it once per tick (:meth:`CommandState.poll`). A text enters it only with its
embedding where the state was given an ``encode`` (the runtime's text service): scripted,
initial and injected texts are encoded when they are given, before the robot engages, and
live ones by the command channel before they are queued. So every plan request of a text
carries its embedding and the planner never waits on an encoder.
"""

from __future__ import annotations

import dataclasses
import queue
import threading
import time
from collections import OrderedDict
from collections.abc import Callable

import numpy as np

from rbfm_sdk.runtime.command_model import Command

Encode = Callable[[str], np.ndarray]
_DONE_KEPT = 256  # applied live commands remembered for wait_applied()
TICKING_S = 0.25  # polled this recently: a loop is ticking (see CommandState.ticking)


class CommandState:
    """See the module docstring. ``encode(text)``: the embedding of a text, called for the
    initial ``text``, every scheduled text and every injected one (never on the loop's
    path); without it texts travel to the planner bare and its worker encodes them."""

    def __init__(self, text: str | None = None, target_w=None,
                 schedule: list[tuple[float, Command]] | None = None,
                 cmd_vel=(0.0, 0.0, 0.0), *, encode: Encode | None = None) -> None:
        self._encode = encode
        self.text = text
        self.text_emb = self._embedding(text)
        self.target_w = None if target_w is None else np.asarray(target_w, dtype=np.float64)
        self.cmd_vel = np.asarray(cmd_vel, dtype=np.float64)
        self.seq = 0
        self.stop_requested = False
        self.last_received_s = 0.0
        self._schedule = [(t, self._encoded(c)) for t, c in schedule or []]
        self._live: queue.SimpleQueue[tuple[int, Command]] = queue.SimpleQueue()
        self._next_live_seq = 0
        self._lock = threading.Lock()
        self._done = threading.Condition(self._lock)
        self._applied_live: OrderedDict[int, tuple[int, int]] = OrderedDict()
        # (live seq or 0 for the schedule, command seq, tick applied, received monotonic)
        self.applied: list[tuple[int, int, int, float]] = []
        # the commands the latest poll applied, (live seq or 0, command), stop-only ones
        # included: the loop's ``command`` event lists them, so a replay can re-apply them
        self.polled: list[tuple[int, Command]] = []
        self._at_tick: list[tuple[int, Command]] = []  # inject(): (tick, command), by tick
        self._polled_at = -1e9  # time.monotonic() of the latest poll

    def embedding_for(self, text: str | None) -> np.ndarray | None:
        """The embedding of ``text`` if it is the current text and has one (what the
        replanner puts into a plan request)."""
        return self.text_emb if text is not None and text == self.text else None

    @property
    def ticking(self) -> bool:
        """Whether a loop polled this state in the last :data:`TICKING_S` (so a queued
        command is applied within a tick or so)."""
        return time.monotonic() - self._polled_at < TICKING_S

    def push(self, command: Command) -> int:
        """Queue a command (any thread); returns the live seq it gets (see
        :meth:`wait_applied`)."""
        with self._lock:
            self._next_live_seq += 1
            seq = self._next_live_seq
        self._live.put((seq, command))
        return seq

    def wait_applied(self, live_seq: int, timeout_s: float) -> tuple[int, int] | None:
        """``(tick, command seq)`` at which the loop applied live command ``live_seq``,
        waiting up to ``timeout_s``; ``None`` if it has not applied it by then."""
        deadline = time.monotonic() + timeout_s
        with self._done:
            while live_seq not in self._applied_live:
                left = deadline - time.monotonic()
                if left <= 0 or not self._done.wait(left):
                    return self._applied_live.pop(live_seq, None)
            return self._applied_live.pop(live_seq)

    def inject(self, tick: int, command: Command) -> None:
        """Queue ``command`` as a live one that the poll of tick ``tick`` applies (``rbfm-sdk
        replay``: a recorded live command re-applied at the tick it was applied at; commands
        injected for one tick keep their order). Its text is encoded now."""
        self._at_tick.append((tick, self._encoded(command)))
        self._at_tick.sort(key=lambda e: e[0])

    def poll(self, now_s: float, tick: int) -> bool:
        """Apply due scheduled and queued commands; True if the command changed."""
        changed = False
        self._polled_at = time.monotonic()
        if self.polled:
            self.polled = []
        while self._schedule and self._schedule[0][0] <= now_s:
            _, cmd = self._schedule.pop(0)
            changed |= self._apply(dataclasses.replace(cmd, received_s=time.monotonic()), tick, 0)
        while self._at_tick and self._at_tick[0][0] <= tick:
            self.push(dataclasses.replace(self._at_tick.pop(0)[1], received_s=time.monotonic()))
        while not self._live.empty():  # cheap check first: nothing queued on most ticks
            try:
                live_seq, cmd = self._live.get_nowait()
            except queue.Empty:
                break
            changed |= self._apply(cmd, tick, live_seq)
            with self._done:
                self._applied_live[live_seq] = (tick, self.seq)
                while len(self._applied_live) > _DONE_KEPT:
                    self._applied_live.popitem(last=False)
                self._done.notify_all()
        return changed

    def _apply(self, cmd: Command, tick: int, live_seq: int) -> bool:
        self.polled.append((live_seq, cmd))
        if cmd.stop:
            self.stop_requested = True
        if cmd.text is not None:
            self.text, self.text_emb = cmd.text, cmd.text_emb
        if cmd.target_w is not None:
            self.target_w = np.asarray(cmd.target_w, dtype=np.float64)
        if cmd.cmd_vel is not None:
            self.cmd_vel = np.asarray(cmd.cmd_vel, dtype=np.float64)
        if "text" in cmd.clear:
            self.text = self.text_emb = None
        if "target" in cmd.clear:
            self.target_w = None
        if not cmd.changes:
            return False
        self.seq += 1
        self.last_received_s = cmd.received_s
        self.applied.append((live_seq, self.seq, tick, cmd.received_s))
        return True

    def _embedding(self, text: str | None) -> np.ndarray | None:
        return None if text is None or self._encode is None else self._encode(text)

    def _encoded(self, cmd: Command) -> Command:
        if cmd.text is None or cmd.text_emb is not None or self._encode is None:
            return cmd
        return dataclasses.replace(cmd, text_emb=self._encode(cmd.text))
