"""The live command channel: JSON lines on a loopback TCP socket (:class:`CommandServer`).

Each connection gets a thread. What a line means is :mod:`command_intake`'s job; this
module owns the sockets, the slots and the deadlines, so that no client can hold the
channel (``docs/hostile_input.md``):

* at most ``max_connections`` connections are served at a time, plus one **reserved
  slot** that takes a single ``{"stop": true}`` line within
  :data:`RESERVED_LINE_TIMEOUT_S` and is then closed: a stop gets through while every
  other slot is held. A connection beyond both is refused with a line and closed;
* a connection is closed when it has had no *accepted* command for ``idle_timeout_s``
  (blank, malformed or refused lines do not count), and when a line it began is not
  complete within ``line_timeout_s`` (trickling bytes does not keep it open);
* a line longer than :data:`~rbfm_sdk.runtime.command_wire.MAX_LINE_BYTES` is answered with
  the limit and the connection closed; every other line, blank ones included, gets one
  answer line and is counted (:meth:`CommandServer.stats`).
"""

from __future__ import annotations

import json
import socket
import socketserver
import threading
import time
from dataclasses import dataclass
from typing import Any

from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.runtime.command_intake import CommandIntake
from rbfm_sdk.runtime.command_state import CommandState
from rbfm_sdk.runtime.command_text import TextService
from rbfm_sdk.runtime.command_wire import DEFAULT_PORT, MAX_LINE_BYTES, TOKEN_ENV, command_token
from rbfm_sdk.shared_token import TOKEN_RULE, is_token

MAX_CONNECTIONS = 8  # simultaneous connections served; one more is reserved for a stop
IDLE_TIMEOUT_S = 30.0  # a connection must have a command accepted within this
LINE_TIMEOUT_S = 5.0  # a line begun must be complete within this
RESERVED_LINE_TIMEOUT_S = 2.0  # the reserved slot's one line must come within this


@dataclass(frozen=True, kw_only=True)
class CommandStats:
    """What the channel saw. ``malformed`` counts every line answered ``ok: false`` for what
    it holds (of them: ``too_long`` over the line limit, ``unauthorized`` wrong or missing
    token, ``busy`` valid but over the rate limit, ``blank`` empty lines); ``text_refused``
    valid texts the encoder could not encode in time; ``refused`` connections over the cap
    (and non-stop lines on the reserved slot), ``reserved`` connections the reserved slot
    took, ``idle_closed`` / ``line_timeouts`` connections closed by the deadlines."""

    accepted: int
    malformed: int
    too_long: int
    unauthorized: int
    busy: int
    refused: int
    idle_closed: int
    connections: int
    blank: int = 0
    text_refused: int = 0
    reserved: int = 0
    line_timeouts: int = 0


class _Handler(socketserver.BaseRequestHandler):
    server: _Server

    def handle(self) -> None:
        owner = self.server.owner
        reserved = owner.is_reserved(self.request)
        idle_s = owner.reserved_timeout_s if reserved else owner.idle_timeout_s
        idle_end = time.monotonic() + idle_s
        line_end: float | None = None  # the deadline of the line begun in buf
        buf = b""
        while True:
            nl = buf.find(b"\n")
            if nl > MAX_LINE_BYTES or (nl < 0 and len(buf) > MAX_LINE_BYTES):
                owner.intake.count("malformed", "too_long")
                self._send({"ok": False, "error": f"line: longer than {MAX_LINE_BYTES} "
                            f"bytes (the limit); closing"}, idle_end)
                self._drain()
                return
            if nl < 0:
                if buf and line_end is None:
                    line_end = time.monotonic() + owner.line_timeout_s
                chunk = self._recv(idle_end if line_end is None else min(idle_end, line_end))
                if chunk is None:  # a deadline passed
                    if line_end is not None and line_end < idle_end:
                        owner.intake.count("line_timeouts")
                        why = f"line: not complete within {owner.line_timeout_s:g} s"
                    else:
                        owner.intake.count("idle_closed")
                        why = (f"idle: no command accepted in {idle_s:g} s (blank lines do "
                               f"not count)")
                    self._send({"ok": False, "error": f"{why}; closing"}, time.monotonic() + 0.5)
                    return
                if not chunk:
                    return
                buf += chunk
                continue
            line, buf = buf[:nl].rstrip(b"\r"), buf[nl + 1:]
            line_end = None
            answer, close = owner.intake.answer(line, stop_only=reserved)
            if answer["ok"] and not reserved:
                idle_end = time.monotonic() + idle_s
            if not self._send(answer, max(idle_end, time.monotonic() + 0.5)):
                return
            if close or reserved:
                self._drain()
                return

    def _recv(self, end_s: float) -> bytes | None:
        """Bytes received before ``end_s`` (``b""``: closed), ``None`` at the deadline."""
        remaining = end_s - time.monotonic()
        if remaining <= 0:
            return None
        try:
            self.request.settimeout(remaining)
            return self.request.recv(65536)
        except TimeoutError:
            return None
        except OSError:
            return b""

    def _send(self, answer: dict[str, Any], end_s: float) -> bool:
        try:
            self.request.settimeout(max(0.05, end_s - time.monotonic()))
            self.request.sendall((json.dumps(answer) + "\n").encode())
        except OSError:  # the client went away or stopped reading
            return False
        return True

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


