"""Streaming commands: a text is encoded on the command side, off the planner's path.

The text service on its own (deadlines, refusals, the cache), then a real runtime on the
mock HAL with a real TCP channel: a text the encoder holds back (a gate the test opens, not
a clock) never starves the planner, the answer names the tick the command takes effect at,
and the plan changes after it; and a stop gets through while eight connections hold every
slot with blank lines, until the idle deadline closes them."""

from __future__ import annotations

import socket
import threading
import time
from dataclasses import dataclass

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.mock import MockBackend
from rbfm_sdk.runtime.command_client import send_command
from rbfm_sdk.runtime.command_server import CommandServer
from rbfm_sdk.runtime.command_state import CommandState
from rbfm_sdk.runtime.command_text import WARM_TEXT, TextRefused, TextService
from rbfm_sdk.runtime.runner import RunConfig, Runtime, first_tick_reflecting
from tests.fixtures.models import FixtureHashTextEncoder, FixtureModels, write_fixture_models

NOVEL = "do a little cartwheel"


class GatedEncoder(FixtureHashTextEncoder):
    """The fixture's embeddings; texts in ``gated`` wait until :attr:`gate` is set (the
    model's load or encode, held as long as the test wants)."""

    def __init__(self, gated: tuple[str, ...] = (NOVEL,), fail: tuple[str, ...] = ()) -> None:
        super().__init__()
        self.gate = threading.Event()
        self.gated, self.fail = gated, fail
        self.texts: list[str] = []

    def encode(self, text: str) -> np.ndarray:
        self.texts.append(text)
        if text in self.fail:
            raise RuntimeError("the model is broken")
        if text in self.gated:
            assert self.gate.wait(60.0)
        return super().encode(text)


class PlannerMustNotEncode:
    """The planner side's encoder: any call is a test failure (seen as a planner failure)."""

    name, dim = "must-not-encode", FixtureHashTextEncoder.dim

    def encode(self, text: str) -> np.ndarray:
        raise AssertionError(f"the planner encoded {text!r}")


_ENCODERS: dict[str, GatedEncoder] = {}


@dataclass(frozen=True, kw_only=True)
class StreamingModels(FixtureModels):
    """The fixture models with a command-side encoder (the one the test holds) and a
    planner that refuses to encode."""

    key: str = ""

    def load_planner(self):
        planner, _ = super().load_planner()
        return planner, PlannerMustNotEncode()

    def text_encoder(self) -> GatedEncoder:
        return _ENCODERS[self.key]


def _models(tmp_path, robot, encoder: GatedEncoder) -> StreamingModels:
    fixture = write_fixture_models(tmp_path / "m", robot)
    _ENCODERS[str(tmp_path)] = encoder
    return StreamingModels(directory=fixture.directory, kp=fixture.kp, kd=fixture.kd,
                           key=str(tmp_path))


# ------------------------------------------------------------------ the text service


def test_the_text_service_refuses_in_time_and_keeps_encoding():
    enc = GatedEncoder()
    texts = TextService(enc)
    try:
        np.testing.assert_array_equal(texts.encode("walk", 1.0),
                                      FixtureHashTextEncoder().encode("walk"))
        with pytest.raises(TextRefused, match="not encoded within 0.2 s") as refused:
            texts.encode(NOVEL, 0.2)
        assert refused.value.late and texts.known(NOVEL) is None
        enc.gate.set()  # the model answers: the text is encoded once, then known
        emb = texts.encode(f"  {NOVEL} ", 5.0)
        assert not emb.flags.writeable and texts.known(NOVEL) is emb
        assert enc.texts.count(NOVEL) == 1
    finally:
        texts.close()


def test_the_text_service_names_a_failing_encoder_and_a_full_queue():
    enc = GatedEncoder(gated=(WARM_TEXT, "t0", "t1", "t2"), fail=("broken",))
    texts = TextService(enc, max_pending=3)
    try:
        assert not texts.warm(0.1) and texts.error is None  # only late: not an error
        for i in range(2):
            with pytest.raises(TextRefused, match="still loading"):
                texts.encode(f"t{i}", 0.01)
        with pytest.raises(TextRefused, match="busy: 3 texts are waiting"):
            texts.encode("t2", 0.01)
        enc.gate.set()
        assert texts.warm(5.0) and texts.warm_s is not None and texts.error is None
        texts.encode("t1", 5.0)  # the queue has drained
        with pytest.raises(TextRefused, match="failed on 'broken': the model is broken"):
            texts.encode("broken", 5.0)
    finally:
        texts.close()


