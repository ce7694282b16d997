"""The pose stream over real TCP on 127.0.0.1: emulator and replay servers, the client
(auth, malformed lines, reconnects, recording). Every server stops by itself or is closed."""

from __future__ import annotations

import socket
import threading

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization import protocol
from rbfm_sdk.localization.client import ClientConfig, TcpPoseClient
from rbfm_sdk.localization.emulator import Dropout, Impairments
from rbfm_sdk.localization.servers import EmulatorServer, ReplayServer, ServerConfig, recv_line

WAIT_S = 20.0  # generous bound for a shared CI machine; nothing is asserted about speed
QUIET = Impairments(pos_noise_m=0.0, rot_noise_rad=0.0, latency_s=0.0, jitter_s=0.0)


def _source(t_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    return {"pelvis": (np.array([t_s, 0.0, 0.78]), math3d.from_yaw(0.1)),
            "hand": (np.array([1.0, 0.0, 1.0]), np.array([1.0, 0.0, 0.0, 0.0]))}


def _client(port: int, **kw) -> TcpPoseClient:
    return TcpPoseClient(ClientConfig(port=port, backoff_min_s=0.02, backoff_max_s=0.2, **kw))


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def test_emulator_stream_arrives_on_the_grid_in_order():
    with EmulatorServer(ServerConfig(), _source, ["pelvis", "hand"], QUIET,
                        duration_s=30.0) as server, _client(server.port) as client:
        assert client.wait_for(lambda s: s.received >= 40, WAIT_S)
        items = client.drain()
        assert server.error is None
    by = {n: [r.sample for r in items if r.sample.tracker == n] for n in ("pelvis", "hand")}
    for samples in by.values():
        seqs = [s.seq for s in samples]
        assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
        steps = np.diff([s.t_ns for s in samples])
        assert np.all(np.abs(steps - 10_000_000) <= 1)  # 100 Hz grid, integer ns
    s = by["pelvis"][-1]
    np.testing.assert_allclose(s.pos_m, [s.t_s, 0.0, 0.78], atol=1e-9)  # stamp = capture time
    assert client.latest("hand").sample.tracker == "hand"


@pytest.mark.parametrize("invalid", [False, True])
def test_scheduled_dropout_and_self_stop(invalid):
    imp = Impairments(pos_noise_m=0.0, rot_noise_rad=0.0, latency_s=0.0, jitter_s=0.0,
                      invalid_during_dropout=invalid,
                      dropouts=(Dropout(start_s=0.1, duration_s=0.2, trackers=("hand",)),))
    server = EmulatorServer(ServerConfig(), _source, ["pelvis", "hand"], imp, duration_s=0.5)
    with server, _client(server.port) as client:
        assert server.wait(WAIT_S)  # stopped by itself after 0.5 s of stream
        assert client.wait_for(lambda s: not s.connected and s.connects == 1, WAIT_S)
        items = client.drain()
    t0 = server.t0_s
    hand = [r.sample for r in items if r.sample.tracker == "hand"]
    pelvis = [r.sample for r in items if r.sample.tracker == "pelvis"]
    in_gap = [s for s in hand if 0.1 - 1e-6 <= s.t_s - t0 < 0.3 - 1e-6]
    if invalid:
        assert len(in_gap) == 20 and not any(s.valid for s in in_gap)
    else:
        assert in_gap == []
        seqs = [s.seq for s in hand]
        assert max(np.diff(seqs)) == 21  # the gap is visible in the sequence numbers
    assert all(s.valid for s in pelvis)
    assert [s.seq for s in pelvis] == list(range(len(pelvis)))


def test_token_is_required_when_configured():
    with EmulatorServer(ServerConfig(token="s3cret"), _source, ["pelvis"], QUIET,
                        duration_s=30.0) as server:
        with _client(server.port, token="wrong") as bad:
            assert bad.wait_for(lambda s: s.denied >= 2, WAIT_S)  # retried, refused again
            assert bad.stats().received == 0 and "bad token" in bad.stats().last_error
        with _client(server.port, token="s3cret") as good:
            assert good.wait_for(lambda s: s.received >= 5, WAIT_S)
        assert server.denied >= 2


def test_non_loopback_needs_a_token():
    with pytest.raises(ConfigError, match="not loopback: a shared token is required"):
        ServerConfig(host="0.0.0.0")
    with pytest.raises(ConfigError, match="token must match"):
        ServerConfig(host="0.0.0.0", token="has space")
    assert ServerConfig(host="0.0.0.0", token="abc").token == "abc"  # allowed, not started


def _fake_server(chunks: list[bytes]) -> tuple[socket.socket, threading.Thread]:
    """The lowest layer: a raw socket that welcomes one client and sends ``chunks``."""
    listener = socket.create_server(("127.0.0.1", 0))
    listener.settimeout(WAIT_S)

    def serve() -> None:
        conn, _ = listener.accept()
        with conn:
            conn.settimeout(WAIT_S)
            protocol.parse_hello(recv_line(conn, 600))
            conn.sendall(protocol.encode_welcome())
            for chunk in chunks:
                conn.sendall(chunk)
            conn.shutdown(socket.SHUT_WR)
            conn.recv(1)  # until the client goes away

    thread = threading.Thread(target=serve, daemon=True)
    thread.start()
    return listener, thread


def test_malformed_lines_are_counted_and_dropped():
    rng = np.random.default_rng(7)
    good = [protocol.encode_sample(protocol.PoseSample(
        t_ns=k, seq=k, tracker="hand", valid=True, pos_m=(float(k), 0.0, 1.0),
        quat_wxyz=(1.0, 0.0, 0.0, 0.0))) for k in range(150)]
    bad = [bytes(rng.integers(0, 256, rng.integers(1, 60)).tolist()).replace(b"\n", b"") + b"\n"
           for _ in range(40)]
    bad += [b"P,1,2,hand,1,0,0,0,2,0,0,0\n", b"\n", b"x" * 2000 + b"\n"]  # norm, empty, too long
    lines = good + bad
    order = rng.permutation(len(lines))
    stream = b"".join(lines[i] for i in order)
    cuts = sorted(rng.choice(len(stream), 30, replace=False))
    chunks = [stream[a:b] for a, b in zip([0, *cuts], [*cuts, len(stream)], strict=True)]
    listener, thread = _fake_server(chunks)
    with listener, _client(listener.getsockname()[1]) as client:
        assert client.wait_for(lambda s: s.received + s.malformed >= len(lines), WAIT_S)
        stats = client.stats()
        got = sorted(r.sample.seq for r in client.drain())
    thread.join(WAIT_S)
    assert stats.received == len(good) and stats.malformed == len(bad)
    assert got == list(range(150))


def test_client_reconnects_with_backoff():
    port = _free_port()
    with _client(port) as client:
        assert client.wait_for(lambda s: "refused" in s.last_error.lower(), WAIT_S)
        assert client.drain() == []  # never blocks, nothing yet
        for round_ in (1, 2):
            with EmulatorServer(ServerConfig(port=port), _source, ["pelvis"], QUIET,
                                duration_s=0.2) as server:
                assert client.wait_for(lambda s, r=round_: s.connects == r, WAIT_S)
                assert server.wait(WAIT_S)
            assert client.wait_for(lambda s: not s.connected, WAIT_S)
        assert client.stats().received > 0


def test_record_then_replay(tmp_path):
    record = tmp_path / "stream.txt"
    server = EmulatorServer(ServerConfig(), _source, ["pelvis", "hand"], Impairments(seed=1),
                            duration_s=0.3)
    with server, _client(server.port, record_path=str(record)) as client:
        assert server.wait(WAIT_S)
        assert client.wait_for(lambda s: not s.connected, WAIT_S)
        original = [r.sample for r in client.drain()]
    assert len(record.read_bytes().splitlines()) == len(original) > 0
    with record.open("ab") as fh:
        fh.write(b"# a comment\n\nnot a pose line\n")
    replay = ReplayServer(ServerConfig(), record, speed=4.0)
    with replay, _client(replay.port) as client:
        assert replay.wait(WAIT_S)
        assert client.wait_for(lambda s: not s.connected and s.connects == 1, WAIT_S)
        stats = client.stats()
        replayed = [r.sample for r in client.drain()]
    assert stats.malformed == 1 and len(replayed) == len(original)
    for a, b in zip(original, replayed, strict=True):
        assert (a.seq, a.tracker, a.pos_m, a.quat_wxyz) == (b.seq, b.tracker, b.pos_m, b.quat_wxyz)
    span_a = original[-1].t_ns - original[0].t_ns
    span_b = replayed[-1].t_ns - replayed[0].t_ns
    assert span_b == pytest.approx(span_a / 4.0, abs=2)  # restamped at 4x into our clock
