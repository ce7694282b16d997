"""Open a model bundle, check it, and return the runtime's Planner and Tracker.

A bundle is a directory written by ``rbfm-sdk export`` (:mod:`rbfm_sdk.exporters.bundle_writer`)::

    manifest.json   planner.pt   tracker.pt   [planner.onnx  tracker.onnx]

:func:`load_bundle` verifies, before loading any model file: the schema version, the sha256
of every listed file, and the manifest against the robot config (robot id, joint names
and order, dimensions, fps, action arrays). Every problem found becomes one line of a
single :class:`~rbfm_sdk.errors.BundleError`. Model files load on the chosen engine
(TorchScript by default; a format registered in :mod:`rbfm_sdk.exporters.base`).
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import BundleError, ConfigError
from rbfm_sdk.interfaces import Tracker
from rbfm_sdk.models.adapters import ModelPlanner, ModelTracker
from rbfm_sdk.models.configs import PlannerConfig, TrackerConfig
from rbfm_sdk.models.observation import ObservationBuilder, ObsSpec
from rbfm_sdk.motion import FRAME_DIM
from rbfm_sdk.text import TEXT_ENCODER_INFO

SCHEMA_VERSION = 1
MANIFEST_NAME = "manifest.json"
ACTION_KEYS = ("default_q_rad", "action_scale", "kp_nm_per_rad", "kd_nm_s_per_rad")
__all__ = ["SCHEMA_VERSION", "MANIFEST_NAME", "TEXT_ENCODER_INFO", "BundleManifest",
           "load_bundle", "load_planner", "load_tracker", "read_manifest", "sha256_file"]


@dataclass(frozen=True, kw_only=True)
class BundleManifest:
    """The parsed manifest. Arrays are float64 ``(n_joints,)`` in SDK order."""

    path: Path
    schema_version: int
    created_utc: str
    robot_id: str
    joint_names: tuple[str, ...]
    fps: int
    planner: PlannerConfig
    tracker: TrackerConfig
    state_mean: np.ndarray  # (36,)
    state_std: np.ndarray  # (36,)
    default_q_rad: np.ndarray
    action_scale: np.ndarray
    kp_nm_per_rad: np.ndarray
    kd_nm_s_per_rad: np.ndarray
    text_encoder: dict[str, Any]
    engines: dict[str, dict[str, str]]
    files: dict[str, dict[str, Any]]
    raw: dict[str, Any]
    locomotion_expert: LocomotionExpert | None = None

    @property
    def obs(self) -> ObsSpec:
        return self.tracker.obs


@dataclass(frozen=True, kw_only=True)
class LocomotionExpert:
    """The manifest's optional ``locomotion_expert``: an RL policy (a shipped spec name) that
    takes over while the reference walks (:class:`~rbfm_sdk.policies.blend.GaitBlendTracker`).
    ``model_sha256`` pins the policy's model file; ``blend`` the hand-over thresholds."""

    policy: str
    model_sha256: str
    blend: dict[str, float]


