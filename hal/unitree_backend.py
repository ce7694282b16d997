"""The ``unitree`` backend: a real G1 over DDS (``rt/lowcmd`` out, ``rt/lowstate`` in).

Built directly on CycloneDDS's Python binding (extra ``[unitree]``: ``pip install cyclonedds``)
with the ``unitree_hg`` message types declared here from the IDL, so Unitree's Python SDK is
not needed (``unitree_sdk2py`` is not on PyPI). The message mapping, packing and CRC live in
:mod:`rbfm_sdk.hal.unitree_mapping` and are tested without DDS.

``connect()``:

1. joins DDS domain ``domain_id`` (0 on the robot; Unitree's MuJoCo simulator uses 1 on
   ``lo``), on ``network_interface`` if given (the NIC on 192.168.123.x);
2. listens on ``rt/lowcmd`` for ``foreign_check_s`` and **refuses to start** if another
   low-level commander publishes there (release sport mode / the other controller first);
3. waits up to ``state_timeout_s`` for a LowState with a valid CRC and checks its
   ``mode_machine`` against the robot config (5 = G1 29-DoF rev_1_0);
4. creates the LowCmd writer. Motors are enabled explicitly by each command (``mode = 1``);
   ``mode_machine`` is copied from the latest LowState into every LowCmd.

``read_state()`` takes the newest LowState (STALE if none arrived since the previous read;
a CRC mismatch drops the sample and flags BUS_ERROR + STALE; a motor whose ``motorstate`` has a
bit of ``motor_error_mask`` set flags MOTOR_ERROR with its joint; LowCmd traffic from another
node while running flags FOREIGN_COMMANDER + COMMAND_DROPPED — fatal for the supervisor, which
damps — unless ``foreign_commander="warn"``, which flags COMMAND_DROPPED only). Temperatures
are judged by the supervisor (``safety.motor_temp_enter_c``).

LowCmd has no field for a motor-side command timeout, so none is configured here; what the
robot's firmware does when LowCmd stops is not this SDK's to rely on: the runtime's watchdog
(:class:`rbfm_sdk.runtime.safety.Watchdog`) damps from its own thread when the loop stops
ticking. ``close()`` publishes damping (kp 0, kd of the damping mode) as the last LowCmds
(50 ms at 500 Hz). Real time only: ``advance()`` raises.
"""

# no `from __future__ import annotations`: CycloneDDS reads the IDL field annotations at
# class creation, and the nested struct types are local to idl_types()
import functools
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, HalError, HalTimeoutError
from rbfm_sdk.hal import unitree_mapping as um
from rbfm_sdk.hal.base import BackendOptions, RobotBackend
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState

_DOMAINS: dict[int, tuple[str, Any]] = {}  # domain id -> (interface, Domain), one per process
CLOSE_DAMPING_SAMPLES = 25  # close() publishes damping for 50 ms at the robot's 500 Hz


@dataclass(frozen=True, kw_only=True)
class UnitreeOptions(BackendOptions):
    network_interface: str = ""
    domain_id: int = 0
    lowcmd_topic: str = "rt/lowcmd"
    lowstate_topic: str = "rt/lowstate"
    foreign_check_s: float = 0.5
    state_timeout_s: float = 2.0
    check_state_crc: bool = True
    mode_pr: int = um.MODE_PR
    motor_error_mask: int = 0xFFFFFFFF  # motorstate bits that are a motor error
    foreign_commander: str = "fault"  # another node on lowcmd while running: fault | warn

    def __post_init__(self) -> None:
        if not 0 <= self.domain_id <= 232:
            raise ConfigError(f"unitree.domain_id = {self.domain_id}: must be in [0, 232]")
        if self.mode_pr not in (um.MODE_PR, um.MODE_AB):
            raise ConfigError(f"unitree.mode_pr = {self.mode_pr}: 0 (PR) or 1 (AB)")
        if self.foreign_commander not in ("fault", "warn"):
            raise ConfigError(f"unitree.foreign_commander = {self.foreign_commander!r}: "
                              "fault (damp) or warn")
        for key in ("foreign_check_s", "state_timeout_s"):
            if not getattr(self, key) > 0:
                raise ConfigError(f"unitree.{key} = {getattr(self, key)}: must be > 0")


