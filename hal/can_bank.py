"""An emulated bank of MIT-mode motors on CAN buses, driven by any lockstep backend's physics.

The bank joins the buses of a :class:`~rbfm_sdk.hal.can_config.CanMap` (python-can
``virtual`` in tests; any interface works) and behaves like the motors would: every frame
addressed to a motor is answered with a reply (as bgkatz firmware does); enable / disable /
zero frames switch motor mode or re-zero; command frames set the motor's MIT targets. The
targets of all motors form one :class:`JointCommand` for the wrapped backend (e.g. the MuJoCo
emulator, whose PD law at every physics step is the motor's law), and the replies carry the
wrapped backend's measured state, quantised as real motors quantise it.

Lockstep over CAN (the scheme): time moves only on a **SYNC frame** (id ``SYNC_ID`` = 0x080,
emulator-only; data = seq uint16 LE, dt in ns uint48 LE) that the host's ``advance(dt)`` sends
on every bus. The first SYNC of a sequence number to arrive (on any bus) writes the latest
targets to the wrapped backend and advances it by dt; then every motor on the bus the SYNC came
in on replies with its new state, so the host's read after ``advance()`` is post-step. Commands
never move time, so a run is deterministic whatever the thread timing.

A motor that was never enabled, or was disabled, is limp (kp = kd = tau = 0), like a real
driver outside motor mode. Fault injection (:meth:`MotorBank.inject`): a silent motor, corrupted
replies (short DLC, wrong id byte, out-of-range position), a motor error code, error frames and
bus-off (an error frame with the SocketCAN bus-off class, then silence on that bus) — the frames
a Linux host would see.
"""

from __future__ import annotations

import collections
import enum
import logging
import threading
from collections.abc import Sequence
from dataclasses import dataclass
from types import TracebackType
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import HalError
from rbfm_sdk.hal import can_codec as codec
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.can_config import SYNC_ID, CanMap, load_can_map
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState

log = logging.getLogger(__name__)

# Linux SocketCAN error classes (linux/can/error.h), in an error frame's arbitration id
CAN_ERR_CRTL, CAN_ERR_PROT, CAN_ERR_BUSOFF = 0x004, 0x008, 0x040
CAN_ERR_BUSERROR, CAN_ERR_RESTARTED = 0x080, 0x100


class BankFault(enum.Enum):
    SILENT = "silent"  # the motor neither answers nor takes commands (joint=)
    SHORT_REPLY = "short_reply"  # its replies go out with DLC 5 (joint=)
    WRONG_ID = "wrong_id"  # its replies carry a motor id no motor on the bus has (joint=)
    BAD_POSITION = "bad_position"  # its replies report -12.5 rad, far outside the joint (joint=)
    MOTOR_ERROR = "motor_error"  # its replies carry error code ``code`` (joint=)
    ERROR_FRAME = "error_frame"  # one protocol-error frame now (channel=)
    BUS_OFF = "bus_off"  # a bus-off error frame now, then silence on the bus (channel=)


def sync_payload(seq: int, dt_s: float) -> bytes:
    return (seq & 0xFFFF).to_bytes(2, "little") + round(dt_s * 1e9).to_bytes(6, "little")


def parse_sync(data: bytes | bytearray) -> tuple[int, float]:
    if len(data) != 8:
        raise codec.CanFrameError(f"SYNC frame: DLC {len(data)}, expected 8")
    return int.from_bytes(data[:2], "little"), int.from_bytes(data[2:], "little") / 1e9


@dataclass
class _Motor:
    slot: int  # SDK joint index
    can_id: int
    enabled: bool = False
    zero_rad: float = 0.0  # reported q = true q - zero_rad
    silent: bool = False
    corrupt: BankFault | None = None
    error_code: int = 0
    reply: Any = None  # the motor's reply can.Message, reused


