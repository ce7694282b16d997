"""The ``can`` backend: MIT-mode motors on one or more CAN buses, over python-can.

    robot = create_backend("can", cfg, interface="socketcan", channels=("can0", "can1", ...))
    robot = create_backend("can", cfg, lockstep=True, emulator="mujoco")   # all in-process

One **exchange** sends a frame to every motor (bus by bus, as the motor map splits them) and
gathers the replies until a deadline (``reply_timeout_s``). ``connect()`` enables every motor
explicitly (special frame FC) and refuses to start if one does not answer; ``write_command()``
is one exchange of command frames; ``read_state()`` returns the latest replies, polling the
motors (re-sending each its current frame, which changes nothing in MIT mode) when those are
older than ``state_max_age_s``; ``close()`` sends damping (kp 0, kd of the damping mode), then
disable frames.

Faults of the exchanges since the previous read are reported in :attr:`RobotState.faults` with
the joints in ``fault_joints`` (and in words in :attr:`CanBackend.fault_messages`):
MISSING_REPLY + STALE (a motor did not answer in time, or its reply was unusable: its values are
from an earlier exchange), MOTOR_MISSING (a motor from which no frame at all came by the
deadline: it is marked missing at that first timeout — fatal for the supervisor, which damps —
and no exchange waits for it again until it answers; its frames are still sent), BUS_ERROR
(error frames, malformed replies, a failed send, with COMMAND_DROPPED), BUS_OFF (a bus-off error
frame or a controller in the error state; latched per bus until that bus answers fully again),
MOTOR_ERROR (an error code in a reply, or a position far outside the joint's range) and
OVER_TEMPERATURE (a temperature error code). The safety supervisor damps on BUS_OFF /
MOTOR_MISSING / MOTOR_ERROR at once and on STALE when it lasts.

Lockstep (``lockstep=True``, for emulated motors only): ``advance(dt)`` sends a SYNC frame on
every bus; the motor bank (:mod:`rbfm_sdk.hal.can_bank`) steps its physics once and the motors
reply with their new state. ``clock_s()`` is then the simulated time.

There is no IMU on a motor bus: the IMU fields are those of a fixed base (the config's initial
orientation, no rotation), marked ``RobotState.imu = False`` (``has_imu`` False): the
supervisor refuses to leave PASSIVE on them and the runtime refuses to start, since a fall
could not be seen — except with an in-process ``emulator``, where the IMU fields and the
ground-truth root pose come from the emulator (standing in for the IMU a robot carries beside
its motor bus), so the supervisor's fall detection works in emulation.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import CommandError, ConfigError, HalError
from rbfm_sdk.hal import can_codec as codec
from rbfm_sdk.hal.base import BackendOptions, RobotBackend
from rbfm_sdk.hal.can_bank import CAN_ERR_BUSOFF, CAN_ERR_RESTARTED, sync_payload
from rbfm_sdk.hal.can_config import DEFAULT_CAN_MAP, SYNC_ID, load_can_map
from rbfm_sdk.hal.types import Fault, JointCommand, RobotState

INTERFACES = ("virtual", "socketcan")
CONNECT_TIMEOUT_S = 0.1  # the enable round waits at least this long for every motor
LOCKSTEP_REPLY_TIMEOUT_S = 2.0  # the exchange deadline in lockstep (see CanOptions)
Q_MARGIN_RAD = 0.1  # a reply further than this outside the joint range is a motor fault


@dataclass(frozen=True, kw_only=True)
class CanOptions(BackendOptions):
    """``channels``: real channel names in the motor map's bus order (empty: the map's own
    names); ``reply_timeout_s``: the exchange deadline (None: 10 ms — the busiest bus of the
    shipped map needs 2.6 ms of wire time per exchange at 1 Mbit/s; 2 s in lockstep, where it
    only has to catch silent motors: simulated time stands still meanwhile. With 0.25 s a
    stall of the bank's threads for a quarter second (a loaded 2-core VM) counts as silent
    motors, and the SYNC then goes out before their targets have landed: the step runs on
    stale targets (test_can_closed_loop failed once in a local CI run with differences of
    that size, 5.5 mrad against 1.3, and passed on every rerun);
    ``connect()`` waits at least 0.1 s); ``emulator``: a
    lockstep backend name (``mujoco``, ``mock``) to run an in-process
    :class:`~rbfm_sdk.hal.can_bank.MotorBank` on ``virtual``, built with ``emulator_options``."""

    interface: str = "virtual"
    channels: tuple[str, ...] = ()
    can_map: str = DEFAULT_CAN_MAP
    reply_timeout_s: float | None = None
    state_max_age_s: float = 0.005
    lockstep: bool = False
    emulator: str = ""
    emulator_options: dict[str, Any] | None = None
    max_bus_load: float = 0.5
    disable_on_close: bool = True

    def __post_init__(self) -> None:
        object.__setattr__(self, "channels", tuple(self.channels))
        if self.interface not in INTERFACES:
            raise ConfigError(f"can.interface = {self.interface!r}; valid: {', '.join(INTERFACES)}")
        if self.reply_timeout_s is not None and not self.reply_timeout_s > 0:
            raise ConfigError(f"can.reply_timeout_s = {self.reply_timeout_s}: must be > 0")
        if not 0 < self.max_bus_load <= 1:
            raise ConfigError(f"can.max_bus_load = {self.max_bus_load}: must be in (0, 1]")
        if self.emulator and (self.interface != "virtual" or not self.lockstep):
            raise ConfigError("can.emulator runs emulated motors: it needs interface='virtual' "
                              "and lockstep=True")
        if self.lockstep and not self.emulator and self.interface != "virtual":
            raise ConfigError("can.lockstep: simulated time needs emulated motors "
                              "(interface='virtual')")


class CanBackend(RobotBackend):
    """MIT-mode motors over python-can; see the module docstring."""

    name = "can"
    Options = CanOptions
    options: CanOptions
    EXCHANGES_PER_TICK = 2  # a poll at read_state and the command at write_command

    def __init__(self, robot: RobotConfig, options: CanOptions | None = None) -> None:
        super().__init__(robot, options)
        o = self.options
        self.lockstep = o.lockstep
        self.map = load_can_map(robot, o.can_map)
        self.channels = o.channels or self.map.channels
        if len(self.channels) != len(self.map.buses):
            raise ConfigError(f"can.channels: {len(self.channels)} given for the "
                              f"{len(self.map.buses)} buses of {self.map.source} "
                              f"({', '.join(self.map.channels)})")
        self._timeout_s = o.reply_timeout_s or (LOCKSTEP_REPLY_TIMEOUT_S if o.lockstep
                                                else 0.010)
        self.has_imu = bool(o.emulator)  # the emulator stands in for an IMU beside the bus
        n = robot.n_joints
        self._rng = self.map.range_arrays()
        self._encoder = codec.CommandEncoder(self._rng)
        self._kp_max = self._rng["kp_nm_per_rad"][:, 1]
        self._kd_max = self._rng["kd_nm_s_per_rad"][:, 1]
        self._slot_by_id = [{m.can_id: m.joint_index for m in self.map.motors_on(lg)}
                            for lg in self.map.channels]
        self._joints_on = [np.array([m.joint_index for m in self.map.motors_on(lg)])
                           for lg in self.map.channels]
        self._master = [b.master_id for b in self.map.buses]
        self._tx = np.zeros((n, 8), np.uint8)  # the frame each motor got last
        self._rx = np.zeros((n, 8), np.uint8)
        self._got = np.zeros(n, bool)
        self._heard = np.zeros(n, bool)  # any frame of the motor's id, even an unusable one
        self.missing = np.zeros(n, bool)  # marked missing: no exchange waits for these
        self._q, self._dq, self._tau = np.zeros(n), np.zeros(n), np.zeros(n)
        self._temp = np.zeros(n)
        self._buses: list[Any] = []
        self._msgs: list[Any] = []
        self._bus_off: set[int] = set()
        self._faults, self._fault_joints, self._messages = Fault.NONE, set[int](), list[str]()
        self._time_s = 0.0
        self._state_time_s = -np.inf
        self._seq = 0
        self._waiting = 0  # replies still expected on the bus being gathered
        self.bank: Any = None  # the in-process MotorBank when ``emulator`` is set
        self.commands_sent = 0
        self.fault_messages: tuple[str, ...] = ()

    # ------------------------------------------------------------------ lifecycle

    def emulator(self) -> Any | None:
        """The emulator behind the emulated motor bank (the virtual bus), else ``None``."""
        return None if self.bank is None else self.bank.backend

    def _connect(self) -> None:
        import can

        self._check_budget()
        if self.options.emulator:
            from rbfm_sdk.hal.can_bank import MotorBank
            from rbfm_sdk.hal.registry import create_backend

            emulator = create_backend(self.options.emulator, self.robot,
                                      **(self.options.emulator_options or {}))
            self.bank = MotorBank(self.robot, emulator, can_map=self.map, channels=self.channels,
                                  interface=self.options.interface).start()
        for ch in self.channels:
            self._buses.append(can.Bus(interface=self.options.interface, channel=ch))
        self._msgs = [can.Message(arbitration_id=m.can_id, data=bytearray(8),
                                  is_extended_id=False) for m in self.map.motors]
        self._tx[:] = np.frombuffer(codec.special_frame(codec.Special.ENABLE), np.uint8)
        timeout_s = max(self._timeout_s, CONNECT_TIMEOUT_S)
        self.missing[:] = False
        self._exchange(timeout_s=timeout_s)
        missing = [self.robot.joint_names[j] for j in np.flatnonzero(~self._got)]
        self.missing[:] = False  # connect refuses instead (below)
        self._faults, self._fault_joints, self._messages = Fault.NONE, set(), []
        if missing:
            raise HalError(f"can: no reply to the enable frame from {', '.join(missing)} within "
                           f"{timeout_s * 1e3:.1f} ms; check power, wiring, ids, bitrate")

    def _check_budget(self) -> None:
        rate = self.EXCHANGES_PER_TICK / self.robot.control_dt_s
        for channel, load in self.map.bus_load(rate).items():
            if load > self.options.max_bus_load:
                raise ConfigError(
                    f"{self.map.source}: bus {channel} would run at {load:.0%} load "
                    f"({len(self.map.motors_on(channel))} motors, {rate:g} exchanges/s); "
                    f"max_bus_load is {self.options.max_bus_load:.0%}: split the motors over "
                    "more buses or lower the rate")

    def _close(self, was_connected: bool) -> None:
        try:
            if was_connected:
                self._encode(JointCommand.damping(self.robot, self._q))
                self._exchange()
                if self.options.disable_on_close:
                    self._tx[:] = np.frombuffer(codec.special_frame(codec.Special.DISABLE),
                                                np.uint8)
                    self._exchange()
        finally:
            for bus in self._buses:
                bus.shutdown()
            self._buses.clear()
            if self.bank is not None:
                bank, self.bank = self.bank, None
                bank.stop()

    # ------------------------------------------------------------------ time

    def clock_s(self) -> float:
        return self._time_s if self.lockstep else time.monotonic()

    def advance(self, dt_s: float) -> None:
        """Lockstep: one SYNC on every bus; the emulated motors step and reply."""
        if not self.lockstep:
            super().advance(dt_s)
        self._require_connected("advance")
        with self._io_lock:  # an exchange: never beside a damp() of another thread
            self._seq = (self._seq + 1) & 0xFFFF
            self._time_s += dt_s
            self._exchange(sync=sync_payload(self._seq, dt_s))

    # ------------------------------------------------------------------ I/O

    def _write_command(self, command: JointCommand) -> None:
        for field, value, top in (("kp_nm_per_rad", command.kp_nm_per_rad, self._kp_max),
                                  ("kd_nm_s_per_rad", command.kd_nm_s_per_rad, self._kd_max)):
            over = np.flatnonzero(value > top)
            if over.size:
                j = int(over[0])
                raise CommandError(
                    f"JointCommand.{field}[{j}] ({self.robot.joint_names[j]}) = {value[j]:.6g}: "
                    f"outside the motor's MIT range [0, {top[j]:.6g}] ({self.map.source}, "
                    f"model {self.map.motors[j].model})")
        self._encode(command)
        self._exchange()
        self.commands_sent += 1

    def _encode(self, c: JointCommand) -> None:
        self._encoder.encode(c.q_rad, c.dq_rad_s, c.kp_nm_per_rad, c.kd_nm_s_per_rad,
                             c.tau_ff_nm, self._tx)

    def _read_state(self) -> RobotState:
        if self.clock_s() - self._state_time_s > self.options.state_max_age_s:
            self._exchange()  # poll: every motor gets its current frame again
        faults, joints = self._take_faults()
        body = self.bank.body_state() if self.bank is not None else None
        if body is None:  # a fixed base: no IMU on a motor bus
            quat, gyro = np.array(self.robot.initial_root_quat_wxyz), np.zeros(3)
            accel, root = np.array([0.0, 0.0, 9.81]), None
        else:
            quat, gyro, accel, root = (body.imu_quat_wxyz.copy(), body.gyro_rad_s.copy(),
                                       body.accel_m_s2.copy(), body.root)
        return RobotState(
            timestamp_s=self._state_time_s, q_rad=self._q.copy(), dq_rad_s=self._dq.copy(),
            tau_est_nm=self._tau.copy(), imu_quat_wxyz=quat, gyro_rad_s=gyro, accel_m_s2=accel,
            motor_temp_c=self._temp.copy(), faults=faults, fault_joints=joints, root=root,
            imu=body is not None)

    def _take_faults(self) -> tuple[Fault, tuple[int, ...]]:
        faults, joints = self._faults, set(self._fault_joints)
        for b in self._bus_off:
            faults |= Fault.BUS_OFF
            joints.update(int(j) for j in self._joints_on[b])
        self.fault_messages = tuple(dict.fromkeys(self._messages))  # each once, in order
        self._faults, self._fault_joints, self._messages = Fault.NONE, set(), []
        return faults, tuple(sorted(joints))

    def _fault(self, flags: Fault, joints: Any, message: str) -> None:
        self._faults |= flags
        self._fault_joints.update(int(j) for j in joints)
        self._messages.append(message)

    # ------------------------------------------------------------------ the exchange

    def _exchange(self, sync: bytes | None = None, timeout_s: float | None = None) -> None:
        """Send every motor its frame in ``_tx`` (or a SYNC on every bus), gather replies."""
        import can

        for b, bus in enumerate(self._buses):
            self._drain(b, bus)
        self._got[:] = False
        for b, bus in enumerate(self._buses):
            try:
                if sync is not None:
                    bus.send(can.Message(arbitration_id=SYNC_ID, data=sync, is_extended_id=False))
                else:
                    for j in self._joints_on[b]:
                        msg = self._msgs[j]
                        msg.data[:] = self._tx[j].tobytes()
                        bus.send(msg)
            except can.CanError as exc:
                self._fault(Fault.BUS_ERROR | Fault.COMMAND_DROPPED, self._joints_on[b],
                            f"{self.channels[b]}: send failed: {exc}")
                self._check_state(b, bus)
        self._gather(timeout_s or self._timeout_s)
        self._decode()

    def _gather(self, timeout_s: float) -> None:
        deadline = time.perf_counter() + timeout_s
        self._heard[:] = False
        for b, bus in enumerate(self._buses):
            self._waiting = int(np.count_nonzero(~self.missing[self._joints_on[b]]))
            while self._waiting:
                # past the deadline, still take what has already arrived (timeout 0)
                msg = bus.recv(timeout=max(deadline - time.perf_counter(), 0.0))
                if msg is None:
                    break
                self._take(b, msg)
        missing = np.flatnonzero(~self._got)
        if missing.size:
            names = ", ".join(self.robot.joint_names[j] for j in missing)
            self._fault(Fault.MISSING_REPLY | Fault.STALE, missing,
                        f"no valid reply within {timeout_s * 1e3:.1f} ms from {names}")
        self.missing &= ~self._got  # a motor that answers again is awaited again
        new = ~self._got & ~self._heard & ~self.missing
        if new.any():
            names = ", ".join(self.robot.joint_names[j] for j in np.flatnonzero(new))
            self._messages.append(f"{names}: silent for a whole exchange "
                                  f"({timeout_s * 1e3:.1f} ms): marked missing, no longer "
                                  "waited for")
            self.missing |= new
        if self.missing.any():
            self._fault(Fault.MOTOR_MISSING, np.flatnonzero(self.missing), "missing: " + ", ".join(
                self.robot.joint_names[j] for j in np.flatnonzero(self.missing)))
        for b, joints in enumerate(self._joints_on):
            if b in self._bus_off and self._got[joints].all():
                self._bus_off.discard(b)

    def _drain(self, b: int, bus: Any) -> None:
        """Late replies of an earlier exchange are dropped (one from a motor marked missing
        gets it awaited again); error frames are taken."""
        while (msg := bus.recv(timeout=0)) is not None:
            if msg.is_error_frame:
                self._take(b, msg)
            elif msg.arbitration_id == self._master[b] and len(msg.data):
                j = self._slot_by_id[b].get(msg.data[0])
                if j is not None:
                    self.missing[j] = False
        self._check_state(b, bus)

    def _check_state(self, b: int, bus: Any) -> None:
        import can

        if bus.state is can.BusState.ERROR:
            self._bus_off.add(b)

    def _take(self, b: int, msg: Any) -> None:
        ch, data = self.channels[b], msg.data
        if msg.is_error_frame:
            if msg.arbitration_id & CAN_ERR_RESTARTED:
                self._bus_off.discard(b)
                self.missing[self._joints_on[b]] = False  # the bus is back: await them again
            elif msg.arbitration_id & CAN_ERR_BUSOFF:
                self._bus_off.add(b)
                self._fault(Fault.BUS_OFF, self._joints_on[b], f"{ch}: bus-off")
            else:
                self._fault(Fault.BUS_ERROR, (), f"{ch}: error frame, class "
                            f"{msg.arbitration_id:#05x}")
            return
        if msg.arbitration_id != self._master[b] or msg.is_extended_id or msg.is_remote_frame:
            return  # not a motor reply (another node's traffic)
        j = self._slot_by_id[b].get(data[0]) if len(data) else None
        if j is not None:
            self._heard[j] = True
        if j is None:
            self._fault(Fault.BUS_ERROR, (), f"{ch}: reply from unknown motor id "
                        f"{data[0] if len(data) else '(empty)'}")
        elif len(data) != 8:
            self._fault(Fault.BUS_ERROR, (j,), f"{ch}: reply from motor {data[0]} "
                        f"({self.robot.joint_names[j]}) has DLC {len(data)}, expected 8")
        else:
            self._rx[j] = np.frombuffer(data, np.uint8)
            if not self._got[j]:
                self._got[j] = True
                if not self.missing[j]:  # a missing motor is not counted as awaited
                    self._waiting -= 1

    def _decode(self) -> None:
        got = self._got
        if not got.any():
            return
        q, dq, tau, temp, err = codec.decode_replies(self._rng, self._rx)
        r = self.robot
        bad_q = got & ((q < r.q_min - Q_MARGIN_RAD) | (q > r.q_max + Q_MARGIN_RAD))
        for j in np.flatnonzero(bad_q):
            self._fault(Fault.MOTOR_ERROR, (j,), f"{r.joint_names[j]} reports q = {q[j]:.4f} "
                        f"rad, outside [{r.q_min[j]:.4f}, {r.q_max[j]:.4f}] by > {Q_MARGIN_RAD}")
        ok = got & ~bad_q
        self._q[ok], self._dq[ok], self._tau[ok], self._temp[ok] = q[ok], dq[ok], tau[ok], temp[ok]
        for j in np.flatnonzero(ok & (err != 0)):
            flags = Fault.MOTOR_ERROR
            if err[j] in codec.OVER_TEMPERATURE_CODES:
                flags |= Fault.OVER_TEMPERATURE
            self._fault(flags, (j,), f"{r.joint_names[j]} reports error code {err[j]} "
                        f"({_code_name(int(err[j]))})")
        self._state_time_s = self.clock_s()


def _code_name(code: int) -> str:
    try:
        return codec.MotorErrorCode(code).name
    except ValueError:
        return "unknown"
