"""The ``no-ego-reset`` ablation (``ReplanConfig.frame = "start"``): the planner plans in the
heading frame fixed at the episode's start, not in the newest measured frame's. These tests
look at what the planner is given: under ``ego`` a prefix far from the start reaches it at
its own origin; under ``start`` it reaches it where it is, seen from the start frame."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.bench.engine import BatchedEngine
from rbfm_sdk.bench.suite import cases, run_config
from rbfm_sdk.motion import JOINTS, ROOT_POS, ROOT_QUAT
from rbfm_sdk.runtime.planner_worker import PlannerWorker, PlanReply, PlanRequest, PlanServer
from rbfm_sdk.runtime.replan import ReplanConfig, Replanner
from rbfm_sdk.runtime.runner import RunConfig
from tests.fixtures.models import write_fixture_models


class SpyPlanner:
    """Records each prefix it is given; its chunk holds the newest given frame."""

    prefix_len, chunk_len, text_dim = 20, 40, 16

    def __init__(self) -> None:
        self.seen: list[np.ndarray] = []

    def plan(self, prefix_h, text_emb, target_h, seed=0):
        self.seen.append(np.array(prefix_h))
        return np.tile(prefix_h[-1], (self.chunk_len, 1))


class Collect(PlannerWorker):
    """A worker that keeps the requests (served by hand below)."""

    def __init__(self) -> None:
        super().__init__()
        self.ready = True
        self.requests: list[PlanRequest] = []

    def start(self) -> None: ...

    def submit(self, req: PlanRequest) -> None:
        self.requests.append(req)

    def poll(self, timeout_s: float = 0.0) -> PlanReply | None:
        return None

    @property
    def alive(self) -> bool:
        return True

    def close(self) -> None: ...


def _prefix(robot, x: float, y: float, yaw: float) -> np.ndarray:
    f = np.zeros((20, 36))
    f[:, 0] = x + 0.01 * np.arange(20) * np.cos(yaw)
    f[:, 1] = y + 0.01 * np.arange(20) * np.sin(yaw)
    f[:, 2] = 0.78
    f[:, ROOT_QUAT] = math3d.from_yaw(np.full(20, yaw))
    f[:, JOINTS] = robot.default_q
    return f


def _plan_two(robot, frame: str) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Two requests of one episode, the first near the start, the second 11 m away and
    turned; what the planner saw and the world chunks it returned."""
    worker = Collect()
    rp = Replanner(worker, ReplanConfig(frame=frame), dt_s=0.02, lockstep=True)
    first = _prefix(robot, 0.4, -0.3, 0.3)
    far = _prefix(robot, 10.0, 5.0, 1.9)
    for k0, p in ((0, first), (500, far)):
        rp.submit(k0, p, None, None, 0)
        rp._in_flight = None  # answered (by hand, below)
    planner = SpyPlanner()
    server = PlanServer(planner, None)
    replies = [server.serve(r) for r in worker.requests]
    assert all(r.error is None for r in replies)
    return planner.seen, [r.chunk_w for r in replies], first


def test_ego_plans_every_request_at_the_planners_origin(robot):
    seen, chunks, _ = _plan_two(robot, "ego")
    for s in seen:
        np.testing.assert_allclose(s[-1, :2], 0.0, atol=1e-12)
        assert float(math3d.yaw(s[-1, ROOT_QUAT])) == pytest.approx(0.0, abs=1e-12)
    assert np.all(np.isfinite(chunks[1]))


def test_start_plans_a_far_prefix_where_it_is_seen_from_the_start(robot):
    seen, chunks, first = _plan_two(robot, "start")
    origin, yaw = math3d.heading_frame(first[-1, ROOT_POS], first[-1, ROOT_QUAT])
    far = _prefix(robot, 10.0, 5.0, 1.9)
    # the first request: the start frame is its own newest frame, as under ego
    np.testing.assert_allclose(seen[0][-1, :2], 0.0, atol=1e-12)
    # the second: not moved to the origin, but into the (fixed) start frame
    np.testing.assert_allclose(seen[1], math3d.frames_to_heading(far, origin, yaw),
                               atol=1e-12)
    assert np.linalg.norm(seen[1][-1, :2]) == pytest.approx(
        np.linalg.norm(far[-1, :2] - first[-1, :2]), rel=1e-9)
    assert float(math3d.yaw(seen[1][-1, ROOT_QUAT])) == pytest.approx(1.9 - 0.3, abs=1e-9)
    # either way the chunk comes back in the world frame (the spy holds the newest frame)
    np.testing.assert_allclose(chunks[1][0, ROOT_POS], far[-1, ROOT_POS], atol=1e-9)


def test_the_frame_setting_is_validated():
    with pytest.raises(ValueError, match=r"ReplanConfig.frame = 'world': valid: 'ego', "
                                         r"'start'"):
        ReplanConfig(frame="world")
    assert ReplanConfig().frame == "ego"


def test_no_ego_reset_is_closed_with_the_planning_frame_changed():
    case = cases(1, 3, pushes=True, duration_s=2.0)[0]
    closed, ablated = (run_config(s, case, 2.0, None) for s in ("closed", "no-ego-reset"))
    assert closed.replan.frame == "ego" and ablated.replan.frame == "start"
    assert RunConfig(**{**ablated.__dict__, "replan": closed.replan}) == closed


def test_the_engine_carries_the_start_frame_to_the_planner(robot, tmp_path):
    """A short walk on the batched engine with the fixture models: under ``start`` every
    request carries the first request's newest frame, which is the first measured frame
    (the history repeats it), and the walk's later prefixes reach the planner off its
    origin; under ``ego`` none carries a frame and every prefix starts at the origin."""
    models = write_fixture_models(tmp_path, robot)
    engine = BatchedEngine(models, robot=robot)
    engine._load(1)
    assert engine._pool is not None
    served: list[PlanRequest] = []
    seen: list[np.ndarray] = []
    server = engine._pool.server
    inner_serve, inner_plan = server.serve, server.planner.plan

    def serve(req: PlanRequest) -> PlanReply:
        served.append(req)
        return inner_serve(req)

    def plan(prefix_h, *a, **kw):
        seen.append(np.array(prefix_h))
        return inner_plan(prefix_h, *a, **kw)

    server.serve, server.planner.plan = serve, plan  # type: ignore[method-assign]
    base = RunConfig(hal="mujoco", worker="thread", duration_s=1.5, text="walk forward")
    for frame in ("ego", "start"):
        served.clear()
        seen.clear()
        ep, = engine.run([RunConfig(**{**base.__dict__,
                                       "replan": ReplanConfig(seed=1, frame=frame)})])
        assert len(served) >= 3
        first_measured = ep.recorder.arrays()["measured"][0]
        if frame == "ego":
            assert all(r.frame_w is None for r in served)
            assert max(np.abs(s[-1, :2]).max() for s in seen) < 1e-9
        else:
            for r in served:
                np.testing.assert_array_equal(r.frame_w, served[0].prefix_w[-1])
            np.testing.assert_array_equal(served[0].prefix_w[-1], first_measured)
            assert max(np.abs(s[-1, :2]).max() for s in seen) > 1e-3