class MotorBank:
    """The motors of ``can_map`` on ``channels`` (real channel names, in the map's bus order;
    default the map's names), driven by ``backend`` (lockstep; the bank connects and closes it).

    ``events`` keeps the last frames each motor took: ``(joint_index, Special | MitCommand)``.
    """

    def __init__(self, robot: RobotConfig, backend: RobotBackend, *,
                 can_map: CanMap | None = None, channels: Sequence[str] = (),
                 interface: str = "virtual", poll_s: float = 0.05) -> None:
        if not backend.lockstep:
            raise HalError(f"MotorBank: backend {backend.name!r} is not lockstep; the bank "
                           "moves its time on SYNC frames")
        self.robot, self.backend = robot, backend
        self.map = can_map if can_map is not None else load_can_map(robot)
        self.channels = tuple(channels) or self.map.channels
        if len(self.channels) != len(self.map.buses):
            raise HalError(f"MotorBank: {len(self.channels)} channels for "
                           f"{len(self.map.buses)} buses ({', '.join(self.map.channels)})")
        self.interface, self._poll_s = interface, poll_s
        self._motors = {ch: {m.can_id: _Motor(m.joint_index, m.can_id)
                             for m in self.map.motors_on(logical)}
                        for ch, logical in zip(self.channels, self.map.channels, strict=True)}
        self._by_joint = {m.slot: m for bus in self._motors.values() for m in bus.values()}
        self._ranges = [m.ranges for m in self.map.motors]
        self._master = {ch: self.map.bus(lg).master_id
                        for ch, lg in zip(self.channels, self.map.channels, strict=True)}
        n = robot.n_joints
        self._cmd = {k: np.zeros(n) for k in ("q", "dq", "kp", "kd", "tau")}
        self._bus_off: set[str] = set()
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._buses: dict[str, Any] = {}
        self._last_seq: int | None = None
        self._state: RobotState | None = None
        self.events: collections.deque[tuple[int, Any]] = collections.deque(maxlen=4096)
        self.command_frames = 0  # command frames taken by enabled motors
        self.syncs = 0  # simulation steps taken
        self.errors: list[BaseException] = []

    # ------------------------------------------------------------------ lifecycle

    def start(self) -> MotorBank:
        import can

        self.backend.connect()
        self._state = self.backend.read_state()
        self._cmd["q"][:] = self._state.q_rad
        for ch in self.channels:
            self._buses[ch] = can.Bus(interface=self.interface, channel=ch)
        for ch in self.channels:
            t = threading.Thread(target=self._serve, args=(ch,), name=f"can-bank-{ch}",
                                 daemon=True)
            t.start()
            self._threads.append(t)
        return self

    def stop(self) -> None:
        """Stop serving, shut the buses and close the wrapped backend; raises the first error
        a serving thread met (after cleaning up)."""
        self._stop.set()
        for t in self._threads:
            t.join()
        self._threads.clear()
        for bus in self._buses.values():
            bus.shutdown()
        self._buses.clear()
        self.backend.close()
        if self.errors:
            raise HalError(f"MotorBank: a bus thread failed: {self.errors[0]!r}") from (
                self.errors[0])

    def __enter__(self) -> MotorBank:
        return self.start()

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.stop()

    def body_state(self) -> RobotState | None:
        """The wrapped backend's latest state (IMU, ground-truth root): what an IMU beside the
        motor bus would report; the motors' own values travel in the replies."""
        with self._lock:
            return self._state

    # ------------------------------------------------------------------ fault injection

    def inject(self, fault: BankFault, *, joint: str | None = None, channel: str | None = None,
               code: int = int(codec.MotorErrorCode.OVER_CURRENT)) -> None:
        """Start ``fault`` on a motor (``joint`` name) or a bus (``channel``, the real name);
        it lasts until :meth:`clear`. Error frames are sent at once."""
        with self._lock:
            if fault in (BankFault.ERROR_FRAME, BankFault.BUS_OFF):
                ch = self._channel(channel)
                if fault is BankFault.BUS_OFF:
                    self._error_frame(ch, CAN_ERR_BUSOFF | CAN_ERR_CRTL)
                    self._bus_off.add(ch)
                else:
                    self._error_frame(ch, CAN_ERR_PROT | CAN_ERR_BUSERROR)
                return
            m = self._by_joint[self.robot.joint_index(str(joint))]
            if fault is BankFault.SILENT:
                m.silent = True
            elif fault is BankFault.MOTOR_ERROR:
                m.error_code = code
            else:
                m.corrupt = fault

    def clear(self) -> None:
        """End every injected fault; buses that were off come back (a 'restarted' frame)."""
        with self._lock:
            for m in self._by_joint.values():
                m.silent, m.corrupt, m.error_code = False, None, 0
            for ch in sorted(self._bus_off):
                self._error_frame(ch, CAN_ERR_RESTARTED)
            self._bus_off.clear()

    def _channel(self, channel: str | None) -> str:
        if channel not in self._buses:
            raise HalError(f"MotorBank: no bus {channel!r}; buses: {', '.join(self.channels)}")
        return channel

    def _error_frame(self, ch: str, error_class: int) -> None:
        import can

        self._buses[ch].send(can.Message(arbitration_id=error_class, is_error_frame=True,
                                         is_extended_id=False, dlc=8, data=bytes(8)))

    # ------------------------------------------------------------------ serving

    def _serve(self, ch: str) -> None:
        bus = self._buses[ch]
        while not self._stop.is_set():
            try:
                msg = bus.recv(timeout=self._poll_s)
                if msg is not None:
                    self._handle(ch, msg)
            except Exception as exc:  # a dead bank must be loud, not hang the host
                log.exception("MotorBank %s: serving failed", ch)
                self.errors.append(exc)
                return

    def _handle(self, ch: str, msg: Any) -> None:
        if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
            return
        with self._lock:
            if ch in self._bus_off:
                return
            if msg.arbitration_id == SYNC_ID:
                self._on_sync(ch, msg.data)
                return
            motor = self._motors[ch].get(msg.arbitration_id)
            if motor is None or motor.silent:
                return
            self._on_frame(motor, bytes(msg.data))
            self._reply(ch, motor)

    def _on_frame(self, m: _Motor, data: bytes) -> None:
        j = m.slot
        special = codec.special_code(data)
        if special is codec.Special.ENABLE or special is codec.Special.DISABLE:
            m.enabled = special is codec.Special.ENABLE
            self._limp(j)
        elif special is codec.Special.ZERO:
            m.zero_rad = float(self._true_q(j))
        elif len(data) == 8 and m.enabled:
            c = codec.decode_command(self._ranges[j], data)
            for key, value in zip(("q", "dq", "kp", "kd", "tau"), c, strict=True):
                self._cmd[key][j] = value
            self._cmd["q"][j] += m.zero_rad
            self.command_frames += 1
            self.events.append((j, c))
            return
        else:
            return  # a malformed or disabled-motor command changes nothing (but is answered)
        self.events.append((j, special))

    def _limp(self, j: int) -> None:
        self._cmd["q"][j] = self._true_q(j)
        for key in ("dq", "kp", "kd", "tau"):
            self._cmd[key][j] = 0.0

    def _true_q(self, j: int) -> float:
        assert self._state is not None
        return float(self._state.q_rad[j])

    def _on_sync(self, ch: str, data: bytes | bytearray) -> None:
        seq, dt_s = parse_sync(data)
        if seq != self._last_seq:
            self._last_seq = seq
            self.backend.write_command(self._joint_command())
            self.backend.advance(dt_s)
            self._state = self.backend.read_state()
            self.syncs += 1
        for m in self._motors[ch].values():
            if not m.silent:
                self._reply(ch, m)

    def _joint_command(self) -> JointCommand:
        """The motors' targets as one command, inside the joint limits (decoded targets can
        sit up to half a quantisation step outside them)."""
        r, c = self.robot, self._cmd
        return JointCommand(q_rad=np.clip(c["q"], r.q_min, r.q_max),
                            dq_rad_s=np.clip(c["dq"], -r.dq_max, r.dq_max),
                            kp_nm_per_rad=c["kp"].copy(), kd_nm_s_per_rad=c["kd"].copy(),
                            tau_ff_nm=np.clip(c["tau"], -r.tau_max, r.tau_max))

    def _reply(self, ch: str, m: _Motor) -> None:
        import can

        s, j = self._state, m.slot
        assert s is not None
        error = m.error_code or self._wrapped_error(s, j)
        reply = codec.MitReply(m.can_id, float(s.q_rad[j]) - m.zero_rad, float(s.dq_rad_s[j]),
                               float(s.tau_est_nm[j]), int(round(s.motor_temp_c[j])), error)
        data = bytearray(codec.encode_reply(self._ranges[j], reply))
        if m.corrupt is BankFault.SHORT_REPLY:
            data = data[:5]
        elif m.corrupt is BankFault.WRONG_ID:
            data[0] = max(self._motors[ch]) + 1
        elif m.corrupt is BankFault.BAD_POSITION:
            data[1] = data[2] = 0
        if len(data) != 8:  # a corrupted short frame
            self._buses[ch].send(can.Message(arbitration_id=self._master[ch], data=data,
                                             is_extended_id=False))
            return
        if m.reply is None:
            m.reply = can.Message(arbitration_id=self._master[ch], data=bytearray(8),
                                  is_extended_id=False)
        m.reply.data[:] = data  # one Message per motor, reused (send copies or serialises it)
        self._buses[ch].send(m.reply)

    @staticmethod
    def _wrapped_error(s: RobotState, j: int) -> int:
        if j not in s.fault_joints:
            return 0
        if Fault.OVER_TEMPERATURE in s.faults:
            return int(codec.MotorErrorCode.MOTOR_OVER_TEMPERATURE)
        if Fault.MOTOR_ERROR in s.faults:
            return int(codec.MotorErrorCode.OVER_CURRENT)
        return 0


def decoded_by_motors(robot: RobotConfig, can_map: CanMap, command: JointCommand
                      ) -> JointCommand:
    """``command`` as the motors see it after the MIT frames' quantisation (encode, then
    decode with each motor's ranges): what a direct emulator must be fed to match a CAN run."""
    frames = np.zeros((robot.n_joints, 8), np.uint8)
    codec.encode_commands(can_map.range_arrays(), command.q_rad, command.dq_rad_s,
                          command.kp_nm_per_rad, command.kd_nm_s_per_rad, command.tau_ff_nm,
                          frames)
    d = np.array([codec.decode_command(m.ranges, frames[m.joint_index].tobytes())
                  for m in can_map.motors])
    return JointCommand(q_rad=np.clip(d[:, 0], robot.q_min, robot.q_max), dq_rad_s=d[:, 1],
                        kp_nm_per_rad=d[:, 2], kd_nm_s_per_rad=d[:, 3], tau_ff_nm=d[:, 4])
