"""TCP client of the pose stream: a background thread that never blocks the caller.

The thread connects (``HELLO`` with the shared token), reads ``P`` lines, parses each with
the strict parser and queues the good ones with their local arrival time; malformed lines
(including over-long ones) are counted and dropped. On any disconnect it reconnects with
exponential backoff (``backoff_min_s`` doubling to ``backoff_max_s``). The 50 Hz loop polls
:meth:`TcpPoseClient.drain` (every sample since the last call, in arrival order) or
:meth:`TcpPoseClient.latest`; both take a lock for microseconds and never wait on the network.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import IO, NamedTuple

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization import protocol


class Received(NamedTuple):
    """A parsed sample and its arrival time in the client's clock (s)."""

    sample: protocol.PoseSample
    arrival_s: float


@dataclass(frozen=True, kw_only=True)
class ClientConfig:
    host: str = "127.0.0.1"
    port: int = 7301
    token: str | None = None
    connect_timeout_s: float = 1.0
    backoff_min_s: float = 0.05
    backoff_max_s: float = 2.0
    queue_len: int = 4096  # samples kept for drain(); older ones are dropped and counted
    record_path: str | None = None  # append every good line here (a replayable recording)

    def __post_init__(self) -> None:
        if not 0 < self.port <= 65535:
            raise ConfigError(f"ClientConfig.port = {self.port}: must be in [1, 65535]")
        if not 0 < self.backoff_min_s <= self.backoff_max_s:
            raise ConfigError(
                f"ClientConfig.backoff_min_s = {self.backoff_min_s}, backoff_max_s = "
                f"{self.backoff_max_s}: need 0 < min <= max"
            )
        if self.queue_len < 1 or not self.connect_timeout_s > 0:
            raise ConfigError("ClientConfig.queue_len >= 1 and connect_timeout_s > 0 required")


@dataclass(frozen=True, kw_only=True)
class ClientStats:
    connected: bool
    connects: int
    received: int  # good samples
    malformed: int  # lines dropped by the parser
    overflowed: int  # good samples dropped because nobody drained them
    denied: int  # handshakes the server refused
    last_error: str


class TcpPoseClient:
    """See the module docstring. ``clock`` stamps arrivals (default ``time.monotonic``)."""

    def __init__(self, config: ClientConfig, clock: Callable[[], float] = time.monotonic):
        self.config, self.clock = config, clock
        self._lock = threading.Lock()
        self._queue: deque[Received] = deque(maxlen=config.queue_len)
        self._latest: dict[str, Received] = {}
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._sock: socket.socket | None = None
        self._record: IO[bytes] | None = None
        self._n = {"connects": 0, "received": 0, "malformed": 0, "overflowed": 0, "denied": 0}
        self._connected = False
        self._last_error = ""

    # ------------------------------------------------------------------ caller side

    def start(self) -> TcpPoseClient:
        if self._thread is None:
            if self.config.record_path:
                self._record = Path(self.config.record_path).open("ab")
            self._thread = threading.Thread(target=self._run, name="TcpPoseClient", daemon=True)
            self._thread.start()
        return self

    def drain(self, now_s: float | None = None) -> list[Received]:
        """Every good sample received since the previous call (``now_s`` is unused here;
        it is part of the source interface the in-process emulator shares)."""
        with self._lock:
            out = list(self._queue)
            self._queue.clear()
        return out

    def latest(self, tracker: str) -> Received | None:
        with self._lock:
            return self._latest.get(tracker)

    def stats(self) -> ClientStats:
        with self._lock:
            return ClientStats(connected=self._connected, last_error=self._last_error, **self._n)

    def wait_for(self, predicate: Callable[[ClientStats], bool], timeout_s: float) -> bool:
        """Poll :meth:`stats` until ``predicate`` holds (tests, start-up); bounded."""
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            if predicate(self.stats()):
                return True
            time.sleep(0.005)
        return predicate(self.stats())

    def close(self) -> None:
        """Stop the thread and close the socket and the recording. Safe to call twice."""
        self._stop.set()
        sock = self._sock
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        if self._thread is not None:
            self._thread.join(timeout=2.0)
        if self._record is not None:
            self._record.close()
            self._record = None

    def __enter__(self) -> TcpPoseClient:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ thread side

    def _run(self) -> None:
        backoff = self.config.backoff_min_s
        while not self._stop.is_set():
            try:
                with socket.create_connection(
                    (self.config.host, self.config.port), timeout=self.config.connect_timeout_s
                ) as sock:
                    self._sock = sock
                    leftover = self._handshake(sock)
                    backoff = self.config.backoff_min_s
                    self._read(sock, leftover)
            except (OSError, protocol.ProtocolError) as exc:
                self._set_error(f"{type(exc).__name__}: {exc}")
            finally:
                self._sock = None
                with self._lock:
                    self._connected = False
            self._stop.wait(backoff)
            backoff = min(2.0 * backoff, self.config.backoff_max_s)

    def _set_error(self, message: str) -> None:
        with self._lock:
            self._last_error = message

    def _handshake(self, sock: socket.socket) -> bytes:
        sock.sendall(protocol.encode_hello(self.config.token))
        buf = b""
        while b"\n" not in buf:
            chunk = sock.recv(4096)
            if not chunk:
                raise ConnectionError("server closed during the handshake")
            buf += chunk
            if len(buf) > protocol.MAX_LINE_BYTES and b"\n" not in buf:
                raise protocol.ProtocolError("line", "handshake reply too long")
        reply, _, rest = buf.partition(b"\n")
        accepted, detail = protocol.parse_reply(reply)
        if not accepted:
            with self._lock:
                self._n["denied"] += 1
            raise ConnectionRefusedError(f"server denied the connection: {detail}")
        with self._lock:
            self._connected = True
            self._n["connects"] += 1
        return rest

    def _read(self, sock: socket.socket, buf: bytes) -> None:
        sock.settimeout(0.1)  # wake up to notice close()
        discarding = False  # inside an over-long line: drop bytes until its newline
        while not self._stop.is_set():
            *lines, buf = buf.split(b"\n")
            for line in lines:
                if discarding:
                    discarding = False
                    continue
                self._accept(line)
            if len(buf) > protocol.MAX_LINE_BYTES:
                if not discarding:
                    self._count("malformed")
                discarding, buf = True, b""
            try:
                chunk = sock.recv(65536)
            except TimeoutError:
                continue
            if not chunk:
                raise ConnectionError("server closed the stream")
            buf += chunk

    def _accept(self, line: bytes) -> None:
        try:
            sample = protocol.parse_line(line)
        except protocol.ProtocolError:
            self._count("malformed")
            return
        item = Received(sample, self.clock())
        with self._lock:
            if len(self._queue) == self._queue.maxlen:
                self._n["overflowed"] += 1
            self._queue.append(item)
            self._latest[sample.tracker] = item
            self._n["received"] += 1
        if self._record is not None:
            self._record.write(line + b"\n")

    def _count(self, key: str) -> None:
        with self._lock:
            self._n[key] += 1
