"""Physical curation of motions in the emulator's model (paper §3.1 "High-Quality Data
Curation": eliminate dynamically invalid motions before training).

Per motion, on the project's G1 MJCF (:func:`rbfm_sdk.g1_model.build_model`):

* **repairs**: a constant height offset (the stance soles float or sink: shift the root so
  they touch the floor) and small joint-limit excursions (< ``clip_tol_rad``: clipped);
* **rejections**, one reason per motion, checked in this order: ``joint_limit``,
  ``velocity_limit``, ``ground_penetration`` (any geom deeper than ``penetration_m``),
  ``self_collision`` (robot geoms interpenetrating deeper than ``self_collision_m``),
  ``foot_skating`` (a sole on the floor sliding faster than ``skate_speed_m_s`` in more than
  ``skate_frac`` of the contact frames), ``unbalanced`` (inverse dynamics: the ground
  reaction needed has its ZMP outside the support polygon + margin, pulls, or exceeds the
  friction cone, in more than ``balance_frac`` of the frames), ``torque_limit`` (joint
  torques of the inverse dynamics with that ground reaction above ``tau_max``).

Velocities and accelerations come from central differences at 50 fps.
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.dynamics import ReferenceDynamics
from rbfm_sdk.motion import FPS
from rbfm_sdk.training.corpus import Motion

FLOOR_GEOM = "floor"
REASONS = ("joint_limit", "velocity_limit", "ground_penetration", "self_collision",
           "foot_skating", "unbalanced", "torque_limit")


@dataclass(frozen=True, kw_only=True)
class CurationConfig:
    clip_tol_rad: float = 0.05
    penetration_m: float = 0.01
    self_collision_m: float = 0.01
    contact_height_m: float = 0.005  # sole sphere bottom below this: on the floor
    skate_speed_m_s: float = 0.2
    skate_frac: float = 0.05
    zmp_margin_m: float = 0.03
    friction: float = 1.0
    balance_frac: float = 0.05
    torque_factor: float = 1.0  # tolerance on tau_max


@dataclass(frozen=True, kw_only=True)
class CurationResult:
    motion: Motion | None  # the (repaired) motion, or None when rejected
    reason: str | None
    repairs: tuple[str, ...]
    stats: dict[str, float] = field(default_factory=dict)


class Curator:
    """Checks and repairs motions; keeps one MjModel/MjData."""

    def __init__(self, robot: RobotConfig, config: CurationConfig | None = None) -> None:
        import mujoco

        self._mj = mujoco
        self.robot = robot
        self.cfg = config or CurationConfig()
        self.dynamics = ReferenceDynamics(robot, contact_height_m=self.cfg.contact_height_m)
        self.model, self.data = self.dynamics.model, self.dynamics.data
        self._floor = self.model.geom(FLOOR_GEOM).id
        self._soles = self.dynamics.soles
        self._sole_r = float(self.model.geom_size[self._soles[0, 0], 0])

    # ------------------------------------------------------------------ public

    def curate(self, motion: Motion) -> CurationResult:
        frames = np.array(motion.frames, dtype=np.float64)
        repairs: list[str] = []
        q = frames[:, 7:]
        lo, hi = self.robot.q_min, self.robot.q_max
        excess = np.maximum(lo - q, q - hi).max()
        if excess > self.cfg.clip_tol_rad:
            return CurationResult(motion=None, reason="joint_limit", repairs=(),
                                  stats={"joint_excess_rad": float(excess)})
        if excess > 0:
            frames[:, 7:] = np.clip(q, lo, hi)
            repairs.append("joint_clip")
        dq = np.abs(np.diff(frames[:, 7:], axis=0)) * FPS
        if np.any(dq > self.robot.dq_max):
            return CurationResult(motion=None, reason="velocity_limit", repairs=tuple(repairs))
        geo = self._geometry(frames)
        shift = float(geo["lowest"].min())  # the lowest sole of the motion on the floor
        if abs(shift) > 0.002:
            frames[:, 2] -= shift
            geo = self._geometry(frames)
            repairs.append("height_offset")
        stats = {"max_penetration_m": float(geo["penetration"].max()),
                 "max_self_collision_m": float(geo["self"].max())}
        reason = None
        if stats["max_penetration_m"] > self.cfg.penetration_m:
            reason = "ground_penetration"
        elif stats["max_self_collision_m"] > self.cfg.self_collision_m:
            reason = "self_collision"
        else:
            skate = foot_skating(geo["sole_z"], geo["sole_xy"], self.cfg.contact_height_m,
                                 self.cfg.skate_speed_m_s)
            stats["skate_frac"] = skate
            if skate > self.cfg.skate_frac:
                reason = "foot_skating"
            else:
                dyn = self._dynamics(frames, geo["sole_z"] < self.cfg.contact_height_m)
                stats.update(dyn)
                if dyn["unbalanced_frac"] > self.cfg.balance_frac:
                    reason = "unbalanced"
                elif dyn["torque_ratio"] > self.cfg.torque_factor:
                    reason = "torque_limit"
        kept = None if reason else replace(motion, frames=frames.astype(np.float32))
        return CurationResult(motion=kept, reason=reason, repairs=tuple(repairs), stats=stats)

    # ------------------------------------------------------------------ geometry

    def _geometry(self, frames: np.ndarray) -> dict[str, np.ndarray]:
        """Per frame: sole sphere bottoms ``(T, 2, 4)`` and xy, penetrations."""
        mj, m, d = self._mj, self.model, self.data
        t_n = frames.shape[0]
        sole_z = np.zeros((t_n, 2, 4))
        sole_xy = np.zeros((t_n, 2, 4, 2))
        pen = np.zeros(t_n)
        self_pen = np.zeros(t_n)
        for i in range(t_n):
            d.qpos[:] = frames[i]
            mj.mj_fwdPosition(m, d)
            pos = d.geom_xpos[self._soles]
            sole_z[i] = pos[..., 2] - self._sole_r
            sole_xy[i] = pos[..., :2]
            for c in d.contact[:d.ncon]:
                depth = -float(c.dist)
                if c.geom1 == self._floor or c.geom2 == self._floor:
                    pen[i] = max(pen[i], depth)
                else:
                    self_pen[i] = max(self_pen[i], depth)
        lowest = sole_z.min(axis=(1, 2))
        return {"sole_z": sole_z, "sole_xy": sole_xy, "penetration": pen, "self": self_pen,
                "lowest": lowest}

    # ------------------------------------------------------------------ dynamics

    def _dynamics(self, frames: np.ndarray, on_floor: np.ndarray) -> dict[str, float]:
        zmp, ok, tau_ratio = self.ground_reaction(frames, on_floor.any(axis=-1))
        inner = slice(2, max(3, frames.shape[0] - 2))
        return {"unbalanced_frac": float(1.0 - ok[inner].mean()),
                "torque_ratio": float(tau_ratio[inner].max())}

    def ground_reaction(self, frames: np.ndarray, feet_on_floor: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Inverse dynamics with the ground reaction spread over the feet on the floor.

        ``feet_on_floor`` ``(T, 2)`` bool. Returns the ZMP ``(T, 2)`` (world xy), whether the
        reaction is feasible ``(T,)`` (pushes, inside the friction cone, ZMP in the support
        polygon + margin) and the worst ``|tau| / tau_max`` over the joints ``(T,)``.
        """
        mj, m, d = self._mj, self.model, self.data
        t_n = frames.shape[0]
        qvel = np.zeros((t_n, m.nv))
        for i in range(1, t_n - 1):
            mj.mj_differentiatePos(m, qvel[i], 2.0 / FPS, frames[i - 1], frames[i + 1])
        qvel[0], qvel[-1] = qvel[min(1, t_n - 1)], qvel[max(t_n - 2, 0)]
        qacc = np.zeros_like(qvel)
        qacc[1:-1] = (qvel[2:] - qvel[:-2]) * FPS / 2.0
        tau_max = np.asarray(self.robot.tau_max)
        zmp = np.zeros((t_n, 2))
        ok = np.zeros(t_n, dtype=bool)
        ratio = np.zeros(t_n)
        for i in range(t_n):
            d.qpos[:] = frames[i]
            self.dynamics.inverse(qvel[i], qacc[i])
            feet = [s for s in (0, 1) if feet_on_floor[i, s]]
            if not feet:
                continue
            tau, zmp[i], ok[i] = self._split(feet)
            ratio[i] = float(np.max(np.abs(tau) / tau_max))
        return zmp, ok, ratio

    def _split(self, feet: list[int]) -> tuple[np.ndarray, np.ndarray, bool]:
        """Torques, ZMP and feasibility of the ground reaction for ``data.qfrc_inverse``."""
        r = self.dynamics.reaction(tuple(feet))
        force = r.wrenches[:, :3].sum(axis=0)
        moment = (r.wrenches[:, 3:] + np.cross(r.points_m, r.wrenches[:, :3])).sum(axis=0)
        if force[2] <= 1e-6:
            return r.tau_nm, np.zeros(2), False
        zmp = np.array([-moment[1] / force[2], moment[0] / force[2]])
        if np.linalg.norm(force[:2]) > self.cfg.friction * force[2]:
            return r.tau_nm, zmp, False
        support = self.data.geom_xpos[self._soles[feet]].reshape(-1, 3)[:, :2]
        return r.tau_nm, zmp, outside_distance(zmp, support) <= self.cfg.zmp_margin_m


