"""The closed loop end to end on the mock HAL with the fixture TorchScript models:
determinism, replanning rule, late frames, fault injection, planner failures, telemetry."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk.hal.mock import MockFault
from rbfm_sdk.runtime.replan import ReplanConfig
from rbfm_sdk.runtime.safety import Mode
from tests.fixtures.models import write_fixture_models
from tests.fixtures.runs import events, mock_run


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("fixture_models"), robot)


def test_lockstep_runs_are_deterministic(robot, models):
    a, sa = mock_run(robot, models, text="wave right hand")
    b, sb = mock_run(robot, models, text="wave right hand")
    ra, rb = a.recorder.arrays(), b.recorder.arrays()
    for key in ("tick", "mode", "reference", "command_q", "remaining", "cmd_seq"):
        np.testing.assert_array_equal(ra[key], rb[key], err_msg=key)
    assert sa["transitions"] == ["PASSIVE->RAMP", "RAMP->HOLD", "HOLD->ACTIVE",
                                 "ACTIVE->STOPPING", "STOPPING->DAMPING"]
    assert sa["faults"] == 0 and sa["replans"] >= 4


def test_replans_below_n_buf_and_drops_frames_already_executed(robot, models):
    rt, s = mock_run(robot, models, replan=ReplanConfig(lockstep_latency_ticks=4, n_buf=10))
    a = rt.recorder.arrays()
    index = {int(k): i for i, k in enumerate(a["tick"])}
    reps = events(rt, "replan")
    assert len(reps) >= 4
    for e in reps[1:]:
        assert a["remaining"][index[e["k0"]]] < 10  # asked with fewer than N_buf left
        assert e["latency_ticks"] == 4 and e["dropped"] == 3  # ticks k0+1..k0+3 had run
        assert e["used"] == 40 - 3
    assert s["frames_dropped"]["per_replan_mean"] == 3.0
    active = a["mode"] == Mode.ACTIVE
    assert np.all(np.isfinite(a["reference"][active]))  # never starved while ACTIVE
    assert np.all(a["n_predictions"][active] >= 1)


def _expected_crossfade(deliveries, ticks, fade_max: int = 8, keep: int = 4,
                        latest: bool = False) -> np.ndarray:
    """The reference joints ``(len(ticks), 29)`` by the documented default blend, from the
    delivered chunks ``(arrival tick, k0, chunk (40, 36))`` alone: chunk ``i`` covers ticks
    ``max(k0 + 1, arrival) … k0 + 40`` (earlier ones had executed); a tick takes the newest
    ``keep`` chunks covering it and crossfades from the second newest to the newest with
    ``alpha = min(1, j / (fade + 1))``, ``j`` counting from the newest's first tick (1 there),
    ``fade = min(fade_max, its ticks already covered by earlier chunks)``, at least 1.
    ``latest``: the newest chunk only (no blend)."""
    spans = [(max(k0 + 1, arr), k0 + len(c), k0, c) for arr, k0, c in deliveries]
    fades = []
    for i, (lo, hi, _, _) in enumerate(spans):
        covered = sum(any(a <= t <= b for a, b, _, _ in spans[:i]) for t in range(lo, hi + 1))
        fades.append(max(1, min(fade_max, covered)))
    out = np.full((len(ticks), 29), np.nan)
    for row, k in enumerate(ticks):
        cover = [i for i, (lo, hi, _, _) in enumerate(spans) if lo <= k <= hi][-keep:]
        if not cover:
            continue
        new = spans[cover[-1]]
        q_new = new[3][k - new[2] - 1, 7:]
        if len(cover) == 1 or latest:
            out[row] = q_new
            continue
        prev = spans[cover[-2]]
        alpha = min(1.0, (k - new[0] + 1) / (fades[cover[-1]] + 1))
        out[row] = (1.0 - alpha) * prev[3][k - prev[2] - 1, 7:] + alpha * q_new
    return out


def test_the_executed_reference_reproduces_the_buffered_blend(robot, models):
    """The reference each ACTIVE tick executed is the crossfade of the planner's delivered
    chunks (recomputed here from the chunks, not read back from the buffer), and the
    tracker (pass-through) sends exactly its joints, clipped to the limits."""
    from rbfm_sdk.hal.mock import MockBackend
    from rbfm_sdk.runtime.runner import RunConfig, Runtime

    cfg = RunConfig(hal="mock", worker="thread", duration_s=3.0, text="raise both arms")
    delivered = []
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        collect = rt.loop.replanner.collect

        def recording_collect(k):
            delivery, failure = collect(k)
            if delivery is not None:
                delivered.append((k, delivery.reply.k0, np.array(delivery.reply.chunk_w)))
            return delivery, failure

        rt.loop.replanner.collect = recording_collect
        rt.run()
    discarded = {e["tick"] for e in events(rt, "replan") if e.get("discarded")}
    delivered = [d for d in delivered if d[0] not in discarded]
    assert len(delivered) >= 4
    a = rt.recorder.arrays()
    active = np.flatnonzero(a["mode"] == Mode.ACTIVE)
    want = _expected_crossfade(delivered, a["tick"][active])
    newest_only = _expected_crossfade(delivered, a["tick"][active], latest=True)
    assert np.abs(want - newest_only).max() > 1e-4  # the chunks disagree: the blend shows
    np.testing.assert_allclose(a["reference"][active, 7:], want, atol=1e-9)
    np.testing.assert_allclose(a["command_q"][active],
                               np.clip(want, robot.q_min, robot.q_max), atol=1e-9)


@pytest.mark.parametrize(("fault", "kind"), [(MockFault.FALL, "fall"),
                                             (MockFault.NAN_STATE, "non_finite_state"),
                                             (MockFault.MOTOR_ERROR, "fault_flags")])
def test_hal_faults_damp_on_the_tick_they_appear(robot, models, fault, kind):
    rt, s = mock_run(robot, models, faults=((fault, 81, 1),))  # read 0 warms the tracker:
    assert s["final_mode"] == "DAMPING" and s["fault_kinds"] == [kind]  # read 81 = tick 80
    damp = [e for e in events(rt, "state") if e["to"] == "DAMPING"][0]
    assert damp["tick"] == 80  # damped on the tick the fault appeared: 0 ticks to react
    assert s["falls"] == (1 if fault is MockFault.FALL else 0)


def test_a_short_hal_read_timeout_is_ridden_out(robot, models):
    rt, s = mock_run(robot, models, faults=((MockFault.READ_TIMEOUT, 80, 3),))
    assert s["faults"] == 0 and "ACTIVE->STOPPING" in s["transitions"]
    assert len(events(rt, "hal_read_error")) == 1


def test_a_long_hal_read_timeout_damps_after_stale_state_s(robot, models):
    rt, s = mock_run(robot, models, faults=((MockFault.READ_TIMEOUT, 81, 1000),))
    assert s["fault_kinds"] == ["stale_state"]
    damp = [e for e in events(rt, "state") if e["to"] == "DAMPING"][0]
    assert damp["tick"] - 80 == 5  # 6th tick without state: 0.12 s > 0.1 s


@pytest.mark.parametrize(("fault", "message"), [("raise", "injected failure"),
                                                ("nan", "non-finite")])
def test_planner_failures_hold_then_damp(robot, models, fault, message):
    from dataclasses import replace

    bad = replace(models, fault=fault, fault_after=2)
    rt, s = mock_run(robot, bad, duration_s=4.0)
    fails = events(rt, "planner_failure")
    assert fails and message in fails[0]["detail"]
    assert "ACTIVE->HOLD" in s["transitions"] and s["final_mode"] == "DAMPING"
    assert s["fault_kinds"] == ["planner_starvation"]
    hold = [e for e in events(rt, "state") if e["to"] == "HOLD" and e["from"] == "ACTIVE"][0]
    damp = [e for e in events(rt, "state") if e["to"] == "DAMPING"][0]
    assert damp["tick"] - hold["tick"] == 50  # starvation_damping_s = 1 s
    assert rt.recorder.arrays()["mode"][-1] == Mode.DAMPING


def test_a_planner_timeout_is_a_failure(robot, models):
    from dataclasses import replace

    slow = replace(models, fault="sleep", fault_after=1, sleep_s=1.0)
    rt, s = mock_run(robot, slow, duration_s=2.0,
                     replan=ReplanConfig(lockstep_timeout_s=0.2, lockstep_latency_ticks=2))
    assert any("no reply within 0.2 s" in e["detail"] for e in events(rt, "planner_failure"))
    assert s["final_mode"] == "DAMPING"


def test_run_directory_is_written(robot, models, tmp_path):
    out = tmp_path / "run"
    rt, s = mock_run(robot, models, out_dir=str(out), text="walk forward")
    assert sorted(p.name for p in out.iterdir()) == ["events.jsonl", "run.mcap",
                                                     "summary.json", "ticks.npz", "timing.png"]
    summary = json.loads((out / "summary.json").read_text())
    for key in ("deadline_misses", "lateness_ms", "planner_latency_ms", "replans", "faults",
                "falls", "frames_dropped"):
        assert key in summary
    ticks = np.load(out / "ticks.npz")
    assert ticks["measured"].shape == (s["ticks"], 36)
    assert ticks["reference"].shape == (s["ticks"], 36) and ticks["command_q"].shape[1] == 29
    kinds = {json.loads(line)["kind"] for line in (out / "events.jsonl").read_text().splitlines()}
    assert {"state", "replan"} <= kinds


def test_interrupt_stops_in_a_controlled_way_and_still_writes(robot, models, tmp_path):
    from rbfm_sdk.hal.mock import MockBackend
    from rbfm_sdk.runtime.runner import RunConfig, Runtime

    def interrupt():
        raise KeyboardInterrupt

    out = tmp_path / "run"
    cfg = RunConfig(hal="mock", worker="thread", duration_s=30.0, out_dir=str(out))
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        rt.loop.at(1.0, interrupt)
        s = rt.run()
    assert s["final_mode"] == "DAMPING" and "ACTIVE->STOPPING" in s["transitions"]
    assert s["ticks"] < 30 / 0.02 / 4
    assert (out / "summary.json").is_file()
