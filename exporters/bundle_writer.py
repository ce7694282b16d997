"""Eager models → a checked bundle directory (what ``rbfm-sdk export`` runs).

1. every format writes ``planner<suffix>`` and ``tracker<suffix>`` into a temporary
   directory beside the destination;
2. each file is loaded back through the same path the runtime uses and compared with the
   eager model on seeded random inputs (all four text/target combinations for the planner);
   the largest relative error ``max|y − y_eager| / max|y_eager|`` must be ≤ ``parity_tol``;
3. only then ``manifest.json`` (with the sha256 of every file) is written and the directory
   renamed into place. A failed check removes the temporary directory: nothing is written.
"""

from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch

import rbfm_sdk
from rbfm_sdk.bundle import MANIFEST_NAME, SCHEMA_VERSION, TEXT_ENCODER_INFO, sha256_file
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import BundleError
from rbfm_sdk.exporters.base import ModelFormat, get_format
from rbfm_sdk.models.adapters import SampleFn, StepFn, torch_sample_fn, torch_step_fn
from rbfm_sdk.models.planner import PlannerConfig, PlannerSampler
from rbfm_sdk.models.tracker import TrackerConfig, TrackerNet
from rbfm_sdk.motion import FRAME_DIM

PARITY_TOL = 1e-5
TEXT_TABLE_NAME = "text_embeddings.npz"
ACTION_SEMANTICS = "q_target_rad = default_q_rad + action_scale * a"


@dataclass(frozen=True, kw_only=True)
class ExportResult:
    path: Path
    manifest: dict
    parity: dict[str, float]  # "<engine>/<file>" → max relative error