@functools.cache
def idl_types() -> dict[str, type[Any]]:
    """The ``unitree_hg::msg::dds_`` types as CycloneDDS IDL structs (imported on first use)."""
    try:
        from cyclonedds.idl import IdlStruct
        from cyclonedds.idl import annotations as annotate
        from cyclonedds.idl import types as t
    except ImportError as exc:
        raise HalError("the unitree backend needs CycloneDDS: pip install 'rbfm-sdk[unitree]' "
                       "(or pip install cyclonedds)") from exc

    def struct(cls: type) -> type:
        return annotate.final(annotate.autoid("sequential")(dataclass(cls)))

    ns = "unitree_hg.msg.dds_."

    @struct
    class MotorCmd_(IdlStruct, typename=ns + "MotorCmd_"):
        mode: t.uint8
        q: t.float32
        dq: t.float32
        tau: t.float32
        kp: t.float32
        kd: t.float32
        reserve: t.uint32

    @struct
    class LowCmd_(IdlStruct, typename=ns + "LowCmd_"):
        mode_pr: t.uint8
        mode_machine: t.uint8
        motor_cmd: t.array[MotorCmd_, um.NUM_MOTOR_SLOTS]  # type: ignore[misc]  # plugin wants a literal size
        reserve: t.array[t.uint32, 4]
        crc: t.uint32

    @struct
    class IMUState_(IdlStruct, typename=ns + "IMUState_"):
        quaternion: t.array[t.float32, 4]
        gyroscope: t.array[t.float32, 3]
        accelerometer: t.array[t.float32, 3]
        rpy: t.array[t.float32, 3]
        temperature: t.int16

    @struct
    class MotorState_(IdlStruct, typename=ns + "MotorState_"):
        mode: t.uint8
        q: t.float32
        dq: t.float32
        ddq: t.float32
        tau_est: t.float32
        temperature: t.array[t.int16, 2]
        vol: t.float32
        sensor: t.array[t.uint32, 2]
        motorstate: t.uint32
        reserve: t.array[t.uint32, 4]

    @struct
    class LowState_(IdlStruct, typename=ns + "LowState_"):
        version: t.array[t.uint32, 2]
        mode_pr: t.uint8
        mode_machine: t.uint8
        tick: t.uint32
        imu_state: IMUState_
        motor_state: t.array[MotorState_, um.NUM_MOTOR_SLOTS]  # type: ignore[misc]  # plugin wants a literal size
        wireless_remote: t.array[t.uint8, 40]
        reserve: t.array[t.uint32, 4]
        crc: t.uint32

    return {c.__name__: c for c in (MotorCmd_, LowCmd_, IMUState_, MotorState_, LowState_)}


def new_lowcmd() -> Any:
    """A zeroed DDS LowCmd_ (every motor disabled)."""
    T = idl_types()
    return T["LowCmd_"](mode_pr=um.MODE_PR, mode_machine=0,
                        motor_cmd=[T["MotorCmd_"](mode=0, q=0.0, dq=0.0, tau=0.0, kp=0.0,
                                                  kd=0.0, reserve=0)
                                   for _ in range(um.NUM_MOTOR_SLOTS)],
                        reserve=[0] * 4, crc=0)


def join_domain(domain_id: int, network_interface: str) -> Any:
    """A DomainParticipant on ``domain_id``, bound to ``network_interface`` if given."""
    from cyclonedds.domain import Domain, DomainParticipant

    if network_interface:
        known = _DOMAINS.get(domain_id)
        if known is None:
            xml = ("<CycloneDDS><Domain><General><Interfaces><NetworkInterface "
                   f'name="{network_interface}" priority="default" multicast="default"/>'
                   "</Interfaces></General></Domain></CycloneDDS>")
            try:
                _DOMAINS[domain_id] = (network_interface, Domain(domain_id, xml))
            except Exception as exc:
                raise HalError(f"unitree: cannot configure DDS domain {domain_id} on "
                               f"{network_interface!r} (already in use in this process?): "
                               f"{exc}") from exc
        elif known[0] != network_interface:
            raise HalError(f"unitree: DDS domain {domain_id} is already bound to {known[0]!r} "
                           f"in this process, not {network_interface!r}")
    try:
        return DomainParticipant(domain_id)
    except Exception as exc:
        raise HalError(f"unitree: cannot join DDS domain {domain_id}: {exc}") from exc


