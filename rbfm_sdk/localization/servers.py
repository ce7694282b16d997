"""Pose-stream TCP servers: the emulator's tracker server and a replay server.

Both speak ``rbfm-pose/1`` (:mod:`.protocol`). A server binds ``127.0.0.1`` unless told
otherwise; bound anywhere else it refuses to start without a shared token, and a configured
token is always required from clients. Servers are bounded: ``duration_s`` (emulator) or
the end of the file (replay) stops them by themselves, and :meth:`PoseStreamServer.close`
is idempotent and joins every thread it started::

    with EmulatorServer(ServerConfig(port=0), source, ["pelvis", "hand"],
                        duration_s=5.0) as server:
        port = server.port        # the ephemeral port it bound
        server.wait(10.0)         # until it stopped by itself
"""

from __future__ import annotations

import dataclasses
import hmac
import ipaddress
import socket
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Self

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization import protocol
from rbfm_sdk.localization.emulator import Impairments, PoseSource, StreamEmulator
from rbfm_sdk.shared_token import TOKEN_RULE, is_token


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def recv_line(conn: socket.socket, max_bytes: int) -> bytes:
    """One line from ``conn`` (up to and with its ``\\n``); bytes after it are not expected
    during a handshake and are discarded. Raises ``OSError`` on timeout or a closed peer."""
    buf = b""
    while b"\n" not in buf and len(buf) <= max_bytes:
        chunk = conn.recv(max_bytes + 1 - len(buf))
        if not chunk:
            raise ConnectionError("peer closed during the handshake")
        buf += chunk
    return buf.partition(b"\n")[0] + b"\n" if b"\n" in buf else buf


@dataclass(frozen=True, kw_only=True)
class ServerConfig:
    """Where a pose server listens and whom it lets in."""

    host: str = "127.0.0.1"
    port: int = 0  # 0 = an ephemeral port (see PoseStreamServer.port)
    token: str | None = None
    max_clients: int = 4
    handshake_timeout_s: float = 1.0
    send_timeout_s: float = 0.5

    def __post_init__(self) -> None:
        if self.token is not None and not is_token(self.token):
            raise ConfigError(f"ServerConfig.token must match {TOKEN_RULE}")
        if not is_loopback(self.host) and not self.token:
            raise ConfigError(
                f"ServerConfig.host = {self.host!r} is not loopback: a shared token is required "
                "(set ServerConfig.token, e.g. from the stream's token_env variable)"
            )
        if not 0 <= self.port <= 65535:
            raise ConfigError(f"ServerConfig.port = {self.port}: must be in [0, 65535]")


class PoseStreamServer:
    """Listens, authenticates clients and broadcasts lines a producer thread makes."""

    def __init__(self, config: ServerConfig, *, wait_for_client: bool = True) -> None:
        self.config = config
        self.start_on_client = wait_for_client
        self._listener: socket.socket | None = None
        self._clients: list[socket.socket] = []
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._finished = threading.Event()
        self._has_client = threading.Event()
        self._threads: list[threading.Thread] = []
        self._handshakes: list[threading.Thread] = []
        self.sent_lines = 0
        self.denied = 0
        self.error: BaseException | None = None  # what stopped the producer, if it failed

    # ------------------------------------------------------------------ lifecycle

    @property
    def port(self) -> int:
        if self._listener is None:
            raise ConfigError("server not started")
        return int(self._listener.getsockname()[1])

    def start(self) -> Self:
        if self._listener is not None:
            return self
        listener = socket.create_server((self.config.host, self.config.port))
        listener.settimeout(0.05)
        self._listener = listener
        for target in (self._accept_loop, self._run_producer):
            thread = threading.Thread(target=target, name=f"{type(self).__name__}", daemon=True)
            thread.start()
            self._threads.append(thread)
        return self

    def wait(self, timeout_s: float) -> bool:
        """Block until the producer stopped by itself (or failed); ``False`` on timeout."""
        return self._finished.wait(timeout_s)

    def wait_for_client(self, timeout_s: float) -> bool:
        return self._has_client.wait(timeout_s)

    @property
    def n_clients(self) -> int:
        with self._lock:
            return len(self._clients)

    def close(self) -> None:
        """Stop producing, disconnect everyone, join the threads. Safe to call twice."""
        self._stop.set()
        for thread in self._threads + self._handshakes:
            if thread is not threading.current_thread():
                thread.join(timeout=2.0)
        self._drop_all()
        if self._listener is not None:
            self._listener.close()

    def __enter__(self) -> Self:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ clients

    def _accept_loop(self) -> None:
        assert self._listener is not None
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            thread = threading.Thread(target=self._handshake, args=(conn,), daemon=True)
            thread.start()
            self._handshakes = [t for t in self._handshakes if t.is_alive()] + [thread]

    def _handshake(self, conn: socket.socket) -> None:
        conn.settimeout(self.config.handshake_timeout_s)
        try:
            reason = self._check_hello(recv_line(conn, protocol.MAX_LINE_BYTES + 2))
            if reason is None and self.n_clients >= self.config.max_clients:
                reason = "too many clients"
            if reason is not None:
                self.denied += 1
                conn.sendall(protocol.encode_denied(reason))
                conn.close()
                return
            conn.settimeout(self.config.send_timeout_s)
            conn.sendall(protocol.encode_welcome())
        except OSError:
            conn.close()
            return
        with self._lock:
            if self._stop.is_set():
                conn.close()
                return
            self._clients.append(conn)
        self._has_client.set()

    def _check_hello(self, line: bytes) -> str | None:
        try:
            hello = protocol.parse_hello(line)
        except protocol.ProtocolError as exc:
            return f"bad hello: {exc}"
        if hello.version != protocol.PROTOCOL_VERSION:
            return f"version {hello.version} unsupported, server speaks {protocol.PROTOCOL_VERSION}"
        expected = self.config.token
        if expected and not hmac.compare_digest(hello.token.encode(), expected.encode()):
            return "bad token"
        return None

    def broadcast(self, lines: Sequence[bytes]) -> None:
        """Send ``lines`` to every client; a client that fails or stalls is dropped."""
        if not lines:
            return
        payload = b"".join(lines)
        with self._lock:
            clients = list(self._clients)
        for conn in clients:
            try:
                conn.sendall(payload)
            except OSError:
                self._drop(conn)
        self.sent_lines += len(lines)

    def _drop(self, conn: socket.socket) -> None:
        with self._lock:
            if conn in self._clients:
                self._clients.remove(conn)
        conn.close()

    def _drop_all(self) -> None:
        with self._lock:
            clients, self._clients = self._clients, []
        for conn in clients:
            try:
                conn.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            conn.close()

    # ------------------------------------------------------------------ producing

    def _run_producer(self) -> None:
        try:
            if self.start_on_client:
                while not self._stop.is_set() and not self._has_client.wait(0.05):
                    pass
            if not self._stop.is_set():
                self._produce()
        except BaseException as exc:  # reported through .error, never lost in a thread
            self.error = exc
        finally:
            self._drop_all()  # clients see end-of-stream
            self._finished.set()

    def _produce(self) -> None:
        raise NotImplementedError


