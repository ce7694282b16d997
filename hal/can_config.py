"""The CAN motor map as data: load and validate ``firmware_configs/g1_29dof_can.yaml``.

The map says, per joint of a :class:`~rbfm_sdk.config.RobotConfig`, which bus channel and CAN
id its MIT-mode motor answers on and which motor model (MIT quantisation ranges) it is.
Errors name the file, the key and the joint, e.g.::

    g1_29dof_can.yaml: motors[3] (left_knee_joint).model = '5020': kd_nm_s_per_rad
    [0, 10] does not cover 12.5 (...)

Checks: unknown keys; every robot joint mapped exactly once; ids in 1..0x7FF, unique per bus
and distinct from the bus's ``master_id`` and the emulator SYNC id; each used model's ranges
cover the joint's position limits, ±dq_max, ±tau_max, kp 0 .. the configured kp, kd 0 .. the
larger of the configured kd and the damping mode's kd.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.config import ConfigTable, RobotConfig, config_path, read_yaml
from rbfm_sdk.errors import ConfigError

DEFAULT_CAN_MAP = "g1_29dof_can"
SCHEMA_VERSION = 1
SYNC_ID = 0x080  # emulator-only lockstep SYNC frame (CANopen's SYNC id); see can_bank
BITS_PER_FRAME = 130  # 8-byte standard frame incl. worst-case stuffing and IFS (DEPENDENCIES)
RANGE_KEYS = ("position_rad", "velocity_rad_s", "kp_nm_per_rad", "kd_nm_s_per_rad", "torque_nm")


@dataclass(frozen=True, kw_only=True)
class MitRanges:
    """Quantisation ranges ``(min, max)`` of one MIT motor model (host and motor must agree)."""

    position_rad: tuple[float, float]
    velocity_rad_s: tuple[float, float]
    kp_nm_per_rad: tuple[float, float]
    kd_nm_s_per_rad: tuple[float, float]
    torque_nm: tuple[float, float]


@dataclass(frozen=True, kw_only=True)
class BusSpec:
    """One CAN bus: its logical channel name, bit rate and the id replies are sent to."""

    channel: str
    bitrate_bit_s: int
    master_id: int


@dataclass(frozen=True, kw_only=True)
class MotorSlot:
    """One motor: the joint (SDK index and name) it drives, where it sits, what it is."""

    joint_index: int
    joint: str
    channel: str
    can_id: int
    model: str
    ranges: MitRanges


@dataclass(frozen=True, kw_only=True)
class CanMap:
    """A validated motor map. ``motors`` is in SDK joint order (``motors[i].joint_index == i``)."""

    source: str
    buses: tuple[BusSpec, ...]
    motors: tuple[MotorSlot, ...]

    @property
    def channels(self) -> tuple[str, ...]:
        return tuple(b.channel for b in self.buses)

    def bus(self, channel: str) -> BusSpec:
        return next(b for b in self.buses if b.channel == channel)

    def motors_on(self, channel: str) -> tuple[MotorSlot, ...]:
        return tuple(m for m in self.motors if m.channel == channel)

    def range_arrays(self) -> dict[str, np.ndarray]:
        """Per-joint ranges for the vectorised codec: ``{key: (n, 2) [min, max]}``."""
        return {k: np.array([getattr(m.ranges, k) for m in self.motors], dtype=np.float64)
                for k in RANGE_KEYS}

    def bus_load(self, exchanges_per_s: float) -> dict[str, float]:
        """Fraction of each bus's bit rate used by ``exchanges_per_s`` command+reply rounds."""
        return {
            b.channel: len(self.motors_on(b.channel)) * 2 * BITS_PER_FRAME * exchanges_per_s
            / b.bitrate_bit_s
            for b in self.buses
        }


# --------------------------------------------------------------------------- loading


def load_can_map(robot: RobotConfig, name_or_path: str | Path = DEFAULT_CAN_MAP) -> CanMap:
    """Load a shipped map by name (``g1_29dof_can``) or a YAML path and check it against
    ``robot``."""
    path = config_path(str(name_or_path))
    raw = read_yaml(path)
    return parse_can_map(raw, robot, source=path.name)


def parse_can_map(raw: Any, robot: RobotConfig, *, source: str) -> CanMap:
    """Validate an already-parsed mapping; ``source`` names it in errors."""
    top = ConfigTable(raw, source, "")
    version = top.int("schema_version")
    if version != SCHEMA_VERSION:
        raise ConfigError(f"{source}: schema_version = {version}; this SDK reads {SCHEMA_VERSION}")
    robot_id = top.str("robot_id")
    if robot_id != robot.robot_id:
        raise ConfigError(f"{source}: robot_id = {robot_id!r} but the robot config "
                          f"{robot.source} is {robot.robot_id!r}")
    buses = _parse_buses(top.get("buses"), source)
    models = _parse_models(top.get("motor_models"), source)
    motors = _parse_motors(top.get("motors"), source, robot, buses, models)
    top.done()
    return CanMap(source=source, buses=buses, motors=motors)


def _list(value: Any, source: str, key: str) -> list[Any]:
    if not isinstance(value, list) or not value:
        raise ConfigError(f"{source}: {key} must be a non-empty list")
    return value


def _can_id(table: ConfigTable, key: str) -> int:
    value = table.int(key)
    table.require(0 <= value <= 0x7FF, key, value, "a standard 11-bit id in [0, 0x7FF]")
    return value


