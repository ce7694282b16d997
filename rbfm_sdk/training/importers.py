"""Importers for the public G1 motion formats users already have (→ 50 fps 36-dim frames).

* Unitree LAFAN1 retargeting CSV: 36 columns, no header, 30 fps,
  ``[root pos xyz, root quat **xyzw**, 29 joints SDK order]``.
* GMR pickle: ``{"fps", "root_pos" (T, 3), "root_rot" (T, 4) **xyzw**, "dof_pos" (T, 29)}``,
  joints in SDK order.
* BeyondMimic npz: ``fps`` (1,), ``joint_pos`` (T, 29) in **Isaac Lab order**, root pose from
  ``body_pos_w`` / ``body_quat_w`` (wxyz) of body 0 (the pelvis).

Everything is resampled to :data:`rbfm_sdk.motion.FPS` (lerp positions and joints, slerp
the root quaternion) and, by default, re-anchored so the first frame stands at the world
origin facing +x (the SDK's world convention).
"""

from __future__ import annotations

import pickle
import re
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.motion import FPS, FRAME_DIM
from rbfm_sdk.training.corpus import CorpusError, Motion, single_label

N_JOINTS = 29

# Isaac Lab (breadth-first) index -> SDK index, unitree_rl_lab deploy.yaml `joint_ids_map`.
ISAAC_TO_SDK = (0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10, 16, 23, 5, 11, 17, 24,
                18, 25, 19, 26, 20, 27, 21, 28)


class MotionImportError(CorpusError):
    """A motion file could not be read or has the wrong layout (names the file and key)."""


def isaac_to_sdk(q_isaac: np.ndarray) -> np.ndarray:
    """Reorder joints ``(..., 29)`` from Isaac Lab order to SDK order."""
    q_isaac = np.asarray(q_isaac)
    out = np.empty_like(q_isaac)
    out[..., list(ISAAC_TO_SDK)] = q_isaac
    return out


def sdk_to_isaac(q_sdk: np.ndarray) -> np.ndarray:
    """Inverse of :func:`isaac_to_sdk`."""
    return np.asarray(q_sdk)[..., list(ISAAC_TO_SDK)]


def resample(frames: np.ndarray, fps_in: float, fps_out: float = FPS) -> np.ndarray:
    """Resample ``(T, 36)`` frames (quat wxyz) from ``fps_in`` to ``fps_out`` over the same
    duration: lerp for positions and joints, slerp for the root quaternion."""
    frames = np.asarray(frames, dtype=np.float64)
    if fps_in <= 0:
        raise MotionImportError(f"fps = {fps_in}, expected > 0")
    t_in = frames.shape[0]
    if t_in < 2 or abs(fps_in - fps_out) < 1e-9:
        return frames.copy()
    duration = (t_in - 1) / fps_in
    t_out = np.arange(int(np.floor(duration * fps_out + 1e-9)) + 1) / fps_out
    x = t_out * fps_in
    i0 = np.clip(np.floor(x).astype(np.int64), 0, t_in - 2)
    a = np.clip(x - i0, 0.0, 1.0)
    out = (1.0 - a)[:, None] * frames[i0] + a[:, None] * frames[i0 + 1]
    out[:, 3:7] = math3d.slerp(frames[i0, 3:7], frames[i0 + 1, 3:7], a)
    return out


def anchor_to_origin(frames: np.ndarray) -> np.ndarray:
    """Move frames so the first root stands over the origin (z kept) with yaw 0."""
    origin, yaw0 = math3d.heading_frame(frames[0, 0:3], frames[0, 3:7])
    return math3d.frames_to_heading(frames, origin, yaw0)


def _assemble(path: Path, root_pos: np.ndarray, root_quat_wxyz: np.ndarray,
              q_sdk: np.ndarray) -> np.ndarray:
    for key, arr, width in (("root_pos", root_pos, 3), ("root_quat", root_quat_wxyz, 4),
                            ("joints", q_sdk, N_JOINTS)):
        if arr.ndim != 2 or arr.shape[1] != width:
            raise MotionImportError(
                f"{path.name}: {key} has shape {arr.shape}, expected (T, {width})")
    if not root_pos.shape[0] == root_quat_wxyz.shape[0] == q_sdk.shape[0]:
        raise MotionImportError(f"{path.name}: root_pos, root_quat and joints differ in length "
                           f"({root_pos.shape[0]}, {root_quat_wxyz.shape[0]}, {q_sdk.shape[0]})")
    frames = np.concatenate([root_pos, math3d.normalize(root_quat_wxyz), q_sdk], axis=1)
    if not np.all(np.isfinite(frames)):
        raise MotionImportError(f"{path.name}: contains NaN or inf")
    return frames