class EmulatorServer(PoseStreamServer):
    """Streams a pose source through a :class:`StreamEmulator` in real time (``clock``).

    The stream starts (``t0``) when the first client is in (``wait_for_client``) and stops
    by itself after ``duration_s``. Timestamps are ``clock()`` readings in ns, so pass the
    clock the consumer predicts in (``time.monotonic`` by default).
    """

    def __init__(
        self, config: ServerConfig, source: PoseSource, trackers: Sequence[str],
        impairments: Impairments | None = None, *, rate_hz: float = 100.0,
        duration_s: float | None = None, clock: Callable[[], float] = time.monotonic,
        wait_for_client: bool = True,
    ) -> None:
        super().__init__(config, wait_for_client=wait_for_client)
        self.source, self.trackers = source, tuple(trackers)
        self.impairments, self.rate_hz = impairments or Impairments(), rate_hz
        self.duration_s, self.clock = duration_s, clock
        self.emulator: StreamEmulator | None = None
        self.t0_s: float | None = None

    def _produce(self) -> None:
        self.t0_s = t0 = self.clock()
        em = self.emulator = StreamEmulator(self.source, self.trackers, self.impairments,
                                            rate_hz=self.rate_hz, t0_s=t0)
        end = t0 + self.duration_s if self.duration_s is not None else float("inf")
        while not self._stop.is_set():
            now = self.clock()
            if now >= end:
                return
            self.broadcast(em.advance(now))
            self._stop.wait(min(max(em.next_event_s() - self.clock(), 0.0), 0.005))


class ReplayServer(PoseStreamServer):
    """Replays a file of protocol lines (``#`` comments and blank lines skipped) at the pace
    of their timestamps divided by ``speed``. With ``restamp`` the timestamps are moved into
    ``clock`` (the first line at the start time); lines that do not parse are sent verbatim
    right after the previous one, so a consumer sees the same malformed traffic."""

    def __init__(
        self, config: ServerConfig, path: str | Path, *, speed: float = 1.0, loops: int = 1,
        restamp: bool = True, clock: Callable[[], float] = time.monotonic,
        wait_for_client: bool = True,
    ) -> None:
        super().__init__(config, wait_for_client=wait_for_client)
        if not speed > 0 or loops < 1:
            raise ConfigError(f"ReplayServer: speed = {speed} must be > 0, loops = {loops} >= 1")
        raw = Path(path).read_bytes().splitlines(keepends=True)
        self.lines = [ln if ln.endswith(b"\n") else ln + b"\n" for ln in raw
                      if ln.strip() and not ln.lstrip().startswith(b"#")]
        self.speed, self.loops, self.restamp, self.clock = speed, loops, restamp, clock

    def _produce(self) -> None:
        parsed: list[protocol.PoseSample | None] = []
        for line in self.lines:
            try:
                parsed.append(protocol.parse_line(line))
            except protocol.ProtocolError:
                parsed.append(None)
        stamps = [s.t_s for s in parsed if s is not None]
        if not stamps:
            self.broadcast(self.lines)
            return
        t_first, span = stamps[0], stamps[-1] - stamps[0] + 0.01
        start = self.clock()
        for loop in range(self.loops):
            for line, sample in zip(self.lines, parsed, strict=True):
                if sample is not None:
                    t_rel = (sample.t_s - t_first + loop * span) / self.speed
                    if self._stop.wait(max(start + t_rel - self.clock(), 0.0)):
                        return
                    if self.restamp:
                        t_ns = round((start + t_rel) * 1e9)
                        line = protocol.encode_sample(dataclasses.replace(sample, t_ns=t_ns))
                if self._stop.is_set():
                    return
                self.broadcast([line])
