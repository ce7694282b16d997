"""Backends by name, imported only when asked for (``import rbfm_sdk`` loads no driver).

Third-party backends register through the ``rbfm_sdk.backends`` entry-point group
(``name = "package.module:Class"``) or by calling :func:`register_backend`.
"""

from __future__ import annotations

import dataclasses
import importlib
from importlib.metadata import entry_points
from typing import Any

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import BackendNotFoundError, ConfigError
from rbfm_sdk.hal.base import RobotBackend

DEFAULT_BACKEND = "mujoco"

_BACKENDS: dict[str, str] = {
    "mock": "rbfm_sdk.hal.mock:MockBackend",
    "mujoco": "rbfm_sdk.hal.mujoco_backend:MujocoBackend",
    "can": "rbfm_sdk.hal.can_backend:CanBackend",
    "unitree": "rbfm_sdk.hal.unitree_backend:UnitreeBackend",
}


def register_backend(name: str, target: str) -> None:
    """Register ``"package.module:Class"`` under ``name`` (replacing any earlier one)."""
    if ":" not in target:
        raise ValueError(f"backend target must be 'module:Class', got {target!r}")
    _BACKENDS[name] = target


def available_backends() -> list[str]:
    names = set(_BACKENDS)
    names.update(ep.name for ep in entry_points(group="rbfm_sdk.backends"))
    return sorted(names)


def backend_class(name: str) -> type[RobotBackend]:
    target = _BACKENDS.get(name)
    if target is None:
        for ep in entry_points(group="rbfm_sdk.backends"):
            if ep.name == name:
                target = ep.value
    if target is None:
        raise BackendNotFoundError(
            f"no HAL backend {name!r}; available: {', '.join(available_backends())}"
        )
    module_name, _, class_name = target.partition(":")
    module = importlib.import_module(module_name)
    cls = getattr(module, class_name)
    if not (isinstance(cls, type) and issubclass(cls, RobotBackend)):
        raise TypeError(f"{target} is not a RobotBackend")
    return cls


def create_backend(name: str, robot: RobotConfig, **options: Any) -> RobotBackend:
    """Instantiate backend ``name`` with its ``Options`` built from keyword ``options``.

    Unknown option names are an error that lists the valid ones. The class that runs the
    options may be a variant of the registered one (:meth:`RobotBackend.for_options`: real-time
    ``mujoco`` runs the emulator in its own process unless ``process=False``).
    """
    cls = backend_class(name)
    valid = {f.name for f in dataclasses.fields(cls.Options)}
    unknown = sorted(set(options) - valid)
    if unknown:
        raise ConfigError(
            f"backend {name!r}: unknown option(s) {', '.join(unknown)}; "
            f"valid: {', '.join(sorted(valid)) or '(none)'}"
        )
    opts = cls.Options(**options)
    return cls.for_options(opts)(robot, opts)
