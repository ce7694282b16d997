"""The synthetic demo corpus: text-labelled G1 motions from kinematic generators.

A motion is a *script* of 1–3 action segments (:mod:`.actions`) crossfaded over
``BLEND_S``. The script's velocity command drives the gait planner (:mod:`.gait`: footsteps,
swing feet, ZMP-consistent CoM); each frame the pelvis is placed so that the whole-body CoM
follows the planned CoM, the legs are solved by IK so the ankle frames sit exactly on the
planned feet, the upper body follows the action patterns, reaches are solved by hand IK,
and the root height is finally corrected from foot FK so the stance soles touch the floor.

Physical curation (:mod:`.curation`) then rejects what the emulator's model finds
infeasible. Everything is deterministic in the seed.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.motion import FPS
from rbfm_sdk.training import actions as A
from rbfm_sdk.training.corpus import Motion, Segment
from rbfm_sdk.training.curation import Curator
from rbfm_sdk.training.gait import (
    GaitParams,
    GaitPlan,
    heading_quat,
    integrate_path,
    plan_gait,
    solve_lipm,
)
from rbfm_sdk.training.ik import ANKLE_HEIGHT_M, G1Kinematics

DT_S = 1.0 / FPS
BLEND_S = 0.6
PAD_END_S = 1.0  # generated past the end and cropped (the CoM BVP pins the last frame)
SOLE_RADIUS_M = 0.005
ZMP_ITERS = 3  # multi-body corrections of the LIPM CoM (Kajita et al. 2003, §4)


class ScriptFailed(Exception):  # noqa: N818 - internal control flow, carries a curation reason
    """A script could not be realised; ``reason`` is a curation category."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason)
        self.reason = reason


@dataclass(frozen=True, kw_only=True)
class ScriptItem:
    action: str
    duration_s: float


def sample_script(rng: np.random.Generator, transition_prob: float = 0.4) -> list[ScriptItem]:
    """1 action, or 2–3 with transitions; reaches only come last."""
    def pick(allow_reach: bool) -> str:
        u = rng.random()
        if u < 0.45:
            return str(rng.choice(A.LOCOMOTION))
        if u < 0.8 or not allow_reach:
            return str(rng.choice(A.GESTURES))
        return str(rng.choice(A.REACHES))

    n = 1 if rng.random() > transition_prob else int(rng.integers(2, 4))
    items: list[ScriptItem] = []
    for k in range(n):
        a = pick(allow_reach=k == n - 1)
        while items and a == items[-1].action:
            a = pick(allow_reach=k == n - 1)
        dur = rng.uniform(4.0, 8.0) if a in A.LOCOMOTION else rng.uniform(3.0, 6.0)
        items.append(ScriptItem(action=a, duration_s=float(dur)))
    return items


def _crossfade(bounds: list[int], n: int, blend: int) -> np.ndarray:
    """Weights ``(K, n)`` summing to 1: segment k owns [bounds[k], bounds[k+1])."""
    k_n = len(bounds) - 1
    w = np.zeros((k_n, n))
    t = np.arange(n)
    for k in range(k_n):
        w[k, bounds[k]:bounds[k + 1]] = 1.0
    for k in range(1, k_n):
        u = np.clip((t - (bounds[k] - blend / 2)) / blend, 0.0, 1.0)
        s = u * u * (3 - 2 * u)
        zone = (u > 0) & (u < 1)
        w[k - 1, zone], w[k, zone] = 1 - s[zone], s[zone]
    return w


