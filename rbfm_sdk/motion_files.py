"""Readers for the public G1 motion formats users already have (→ 50 fps 36-dim frames).

Beside the robot model, not in training: ``rbfm-sdk run --reference`` tracks these files on
a deployed robot without the training package. Labelled corpus motions from them:
:func:`rbfm_sdk.training.importers.import_motion`.

* Unitree LAFAN1 retargeting CSV: 36 columns, no header, ``[root pos xyz, root quat, 29
  joints SDK order]``; no fps in the file: **30 fps, quaternion xyzw** by convention.
* GMR pickle: ``{"fps", "root_pos" (T, 3), "root_rot" (T, 4), "dof_pos" (T, 29)}``, joints
  in SDK order; **its fps in the file**, quaternion **xyzw**.
* BeyondMimic-style npz: ``fps`` (**in the file**) and ``joint_pos`` either ``(T, 29)`` —
  joints, Isaac Lab order unless ``joint_names`` says otherwise, root pose from
  ``body_pos_w`` / ``body_quat_w`` (**wxyz**) of the pelvis (``body_names``' ``pelvis``,
  else body 0) — or ``(T, 36)`` — root pos, root quat **wxyz**, 29 joints (a MuJoCo
  ``qpos``: SDK order unless ``joint_names`` says otherwise).
* The corpus npz: ``frames`` (T, 36), **50 fps, wxyz**, SDK order.

With ``joint_names`` (29 names) joints are put in the robot's order by name. A GMR pickle is
read with a restricted unpickler (:class:`SafeUnpickler`: numpy arrays, numpy scalars and
builtin containers only, so a pickle cannot run code); an npz with
``np.load(allow_pickle=False)`` (object arrays are refused).

The fps and quaternion order of a file can be stated, overriding the file and the
convention, in this precedence: the caller (``--fps``, ``--quat-order``), a sidecar
``FILE.json`` beside the file (``walk.csv.json``: ``{"fps": 120, "quat_order": "wxyz"}``),
the file's own ``fps``, the format's convention. What is decoded is then checked for
plausibility (:mod:`rbfm_sdk.motion_plausibility`: finite, unit quaternions, joints within
the robot's ranges, speeds between frames, an upright start in the order used), resampled
to :data:`rbfm_sdk.motion.FPS` (lerp positions and joints, slerp the root quaternion) and,
by the importers, re-anchored so the first frame stands at the world origin facing +x. Any
malformed or implausible file raises :class:`~rbfm_sdk.errors.MotionFileError` naming the
file, the key or frame, the value and what is accepted.
"""

from __future__ import annotations

import functools
import json
import logging
import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.errors import MotionFileError
from rbfm_sdk.motion import FPS, FRAME_DIM
from rbfm_sdk.motion_pickle import SafeUnpickler as SafeUnpickler  # re-exported
from rbfm_sdk.motion_pickle import safe_unpickle
from rbfm_sdk.motion_plausibility import (
    DEFAULT_BOUNDS,
    QUAT_ORDERS,
    Bounds,
    Decoded,
    Source,
    check_motion,
)

if TYPE_CHECKING:
    from rbfm_sdk.config import RobotConfig

log = logging.getLogger(__name__)

N_JOINTS = 29
FPS_RANGE = (1.0, 1000.0)
ROOT_BODY = "pelvis"
SIDECAR_KEYS = ("fps", "quat_order")

# Isaac Lab (breadth-first) index -> SDK index, unitree_rl_lab deploy.yaml `joint_ids_map`.
ISAAC_TO_SDK = (0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10, 16, 23, 5, 11, 17, 24,
                18, 25, 19, 26, 20, 27, 21, 28)


MotionImportError = MotionFileError  # the name the importers raised before; one class


@dataclass(frozen=True)
class Convention:
    """What a format says of itself when the file does not: its label in messages, its
    quaternion order and its fps (None: the file carries its own)."""

    label: str
    quat_order: str
    fps: float | None


