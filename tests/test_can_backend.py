"""The ``can`` backend and the emulated motor bank back to back on python-can ``virtual``
buses: the HAL contract, the motor lifecycle, fault injection into the safety supervisor's
damping path, and the bus budget. Every test uses its own channel names."""

from __future__ import annotations

import uuid

import numpy as np
import pytest
import yaml

from rbfm_sdk.config import config_path
from rbfm_sdk.errors import CommandError, ConfigError, HalError
from rbfm_sdk.hal import Fault, JointCommand, create_backend
from rbfm_sdk.hal import can_codec as codec
from rbfm_sdk.hal.can_bank import BankFault, MotorBank
from rbfm_sdk.hal.can_config import load_can_map
from rbfm_sdk.hal.mock import MockBackend
from rbfm_sdk.runtime.safety import Mode, Supervisor
from tests.hal_contract import HalContract

RIGHT_LEG = tuple(range(6, 12))


def unique_channels(n: int = 4) -> tuple[str, ...]:
    tag = uuid.uuid4().hex[:8]
    return tuple(f"test-{tag}-can{i}" for i in range(n))


def emulated(robot, **options):
    options.setdefault("channels", unique_channels())
    return create_backend("can", robot, lockstep=True, emulator="mock", **options)


def tick(backend, robot, command=None):
    backend.write_command(command or JointCommand.position(robot, robot.default_q))
    backend.advance(robot.control_dt_s)
    return backend.read_state()


class TestCanContract(HalContract):
    def make_backend(self, robot):
        return emulated(robot)

    def commands_sent(self, backend):
        return backend.bank.command_frames if backend.bank is not None else 0


def test_connect_enables_every_motor_and_close_damps_then_disables(robot):
    backend = emulated(robot)
    with backend:
        bank = backend.bank
        first = {j: e for j, e in reversed(bank.events)}
        assert all(first[j] is codec.Special.ENABLE for j in range(robot.n_joints))
        tick(backend, robot)
    per_joint = {j: [e for i, e in bank.events if i == j] for j in range(robot.n_joints)}
    for j, events in per_joint.items():
        damp, last = events[-2], events[-1]
        assert last is codec.Special.DISABLE
        assert damp.kp_nm_per_rad == 0.0
        assert damp.kd_nm_s_per_rad == pytest.approx(robot.damping_mode.kd_nm_s_per_rad,
                                                     abs=0.01), robot.joint_names[j]


def test_state_comes_back_through_the_frames(robot):
    target = robot.default_q.copy()
    target[18] = 1.2  # left elbow; the mock servo jumps to each commanded q
    with emulated(robot) as backend:
        s = tick(backend, robot, JointCommand.position(robot, target))
    assert s.faults == Fault.NONE and s.fault_joints == ()
    assert np.max(np.abs(s.q_rad - target)) <= 25 / 65535  # two half steps (command + reply)
    assert s.timestamp_s == pytest.approx(robot.control_dt_s)
    assert np.all(s.motor_temp_c == 35.0)


def test_a_silent_motor_is_marked_missing_at_the_first_timeout_damps_and_is_not_awaited(robot):
    """python-can virtual buses, the emulated bank: the left knee stops answering. The first
    exchange waits its deadline once, marks it missing (fatal: the supervisor damps on that
    tick); no later exchange waits for it, and the damping reaches every other motor."""
    import time

    faults = []
    sup = Supervisor(robot, emit=lambda kind, tick, **f: faults.append(f) if kind == "fault"
                     else None)
    timeout_s = 1.0  # long, to stand out of a loaded machine's exchanges (~0.2 s a tick here)
    with emulated(robot, reply_timeout_s=timeout_s) as backend:
        state = tick(backend, robot)
        assert sup.check_state(state, backend.clock_s())
        sup.engage(state)
        backend.bank.inject(BankFault.SILENT, joint="left_knee_joint")
        t0 = time.perf_counter()
        state = tick(backend, robot)  # two exchanges: the command, then the SYNC step
        first = time.perf_counter() - t0
        assert Fault.MOTOR_MISSING in state.faults and Fault.MISSING_REPLY in state.faults
        assert state.fault_joints == (3,) and backend.missing[3] and backend.missing.sum() == 1
        assert any("left_knee_joint: silent for a whole exchange" in m
                   for m in backend.fault_messages)
        assert not sup.check_state(state, backend.clock_s())
        assert sup.mode is Mode.DAMPING and faults[-1]["fault"] == "fault_flags"  # same tick
        backend.bank.events.clear()
        t0 = time.perf_counter()
        for _ in range(5):
            state = tick(backend, robot, sup.command(state, False, None))
        later = (time.perf_counter() - t0) / 5
        assert Fault.MOTOR_MISSING in state.faults  # still missing, still reported
        took = {j: e for j, e in backend.bank.events}
        assert set(took) == set(range(robot.n_joints)) - {3}
        assert all(e.kp_nm_per_rad == 0 for e in took.values())  # damping everywhere else
    # the first tick waited the deadline once (the SYNC exchange no longer waited), later
    # ticks not at all (before: 2 x 1 s per tick, for as long as the motor was silent)
    assert timeout_s <= first < 2 * timeout_s, first
    assert later < 0.6 * timeout_s, later


