"""Open a model bundle, check it, and return the runtime's Planner and Tracker.

A bundle is a directory written by ``rbfm-sdk export`` (:mod:`rbfm_sdk.exporters.bundle_writer`)::

    manifest.json   planner.pt   tracker.pt   [planner.onnx  tracker.onnx]

:func:`load_bundle` verifies, before loading any model file: the schema version, the sha256
of every listed file, and the manifest against the robot config (robot id, joint names
and order, dimensions, fps, action arrays). Every problem found becomes one line of a
single :class:`~rbfm_sdk.errors.BundleError`. Model files load on the chosen engine
(TorchScript by default; a format registered in :mod:`rbfm_sdk.exporters.base`) and are
smoke-tested on it: a model whose output on a standing pose is not finite is refused
(a BundleError naming the model, the engine and the output) before any robot engages, since
a bundle may pass its hashes and still hold a broken model for one engine only.

A manifest is untrusted input: every path it names must resolve inside the bundle
directory (symlinks followed), and a manifest of the wrong shape (missing keys, wrong
types, a list where an object belongs) is a BundleError naming the field, never a
KeyError/TypeError/AttributeError. The sha256 hashes guard against corruption, **not**
tampering (whoever can edit a file can edit its hash), and ``torch.jit.load`` runs code
from the bundle: load only bundles you trust (``docs/hostile_input.md``).
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import BundleError, ConfigError, PlannerError
from rbfm_sdk.hashing import sha256_file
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
           "load_bundle", "load_planner", "load_text_table", "load_tracker", "read_manifest",
           "sha256_file"]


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
    text_embeddings: str | None = None  # file of precomputed text embeddings (text.read_table)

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
    blend: dict[str, Any]  # BlendConfig fields (numbers; a mode string)


def _parse_expert(raw: Any) -> LocomotionExpert:
    from rbfm_sdk.policies.blend import BlendConfig
    from rbfm_sdk.policies.spec import available_specs, load_spec

    if not isinstance(raw, dict) or set(raw) != {"policy", "model_sha256", "blend"}:
        raise ConfigError("locomotion_expert must be an object with policy, model_sha256 "
                          "and blend")
    shipped = available_specs()
    if raw["policy"] not in shipped:  # a name, never a path: a bundle names no YAML to read
        raise ConfigError(f"locomotion_expert.policy = {_kind(raw['policy'])}: valid: "
                          f"{', '.join(shipped)} (the policies shipped with this SDK)")
    spec = load_spec(str(raw["policy"]))
    if raw["model_sha256"] != spec.sha256:
        raise ConfigError(f"locomotion_expert.model_sha256 = {raw['model_sha256']!r}, but "
                          f"policy {spec.name!r} of this SDK pins {spec.sha256}")
    blend = raw["blend"]
    if not isinstance(blend, dict):
        raise ConfigError("locomotion_expert.blend must be an object")
    try:
        BlendConfig(**blend)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"locomotion_expert.blend: {exc}") from None
    return LocomotionExpert(policy=spec.name, model_sha256=spec.sha256, blend=dict(blend))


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
    except ConfigError as exc:
        problems.append(f"{MANIFEST_NAME}: malformed: {exc}")
    except (AttributeError, IndexError, KeyError, TypeError, ValueError,
            OverflowError) as exc:  # a shape _parse does not check yet: still a BundleError
        problems.append(f"{MANIFEST_NAME}: malformed: {type(exc).__name__}: {exc}")
    if manifest is not None:
        try:
            problems += _check_robot(manifest, robot)
        except (AttributeError, IndexError, KeyError, TypeError, ValueError,
                OverflowError) as exc:
            problems.append(f"{MANIFEST_NAME}: malformed: {type(exc).__name__}: {exc}")
    if problems:
        raise BundleError(f"bundle {root} rejected ({len(problems)} problem"
                          f"{'s' if len(problems) > 1 else ''}):\n  - " + "\n  - ".join(problems))
    assert manifest is not None
    return manifest


def load_bundle(
    path: str | Path, robot: RobotConfig, engine: str = "torchscript", warmup: bool = True,
) -> tuple[ModelPlanner, Tracker, BundleManifest]:
    """``(planner, tracker, manifest)`` on ``engine`` after all checks passed.

    Each model is smoke-tested on ``engine``: a non-finite output is a :class:`BundleError`
    naming the model, the engine and the output. ``warmup`` runs each model a few times
    (every planner condition combination) so the engine's first-call compilation does not
    land on the control path; without it each runs once.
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
    fmt = get_format(engine)
    field = f"engines.{engine}.{model}"
    problem = _outside(manifest.path, files.get(model), field)
    if problem is not None:  # checked by read_manifest; again here, where the file is opened
        raise BundleError(f"bundle {manifest.path}: {problem}")
    return fmt, manifest.path / files[model]


