"""Faults that used to go unseen or end too late, each end to end on a real part: the mock HAL
(a product feature), the real MuJoCo emulator, python-can's virtual bus, the DDS mapping on
synthetic messages. docs/fault_matrix.md cites these tests."""

from __future__ import annotations

import threading
import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from rbfm_sdk.hal.mock import MockBackend
from rbfm_sdk.runtime.runner import Push, RunConfig, Runtime
from rbfm_sdk.runtime.safety import SupervisorConfig
from tests.fixtures.models import FixtureModels, write_fixture_models


@pytest.fixture(scope="module")
def models(robot, tmp_path_factory):
    return write_fixture_models(tmp_path_factory.mktemp("fixture_models"), robot)


def damping(cmd) -> bool:
    return bool(np.all(cmd.kp_nm_per_rad == 0) and np.all(cmd.tau_ff_nm == 0))


# --------------------------------------------------------------------------- crash: damp first


def test_an_exception_escaping_a_tick_damps_before_any_clean_up(robot, models):
    """A push on the mock (which cannot push) raises ConfigError out of tick 50. The damping
    command must reach the motors before telemetry, the command server, the planner worker or
    the backend's own close run."""
    backend = MockBackend(robot)
    cfg = RunConfig(hal="mock", worker="thread", duration_s=3.0, port=0,
                    pushes=(Push(t_s=1.0),))
    order: list[tuple[str, bool]] = []

    def spy(obj: Any, name: str) -> None:
        inner = getattr(obj, name)

        def wrapped(*a: Any, **k: Any) -> Any:  # the motors' last command when it is called
            order.append((name, damping(backend.commands[-1])))
            return inner(*a, **k)
        setattr(obj, name, wrapped)

    with pytest.raises(Exception, match="cannot push"):
        with Runtime(cfg, models, backend=backend, robot=robot) as rt:
            assert rt.server is not None and rt.worker is not None
            for obj, name in ((rt.recorder, "finish"), (rt.server, "close"),
                              (rt.worker, "close"), (backend, "close")):
                spy(obj, name)
            rt.run()
    calls = [name for name, _ in order]
    assert calls[0] == "finish" and set(calls) == {"finish", "close"}
    assert all(damped for _, damped in order), order  # damped before every clean-up step
    stiff = [i for i, c in enumerate(backend.commands) if not damping(c)]
    assert damping(backend.commands[stiff[-1] + 1])  # the command after the last stiff one
    damped = [e for e in rt.recorder.events if e["kind"] == "damped"]
    assert damped and damped[0]["sent"] and "ConfigError" in damped[0]["reason"]


# --------------------------------------------------------------------------- watchdog


class HangingTracker:
    """The fixture tracker, until its ``hang_at``-th call in ACTIVE: then it blocks until the
    test sets ``release`` (a tracker that sleeps forever, as far as the loop can tell)."""

    def __init__(self, inner: Any, hang_at: int) -> None:
        self.inner, self.hang_at = inner, hang_at
        self.goal_offsets = inner.goal_offsets
        self.kp_nm_per_rad, self.kd_nm_s_per_rad = inner.kp_nm_per_rad, inner.kd_nm_s_per_rad
        self.calls = 0
        self.hung = threading.Event()
        self.release = threading.Event()
        self.hung_at_s = 0.0

    def reset(self, state, root) -> None:
        self.inner.reset(state, root)

    def act(self, state, root, goals):
        self.calls += 1
        if self.calls == self.hang_at:
            self.hung_at_s = time.monotonic()
            self.hung.set()
            self.release.wait(30.0)
        return self.inner.act(state, root, goals)


@dataclass
class HangingModels:
    base: FixtureModels
    tracker: Any = None

    def load_planner(self):
        return self.base.load_planner()

    def load_tracker(self):
        self.tracker = HangingTracker(self.base.load_tracker(), hang_at=20)
        return self.tracker


