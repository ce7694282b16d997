"""TorchScript format (the default engine): ``torch.jit.script`` → ``freeze`` → ``save``.

TorchScript is deprecated in torch 2.13 (every ``torch.jit`` entry point raises a
``DeprecationWarning`` pointing to ``torch.export``) but still works and is what the bundle
ships today. Every ``torch.jit`` call of the SDK goes through :func:`_quiet_jit` here — the
one place those warnings are filtered — so a replacement format only has to add a module
beside this one (see :mod:`rbfm_sdk.exporters.base`).
"""

from __future__ import annotations

import contextlib
import copy
import re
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


_CONSTANT = re.compile(r"CONSTANTS\.(c\d+)")


def unfreeze_into(module: nn.Module, path: Path, *, learned_buffers: tuple[str, ...] = ()
                  ) -> None:
    """Load the weights of the frozen file ``path`` back into the eager ``module``.

    Freezing turns weights into numbered constants (equal ones merged). Freezing a copy of
    ``module`` whose parameters (and ``learned_buffers``) hold distinct random values gives
    the same code up to those numbers; read side by side, each use of a constant in the copy
    names the tensor — reshaped, or one of its rows — that the same use in ``path`` holds. Other
    buffers keep ``module``'s values (they must follow from its config). Raises
    :class:`BundleError` when ``path`` was not frozen from this architecture and config, or
    when some parameter is held by no constant; ``module`` changes only on success.
    """
    learned = sorted({n for n, _ in module.named_parameters()} | set(learned_buffers))
    probe = {k: v.detach().clone() for k, v in module.state_dict().items()}
    gen = torch.Generator().manual_seed(0)
    for i, name in enumerate(learned):
        probe[name] = torch.randn(probe[name].shape, generator=gen) + 10.0 * i
    twin = copy.deepcopy(module)
    twin.load_state_dict(probe)
    code, ours = script_module(twin).code_with_constants
    their_code, theirs = load_module(path).code_with_constants
    if _CONSTANT.sub("C", code) != _CONSTANT.sub("C", their_code):
        raise BundleError(f"{path.name}: not frozen from this SDK's {type(module).__name__} "
                          "with this config (the frozen code differs)")
    same = dict(zip(_CONSTANT.findall(code), _CONSTANT.findall(their_code), strict=True))
    out = {k: v.detach().clone() for k, v in module.state_dict().items()}
    rows_done = {k: torch.zeros(probe[k].shape[:1] or (1,), dtype=torch.bool) for k in learned}
    for cname, c in ours.const_mapping.items():
        value = theirs.const_mapping[same[cname]]
        for k in learned:
            v = probe[k]  # a constant may be a tensor reshaped (a view), or one of its rows
            if v.numel() == c.numel() and torch.equal(v.reshape(-1), c.reshape(-1)):
                out[k] = value.reshape(v.shape).clone()
                rows_done[k][:] = True
            elif v.dim() == 2 and c.numel() == v.shape[1]:
                rows = (v == c.reshape(-1)).all(dim=1)
                out[k][rows] = value.reshape(-1)
                rows_done[k] |= rows
    missing = [k for k in learned if not bool(rows_done[k].all())]
    if missing:
        raise BundleError(f"{path.name}: no frozen constant holds {', '.join(missing)}")
    module.load_state_dict(out)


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