def test_a_missing_motor_that_answers_again_is_awaited_again(robot):
    with emulated(robot, reply_timeout_s=0.1) as backend:
        tick(backend, robot)
        backend.bank.inject(BankFault.SILENT, joint="right_wrist_yaw_joint")
        tick(backend, robot)
        assert backend.missing[28]
        backend.bank.clear()
        tick(backend, robot)
        state = tick(backend, robot)
        assert not backend.missing.any() and state.faults == Fault.NONE


@pytest.mark.parametrize("fault, flags", [
    (BankFault.SHORT_REPLY, Fault.BUS_ERROR | Fault.MISSING_REPLY | Fault.STALE),
    (BankFault.WRONG_ID,  # its replies cannot be told apart from silence: marked missing
     Fault.BUS_ERROR | Fault.MISSING_REPLY | Fault.STALE | Fault.MOTOR_MISSING),
    (BankFault.BAD_POSITION, Fault.MOTOR_ERROR),
])
def test_corrupted_replies_are_refused_and_flagged(robot, fault, flags):
    target = robot.default_q.copy()
    target[24:26] = 0.5, 1.5  # right shoulder yaw and elbow, both on the right arm's bus
    with emulated(robot, reply_timeout_s=0.1) as backend:
        good = tick(backend, robot)
        backend.bank.inject(fault, joint="right_elbow_joint")
        state = tick(backend, robot, JointCommand.position(robot, target))
    assert state.faults == flags
    assert state.fault_joints == (25,)
    assert state.q_rad[25] == good.q_rad[25]  # the bad reply never reaches the state ...
    assert state.q_rad[24] == pytest.approx(0.5, abs=2e-4)  # ... while the good ones do
    text = " ".join(backend.fault_messages)
    assert {BankFault.SHORT_REPLY: "(right_elbow_joint) has DLC 5, expected 8",
            BankFault.WRONG_ID: "reply from unknown motor id 8",
            BankFault.BAD_POSITION: "right_elbow_joint reports q = -12.5000"}[fault] in text


@pytest.mark.parametrize("code, flags", [
    (codec.MotorErrorCode.OVER_CURRENT, Fault.MOTOR_ERROR),
    (codec.MotorErrorCode.MOSFET_OVER_TEMPERATURE, Fault.MOTOR_ERROR | Fault.OVER_TEMPERATURE),
])
def test_motor_error_codes_reach_the_supervisor(robot, code, flags):
    sup = Supervisor(robot)
    with emulated(robot) as backend:
        backend.bank.inject(BankFault.MOTOR_ERROR, joint="waist_yaw_joint", code=int(code))
        state = tick(backend, robot)
    assert state.faults == flags and state.fault_joints == (12,)
    assert any(f"error code {int(code)} ({code.name})" in m for m in backend.fault_messages)
    assert not sup.check_state(state, 0.0) and sup.mode is Mode.DAMPING


def test_error_frame_is_a_bus_error_but_not_fatal(robot):
    sup = Supervisor(robot)
    with emulated(robot) as backend:
        backend.bank.inject(BankFault.ERROR_FRAME, channel=backend.channels[2])
        state = tick(backend, robot)
        assert state.faults == Fault.BUS_ERROR and state.fault_joints == ()
        assert sup.check_state(state, backend.clock_s()) and sup.mode is Mode.PASSIVE
        assert tick(backend, robot).faults == Fault.NONE


