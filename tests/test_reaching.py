"""Moving-target reaching through the runtime: localisation in the loop (lockstep emulated
trackers on the real MuJoCo emulator), the target in each replan's heading frame, a 1 s
stream loss, and the success metric on the emulator's ground-truth bodies."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.localization.emulator import Dropout
from rbfm_sdk.localization.targets import parse_target_spec
from rbfm_sdk.motion import ROOT_POS, ROOT_QUAT
from rbfm_sdk.runtime.reaching import GroundTruth, ReachingConfig
from rbfm_sdk.runtime.runner import RunConfig, Runtime
from rbfm_sdk.training.ik import G1Kinematics
from tests.fixtures.models import FixtureModels, write_fixture_models

CIRCLE = "circle:radius=1,period=20"
ARMS = slice(15, 29)


class TargetArmsPlanner:
    """The fixture planner, and its arms follow the target's distance in the heading frame
    (``default + 0.5·tanh(3·(d − 1 m))``), so that a wrong target or a jump of the root
    estimate shows in the commanded joints; without a target they hold the prefix's last
    arm pose (reaching pauses). Records every call's ``(seed, target_h)``."""

    def __init__(self, inner, log: list, default_arms: np.ndarray) -> None:
        self.inner, self.log, self.default_arms = inner, log, default_arms
        self.prefix_len, self.chunk_len, self.text_dim = (inner.prefix_len, inner.chunk_len,
                                                          inner.text_dim)

    def plan(self, prefix_h, text_emb, target_h, seed: int = 0) -> np.ndarray:
        self.log.append((seed, None if target_h is None else np.array(target_h)))
        chunk = self.inner.plan(prefix_h, text_emb, target_h, seed)
        last = prefix_h[-1, 7:][ARMS]
        goal = last if target_h is None else self.default_arms + 0.5 * np.tanh(
            3.0 * (np.linalg.norm(target_h[:2]) - 1.0))
        i = np.arange(1, self.chunk_len + 1)[:, None]
        chunk[:, 7:][:, ARMS] = last + (goal - last) * (1.0 - np.exp(-i / 10.0))
        return chunk


@dataclass(frozen=True, kw_only=True)
class RecordingModels(FixtureModels):
    default_arms: tuple[float, ...] = ()
    calls: list = field(default_factory=list, compare=False)

    def load_planner(self):
        planner, encoder = super().load_planner()
        return TargetArmsPlanner(planner, self.calls, np.array(self.default_arms)), encoder


@pytest.fixture(scope="module")
def fixture_dir(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("reach_models"), robot)


def reach_run(robot, fixture_dir, reaching: ReachingConfig, duration_s: float = 4.0, *,
              plain: bool = False):
    """A lockstep MuJoCo run with the recording planner (``plain``: the fixture's own)."""
    models = RecordingModels(**{k: getattr(fixture_dir, k) for k in ("directory", "kp", "kd")},
                             default_arms=tuple(robot.default_q[ARMS]))
    if plain:
        models = fixture_dir
    cfg = RunConfig(hal="mujoco", worker="thread", duration_s=duration_s, reaching=reaching)
    with Runtime(cfg, models, robot=robot) as rt:
        summary = rt.run()
    return rt, summary, getattr(models, "calls", None)


def _requests(rt, calls, seed0: int = 0) -> list[tuple[int, np.ndarray | None]]:
    """(k0, target_h) of every delivered request."""
    k0 = {e["seq"]: e["k0"] for e in rt.recorder.events if e["kind"] == "replan"}
    return [(k0[s - seed0], t) for s, t in calls if s - seed0 in k0]


