"""Safety supervisor: the mode machine, every fault path, clamping — on mock HAL states."""

from __future__ import annotations

import threading
import time
from dataclasses import replace

import numpy as np
import pytest

from rbfm_sdk.hal import Fault, JointCommand
from rbfm_sdk.hal.mock import MockBackend, MockFault
from rbfm_sdk.runtime.safety import Mode, Supervisor, SupervisorConfig


class Harness:
    """A supervisor driven tick by tick on a mock backend, as the control loop drives it."""

    def __init__(self, robot, **mock_kw):
        self.robot = robot
        self.events: list[tuple] = []
        self.sup = Supervisor(robot, SupervisorConfig(starvation_damping_s=0.2),
                              emit=lambda kind, tick, **f: self.events.append((kind, tick, f)))
        self.mock = MockBackend(robot, MockBackend.Options(**mock_kw))
        self.mock.connect()
        self.k = -1
        self.last: JointCommand | None = None

    def tick(self, *, have_ref: bool = False, q_track=None):
        self.k += 1
        if self.k:
            self.mock.advance(0.02)
        self.sup.begin_tick(self.k)
        try:
            state = self.mock.read_state()
        except Exception:
            state = None
        fresh = self.sup.check_state(state, self.mock.clock_s())
        if self.sup.mode is Mode.PASSIVE and state is not None:
            self.sup.engage(state)
        self.sup.update_reference(have_ref, state)
        cmd = self.sup.command(state, fresh, q_track, self.robot.kp, self.robot.kd)
        cmd.validate(self.robot)
        self.mock.write_command(cmd)
        self.last = cmd
        return self.sup.mode

    def transitions(self):
        return [(f["from"], f["to"]) for kind, _, f in self.events if kind == "state"]

    def faults(self):
        return [f["fault"] for kind, _, f in self.events if kind == "fault"]


def to_active(h: Harness, ticks: int = 40) -> None:
    for _ in range(ticks):
        if h.tick(have_ref=h.sup.mode in (Mode.HOLD, Mode.ACTIVE),
                  q_track=h.robot.default_q) is Mode.ACTIVE:
            return
    raise AssertionError(f"never reached ACTIVE: {h.transitions()}")


def test_lifecycle_passive_ramp_hold_active_stopping_damping(robot):
    q0 = robot.default_q.copy()
    q0[15] += 0.4  # left shoulder pitch away from the default pose
    h = Harness(robot, initial_q_rad=q0)
    assert h.tick() is Mode.RAMP
    ramp_q = [h.last.q_rad[15]]
    while h.tick() is Mode.RAMP:
        ramp_q.append(h.last.q_rad[15])
    # the ruckig ramp: monotone, jerk-limited (more than a few ticks), ends on the default
    assert len(ramp_q) > 10 and np.all(np.diff(ramp_q) <= 1e-12)
    assert np.max(np.abs(np.diff(ramp_q))) <= 1.0 * 0.02 + 1e-9  # JointRamp's 1 rad/s
    assert h.sup.mode is Mode.HOLD
    assert np.allclose(h.last.q_rad, robot.default_q)
    assert np.array_equal(h.last.kp_nm_per_rad, robot.kp)  # standby gains
    to_active(h)
    h.sup.request_stop("duration reached", h.mock.read_state())
    while h.tick(have_ref=True, q_track=robot.default_q) is Mode.STOPPING:
        pass
    assert h.transitions() == [("PASSIVE", "RAMP"), ("RAMP", "HOLD"), ("HOLD", "ACTIVE"),
                               ("ACTIVE", "STOPPING"), ("STOPPING", "DAMPING")]
    reasons = [f["reason"] for kind, _, f in h.events if kind == "state"]
    assert reasons[-1] == "stopped: duration reached"
    h.tick()  # the tick after the ramp ends sends damping
    assert np.all(h.last.kp_nm_per_rad == 0) and np.all(h.last.kd_nm_s_per_rad > 0)
    assert h.faults() == []