def run_until_hang(cfg: RunConfig, models: HangingModels, robot, backend=None,
                   sent=lambda b: b.last_command):
    """Run in a thread; once the tracker hangs, time how long until the motors get damping;
    then release the tracker and let the run end. Returns (seconds to damping, summary)."""
    box: dict[str, Any] = {}

    def main() -> None:
        try:
            with Runtime(cfg, models, backend=backend, robot=robot) as rt:
                box["rt"] = rt
                box["summary"] = rt.run()
        except BaseException as exc:  # pragma: no cover - reported below
            box["error"] = exc

    thread = threading.Thread(target=main, daemon=True)
    thread.start()
    t_damp = None
    deadline = time.monotonic() + 60.0
    while time.monotonic() < deadline and "error" not in box and thread.is_alive():
        tracker = models.tracker
        if tracker is not None and tracker.hung.is_set():
            rt = box["rt"]
            cmd = sent(rt.backend)
            if cmd is not None and damping(cmd):
                t_damp = time.monotonic() - tracker.hung_at_s
                break
            if time.monotonic() - tracker.hung_at_s > 2.0:
                break
        time.sleep(0.002)
    if models.tracker is not None:
        models.tracker.release.set()
    thread.join(30.0)
    assert "error" not in box, box.get("error")
    assert models.tracker is not None and models.tracker.hung.is_set(), (
        "the run ended before the tracker hung", box["summary"]["watchdog"],
        box["summary"]["fault_kinds"])
    return t_damp, box["summary"]


WATCHDOG = SupervisorConfig()  # the default: 3 periods with the loop's thread blocked


def check_watchdog(t_damp, summary, dt: float) -> None:
    assert t_damp is not None, "the motors never got damping while the tracker hung"
    # the bound (3 periods) of a blocked thread + the watchdog's poll (bound / 6) + this
    # test's poll and a loaded 2-core machine's scheduling; a missing watchdog never damps
    assert summary["watchdog"]["bound_s"] == pytest.approx(3 * dt)
    assert t_damp < 3 * dt * (1 + 1 / 6) + 0.2, t_damp
    assert "the loop's thread blocked" in summary["watchdog"]["tripped"]
    assert summary["watchdog"]["tripped"] and summary["watchdog"]["damp_sent"]
    assert summary["final_mode"] == "DAMPING" and "watchdog" in summary["fault_kinds"]


def test_watchdog_damps_a_hung_tracker_on_the_mock_hal_in_real_time(robot, models):
    backend = MockBackend(robot)
    hm = HangingModels(models)
    cfg = RunConfig(hal="mock", lockstep=False, worker="thread", duration_s=10.0,
                    supervisor=WATCHDOG)
    t_damp, summary = run_until_hang(cfg, hm, robot, backend,
                                     sent=lambda b: b.commands[-1] if b.commands else None)
    check_watchdog(t_damp, summary, robot.control_dt_s)
    # once latched, the command the loop wrote when the tracker came back was damping too
    hung_at = next(i for i, c in enumerate(backend.commands) if damping(c) and i > 10)
    assert all(damping(c) for c in backend.commands[hung_at:])


def test_watchdog_damps_a_hung_tracker_on_the_mujoco_emulator(robot, models):
    hm = HangingModels(models)
    cfg = RunConfig(hal="mujoco", lockstep=False, worker="thread", duration_s=10.0,
                    hal_options={"process": False}, supervisor=WATCHDOG)
    t_damp, summary = run_until_hang(cfg, hm, robot)
    check_watchdog(t_damp, summary, robot.control_dt_s)


def test_watchdog_is_off_in_lockstep_by_default_and_silent_on_a_healthy_run(robot, models):
    cfg = RunConfig(hal="mock", lockstep=False, worker="thread", duration_s=1.5,
                    supervisor=WATCHDOG)
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        s = rt.run()
    assert s["watchdog"]["tripped"] is None and s["faults"] == 0, s["watchdog"]
    cfg = RunConfig(hal="mock", worker="thread", duration_s=0.5)
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        assert rt.run()["watchdog"] is None
    assert SupervisorConfig().watchdog_ticks == 3  # the default bound: 60 ms, blocked


# --------------------------------------------------------------------------- gain bounds


