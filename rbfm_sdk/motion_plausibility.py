"""Is a decoded motion a plausible G1 motion? The checks every reader of motion runs.

A reader (:mod:`rbfm_sdk.motion_files`, the corpus reader) decodes a file into root
positions, the root quaternion *as stored* and 29 joints, then :func:`check_motion` refuses
what no G1 motion looks like, with a :class:`~rbfm_sdk.errors.MotionFileError` naming the
file, the frame, the field or joint (by name), the value, the valid range and the likely fix.
The bounds (:class:`Bounds`) are wide enough for every public retargeted motion we have
measured, and tight enough to catch the usual mistakes:

* **finite** values; root positions within ±1e4 m, the root's median height 0.05-2.5 m
  (centimetres, millimetres or a y-up file are far outside).
* **unit quaternions**: a norm within ``quat_norm_tol`` (0.1) of 1 is normalised; a zero
  quaternion or four columns that are not one is refused.
* **joint angles** within each joint's range (``firmware_configs``) plus ``joint_margin_rad``
  (0.5 rad): retargeting overshoots a limit by a few hundredths (the curator clips or rejects
  those); degrees, or another joint order read as SDK order, land far outside.
* **speeds between frames** at the file's fps: the root at most ``root_speed_max_m_s``
  (10 m/s: a human sprint), turning at most ``root_rate_max_rad_s`` (30 rad/s), each joint at
  most ``joint_speed_factor`` (2) x its motor's velocity limit. Public walks peak at 0.66 x
  the limit, so a 30 fps walk read at 120 fps (4x too fast) is refused; a file read at a
  *lower* rate than its own only plays slower, which no check can tell from a slow motion.
  A jump only in the first ``lead_trim_s`` (0.2 s) is a retargeter's initial frame (three of
  TWIST2's example pickles start with one, 1-3 m from the rest): those frames are dropped and
  said; a jump anywhere else is refused.
* **the start** (motions the robot will play, not corpus windows that start anywhere): the
  pelvis between 0.3 and 1.5 m high and tilted at most ``start_tilt_max_rad`` (30°) from
  upright — the robot starts standing.
* **quaternion order**: the order stated (by the user, else the format's convention) must
  read an upright start. Read in the other order, an upright pelvis facing +x (stored
  ``[0, 0, 0, 1]`` xyzw) is upright too, facing -x: there the start cannot tell, and the
  whole clip decides — turning reads as rolling in the wrong order, so unless the user stated
  the order, a clip that is more upright (mean tilt smaller by ``order_margin_rad``, 10°) in
  the other order is refused as ambiguous. A clip that never turns reads the same either way
  once anchored at its start heading.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

from rbfm_sdk.errors import MotionFileError

if TYPE_CHECKING:
    from rbfm_sdk.config import RobotConfig

QUAT_ORDERS = ("wxyz", "xyzw")
MAX_ABS_POS_M = 1e4  # root positions beyond this are garbage, not a motion
FPS_HINT = 'state the rate: --fps N, or {"fps": N} in a sidecar FILE.json'


@dataclass(frozen=True, kw_only=True)
class Bounds:
    """What a plausible G1 motion stays within (see the module docstring for why)."""

    joint_margin_rad: float = 0.5
    joint_speed_factor: float = 2.0  # x each joint's dq_max
    root_speed_max_m_s: float = 10.0
    root_rate_max_rad_s: float = 30.0
    start_height_m: tuple[float, float] = (0.3, 1.5)
    median_height_m: tuple[float, float] = (0.05, 2.5)  # lying .. jumping: metres, z up
    start_tilt_max_rad: float = math.radians(30.0)
    quat_norm_tol: float = 0.1
    lead_trim_s: float = 0.2
    order_margin_rad: float = math.radians(10.0)


DEFAULT_BOUNDS = Bounds()


@dataclass(frozen=True, kw_only=True)
class Decoded:
    """What a reader decoded, before any check. ``root_pos`` (T, 3) m world z up,
    ``root_quat`` (T, 4) as stored (order: :attr:`Source.quat_order`), ``q`` (T, 29) rad SDK
    order; ``keys`` name the three in messages (e.g. ``root_pos``, ``root_rot``, ``dof_pos``)."""

    name: str
    root_pos: np.ndarray
    root_quat: np.ndarray
    q: np.ndarray
    keys: tuple[str, str, str] = ("root_pos", "root_quat", "joints")


@dataclass(frozen=True, kw_only=True)
class Source:
    """The fps and quaternion order used for a file, and where each came from (for
    messages): ``--fps``, a sidecar, the file, or the format's convention. ``order_stated``:
    the user stated the order (flag or sidecar), so the ambiguity rule does not apply."""

    fps: float
    fps_from: str
    quat_order: str
    order_from: str
    order_stated: bool = False


@dataclass(frozen=True, kw_only=True)
class Checked:
    """A plausible motion: ``frames`` (T, 36) at the file's fps, root quat wxyz unit, SDK
    joint order; ``dropped``: leading frames removed (a retargeter's initial frame); their
    reason in ``notes``."""

    frames: np.ndarray
    dropped: int = 0
    notes: tuple[str, ...] = ()


def to_wxyz(quat: np.ndarray, order: str) -> np.ndarray:
    """Quaternions ``(..., 4)`` stored in ``order`` as wxyz."""
    return np.asarray(quat) if order == "wxyz" else np.roll(quat, 1, axis=-1)


def tilt_rad(quat_wxyz: np.ndarray) -> np.ndarray:
    """Angle between the body's z axis and the world's (``(..., 4)`` unit wxyz)."""
    q = np.asarray(quat_wxyz)
    up_z = 1.0 - 2.0 * (q[..., 1] ** 2 + q[..., 2] ** 2)
    return np.arccos(np.clip(up_z, -1.0, 1.0))


def check_motion(d: Decoded, src: Source, robot: RobotConfig | None = None,
                 bounds: Bounds = DEFAULT_BOUNDS, *, start: bool = True) -> Checked:
    """``d`` as checked frames, or a :class:`MotionFileError` naming what is implausible.
    ``robot``: whose joint table (default ``g1_29dof``). ``start=False`` (corpus windows):
    no start, order or leading-frame rules."""
    robot = robot or _default_robot()
    _check_values(d, robot, bounds)
    quat = d.root_quat / np.linalg.norm(d.root_quat, axis=-1, keepdims=True)
    dropped, notes = _check_speeds(d, quat, src, robot, bounds, trim=start)
    order = src.quat_order
    if start:
        _check_start(d, quat[dropped:], dropped, src, bounds)
    frames = np.concatenate([d.root_pos, to_wxyz(quat, order), d.q], axis=1)[dropped:]
    return Checked(frames=frames, dropped=dropped, notes=notes)


@functools.cache
def _default_robot() -> RobotConfig:
    from rbfm_sdk.config import load_robot_config

    return load_robot_config()


# --------------------------------------------------------------------------- values


def _first(bad: np.ndarray) -> tuple[int, int]:
    t, c = np.argwhere(bad)[0]
    return int(t), int(c)


def _check_values(d: Decoded, robot: RobotConfig, b: Bounds) -> None:
    names = robot.joint_names
    for key, arr in zip(d.keys, (d.root_pos, d.root_quat, d.q), strict=True):
        bad = ~np.isfinite(arr)
        if bad.any():
            t, c = _first(bad)
            what = (f"{key} {names[c]}" if arr is d.q else f"{key} {'xyz'[c]}"
                    if arr is d.root_pos else f"{key}[{c}]")
            raise MotionFileError(f"{d.name}: frame {t}: {what} = {arr[t, c]}: values must "
                                  f"be finite")
    bad = np.abs(d.root_pos) > MAX_ABS_POS_M
    if bad.any():
        t, c = _first(bad)
        raise MotionFileError(f"{d.name}: frame {t}: {d.keys[0]} {'xyz'[c]} = "
                              f"{d.root_pos[t, c]:.4g} m, beyond ±{MAX_ABS_POS_M:g} m (the "
                              f"file must be in metres)")
    norms = np.linalg.norm(d.root_quat, axis=-1)
    bad = np.flatnonzero(np.abs(norms - 1.0) > b.quat_norm_tol)
    if bad.size:
        t = int(bad[0])
        kind = "is a zero quaternion" if norms[t] < 1e-6 else f"has norm {norms[t]:.4g}"
        raise MotionFileError(
            f"{d.name}: {d.keys[1]} frame {t} {kind} ({np.round(d.root_quat[t], 4).tolist()})"
            f"; a root orientation is a unit quaternion (norm within {b.quat_norm_tol:g} of 1)"
            f": these four columns are not one, or the file is corrupt")
    lo = robot.q_min - b.joint_margin_rad
    hi = robot.q_max + b.joint_margin_rad
    bad = (d.q < lo) | (d.q > hi)
    if bad.any():
        t, j = _first(bad)
        raise MotionFileError(
            f"{d.name}: frame {t}: {names[j]} = {d.q[t, j]:.4g} rad, outside its range "
            f"[{robot.q_min[j]:.4g}, {robot.q_max[j]:.4g}] rad + {b.joint_margin_rad:g} rad "
            f"margin ({d.keys[2]}: radians, SDK order; degrees or another joint order look "
            f"like this)")
    z_med = float(np.median(d.root_pos[:, 2]))
    if not b.median_height_m[0] <= z_med <= b.median_height_m[1]:
        raise MotionFileError(
            f"{d.name}: {d.keys[0]} z: the root's median height is {z_med:.4g} m, expected "
            f"{b.median_height_m[0]:g}-{b.median_height_m[1]:g} m for a G1 pelvis (metres, z "
            f"up, the root at the pelvis: centimetres or a y-up file look like this)")


# --------------------------------------------------------------------------- speeds


def _check_speeds(d: Decoded, quat: np.ndarray, src: Source, robot: RobotConfig, b: Bounds,
                  *, trim: bool) -> tuple[int, tuple[str, ...]]:
    """Leading frames to drop and why; refuses a jump anywhere else."""
    if len(d.q) < 2:
        return 0, ()
    fps = src.fps
    step_m = np.linalg.norm(np.diff(d.root_pos, axis=0), axis=-1)
    dot = np.abs(np.sum(quat[1:] * quat[:-1], axis=-1))
    turn_rad = 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
    dq_max = b.joint_speed_factor * robot.dq_max
    ratio = np.abs(np.diff(d.q, axis=0)) * fps / dq_max
    bad = ((step_m * fps > b.root_speed_max_m_s) | (turn_rad * fps > b.root_rate_max_rad_s)
           | (ratio.max(axis=-1) > 1.0))
    steps = np.flatnonzero(bad)
    if not steps.size:
        return 0, ()
    lead = max(1, int(round(b.lead_trim_s * fps)))
    if trim and steps[-1] < lead and len(d.q) - steps[-1] - 1 >= 2:
        k = int(steps[-1]) + 1
        return k, (f"{d.name}: dropped the first {k} frame(s): "
                   f"{_jump(d, int(steps[0]), step_m, turn_rad, ratio, src, robot, b)} "
                   f"(a retargeter's initial frame)",)
    k = int(steps[steps >= lead][0]) if trim and np.any(steps >= lead) else int(steps[0])
    more = len(steps) - 1
    raise MotionFileError(f"{d.name}: {_jump(d, k, step_m, turn_rad, ratio, src, robot, b)}"
                          f"{f' ({more} more such steps)' if more else ''}: a glitch in the "
                          f"data, or the wrong fps — {FPS_HINT}")


def _jump(d: Decoded, k: int, step_m: np.ndarray, turn_rad: np.ndarray, ratio: np.ndarray,
          src: Source, robot: RobotConfig, b: Bounds) -> str:
    fps, at = src.fps, f"at {src.fps:g} fps ({src.fps_from})"
    head = f"frame {k} -> {k + 1}:"
    if step_m[k] * fps > b.root_speed_max_m_s:
        return (f"{head} the root moves {step_m[k]:.4g} m ({step_m[k] * fps:.4g} m/s {at}; "
                f"at most {b.root_speed_max_m_s:g} m/s)")
    if turn_rad[k] * fps > b.root_rate_max_rad_s:
        return (f"{head} the root turns {math.degrees(turn_rad[k]):.0f}° "
                f"({turn_rad[k] * fps:.4g} rad/s {at}; at most {b.root_rate_max_rad_s:g} rad/s)")
    j = int(np.argmax(ratio[k]))
    dq = abs(d.q[k + 1, j] - d.q[k, j])
    return (f"{head} {robot.joint_names[j]} moves {dq:.4g} rad ({dq * fps:.4g} rad/s {at}; at "
            f"most {b.joint_speed_factor:g} x its {robot.dq_max[j]:g} rad/s limit)")


# --------------------------------------------------------------------------- the start


def _check_start(d: Decoded, quat: np.ndarray, t0: int, src: Source, b: Bounds) -> None:
    z0 = float(d.root_pos[t0, 2])
    lo, hi = b.start_height_m
    if not lo <= z0 <= hi:
        raise MotionFileError(
            f"{d.name}: frame {t0}: root height {d.keys[0]}[2] = {z0:.4g} m; a motion starts "
            f"standing, the pelvis {lo:g}-{hi:g} m high (metres, z up, the root at the "
            f"pelvis: centimetres or a y-up file look like this)")
    order = src.quat_order
    other = QUAT_ORDERS[1 - QUAT_ORDERS.index(order)]
    tilt_s, tilt_o = tilt_rad(to_wxyz(quat, order)), tilt_rad(to_wxyz(quat, other))
    limit = b.start_tilt_max_rad
    as_read = (f"read as {order} ({src.order_from}) the pelvis is tilted "
               f"{math.degrees(tilt_s[0]):.0f}° from upright at frame {t0}")
    state = f'state it: --quat-order {other}, or {{"quat_order": "{other}"}} in a sidecar FILE.json'
    if tilt_s[0] > limit:
        if tilt_o[0] <= limit:
            raise MotionFileError(f"{d.name}: {as_read}, {math.degrees(tilt_o[0]):.0f}° read "
                                  f"as {other}: the quaternions look {other} — {state}")
        raise MotionFileError(
            f"{d.name}: {as_read} ({math.degrees(tilt_o[0]):.0f}° read as {other}); a motion "
            f"starts standing (at most {math.degrees(limit):.0f}°): trim it to start upright, "
            f"and check that z is up")
    if src.order_stated or tilt_o[0] > limit:
        return
    mean_s, mean_o = float(tilt_s.mean()), float(tilt_o.mean())
    if mean_o + b.order_margin_rad < mean_s:
        raise MotionFileError(
            f"{d.name}: quaternion order ambiguous: frame {t0} is upright read either way, "
            f"but over the clip the pelvis is tilted {math.degrees(mean_s):.0f}° on average "
            f"read as {order} ({src.order_from}) against {math.degrees(mean_o):.0f}° as "
            f"{other}: the quaternions look {other} — {state} (or {order}, if it is)")
