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

  The channel is hostile-input safe (``docs/hostile_input.md``): lines longer than
  :data:`MAX_LINE_BYTES` are answered with an error naming the limit and the connection is
  closed; at most :data:`MAX_CONNECTIONS` connections at a time (more get a refusal line and
  are closed); a connection that completes no line within ``idle_timeout_s`` is closed;
  non-UTF-8 bytes, JSON nested deeper than :data:`MAX_DEPTH`, integers of more than
  :data:`MAX_INT_DIGITS` digits, NaN/inf, duplicate or unknown keys and out-of-range values
  are answered with an error naming the field and the valid range, and counted; valid
  commands beyond :data:`MAX_RATE_HZ` a second are answered ``busy``. With a
  shared token (``token=``, or the :data:`TOKEN_ENV` environment variable, the pose
  stream's idea: same alphabet, constant-time compare) every message must carry
  ``"token": "..."``; a wrong or missing one is answered, counted and the connection closed.

* :class:`CommandState` is what the loop reads once per tick (``poll``): the current text,
  target and a sequence number that changes with every accepted command.
"""

from __future__ import annotations

import dataclasses
import hmac
import json
import math
import os
import queue
import re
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
MAX_LINE_BYTES = 4096  # a valid message is < 700 bytes
MAX_CONNECTIONS = 8  # simultaneous connections; more are refused
IDLE_TIMEOUT_S = 30.0  # a connection must complete a line within this
MAX_DEPTH = 4  # JSON nesting (a valid message has 2: an object holding a list)
MAX_INT_DIGITS = 20
MAX_RATE_HZ = 200.0  # accepted commands per second, all connections (a burst of as many)
TARGET_MAX_M = 100.0  # |x|, |y|, |z| of a target (m, world)
CMD_VEL_MAX = 5.0  # |vx|, |vy| (m/s), |wz| (rad/s)
TOKEN_ENV = "RBFM_COMMAND_TOKEN"  # the shared token of `rbfm-sdk run` and `rbfm-sdk send`
# the pose stream's token alphabet (rbfm_sdk.localization.protocol / servers)
_TOKEN_RE = re.compile(r"[A-Za-z0-9._~+/=-]{1,128}")
FIELDS = ("text", "target", "cmd_vel", "stop", "token")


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


def command_fields(cmd: Command, *, live: bool) -> dict[str, Any]:
    """``cmd`` as the ``applied`` entry of a ``command`` event (JSON): what it set, cleared or
    asked, and whether it came live (socket, replay) or from the script."""
    return {"live": live, "text": cmd.text,
            "target": None if cmd.target_w is None else list(cmd.target_w),
            "cmd_vel": None if cmd.cmd_vel is None else list(cmd.cmd_vel),
            "clear": list(cmd.clear), "stop": cmd.stop}


def command_from_fields(d: dict[str, Any]) -> Command:
    """The inverse of :func:`command_fields` (``rbfm-sdk replay``)."""
    target, vel = d.get("target"), d.get("cmd_vel")
    return Command(text=d.get("text"),
                   target_w=None if target is None else (target[0], target[1], target[2]),
                   cmd_vel=None if vel is None else (vel[0], vel[1], vel[2]),
                   clear=tuple(d.get("clear") or ()), stop=bool(d.get("stop", False)),
                   source="replay")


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
    if len(values) != 3 or not all(math.isfinite(v) and abs(v) <= CMD_VEL_MAX for v in values):
        raise ConfigError(f"cmd_vel {spec!r}: expected VX,VY,WZ (three finite numbers in "
                          f"[-{CMD_VEL_MAX:g}, {CMD_VEL_MAX:g}]: m/s, m/s, rad/s), e.g. 0.5,0,0")
    return values[0], values[1], values[2]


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
    its valid range. A ``token`` key is allowed (the server checks it) and ignored here."""
    if not isinstance(raw, dict) or not (set(raw) - {"token"}):
        raise ValueError(f"expected a JSON object with 'text', 'target', 'cmd_vel' or 'stop', "
                         f"got {_describe(raw)}")
    unknown = sorted(set(raw) - set(FIELDS))
    if unknown:
        names = ", ".join(repr(k)[:40] for k in unknown[:5])
        raise ValueError(f"unknown key(s) {names}; valid: {', '.join(FIELDS)}")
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


def command_token(token_env: str | None = TOKEN_ENV) -> str | None:
    """The shared token from ``token_env`` (``None`` when unset or empty), like the pose
    stream's ``StreamConfig.token``."""
    return (os.environ.get(token_env) or None) if token_env else None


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
        # the commands the latest poll applied, (live seq or 0, command), stop-only ones
        # included: the loop's ``command`` event lists them, so a replay can re-apply them
        self.polled: list[tuple[int, Command]] = []
        self._at_tick: list[tuple[int, Command]] = []  # inject(): (tick, command), by tick

    def push(self, command: Command) -> int:
        """Queue a command (any thread); returns the seq it will get."""
        with self._lock:
            self._next_live_seq += 1
            seq = self._next_live_seq
        self._live.put((seq, command))
        return seq

    def inject(self, tick: int, command: Command) -> None:
        """Queue ``command`` as a live one that the poll of tick ``tick`` applies (``rbfm-sdk
        replay``: a recorded live command re-applied at the tick it was applied at; commands
        injected for one tick keep their order)."""
        self._at_tick.append((tick, command))
        self._at_tick.sort(key=lambda e: e[0])

    def poll(self, now_s: float, tick: int) -> bool:
        """Apply due scheduled and queued commands; True if the command changed."""
        changed = False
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
        return changed

    def _apply(self, cmd: Command, tick: int, live_seq: int) -> bool:
        self.polled.append((live_seq, cmd))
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


@dataclass(frozen=True, kw_only=True)
class CommandStats:
    """What the channel saw. ``malformed`` counts every line answered ``ok: false`` (of
    them: ``too_long`` over :data:`MAX_LINE_BYTES`, ``unauthorized`` wrong/missing token,
    ``busy`` valid but over :data:`MAX_RATE_HZ`);
    ``refused`` connections over the cap, ``idle_closed`` connections closed for idling."""

    accepted: int
    malformed: int
    too_long: int
    unauthorized: int
    busy: int
    refused: int
    idle_closed: int
    connections: int


class _Handler(socketserver.BaseRequestHandler):
    server: _Server

    def handle(self) -> None:
        owner, sock = self.server.owner, self.request
        buf = b""
        deadline = time.monotonic() + owner.idle_timeout_s
        while True:
            nl = buf.find(b"\n")
            if nl > MAX_LINE_BYTES or (nl < 0 and len(buf) > MAX_LINE_BYTES):
                owner._count("malformed", "too_long")
                self._answer({"ok": False, "error": f"line: longer than {MAX_LINE_BYTES} "
                              f"bytes (the limit); closing"})
                self._drain()
                return
            if nl < 0:
                remaining = deadline - time.monotonic()
                try:
                    if remaining <= 0:
                        raise TimeoutError
                    sock.settimeout(remaining)
                    chunk = sock.recv(65536)
                except TimeoutError:
                    owner._count("idle_closed")
                    self._answer({"ok": False, "error": f"idle: no complete line in "
                                  f"{owner.idle_timeout_s:g} s; closing"})
                    return
                except OSError:
                    return
                if not chunk:
                    return
                buf += chunk
                continue
            line, buf = buf[:nl].rstrip(b"\r"), buf[nl + 1:]
            deadline = time.monotonic() + owner.idle_timeout_s
            if not line.strip():
                continue
            answer, close = owner._answer_line(line)
            if not self._answer(answer):
                return
            if close:
                self._drain()
                return

    def _drain(self, max_bytes: int = 1 << 20, timeout_s: float = 0.5) -> None:
        """End our side, then read what the client still sends (bounded) so closing does not
        reset the connection before the client has read the last answer."""
        sock = self.request
        try:
            sock.shutdown(socket.SHUT_WR)
            end = time.monotonic() + timeout_s
            while max_bytes > 0 and (left := end - time.monotonic()) > 0:
                sock.settimeout(left)
                chunk = sock.recv(65536)
                if not chunk:
                    return
                max_bytes -= len(chunk)
        except OSError:
            pass

    def _answer(self, answer: dict[str, Any]) -> bool:
        try:
            self.request.settimeout(self.server.owner.idle_timeout_s)
            self.request.sendall((json.dumps(answer) + "\n").encode())
        except OSError:  # the client went away or stopped reading
            return False
        return True


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 16
    owner: CommandServer

    def process_request(self, request: Any, client_address: Any) -> None:
        if not self.owner._admit(request):
            try:
                request.settimeout(0.5)
                request.sendall((json.dumps({"ok": False, "error": f"too many connections "
                                             f"(at most {self.owner.max_connections}); "
                                             f"try again later"}) + "\n").encode())
            except OSError:
                pass
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.owner._release(request)

    def handle_error(self, request: Any, client_address: Any) -> None:
        self.owner._count("handler_errors")  # never a traceback on the console


class CommandServer:
    """JSON-lines command channel on ``127.0.0.1:port`` (``port=0``: any free port).

    ``token``: the shared token every message must carry (``None``: read ``token_env``;
    neither set: no token, any local process may command the run)."""

    def __init__(self, state: CommandState, port: int = DEFAULT_PORT, *,
                 token: str | None = None, token_env: str | None = TOKEN_ENV,
                 max_connections: int = MAX_CONNECTIONS,
                 idle_timeout_s: float = IDLE_TIMEOUT_S) -> None:
        where = "token" if token else str(token_env)
        token = token or command_token(token_env)
        if token is not None and not _TOKEN_RE.fullmatch(token):
            raise ConfigError(f"command channel {where}: must match "
                              f"[A-Za-z0-9._~+/=-]{{1,128}}")
        if max_connections < 1 or not idle_timeout_s > 0:
            raise ConfigError("command channel: max_connections >= 1 and idle_timeout_s > 0")
        self.state = state
        self.token = token
        self.max_connections = max_connections
        self.idle_timeout_s = float(idle_timeout_s)
        self._lock = threading.Lock()
        self._counts = dict.fromkeys(("accepted", "malformed", "too_long", "unauthorized",
                                      "busy", "refused", "idle_closed", "connections",
                                      "handler_errors"), 0)
        self._allowance = MAX_RATE_HZ  # token bucket: a flood cannot swamp the loop's poll
        self._allowance_t = time.monotonic()
        self._active: set[socket.socket] = set()
        try:
            self._server = _Server(("127.0.0.1", port), _Handler)
        except OSError as exc:
            raise RbfmError(f"command channel: cannot listen on 127.0.0.1:{port}: {exc} "
                            f"(another run? pass --port 0 for any free port)") from exc
        self._server.owner = self
        self.port = int(self._server.server_address[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="rbfm-commands",
                                        daemon=True)

    @property
    def accepted(self) -> int:
        return self._counts["accepted"]

    @property
    def malformed(self) -> int:
        return self._counts["malformed"]

    def stats(self) -> CommandStats:
        with self._lock:
            c = dict(self._counts)
        return CommandStats(accepted=c["accepted"], malformed=c["malformed"],
                            too_long=c["too_long"], unauthorized=c["unauthorized"],
                            busy=c["busy"],
                            refused=c["refused"], idle_closed=c["idle_closed"],
                            connections=c["connections"])

    def _count(self, *keys: str) -> None:
        with self._lock:
            for key in keys:
                self._counts[key] += 1

    def _admit(self, request: socket.socket) -> bool:
        with self._lock:
            if len(self._active) >= self.max_connections:
                self._counts["refused"] += 1
                return False
            self._active.add(request)
            self._counts["connections"] += 1
            return True

    def _release(self, request: socket.socket) -> None:
        with self._lock:
            self._active.discard(request)

    def _answer_line(self, line: bytes) -> tuple[dict[str, Any], bool]:
        """``(answer, close the connection)`` for one received line; never raises."""
        try:
            raw = decode_line(line)
            if self.token is not None and isinstance(raw, dict):
                given = raw.get("token")
                if not isinstance(given, str) or not hmac.compare_digest(
                        given.encode("utf-8", "replace"), self.token.encode()):
                    self._count("malformed", "unauthorized")
                    return {"ok": False, "error": "'token': missing or wrong (this run "
                            f"requires the shared token: rbfm-sdk send --token or "
                            f"{TOKEN_ENV}); closing"}, True
            cmd = validate_message(raw)
        except ValueError as exc:
            self._count("malformed")
            return {"ok": False, "error": str(exc)}, False
        except Exception as exc:  # noqa: BLE001 - a bug here must not kill the channel
            self._count("malformed", "handler_errors")
            return {"ok": False, "error": f"internal error: {type(exc).__name__}"}, False
        with self._lock:
            now = time.monotonic()
            self._allowance = min(MAX_RATE_HZ, self._allowance
                                  + (now - self._allowance_t) * MAX_RATE_HZ)
            self._allowance_t = now
            busy = self._allowance < 1.0
            if busy:
                self._counts["malformed"] += 1
                self._counts["busy"] += 1
            else:
                self._allowance -= 1.0
                self._counts["accepted"] += 1
        if busy:
            return {"ok": False, "error": f"busy: more than {MAX_RATE_HZ:g} commands/s; "
                    f"slow down"}, False
        return {"ok": True, "seq": self.state.push(cmd)}, False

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
        with self._lock:
            active = list(self._active)
        for conn in active:  # open connections end too
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass


def send_command(message: dict[str, Any], *, port: int = DEFAULT_PORT,
                 timeout_s: float = 2.0, token: str | None = None,
                 token_env: str | None = TOKEN_ENV) -> dict[str, Any]:
    """Send one JSON message to a running ``rbfm-sdk run`` and return its answer.
    ``token`` (default: the ``token_env`` variable) is added as the message's ``token``."""
    token = token or command_token(token_env)
    if token is not None:
        message = {**message, "token": token}
    try:
        with socket.create_connection(("127.0.0.1", port), timeout=timeout_s) as sock:
            sock.sendall((json.dumps(message) + "\n").encode())
            with sock.makefile("rb") as f:
                line = f.readline(MAX_LINE_BYTES + 1)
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
