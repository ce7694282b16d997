"""The ``unitree`` backend over real CycloneDDS in this process, against a fake G1 node (the
robot side, the layer we do not own): LowState out at ~500 Hz with a valid CRC, LowCmd in.
Each test uses its own DDS domain id."""

from __future__ import annotations

import itertools
import os
import threading
import time

import numpy as np
import pytest

from rbfm_sdk.errors import HalError, HalTimeoutError
from rbfm_sdk.hal import Fault, JointCommand, create_backend
from rbfm_sdk.hal import unitree_mapping as um
from tests.hal_contract import HalContract

_DOMAIN_IDS = itertools.count(100 + os.getpid() % 50)


def fresh_domain() -> int:
    return 100 + (next(_DOMAIN_IDS) - 100) % 130


class FakeG1:
    """Publishes LowState (mode_machine, the default pose, a valid CRC unless ``bad_crc``)
    every 2 ms and records every LowCmd it receives."""

    def __init__(self, robot, domain_id: int, *, mode_machine: int = 5) -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        from rbfm_sdk.hal.unitree_backend import idl_types, join_domain

        self.T, self.robot = idl_types(), robot
        dp = join_domain(domain_id, "")
        self._writer = DataWriter(dp, Topic(dp, "rt/lowstate", self.T["LowState_"]))
        self._reader = DataReader(dp, Topic(dp, "rt/lowcmd", self.T["LowCmd_"]),
                                  qos=Qos(Policy.History.KeepLast(64)))
        self._dp = dp
        self.mode_machine, self.bad_crc, self.paused = mode_machine, False, False
        self.commands: list = []
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def state(self, tick: int):
        T, q = self.T, self.robot.default_q
        s = T["LowState_"](
            version=[1, 0], mode_pr=0, mode_machine=self.mode_machine, tick=tick,
            imu_state=T["IMUState_"](quaternion=[1.0, 0.0, 0.0, 0.0], gyroscope=[0.0] * 3,
                                     accelerometer=[0.0, 0.0, 9.81], rpy=[0.0] * 3,
                                     temperature=30),
            motor_state=[T["MotorState_"](mode=1, q=float(q[i]) if i < 29 else 0.0, dq=0.0,
                                          ddq=0.0, tau_est=0.0, temperature=[40, 41], vol=48.0,
                                          sensor=[0, 0], motorstate=0, reserve=[0] * 4)
                         for i in range(um.NUM_MOTOR_SLOTS)],
            wireless_remote=[0] * 40, reserve=[0] * 4, crc=0)
        s.crc = um.lowstate_crc(s) ^ (1 if self.bad_crc else 0)
        return s

    def _run(self) -> None:
        for tick in itertools.count():
            if self._stop.is_set():
                return
            if not self.paused:
                self._writer.write(self.state(tick))
            self._take()
            time.sleep(0.002)

    def _take(self) -> None:
        lowcmd = self.T["LowCmd_"]  # skip instance-state notices (a writer went away)
        self.commands += [c for c in self._reader.take(N=64) if isinstance(c, lowcmd)]

    def __enter__(self) -> FakeG1:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._take()
        self._writer = self._reader = self._dp = None  # CycloneDDS frees with the last ref


def unitree(robot, domain_id: int, **options):
    options.setdefault("foreign_check_s", 0.1)
    return create_backend("unitree", robot, domain_id=domain_id, **options)


class TestUnitreeContract(HalContract):
    @pytest.fixture(autouse=True)
    def _robot_node(self, robot):
        self.domain_id = fresh_domain()
        with FakeG1(robot, self.domain_id):
            yield

    def make_backend(self, robot):
        return unitree(robot, self.domain_id)

    def commands_sent(self, backend):
        return backend.commands_sent


def test_commands_reach_the_robot_enabled_signed_and_damping_is_last(robot):
    domain = fresh_domain()
    target = robot.default_q.copy()
    target[18] = 1.2
    with FakeG1(robot, domain) as node, unitree(robot, domain) as backend:
        s = backend.read_state()
        assert s.faults == Fault.NONE
        np.testing.assert_allclose(s.q_rad, robot.default_q, atol=1e-6)  # float32 on the wire
        assert np.all(s.motor_temp_c == 41)
        backend.write_command(JointCommand.position(robot, target))
        backend.close()
        time.sleep(0.1)
    cmd = next(c for c in node.commands if c.motor_cmd[3].kp > 0)
    damp = node.commands[-1]
    for msg in (cmd, damp):
        assert msg.crc == um.lowcmd_crc(msg) and msg.mode_machine == 5 and msg.mode_pr == 0
        assert [m.mode for m in msg.motor_cmd] == [1] * 29 + [0] * 6
    assert cmd.motor_cmd[18].q == pytest.approx(1.2) and cmd.motor_cmd[3].kp == 300
    assert all(m.kp == 0 and m.kd == 8 for m in damp.motor_cmd[:29])