def test_starvation_holds_then_resumes(robot):
    h = Harness(robot)
    to_active(h)
    assert h.tick(have_ref=False) is Mode.HOLD
    assert h.tick(have_ref=True, q_track=robot.default_q) is Mode.ACTIVE
    assert ("ACTIVE", "HOLD") in h.transitions() and h.faults() == []


def test_persistent_starvation_damps(robot):
    h = Harness(robot)
    to_active(h)
    modes = [h.tick(have_ref=False) for _ in range(12)]
    assert modes[0] is Mode.HOLD
    assert modes.index(Mode.DAMPING) == 10  # 0.2 s = 10 ticks after entering HOLD
    assert h.faults() == ["planner_starvation"]


def test_planner_failure_holds(robot):
    h = Harness(robot)
    to_active(h)
    h.sup.planner_failed("non-finite chunk", None)
    assert h.sup.mode is Mode.HOLD
    assert any(kind == "planner_failure" for kind, _, _ in h.events)


@pytest.mark.parametrize(("fault", "expected"), [
    (MockFault.FALL, "fall"),
    (MockFault.NAN_STATE, "non_finite_state"),
    (MockFault.MOTOR_ERROR, "fault_flags"),
])
def test_immediate_faults_damp_on_the_same_tick(robot, fault, expected):
    h = Harness(robot)
    to_active(h)
    h.mock.inject(fault, at_read=h.mock.reads)
    assert h.tick(have_ref=True, q_track=robot.default_q) is Mode.DAMPING
    assert h.faults() == [expected]
    assert np.all(h.last.kp_nm_per_rad == 0)
    assert h.sup.falls == (1 if fault is MockFault.FALL else 0)


@pytest.mark.parametrize("fault", [MockFault.READ_TIMEOUT, MockFault.STALE_STATE])
def test_missing_state_is_tolerated_for_stale_state_s_then_damps(robot, fault):
    h = Harness(robot)
    to_active(h)
    h.mock.inject(fault, at_read=h.mock.reads, count=3)  # 60 ms < 100 ms: tolerated
    before = h.last
    modes = [h.tick(have_ref=True, q_track=robot.default_q) for _ in range(4)]
    assert modes == [Mode.ACTIVE] * 4 and h.faults() == []
    h.mock.inject(fault, at_read=h.mock.reads, count=100)
    modes = [h.tick(have_ref=True, q_track=robot.default_q) for _ in range(7)]
    assert modes.index(Mode.DAMPING) == 5  # 6 ticks without fresh state = 0.12 s > 0.1 s
    assert h.faults() == ["stale_state"]
    assert before is not None


def test_joint_velocity_over_the_limit_damps(robot):
    h = Harness(robot)
    to_active(h)
    state = h.mock.read_state()
    dq = np.zeros(robot.n_joints)
    dq[3] = robot.dq_max[3] * 1.01
    h.sup.begin_tick(99)
    assert not h.sup.check_state(replace(state, dq_rad_s=dq), state.timestamp_s)
    assert h.sup.mode is Mode.DAMPING
    detail = [f["detail"] for kind, _, f in h.events if kind == "fault"][0]
    assert "left_knee_joint" in detail


def test_non_finite_tracker_output_damps(robot):
    h = Harness(robot)
    to_active(h)
    bad = robot.default_q.copy()
    bad[7] = np.nan
    assert h.tick(have_ref=True, q_track=bad) is Mode.DAMPING
    assert h.faults() == ["non_finite_action"]
    assert np.all(h.last.kp_nm_per_rad == 0)


def test_every_command_is_clamped_into_the_limits(robot):
    h = Harness(robot)
    to_active(h)
    wild = robot.q_max + 1.0
    wild[::2] = robot.q_min[::2] - 1.0
    h.tick(have_ref=True, q_track=wild)  # validate() inside tick() would raise otherwise
    assert h.sup.mode is Mode.ACTIVE
    assert np.all(h.last.q_rad <= robot.q_max) and np.all(h.last.q_rad >= robot.q_min)
    assert h.sup.clamped == robot.n_joints