CONVENTIONS = {
    "lafan_csv": Convention("the LAFAN1 CSV convention", "xyzw", 30.0),
    "gmr_pkl": Convention("the GMR pickle convention", "xyzw", None),
    "beyondmimic_npz": Convention("the BeyondMimic npz convention", "wxyz", None),
    "corpus_npz": Convention("the corpus npz format", "wxyz", float(FPS)),
}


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


def _float_array(path: Path, key: str, value: Any) -> np.ndarray:
    """``value`` as a float64 array; refuses object, string, complex, bool and ragged data,
    naming ``key``, the dtype and the shape."""
    if not isinstance(value, np.ndarray):
        try:
            value = np.asarray(value)
        except (TypeError, ValueError, OverflowError) as exc:  # ragged lists, huge ints
            raise MotionImportError(f"{path.name}: {key}: not a numeric array ({exc})") from None
    if value.dtype.kind not in "iuf":
        raise MotionImportError(f"{path.name}: {key} has dtype {value.dtype} and shape "
                                f"{value.shape}, expected a real numeric array")
    try:
        with np.errstate(all="raise"):
            return value.astype(np.float64)
    except FloatingPointError:  # e.g. a long double beyond float64
        raise MotionImportError(f"{path.name}: {key} has values beyond float64") from None


def _fps(path: Path, key: str, value: Any) -> float:
    arr = _float_array(path, key, value)
    lo, hi = FPS_RANGE
    if arr.size != 1 or not math.isfinite(float(arr.reshape(-1)[0])) or not (
            lo <= float(arr.reshape(-1)[0]) <= hi):
        shown = arr.reshape(-1)[:3].tolist() if arr.size else "empty"
        raise MotionImportError(f"{path.name}: {key} = {shown} (shape {arr.shape}), expected "
                                f"one number in [{lo:g}, {hi:g}]")
    return float(arr.reshape(-1)[0])


def _decoded(path: Path, root_pos: np.ndarray, root_quat: np.ndarray, q_sdk: np.ndarray,
             keys: tuple[str, str, str] = ("root_pos", "root_quat", "joints")) -> Decoded:
    """The three arrays as :class:`Decoded`, after their shapes are checked (values are
    :func:`~rbfm_sdk.motion_plausibility.check_motion`'s)."""
    for key, arr, width in zip(keys, (root_pos, root_quat, q_sdk), (3, 4, N_JOINTS),
                               strict=True):
        if arr.ndim != 2 or arr.shape[1] != width or arr.shape[0] < 1:
            raise MotionImportError(
                f"{path.name}: {key} has shape {arr.shape}, expected (T >= 1, {width})")
    if not root_pos.shape[0] == root_quat.shape[0] == q_sdk.shape[0]:
        raise MotionImportError(f"{path.name}: {', '.join(keys)} differ in length "
                                f"({root_pos.shape[0]}, {root_quat.shape[0]}, "
                                f"{q_sdk.shape[0]})")
    return Decoded(name=path.name, root_pos=root_pos, root_quat=root_quat, q=q_sdk, keys=keys)


def _decode_csv(path: Path) -> tuple[Decoded, float | None]:
    """A LAFAN1 retargeting CSV (no fps in the file)."""
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # an empty file warns: make it an error here
            raw = np.loadtxt(path, delimiter=",", dtype=np.float64, ndmin=2)
    except OSError as exc:
        raise MotionImportError(f"{path.name}: cannot read as CSV: {exc}") from exc
    except (ValueError, UserWarning) as exc:
        raise MotionImportError(f"{path.name}: cannot read as CSV: {exc}") from None
    if raw.shape[1] != FRAME_DIM:
        raise MotionImportError(f"{path.name}: {raw.shape[1]} columns, expected 36 "
                                "(root pos 3, root quat 4 (xyzw), 29 joints)")
    keys = ("columns 0-2 (root pos)", "columns 3-6 (root quat)", "columns 7-35 (joints)")
    return _decoded(path, raw[:, 0:3], raw[:, 3:7], raw[:, 7:], keys), None