def test_the_channel_refuses_a_text_it_cannot_encode_in_the_senders_time():
    enc = GatedEncoder()
    texts = TextService(enc)
    state = CommandState()
    with CommandServer(state, port=0, token_env=None, texts=texts) as server:
        answer = send_command({"text": NOVEL}, port=server.port, token_env=None, timeout_s=0.5)
        assert answer["ok"] is False and f"refused {NOVEL!r}: not encoded" in answer["error"]
        assert server.stats().text_refused == 1 and server.stats().accepted == 0
        state.poll(0.0, 0)
        assert state.text is None  # nothing reached the loop
        enc.gate.set()
        deadline = time.monotonic() + 10
        while texts.known(NOVEL) is None and time.monotonic() < deadline:
            time.sleep(0.01)
        assert send_command({"text": NOVEL}, port=server.port, token_env=None)["ok"]
    texts.close()
    state.poll(0.0, 1)
    assert state.text == NOVEL and state.embedding_for(NOVEL) is texts.known(NOVEL)


def test_a_script_text_that_cannot_be_encoded_is_refused_before_the_run(robot, tmp_path):
    models = _models(tmp_path, robot, GatedEncoder(fail=("juggle",)))
    cfg = RunConfig(hal="mock", worker="thread", duration_s=2.0, script="0:stand still;1:juggle")
    with pytest.raises(ConfigError, match="text 'juggle': cannot be encoded before the run"):
        with Runtime(cfg, models, backend=MockBackend(robot), robot=robot):
            pass


# ------------------------------------------------------------------ a running loop


def _step_until(loop, cond, limit: int) -> None:
    while not cond() and loop.tick < limit and not loop.done:
        loop.step(None)


def test_a_novel_text_sent_live_never_starves_the_planner(robot, tmp_path):
    """Lockstep, mock HAL: while the encoder holds the novel text back (100 ticks and more),
    the planner goes on planning the current command; then the answer names the tick, and
    the plan of the new command is executed from that tick plus the modelled latency."""
    enc = GatedEncoder()
    models = _models(tmp_path, robot, enc)
    cfg = RunConfig(hal="mock", worker="thread", duration_s=30.0, text="stand still", port=0)
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        loop = rt.loop
        loop.clock.start()
        _step_until(loop, lambda: False, 100)
        answers: list[dict] = []
        sender = threading.Thread(target=lambda: answers.append(send_command(
            {"text": NOVEL}, port=rt.server.port, timeout_s=60.0)))
        sender.start()
        _step_until(loop, lambda: NOVEL in enc.texts, 10_000)  # the encoder has it
        held_from, requests_before = loop.tick, loop.replanner.requests
        _step_until(loop, lambda: False, held_from + 150)
        assert loop.commands.text == "stand still" and loop.commands.seq == 0
        assert loop.replanner.requests > requests_before  # still planning the old command
        enc.gate.set()
        _step_until(loop, lambda: not sender.is_alive(), loop.tick + 5000)
        sender.join(5.0)
        answer = answers[0]
        _step_until(loop, lambda: False, answer["tick"] + 40)
        arrays = rt.recorder.arrays()
        failures = [e for e in rt.recorder.events if e["kind"] == "planner_failure"]
    assert answer["ok"] and answer["tick"] > held_from + 150 and answer["cmd_seq"] == 1
    assert answer["t_s"] == pytest.approx(answer["tick"] * robot.control_dt_s)
    assert failures == [] and loop.sup.faults == 0 and loop.sup.mode.name == "ACTIVE"
    i = first_tick_reflecting(arrays, answer["cmd_seq"])
    assert int(arrays["tick"][i]) == answer["tick"] + cfg.replan.lockstep_latency_ticks
    before = arrays["cmd_seq"][arrays["tick"] < answer["tick"]]
    assert before.max() == 0  # the old command's plans until then
    ref = arrays["reference"]
    assert np.abs(ref[i + 20, 7:] - ref[i - 20, 7:]).max() > 1e-3  # the plan changed