class _Server(socketserver.ThreadingTCPServer):
    daemon_threads = True
    allow_reuse_address = True
    request_queue_size = 16
    owner: CommandServer

    def process_request(self, request: Any, client_address: Any) -> None:
        if not self.owner.admit(request):
            try:
                request.settimeout(0.5)
                request.sendall((json.dumps({"ok": False, "error": f"too many connections "
                                             f"(at most {self.owner.max_connections}, and "
                                             f"the reserved stop slot is in use); try again "
                                             f"later"}) + "\n").encode())
            except OSError:
                pass
            self.shutdown_request(request)
            return
        super().process_request(request, client_address)

    def process_request_thread(self, request: Any, client_address: Any) -> None:
        try:
            super().process_request_thread(request, client_address)
        finally:
            self.owner.release(request)

    def handle_error(self, request: Any, client_address: Any) -> None:
        self.owner.intake.count("handler_errors")  # never a traceback on the console


class CommandServer:
    """JSON-lines command channel on ``127.0.0.1:port`` (``port=0``: any free port).

    ``token``: the shared token every message must carry (``None``: read ``token_env``;
    neither set: no token, any local process may command the run). ``texts``: the run's
    text service (texts are encoded on the connection's thread before they reach the
    loop); ``dt_s``: the loop's tick, for the answers' ``t_s``."""

    def __init__(self, state: CommandState, port: int = DEFAULT_PORT, *,
                 token: str | None = None, token_env: str | None = TOKEN_ENV,
                 max_connections: int = MAX_CONNECTIONS,
                 idle_timeout_s: float = IDLE_TIMEOUT_S,
                 line_timeout_s: float = LINE_TIMEOUT_S,
                 reserved_timeout_s: float = RESERVED_LINE_TIMEOUT_S,
                 texts: TextService | None = None, dt_s: float | None = None) -> None:
        where = "token" if token else str(token_env)
        token = token or command_token(token_env)
        if token is not None and not is_token(token):
            raise ConfigError(f"command channel {where}: must match {TOKEN_RULE}")
        if (max_connections < 1 or not idle_timeout_s > 0 or not line_timeout_s > 0
                or not reserved_timeout_s > 0):
            raise ConfigError("command channel: max_connections >= 1, idle_timeout_s > 0, "
                              "line_timeout_s > 0 and reserved_timeout_s > 0")
        self.state = state
        self.token = token
        self.max_connections = max_connections
        self.idle_timeout_s = float(idle_timeout_s)
        self.line_timeout_s = float(line_timeout_s)
        self.reserved_timeout_s = float(reserved_timeout_s)
        self.intake = CommandIntake(state, token=token, texts=texts, dt_s=dt_s)
        self._lock = threading.Lock()
        self._active: set[socket.socket] = set()
        self._reserved: socket.socket | None = None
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
        return self.intake.counts["accepted"]

    @property
    def malformed(self) -> int:
        return self.intake.counts["malformed"]

    def stats(self) -> CommandStats:
        c = self.intake.snapshot()
        return CommandStats(**{f: c[f] for f in CommandStats.__dataclass_fields__})

    def admit(self, request: socket.socket) -> bool:
        """Take a slot for a new connection (the reserved one when all are held)."""
        with self._lock:
            slot: bool | None = len(self._active) < self.max_connections
            if slot:
                self._active.add(request)
            elif self._reserved is None:
                self._reserved = request
            else:
                slot = None
        if slot is None:
            self.intake.count("refused")
            return False
        self.intake.count("connections", *(() if slot else ("reserved",)))
        return True

    def is_reserved(self, request: socket.socket) -> bool:
        with self._lock:
            return request is self._reserved

    def release(self, request: socket.socket) -> None:
        with self._lock:
            self._active.discard(request)
            if self._reserved is request:
                self._reserved = None

    def __enter__(self) -> CommandServer:
        self.start()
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
            active = list(self._active) + ([self._reserved] if self._reserved else [])
        for conn in active:  # open connections end too
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