def _planner(manifest: BundleManifest, engine: str, warmup: bool) -> ModelPlanner:
    """The bundle's planner on ``engine``, smoke-tested there (:func:`_smoke_planner`)."""
    fmt, file = _model_file(manifest, engine, "planner")
    p = manifest.planner
    planner = ModelPlanner(
        fmt.load_planner(file, p), prefix_len=p.prefix_len, chunk_len=p.chunk_len,
        text_dim=p.text_dim, guidance_text=p.guidance_text, guidance_target=p.guidance_target)
    _smoke_planner(manifest, engine, planner, rounds=2 if warmup else 0)
    return planner


def _smoke_planner(manifest: BundleManifest, engine: str, planner: ModelPlanner,
                   rounds: int) -> None:
    """Plan from a standing prefix (the normalisation mean) with and without a text and a
    target: every output must be finite, on the engine the run will use, or the bundle is
    refused before a robot engages. ``rounds`` of all four combinations (the warm-up, so
    the engine's first-call compilation does not land on the control path); at least one
    plan with both a text and a target (~50 ms for the demo planner) when 0."""
    prefix = np.tile(manifest.state_mean, (planner.prefix_len, 1))
    text = np.full(planner.text_dim, 1.0 / math.sqrt(planner.text_dim))
    target = np.array([1.0, 0.0, 0.0])
    combos = [(t, g) for t in (None, text) for g in (None, target)] * rounds or [(text, target)]
    for t, g in combos:
        try:
            planner.plan(prefix, t, g, seed=0)
        except PlannerError as exc:  # a non-finite output (or a wrong shape)
            raise BundleError(
                f"bundle {manifest.path}: planner on engine {engine!r} fails its smoke "
                f"inference (standing prefix, text {'on' if t is not None else 'off'}, "
                f"target {'on' if g is not None else 'off'}): {exc}; refused") from None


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
    _smoke_tracker(manifest, engine, tracker, calls=3 if warmup else 1)
    return tracker


def _smoke_tracker(manifest: BundleManifest, engine: str, tracker: ModelTracker,
                   calls: int) -> None:
    """Run the tracker network ``calls`` times on its initial observation (standing at the
    default pose): its raw action must be finite on the engine the run will use, or the
    bundle is refused before a robot engages (the runtime would damp on the first ACTIVE
    tick). More than one call warms the engine up."""
    obs = tracker.observation
    for _ in range(calls):
        a = np.asarray(tracker.forward_raw(obs.proprio, obs.actions, obs.goals))
        bad = ~np.isfinite(a)
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            names = manifest.joint_names
            joint = f" ({names[i]})" if a.shape == (len(names),) else ""
            raise BundleError(
                f"bundle {manifest.path}: tracker on engine {engine!r} fails its smoke "
                f"inference (standing at the default pose): output action has "
                f"{int(bad.sum())} non-finite of {a.size} values, first a[{i}]{joint} = "
                f"{a.flat[i]}; refused")


def _kind(v: Any) -> str:
    """A short description of a JSON value for an error message."""
    if isinstance(v, dict):
        return f"an object ({len(v)} keys)"
    if isinstance(v, list):
        return f"a list ({len(v)} items)"
    if isinstance(v, str):
        return repr(v) if len(v) <= 60 else f"a string of {len(v)} chars"
    return "null" if v is None else repr(v)[:60]


def _outside(root: Path, name: Any, field: str) -> str | None:
    """Why the manifest path ``name`` (at ``field``) may not be opened, or ``None``: it must
    be a relative path that resolves (symlinks followed) inside ``root``."""
    if not isinstance(name, str) or not name or "\x00" in name:
        return f"{field} = {_kind(name)}: expected a file name inside the bundle"
    if Path(name).is_absolute():
        return f"{field} = {name!r}: an absolute path; refused (paths are relative to the bundle)"
    base = root.resolve()
    try:
        target = (root / name).resolve()
    except (OSError, RuntimeError) as exc:  # a symlink loop
        return f"{field} = {name!r}: cannot resolve ({exc}); refused"
    if target == base or not target.is_relative_to(base):
        return (f"{field} = {name!r}: resolves outside the bundle directory ({target}); "
                f"refused")
    return None


def _check_files(root: Path, raw: dict) -> list[str]:
    files = raw.get("files")
    if not isinstance(files, dict) or not files:
        return [f"{MANIFEST_NAME}: 'files' must list every file with its sha256"]
    problems = []
    for name, entry in files.items():
        outside = _outside(root, name, f"files[{name!r}]")
        if outside is not None:
            problems.append(outside)  # never hashed, never opened
            continue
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
    engines = raw.get("engines")
    if not isinstance(engines, dict) or not engines:
        return problems + [f"engines = {_kind(engines)}: expected an object naming each "
                           f"engine's planner and tracker files"]
    for engine, names in engines.items():
        for kind in ("planner", "tracker"):
            name = names.get(kind) if isinstance(names, dict) else None
            field = f"engines.{engine}.{kind}"
            if not isinstance(name, str) or name not in files:
                problems.append(f"{field} = {_kind(name)}: not among the hashed files")
            elif (outside := _outside(root, name, field)) is not None:
                problems.append(outside)
    text_encoder = raw.get("text_encoder")
    name = text_encoder.get("embeddings") if isinstance(text_encoder, dict) else None
    if name is not None and (not isinstance(name, str) or name not in files):
        problems.append(f"text_encoder.embeddings = {_kind(name)}: not among the hashed files")
    return problems


