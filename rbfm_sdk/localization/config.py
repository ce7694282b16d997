"""Load and validate ``firmware_configs/<robot>_localization.yaml``.

Every error names the file and the key, e.g.
``g1_29dof_localization.yaml: trackers[0] (pelvis).mount_pos_m: expected a list of 3 numbers``;
unknown keys are errors that list the valid ones (the robot-config reader's rules).
"""

from __future__ import annotations

import dataclasses
import os
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from rbfm_sdk.config import ConfigTable, read_yaml
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.emulator import Impairments
from rbfm_sdk.localization.filter import FilterConfig
from rbfm_sdk.localization.so3 import Transform
from rbfm_sdk.localization.world import CalibrationConfig

DEFAULT_LOCALIZATION = "g1_29dof_localization"
SCHEMA_VERSION = 1
ROLES = ("root", "target")
CLOCK_SYNCS = ("source", "offset")


@dataclass(frozen=True, kw_only=True)
class StreamConfig:
    host: str
    port: int
    token_env: str  # environment variable holding the shared token
    rate_hz: float
    clock_sync: str  # "source" | "offset"
    connect_timeout_s: float
    backoff_min_s: float
    backoff_max_s: float

    def token(self) -> str | None:
        """The shared token from ``token_env`` (``None`` when unset or empty)."""
        return os.environ.get(self.token_env) or None


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    name: str
    role: str  # "root" (the pelvis) | "target" (the hand)
    mount: Transform  # T_body_tracker: the tracker's pose in the body it is fixed to
    filter: FilterConfig


@dataclass(frozen=True, kw_only=True)
class LocalizationConfig:
    source: str
    robot_id: str
    stream: StreamConfig
    calibration: CalibrationConfig
    trackers: tuple[TrackerConfig, ...]
    emulator: Impairments
    schema_version: int = SCHEMA_VERSION

    def role(self, role: str) -> TrackerConfig | None:
        return next((t for t in self.trackers if t.role == role), None)

    @property
    def root(self) -> TrackerConfig:
        tracker = self.role("root")
        assert tracker is not None  # the loader requires one
        return tracker

    @property
    def target(self) -> TrackerConfig | None:
        return self.role("target")


def localization_config_path(name: str = DEFAULT_LOCALIZATION) -> Path:
    candidate = Path(name)
    if candidate.suffix in (".yaml", ".yml") or candidate.exists():
        return candidate
    shipped = Path(str(resources.files("rbfm_sdk.firmware_configs") / f"{name}.yaml"))
    if not shipped.exists():
        raise ConfigError(f"no localisation config {name!r} (looked for {shipped})")
    return shipped


def load_localization_config(name_or_path: str | Path = DEFAULT_LOCALIZATION) -> LocalizationConfig:
    path = localization_config_path(str(name_or_path))
    raw = read_yaml(path)
    return parse_localization_config(raw, source=path.name)


def parse_localization_config(raw: Any, *, source: str) -> LocalizationConfig:
    top = ConfigTable(raw, source, "")
    version = top.int("schema_version")
    if version != SCHEMA_VERSION:
        raise ConfigError(f"{source}: schema_version = {version}; this SDK reads {SCHEMA_VERSION}")
    defaults = _filter_values(ConfigTable(top.get("filter"), source, "filter"), {})
    trackers_raw = top.get("trackers")
    if not isinstance(trackers_raw, list) or not trackers_raw:
        raise ConfigError(f"{source}: trackers must be a non-empty list of tracker tables")
    trackers = tuple(_tracker(i, t, source, defaults) for i, t in enumerate(trackers_raw))
    _check_trackers(trackers, source)
    config = LocalizationConfig(
        source=source, schema_version=version, robot_id=top.str("robot_id"),
        stream=_stream(ConfigTable(top.get("stream"), source, "stream")),
        calibration=_calibration(ConfigTable(top.get("calibration"), source, "calibration")),
        trackers=trackers,
        emulator=_emulator(ConfigTable(top.get("emulator"), source, "emulator")),
    )
    top.done()
    return config