def test_a_novel_text_in_real_time_never_starves(robot, tmp_path):
    """Real time (wall clock, mock HAL): the encoder holds the text for 100 ticks (2 s, twice
    the planner's timeout: a planner waiting on it would starve); counted in ticks. What
    must not depend on the machine's speed: the planner kept answering while the text was
    held (a planner waiting on the encoder answers nothing for those 100 ticks), no planner
    failure, and the command took effect once encoded."""
    enc = GatedEncoder()
    models = _models(tmp_path, robot, enc)
    cfg = RunConfig(hal="mock", lockstep=False, worker="thread", duration_s=8.0,
                    text="stand still", port=0, rt_priority=None)
    answers: list[dict] = []
    held: list[int] = []  # the ticks the encoder started and stopped holding the text
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        loop = rt.loop

        def sender() -> None:
            while loop.sup.mode.name != "ACTIVE" and not loop.done:
                time.sleep(0.01)
            t = threading.Thread(target=lambda: answers.append(send_command(
                {"text": NOVEL}, port=rt.server.port, timeout_s=30.0)))
            t.start()
            while NOVEL not in enc.texts:
                time.sleep(0.01)
            k = loop.tick
            while loop.tick < k + 100 and not loop.done:
                time.sleep(0.01)
            held.extend((k, loop.tick))
            enc.gate.set()
            t.join(30.0)

        thread = threading.Thread(target=sender)
        thread.start()
        summary = rt.run()
        thread.join(30.0)
    assert answers and answers[0]["ok"] and "tick" in answers[0], answers
    assert summary["planner_failures"] == 0
    k0, k1 = held
    served = [e for e in rt.recorder.events if e["kind"] == "replan" and k0 < e["tick"] <= k1]
    assert len(served) >= 2, (held, served)  # replans every ~30 ticks kept being answered
    assert first_tick_reflecting(rt.recorder.arrays(), answers[0]["cmd_seq"]) is not None


def test_a_stop_gets_through_while_blank_lines_hold_every_slot(robot, tmp_path):
    """Eight connections send a blank line every 0.1 s: they hold all eight slots until the
    idle deadline (blank lines do not reset it) closes them; meanwhile a stop goes through
    the reserved slot and the run stops."""
    models = write_fixture_models(tmp_path / "m", robot)
    cfg = RunConfig(hal="mock", worker="thread", duration_s=60.0, text="stand still", port=0)
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        server, loop = rt.server, rt.loop
        server.idle_timeout_s = 3.0  # the deadline a new connection gets
        stop_flag = threading.Event()
        closed = [0] * 8

        def holder(i: int) -> None:
            with socket.create_connection(("127.0.0.1", server.port), timeout=10) as s:
                f = s.makefile("rb")
                while not stop_flag.is_set():
                    try:
                        s.sendall(b"\n")
                        line = f.readline()
                    except OSError:
                        line = b""
                    if not line or b"idle" in line:
                        closed[i] = 1
                        return
                    time.sleep(0.1)

        holders = [threading.Thread(target=holder, args=(i,)) for i in range(8)]
        for h in holders:
            h.start()
        deadline = time.monotonic() + 10
        while server.stats().connections < 8 and time.monotonic() < deadline:
            time.sleep(0.01)
        assert server.stats().connections == 8
        loop.clock.start()
        for _ in range(20):
            loop.step(cfg.duration_s)
        answer = send_command({"stop": True}, port=server.port)  # the reserved slot
        held = sum(h.is_alive() for h in holders)
        while not loop.done:
            loop.step(cfg.duration_s)
        for h in holders:
            h.join(15.0)
        stop_flag.set()
        stats = server.stats()
    assert answer["ok"], answer
    assert held == 8  # every slot was still held when the stop went through
    assert loop.commands.stop_requested and stats.reserved == 1
    assert sum(closed) == 8 and stats.idle_closed == 8 and stats.blank >= 8
