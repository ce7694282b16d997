"""The robot as data: load and validate ``firmware_configs/*.yaml``.

Every error names the file, the key and (where there is one) the joint, with the
valid range, e.g.::

    g1_29dof.yaml: joints[3] (left_knee_joint).q_min_rad = 3.0 > q_max_rad = 2.8798

Values cross module boundaries as frozen dataclasses; the per-joint numbers are
also exposed as read-only numpy arrays in SDK motor order (shape ``(n_joints,)``).
"""

from __future__ import annotations

import builtins
import dataclasses
import math
from dataclasses import dataclass, field
from functools import cached_property
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from rbfm_sdk.errors import ConfigError

DEFAULT_ROBOT = "g1_29dof"
SCHEMA_VERSION = 1
# Gain bounds from each joint's torque limit: a kp above tau_max / GAIN_SATURATION_Q_RAD
# saturates the motor at a 0.02 rad error (bang-bang, not a PD), a kd above
# tau_max / GAIN_SATURATION_DQ_RAD_S at 0.5 rad/s. The G1 table: kp <= 250 (4010 wrists) ..
# 6950 N·m/rad (7520-22 knees), kd <= 10 .. 278 N·m·s/rad; its stiff standby set and the
# damping mode's kd 8 are inside.
GAIN_SATURATION_Q_RAD = 0.02
GAIN_SATURATION_DQ_RAD_S = 0.5


@dataclass(frozen=True, kw_only=True)
class JointSpec:
    """One actuated joint, in SI units. ``index`` is the Unitree SDK motor index."""

    index: int
    name: str
    motor: str
    q_min_rad: float
    q_max_rad: float
    dq_max_rad_s: float
    tau_max_nm: float
    armature_kg_m2: float
    damping_nm_s_per_rad: float
    frictionloss_nm: float
    default_q_rad: float
    kp_nm_per_rad: float
    kd_nm_s_per_rad: float


@dataclass(frozen=True, kw_only=True)
class SafetyConfig:
    """Thresholds the safety supervisor and the HAL act on."""

    fall_height_m: float
    tilt_max_rad: float
    stale_state_s: float
    joint_velocity_factor: float
    motor_temp_enter_c: float
    motor_temp_exit_c: float


@dataclass(frozen=True, kw_only=True)
class DampingMode:
    """Gains of the damping mode every fault path ends in (kp is always 0)."""

    kd_nm_s_per_rad: float


@dataclass(frozen=True, kw_only=True)
class RobotConfig:
    """A validated robot description. Arrays are in SDK motor order."""

    source: str
    robot_id: str
    mode_machine: int
    control_dt_s: float
    initial_root_pos_m: tuple[float, float, float]
    initial_root_quat_wxyz: tuple[float, float, float, float]
    joints: tuple[JointSpec, ...]
    damping_mode: DampingMode
    safety: SafetyConfig
    schema_version: int = SCHEMA_VERSION
    _arrays: dict[str, np.ndarray] = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @cached_property
    def joint_names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    def joint_index(self, name: str) -> int:
        """SDK index of ``name``; the error lists the valid names."""
        try:
            return self.joint_names.index(name)
        except ValueError:
            raise ConfigError(
                f"{self.source}: unknown joint {name!r}; valid: {', '.join(self.joint_names)}"
            ) from None

    def array(self, attr: str) -> np.ndarray:
        """Per-joint ``attr`` of :class:`JointSpec` as a read-only float64 array."""
        if attr not in self._arrays:
            values = np.array([getattr(j, attr) for j in self.joints], dtype=np.float64)
            values.flags.writeable = False
            self._arrays[attr] = values
        return self._arrays[attr]

    @property
    def q_min(self) -> np.ndarray:
        return self.array("q_min_rad")

    @property
    def q_max(self) -> np.ndarray:
        return self.array("q_max_rad")

    @property
    def dq_max(self) -> np.ndarray:
        return self.array("dq_max_rad_s")

    @property
    def tau_max(self) -> np.ndarray:
        return self.array("tau_max_nm")

    @property
    def default_q(self) -> np.ndarray:
        return self.array("default_q_rad")

    @property
    def kp(self) -> np.ndarray:
        return self.array("kp_nm_per_rad")

    @property
    def kd(self) -> np.ndarray:
        return self.array("kd_nm_s_per_rad")

    @cached_property
    def kp_max(self) -> np.ndarray:
        """Upper bound of a joint's stiffness: ``tau_max / GAIN_SATURATION_Q_RAD``."""
        out = self.tau_max / GAIN_SATURATION_Q_RAD
        out.flags.writeable = False
        return out

    @cached_property
    def kd_max(self) -> np.ndarray:
        """Upper bound of a joint's damping gain: ``tau_max / GAIN_SATURATION_DQ_RAD_S``."""
        out = self.tau_max / GAIN_SATURATION_DQ_RAD_S
        out.flags.writeable = False
        return out

    def check_gains(self, kp: Any, kd: Any, what: str, *, positive_kp: bool = True) -> None:
        """Raise :class:`ConfigError` naming ``what``, the joint, the value and the valid range
        of the first gain out of bounds: kp in ``(0, kp_max]`` (``[0, kp_max]`` without
        ``positive_kp``; a tracker's kp of 0 leaves the joint limp and its feed-forward
        ``tau / kp`` divides by zero), kd in ``[0, kd_max]``; wrong lengths and NaN too."""
        n = self.n_joints
        for name, value, hi in (("kp_nm_per_rad", kp, self.kp_max),
                                ("kd_nm_s_per_rad", kd, self.kd_max)):
            v = np.asarray(value, dtype=np.float64)
            if v.shape != (n,):
                raise ConfigError(f"{what}: {name} has shape {v.shape}, expected ({n},)")
            strict = positive_kp and name == "kp_nm_per_rad"
            bad = ~np.isfinite(v) | (v > hi) | ((v <= 0) if strict else (v < 0))
            if np.any(bad):
                i = int(np.flatnonzero(bad)[0])
                lo = "(0" if strict else "[0"
                why = (" (kp 0: the joint is limp and the feed-forward tau / kp divides by "
                       "zero)" if strict and v[i] == 0 else "")
                raise ConfigError(
                    f"{what}: {name}[{i}] ({self.joint_names[i]}) = {v[i]:.6g}: outside the "
                    f"valid range {lo}, {hi[i]:.6g}] of {self.source} (tau_max "
                    f"{self.tau_max[i]:g} N·m){why}")