def test_the_clamp_equals_nan_to_num_and_clip_on_wild_commands(robot):
    """The fast clamp (np.minimum / np.maximum) gives what np.clip(np.nan_to_num(x)) gives,
    NaN and infinities included, and leaves the command's arrays as they were."""
    sup = Supervisor(robot, SupervisorConfig())
    rng = np.random.default_rng(0)
    wild = np.array([np.nan, np.inf, -np.inf, 0.0])
    for _ in range(50):
        f = [rng.normal(0.0, 40.0, robot.n_joints) for _ in range(5)]
        for x in f:
            x[rng.integers(robot.n_joints, size=4)] = rng.choice(wild, size=4)
        cmd = JointCommand(q_rad=f[0], dq_rad_s=f[1], kp_nm_per_rad=f[2], kd_nm_s_per_rad=f[3],
                           tau_ff_nm=f[4])
        before = [x.copy() for x in f]
        out = sup.clamp(cmd)
        np.testing.assert_array_equal(out.q_rad, np.clip(np.nan_to_num(f[0], nan=0.0),
                                                         robot.q_min, robot.q_max))
        np.testing.assert_array_equal(out.dq_rad_s, np.clip(np.nan_to_num(f[1]),
                                                            -robot.dq_max, robot.dq_max))
        np.testing.assert_array_equal(out.tau_ff_nm, np.clip(np.nan_to_num(f[4]),
                                                             -robot.tau_max, robot.tau_max))
        np.testing.assert_array_equal(out.kp_nm_per_rad, np.maximum(np.nan_to_num(f[2]), 0.0))
        np.testing.assert_array_equal(out.kd_nm_s_per_rad, np.maximum(np.nan_to_num(f[3]), 0.0))
        assert sup.clamped == int(np.count_nonzero(out.q_rad != f[0]))
        for x, b in zip(f, before, strict=True):
            np.testing.assert_array_equal(x, b)


def test_fatal_flags_include_over_temperature(robot):
    h = Harness(robot)
    to_active(h)
    state = h.mock.read_state()
    h.sup.begin_tick(50)
    h.sup.check_state(replace(state, faults=Fault.OVER_TEMPERATURE, fault_joints=(4,)),
                      state.timestamp_s)
    assert h.sup.mode is Mode.DAMPING


def test_tracker_balances_hold_and_stopping_only_after_it_was_engaged(robot):
    q0 = robot.default_q.copy()
    q0[15] += 0.4
    h = Harness(robot, initial_q_rad=q0)
    h.tick()  # PASSIVE -> RAMP at start-up: plain PD on the ramp, whatever q_track says
    assert h.sup.mode is Mode.RAMP and not h.sup.tracks_ramp
    while h.tick(q_track=robot.default_q + 0.05) is Mode.RAMP:
        pass
    assert h.sup.mode is Mode.HOLD and not h.sup.tracks_ramp
    assert np.allclose(h.last.q_rad, robot.default_q)  # start-up HOLD: the ramp, not q_track
    to_active(h)
    tracked = np.clip(robot.default_q + 0.05, robot.q_min, robot.q_max)
    gains = (robot.kp * 0.5, robot.kd * 0.5)
    h.sup.request_stop("duration reached", h.mock.read_state())
    assert h.sup.mode is Mode.STOPPING and h.sup.tracks_ramp
    h.sup.begin_tick(h.k + 1)
    cmd = h.sup.command(h.mock.read_state(), True, tracked, *gains)
    assert np.allclose(cmd.q_rad, tracked) and np.allclose(cmd.kp_nm_per_rad, gains[0])
    # a non-finite tracker output in STOPPING falls back to the ramp (here already done, so
    # damping follows), never sends NaN nor the tracker's gains
    cmd = h.sup.command(h.mock.read_state(), True, np.full(robot.n_joints, np.nan), *gains)
    assert np.all(np.isfinite(cmd.q_rad)) and not np.allclose(cmd.kp_nm_per_rad, gains[0])


# --------------------------------------------------------------------------- watchdog