@pytest.mark.parametrize(("joint", "kp", "match"), [
    (3, 1e9, r"tracker gains .*kp_nm_per_rad\[3\] \(left_knee_joint\) = 1e\+09: outside the "
             r"valid range \(0, 6950\]"),
    (20, 0.0, r"kp_nm_per_rad\[20\] \(left_wrist_pitch_joint\) = 0: .*divides by zero"),
])
def test_a_tracker_with_unbounded_or_zero_gains_is_refused_before_connect(robot, models,
                                                                           joint, kp, match):
    from dataclasses import replace

    from rbfm_sdk.errors import ConfigError

    gains = list(models.kp)
    gains[joint] = kp
    backend = MockBackend(robot)
    cfg = RunConfig(hal="mock", worker="thread", duration_s=1.0)
    with pytest.raises(ConfigError, match=match):
        with Runtime(cfg, replace(models, kp=tuple(gains)), backend=backend, robot=robot):
            pass
    assert not backend.commands  # never connected: the motors got nothing


def test_a_command_above_the_gain_bound_is_never_sent(robot):
    from rbfm_sdk.errors import CommandError
    from rbfm_sdk.hal import JointCommand

    kp = robot.kp.copy()
    kp[0] = robot.kp_max[0] * 1.01
    with MockBackend(robot) as mock:
        with pytest.raises(CommandError, match=r"kp_nm_per_rad\[0\] \(left_hip_pitch_joint\)"
                                               r" = 4444: outside the valid range \[0, 4400\]"):
            mock.write_command(JointCommand.position(robot, robot.default_q, kp=kp))
        assert mock.commands == []


# --------------------------------------------------------------------------- fall detection


def test_an_imu_tilt_beyond_the_limit_damps_without_a_root_pose(robot, models):
    """Hardware without a pelvis pose: the height check cannot run (root None), the IMU
    tilt is what sees the fall. The mock serves upright IMU states, then from read 81 (tick
    80) an IMU tilted 1.2 rad > tilt_max_rad 1.0."""
    from dataclasses import replace as dc_replace

    from rbfm_sdk import math3d
    from rbfm_sdk.hal import RobotState

    n = robot.n_joints
    upright = RobotState(timestamp_s=0.0, q_rad=robot.default_q.copy(), dq_rad_s=np.zeros(n),
                         tau_est_nm=np.zeros(n), imu_quat_wxyz=np.array([1.0, 0, 0, 0]),
                         gyro_rad_s=np.zeros(3), accel_m_s2=np.array([0, 0, 9.81]),
                         motor_temp_c=np.full(n, 35.0), root=None)
    tilted = dc_replace(upright, imu_quat_wxyz=math3d.from_axis_angle(np.array([0.0, 1, 0]),
                                                                       1.2))
    backend = MockBackend(robot, MockBackend.Options(script=[upright] * 81 + [tilted]))
    cfg = RunConfig(hal="mock", worker="thread", duration_s=3.0)
    with Runtime(cfg, models, backend=backend, robot=robot) as rt:
        s = rt.run()
    assert s["fault_kinds"] == ["fall"] and s["falls"] == 1
    fault = [e for e in rt.recorder.events if e["kind"] == "fault"][0]
    assert fault["tick"] == 80 and "pelvis z inf" in fault["detail"]  # height unknown
    assert "tilt 1.200 rad (max 1.0)" in fault["detail"] and fault["mode"] == "ACTIVE"
    assert damping(backend.commands[-2])  # the tick's own command was already damping


def _can_without_imu(robot):
    """A ``can`` backend on python-can virtual buses with motors that answer (a motor bank
    run apart, as real motors are) and no IMU: what a real CAN robot looks like to the host."""
    import uuid

    from rbfm_sdk.hal import create_backend
    from rbfm_sdk.hal.can_bank import MotorBank

    tag = uuid.uuid4().hex[:8]
    channels = tuple(f"imu-{tag}-can{i}" for i in range(4))
    bank = MotorBank(robot, MockBackend(robot), channels=channels)
    return bank, lambda: create_backend("can", robot, channels=channels)