def test_bus_off_damps_and_the_other_buses_get_the_damping_command(robot):
    sup = Supervisor(robot)
    with emulated(robot, reply_timeout_s=0.1) as backend:
        bank = backend.bank
        sup.engage(tick(backend, robot))
        bank.inject(BankFault.BUS_OFF, channel=backend.channels[1])  # the right leg's bus
        state = tick(backend, robot)
        assert Fault.BUS_OFF in state.faults and Fault.MISSING_REPLY in state.faults
        assert state.fault_joints == RIGHT_LEG
        assert not sup.check_state(state, backend.clock_s()) and sup.mode is Mode.DAMPING
        bank.events.clear()
        backend.write_command(sup.command(state, False, None))
        took = {j: e for j, e in bank.events}
        assert set(took) == set(range(robot.n_joints)) - set(RIGHT_LEG)
        assert all(e.kp_nm_per_rad == 0 and e.kd_nm_s_per_rad == pytest.approx(8, abs=0.01)
                   for e in took.values())
        assert Fault.BUS_OFF in backend.read_state().faults  # latched while the bus is off
        bank.clear()  # the controller restarts
        backend.advance(robot.control_dt_s)
        assert backend.read_state().faults == Fault.NONE


def test_gains_beyond_the_motor_range_are_refused_before_sending(robot):
    with emulated(robot) as backend:
        sent = backend.bank.command_frames
        kd = robot.kd.copy()
        kd[3] = 13.0  # the 7520-22 knee's MIT kd range is 0..12.5
        with pytest.raises(CommandError, match=r"kd_nm_s_per_rad\[3\] \(left_knee_joint\) = 13: "
                                               r"outside the motor's MIT range \[0, 12.5\]"):
            backend.write_command(JointCommand.position(robot, robot.default_q, kd=kd))
        assert backend.bank.command_frames == sent


def test_missing_motor_at_connect_refuses_to_start(robot):
    channels = unique_channels()
    with MotorBank(robot, MockBackend(robot), channels=channels) as bank:
        bank.inject(BankFault.SILENT, joint="left_ankle_roll_joint")
        backend = create_backend("can", robot, lockstep=True, channels=channels,
                                 reply_timeout_s=0.05)
        with pytest.raises(HalError, match="no reply to the enable frame from "
                                           "left_ankle_roll_joint within 100.0 ms"):
            backend.connect()
        assert not backend.connected


def test_one_bus_for_all_motors_exceeds_the_budget(robot, tmp_path):
    raw = yaml.safe_load(config_path("g1_29dof_can").read_text())
    raw["buses"] = raw["buses"][:1]
    for i, m in enumerate(raw["motors"]):
        m.update(channel="can0", id=i + 1)
    path = tmp_path / "one_bus.yaml"
    path.write_text(yaml.safe_dump(raw))
    backend = emulated(robot, can_map=str(path), channels=unique_channels(1))
    with pytest.raises(ConfigError, match=r"one_bus.yaml: bus can0 would run at 75% load "
                                          r"\(29 motors, 100 exchanges/s\); max_bus_load is 50%"):
        backend.connect()


def test_bank_zero_frame_rezeroes_the_reported_position(robot):
    import can

    channels = unique_channels()
    ranges = load_can_map(robot).motors[3].ranges  # left knee: can0, id 4
    with MotorBank(robot, MockBackend(robot), channels=channels), \
            can.Bus(interface="virtual", channel=channels[0]) as host:
        replies = []
        for code in (codec.Special.ENABLE, codec.Special.ZERO):
            host.send(can.Message(arbitration_id=4, data=codec.special_frame(code),
                                  is_extended_id=False))
            replies.append(codec.decode_reply(ranges, host.recv(timeout=5).data))
    assert replies[0].motor_id == 4 and replies[0].q_rad == pytest.approx(0.3, abs=2e-4)
    assert replies[1].q_rad == pytest.approx(0.0, abs=2e-4)


def test_options_are_validated(robot):
    with pytest.raises(ConfigError, match="can.interface = 'pcan'; valid: virtual, socketcan"):
        create_backend("can", robot, interface="pcan")
    with pytest.raises(ConfigError, match="emulator.*needs interface='virtual' and lockstep"):
        create_backend("can", robot, emulator="mock")
    with pytest.raises(ConfigError, match=r"can.channels: 2 given for the 4 buses"):
        create_backend("can", robot, channels=("a", "b"))
    with pytest.raises(HalError, match="runs in real time"):
        create_backend("can", robot).advance(0.02)


def test_imu_and_root_come_from_the_emulator_only_when_there_is_one(robot):
    with emulated(robot) as backend:
        s = backend.read_state()
    assert s.root is not None and s.root.ground_truth  # the in-process emulator's body state
    channels = unique_channels()
    with MotorBank(robot, MockBackend(robot), channels=channels), \
            create_backend("can", robot, lockstep=True, channels=channels) as backend:
        s = backend.read_state()
    assert s.root is None  # motors only: a fixed base
    np.testing.assert_array_equal(s.imu_quat_wxyz, robot.initial_root_quat_wxyz)