def test_the_target_enters_each_replan_in_its_heading_frame_from_localisation(robot,
                                                                            fixture_dir):
    rt, s, calls = reach_run(robot, fixture_dir, ReachingConfig(target=CIRCLE, seed=1))
    a, log = rt.recorder.arrays(), rt.reach.arrays()
    assert s["falls"] == 0 and s["final_mode"] == "DAMPING"
    r = s["reaching"]
    assert r["localization"] == "emulated" and r["stream"]["calibrated"]
    # no plan (the robot holds its pose) until the world frame is anchored: 20 still samples
    (cal,) = [e for e in rt.recorder.events if e["kind"] == "localization_calibrated"]
    replans = [e for e in rt.recorder.events if e["kind"] == "replan"]
    assert 0.2 <= cal["run_time_s"] <= 0.26 and replans[0]["k0"] == cal["tick"]
    # the loop's root is the filtered stream: close to the truth, but not the truth
    assert rt.reach._last[1].ground_truth is False
    err = log["root_err_m"][log["t_s"] > 0.5]
    assert 0.0005 < np.sqrt(np.mean(err ** 2)) < 0.015
    # each request's target: the circle at that tick, in the heading frame of the newest
    # measured frame of its prefix; one static target per replan
    path = parse_target_spec(CIRCLE)
    reqs = [(k0, t) for k0, t in _requests(rt, calls) if k0 * 0.02 > 0.5]
    assert len(reqs) >= 4 and all(t is not None for _, t in reqs)
    for k0, target_h in reqs:
        frame = a["measured"][np.flatnonzero(a["tick"] == k0)[0]]
        origin, yaw = math3d.heading_frame(frame[ROOT_POS], frame[ROOT_QUAT])
        expected = math3d.point_to_heading(path.position_at(k0 * 0.02), origin, yaw)
        np.testing.assert_allclose(target_h, expected, atol=0.03)
    steps = np.linalg.norm(np.diff([t for _, t in reqs], axis=0), axis=1)
    assert steps.min() > 0.05  # ≥ 0.5 s apart on a 0.31 m/s circle


def test_localisation_off_feeds_the_ground_truth_and_the_scripted_target(robot, fixture_dir):
    rt, s, calls = reach_run(robot, fixture_dir,
                             ReachingConfig(target=CIRCLE, localization="off"), 2.0)
    a = rt.recorder.arrays()
    assert s["reaching"]["localization"] == "off" and "stream" not in s["reaching"]
    assert rt.reach._last[1].ground_truth is True
    path, truth = parse_target_spec(CIRCLE), rt.reach.truth
    for k0, target_h in _requests(rt, calls):
        frame = a["measured"][np.flatnonzero(a["tick"] == k0)[0]]
        origin, yaw = math3d.heading_frame(frame[ROOT_POS], frame[ROOT_QUAT])
        expected = math3d.point_to_heading(truth.to_world(path.position_at(k0 * 0.02)),
                                           origin, yaw)
        np.testing.assert_allclose(target_h, expected, atol=1e-9)


def test_a_one_second_dropout_pauses_reaching_without_a_jump_and_it_resumes(robot,
                                                                            fixture_dir):
    gap = ReachingConfig(target=CIRCLE, seed=2, dropouts=(Dropout(start_s=2.0, duration_s=1.0),))
    rt, s, calls = reach_run(robot, fixture_dir, gap, 5.0)
    r = s["reaching"]
    assert s["falls"] == 0 and s["faults"] == 0
    (loss,) = r["losses"]
    # stale 0.1 s after the last sample (1.99 s + latency); back after 3.0 s
    assert 2.06 <= loss["start_s"] <= 2.16 and 3.0 < loss["end_s"] <= 3.1
    assert 0.85 <= r["target_lost_s"] <= 1.05
    reqs = _requests(rt, calls)
    during = [t for k0, t in reqs if loss["start_s"] < k0 * 0.02 < loss["end_s"]]
    assert during and all(t is None for t in during)  # reaching paused: text-only requests
    after = [t for k0, t in reqs if k0 * 0.02 >= loss["end_s"]]
    assert after and after[0] is not None  # and resumed at the next replan
    assert loss["first_request_with_target_s"] <= loss["end_s"] + 0.7
    # no jump: every per-tick change of the commanded joints, in the loss and 0.5 s after,
    # is a chunk transition of the normal size: half the disagreement of two chunks, here
    # the text-only plan holding the measured (sagging) arms against the target-following
    # one, as large as the 0.018 rad transitions elsewhere within 1.5x. A wrong target on
    # the loss (zeros) moves the arms by 0.5 rad and topples the robot.
    assert loss["max_joint_step_rad"] <= 1.5 * loss["max_joint_step_elsewhere_rad"]
    assert loss["max_joint_step_rad"] < 0.03
    assert loss["max_joint_step_elsewhere_rad"] < 0.05


