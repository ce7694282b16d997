"""The tick's reference-only work done ahead (``ControlLoop._prepare_next``, the tracker's
``prepare``): after a tick's command is written the loop reads the next tick's window (or,
on a ramp the tracker balances, the ramp's stand-in-place goals) and the bundle's tracker
computes its inverse-dynamics feed-forward and the planned soles' lift on it. While the
plan is tracked the commands must be exactly those of the loop that does it all inside the
tick, and the tick must really use what was prepared.

Real parts: the shipped demo bundle (BFM tracker with its feed-forward, holosoma's walking
expert in the gait blend), real MuJoCo physics in lockstep, the planner in its process."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.dynamics import ReferenceDynamics
from rbfm_sdk.runtime.chunks import ChunkBuffer
from rbfm_sdk.runtime.loop import ControlLoop
from rbfm_sdk.runtime.runner import RunConfig, Runtime
from rbfm_sdk.runtime.safety import Mode

pytest.importorskip("onnxruntime")


def _walk(monkeypatch: pytest.MonkeyPatch, *,
          prepare: bool) -> tuple[np.ndarray, np.ndarray, dict[str, int]]:
    """A 4 s lockstep "walk forward" (replans, the expert engaging, then the stop ramp):
    the commands sent, the modes, and how many inverse-dynamics solves ran inside the
    tracker's call on ACTIVE ticks, inside it on STOPPING ticks (the tracker balancing the
    stop ramp), and in all."""
    inside: list[Mode | None] = [None]
    counts = {"active": 0, "stopping": 0, "all": 0}
    torques, track_now = ReferenceDynamics.torques, ControlLoop.track_now

    def counted_torques(self, frames):
        counts["all"] += 1
        counts["active"] += inside[0] is Mode.ACTIVE
        counts["stopping"] += inside[0] is Mode.STOPPING
        return torques(self, frames)

    def flagged_track_now(self):
        inside[0] = self.sup.mode
        try:
            track_now(self)
        finally:
            inside[0] = None

    with monkeypatch.context() as m:
        m.setattr(ReferenceDynamics, "torques", counted_torques)
        m.setattr(ControlLoop, "track_now", flagged_track_now)
        if not prepare:
            m.setattr(ControlLoop, "_prepare_next", lambda self, k: None)
        with Runtime(RunConfig(hal="mujoco", lockstep=True, duration_s=4.0,
                               text="walk forward", port=None)) as rt:
            summary = rt.run()
            arrays = rt.recorder.arrays()
    assert summary["faults"] == 0 and summary["planner_requests"] >= 4
    return arrays["command_q"].copy(), arrays["mode"].copy(), counts


def test_prepared_ticks_send_exactly_the_commands_of_unprepared_ones(monkeypatch):
    q_inline, modes, inline = _walk(monkeypatch, prepare=False)
    q_prep, modes_prep, prep = _walk(monkeypatch, prepare=True)
    assert q_prep.shape == q_inline.shape
    stopping = np.flatnonzero(modes == Mode.STOPPING)
    assert len(stopping) > 50 and np.all(modes[:stopping[0]] != Mode.STOPPING)
    # up to the stop ramp the commands are exactly equal
    np.testing.assert_array_equal(q_prep[:stopping[0]], q_inline[:stopping[0]])
    # the tick used the prepared feed-forward: inside its call it was solved again only
    # where a plan arrived (about one tick in 30)
    assert inline["active"] > 100
    assert prep["active"] < 0.1 * inline["active"]
    assert prep["all"] >= inline["all"]  # the solves moved out of the tick, none skipped
    # the stop ramp's stand-in-place goals are prepared at the last tick's root: solved
    # inside the tracker's call only on the ramp's first tick, and the commands a fraction
    # of a milliradian from goals at this tick's root (0.52 mrad measured)
    assert inline["stopping"] >= len(stopping) - 1
    assert prep["stopping"] <= 1
    np.testing.assert_array_equal(modes_prep, modes)
    np.testing.assert_allclose(q_prep[stopping[0]:], q_inline[stopping[0]:], atol=2e-3)


def test_a_window_read_ahead_is_the_one_read_on_its_tick_at_an_equal_revision():
    buf = ChunkBuffer()
    rng = np.random.default_rng(0)
    buf.insert(rng.normal(size=(40, 36)), first_tick=1, now_tick=0)
    offsets = (0, 1, 2, 8)
    ahead, now = np.zeros((4, 36)), np.zeros((4, 36))
    buf.window(5, offsets, ahead)
    rev = buf.revision
    buf.take(4, np.zeros(36))  # the tick in between executes: no revision change
    assert buf.revision == rev
    buf.window(5, offsets, now)
    np.testing.assert_array_equal(ahead, now)
    buf.insert(rng.normal(size=(40, 36)), first_tick=5, now_tick=5)  # a plan arrives
    assert buf.revision != rev
    buf.window(5, offsets, now)
    assert not np.array_equal(ahead, now)
    buf.clear()
    assert buf.revision != rev + 1