def _parse_expert(raw: Any) -> LocomotionExpert:
    from rbfm_sdk.policies.blend import BlendConfig
    from rbfm_sdk.policies.spec import load_spec

    if not isinstance(raw, dict) or set(raw) != {"policy", "model_sha256", "blend"}:
        raise ConfigError("locomotion_expert must be an object with policy, model_sha256 "
                          "and blend")
    spec = load_spec(str(raw["policy"]))
    if raw["model_sha256"] != spec.sha256:
        raise ConfigError(f"locomotion_expert.model_sha256 = {raw['model_sha256']!r}, but "
                          f"policy {spec.name!r} of this SDK pins {spec.sha256}")
    blend = raw["blend"]
    if not isinstance(blend, dict):
        raise ConfigError("locomotion_expert.blend must be an object")
    try:
        BlendConfig(**blend)
    except TypeError as exc:
        raise ConfigError(f"locomotion_expert.blend: {exc}") from None
    return LocomotionExpert(policy=spec.name, model_sha256=spec.sha256, blend=dict(blend))


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def read_manifest(path: str | Path, robot: RobotConfig) -> BundleManifest:
    """Parse and verify a bundle's manifest and file hashes against ``robot``."""
    root = Path(path)
    mpath = root / MANIFEST_NAME
    if not mpath.is_file():
        raise BundleError(f"{root}: not a bundle ({MANIFEST_NAME} is missing)")
    try:
        raw = json.loads(mpath.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise BundleError(f"{mpath}: not valid JSON: {exc}") from exc
    if not isinstance(raw, dict):
        raise BundleError(f"{mpath}: top level must be an object")
    problems: list[str] = []
    version = raw.get("schema_version")
    if version != SCHEMA_VERSION:
        problems.append(f"{MANIFEST_NAME}: schema_version = {version!r}; this SDK reads "
                        f"{SCHEMA_VERSION} (re-export the bundle with this SDK)")
    problems += _check_files(root, raw)
    manifest = None
    try:
        manifest = _parse(root, raw)
    except (ConfigError, KeyError, TypeError, ValueError) as exc:
        problems.append(f"{MANIFEST_NAME}: malformed: {exc}")
    if manifest is not None:
        problems += _check_robot(manifest, robot)
    if problems:
        raise BundleError(f"bundle {root} rejected ({len(problems)} problem"
                          f"{'s' if len(problems) > 1 else ''}):\n  - " + "\n  - ".join(problems))
    assert manifest is not None
    return manifest


def load_bundle(
    path: str | Path, robot: RobotConfig, engine: str = "torchscript", warmup: bool = True,
) -> tuple[ModelPlanner, Tracker, BundleManifest]:
    """``(planner, tracker, manifest)`` on ``engine`` after all checks passed.

    ``warmup`` runs each model a few times (every planner condition combination) so the
    engine's first-call compilation does not land on the control path.
    """
    manifest = read_manifest(path, robot)
    return (_planner(manifest, engine, warmup), _tracker(manifest, engine, robot, warmup),
            manifest)


def load_planner(
    path: str | Path, robot: RobotConfig, engine: str = "torchscript", warmup: bool = True,
) -> tuple[ModelPlanner, BundleManifest]:
    """The planner side of :func:`load_bundle` (same checks), for the planner's process."""
    manifest = read_manifest(path, robot)
    return _planner(manifest, engine, warmup), manifest


def load_tracker(
    path: str | Path, robot: RobotConfig, engine: str = "torchscript", warmup: bool = True,
) -> tuple[Tracker, BundleManifest]:
    """The tracker side of :func:`load_bundle` (same checks), for the control loop's."""
    manifest = read_manifest(path, robot)
    return _tracker(manifest, engine, robot, warmup), manifest


def _model_file(manifest: BundleManifest, engine: str, model: str) -> tuple[Any, Path]:
    from rbfm_sdk.exporters.base import get_format

    files = manifest.engines.get(engine)
    if files is None:
        raise BundleError(f"bundle {manifest.path} has no {engine!r} models; it has: "
                          f"{', '.join(manifest.engines) or 'none'}")
    return get_format(engine), manifest.path / files[model]


def _planner(manifest: BundleManifest, engine: str, warmup: bool) -> ModelPlanner:
    fmt, file = _model_file(manifest, engine, "planner")
    p = manifest.planner
    planner = ModelPlanner(
        fmt.load_planner(file, p), prefix_len=p.prefix_len, chunk_len=p.chunk_len,
        text_dim=p.text_dim, guidance_text=p.guidance_text, guidance_target=p.guidance_target)
    if warmup:
        prefix = np.tile(manifest.state_mean, (planner.prefix_len, 1))
        text = np.full(planner.text_dim, 1.0 / math.sqrt(planner.text_dim))
        for _ in range(2):
            for t in (None, text):
                for g in (None, np.array([1.0, 0.0, 0.0])):
                    planner.plan(prefix, t, g, seed=0)
    return planner


def _tracker(manifest: BundleManifest, engine: str, robot: RobotConfig,
             warmup: bool) -> Tracker:
    """The bundle's BFM tracker; with a ``locomotion_expert``, wrapped in the gait blend."""
    bfm = _bfm_tracker(manifest, engine, robot, warmup)
    expert = manifest.locomotion_expert
    if expert is None:
        return bfm
    from rbfm_sdk.policies.blend import BlendConfig, GaitBlendTracker

    return GaitBlendTracker.with_expert(bfm, expert.policy, robot, BlendConfig(**expert.blend))


def _bfm_tracker(manifest: BundleManifest, engine: str, robot: RobotConfig,
                 warmup: bool) -> ModelTracker:
    fmt, file = _model_file(manifest, engine, "tracker")
    builder = ObservationBuilder(manifest.obs, manifest.default_q_rad, manifest.action_scale)
    dynamics = None
    if manifest.obs.feedforward == "inverse_dynamics":
        from rbfm_sdk.dynamics import ReferenceDynamics

        dynamics = ReferenceDynamics(robot)
    tracker = ModelTracker(fmt.load_tracker(file, manifest.obs), builder,
                           kp_nm_per_rad=manifest.kp_nm_per_rad,
                           kd_nm_s_per_rad=manifest.kd_nm_s_per_rad, dynamics=dynamics)
    if warmup:
        obs = tracker.observation
        for _ in range(3):
            tracker.forward_raw(obs.proprio, obs.actions, obs.goals)
    return tracker


def _check_files(root: Path, raw: dict) -> list[str]:
    files = raw.get("files")
    if not isinstance(files, dict) or not files:
        return [f"{MANIFEST_NAME}: 'files' must list every file with its sha256"]
    problems = []
    for name, entry in files.items():
        fpath = root / name
        expected = entry.get("sha256") if isinstance(entry, dict) else None
        if not fpath.is_file():
            problems.append(f"{name}: listed in the manifest but missing from the bundle")
        elif not isinstance(expected, str):
            problems.append(f"{name}: no sha256 in the manifest")
        else:
            actual = sha256_file(fpath)
            if actual != expected:
                problems.append(f"{name}: sha256 mismatch (manifest {expected[:12]}…, file "
                                f"{actual[:12]}…): the file is corrupted or was modified")
    for engine, names in (raw.get("engines") or {}).items():
        for kind in ("planner", "tracker"):
            name = names.get(kind) if isinstance(names, dict) else None
            if name not in files:
                problems.append(f"engines.{engine}.{kind} = {name!r}: not among the hashed files")
    return problems


def _parse(root: Path, raw: dict) -> BundleManifest:
    action = raw["action"]
    arrays = {k: np.asarray(action[k], dtype=np.float64) for k in ACTION_KEYS}
    tracker = raw["tracker"]
    return BundleManifest(
        path=root, schema_version=raw["schema_version"], created_utc=str(raw["created_utc"]),
        robot_id=raw["robot"]["robot_id"], joint_names=tuple(raw["robot"]["joint_names"]),
        fps=int(raw["robot"]["fps"]),
        planner=PlannerConfig.from_dict(raw["planner"]["config"], "planner.config"),
        tracker=TrackerConfig.from_dict(tracker["config"], "tracker.config"),
        state_mean=np.asarray(raw["planner"]["state_mean"], dtype=np.float64),
        state_std=np.asarray(raw["planner"]["state_std"], dtype=np.float64),
        text_encoder=dict(raw["text_encoder"]), engines=dict(raw["engines"]),
        files=dict(raw["files"]), raw=raw, **arrays,
        locomotion_expert=(_parse_expert(raw["locomotion_expert"])
                           if "locomotion_expert" in raw else None),
    )


def _check_robot(m: BundleManifest, robot: RobotConfig) -> list[str]:
    src, n = robot.source, robot.n_joints
    problems = []
    if m.robot_id != robot.robot_id:
        problems.append(f"robot.robot_id: bundle is for {m.robot_id!r}, {src} is "
                        f"{robot.robot_id!r}")
    if len(m.joint_names) != n:
        problems.append(f"robot.joint_names: bundle has {len(m.joint_names)} joints, "
                        f"{src} has {n}")
    for i, (ours, theirs) in enumerate(zip(m.joint_names, robot.joint_names, strict=False)):
        if ours != theirs:
            problems.append(f"robot.joint_names[{i}]: bundle has {ours!r} where {src} has "
                            f"{theirs!r} (joint order must be the SDK motor order)")
    fps = 1.0 / robot.control_dt_s
    for field, value in (("robot.fps", m.fps), ("tracker.obs.fps", m.obs.fps)):
        if abs(value - fps) > 1e-6:
            problems.append(f"{field} = {value}: {src} runs at {fps:g} Hz "
                            f"(control_dt_s = {robot.control_dt_s})")
    dims = (("planner.config.frame_dim", m.planner.frame_dim, FRAME_DIM),
            ("tracker.obs.n_joints", m.obs.n_joints, n),
            ("planner.state_mean length", m.state_mean.size, m.planner.frame_dim),
            ("planner.state_std length", m.state_std.size, m.planner.frame_dim),
            ("text_encoder.dim", m.text_encoder.get("dim"), m.planner.text_dim))
    problems += [f"{f} = {v}, expected {e}" for f, v, e in dims if v != e]
    if FRAME_DIM != 7 + n:
        problems.append(f"{src}: {n} joints do not fit the {FRAME_DIM}-dim motion frame")
    for key in ACTION_KEYS:
        arr = getattr(m, key)
        if arr.shape != (n,) or not np.all(np.isfinite(arr)):
            problems.append(f"action.{key}: shape {arr.shape} / finite, expected ({n},) finite")
    if any(p.startswith(("action.", "robot.joint_names")) for p in problems):
        return problems  # per-joint values can only be judged against matching joints
    for i, name in enumerate(robot.joint_names):
        q0, lo, hi = m.default_q_rad[i], robot.q_min[i], robot.q_max[i]
        if not lo <= q0 <= hi:
            problems.append(f"action.default_q_rad[{i}] ({name}) = {q0:.6g}: outside "
                            f"[{lo:.6g}, {hi:.6g}] of {src}")
        for key in ("action_scale", "kp_nm_per_rad", "kd_nm_s_per_rad"):
            if getattr(m, key)[i] < 0:
                problems.append(f"action.{key}[{i}] ({name}) = {getattr(m, key)[i]}: "
                                f"must be >= 0")
    return problems