# --------------------------------------------------------------------------- loading


def config_path(name: str = DEFAULT_ROBOT) -> Path:
    """Path of a shipped config by name (``g1_29dof``), or ``name`` itself if it is a file."""
    candidate = Path(name)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        return candidate
    shipped = resources.files("rbfm_sdk.firmware_configs") / f"{name}.yaml"
    path = Path(str(shipped))
    if not path.exists():
        available = sorted(
            p.name.removesuffix(".yaml")
            for p in resources.files("rbfm_sdk.firmware_configs").iterdir()
            if p.name.endswith(".yaml") and "\njoints:" in p.read_text()  # robots, not tables
        )
        raise ConfigError(f"no robot config {name!r}; shipped: {', '.join(available)}")
    return path


# libyaml's safe loader where PyYAML was built with it (same documents, ~10x faster: the
# G1 body table took 0.46 s a parse in pure Python, twice on the tracker's start-up path)
YAML_LOADER: Any = getattr(yaml, "CSafeLoader", yaml.SafeLoader)


def read_yaml(path: Path) -> Any:
    """Parse a YAML file; an unreadable or malformed file is a :class:`ConfigError` naming it."""
    try:
        return yaml.load(path.read_text(), Loader=YAML_LOADER)
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read: {exc}") from exc
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path.name}: not valid YAML: {exc}") from exc


def load_robot_config(name_or_path: str | Path = DEFAULT_ROBOT) -> RobotConfig:
    """Load and validate a robot config (a shipped name or a YAML path)."""
    path = config_path(str(name_or_path))
    return parse_robot_config(read_yaml(path), source=path.name)


def parse_robot_config(raw: Any, *, source: str) -> RobotConfig:
    """Validate an already-parsed mapping; ``source`` names it in errors."""
    top = ConfigTable(raw, source, "")
    version = top.int("schema_version")
    if version != SCHEMA_VERSION:
        raise ConfigError(f"{source}: schema_version = {version}; this SDK reads {SCHEMA_VERSION}")
    joints_raw = top.get("joints")
    if not isinstance(joints_raw, list) or not joints_raw:
        raise ConfigError(f"{source}: joints must be a non-empty list of joint tables")
    joints = tuple(_parse_joint(i, item, source) for i, item in enumerate(joints_raw))
    _check_unique_names(joints, source)
    dm = ConfigTable(top.get("damping_mode"), source, "damping_mode")
    sf = ConfigTable(top.get("safety"), source, "safety")
    config = RobotConfig(
        source=source,
        schema_version=version,
        robot_id=top.str("robot_id"),
        mode_machine=top.int("mode_machine"),
        control_dt_s=top.positive("control_dt_s"),
        initial_root_pos_m=top.vector("initial_root_pos_m", 3),  # type: ignore[arg-type]
        initial_root_quat_wxyz=top.unit_quat("initial_root_quat_wxyz"),
        joints=joints,
        damping_mode=DampingMode(kd_nm_s_per_rad=dm.positive("kd_nm_s_per_rad")),
        safety=SafetyConfig(
            **{f.name: sf.positive(f.name) for f in dataclasses.fields(SafetyConfig)}
        ),
    )
    dm.done()
    sf.done()
    top.done()
    config.check_gains(config.kp, config.kd, f"{source}: joints", positive_kp=False)
    kd_damp = np.full(config.n_joints, config.damping_mode.kd_nm_s_per_rad)
    config.check_gains(np.zeros(config.n_joints), kd_damp, f"{source}: damping_mode",
                       positive_kp=False)
    if config.safety.motor_temp_exit_c > config.safety.motor_temp_enter_c:
        raise ConfigError(
            f"{source}: safety.motor_temp_exit_c = {config.safety.motor_temp_exit_c} > "
            f"motor_temp_enter_c = {config.safety.motor_temp_enter_c}"
        )
    return config


