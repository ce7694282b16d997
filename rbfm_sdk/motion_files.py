"""Readers for the public G1 motion formats users already have (→ 50 fps 36-dim frames).

Beside the robot model, not in training: ``rbfm-sdk run --reference`` tracks these files on
a deployed robot without the training package. Labelled corpus motions from them:
:func:`rbfm_sdk.training.importers.import_motion`.

* Unitree LAFAN1 retargeting CSV: 36 columns, no header, 30 fps,
  ``[root pos xyz, root quat **xyzw**, 29 joints SDK order]``.
* GMR pickle: ``{"fps", "root_pos" (T, 3), "root_rot" (T, 4) **xyzw**, "dof_pos" (T, 29)}``,
  joints in SDK order. Read with a restricted unpickler (:class:`SafeUnpickler`): numpy
  arrays, numpy scalars and builtin containers only; any other global (``os.system``, a
  class with a ``__reduce__``) is refused before it is called, so a pickle cannot run code.
* BeyondMimic-style npz (``np.load(allow_pickle=False)``: object arrays are refused):
  ``fps`` and ``joint_pos`` either ``(T, 29)`` — joints, **Isaac Lab order** unless
  ``joint_names`` says otherwise, root pose from ``body_pos_w`` / ``body_quat_w`` (wxyz) of
  the pelvis (``body_names``' ``pelvis``, else body 0) — or ``(T, 36)`` — root pos, root
  quat **wxyz**, 29 joints (a MuJoCo ``qpos``: SDK order unless ``joint_names`` says
  otherwise). With ``joint_names`` (29 names), joints are put in the robot's order by name.

Everything is resampled to :data:`rbfm_sdk.motion.FPS` (lerp positions and joints, slerp
the root quaternion) and, by default, re-anchored so the first frame stands at the world
origin facing +x (the SDK's world convention). Any malformed file — wrong keys, shapes or
dtypes, object arrays, NaN, absurd values, a hostile pickle — raises
:class:`MotionImportError` naming the file, the key, the shape found and the shapes
accepted.
"""

from __future__ import annotations

import functools
import importlib
import math
import pickle
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.errors import RbfmError
from rbfm_sdk.motion import FPS, FRAME_DIM

N_JOINTS = 29
FPS_RANGE = (1.0, 1000.0)
MAX_ABS_POS_M = 1e4  # root positions beyond this are garbage, not a motion
MAX_ABS_Q_RAD = 1e3
ROOT_BODY = "pelvis"

# Isaac Lab (breadth-first) index -> SDK index, unitree_rl_lab deploy.yaml `joint_ids_map`.
ISAAC_TO_SDK = (0, 6, 12, 1, 7, 13, 2, 8, 14, 3, 9, 15, 22, 4, 10, 16, 23, 5, 11, 17, 24,
                18, 25, 19, 26, 20, 27, 21, 28)


class MotionImportError(RbfmError, ValueError):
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


def _assemble(path: Path, root_pos: np.ndarray, root_quat_wxyz: np.ndarray,
              q_sdk: np.ndarray, keys: tuple[str, str, str] = ("root_pos", "root_quat",
                                                                "joints")) -> np.ndarray:
    for key, arr, width in zip(keys, (root_pos, root_quat_wxyz, q_sdk), (3, 4, N_JOINTS),
                               strict=True):
        if arr.ndim != 2 or arr.shape[1] != width or arr.shape[0] < 1:
            raise MotionImportError(
                f"{path.name}: {key} has shape {arr.shape}, expected (T >= 1, {width})")
    if not root_pos.shape[0] == root_quat_wxyz.shape[0] == q_sdk.shape[0]:
        raise MotionImportError(f"{path.name}: {', '.join(keys)} differ in length "
                                f"({root_pos.shape[0]}, {root_quat_wxyz.shape[0]}, "
                                f"{q_sdk.shape[0]})")
    for key, arr, limit, unit in ((keys[0], root_pos, MAX_ABS_POS_M, "m"),
                                  (keys[1], root_quat_wxyz, 1e3, ""),
                                  (keys[2], q_sdk, MAX_ABS_Q_RAD, "rad")):
        if not np.all(np.isfinite(arr)):
            raise MotionImportError(f"{path.name}: {key} contains NaN or inf")
        if np.any(np.abs(arr) > limit):
            raise MotionImportError(f"{path.name}: {key} has values beyond ±{limit:g} {unit}"
                                    .rstrip())
    norms = np.linalg.norm(root_quat_wxyz, axis=1)
    if np.any(norms < 1e-6):
        raise MotionImportError(f"{path.name}: {keys[1]} frame {int(np.argmin(norms))} is a "
                                f"zero quaternion")
    frames = np.concatenate([root_pos, math3d.normalize(root_quat_wxyz), q_sdk], axis=1)
    return frames


def read_lafan_csv(path: Path | str, fps: float = 30.0) -> tuple[np.ndarray, float]:
    """Unitree LAFAN1 retargeting CSV → ``(frames (T, 36) wxyz, fps)`` (not resampled)."""
    path = Path(path)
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
                           "(root pos 3, root quat xyzw 4, 29 joints)")
    return _assemble(path, raw[:, 0:3], math3d.xyzw_to_wxyz(raw[:, 3:7]), raw[:, 7:]), fps


