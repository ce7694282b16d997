"""The Localization facade end to end: emulated trackers → calibration → filters → poses at
tick times, in lockstep (deterministic) and over real TCP."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.hal.types import RootPose
from rbfm_sdk.localization.client import Received
from rbfm_sdk.localization.config import load_localization_config
from rbfm_sdk.localization.emulator import (
    Dropout,
    Impairments,
    ScriptedPelvis,
    ScriptedScene,
    TrackerRig,
)
from rbfm_sdk.localization.servers import EmulatorServer, ServerConfig
from rbfm_sdk.localization.service import EmulatedSource, Localization
from rbfm_sdk.localization.so3 import Transform, quat_angle
from rbfm_sdk.localization.targets import parse_target_spec

DT_S = 0.02


@pytest.fixture(scope="module")
def cfg():
    return load_localization_config()


def _scene(cfg, pelvis=None, target="circle:radius=1,period=20"):
    rig = TrackerRig(Transform.of([1.5, -2.0, 0.0], math3d.from_yaw(-0.8)), cfg.root.mount)
    return ScriptedScene(rig, pelvis or ScriptedPelvis(), parse_target_spec(target), t0_s=0.0)


def _lockstep(cfg, scene, imp):
    return Localization(cfg, EmulatedSource(scene, ["pelvis", "hand"], imp))


def test_lockstep_poses_track_the_truth(cfg):
    scene = _scene(cfg)
    loc = _lockstep(cfg, scene, dataclasses.replace(cfg.emulator, seed=3))
    assert loc.root_pose_at(0.0) is None and loc.target_at(0.0) is None  # not calibrated
    pos_err, rot_err, tgt_err = [], [], []
    for k in range(1, 500):  # 10 s: standing, then walking the circle
        t = k * DT_S
        root = loc.root_pose_at(t)
        target = loc.target_at(t)
        if k < 25:
            continue
        assert isinstance(root, RootPose) and not root.ground_truth
        (p, q), h = scene.truth(t)
        pos_err.append(np.linalg.norm(root.pos_m - p))
        rot_err.append(quat_angle(root.quat_wxyz, q))
        tgt_err.append(np.linalg.norm(target - h))
        np.testing.assert_allclose(loc.target_in_heading(t, root),
                                   math3d.point_to_heading(target, *math3d.heading_frame(
                                       root.pos_m, root.quat_wxyz)))
    st = loc.status(t)
    assert st.calibrated and not st.root_stale and not st.target_stale
    assert np.sqrt(np.mean(np.square(pos_err))) < 0.012  # noise 5 mm, latency 10 ms
    assert np.max(pos_err) < 0.03
    assert np.degrees(np.max(rot_err)) < 2.0
    assert np.sqrt(np.mean(np.square(tgt_err))) < 0.012
    assert st.used > 1500 and st.unknown == 0


def test_a_one_second_dropout_pauses_the_target_and_holds_the_root(cfg):
    imp = dataclasses.replace(cfg.emulator, outlier_prob=0.0,
                              dropouts=(Dropout(start_s=4.0, duration_s=1.0),))
    scene = _scene(cfg)
    loc = _lockstep(cfg, scene, imp)
    outputs, errors, stale_at, back_at = [], [], None, None
    for k in range(1, 400):
        t = k * DT_S
        root = loc.root_pose_at(t)
        if t < 1.0:
            continue
        assert root is not None  # never disappears once calibrated
        outputs.append(root.pos_m)
        errors.append((t, np.linalg.norm(root.pos_m - scene.truth(t)[0][0])))
        st = loc.status(t)
        if st.root_stale and stale_at is None:
            stale_at = t
            assert loc.target_at(t) is None  # reaching pauses
        if stale_at is not None and back_at is None and not st.root_stale:
            back_at = t
    # the last sample before the gap is stamped 3.99 s: stale 0.1 s later, back on the
    # first tick after the first sample since 5.0 s arrived (10 ms latency + jitter)
    assert 4.08 <= stale_at <= 4.12
    assert 5.0 < back_at <= 5.04
    steps = np.linalg.norm(np.diff(outputs, axis=0), axis=1)
    assert steps.max() < 0.04  # walking 0.31 m/s: 6 mm per tick; the recovery is eased
    assert max(e for t, e in errors if 4.5 < t < 5.0) > 0.1  # held while walking blind
    assert max(e for t, e in errors if t > back_at + 0.3) < 0.02  # eased back onto the truth
    assert loc.target_at(t) is not None


def test_invalid_and_unknown_samples_are_counted(cfg):
    gap = Dropout(start_s=0.5, duration_s=0.1, trackers=("hand",))
    imp = Impairments(latency_s=0.0, jitter_s=0.0, invalid_during_dropout=True, dropouts=(gap,))
    scene = _scene(cfg)
    src = EmulatedSource(lambda t: {**scene(t), "foot": scene(t)["hand"]},
                         ["pelvis", "hand", "foot"], imp, t0_s=0.0)
    loc = Localization(cfg, src)
    st = loc.status(1.0)
    assert st.invalid == 10 and st.unknown == 101 and st.calibrated


class _ShiftedClock:
    """A sender whose clock reads ours + 1000 s (a separate laptop): stamps shifted, arrival
    times in our clock."""

    def __init__(self, src: EmulatedSource) -> None:
        self.src = src

    def start(self):
        return self

    def drain(self, now_s=None):
        return [Received(r.sample, now_s) for r in self.src.drain(now_s + 1000.0)]

    def close(self):
        pass


@pytest.mark.parametrize("mode", ["source", "offset"])
def test_clock_sync_offset_estimates_a_foreign_clock(cfg, mode):
    scene = _scene(cfg)
    scene.t0_s = 1000.0
    stream = dataclasses.replace(cfg.stream, clock_sync=mode)
    src = _ShiftedClock(EmulatedSource(scene, ["pelvis", "hand"], cfg.emulator, t0_s=1000.0))
    loc = Localization(dataclasses.replace(cfg, stream=stream), src)
    for k in range(1, 300):
        loc.update(k * DT_S)
    st = loc.status(300 * DT_S)
    if mode == "source":  # stamps 1000 s in the future: the poses look 1000 s ahead
        assert st.root_age_s < -900
    else:  # offset found (min network delay folded in): fresh
        assert 0.0 <= st.root_age_s < 0.05 and not st.root_stale


def test_over_tcp(cfg):
    """Emulator server → TcpPoseClient → Localization, in real time on 127.0.0.1."""
    scene = _scene(cfg, pelvis=ScriptedPelvis(still_s=1e6), target="static:x=1,y=0.5,z=1")
    scene.t0_s = None  # the server's first capture
    server = EmulatorServer(ServerConfig(), scene, ["pelvis", "hand"], cfg.emulator,
                            duration_s=60.0)
    with server:
        loc = Localization.tcp(cfg, port=server.port)
        with loc:
            deadline = time.monotonic() + 20.0
            while loc.root_pose_at(time.monotonic()) is None and time.monotonic() < deadline:
                time.sleep(0.01)
            assert loc.status(time.monotonic()).calibrated  # a root pose implies calibration
            while loc.target_at(time.monotonic()) is None and time.monotonic() < deadline:
                time.sleep(0.01)
            time.sleep(0.3)  # let the filters settle a little
            root = target = None
            while (root is None or target is None) and time.monotonic() < deadline:
                now = time.monotonic()  # (target_at is None while a stalled CPU makes it stale)
                root, target = loc.root_pose_at(now), loc.target_at(now)
        assert loc.source.stats().malformed == 0  # type: ignore[attr-defined]
    assert root is not None and target is not None
    (p, q), h = scene.truth(now)
    np.testing.assert_allclose(root.pos_m, p, atol=0.02)
    assert quat_angle(root.quat_wxyz, q) < np.radians(2.0)
    np.testing.assert_allclose(target, h, atol=0.03)


def test_root_source_adapter_for_the_control_loop(cfg, robot):
    from rbfm_sdk.hal.mock import MockBackend

    scene = _scene(cfg)
    loc = _lockstep(cfg, scene, cfg.emulator)
    source = loc.root_source(robot.initial_root_pos_m[2])
    with MockBackend(robot) as backend:
        state = backend.read_state()
        before = source(state)  # not calibrated yet: the footprint origin, IMU orientation
        np.testing.assert_allclose(before.pos_m, [0.0, 0.0, robot.initial_root_pos_m[2]])
        np.testing.assert_allclose(before.quat_wxyz, state.imu_quat_wxyz)
        backend.advance(1.0)
        state = backend.read_state()
    after = source(state)  # the localised pelvis at the state's timestamp
    assert not after.ground_truth
    np.testing.assert_allclose(after.pos_m, scene.truth(state.timestamp_s)[0][0], atol=0.02)