def export_bundle(
    *, planner: PlannerSampler, planner_cfg: PlannerConfig, tracker: TrackerNet,
    tracker_cfg: TrackerConfig, robot: RobotConfig, out_dir: str | Path,
    formats: tuple[str | ModelFormat, ...] = ("torchscript",), overwrite: bool = False,
    kp_nm_per_rad: np.ndarray | None = None, kd_nm_s_per_rad: np.ndarray | None = None,
    parity_tol: float = PARITY_TOL, parity_seed: int = 0,
    locomotion_expert: str | None = None, texts: tuple[str, ...] = (),
) -> ExportResult:
    """Write and check a bundle; gains default to the robot config's. ``locomotion_expert``:
    a policy spec name (``holosoma-loco``) that takes over while the reference walks
    (:mod:`rbfm_sdk.policies.blend`); its model hash is pinned in the manifest. ``texts``
    (the planner's training texts, say) are encoded now by the SDK's text encoder into
    ``text_embeddings.npz``, so that a run commanded with one of them needs no encoder model
    at start (:mod:`rbfm_sdk.text`)."""
    out = Path(out_dir)
    expert = None if locomotion_expert is None else expert_entry(locomotion_expert)
    if out.exists() and not overwrite:
        raise BundleError(f"{out}: already exists (pass overwrite to replace it)")
    _check_against_robot(planner_cfg, tracker_cfg, robot)
    kp = _gains("kp_nm_per_rad", robot.kp if kp_nm_per_rad is None else kp_nm_per_rad, robot)
    kd = _gains("kd_nm_s_per_rad", robot.kd if kd_nm_s_per_rad is None else kd_nm_s_per_rad,
                robot)
    fmts = [get_format(f) if isinstance(f, str) else f for f in formats]
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.", suffix=".tmp", dir=out.parent))
    try:
        planner.eval()
        tracker.eval()
        engines, parity, failures = {}, {}, []
        for fmt in fmts:
            names = {"planner": fmt.file_name("planner"), "tracker": fmt.file_name("tracker")}
            fmt.save_planner(planner, planner_cfg, tmp / names["planner"])
            fmt.save_tracker(tracker, tracker_cfg.obs, tmp / names["tracker"])
            errs = {
                names["planner"]: planner_parity(
                    fmt.load_planner(tmp / names["planner"], planner_cfg),
                    torch_sample_fn(planner), planner_cfg, parity_seed),
                names["tracker"]: tracker_parity(
                    fmt.load_tracker(tmp / names["tracker"], tracker_cfg.obs),
                    torch_step_fn(tracker), tracker_cfg, parity_seed),
            }
            for file, err in errs.items():
                parity[f"{fmt.name}/{file}"] = err
                if err == float("inf"):
                    failures.append(f"{fmt.name} {file}: a non-finite output (exported or "
                                    f"eager) or a wrong shape")
                elif not err <= parity_tol:
                    failures.append(f"{fmt.name} {file}: max relative error {err:.3g} > "
                                    f"{parity_tol:.0e}")
            engines[fmt.name] = {**names, "format_version": fmt.version}
        if failures:
            raise BundleError("parity check against eager failed, bundle not written: "
                              + "; ".join(failures))
        if texts:
            write_text_table(tmp, texts, planner_cfg.text_dim)
        manifest = build_manifest(
            planner=planner, planner_cfg=planner_cfg, tracker_cfg=tracker_cfg, robot=robot,
            engines=engines, parity=parity, files=_hashes(tmp),
            kp=kp, kd=kd,
        )
        if expert is not None:
            manifest["locomotion_expert"] = expert
        if texts:
            manifest["text_encoder"]["embeddings"] = TEXT_TABLE_NAME
        (tmp / MANIFEST_NAME).write_text(json.dumps(manifest, indent=2) + "\n")
        tmp.chmod(0o755)  # mkdtemp makes it private; a bundle is readable like any file
        _move_into_place(tmp, out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return ExportResult(path=out, manifest=manifest, parity=parity)


def planner_parity(exported: SampleFn, eager: SampleFn, cfg: PlannerConfig, seed: int) -> float:
    """Worst relative error over the four condition combinations, seeded inputs."""
    rng = np.random.default_rng(seed)
    worst = 0.0
    for case, (has_text, has_target) in enumerate(
        ((False, False), (True, False), (False, True), (True, True))
    ):
        prefix = rng.normal(size=(cfg.prefix_len, cfg.frame_dim)).astype(np.float32)
        text = rng.normal(size=cfg.text_dim).astype(np.float32)
        text /= np.linalg.norm(text)
        target = rng.normal(scale=2.0, size=3).astype(np.float32)
        args = (prefix, text, target, has_text, has_target, seed + case,
                cfg.guidance_text, cfg.guidance_target)
        worst = max(worst, relative_error(exported(*args), eager(*args)))
    return worst


def tracker_parity(exported: StepFn, eager: StepFn, cfg: TrackerConfig, seed: int,
                   n_cases: int = 8) -> float:
    rng = np.random.default_rng(seed)
    obs = cfg.obs
    worst = 0.0
    for _ in range(n_cases):
        args = (rng.normal(size=(obs.history_len, obs.proprio_dim)).astype(np.float32),
                rng.normal(size=(obs.history_len - 1, obs.n_joints)).astype(np.float32),
                rng.normal(size=(obs.n_goals, obs.goal_dim)).astype(np.float32))
        worst = max(worst, relative_error(exported(*args), eager(*args)))
    return worst


def relative_error(value: np.ndarray, reference: np.ndarray) -> float:
    """``max|value − reference| / max|reference|``; ``inf`` for a shape mismatch or any
    non-finite entry on either side (a NaN would otherwise vanish in the callers' ``max``:
    ``max(0.0, nan)`` is 0.0, and a NaN model passed parity)."""
    value, reference = np.asarray(value, np.float64), np.asarray(reference, np.float64)
    if (value.shape != reference.shape or not np.isfinite(value).all()
            or not np.isfinite(reference).all()):
        return float("inf")
    scale = max(float(np.max(np.abs(reference))), 1e-12)
    return float(np.max(np.abs(value - reference))) / scale


def write_text_table(directory: Path, texts: tuple[str, ...], text_dim: int) -> Path:
    """Encode ``texts`` with the SDK's text encoder into ``directory/text_embeddings.npz``."""
    from rbfm_sdk.text import DIM, MiniLMTextEncoder, encode_table, write_table

    if text_dim != DIM:
        raise BundleError(f"texts given, but planner.config.text_dim = {text_dim}: the SDK's "
                          f"text encoder makes {DIM}-d embeddings")
    path = directory / TEXT_TABLE_NAME
    write_table(encode_table(MiniLMTextEncoder(), list(texts)), path)
    return path


def expert_entry(policy: str) -> dict:
    """The manifest's ``locomotion_expert`` for a policy spec (checked: it must load)."""
    from dataclasses import asdict

    from rbfm_sdk.policies.blend import BlendConfig
    from rbfm_sdk.policies.spec import load_spec

    spec = load_spec(policy)
    return {"policy": spec.name, "model_sha256": spec.sha256, "blend": asdict(BlendConfig())}


def build_manifest(
    *, planner: PlannerSampler, planner_cfg: PlannerConfig, tracker_cfg: TrackerConfig,
    robot: RobotConfig, engines: dict, parity: dict, files: dict, kp: np.ndarray,
    kd: np.ndarray,
) -> dict:
    obs = tracker_cfg.obs
    n = robot.n_joints
    return {
        "schema_version": SCHEMA_VERSION,
        "created_utc": datetime.now(UTC).isoformat(timespec="seconds"),
        "robot": {"robot_id": robot.robot_id, "n_joints": n,
                  "joint_names": list(robot.joint_names), "fps": obs.fps},
        "motion": {"frame_dim": FRAME_DIM, "prefix_len": planner_cfg.prefix_len,
                   "chunk_len": planner_cfg.chunk_len,
                   "layout": "root_pos (3), root_quat wxyz (4), q (n_joints, SDK order)",
                   "planner_frame": "heading frame of the newest prefix frame"},
        "planner": {"config": planner_cfg.to_dict(),
                    "state_mean": planner.net.state_mean.tolist(),
                    "state_std": planner.net.state_std.tolist()},
        "tracker": {"config": tracker_cfg.to_dict(), "obs": obs.to_dict()},
        "action": {"semantics": ACTION_SEMANTICS,
                   "default_q_rad": [float(v) for v in robot.default_q],
                   "action_scale": [obs.action_scale] * n,
                   "kp_nm_per_rad": [float(v) for v in np.asarray(kp).reshape(n)],
                   "kd_nm_s_per_rad": [float(v) for v in np.asarray(kd).reshape(n)]},
        "text_encoder": dict(TEXT_ENCODER_INFO, dim=planner_cfg.text_dim),
        "engines": engines,
        "files": files,
        "parity": {"max_relative_error": parity, "tolerance": PARITY_TOL},
        "versions": {"torch": torch.__version__, "rbfm_sdk": rbfm_sdk.__version__,
                     "exporter": "rbfm-bundle-writer-1"},
    }


def _check_against_robot(p: PlannerConfig, t: TrackerConfig, robot: RobotConfig) -> None:
    n = robot.n_joints
    problems = []
    if p.frame_dim != 7 + n:
        problems.append(f"planner frame_dim = {p.frame_dim}, robot needs 7 + {n}")
    if t.obs.n_joints != n:
        problems.append(f"tracker obs.n_joints = {t.obs.n_joints}, robot has {n}")
    if abs(t.obs.fps * robot.control_dt_s - 1.0) > 1e-9:
        problems.append(f"tracker obs.fps = {t.obs.fps}, robot control_dt_s = "
                        f"{robot.control_dt_s}")
    if problems:
        raise BundleError(f"models do not fit {robot.source}: " + "; ".join(problems))


def _gains(name: str, values: np.ndarray, robot: RobotConfig) -> np.ndarray:
    arr = np.asarray(values, dtype=np.float64)
    if arr.shape != (robot.n_joints,) or not np.all(np.isfinite(arr)) or np.any(arr < 0):
        raise BundleError(f"tracker {name}: expected {robot.n_joints} finite values >= 0 in "
                          f"SDK order, got shape {arr.shape}")
    return arr


def _hashes(directory: Path) -> dict[str, dict]:
    return {p.name: {"sha256": sha256_file(p), "bytes": p.stat().st_size}
            for p in sorted(directory.iterdir()) if p.is_file()}


def _move_into_place(tmp: Path, out: Path) -> None:
    if out.exists():
        old = out.with_name(f".{out.name}.old-{os.getpid()}")
        out.rename(old)
        tmp.rename(out)
        shutil.rmtree(old)
    else:
        tmp.rename(out)