def test_watchdog_damps_the_mock_when_beats_stop_and_the_damping_latches(robot):
    """A loop thread that beats every 20 ms, then blocks forever (a tracker waiting on
    nothing): damped within the 60 ms bound plus a poll, through the real thread probe."""
    from rbfm_sdk.runtime.safety import Watchdog

    events = []
    mock = MockBackend(robot)
    hang, release = threading.Event(), threading.Event()
    stamps = {}

    def loop() -> None:
        for k in range(10):
            wd.beat(k)
            stamps["beat"] = time.monotonic()
            time.sleep(0.02)
        hang.set()
        release.wait(5.0)

    with mock:
        mock.write_command(JointCommand.position(robot, robot.default_q))
        wd = Watchdog(mock, 0.06, emit=lambda kind, tick, **f: events.append((kind, tick, f)))
        wd.start()
        thread = threading.Thread(target=loop)
        thread.start()
        hang.wait(5.0)
        assert wd.tripped is None and np.all(mock.commands[-1].kp_nm_per_rad > 0)
        while not wd.damp_sent and time.monotonic() - stamps["beat"] < 2.0:  # it "hangs"
            time.sleep(0.002)
        waited = time.monotonic() - stamps["beat"]
        release.set()
        thread.join()
        wd.stop()
        assert wd.damp_sent and 0.06 <= waited < 0.25, waited
        assert "the loop's thread blocked" in wd.tripped
        assert np.all(mock.commands[-1].kp_nm_per_rad == 0)  # damping reached the motors
        assert events and events[0][0] == "watchdog" and events[0][1] == 9
        # the loop wakes up and sends a stiff target: the latch turns it into damping
        mock.write_command(JointCommand.position(robot, robot.default_q))
        assert np.all(mock.commands[-1].kp_nm_per_rad == 0)
        assert mock.damped_reason is not None and "watchdog" in mock.damped_reason


def test_watchdog_gives_a_busy_loop_thread_the_busy_bound(robot):
    """A loop thread that runs without finishing a tick (spinning, or starved of CPU on a
    loaded machine) is not a blocked hang: damped at busy_bound_s, not at bound_s."""
    from rbfm_sdk.runtime.safety import Watchdog

    stop = threading.Event()
    t = {}

    def spin() -> None:
        wd.beat(0)
        t["beat"] = time.monotonic()
        while not stop.is_set():
            pass

    with MockBackend(robot) as mock:
        mock.write_command(JointCommand.position(robot, robot.default_q))
        wd = Watchdog(mock, 0.06, busy_bound_s=0.3)
        wd.start()
        thread = threading.Thread(target=spin)
        thread.start()
        while not wd.damp_sent and time.monotonic() - t.get("beat", time.monotonic()) < 3.0:
            time.sleep(0.01)
        waited = time.monotonic() - t["beat"]
        stop.set()
        thread.join()
        wd.stop()
    assert wd.damp_sent and "busy bound 300 ms" in wd.tripped
    assert 0.3 <= waited < 1.0, waited


def test_supervisor_faults_when_the_watchdog_tripped(robot):
    h = Harness(robot)
    to_active(h)
    h.sup.watchdog_tripped("no control tick finished for 80 ms")
    assert h.sup.mode is Mode.DAMPING and h.faults() == ["watchdog"]
    h.sup.watchdog_tripped("again")  # once: already damping
    assert h.faults() == ["watchdog"]


def test_backend_damp_from_another_thread_never_interleaves_with_a_write(robot):
    """The I/O lock: a damp() from another thread waits for the write in progress."""
    inside = threading.Event()
    release = threading.Event()

    class SlowWrites(MockBackend):
        def _write_command(self, command):
            if np.any(command.kp_nm_per_rad) and not inside.is_set():
                inside.set()
                release.wait(2.0)
            super()._write_command(command)

    mock = SlowWrites(robot)
    with mock:
        writer = threading.Thread(target=mock.write_command,
                                  args=(JointCommand.position(robot, robot.default_q),))
        writer.start()
        inside.wait(2.0)
        result = {}
        damper = threading.Thread(target=lambda: result.setdefault("sent", mock.damp("test")))
        damper.start()
        time.sleep(0.05)
        assert "sent" not in result  # blocked behind the write in progress
        release.set()
        writer.join()
        damper.join()
        assert result["sent"]
        assert [bool(np.any(c.kp_nm_per_rad)) for c in mock.commands] == [True, False]