def test_refuses_to_start_while_another_commander_is_active(robot):
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from rbfm_sdk.hal.unitree_backend import idl_types, join_domain, new_lowcmd

    domain = fresh_domain()
    dp = join_domain(domain, "")
    other = DataWriter(dp, Topic(dp, "rt/lowcmd", idl_types()["LowCmd_"]))
    stop = threading.Event()

    def commander() -> None:
        msg = new_lowcmd()
        while not stop.is_set():
            other.write(msg)
            time.sleep(0.002)

    thread = threading.Thread(target=commander, daemon=True)
    with FakeG1(robot, domain):
        thread.start()
        try:
            backend = unitree(robot, domain, foreign_check_s=0.3)
            with pytest.raises(HalError, match="another low-level commander is publishing "
                                               "rt/lowcmd.*refusing to start"):
                backend.connect()
            assert not backend.connected
        finally:
            stop.set()
            thread.join()


def test_wrong_mode_machine_is_refused(robot):
    domain = fresh_domain()
    with FakeG1(robot, domain, mode_machine=6):
        with pytest.raises(HalError, match="LowState.mode_machine = 6 but g1_29dof.yaml is "
                                           "mode_machine 5"):
            unitree(robot, domain).connect()


def test_no_lowstate_times_out(robot):
    with pytest.raises(HalTimeoutError, match="no valid LowState on rt/lowstate"):
        unitree(robot, fresh_domain(), state_timeout_s=0.2).connect()


def test_bad_crc_is_dropped_and_silence_is_stale(robot):
    domain = fresh_domain()
    with FakeG1(robot, domain) as node, unitree(robot, domain) as backend:
        node.bad_crc = True
        time.sleep(0.05)
        last_good = backend.read_state()  # may still take good samples sent before the switch
        time.sleep(0.05)
        s = backend.read_state()
        assert s.faults == Fault.BUS_ERROR | Fault.STALE
        assert s.timestamp_s == last_good.timestamp_s  # the newest valid sample
        assert "CRC mismatch" in backend.fault_messages[0]
        node.bad_crc, node.paused = False, True
        time.sleep(0.05)
        backend.read_state()  # takes what arrived before the pause
        assert backend.read_state().faults == Fault.STALE
        node.paused = False
        time.sleep(0.05)
        assert backend.read_state().faults == Fault.NONE


def test_advance_is_refused(robot):
    with pytest.raises(HalError, match="runs in real time"):
        unitree(robot, fresh_domain()).advance(0.02)


class ErroringG1(FakeG1):
    """A G1 whose left knee motor reports an error word."""

    def state(self, tick: int):
        s = super().state(tick)
        s.motor_state[3].motorstate = 0x20
        s.crc = um.lowstate_crc(s)
        return s


def test_a_motor_error_word_is_a_motor_error_fault_over_dds(robot):
    domain = fresh_domain()
    with ErroringG1(robot, domain), unitree(robot, domain) as backend:
        time.sleep(0.02)
        s = backend.read_state()
        assert Fault.MOTOR_ERROR in s.faults and s.fault_joints == (3,)
        assert "left_knee_joint: motorstate 0x00000020" in backend.fault_messages


@pytest.mark.parametrize(("policy", "expected"), [
    ("fault", Fault.FOREIGN_COMMANDER | Fault.COMMAND_DROPPED),
    ("warn", Fault.COMMAND_DROPPED),
])
def test_a_second_commander_while_running_is_fatal_unless_configured(robot, policy, expected):
    from cyclonedds.pub import DataWriter
    from cyclonedds.topic import Topic

    from rbfm_sdk.hal.unitree_backend import idl_types, join_domain, new_lowcmd
    from rbfm_sdk.runtime.safety import FATAL_FLAGS

    domain = fresh_domain()
    with FakeG1(robot, domain), unitree(robot, domain, foreign_commander=policy) as backend:
        backend.read_state()
        dp = join_domain(domain, "")
        other = DataWriter(dp, Topic(dp, "rt/lowcmd", idl_types()["LowCmd_"]))
        faults = Fault.NONE
        deadline = time.monotonic() + 3.0
        while not faults & Fault.COMMAND_DROPPED and time.monotonic() < deadline:
            other.write(new_lowcmd())
            time.sleep(0.01)
            faults = backend.read_state().faults & ~Fault.STALE
        assert faults == expected
        assert bool(faults & FATAL_FLAGS) is (policy == "fault")
        del other


def test_foreign_commander_option_is_checked(robot):
    from rbfm_sdk.errors import ConfigError

    with pytest.raises(ConfigError, match="foreign_commander = 'ignore': fault \\(damp\\) or warn"):
        unitree(robot, fresh_domain(), foreign_commander="ignore")


def test_the_cli_flags_reach_the_dds_options():
    """``--dds-interface`` / ``--dds-domain`` of ``stand`` and ``run`` become the backend's
    options, and a domain out of range is refused naming the option before anything joins."""
    from rbfm_sdk.cli import build_parser
    from rbfm_sdk.commands._hal_args import backend_options
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.hal import backend_class

    for verb in ("stand", "run"):
        args = build_parser().parse_args([verb, "--hal", "unitree", "--dds-interface", "lo",
                                          "--dds-domain", "1"])
        options = backend_options(args, {"lockstep": False})
        assert options["network_interface"] == "lo" and options["domain_id"] == 1
        assert "lockstep" not in options  # the real robot has no lockstep
    Options = backend_class("unitree").Options
    with pytest.raises(ConfigError, match="domain_id = 999"):
        Options(**backend_options(build_parser().parse_args(
            ["stand", "--hal", "unitree", "--dds-domain", "999"]), {}))