def _decode_gmr(path: Path) -> tuple[Decoded, float | None]:
    """A GMR retargeting pickle, unpickled safely (its fps is in the file)."""
    raw = safe_unpickle(path)
    if not isinstance(raw, dict):
        raise MotionImportError(f"{path.name}: expected a dict, got {type(raw).__name__}")
    missing = [k for k in ("fps", "root_pos", "root_rot", "dof_pos") if k not in raw]
    if missing:
        raise MotionImportError(f"{path.name}: missing keys {missing}; has "
                                f"{sorted(map(str, raw))[:20]}")
    decoded = _decoded(path, _float_array(path, "root_pos", raw["root_pos"]),
                       _float_array(path, "root_rot", raw["root_rot"]),
                       _float_array(path, "dof_pos", raw["dof_pos"]),
                       keys=("root_pos", "root_rot", "dof_pos"))
    return decoded, _fps(path, "fps", raw["fps"])


def _load_npz(path: Path) -> dict[str, np.ndarray]:
    """Every array of an npz, without unpickling (object arrays are refused, by key)."""
    try:
        z = np.load(path, allow_pickle=False)
    except OSError as exc:
        raise MotionImportError(f"{path.name}: cannot read npz: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - pickled data refused, a corrupt zip, ...
        raise MotionImportError(f"{path.name}: cannot read as npz: {type(exc).__name__}: "
                                f"{exc}") from None
    if not isinstance(z, np.lib.npyio.NpzFile):
        raise MotionImportError(f"{path.name}: a single .npy array, expected an npz archive "
                                f"of named arrays")
    out = {}
    with z:
        for key in z.files:
            try:
                out[key] = z[key]
            except ValueError as exc:  # "Object arrays cannot be loaded ..."
                raise MotionImportError(f"{path.name}: {key}: {exc} (refused: reading it "
                                        f"would unpickle, which can run code)") from None
            except Exception as exc:  # noqa: BLE001 - a corrupt member raises anything
                raise MotionImportError(f"{path.name}: {key}: cannot read: "
                                        f"{type(exc).__name__}: {exc}") from None
    return out


def _names(path: Path, raw: dict[str, np.ndarray], key: str) -> list[str] | None:
    if key not in raw:
        return None
    arr = raw[key]
    if arr.dtype.kind not in "US" or arr.ndim != 1:
        raise MotionImportError(f"{path.name}: {key} has dtype {arr.dtype} and shape "
                                f"{arr.shape}, expected a 1-D array of names")
    return [n.decode("utf-8", "replace") if isinstance(n, bytes) else str(n)
            for n in arr.tolist()]


def _order_by_name(path: Path, q: np.ndarray, names: list[str],
                   robot_names: Sequence[str]) -> np.ndarray:
    """Columns of ``q`` (named ``names``) in ``robot_names`` order; ``_joint`` suffixes are
    optional on either side."""
    def norm(n: str) -> str:
        return n.removesuffix("_joint")

    if len(names) != q.shape[1]:
        raise MotionImportError(f"{path.name}: joint_names has {len(names)} names for "
                                f"{q.shape[1]} joint columns of joint_pos")
    index = {norm(n): i for i, n in enumerate(names)}
    if len(index) != len(names):
        raise MotionImportError(f"{path.name}: joint_names repeats a name")
    missing = [n for n in robot_names if norm(n) not in index]
    unknown = sorted(set(index) - {norm(n) for n in robot_names})
    if missing or unknown:
        raise MotionImportError(f"{path.name}: joint_names do not match the robot's joints: "
                                f"missing {missing[:5]}, unknown {unknown[:5]}")
    return q[:, [index[norm(n)] for n in robot_names]]


def _decode_npz(path: Path, raw: dict[str, np.ndarray], root_body: int | str | None,
                joint_names: Sequence[str] | None) -> tuple[Decoded, float | None]:
    """A BeyondMimic-style motion npz (``root_body``: index or name of the root body in
    ``body_pos_w``, default ``pelvis`` by ``body_names``, else 0; ``joint_names``: the
    robot's joints in SDK order, used when the file names its joints)."""
    missing = [k for k in ("fps", "joint_pos") if k not in raw]
    if missing:
        raise MotionImportError(f"{path.name}: missing keys {missing}; has {sorted(raw)}")
    fps = _fps(path, "fps", raw["fps"])
    jp = _float_array(path, "joint_pos", raw["joint_pos"])
    accepted = (f"accepted: (T, {N_JOINTS}) joints with body_pos_w/body_quat_w for the root, "
                f"or (T, {FRAME_DIM}) root pos, root quat wxyz, {N_JOINTS} joints")
    if jp.ndim != 2 or jp.shape[1] not in (N_JOINTS, FRAME_DIM) or jp.shape[0] < 1:
        raise MotionImportError(f"{path.name}: joint_pos has shape {jp.shape}; {accepted}")
    names = _names(path, raw, "joint_names")
    if jp.shape[1] == FRAME_DIM:
        root_pos, root_quat, q = jp[:, 0:3], jp[:, 3:7], jp[:, 7:]
        keys = ("joint_pos[:, 0:3]", "joint_pos[:, 3:7]", "joint_pos[:, 7:]")
        default_isaac = False  # a qpos: SDK (MJCF) order
    else:
        missing = [k for k in ("body_pos_w", "body_quat_w") if k not in raw]
        if missing:
            raise MotionImportError(f"{path.name}: joint_pos has shape {jp.shape} (joints "
                                    f"only): the root pose needs {missing}; has {sorted(raw)}")
        body_pos = _float_array(path, "body_pos_w", raw["body_pos_w"])
        body_quat = _float_array(path, "body_quat_w", raw["body_quat_w"])
        for key, arr, width in (("body_pos_w", body_pos, 3), ("body_quat_w", body_quat, 4)):
            if arr.ndim != 3 or arr.shape[2] != width or arr.shape[1] < 1:
                raise MotionImportError(f"{path.name}: {key} has shape {arr.shape}, expected "
                                        f"(T, n_bodies, {width})")
        body = _root_index(path, raw, root_body, min(body_pos.shape[1], body_quat.shape[1]))
        root_pos, root_quat, q = body_pos[:, body], body_quat[:, body], jp
        keys = (f"body_pos_w[:, {body}]", f"body_quat_w[:, {body}]", "joint_pos")
        default_isaac = True
    if names is not None:
        q = _order_by_name(path, q, names, joint_names or _default_joint_names())
    elif default_isaac:
        q = isaac_to_sdk(q)
    return _decoded(path, root_pos, root_quat, q, keys=keys), fps


def _decode_frames(path: Path, raw: dict[str, np.ndarray]) -> tuple[Decoded, float | None]:
    """The corpus npz: ``frames`` (T, 36), 50 fps, wxyz, SDK order."""
    frames = _float_array(path, "frames", raw["frames"])
    if frames.ndim != 2 or frames.shape[1] != FRAME_DIM or len(frames) < 2:
        raise MotionImportError(f"{path.name}: frames shape {frames.shape}, expected "
                                f"(T >= 2, {FRAME_DIM})")
    keys = ("frames[:, 0:3]", "frames[:, 3:7]", "frames[:, 7:]")
    return _decoded(path, frames[:, 0:3], frames[:, 3:7], frames[:, 7:], keys), None


@functools.cache
def _default_joint_names() -> tuple[str, ...]:
    from rbfm_sdk.config import load_robot_config

    return load_robot_config().joint_names


def _root_index(path: Path, raw: dict[str, np.ndarray], root_body: int | str | None,
                n_bodies: int) -> int:
    body_names = _names(path, raw, "body_names")
    if root_body is None:
        root_body = ROOT_BODY if body_names is not None and ROOT_BODY in body_names else 0
    if isinstance(root_body, str):
        if body_names is None or root_body not in body_names:
            raise MotionImportError(f"{path.name}: root body {root_body!r} not in body_names "
                                    f"({(body_names or [])[:8]})")
        root_body = body_names.index(root_body)
    if not 0 <= root_body < n_bodies:
        raise MotionImportError(f"{path.name}: root body {root_body} not available "
                                f"({n_bodies} bodies in body_pos_w/body_quat_w)")
    return root_body


# ------------------------------------------------------------------ fps, order, reading


SUFFIXES = {".csv": "lafan_csv", ".pkl": "gmr_pkl", ".pickle": "gmr_pkl",
            ".npz": "beyondmimic_npz"}


@dataclass(frozen=True, kw_only=True)
class MotionRead:
    """A checked motion file: ``frames`` (T, 36) at the file's ``source.fps`` (root quat
    wxyz, SDK order, world frame, not anchored), how its fps and quaternion order were
    known (``source``), its format, and the leading frames dropped (``dropped``, ``notes``)."""

    frames: np.ndarray
    source: Source
    fmt: str
    dropped: int = 0
    notes: tuple[str, ...] = ()


def sidecar_path(path: Path | str) -> Path:
    """``walk.csv`` → ``walk.csv.json``: where a file's stated fps and order live."""
    return Path(f"{path}.json")


def read_sidecar(path: Path | str) -> dict[str, Any]:
    """The sidecar of ``path`` (``{}`` when there is none): ``{"fps": N, "quat_order":
    "wxyz" | "xyzw"}``, either key optional, no other key."""
    side = sidecar_path(path)
    if not side.is_file():
        return {}
    try:
        raw = json.loads(side.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise MotionFileError(f"{side.name}: cannot read the sidecar as JSON: {exc}") from None
    if not isinstance(raw, dict) or set(raw) - set(SIDECAR_KEYS):
        extra = sorted(set(raw) - set(SIDECAR_KEYS)) if isinstance(raw, dict) else raw
        raise MotionFileError(f"{side.name}: unknown sidecar keys {extra}; valid: "
                              f"{', '.join(SIDECAR_KEYS)}")
    return raw


def _stated_fps(where: str, value: Any) -> float:
    lo, hi = FPS_RANGE
    ok = isinstance(value, (int, float)) and not isinstance(value, bool)
    if not ok or not math.isfinite(value) or not lo <= value <= hi:
        raise MotionFileError(f"{where} = {value!r}: the file's frame rate, a number in "
                              f"[{lo:g}, {hi:g}] fps")
    return float(value)


def _stated_order(where: str, value: Any) -> str:
    if value not in QUAT_ORDERS:
        raise MotionFileError(f"{where} = {value!r}: the order of the root quaternion's "
                              f"components in the file, one of {', '.join(QUAT_ORDERS)}")
    return str(value)


def resolve_source(path: Path, fmt: str, file_fps: float | None, *, fps: float | None = None,
                   quat_order: str | None = None) -> Source:
    """The fps and order to read ``path`` with: the caller's, else the sidecar's, else the
    file's fps, else the format's convention (each checked)."""
    conv = CONVENTIONS[fmt]
    side = read_sidecar(path)
    side_name = sidecar_path(path).name
    if fps is not None:
        fps_v, fps_from = _stated_fps("--fps", fps), "--fps"
    elif "fps" in side:
        fps_v, fps_from = _stated_fps(f"{side_name}: fps", side["fps"]), side_name
    elif file_fps is not None:
        fps_v, fps_from = file_fps, "the file's fps"
    else:
        assert conv.fps is not None  # every format without an fps has a convention
        fps_v, fps_from = conv.fps, conv.label
    if quat_order is not None:
        order, order_from = _stated_order("--quat-order", quat_order), "--quat-order"
    elif "quat_order" in side:
        order = _stated_order(f"{side_name}: quat_order", side["quat_order"])
        order_from = side_name
    else:
        order, order_from = conv.quat_order, conv.label
    return Source(fps=fps_v, fps_from=fps_from, quat_order=order, order_from=order_from,
                  order_stated=order_from != conv.label)


def read_motion(path: Path | str, *, fmt: str | None = None, fps: float | None = None,
                quat_order: str | None = None, robot: RobotConfig | None = None,
                root_body: int | str | None = None, joint_names: Sequence[str] | None = None,
                bounds: Bounds = DEFAULT_BOUNDS) -> MotionRead:
    """Decode any motion file the SDK reads (format from ``fmt`` or the suffix; an npz
    holding ``frames`` is the corpus format) and check it is a plausible motion of
    ``robot`` (default ``g1_29dof``). ``fps``, ``quat_order``: what the user states of the
    file (see the module docstring). Errors: :class:`~rbfm_sdk.errors.MotionFileError`."""
    path = Path(path)
    fmt = fmt or SUFFIXES.get(path.suffix.lower())
    if fmt == "lafan_csv":
        decoded, file_fps = _decode_csv(path)
    elif fmt == "gmr_pkl":
        decoded, file_fps = _decode_gmr(path)
    elif fmt == "beyondmimic_npz":
        raw = _load_npz(path)
        if "frames" in raw:
            fmt = "corpus_npz"
            decoded, file_fps = _decode_frames(path, raw)
        elif "joint_pos" in raw:
            decoded, file_fps = _decode_npz(path, raw, root_body, joint_names)
        else:
            raise MotionImportError(
                f"{path.name}: no 'frames' array; has {', '.join(sorted(raw)) or 'nothing'} "
                f"(expected 'frames' (T, {FRAME_DIM}), the corpus format, or a BeyondMimic "
                f"motion: 'fps' and 'joint_pos')")
    else:
        raise MotionImportError(f"{path.name}: unknown format {fmt!r}; known: "
                                f"{sorted(READERS)} (suffixes {', '.join(SUFFIXES)})")
    source = resolve_source(path, fmt, file_fps, fps=fps, quat_order=quat_order)
    checked = check_motion(decoded, source, robot, bounds)
    if source.fps_from == CONVENTIONS[fmt].label:  # the file does not say: say what is used
        log.info("%s: read at %g fps (%s; the file does not say: --fps N or a sidecar "
                 "%s states it)", path.name, source.fps, source.fps_from,
                 sidecar_path(path).name)
    for note in checked.notes:
        log.warning("%s", note)
    return MotionRead(frames=checked.frames, source=source, fmt=fmt, dropped=checked.dropped,
                      notes=checked.notes)


def read_lafan_csv(path: Path | str, fps: float | None = None, *,
                   quat_order: str | None = None) -> tuple[np.ndarray, float]:
    """Unitree LAFAN1 retargeting CSV → ``(frames (T, 36) wxyz, fps)``, checked, not
    resampled (fps and order: stated, a sidecar, or 30 fps xyzw by convention)."""
    read = read_motion(path, fmt="lafan_csv", fps=fps, quat_order=quat_order)
    return read.frames, read.source.fps


def read_gmr_pickle(path: Path | str, *, fps: float | None = None,
                    quat_order: str | None = None) -> tuple[np.ndarray, float]:
    """GMR retargeting pickle → ``(frames (T, 36) wxyz, fps)``, unpickled safely, checked."""
    read = read_motion(path, fmt="gmr_pkl", fps=fps, quat_order=quat_order)
    return read.frames, read.source.fps


def read_beyondmimic_npz(path: Path | str, root_body: int | str | None = None,
                         joint_names: Sequence[str] | None = None, *,
                         fps: float | None = None,
                         quat_order: str | None = None) -> tuple[np.ndarray, float]:
    """BeyondMimic-style motion npz → ``(frames (T, 36) wxyz SDK order, fps)``, checked."""
    read = read_motion(path, fmt="beyondmimic_npz", fps=fps, quat_order=quat_order,
                       root_body=root_body, joint_names=joint_names)
    return read.frames, read.source.fps


READERS = {"lafan_csv": read_lafan_csv, "gmr_pkl": read_gmr_pickle,
           "beyondmimic_npz": read_beyondmimic_npz}


def read_motion_frames(path: Path | str, *, fmt: str | None = None, fps: float | None = None,
                       quat_order: str | None = None,
                       robot: RobotConfig | None = None) -> np.ndarray:
    """Frames ``(T, 36)`` float64 at 50 fps (world frame, wxyz, SDK order, not anchored)
    from any file :func:`read_motion` reads: what ``rbfm-sdk run --reference`` tracks."""
    read = read_motion(path, fmt=fmt, fps=fps, quat_order=quat_order, robot=robot)
    return resample(read.frames, read.source.fps)