def _stream(m: ConfigTable) -> StreamConfig:
    port = m.int("port")
    m.require(0 < port <= 65535, "port", port, "in [1, 65535]")
    clock_sync = m.str("clock_sync")
    m.require(clock_sync in CLOCK_SYNCS, "clock_sync", clock_sync, f"one of {CLOCK_SYNCS}")
    cfg = StreamConfig(
        host=m.str("host"), port=port, token_env=m.str("token_env"),
        rate_hz=m.positive("rate_hz"), clock_sync=clock_sync,
        connect_timeout_s=m.positive("connect_timeout_s"),
        backoff_min_s=m.positive("backoff_min_s"), backoff_max_s=m.positive("backoff_max_s"),
    )
    m.require(cfg.backoff_min_s <= cfg.backoff_max_s, "backoff_min_s", cfg.backoff_min_s,
              f"<= backoff_max_s = {cfg.backoff_max_s}")
    m.done()
    return cfg


def _calibration(m: ConfigTable) -> CalibrationConfig:
    samples = m.int("samples")
    m.require(samples >= 1, "samples", samples, ">= 1")
    cfg = CalibrationConfig(samples=samples, max_motion_m=m.positive("max_motion_m"),
                            floor_z_m=m.float("floor_z_m"))
    m.done()
    return cfg


def _filter_values(m: ConfigTable, base: dict[str, Any]) -> dict[str, Any]:
    """Every :class:`FilterConfig` key present in ``m`` over ``base``; all must end up set."""
    values = dict(base)
    for f in dataclasses.fields(FilterConfig):
        if f.name in m.raw:
            if f.name == "reset_after_rejections":
                values[f.name] = m.int(f.name)
                m.require(values[f.name] >= 1, f.name, values[f.name], ">= 1")
            elif f.name == "recovery_blend_s":
                values[f.name] = m.float(f.name)
                m.require(values[f.name] >= 0, f.name, values[f.name], ">= 0")
            else:
                values[f.name] = m.positive(f.name)
        elif f.name not in values:
            raise ConfigError(f"{m._key(f.name)} is missing")
    m.done()
    return values


def _tracker(index: int, item: Any, source: str, defaults: dict[str, Any]) -> TrackerConfig:
    name = item.get("name") if isinstance(item, dict) else None
    where = f"trackers[{index}]" + (f" ({name})" if isinstance(name, str) else "")
    m = ConfigTable(item, source, where)
    role = m.str("role")
    m.require(role in ROLES, "role", role, f"one of {ROLES}")
    filt = defaults
    if "filter" in m.raw:
        filt = _filter_values(ConfigTable(m.get("filter"), source, f"{where}.filter"), defaults)
    cfg = TrackerConfig(
        name=m.str("name"), role=role,
        mount=Transform.of(m.vector("mount_pos_m", 3), m.unit_quat("mount_quat_wxyz")),
        filter=FilterConfig(**filt),
    )
    m.done()
    return cfg


def _check_trackers(trackers: tuple[TrackerConfig, ...], source: str) -> None:
    names = [t.name for t in trackers]
    for role in ROLES:
        holders = [t.name for t in trackers if t.role == role]
        if len(holders) > 1:
            raise ConfigError(f"{source}: trackers {holders} all have role {role!r}; one allowed")
    if "root" not in [t.role for t in trackers]:
        raise ConfigError(f"{source}: trackers: one tracker needs role 'root' (the pelvis)")
    if len(set(names)) != len(names):
        raise ConfigError(f"{source}: trackers: names repeat: {names}")


def _emulator(m: ConfigTable) -> Impairments:
    values: dict[str, Any] = {}
    for f in dataclasses.fields(Impairments):
        if f.name in ("dropouts", "invalid_during_dropout", "seed"):
            continue
        values[f.name] = m.float(f.name)
    m.done()
    return Impairments(**values)