def test_success_metric_on_the_ground_truth_palms(robot, fixture_dir):
    """A static target at the right palm of the standing robot is reached at once; one
    1 m in front is never reached (the fixture planner and tracker do not reach or walk)."""
    kin = G1Kinematics(robot)
    rt, s, _ = reach_run(robot, fixture_dir,
                         ReachingConfig(target="static:x=1.0,y=0,z=0.9"), 1.5, plain=True)
    log = rt.reach.arrays()
    assert s["reaching"]["success"] is False and s["reaching"]["first_reach_s"] is None
    assert s["reaching"]["min_distance_m"] > 0.5
    # the emulator's bodies agree with forward kinematics of the measured state
    frame = rt.recorder.arrays()["measured"][-1]
    kin.set_frame(frame)
    np.testing.assert_allclose(log["ee_w"][-1], kin.hand_pos(int(log["side"][-1])), atol=0.01)
    palm = log["ee_w"][log["side"] == 1][0]
    rt, s, _ = reach_run(robot, fixture_dir, ReachingConfig(
        target=f"static:x={palm[0]:.4f},y={palm[1]:.4f},z={palm[2]:.4f}", radius_m=0.05), 1.5,
        plain=True)
    r = s["reaching"]
    assert r["success"] is True and r["first_reach_s"] == 0.0 and r["localization"] == "off"
    assert r["time_within_s"] > 1.0 and set(rt.reach.arrays()["side"]) == {1}


def test_ground_truth_interpolates_between_reads_and_anchors_the_robot_world():
    from rbfm_sdk.hal.types import RootPose

    truth = GroundTruth()
    yaw = math3d.from_yaw(np.array(np.pi / 2))
    for t, x in ((1.0, 0.5), (1.02, 0.52)):
        truth.add(t, RootPose(pos_m=np.array([x, 2.0, 0.78]), quat_wxyz=yaw,
                              lin_vel_m_s=np.array([1.0, 0.0, 0.0]), ang_vel_rad_s=np.zeros(3),
                              ground_truth=True))
    np.testing.assert_allclose(truth.pose_at(1.01)[0], [0.51, 2.0, 0.78])
    np.testing.assert_allclose(truth.pose_at(1.5)[0], [0.57, 2.0, 0.78])  # 50 ms at most
    pos_rw, quat_rw = truth.to_robot_world(truth.pose_at(1.0))
    np.testing.assert_allclose(pos_rw, [0.0, 0.0, 0.78], atol=1e-12)
    np.testing.assert_allclose(abs(quat_rw[0]), 1.0, atol=1e-12)
    np.testing.assert_allclose(truth.to_world(np.array([1.0, 0.0, 0.9])), [0.5, 3.0, 0.9])
    assert truth.t0_s == 1.0


def test_real_time_emulated_localisation_streams_over_loopback_tcp(robot, fixture_dir):
    """In real time the emulated trackers are an EmulatorServer on 127.0.0.1 and the loop
    reads them through the TCP client (here on the mock HAL, paced by the wall clock)."""
    from rbfm_sdk.hal.mock import MockBackend

    cfg = RunConfig(hal="mock", lockstep=False, worker="thread", duration_s=1.5,
                    reaching=ReachingConfig(target=CIRCLE, localization="emulated"))
    with Runtime(cfg, fixture_dir, backend=MockBackend(robot), robot=robot) as rt:
        server = rt.reach.server
        assert server is not None and server.port > 0
        s = rt.run()
    r = s["reaching"]
    assert server.sent_lines > 100
    assert r["localization"] == "emulated" and r["stream"]["calibrated"]
    assert r["stream"]["used"] > 100 and r["requests_with_target"] >= 1
    assert r["root_error_rms_m"] < 0.02 and r["target_error_rms_m"] < 0.03
    assert rt.reach._last[1].ground_truth is False


def test_the_demo_bundle_reaches_a_moving_target_within_arm_reach(robot):
    """The shipped planner and tracker in the closed loop, with emulated localisation: the
    palm reaches a target circling in front of the robot (0.15 m radius, within arm's reach,
    so no step is needed) and the robot stays up (``benchmarks/bench_reaching.py`` with this
    target: first within 0.15 m at 1.7–3.5 s in ten 40 s runs, none fell)."""
    from rbfm_sdk.runtime.runner import resolve_bundle

    cfg = RunConfig(hal="mujoco", worker="thread", duration_s=8.0, text="reach the target",
                    reaching=ReachingConfig(target="circle:radius=0.15,period=20,cx=0.3,z=0.95",
                                            localization="emulated", seed=0))
    with Runtime(cfg, resolve_bundle(None), robot=robot) as rt:
        s = rt.run()
    assert s["faults"] == 0 and s["final_mode"] == "DAMPING"  # stopped at the end, not a fault
    r = s["reaching"]
    assert r["success"] is True and r["first_reach_s"] < 5.0, r
    assert r["localization"] == "emulated"