class SafeUnpickler(pickle.Unpickler):
    """Unpickles numpy arrays and scalars and builtin containers, nothing else.

    Plain data (dict, list, tuple, str, bytes, numbers, None, bool) needs no global; a numpy
    array needs the few reconstruction functions below. Any other global — ``os.system``,
    ``builtins.eval``, ``subprocess.Popen``, a user class with a ``__reduce__`` — raises
    :class:`pickle.UnpicklingError` *before* it is looked up, let alone called."""

    ALLOWED = frozenset({
        ("numpy._core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "scalar"),
        ("numpy._core.numeric", "_frombuffer"), ("numpy", "ndarray"), ("numpy", "dtype"),
        ("_codecs", "encode"),  # protocol <= 2 pickles carry array bytes through it
        ("collections", "OrderedDict"),
    })

    def find_class(self, module: str, name: str) -> Any:
        canonical = module.replace("numpy.core.", "numpy._core.", 1)  # numpy 1.x pickles
        if (canonical, name) not in self.ALLOWED:
            raise pickle.UnpicklingError(
                f"refused to load global {module}.{name}: only numpy arrays, numpy scalars "
                f"and builtin containers are read (a pickle can run code)")
        try:
            mod = importlib.import_module(canonical)
        except ImportError:  # numpy 1.x here: the old module name
            mod = importlib.import_module(module)
        return getattr(mod, name)


def safe_unpickle(path: Path) -> Any:
    """The pickled object of ``path`` through :class:`SafeUnpickler`; any failure is a
    :class:`MotionImportError` naming the file."""
    try:
        with path.open("rb") as f:
            return SafeUnpickler(f).load()
    except pickle.UnpicklingError as exc:
        raise MotionImportError(f"{path.name}: {exc}") from None
    except OSError as exc:
        raise MotionImportError(f"{path.name}: cannot read: {exc}") from exc
    except Exception as exc:  # noqa: BLE001 - truncated/garbled data raises anything
        raise MotionImportError(f"{path.name}: cannot unpickle: {type(exc).__name__}: "
                                f"{exc}") from None


def read_gmr_pickle(path: Path | str) -> tuple[np.ndarray, float]:
    """GMR retargeting pickle → ``(frames (T, 36) wxyz, fps)``, unpickled safely."""
    path = Path(path)
    raw = safe_unpickle(path)
    if not isinstance(raw, dict):
        raise MotionImportError(f"{path.name}: expected a dict, got {type(raw).__name__}")
    missing = [k for k in ("fps", "root_pos", "root_rot", "dof_pos") if k not in raw]
    if missing:
        raise MotionImportError(f"{path.name}: missing keys {missing}; has "
                                f"{sorted(map(str, raw))[:20]}")
    root_rot = _float_array(path, "root_rot", raw["root_rot"])
    if root_rot.ndim != 2 or root_rot.shape[1] != 4:
        raise MotionImportError(f"{path.name}: root_rot has shape {root_rot.shape}, expected "
                                f"(T, 4) (xyzw)")
    frames = _assemble(path, _float_array(path, "root_pos", raw["root_pos"]),
                       math3d.xyzw_to_wxyz(root_rot), _float_array(path, "dof_pos",
                                                                   raw["dof_pos"]),
                       keys=("root_pos", "root_rot", "dof_pos"))
    return frames, _fps(path, "fps", raw["fps"])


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


def read_beyondmimic_npz(path: Path | str, root_body: int | str | None = None,
                         joint_names: Sequence[str] | None = None) -> tuple[np.ndarray, float]:
    """BeyondMimic-style motion npz → ``(frames (T, 36) wxyz SDK order, fps)``.

    ``root_body``: index or name of the root body in ``body_pos_w`` (default: ``pelvis`` by
    ``body_names``, else 0). ``joint_names``: the robot's joints in SDK order (default: the
    ``g1_29dof`` robot config), used when the file names its joints."""
    path = Path(path)
    raw = _load_npz(path)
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
    return _assemble(path, root_pos, root_quat, q, keys=keys), fps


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


READERS = {"lafan_csv": read_lafan_csv, "gmr_pkl": read_gmr_pickle,
           "beyondmimic_npz": read_beyondmimic_npz}
SUFFIXES = {".csv": "lafan_csv", ".pkl": "gmr_pkl", ".pickle": "gmr_pkl",
            ".npz": "beyondmimic_npz"}


def read_motion_frames(path: Path | str, *, fmt: str | None = None) -> np.ndarray:
    """Frames ``(T, 36)`` float64 at 50 fps (world frame, wxyz, SDK order, not anchored)
    from any file the importers read, or a corpus ``.npz`` holding ``frames`` (already
    50 fps): what ``rbfm-sdk run --reference`` tracks. Errors: :class:`MotionImportError`."""
    path = Path(path)
    fmt = fmt or SUFFIXES.get(path.suffix.lower())
    if fmt == "beyondmimic_npz":
        raw = _load_npz(path)
        if "frames" in raw:  # the corpus format
            frames = _float_array(path, "frames", raw["frames"])
            if frames.ndim != 2 or frames.shape[1] != FRAME_DIM or len(frames) < 2:
                raise MotionImportError(f"{path.name}: frames shape {frames.shape}, expected "
                                        f"(T >= 2, {FRAME_DIM})")
            return frames
        if "joint_pos" not in raw:
            raise MotionImportError(
                f"{path.name}: no 'frames' array; has {', '.join(sorted(raw)) or 'nothing'} "
                f"(expected 'frames' (T, {FRAME_DIM}), the corpus format, or a BeyondMimic "
                f"motion: 'fps' and 'joint_pos')")
    if fmt not in READERS:
        raise MotionImportError(f"{path.name}: unknown format {fmt!r}; known: "
                                f"{sorted(READERS)} (suffixes {', '.join(SUFFIXES)})")
    frames, fps = READERS[fmt](path)
    return resample(frames, fps)