def _approach_cmd(cmd: np.ndarray, start: int, goal_xy: np.ndarray, start_xy: np.ndarray,
                  start_yaw: float) -> int:
    """In place: walk toward ``goal_xy`` from frame ``start``; returns the arrival frame."""
    xy, yaw = integrate_path(cmd[:start + 1], start_xy, start_yaw, DT_S)
    p, th = xy[-1].copy(), float(yaw[-1])
    v, w = cmd[start - 1, 0], cmd[start - 1, 2]
    for i in range(start, cmd.shape[0]):
        d = goal_xy - p
        dist = float(np.linalg.norm(d))
        err = float(math3d.wrap_angle(np.arctan2(d[1], d[0]) - th))
        if dist < 0.06:
            v_des = w_des = 0.0
        else:
            w_des = float(np.clip(2.0 * err, -0.7, 0.7)) if dist > 0.2 else 0.0
            v_des = float(np.clip(0.9 * dist, 0.0, 0.55) * max(0.0, np.cos(err)) ** 2)
        v += float(np.clip(v_des - v, -0.012, 0.012))
        w += float(np.clip(w_des - w, -0.03, 0.03))
        cmd[i] = (v, 0.0, w)
        p += DT_S * v * np.array([np.cos(th), np.sin(th)])
        th += DT_S * w
        if dist < 0.06 and abs(v) < 1e-3 and abs(w) < 1e-3:
            cmd[i + 1:] = 0.0
            return i
    raise ScriptFailed("approach_failed")