# --------------------------------------------------------------------------- temperature


def _hot(state, joint: int, temp_c: float):
    t = state.motor_temp_c.copy()
    t[joint] = temp_c
    return replace(state, motor_temp_c=t)  # no fault flag: the supervisor decides


def test_over_temperature_is_decided_by_the_supervisor_from_the_temperatures(robot):
    h = Harness(robot)
    to_active(h)
    state = h.mock.read_state()
    h.sup.begin_tick(60)
    assert h.sup.check_state(_hot(state, 4, 89.9), state.timestamp_s)  # below enter: fine
    assert h.sup.mode is Mode.ACTIVE
    assert not h.sup.check_state(_hot(state, 4, 90.5), state.timestamp_s)
    assert h.sup.mode is Mode.DAMPING and h.faults() == ["over_temperature"]
    detail = [f["detail"] for kind, _, f in h.events if kind == "fault"][0]
    assert "left_ankle_pitch_joint 90.5 °C (limit 90.0 °C)" in detail


def test_engaging_is_refused_until_the_motors_cooled_below_the_exit_temperature(robot):
    h = Harness(robot)
    state = h.mock.read_state()
    h.sup.begin_tick(0)
    warm = _hot(state, 16, 87.0)  # between exit 85 and enter 90: no fault, but no engaging
    assert h.sup.check_state(warm, state.timestamp_s)
    h.sup.engage(warm)
    h.sup.engage(warm)
    assert h.sup.mode is Mode.PASSIVE and h.faults() == []
    refused = [f for kind, _, f in h.events if kind == "engage_refused"]
    assert len(refused) == 1 and "left_shoulder_roll_joint at 87.0 °C" in refused[0]["detail"]
    h.sup.engage(_hot(state, 16, 84.0))
    assert h.sup.mode is Mode.RAMP


def test_a_foreign_commander_is_fatal(robot):
    h = Harness(robot)
    to_active(h)
    state = h.mock.read_state()
    h.sup.begin_tick(70)
    h.sup.check_state(replace(state, faults=Fault.FOREIGN_COMMANDER | Fault.COMMAND_DROPPED),
                      state.timestamp_s)
    assert h.sup.mode is Mode.DAMPING and h.faults() == ["fault_flags"]


def test_states_without_an_imu_may_not_leave_passive_and_fault_in_an_active_mode(robot):
    h = Harness(robot)
    state = replace(h.mock.read_state(), imu=False, root=None)
    h.sup.begin_tick(0)
    assert h.sup.check_state(state, state.timestamp_s)  # PASSIVE: damping, nothing to see
    h.sup.engage(state)
    assert h.sup.mode is Mode.PASSIVE
    to_active(h)  # with an IMU it engages
    h.sup.begin_tick(h.k + 1)
    assert not h.sup.check_state(state, state.timestamp_s)
    assert h.sup.mode is Mode.DAMPING and h.faults() == ["no_imu"]
    lax = Supervisor(robot, SupervisorConfig(require_imu=False))  # a robot bolted to a stand
    lax.engage(state)
    assert lax.mode is Mode.RAMP


def test_a_held_pelvis_pose_damps_after_the_bound_but_not_before_it_was_anchored(robot):
    h = Harness(robot)
    to_active(h)
    for _ in range(100):  # held from the start (world not anchored yet): never counted
        h.sup.root_status(True)
        h.tick(have_ref=True, q_track=robot.default_q)
    assert h.sup.mode is Mode.ACTIVE
    cfg = SupervisorConfig(starvation_damping_s=0.2, root_lost_damping_s=0.1)
    h.sup = Supervisor(robot, cfg, emit=lambda kind, tick, **f: h.events.append((kind, tick, f)))
    to_active(h)
    h.sup.root_status(False)  # anchored
    modes = []
    for _ in range(7):
        h.sup.root_status(True)
        modes.append(h.tick(have_ref=True, q_track=robot.default_q))
    assert modes.index(Mode.DAMPING) == 5 and h.faults() == ["localization_lost"]