class UnitreeBackend(RobotBackend):
    """A Unitree G1 over DDS; see the module docstring."""

    name = "unitree"
    Options = UnitreeOptions
    options: UnitreeOptions

    def __init__(self, robot: RobotConfig, options: UnitreeOptions | None = None) -> None:
        super().__init__(robot, options)
        self._dds: dict[str, Any] = {}
        self._types: dict[str, type[Any]] = {}
        self._cmd: Any = None
        self._last: Any = None  # the newest valid LowState_
        self._last_time_s = 0.0
        self._fresh = False
        self._mode_machine = robot.mode_machine
        self.commands_sent = 0
        self.foreign_commands = 0  # LowCmd samples seen from another node
        self.fault_messages: tuple[str, ...] = ()

    # ------------------------------------------------------------------ lifecycle

    def _connect(self) -> None:
        from cyclonedds.core import Policy, Qos
        from cyclonedds.pub import DataWriter
        from cyclonedds.sub import DataReader
        from cyclonedds.topic import Topic

        T, o = idl_types(), self.options
        self._types = T
        dp = join_domain(o.domain_id, o.network_interface)
        cmd_topic = Topic(dp, o.lowcmd_topic, T["LowCmd_"])
        self._dds = {"participant": dp, "cmd_topic": cmd_topic,
                     "state": DataReader(dp, Topic(dp, o.lowstate_topic, T["LowState_"]),
                                         qos=Qos(Policy.History.KeepLast(8))),
                     "foreign": DataReader(dp, cmd_topic, qos=Qos(
                         Policy.History.KeepLast(64), Policy.IgnoreLocal.Participant))}
        self._await_start()
        self._dds["writer"] = DataWriter(dp, cmd_topic)
        self._cmd = new_lowcmd()

    def _await_start(self) -> None:
        """Listen for foreign commanders and the first valid LowState (see the docstring)."""
        o = self.options
        start = time.monotonic()
        while True:
            if self._foreign_samples():
                raise HalError(
                    f"unitree: another low-level commander is publishing {o.lowcmd_topic} "
                    f"(domain {o.domain_id}): refusing to start. Stop it (release sport mode "
                    "with the remote's debug mode, or the other controller) and retry")
            self._poll_state()
            waited = time.monotonic() - start
            if self._last is not None and waited >= o.foreign_check_s:
                break
            if waited > max(o.state_timeout_s, o.foreign_check_s):
                raise HalTimeoutError(f"unitree: no valid LowState on {o.lowstate_topic} "
                                      f"(domain {o.domain_id}) within {o.state_timeout_s} s")
            time.sleep(0.005)
        mm = int(self._last.mode_machine)
        if mm != self.robot.mode_machine:
            raise HalError(f"unitree: LowState.mode_machine = {mm} but {self.robot.source} is "
                           f"mode_machine {self.robot.mode_machine} ({self.robot.robot_id}): "
                           "wrong robot or wrong config")

    def _close(self, was_connected: bool) -> None:
        try:
            if was_connected and "writer" in self._dds:
                q = self._last_q() if self._last is not None else None
                damping = JointCommand.damping(self.robot, q)
                for _ in range(CLOSE_DAMPING_SAMPLES):  # best effort over UDP: repeat it
                    self._publish(damping)
                    time.sleep(0.002)
        finally:
            self._dds.clear()  # CycloneDDS deletes entities with their last reference

    # ------------------------------------------------------------------ I/O

    def _write_command(self, command: JointCommand) -> None:
        self._publish(command)
        self.commands_sent += 1

    def _publish(self, command: JointCommand) -> None:
        um.fill_lowcmd(self._cmd, command, mode_machine=self._mode_machine,
                       mode_pr=self.options.mode_pr)
        self._dds["writer"].write(self._cmd)

    def _read_state(self) -> RobotState:
        faults, messages = self._poll_state()
        foreign = self._foreign_samples()
        if foreign:
            self.foreign_commands += foreign
            faults |= Fault.COMMAND_DROPPED
            if self.options.foreign_commander == "fault":
                faults |= Fault.FOREIGN_COMMANDER
            messages.append(f"{foreign} LowCmd sample(s) from another commander")
        if not self._fresh:
            faults |= Fault.STALE
        self._fresh = False
        mask = self.options.motor_error_mask
        for slot, word in um.motor_errors(self._last, self.robot.n_joints, error_mask=mask):
            messages.append(f"{self.robot.joint_names[slot]}: motorstate {word:#010x}")
        self.fault_messages = tuple(messages)
        return um.state_from_lowstate(self._last, self.robot, timestamp_s=self._last_time_s,
                                      faults=faults, error_mask=mask)

    def _poll_state(self) -> tuple[Fault, list[str]]:
        """Take every LowState that arrived; keep the newest with a valid CRC."""
        faults, messages = Fault.NONE, []
        for sample in self._dds["state"].take(N=8):
            if not isinstance(sample, self._types["LowState_"]):
                continue  # an instance-state notice (e.g. the robot's writer went away)
            if self.options.check_state_crc and um.lowstate_crc(sample) != sample.crc:
                faults |= Fault.BUS_ERROR
                messages.append(f"LowState tick {sample.tick}: CRC mismatch, sample dropped")
                continue
            self._last, self._last_time_s, self._fresh = sample, time.monotonic(), True
            self._mode_machine = int(sample.mode_machine)
        return faults, messages

    def _foreign_samples(self) -> int:
        """LowCmd samples published by another participant since the last call."""
        lowcmd = self._types["LowCmd_"]
        return sum(isinstance(s, lowcmd) for s in self._dds["foreign"].take(N=64))

    def _last_q(self) -> np.ndarray:
        return np.array([m.q for m in self._last.motor_state[:self.robot.n_joints]])