class SyntheticGenerator:
    """Turns scripts into :class:`Motion` s on the project's G1 model."""

    def __init__(self, robot: RobotConfig) -> None:
        self.robot = robot
        self.kin = G1Kinematics(robot)
        self.curator = Curator(robot)
        self.default = np.array(robot.default_q)

    def generate(self, name: str, script: list[ScriptItem], seed: int) -> Motion:
        rng = np.random.default_rng(seed)
        lib = A.library(rng)
        blend = int(BLEND_S * FPS)
        lengths = [int(it.duration_s * FPS) for it in script]
        lengths[-1] += int(PAD_END_S * FPS)
        bounds = list(np.concatenate([[0], np.cumsum(lengths)]))
        plans = [lib[it.action](self.default[A.UPPER], lengths[k] + blend, rng)
                 for k, it in enumerate(script)]
        last = plans[-1]
        n = bounds[-1]
        if last.reach_side is not None:  # room for an approach and the reach itself
            n = bounds[-1] + (int(9.0 * FPS) if last.approach else 0)
            bounds[-1] = n
            plans[-1] = lib[script[-1].action](self.default[A.UPPER], n - bounds[-2] + blend,
                                               np.random.default_rng(seed + 7))
            last = plans[-1]
        w = _crossfade(bounds, n, blend)
        cmd = np.zeros((n, 3))
        upper = np.zeros((n, 17))
        dz, pitch = np.zeros(n), np.zeros(n)
        for k, p in enumerate(plans):
            lo = bounds[k] - blend // 2
            idx = np.clip(np.arange(n) - lo, 0, p.cmd.shape[0] - 1)
            cmd += w[k, :, None] * p.cmd[idx]
            upper += w[k, :, None] * p.upper[idx]
            dz += w[k] * p.dz_m[idx]
            pitch += w[k] * p.pitch_rad[idx]
        cmd *= np.clip(np.arange(n) / 60.0, 0, 1)[:, None]  # start from rest (1.2 s ramp)
        v_max = float(np.abs(cmd[:, :2]).max())  # faster: quicker steps, lower pelvis
        gait_params = GaitParams(step_s=min(rng.uniform(0.4, 0.55), 0.6 - 0.3 * v_max),
                                 half_width_m=rng.uniform(0.11, 0.125),
                                 swing_height_m=rng.uniform(0.05, 0.09))
        h0 = rng.uniform(0.72, 0.76) - 0.04 * v_max
        reach_w, target_w = np.zeros(n), None
        if last.reach_side is not None:
            n, target_w, reach_w = self._plan_reach(cmd, bounds, blend, last, h0, rng)
            cmd, upper, dz, pitch = cmd[:n], upper[:n], dz[:n], pitch[:n]
        gait = plan_gait(cmd, np.zeros(2), 0.0, gait_params, DT_S,
                         first_foot=int(rng.integers(2)))
        pitch = pitch + 0.05 * cmd[:, 0]
        com = gait.com_xy.copy()
        for _ in range(ZMP_ITERS if gait.n_steps else 1):  # multi-body ZMP correction
            frames = self._solve(gait, com, upper, h0 + dz, pitch, reach_w, last.reach_side,
                                 target_w)
            zmp, _, _ = self.curator.ground_reaction(frames, gait.contact)
            com = com + solve_lipm(gait.zmp_xy - zmp, gait_params.com_height_m, DT_S)
        frames = self._solve(gait, com, upper, h0 + dz, pitch, reach_w, last.reach_side,
                             target_w)
        n_keep = n - int(PAD_END_S * FPS) if last.reach_side is None else n
        segs = []
        for k, p in enumerate(plans):
            s, e = bounds[k], min(bounds[k + 1], n_keep)
            tgt = tuple(float(v) for v in target_w) if (p.reach_side is not None
                                                        and target_w is not None) else None
            segs.append(Segment(start=int(s), end=int(e), action=p.action, texts=p.texts,
                                target_w=tgt))  # type: ignore[arg-type]
        return Motion(name=name, frames=frames[:n_keep].astype(np.float32),
                      segments=tuple(segs), source="synthetic")

    def _plan_reach(self, cmd: np.ndarray, bounds: list[int], blend: int, plan: A.SegmentPlan,
                    h0: float, rng: np.random.Generator) -> tuple[int, np.ndarray, np.ndarray]:
        start = bounds[-2] + blend // 2
        xy, yaw = integrate_path(cmd[:start + 1], np.zeros(2), 0.0, DT_S)
        off = np.asarray(plan.reach_offset_h)
        rot = math3d.from_yaw(float(yaw[-1]))
        target = np.concatenate([xy[-1], [h0]]) + math3d.rotate(rot, off)
        arrive = start
        if plan.approach:
            side = plan.reach_side
            stand_off = np.array([0.3, 0.12 if side == 0 else -0.12])
            d = target[:2] - xy[-1]
            th = np.arctan2(d[1], d[0])
            c, s = np.cos(th), np.sin(th)
            goal = target[:2] - np.array([c * stand_off[0] - s * stand_off[1],
                                          s * stand_off[0] + c * stand_off[1]])
            arrive = _approach_cmd(cmd, start, goal, np.zeros(2), 0.0) + int(1.0 * FPS)
        else:
            cmd[start:] = 0.0
            arrive = start + int(0.3 * FPS)
        t_reach, t_hold = int(rng.uniform(1.0, 1.6) * FPS), int(rng.uniform(0.6, 1.2) * FPS)
        t_back = int(rng.uniform(1.0, 1.4) * FPS) if rng.random() < 0.5 else 0
        n = min(cmd.shape[0], arrive + t_reach + t_hold + t_back)
        weight = np.zeros(n)
        u = np.clip((np.arange(n) - arrive) / t_reach, 0, 1)
        weight[:] = u ** 3 * (10 - 15 * u + 6 * u * u)
        if t_back:
            b = np.clip((np.arange(n) - (arrive + t_reach + t_hold)) / t_back, 0, 1)
            weight *= 1 - b ** 3 * (10 - 15 * b + 6 * b * b)
        if n - bounds[-2] < int(2.0 * FPS):
            raise ScriptFailed("approach_failed")
        return n, target, weight

    def _com_offsets(self, gait: GaitPlan, com_xy: np.ndarray, upper: np.ndarray,
                     pelvis_z: np.ndarray, quat: np.ndarray, feet: np.ndarray) -> np.ndarray:
        """Pelvis − whole-body CoM offset ``(N, 2)`` per frame, smoothed: placing the pelvis
        at ``com_xy + offset`` puts the CoM on the plan without frame-to-frame jitter."""
        q = self.default.copy()
        off = np.zeros(2)
        offsets = np.zeros((upper.shape[0], 2))
        for i in range(upper.shape[0]):
            q[12:] = upper[i]
            for _ in range(4 if i == 0 else 1):  # an integrator across frames
                root = np.array([*(com_xy[i] + off), pelvis_z[i]])
                q = self.kin.solve_legs(root, quat[i], q, feet[i], gait.foot_yaw[i]).q
                off = off + com_xy[i] - self.kin.com()[:2]
            offsets[i] = off
        return _smooth(offsets, 4.0)

    def _solve(self, gait: GaitPlan, com_xy: np.ndarray, upper: np.ndarray,
               pelvis_z: np.ndarray, pitch: np.ndarray,
               reach_w: np.ndarray, side: int | None, target: np.ndarray | None) -> np.ndarray:
        n = upper.shape[0]
        kin = self.kin
        quat = heading_quat(gait.yaw, pitch)
        feet = gait.foot_pos.copy()
        feet[..., 2] += ANKLE_HEIGHT_M
        off = self._com_offsets(gait, com_xy, upper, pelvis_z, quat, feet)
        q = self.default.copy()
        out = np.zeros((n, 36))
        hand_q: np.ndarray | None = None
        for i in range(n):
            q[12:] = upper[i]
            root = np.array([*(com_xy[i] + off[i]), pelvis_z[i]])
            res = kin.solve_legs(root, quat[i], q, feet[i], gait.foot_yaw[i])
            q = res.q
            if gait.contact[i].any() and res.err_m > 0.01:
                raise ScriptFailed("ik_error")
            frame = np.concatenate([root, quat[i], q])
            if side is not None and target is not None and reach_w[i] > 0:
                kin.set_frame(frame)
                start = kin.hand_pos(side)
                goal = (1 - reach_w[i]) * start + reach_w[i] * target
                init = frame.copy()
                if hand_q is not None:
                    cols = A.UPPER
                    init[7:][cols] = 0.5 * (init[7:][cols] + hand_q[cols])
                hr = kin.solve_hand(init, side, goal, frame[7:])
                if reach_w[i] > 0.999 and hr.err_m > 0.03:
                    raise ScriptFailed("target_unreachable")
                frame[7:], hand_q = hr.q, hr.q
            else:
                hand_q = None
            kin.set_frame(frame)
            stance = gait.contact[i]
            if stance.any():  # root height from foot FK: stance soles touch the floor
                lowest = kin.sole_points_w()[stance].reshape(-1, 3)[:, 2].min()
                frame[2] -= lowest - SOLE_RADIUS_M
            out[i] = frame
        return out


