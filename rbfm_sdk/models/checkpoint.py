"""Checkpoint files: ``torch.save`` of a plain dict, always read with ``weights_only=True``.

Layout (version 1)::

    {"format": "rbfm-planner" | "rbfm-tracker", "version": 1,
     "config": PlannerConfig/TrackerConfig.to_dict(), "state_dict": {name: tensor}}

The training recipe writes these with :func:`save_checkpoint`; ``rbfm-sdk export`` reads
them with :func:`load_planner_checkpoint` / :func:`load_tracker_checkpoint`. A tracker trained
with its own PD gains stores them in ``extra`` as ``kp_nm_per_rad`` / ``kd_nm_s_per_rad``
(lists in SDK order); the export then writes those into the manifest instead of the robot
config's gains (:func:`tracker_gains`).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import torch
from torch import nn

from rbfm_sdk.errors import BundleError
from rbfm_sdk.models.planner import PlannerConfig, PlannerNet, PlannerSampler, build_planner
from rbfm_sdk.models.tracker import TrackerConfig, TrackerNet, build_tracker

CHECKPOINT_VERSION = 1
KINDS = ("planner", "tracker")


def save_checkpoint(
    path: str | Path, kind: str, config: PlannerConfig | TrackerConfig, model: nn.Module,
    extra: dict[str, Any] | None = None,
) -> Path:
    """Write ``model``'s weights (a :class:`PlannerNet`, :class:`PlannerSampler` or
    :class:`TrackerNet`) with its config. ``extra`` holds plain metadata (step, loss...)."""
    if kind not in KINDS:
        raise ValueError(f"checkpoint kind {kind!r}; valid: {', '.join(KINDS)}")
    if isinstance(model, PlannerSampler):
        model = model.net
    state = {k: v.detach().cpu().clone() for k, v in model.state_dict().items()}
    payload = {"format": f"rbfm-{kind}", "version": CHECKPOINT_VERSION,
               "config": config.to_dict(), "state_dict": state, "extra": dict(extra or {})}
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save(payload, path)
    return path


def read_checkpoint(path: str | Path, kind: str) -> tuple[dict, dict]:
    """``(config dict, state_dict)`` of a checkpoint of ``kind`` — or of a bundle directory's
    model of that kind (:func:`_from_bundle`); errors name the file."""
    payload = _read(path, kind)
    return payload["config"], payload["state_dict"]


def tracker_gains(path: str | Path) -> tuple[list[float], list[float]] | None:
    """The PD gains a tracker checkpoint was trained with, if it records them."""
    extra = _read(path, "tracker").get("extra") or {}
    if "kp_nm_per_rad" in extra and "kd_nm_s_per_rad" in extra:
        return list(extra["kp_nm_per_rad"]), list(extra["kd_nm_s_per_rad"])
    return None


def _read(path: str | Path, kind: str) -> dict:
    path = Path(path)
    if path.is_dir():
        return _from_bundle(path, kind)
    try:
        payload = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise BundleError(f"{path}: checkpoint not found") from None
    except Exception as exc:  # unpickling refused or corrupt file
        raise BundleError(f"{path}: not a loadable checkpoint ({exc})") from exc
    if not isinstance(payload, dict) or payload.get("format") != f"rbfm-{kind}":
        got = payload.get("format") if isinstance(payload, dict) else type(payload).__name__
        raise BundleError(f"{path}: format = {got!r}, expected 'rbfm-{kind}'")
    if payload.get("version") != CHECKPOINT_VERSION:
        raise BundleError(
            f"{path}: version = {payload.get('version')!r}; this SDK reads {CHECKPOINT_VERSION}"
        )
    return payload


def _from_bundle(root: Path, kind: str) -> dict:
    """A checkpoint payload read back from a bundle's frozen TorchScript model
    (:func:`rbfm_sdk.exporters.torchscript.unfreeze_into`), so a shipped model can be
    fine-tuned or re-exported without its training checkpoint; the tracker's ``extra`` holds
    the manifest's gains. Errors name the bundle."""
    import json

    from rbfm_sdk.exporters.torchscript import unfreeze_into

    try:
        manifest = json.loads((root / "manifest.json").read_text())
        config = manifest[kind]["config"]
        planner_cfg = PlannerConfig.from_dict(config) if kind == "planner" else None
        tracker_cfg = TrackerConfig.from_dict(config) if kind == "tracker" else None
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise BundleError(f"{root}: no readable {kind} entry in manifest.json ({exc})") from exc
    extra: dict[str, Any] = {"from_bundle": str(root)}
    if planner_cfg is not None:
        sampler = build_planner(planner_cfg)  # what the export froze: the sampler around the net
        unfreeze_into(sampler, root / "planner.pt",
                      learned_buffers=("net.state_mean", "net.state_std"))
        model: nn.Module = sampler.net
        mean = torch.tensor(manifest["planner"]["state_mean"], dtype=torch.float32)
        if not torch.allclose(sampler.net.state_mean, mean):
            raise BundleError(f"{root}: planner.pt's state_mean differs from the manifest's")
    else:
        assert tracker_cfg is not None
        model = build_tracker(tracker_cfg)
        unfreeze_into(model, root / "tracker.pt")
        extra.update(kp_nm_per_rad=manifest["action"]["kp_nm_per_rad"],
                     kd_nm_s_per_rad=manifest["action"]["kd_nm_s_per_rad"])
    parsed = planner_cfg if planner_cfg is not None else tracker_cfg
    assert parsed is not None
    return {"format": f"rbfm-{kind}", "version": CHECKPOINT_VERSION, "config": parsed.to_dict(),
            "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
            "extra": extra}


def load_planner_checkpoint(path: str | Path) -> tuple[PlannerConfig, PlannerSampler]:
    config, state = read_checkpoint(path, "planner")
    cfg = PlannerConfig.from_dict(config, f"{path}: config")
    return cfg, _load(path, build_planner(cfg), state)


def load_tracker_checkpoint(path: str | Path) -> tuple[TrackerConfig, TrackerNet]:
    config, state = read_checkpoint(path, "tracker")
    cfg = TrackerConfig.from_dict(config, f"{path}: config")
    return cfg, _load(path, build_tracker(cfg), state)


def _load(path: str | Path, model: Any, state: dict) -> Any:
    target = model.net if isinstance(model, PlannerSampler) else model
    assert isinstance(target, PlannerNet | TrackerNet)
    try:
        target.load_state_dict(state)
    except RuntimeError as exc:
        raise BundleError(f"{path}: weights do not match the config: {exc}") from exc
    return model