_JOINT_FLOATS = [f.name for f in dataclasses.fields(JointSpec) if f.type == "float"]


def _parse_joint(index: int, item: Any, source: str) -> JointSpec:
    name = item.get("name") if isinstance(item, dict) else None
    where = f"joints[{index}]" + (f" ({name})" if isinstance(name, str) else "")
    table = ConfigTable(item, source, where)
    values: dict[str, Any] = {"index": index, "name": table.str("name")}
    values["motor"] = table.str("motor")
    for key in _JOINT_FLOATS:
        values[key] = table.float(key)
    for key in ("dq_max_rad_s", "tau_max_nm"):
        table.require(values[key] > 0, key, values[key], "> 0")
    for key in ("armature_kg_m2", "damping_nm_s_per_rad", "frictionloss_nm", "kp_nm_per_rad",
                "kd_nm_s_per_rad"):
        table.require(values[key] >= 0, key, values[key], ">= 0")
    if values["q_min_rad"] > values["q_max_rad"]:
        raise ConfigError(
            f"{source}: {where}.q_min_rad = {values['q_min_rad']} > "
            f"q_max_rad = {values['q_max_rad']}"
        )
    lo, hi, q0 = values["q_min_rad"], values["q_max_rad"], values["default_q_rad"]
    table.require(lo <= q0 <= hi, "default_q_rad", q0, f"in [{lo}, {hi}]")
    table.done()
    return JointSpec(**values)


def _check_unique_names(joints: tuple[JointSpec, ...], source: str) -> None:
    seen: dict[str, int] = {}
    for j in joints:
        if j.name in seen:
            raise ConfigError(
                f"{source}: joints[{j.index}].name = {j.name!r} repeats joints[{seen[j.name]}]"
            )
        seen[j.name] = j.index


class ConfigTable:
    """Reads keys from one YAML mapping and remembers which were used: ``done()`` then fails
    on unknown keys, listing the valid ones. Every config loader of the SDK builds on it."""

    def __init__(self, raw: Any, source: str, where: str) -> None:
        if not isinstance(raw, dict):
            raise ConfigError(f"{source}: {where or 'top level'} must be a mapping, got {raw!r}")
        self.raw, self.source, self.where, self.used = raw, source, where, set[str]()

    def _key(self, key: str) -> str:
        return f"{self.source}: {self.where + '.' if self.where else ''}{key}"

    def get(self, key: str) -> Any:
        if key not in self.raw:
            raise ConfigError(f"{self._key(key)} is missing")
        self.used.add(key)
        return self.raw[key]

    def str(self, key: str) -> str:
        value = self.get(key)
        if not isinstance(value, str) or not value:
            raise ConfigError(f"{self._key(key)} = {value!r}: expected a non-empty string")
        return value

    def int(self, key: builtins.str) -> builtins.int:
        value = self.get(key)
        if isinstance(value, bool) or not isinstance(value, int):
            raise ConfigError(f"{self._key(key)} = {value!r}: expected an integer")
        return value

    def float(self, key: builtins.str) -> builtins.float:
        value = self.get(key)
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ConfigError(f"{self._key(key)} = {value!r}: expected a number")
        if not math.isfinite(value):
            raise ConfigError(f"{self._key(key)} = {value}: expected a finite number")
        return float(value)

    def positive(self, key: builtins.str) -> builtins.float:
        value = self.float(key)
        self.require(value > 0, key, value, "> 0")
        return value

    def vector(self, key: builtins.str, length: builtins.int) -> tuple[builtins.float, ...]:
        value = self.get(key)
        if not isinstance(value, list) or len(value) != length:
            got = len(value) if isinstance(value, list) else type(value).__name__
            raise ConfigError(f"{self._key(key)}: expected a list of {length} numbers, got {got}")
        out = []
        for i, v in enumerate(value):
            if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
                raise ConfigError(f"{self._key(key)}[{i}] = {v!r}: expected a finite number")
            out.append(float(v))
        return tuple(out)

    def unit_quat(
        self, key: builtins.str
    ) -> tuple[builtins.float, builtins.float, builtins.float, builtins.float]:
        q = self.vector(key, 4)
        norm = math.sqrt(sum(v * v for v in q))
        self.require(abs(norm - 1.0) < 1e-6, key, q, "a unit quaternion (w, x, y, z)")
        return q  # type: ignore[return-value]

    def require(self, ok: bool, key: builtins.str, value: Any, valid: builtins.str) -> None:
        if not ok:
            raise ConfigError(f"{self._key(key)} = {value}: must be {valid}")

    def done(self) -> None:
        unknown = sorted(set(self.raw) - self.used)
        if unknown:
            valid = ", ".join(sorted(self.used))
            raise ConfigError(
                f"{self.source}: unknown key(s) {', '.join(unknown)} in "
                f"{self.where or 'top level'}; valid: {valid}"
            )
