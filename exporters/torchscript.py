"""TorchScript format (the default engine): ``torch.jit.script`` → ``freeze`` → ``save``.

TorchScript is deprecated in torch 2.13 (every ``torch.jit`` entry point raises a
``DeprecationWarning`` pointing to ``torch.export``) but still works and is what the bundle
ships today. Every ``torch.jit`` call of the SDK goes through :func:`_quiet_jit` here — the
one place those warnings are filtered — so a replacement format only has to add a module
beside this one (see :mod:`rbfm_sdk.exporters.base`).
"""

from __future__ import annotations

import contextlib
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import torch
from torch import nn

from rbfm_sdk.errors import BundleError
from rbfm_sdk.exporters.base import ModelFormat
from rbfm_sdk.models.adapters import SampleFn, StepFn, torch_sample_fn, torch_step_fn
from rbfm_sdk.models.observation import ObsSpec
from rbfm_sdk.models.planner import PlannerConfig, PlannerSampler


@contextlib.contextmanager
def _quiet_jit() -> Iterator[None]:
    """Silence torch's TorchScript deprecation warnings (and only those)."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", category=DeprecationWarning,
                                message=r".*(TorchScript|torch\.jit).*")
        yield


def script_module(module: nn.Module) -> torch.jit.ScriptModule:
    """Script and freeze an eval-mode module (weights become constants)."""
    with _quiet_jit():
        return torch.jit.freeze(torch.jit.script(module.eval()))


def save_module(module: nn.Module, path: Path) -> None:
    scripted = script_module(module)
    with _quiet_jit():
        torch.jit.save(scripted, str(path))


def load_module(path: Path) -> Any:
    """A scripted module from ``path`` on the CPU; errors name the file."""
    try:
        with _quiet_jit():
            return torch.jit.load(str(path), map_location="cpu")
    except (RuntimeError, ValueError, OSError) as exc:
        raise BundleError(f"{path.name}: not a loadable TorchScript file ({exc})") from exc


class TorchScriptFormat(ModelFormat):
    name = "torchscript"
    suffix = ".pt"
    version = "torchscript-freeze-1"

    def save_planner(self, sampler: PlannerSampler, cfg: PlannerConfig, path: Path) -> None:
        save_module(sampler, path)

    def save_tracker(self, net: nn.Module, obs: ObsSpec, path: Path) -> None:
        save_module(net, path)

    def load_planner(self, path: Path, cfg: PlannerConfig) -> SampleFn:
        return torch_sample_fn(load_module(path))

    def load_tracker(self, path: Path, obs: ObsSpec) -> StepFn:
        return torch_step_fn(load_module(path))