def test_real_can_motors_without_an_imu_refuse_to_run_active(robot, models):
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.safety import Mode, Supervisor

    bank, make_can = _can_without_imu(robot)
    can = make_can()
    assert not can.has_imu
    cfg = RunConfig(hal="can", lockstep=False, worker="thread", duration_s=1.0)
    with pytest.raises(ConfigError, match="no IMU source.*could not see a fall.*refusing "
                                          "to run active"):
        with Runtime(cfg, models, backend=can, robot=robot):
            pass
    assert not can.connected  # refused before connect: no motor was enabled
    # the supervisor refuses too (for embedders that build their own loop), on real frames
    can = make_can()
    events = []
    sup = Supervisor(robot, emit=lambda kind, tick, **f: events.append((kind, f)))
    with bank, can:
        state = can.read_state()
        assert not state.imu and state.faults == 0
        sup.begin_tick(0)
        assert sup.check_state(state, can.clock_s())
        sup.engage(state)
        assert sup.mode is Mode.PASSIVE
        assert [k for k, _ in events] == ["engage_refused"]
        assert "no IMU source" in events[0][1]["detail"]


# --------------------------------------------------------------------------- localisation


def _pelvis_dropout_run(robot, models, start_s: float, duration_s: float):
    from rbfm_sdk.localization.emulator import Dropout
    from rbfm_sdk.runtime.reaching import ReachingConfig

    reaching = ReachingConfig(target="static:x=0.5,y=0.2,z=1.0", localization="emulated",
                              dropouts=(Dropout(start_s=start_s, duration_s=duration_s,
                                                trackers=("pelvis",)),))
    cfg = RunConfig(hal="mock", worker="thread", duration_s=5.0, reaching=reaching)
    with Runtime(cfg, models, backend=MockBackend(robot), robot=robot) as rt:
        s = rt.run()
    return rt, s


def test_pelvis_localisation_lost_holds_then_damps_after_the_bound(robot, models):
    """The real Localization service on the emulated trackers: the pelvis tracker goes
    silent at 1.5 s for good. The pose is held (stale after 0.1 s), the run goes on, and
    root_lost_damping_s = 1.5 s later the supervisor damps."""
    rt, s = _pelvis_dropout_run(robot, models, 1.5, 10.0)
    assert s["fault_kinds"] == ["localization_lost"] and s["final_mode"] == "DAMPING"
    lost = [e for e in rt.recorder.events if e["kind"] == "localization_lost"][0]
    fault = [e for e in rt.recorder.events if e["kind"] == "fault"][0]
    assert 1.5 <= lost["tick"] * 0.02 <= 1.5 + 0.2  # held 0.1 s after the last sample
    assert fault["tick"] - lost["tick"] == 75  # 1.5 s of 20 ms ticks
    assert "pelvis pose held (localisation lost) for 1.50 s" in fault["detail"]


def test_a_short_pelvis_dropout_is_ridden_out(robot, models):
    rt, s = _pelvis_dropout_run(robot, models, 1.5, 0.5)
    assert s["faults"] == 0 and s["transitions"][-1] == "STOPPING->DAMPING"
    kinds = [e["kind"] for e in rt.recorder.events]
    assert kinds.count("localization_lost") == 1 and kinds.count("localization_recovered") == 1


# --------------------------------------------------------------------------- tracker exception


class RaisingTracker(HangingTracker):
    def act(self, state, root, goals):
        self.calls += 1
        if self.calls == self.hang_at:
            raise RuntimeError("tracker blew up")
        return self.inner.act(state, root, goals)


@dataclass
class RaisingModels(HangingModels):
    def load_tracker(self):
        self.tracker = RaisingTracker(self.base.load_tracker(), hang_at=60)
        return self.tracker


def test_a_tracker_exception_damps_on_the_same_tick(robot, models):
    backend = MockBackend(robot)
    cfg = RunConfig(hal="mock", worker="thread", duration_s=3.0)
    rm = RaisingModels(models)
    with Runtime(cfg, rm, backend=backend, robot=robot) as rt:
        s = rt.run()
    assert s["fault_kinds"] == ["non_finite_action"] and s["final_mode"] == "DAMPING"
    fault = [e for e in rt.recorder.events if e["kind"] == "fault"][0]
    damp = [e for e in rt.recorder.events if e["kind"] == "state" and e["to"] == "DAMPING"][0]
    assert "RuntimeError: tracker blew up" in fault["detail"] and damp["tick"] == fault["tick"]
    a = rt.recorder.arrays()
    i = int(np.flatnonzero(a["tick"] == fault["tick"])[0])
    assert a["mode"][i] == 5  # that tick's command was already damping (Mode.DAMPING)