def foot_skating(sole_z: np.ndarray, sole_xy: np.ndarray, contact_m: float,
                 speed_m_s: float) -> float:
    """Fraction of on-floor foot frames whose sole slides faster than ``speed_m_s``.

    ``sole_z`` ``(T, 2, 4)`` sphere bottoms, ``sole_xy`` ``(T, 2, 4, 2)``.
    """
    if sole_z.shape[0] < 2:
        return 0.0
    on = (sole_z[1:] < contact_m) & (sole_z[:-1] < contact_m)  # (T-1, 2, 4)
    speed = np.linalg.norm(np.diff(sole_xy, axis=0), axis=-1) * FPS
    foot_on = on.any(axis=-1)
    slide = np.where(on, speed, 0.0).max(axis=-1) > speed_m_s
    return float((slide & foot_on).sum() / max(1, foot_on.sum()))


def outside_distance(p: np.ndarray, pts: np.ndarray) -> float:
    """How far ``p`` (2,) lies outside the convex hull of ``pts`` (N, 2); 0 inside."""
    hull = _convex_hull(pts)
    if len(hull) < 3:
        return float(np.min(np.linalg.norm(pts - p, axis=1)))
    worst = -np.inf
    for a, b in zip(hull, np.roll(hull, -1, axis=0), strict=True):
        edge = b - a
        normal = np.array([edge[1], -edge[0]]) / (np.linalg.norm(edge) + 1e-12)
        worst = max(worst, float(normal @ (p - a)))  # > 0 outside (hull counter-clockwise)
    return max(0.0, worst)