def read_lafan_csv(path: Path | str, fps: float = 30.0) -> tuple[np.ndarray, float]:
    """Unitree LAFAN1 retargeting CSV → ``(frames (T, 36) wxyz, fps)`` (not resampled)."""
    path = Path(path)
    try:
        raw = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except (OSError, ValueError) as exc:
        raise MotionImportError(f"{path.name}: cannot read as CSV: {exc}") from exc
    if raw.shape[1] != FRAME_DIM:
        raise MotionImportError(f"{path.name}: {raw.shape[1]} columns, expected 36 "
                           "(root pos 3, root quat xyzw 4, 29 joints)")
    return _assemble(path, raw[:, 0:3], math3d.xyzw_to_wxyz(raw[:, 3:7]), raw[:, 7:]), fps


def read_gmr_pickle(path: Path | str) -> tuple[np.ndarray, float]:
    """GMR retargeting pickle → ``(frames (T, 36) wxyz, fps)``."""
    path = Path(path)
    try:
        with path.open("rb") as f:
            raw = pickle.load(f)  # noqa: S301 - user-provided local motion files
    except (OSError, pickle.UnpicklingError, EOFError) as exc:
        raise MotionImportError(f"{path.name}: cannot unpickle: {exc}") from exc
    if not isinstance(raw, dict):
        raise MotionImportError(f"{path.name}: expected a dict, got {type(raw).__name__}")
    missing = [k for k in ("fps", "root_pos", "root_rot", "dof_pos") if k not in raw]
    if missing:
        raise MotionImportError(f"{path.name}: missing keys {missing}; has {sorted(raw)}")
    frames = _assemble(path, np.asarray(raw["root_pos"], np.float64),
                       math3d.xyzw_to_wxyz(np.asarray(raw["root_rot"], np.float64)),
                       np.asarray(raw["dof_pos"], np.float64))
    return frames, float(np.asarray(raw["fps"]).reshape(-1)[0])


def read_beyondmimic_npz(path: Path | str, root_body: int = 0) -> tuple[np.ndarray, float]:
    """BeyondMimic motion npz → ``(frames (T, 36) wxyz SDK order, fps)``."""
    path = Path(path)
    try:
        with np.load(path) as z:
            raw = {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise MotionImportError(f"{path.name}: cannot read npz: {exc}") from exc
    missing = [k for k in ("fps", "joint_pos", "body_pos_w", "body_quat_w") if k not in raw]
    if missing:
        raise MotionImportError(f"{path.name}: missing keys {missing}; has {sorted(raw)}")
    body_pos, body_quat = raw["body_pos_w"], raw["body_quat_w"]
    if body_pos.ndim != 3 or not 0 <= root_body < body_pos.shape[1]:
        raise MotionImportError(f"{path.name}: body_pos_w shape {body_pos.shape}; "
                           f"root_body {root_body} not available")
    frames = _assemble(path, body_pos[:, root_body].astype(np.float64),
                       body_quat[:, root_body].astype(np.float64),
                       isaac_to_sdk(raw["joint_pos"].astype(np.float64)))
    return frames, float(np.asarray(raw["fps"]).reshape(-1)[0])


READERS = {"lafan_csv": read_lafan_csv, "gmr_pkl": read_gmr_pickle,
           "beyondmimic_npz": read_beyondmimic_npz}
SUFFIXES = {".csv": "lafan_csv", ".pkl": "gmr_pkl", ".pickle": "gmr_pkl",
            ".npz": "beyondmimic_npz"}


def label_from_name(stem: str) -> str:
    """``walk1_subject5`` → ``walk``: LAFAN1-style names without take/subject numbers."""
    words = [w for w in re.split(r"[_\-\s]+", stem) if w and not w.startswith("subject")]
    words = [re.sub(r"\d+$", "", w) for w in words]
    return " ".join(w for w in words if w) or stem


def import_motion(path: Path | str, *, fmt: str | None = None,
                  texts: Sequence[str] | None = None, action: str | None = None,
                  anchor: bool = True) -> Motion:
    """Read one file (format from ``fmt`` or the suffix) into a 50 fps labelled Motion."""
    path = Path(path)
    fmt = fmt or SUFFIXES.get(path.suffix.lower())
    if fmt not in READERS:
        raise MotionImportError(f"{path.name}: unknown format {fmt!r}; known: {sorted(READERS)}")
    frames, fps = READERS[fmt](path)
    frames = resample(frames, fps)
    if anchor:
        frames = anchor_to_origin(frames)
    label = label_from_name(path.stem)
    return single_label(path.stem, frames.astype(np.float32), action or label.replace(" ", "_"),
                        tuple(texts) if texts else (label,), source=fmt)
