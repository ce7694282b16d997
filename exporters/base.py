"""The model-format interface: write a torch module to one file, and load that file back
as an engine call (:data:`~rbfm_sdk.models.adapters.SampleFn` /
:data:`~rbfm_sdk.models.adapters.StepFn`).

Formats are found by name in a lazy table, so that naming ``torchscript`` never imports
ONNX Runtime and vice versa. Adding a format (``torch.export``/AOTInductor, ExecuTorch...)
means one module with a :class:`ModelFormat` subclass and one line in :data:`FORMATS`.
"""

from __future__ import annotations

import importlib
from abc import ABC, abstractmethod
from pathlib import Path
from typing import TYPE_CHECKING, ClassVar

from rbfm_sdk.errors import BundleError

if TYPE_CHECKING:  # annotations only: loading an ONNX bundle must not import torch (~3 s)
    from torch import nn

    from rbfm_sdk.models.adapters import SampleFn, StepFn
    from rbfm_sdk.models.observation import ObsSpec
    from rbfm_sdk.models.planner import PlannerConfig, PlannerSampler

FORMATS: dict[str, str] = {
    "torchscript": "rbfm_sdk.exporters.torchscript:TorchScriptFormat",
    "onnx": "rbfm_sdk.exporters.onnx:OnnxFormat",
}


class ModelFormat(ABC):
    """One on-disk model format. ``version`` goes into the manifest."""

    name: ClassVar[str]
    suffix: ClassVar[str]  # file extension, with the dot
    version: ClassVar[str]

    @classmethod
    def available(cls) -> str | None:
        """``None`` when usable here, else why not (e.g. the pip line to install)."""
        return None

    def file_name(self, kind: str) -> str:
        return f"{kind}{self.suffix}"

    @abstractmethod
    def save_planner(self, sampler: PlannerSampler, cfg: PlannerConfig, path: Path) -> None:
        """Write a :class:`~rbfm_sdk.models.planner.PlannerSampler` to ``path``."""

    @abstractmethod
    def save_tracker(self, net: nn.Module, obs: ObsSpec, path: Path) -> None:
        """Write a :class:`~rbfm_sdk.models.tracker.TrackerNet` to ``path``."""

    @abstractmethod
    def load_planner(self, path: Path, cfg: PlannerConfig) -> SampleFn: ...

    @abstractmethod
    def load_tracker(self, path: Path, obs: ObsSpec) -> StepFn: ...


def get_format(name: str) -> ModelFormat:
    """The format registered as ``name``; errors list the valid names or say what is missing."""
    try:
        target = FORMATS[name]
    except KeyError:
        raise BundleError(f"unknown engine {name!r}; valid: {', '.join(FORMATS)}") from None
    module_name, _, cls_name = target.partition(":")
    try:
        cls = getattr(importlib.import_module(module_name), cls_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            raise BundleError(f"engine {name!r} is not implemented in this SDK") from None
        raise
    missing = cls.available()
    if missing:
        raise BundleError(f"engine {name!r} is not available: {missing}")
    return cls()