def _convex_hull(pts: np.ndarray) -> np.ndarray:
    pts = sorted(map(tuple, np.round(pts, 9)))
    if len(pts) <= 2:
        return np.array(pts)

    def cross(o: tuple, a: tuple, b: tuple) -> float:
        return (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])

    lower: list[tuple] = []
    for p in pts:
        while len(lower) >= 2 and cross(lower[-2], lower[-1], p) <= 0:
            lower.pop()
        lower.append(p)
    upper: list[tuple] = []
    for p in reversed(pts):
        while len(upper) >= 2 and cross(upper[-2], upper[-1], p) <= 0:
            upper.pop()
        upper.append(p)
    return np.array(lower[:-1] + upper[:-1])


def curation_report(results: list[CurationResult], failed_scripts: dict[str, int] | None = None
                    ) -> dict[str, Any]:
    """Counts and hours kept / rejected per reason, repairs per kind."""
    rejected: dict[str, int] = {r: 0 for r in REASONS}
    repairs: dict[str, int] = {}
    kept_frames, kept = 0, 0
    for r in results:
        for rep in r.repairs:
            repairs[rep] = repairs.get(rep, 0) + 1
        if r.motion is None:
            rejected[r.reason or "unknown"] = rejected.get(r.reason or "unknown", 0) + 1
        else:
            kept += 1
            kept_frames += r.motion.n_frames
    return {"checked": len(results), "kept": kept, "kept_hours": kept_frames / FPS / 3600.0,
            "rejected": rejected, "repaired": repairs,
            "generation_failed": dict(failed_scripts or {})}