def test_watchdog_gives_a_stalled_process_one_more_poll_before_it_judges_the_loop(robot):
    """A poll that comes late (this thread was stalled too: GC, the GIL, the host) does not
    trip on its own; the next regular poll without a beat does."""
    from rbfm_sdk.runtime.safety import Watchdog

    clock = [0.0]
    with MockBackend(robot) as mock:
        mock.write_command(JointCommand.position(robot, robot.default_q))
        blocked = lambda need_state: (0.0, False)  # noqa: E731  # a loop thread that waits on nothing
        wd = Watchdog(mock, 0.06, poll_s=0.01, probe=blocked, monotonic=lambda: clock[0])
        wd.beat(7)
        assert not wd.check(0.01) and not wd.check(0.02)  # regular polls, beat is young
        assert not wd.check(0.50) and wd.tripped is None  # overslept 480 ms: not judged
        assert wd.check(0.51) and wd.tripped is not None  # regular poll, still no beat
        assert "after tick 7" in wd.tripped and np.all(mock.commands[-1].kp_nm_per_rad == 0)
        wd2 = Watchdog(mock, 0.06, poll_s=0.01, probe=blocked, monotonic=lambda: clock[0])
        wd2.beat(1)
        assert not wd2.check(0.50)
        clock[0] = 0.50
        wd2.beat(2)  # the loop came back with the process: no trip
        assert not wd2.check(0.51) and wd2.tripped is None


def test_watchdog_judges_a_hang_older_than_the_stall_even_when_every_poll_is_late(robot):
    """Every poll 50 ms late (a loaded process): a blocked loop whose beat was already
    older than the bound at the previous poll is damped at the blocked bound, not left to
    the busy bound; a single late poll right after a beat (a frozen process) is not."""
    from rbfm_sdk.runtime.safety import Watchdog

    blocked = lambda need_state: (0.0, False)  # noqa: E731  # idle and not runnable
    with MockBackend(robot) as mock:
        mock.write_command(JointCommand.position(robot, robot.default_q))
        wd = Watchdog(mock, 0.06, poll_s=0.01, busy_bound_s=0.6, probe=blocked,
                      monotonic=lambda: 0.0)
        wd.beat(4)
        assert not wd.check(0.05)  # late poll; the beat is young
        assert not wd.check(0.10) and wd.tripped is None  # late: 50 ms old at the last poll
        assert wd.check(0.15) and "the loop's thread blocked" in wd.tripped  # 100 ms old
        assert "busy" not in wd.tripped and np.all(mock.commands[-1].kp_nm_per_rad == 0)


def test_watchdog_judges_the_busy_bound_even_when_every_poll_is_late(robot):
    """On a machine so loaded that the watchdog's own polls all come late (CI measured 1.87 s
    without a damp when late polls judged nothing), a runnable loop thread that finishes no
    tick is still damped at the busy bound."""
    from rbfm_sdk.runtime.safety import Watchdog

    asked = []

    def busy(need_state: bool) -> tuple[float, bool]:
        asked.append(need_state)
        return 0.0, need_state  # runnable whenever asked (spinning): only the busy bound

    with MockBackend(robot) as mock:
        mock.write_command(JointCommand.position(robot, robot.default_q))
        wd = Watchdog(mock, 0.06, poll_s=0.01, busy_bound_s=0.3, probe=busy, monotonic=lambda: 0.0)
        wd.beat(3)
        assert not wd.check(0.01)  # young beat: the run state is not read
        late_polls = [0.05 * k for k in range(2, 6)]  # each poll 40-90 ms after the last: late
        assert not any(wd.check(t) for t in late_polls) and wd.tripped is None  # <= 250 ms
        assert wd.check(0.35) and "busy bound 300 ms" in wd.tripped
        assert np.all(mock.commands[-1].kp_nm_per_rad == 0)
    assert asked[0] is False and all(asked[1:])
