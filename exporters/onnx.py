"""ONNX format, run by ONNX Runtime (optional extra: ``pip install 'rbfm-sdk[onnx]'``, i.e.
``onnx``, ``onnxruntime`` and ``onnxscript`` for torch's exporter).

The planner is exported as :class:`~rbfm_sdk.models.planner.StaticPlannerSampler` (DDIM
loop unrolled, the guidance branches a dynamic axis written by :func:`guidance_branches`,
so that a text command runs two branches, not three); its initial noise is computed here with
:func:`~rbfm_sdk.models.noise.seeded_normal_np`, bit-identical to the torch sampler's,
so ``seed`` means the same on every engine. Sessions use one intra-op thread by default
(``RBFM_ORT_THREADS`` overrides), which is what the 50 Hz tracker wants.
"""

from __future__ import annotations

import contextlib
import importlib.util
import logging
import os
import warnings
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk.errors import BundleError
from rbfm_sdk.exporters.base import ModelFormat

if TYPE_CHECKING:  # torch is imported where a model is written, never to run one (~3 s)
    from torch import nn

    from rbfm_sdk.models.adapters import SampleFn, StepFn
    from rbfm_sdk.models.observation import ObsSpec
    from rbfm_sdk.models.planner import PlannerConfig, PlannerSampler

OPSET = 18
PLANNER_INPUTS = ("prefix", "text", "target", "text_mask", "target_mask", "mix", "noise")
TRACKER_INPUTS = ("proprio", "actions", "goals")


@contextlib.contextmanager
def _quiet_export() -> Iterator[None]:
    """torch's ONNX exporter and its optimiser log (at INFO, per graph node) and warn about
    things that do not concern a bundle; keep that out of the CLI's log."""
    loggers = [logging.getLogger(name) for name in ("torch.onnx", "onnxscript", "onnx_ir")]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.ERROR)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", FutureWarning)
            warnings.simplefilter("ignore", DeprecationWarning)
            # the planner's three branch-axis inputs share one axis, which it names once
            warnings.filterwarnings("ignore", ".*The axis name: .* will not be used")
            yield
    finally:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)


def _export(module: nn.Module, args: tuple, names: tuple[str, ...], path: Path,
            dynamic_shapes: dict | None = None) -> None:
    import torch

    with _quiet_export(), torch.no_grad():
        program = torch.onnx.export(module.eval(), args, dynamo=True, input_names=list(names),
                                    output_names=["out"], opset_version=OPSET, verbose=False,
                                    optimize=True, dynamic_shapes=dynamic_shapes)
        assert program is not None  # dynamo=True always returns an ONNXProgram
        program.save(str(path))


def _session(path: Path) -> Any:
    import onnxruntime as ort

    options = ort.SessionOptions()
    options.intra_op_num_threads = int(os.environ.get("RBFM_ORT_THREADS", "1"))
    options.inter_op_num_threads = 1
    try:
        return ort.InferenceSession(str(path), options, providers=["CPUExecutionProvider"])
    except Exception as exc:  # onnxruntime raises its own exception types
        raise BundleError(f"{path.name}: not a loadable ONNX model ({exc})") from exc


class OnnxFormat(ModelFormat):
    name = "onnx"
    suffix = ".onnx"
    version = f"onnx-opset{OPSET}-2"  # -2: the guidance branches an input axis

    @classmethod
    def available(cls) -> str | None:
        missing = [m for m in ("onnx", "onnxruntime", "onnxscript")
                   if importlib.util.find_spec(m) is None]
        return f"pip install {' '.join(missing)}" if missing else None

    def save_planner(self, sampler: PlannerSampler, cfg: PlannerConfig, path: Path) -> None:
        import torch

        from rbfm_sdk.models.planner import StaticPlannerSampler

        masks = [torch.tensor(m) for m in guidance_branches(True, True, 1.0, 1.0)]
        args = (torch.zeros(cfg.prefix_len, cfg.frame_dim), torch.zeros(cfg.text_dim),
                torch.zeros(3), *masks, torch.zeros(cfg.chunk_len, cfg.frame_dim))
        branches = torch.export.Dim("branches", min=1, max=3)
        dynamic = {name: {0: branches} if name in ("text_mask", "target_mask", "mix") else None
                   for name in PLANNER_INPUTS}
        _export(StaticPlannerSampler(sampler), args, PLANNER_INPUTS, path, dynamic)

    def save_tracker(self, net: nn.Module, obs: ObsSpec, path: Path) -> None:
        import torch

        args = (torch.zeros(1, obs.history_len, obs.proprio_dim),
                torch.zeros(1, obs.history_len - 1, obs.n_joints),
                torch.zeros(1, obs.n_goals, obs.goal_dim))
        _export(net, args, TRACKER_INPUTS, path)

    def load_planner(self, path: Path, cfg: PlannerConfig) -> SampleFn:
        from rbfm_sdk.models.noise import seeded_normal_np

        session = _session(path)
        n = cfg.chunk_len * cfg.frame_dim
        shape = (cfg.chunk_len, cfg.frame_dim)

        inputs = {i.name for i in session.get_inputs()}
        if inputs != set(PLANNER_INPUTS):
            raise BundleError(f"{path.name}: inputs {sorted(inputs)}, expected "
                              f"{sorted(PLANNER_INPUTS)}: written by an older exporter; "
                              "export the bundle again (rbfm-sdk export --planner BUNDLE "
                              "--tracker BUNDLE --format torchscript --format onnx), or run "
                              "it with --engine torchscript")

        def sample(prefix, text, target, has_text, has_target, seed, w_text, w_target):
            text_mask, target_mask, mix = guidance_branches(has_text, has_target, w_text,
                                                            w_target)
            feed = {"prefix": prefix, "text": text, "target": target, "text_mask": text_mask,
                    "target_mask": target_mask, "mix": mix,
                    "noise": seeded_normal_np(n, seed).reshape(shape)}
            return session.run(None, feed)[0]

        return sample

    def load_tracker(self, path: Path, obs: ObsSpec) -> StepFn:
        session = _session(path)

        def step(proprio, actions, goals):
            feed = {"proprio": proprio[None], "actions": actions[None], "goals": goals[None]}
            return session.run(None, feed)[0][0]

        return step


def guidance_branches(has_text: bool, has_target: bool, w_text: float, w_target: float
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The planner's classifier-free guidance as data: per branch, whether it sees the
    text and the target, and the weight of its ``x0`` in the guided one — the nested form
    of :class:`~rbfm_sdk.models.planner.PlannerSampler`, ``x0(∅) + w_text·(x0(text) −
    x0(∅)) + w_target·(x0(text, target) − x0(text))``, as a sum: one branch per condition
    present, and the unconditioned one."""
    if has_text and has_target:
        rows = ([0, 1, 1], [0, 0, 1], [1.0 - w_text, w_text - w_target, w_target])
    elif has_text:
        rows = ([0, 1], [0, 0], [1.0 - w_text, w_text])
    elif has_target:
        rows = ([0, 0], [0, 1], [1.0 - w_target, w_target])
    else:
        rows = ([0], [0], [1.0])
    text_mask, target_mask, mix = (np.asarray(r, dtype=np.float32) for r in rows)
    return text_mask, target_mask, mix
