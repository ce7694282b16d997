"""Commands for the planner: a timed schedule from the command line and a live channel.

* :func:`parse_script` turns ``"0:walk forward;5:turn left"`` into a schedule (seconds of
  run time → command); an entry ``T:cmd_vel=VX,VY,WZ`` sets the velocity command of a
  velocity policy (``rbfm-sdk run --policy``).
* :class:`CommandServer` listens on a loopback TCP socket for JSON lines and answers each
  with one JSON line::

      {"text": "wave right hand"}        -> {"ok": true, "seq": 3}
      {"target": [1.0, 0.5, 0.8]}        -> {"ok": true, "seq": 4}
      {"cmd_vel": [0.5, 0.0, 0.0]}       -> {"ok": true, "seq": 5}  (m/s, m/s, rad/s)
      {"target": null} / {"text": null}  -> clears it
      {"stop": true}                     -> asks the run to stop
      anything else                      -> {"ok": false, "error": "..."} (counted)

* :class:`CommandState` is what the loop reads once per tick (``poll``): the current text,
  target and a sequence number that changes with every accepted command.
"""

from __future__ import annotations

import dataclasses
import json
import math
import queue
import socket
import socketserver
import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from rbfm_sdk.errors import ConfigError, RbfmError

DEFAULT_PORT = 47811
MAX_TEXT_LEN = 500


@dataclass(frozen=True, kw_only=True)
class Command:
    """One accepted command. ``None`` fields leave that part unchanged unless ``clear``
    names it."""

    text: str | None = None
    target_w: tuple[float, float, float] | None = None
    cmd_vel: tuple[float, float, float] | None = None  # [vx, vy, wz] heading frame
    clear: tuple[str, ...] = ()
    stop: bool = False
    received_s: float = 0.0  # time.monotonic() on arrival
    source: str = "cli"


def parse_script(script: str) -> list[tuple[float, Command]]:
    """``"T:text;T:cmd_vel=VX,VY,WZ"`` → sorted ``[(t_s, Command)]``; errors name the bad
    entry."""
    out = []
    for i, entry in enumerate(p.strip() for p in script.split(";")):
        if not entry:
            continue
        t, sep, text = entry.partition(":")
        try:
            t_s = float(t)
        except ValueError:
            t_s = math.nan
        if not sep or not text.strip() or not math.isfinite(t_s) or t_s < 0:
            raise ConfigError(f"--script entry {i} {entry!r}: expected 'SECONDS:text' or "
                              f"'SECONDS:cmd_vel=VX,VY,WZ' with SECONDS >= 0, e.g. "
                              f"'0:walk forward;5:turn left'")
        text = text.strip()
        if text.startswith("cmd_vel="):
            try:
                vel = parse_cmd_vel(text.removeprefix("cmd_vel="))
            except ConfigError as exc:
                raise ConfigError(f"--script entry {i} {entry!r}: {exc}") from None
            out.append((t_s, Command(cmd_vel=vel)))
        else:
            out.append((t_s, Command(text=text)))
    return sorted(out, key=lambda e: e[0])


def parse_cmd_vel(spec: str) -> tuple[float, float, float]:
    """``"VX,VY,WZ"`` (m/s, m/s, rad/s, heading frame) → a tuple of three finite floats."""
    try:
        values = tuple(float(v) for v in spec.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) for v in values):
        raise ConfigError(f"cmd_vel {spec!r}: expected VX,VY,WZ (three finite numbers: m/s, "
                          f"m/s, rad/s), e.g. 0.5,0,0")
    return values[0], values[1], values[2]


def validate_message(raw: Any) -> Command:
    """A decoded JSON message → :class:`Command`; :class:`ValueError` says what is wrong."""
    if not isinstance(raw, dict) or not raw:
        raise ValueError("expected a JSON object with 'text', 'target', 'cmd_vel' or 'stop'")
    unknown = sorted(set(raw) - {"text", "target", "cmd_vel", "stop"})
    if unknown:
        raise ValueError(f"unknown key(s) {', '.join(unknown)}; valid: text, target, cmd_vel, "
                         f"stop")
    clear: list[str] = []
    text = raw.get("text")
    if "text" in raw and text is None:
        clear.append("text")
    elif text is not None and (not isinstance(text, str) or not text.strip()
                               or len(text) > MAX_TEXT_LEN):
        raise ValueError(f"'text' must be a non-empty string of at most {MAX_TEXT_LEN} chars")
    target = raw.get("target")
    target_w = None
    if "target" in raw and target is None:
        clear.append("target")
    elif target is not None:
        if not _three_finite(target):
            raise ValueError("'target' must be [x, y, z]: three finite numbers (m, world)")
        target_w = (float(target[0]), float(target[1]), float(target[2]))
    vel = raw.get("cmd_vel")
    cmd_vel = None
    if vel is not None:
        if not _three_finite(vel):
            raise ValueError("'cmd_vel' must be [vx, vy, wz]: three finite numbers (m/s, m/s, "
                             "rad/s, heading frame)")
        cmd_vel = (float(vel[0]), float(vel[1]), float(vel[2]))
    stop = raw.get("stop", False)
    if not isinstance(stop, bool):
        raise ValueError("'stop' must be true or false")
    return Command(text=text.strip() if isinstance(text, str) else None, target_w=target_w,
                   cmd_vel=cmd_vel, clear=tuple(clear), stop=stop, received_s=time.monotonic(),
                   source="socket")