def _parse_buses(raw: Any, source: str) -> tuple[BusSpec, ...]:
    buses: list[BusSpec] = []
    for i, item in enumerate(_list(raw, source, "buses")):
        t = ConfigTable(item, source, f"buses[{i}]")
        bus = BusSpec(channel=t.str("channel"), bitrate_bit_s=t.int("bitrate_bit_s"),
                      master_id=_can_id(t, "master_id"))
        t.require(bus.bitrate_bit_s > 0, "bitrate_bit_s", bus.bitrate_bit_s, "> 0")
        t.require(bus.master_id != SYNC_ID, "master_id", bus.master_id,
                  f"different from the emulator SYNC id {SYNC_ID:#x}")
        t.done()
        if any(b.channel == bus.channel for b in buses):
            raise ConfigError(f"{source}: buses[{i}].channel = {bus.channel!r} is declared twice")
        buses.append(bus)
    return tuple(buses)


def _parse_models(raw: Any, source: str) -> dict[str, MitRanges]:
    if not isinstance(raw, dict) or not raw:
        raise ConfigError(f"{source}: motor_models must be a non-empty mapping")
    models: dict[str, MitRanges] = {}
    for name, item in raw.items():
        t = ConfigTable(item, source, f"motor_models.{name}")
        ranges: dict[str, tuple[float, float]] = {}
        for key in RANGE_KEYS:
            lo, hi = t.vector(key, 2)
            t.require(lo < hi, key, [lo, hi], "[min, max] with min < max")
            ranges[key] = (lo, hi)
        t.done()
        models[str(name)] = MitRanges(**ranges)
    return models


def _parse_motors(raw: Any, source: str, robot: RobotConfig, buses: tuple[BusSpec, ...],
                  models: dict[str, MitRanges]) -> tuple[MotorSlot, ...]:
    by_joint: dict[int, tuple[int, MotorSlot]] = {}
    ids: dict[tuple[str, int], int] = {}
    bus_by_name = {b.channel: b for b in buses}
    for i, item in enumerate(_list(raw, source, "motors")):
        name = item.get("joint") if isinstance(item, dict) else None
        where = f"motors[{i}]" + (f" ({name})" if isinstance(name, str) else "")
        t = ConfigTable(item, source, where)
        joint = t.str("joint")
        if joint not in robot.joint_names:
            raise ConfigError(f"{source}: {where}.joint = {joint!r} is not a joint of "
                              f"{robot.source}; valid: {', '.join(robot.joint_names)}")
        channel, can_id, model = t.str("channel"), _can_id(t, "id"), t.str("model")
        t.done()
        if channel not in bus_by_name:
            raise ConfigError(f"{source}: {where}.channel = {channel!r}; declared buses: "
                              f"{', '.join(bus_by_name)}")
        bus = bus_by_name[channel]
        t.require(can_id not in (0, bus.master_id, SYNC_ID), "id", can_id,
                  f"not 0, not the bus master_id {bus.master_id} and not the SYNC id {SYNC_ID:#x}")
        if (channel, can_id) in ids:
            first = ids[(channel, can_id)]
            raise ConfigError(f"{source}: {where}.id = {can_id} repeats motors[{first}] "
                              f"({raw[first]['joint']}) on bus {channel}")
        ids[(channel, can_id)] = i
        if model not in models:
            raise ConfigError(f"{source}: {where}.model = {model!r}; motor_models: "
                              f"{', '.join(models)}")
        index = robot.joint_index(joint)
        if index in by_joint:
            raise ConfigError(f"{source}: {where}: joint {joint} is already mapped by "
                              f"motors[{by_joint[index][0]}]")
        _check_cover(robot, index, models[model], f"{source}: {where}.model = {model!r}")
        by_joint[index] = (i, MotorSlot(joint_index=index, joint=joint, channel=channel,
                                        can_id=can_id, model=model, ranges=models[model]))
    missing = [robot.joint_names[j] for j in range(robot.n_joints) if j not in by_joint]
    if missing:
        raise ConfigError(f"{source}: motors: no motor for joint(s) {', '.join(missing)}")
    return tuple(by_joint[j][1] for j in range(robot.n_joints))


def _check_cover(robot: RobotConfig, j: int, r: MitRanges, where: str) -> None:
    """The model's ranges must hold everything this joint may be commanded or report."""
    spec = robot.joints[j]
    kd_need = max(spec.kd_nm_s_per_rad, robot.damping_mode.kd_nm_s_per_rad)
    needs = {
        "position_rad": (spec.q_min_rad, spec.q_max_rad, "the joint limits"),
        "velocity_rad_s": (-spec.dq_max_rad_s, spec.dq_max_rad_s, "±dq_max_rad_s"),
        "kp_nm_per_rad": (0.0, spec.kp_nm_per_rad, "0 .. kp_nm_per_rad"),
        "kd_nm_s_per_rad": (0.0, kd_need, "0 .. max(kd_nm_s_per_rad, damping_mode kd)"),
        "torque_nm": (-spec.tau_max_nm, spec.tau_max_nm, "±tau_max_nm"),
    }
    for key, (lo, hi, what) in needs.items():
        rlo, rhi = getattr(r, key)
        if not (rlo <= lo and hi <= rhi):
            raise ConfigError(
                f"{where}: {key} [{rlo:g}, {rhi:g}] does not cover [{lo:g}, {hi:g}] "
                f"({what} of {spec.name} in {robot.source})"
            )
