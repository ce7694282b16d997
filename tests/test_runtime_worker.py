"""The planner worker: its own (spawned) process by default, the same results as the
thread worker, failures that never crash the loop, cached text, and a loop that keeps
ticking in real time while the planner computes."""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
import pytest

from rbfm_sdk.errors import PlannerError
from rbfm_sdk.runtime.planner_worker import (
    PlanRequest,
    PlanServer,
    ProcessPlannerWorker,
    ThreadPlannerWorker,
)
from rbfm_sdk.runtime.replan import ReplanConfig
from tests.fixtures.models import FixtureModels, write_fixture_models
from tests.fixtures.runs import events, mock_run


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("fixture_models"), robot)


def test_process_and_thread_workers_give_the_same_lockstep_run(robot, models):
    a, sa = mock_run(robot, models, worker="process", duration_s=2.0, text="wave right hand")
    b, sb = mock_run(robot, models, worker="thread", duration_s=2.0, text="wave right hand")
    ra, rb = a.recorder.arrays(), b.recorder.arrays()
    np.testing.assert_array_equal(ra["reference"], rb["reference"])
    np.testing.assert_array_equal(ra["command_q"], rb["command_q"])
    assert sa["replans"] == sb["replans"] >= 3


def test_a_dead_planner_process_holds_then_damps(robot, models):
    dying = replace(models, fault="exit", fault_after=2)
    rt, s = mock_run(robot, dying, worker="process", duration_s=4.0)
    fails = events(rt, "planner_failure")
    assert len(fails) == 1 and "died (exit code 3)" in fails[0]["detail"]
    assert s["planner_dead"] and s["final_mode"] == "DAMPING"
    assert s["fault_kinds"] == ["planner_starvation"]


def test_a_planner_that_cannot_load_is_refused_at_start(tmp_path):
    worker = ProcessPlannerWorker(FixtureModels(directory=str(tmp_path / "missing")))
    worker.start()
    try:
        with pytest.raises(PlannerError, match="failed to load.*fixture_planner.pt"):
            worker.wait_ready(60.0)
    finally:
        worker.close()


def test_text_is_encoded_once_and_cached(models):
    planner, encoder = models.load_planner()
    server = PlanServer(planner, encoder)
    prefix = np.tile(np.concatenate([[0, 0, 0.78, 1, 0, 0, 0], np.zeros(29)]), (20, 1))
    for seq in range(3):
        reply = server.serve(PlanRequest(seq=seq, k0=0, prefix_w=prefix, text="bow",
                                         target_w=None, cmd_seq=0, seed=seq))
        assert reply.error is None and reply.chunk_w.shape == (40, 36)
    assert encoder.calls == 1


def test_the_loop_keeps_ticking_in_real_time_while_the_planner_computes(robot, models):
    """A planner that takes 0.4 s per chunk: requests stay in flight for ~20 ticks (tick
    indices are absolute) and the loop executes those ticks meanwhile instead of waiting."""
    slow = replace(models, fault="sleep", fault_after=1, sleep_s=0.4)
    rt, s = mock_run(robot, slow, lockstep=False, duration_s=2.5,
                     replan=ReplanConfig(timeout_s=2.0))
    reps = [e for e in events(rt, "replan") if not e["warmup"]]
    assert reps
    ticks = rt.recorder.arrays()["tick"]
    for e in reps:
        assert e["latency_ticks"] >= 15  # 0.4 s of planning = 20 ticks
        ran = np.count_nonzero((ticks > e["k0"]) & (ticks < e["tick"]))
        assert ran >= e["latency_ticks"] // 2  # executed, not skipped while waiting
    # asked 10 frames ahead with 20 ticks of latency, the buffer runs dry: HOLD bridges it
    assert s["starvations"] >= 1 and s["faults"] == 0


def test_thread_worker_reports_load_errors(tmp_path):
    worker = ThreadPlannerWorker(FixtureModels(directory=str(tmp_path / "missing")))
    worker.start()
    with pytest.raises(PlannerError, match="failed to load"):
        worker.wait_ready(10.0)
    worker.close()


def test_lockstep_latency_can_be_measured_instead_of_fixed(robot, models):
    slow = replace(models, fault="sleep", fault_after=0, sleep_s=0.1)
    rt, s = mock_run(robot, slow, duration_s=2.0,
                     replan=ReplanConfig(lockstep_latency_ticks=None, timeout_s=2.0))
    for e in events(rt, "replan"):
        assert e["latency_ticks"] >= 5  # ceil(0.1 s / 0.02 s) at least
        assert e["latency_ticks"] == max(1, int(np.ceil(e["compute_s"] / 0.02)))
        assert e["dropped"] == e["latency_ticks"] - 1


@pytest.mark.parametrize("kind", [ProcessPlannerWorker, ThreadPlannerWorker])
def test_stop_lets_the_worker_end_without_waiting_and_close_then_joins(kind, models):
    """``stop()`` (what the runtime calls before it writes the run directory) returns at
    once and the worker ends by itself; a second ``stop()`` and ``close()`` after it are
    harmless."""
    worker = kind(models)
    worker.start()
    worker.wait_ready(60.0)
    assert worker.alive
    worker.stop()
    worker.stop()
    deadline = time.monotonic() + 10.0
    while worker.alive and time.monotonic() < deadline:
        time.sleep(0.02)
    assert not worker.alive  # ended on its own, before any close()
    worker.close()


def test_a_request_that_carries_its_embedding_is_planned_without_the_encoder(models):
    """The runtime encodes on the command side: the request's embedding is what the planner
    plans with, and the worker's encoder is never called (a bare text still works)."""
    planner, encoder = models.load_planner()
    server = PlanServer(planner, encoder)
    prefix = np.tile(np.concatenate([[0, 0, 0.78, 1, 0, 0, 0], np.zeros(29)]), (20, 1))
    emb = encoder.encode("bow")
    encoder.calls = 0
    given = server.serve(PlanRequest(seq=1, k0=0, prefix_w=prefix, text="bow", target_w=None,
                                     cmd_seq=0, seed=1, text_emb=emb))
    assert given.error is None and encoder.calls == 0
    other = server.serve(PlanRequest(seq=1, k0=0, prefix_w=prefix, text="bow", target_w=None,
                                     cmd_seq=0, seed=1, text_emb=-emb))
    bare = server.serve(PlanRequest(seq=1, k0=0, prefix_w=prefix, text="bow", target_w=None,
                                    cmd_seq=0, seed=1))
    assert encoder.calls == 1
    np.testing.assert_array_equal(given.chunk_w, bare.chunk_w)
    assert not np.array_equal(given.chunk_w, other.chunk_w)  # the embedding is what counts