def load_text_table(manifest: BundleManifest) -> dict[str, np.ndarray]:
    """The bundle's precomputed text embeddings (``{}`` when it ships none), checked."""
    from rbfm_sdk.text import DIM, read_table

    name = manifest.text_embeddings
    if name is None:
        return {}
    field = "text_encoder.embeddings"
    problem = _outside(manifest.path, name, field)
    if problem is not None:
        raise BundleError(f"bundle {manifest.path}: {problem}")
    if manifest.planner.text_dim != DIM:
        raise BundleError(f"bundle {manifest.path}: {field} given, but planner.config.text_dim"
                          f" = {manifest.planner.text_dim} (the table holds {DIM}-d rows)")
    try:
        return read_table(manifest.path / name)
    except (OSError, ValueError, EOFError) as exc:
        raise BundleError(f"bundle {manifest.path}: {field} = {name!r}: {exc}") from exc


_MISSING = object()


def _get(raw: Any, path: str, kind: type | tuple[type, ...], what: str) -> Any:
    """``raw["a"]["b"]`` for ``path`` ``"a.b"``, which must be a ``kind`` (never a bool
    unless ``kind`` is bool); a ConfigError names the field otherwise."""
    value = raw
    done: list[str] = []
    for key in path.split("."):
        if not isinstance(value, dict):
            raise ConfigError(f"{'.'.join(done)} = {_kind(value)}: expected an object")
        value = value.get(key, _MISSING)
        done.append(key)
        if value is _MISSING:
            raise ConfigError(f"{path}: missing")
    bad_bool = isinstance(value, bool) and kind is not bool
    if bad_bool or not isinstance(value, kind):
        raise ConfigError(f"{path} = {_kind(value)}: expected {what}")
    return value


def _numbers(raw: Any, path: str) -> np.ndarray:
    value = _get(raw, path, list, "a list of numbers")
    if not all(isinstance(v, int | float) and not isinstance(v, bool) for v in value):
        bad = next(i for i, v in enumerate(value)
                   if not isinstance(v, int | float) or isinstance(v, bool))
        raise ConfigError(f"{path}[{bad}] = {_kind(value[bad])}: expected a number")
    try:
        return np.asarray(value, dtype=np.float64)
    except OverflowError:  # an integer beyond float64
        raise ConfigError(f"{path}: a number beyond float64") from None


def _parse(root: Path, raw: dict) -> BundleManifest:
    arrays = {k: _numbers(raw, f"action.{k}") for k in ACTION_KEYS}
    joint_names = _get(raw, "robot.joint_names", list, "a list of joint names")
    if not all(isinstance(n, str) for n in joint_names):
        raise ConfigError("robot.joint_names: expected a list of strings")
    text_encoder = _get(raw, "text_encoder", dict, "an object")
    _get(raw, "text_encoder.name", str, "a string")
    _get(raw, "text_encoder.dim", int, "an integer")
    embeddings = text_encoder.get("embeddings")
    if embeddings is not None:
        _get(raw, "text_encoder.embeddings", str, "a file name")
    engines = _get(raw, "engines", dict, "an object")
    for engine in engines:
        for kind in ("planner", "tracker"):
            _get(raw, f"engines.{engine}.{kind}", str, "a file name")
    files = _get(raw, "files", dict, "an object")
    for name in files:
        if not isinstance(files[name], dict):
            raise ConfigError(f"files[{name!r}] = {_kind(files[name])}: expected an object "
                              f"with its sha256")
    expert = raw.get("locomotion_expert", _MISSING)
    return BundleManifest(
        path=root, schema_version=_get(raw, "schema_version", int, "an integer"),
        created_utc=_get(raw, "created_utc", str, "a string"),
        robot_id=_get(raw, "robot.robot_id", str, "a string"), joint_names=tuple(joint_names),
        fps=_get(raw, "robot.fps", int, "an integer"),
        planner=PlannerConfig.from_dict(_get(raw, "planner.config", dict, "an object"),
                                        "planner.config"),
        tracker=TrackerConfig.from_dict(_get(raw, "tracker.config", dict, "an object"),
                                        "tracker.config"),
        state_mean=_numbers(raw, "planner.state_mean"),
        state_std=_numbers(raw, "planner.state_std"),
        text_encoder=dict(text_encoder), engines=dict(engines), files=dict(files), raw=raw,
        **arrays,
        locomotion_expert=None if expert is _MISSING else _parse_expert(expert),
        text_embeddings=embeddings,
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