def _three_finite(v: Any) -> bool:
    return (isinstance(v, list) and len(v) == 3
            and all(isinstance(x, int | float) and not isinstance(x, bool) and math.isfinite(x)
                    for x in v))


class CommandState:
    """The current command as the loop sees it; fed by a schedule and a live queue."""

    def __init__(self, text: str | None = None, target_w=None,
                 schedule: list[tuple[float, Command]] | None = None,
                 cmd_vel=(0.0, 0.0, 0.0)) -> None:
        self.text = text
        self.target_w = None if target_w is None else np.asarray(target_w, dtype=np.float64)
        self.cmd_vel = np.asarray(cmd_vel, dtype=np.float64)
        self.seq = 0
        self.stop_requested = False
        self.last_received_s = 0.0
        self._schedule = list(schedule or [])
        self._live: queue.SimpleQueue[tuple[int, Command]] = queue.SimpleQueue()
        self._next_live_seq = 0
        self._lock = threading.Lock()
        # (live seq or 0 for the schedule, command seq, tick applied, received monotonic)
        self.applied: list[tuple[int, int, int, float]] = []

    def push(self, command: Command) -> int:
        """Queue a command (any thread); returns the seq it will get."""
        with self._lock:
            self._next_live_seq += 1
            seq = self._next_live_seq
        self._live.put((seq, command))
        return seq

    def poll(self, now_s: float, tick: int) -> bool:
        """Apply due scheduled and queued commands; True if the command changed."""
        changed = False
        while self._schedule and self._schedule[0][0] <= now_s:
            _, cmd = self._schedule.pop(0)
            changed |= self._apply(dataclasses.replace(cmd, received_s=time.monotonic()), tick, 0)
        while not self._live.empty():  # cheap check first: nothing queued on most ticks
            try:
                live_seq, cmd = self._live.get_nowait()
            except queue.Empty:
                break
            changed |= self._apply(cmd, tick, live_seq)
        return changed

    def _apply(self, cmd: Command, tick: int, live_seq: int) -> bool:
        if cmd.stop:
            self.stop_requested = True
        if cmd.text is not None:
            self.text = cmd.text
        if cmd.target_w is not None:
            self.target_w = np.asarray(cmd.target_w, dtype=np.float64)
        if cmd.cmd_vel is not None:
            self.cmd_vel = np.asarray(cmd.cmd_vel, dtype=np.float64)
        if "text" in cmd.clear:
            self.text = None
        if "target" in cmd.clear:
            self.target_w = None
        if cmd.text is None and cmd.target_w is None and cmd.cmd_vel is None and not cmd.clear:
            return False
        self.seq += 1
        self.last_received_s = cmd.received_s
        self.applied.append((live_seq, self.seq, tick, cmd.received_s))
        return True


class _Handler(socketserver.StreamRequestHandler):
    server: _Server

    def handle(self) -> None:
        for line in self.rfile:
            if not line.strip():
                continue
            try:
                cmd = validate_message(json.loads(line))
            except (ValueError, UnicodeDecodeError) as exc:
                self.server.owner.malformed += 1
                answer: dict[str, Any] = {"ok": False, "error": str(exc)}
            else:
                self.server.owner.accepted += 1
                answer = {"ok": True, "seq": self.server.owner.state.push(cmd)}
            self.wfile.write((json.dumps(answer) + "\n").encode())
            self.wfile.flush()


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    owner: CommandServer


class CommandServer:
    """JSON-lines command channel on ``127.0.0.1:port`` (``port=0``: any free port)."""

    def __init__(self, state: CommandState, port: int = DEFAULT_PORT) -> None:
        self.state = state
        self.accepted = 0
        self.malformed = 0
        try:
            self._server = _Server(("127.0.0.1", port), _Handler)
        except OSError as exc:
            raise RbfmError(f"command channel: cannot listen on 127.0.0.1:{port}: {exc} "
                            f"(another run? pass --port 0 for any free port)") from exc
        self._server.owner = self
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="rbfm-commands",
                                        daemon=True)

    def __enter__(self) -> CommandServer:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        if self._thread.is_alive():
            self._server.shutdown()
        self._server.server_close()


def send_command(message: dict[str, Any], *, port: int = DEFAULT_PORT,
                 timeout_s: float = 2.0) -> dict[str, Any]:
    """Send one JSON message to a running ``rbfm-sdk run`` and return its answer."""
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
            sock.sendall((json.dumps(message) + "\n").encode())
            with sock.makefile("rb") as f:
                line = f.readline()
    except OSError as exc:
        raise RbfmError(f"no run is listening on 127.0.0.1:{port} ({exc}); start one with "
                        f"`rbfm-sdk run` (its status line shows the port)") from exc
    if not line:
        raise RbfmError(f"127.0.0.1:{port} closed the connection without an answer")
    return json.loads(line)