def _smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (edges held)."""
    r = int(3 * sigma)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([np.repeat(x[:1], r, 0), x, np.repeat(x[-1:], r, 0)])
    return np.stack([np.convolve(pad[:, d], k, mode="valid") for d in range(x.shape[1])], -1)


def generate_library(robot: RobotConfig, n_frames_target: int, seed: int = 0, *,
                     transition_prob: float = 0.4,
                     progress: Callable[[int, int], None] | None = None
                     ) -> tuple[list[Motion], dict[str, int]]:
    """Motions until ``n_frames_target`` frames are generated (before curation).

    Returns the motions and the count of scripts that failed per reason.
    """
    gen = SyntheticGenerator(robot)
    rng = np.random.default_rng(seed)
    motions: list[Motion] = []
    failed: dict[str, int] = {}
    total, k = 0, 0
    while total < n_frames_target:
        script = sample_script(rng, transition_prob)
        name = f"syn_{seed}_{k:05d}_" + "+".join(it.action for it in script)
        try:
            m = gen.generate(name, script, seed=int(rng.integers(2**31)))
        except ScriptFailed as exc:
            failed[exc.reason] = failed.get(exc.reason, 0) + 1
        else:
            motions.append(m)
            total += m.n_frames
        k += 1
        if progress is not None:
            progress(min(total, n_frames_target), n_frames_target)
    return motions, failed


def build_corpus(robot: RobotConfig, out_dir: str, *, hours: float, seed: int = 0,
                 transition_prob: float = 0.4,
                 progress: Callable[[str, int, int], None] | None = None) -> dict[str, object]:
    """Generate, curate and write the synthetic corpus; returns its dataset card."""
    from rbfm_sdk.training.corpus import write_corpus
    from rbfm_sdk.training.curation import curation_report

    target = int(hours * 3600 * FPS)
    curator = Curator(robot)
    motions, failed = generate_library(
        robot, target, seed, transition_prob=transition_prob,
        progress=None if progress is None else (lambda a, b: progress("generate", a, b)))
    results = []
    for k, m in enumerate(motions):
        results.append(curator.curate(m))
        if progress is not None:
            progress("curate", k + 1, len(motions))
    report = curation_report(results, failed)
    report["generated_hours"] = sum(m.n_frames for m in motions) / FPS / 3600.0
    report["seed"] = seed
    kept = [r.motion for r in results if r.motion is not None]
    return write_corpus(kept, out_dir, name=f"rbfm-synthetic-seed{seed}", curation=report)
