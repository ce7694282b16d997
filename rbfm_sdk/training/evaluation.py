"""Planner evaluation on a corpus's test split (paper Table "evaluation of motion planners"
plus the closed-loop-relevant kinematics of PRIOR_ART §3).

* **Text adherence** with the retrieval evaluator (:mod:`.evaluator`): R@1 / R@3 (pool of
  16: the true text and 15 texts of other actions), MM-Dist, FID between the embeddings of
  generated and real test chunks. The same numbers on the real chunks are the GT row.
* **Kinematics** of each generated chunk (with its prefix, on the emulator's model): foot
  skating (share of on-floor foot frames sliding > 0.2 m/s), worst ground penetration, joint
  jerk ``|Δ³q|·fps³`` (rad/s³), the boundary jump (prefix's last frame → first generated
  frame: joints rad, root m) and the target distance of reach windows.
* **Rollout stability**: from perturbed test prefixes, the planner runs on its own output
  for ``seconds`` (replanning when ``N_BUF`` frames remain, as the runtime does); a rollout
  survives if every frame is finite, pelvis height in [0.45, 1.0] m, tilt < 0.6 rad and
  joints within limits + 0.1 rad. Reports survival, time to failure, skating and jerk.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.interfaces import Planner
from rbfm_sdk.motion import FPS, N_BUF
from rbfm_sdk.training import evaluator as E
from rbfm_sdk.training.corpus import Corpus
from rbfm_sdk.training.curation import Curator, foot_skating
from rbfm_sdk.training.windows import WindowBatch, WindowSampler

Lookup = Callable[[list[str]], np.ndarray]


@dataclass(frozen=True, kw_only=True)
class EvalConfig:
    n_windows: int = 192
    n_rollouts: int = 8
    rollout_s: float = 30.0
    perturb_joint_rad: float = 0.05
    perturb_height_m: float = 0.01
    seed: int = 0


def generate(planner: Planner, batch: WindowBatch, lookup: Lookup, seed: int = 0) -> np.ndarray:
    """One chunk per window: ``(B, C, 36)`` from the GT prefix, text and target."""
    emb = lookup([t[0] for t in batch.texts])
    out = [planner.plan(batch.prefix[i], emb[i],
                        batch.target[i, 0] if batch.has_target[i, 0] else None, seed=seed + i)
           for i in range(batch.size)]
    return np.stack(out).astype(np.float32)


def kinematics(curator: Curator, prefix: np.ndarray, chunks: np.ndarray,
               robot: RobotConfig) -> dict[str, float]:
    """Foot skating, penetration, jerk and boundary jumps of chunks after their prefixes."""
    skate, pen = [], []
    for p, c in zip(prefix, chunks, strict=True):
        geo = curator._geometry(np.concatenate([p[-5:], c]).astype(np.float64))
        skate.append(foot_skating(geo["sole_z"][4:], geo["sole_xy"][4:], 0.005, 0.2))
        pen.append(geo["penetration"][5:].max())
    seq = np.concatenate([prefix[:, -3:], chunks], axis=1)
    jerk = np.abs(np.diff(seq[..., 7:], n=3, axis=1)) * FPS**3
    step = np.abs(np.diff(chunks[..., 7:], axis=1)).mean()
    jump_q = np.abs(chunks[:, 0, 7:] - prefix[:, -1, 7:]).mean()
    jump_root = np.linalg.norm(chunks[:, 0, :3] - prefix[:, -1, :3], axis=-1).mean()
    within = (chunks[..., 7:] >= robot.q_min - 1e-3) & (chunks[..., 7:] <= robot.q_max + 1e-3)
    return {"foot_skating": float(np.mean(skate)), "penetration_m": float(np.mean(pen)),
            "jerk_rad_s3": float(jerk.mean()), "boundary_jump_rad": float(jump_q),
            "boundary_jump_over_step": float(jump_q / max(step, 1e-9)),
            "boundary_jump_root_m": float(jump_root),
            "joints_in_limits": float(within.mean())}


def target_error(kin: Any, chunks: np.ndarray, batch: WindowBatch) -> float | None:
    """Mean distance of the nearer hand at the chunk's end to the target (reach windows)."""
    rows = np.flatnonzero(batch.has_target[:, 0])
    if rows.size == 0:
        return None
    errs = []
    for i in rows:
        kin.set_frame(chunks[i, -1].astype(np.float64))
        tgt = batch.target[i, 0]
        errs.append(min(np.linalg.norm(kin.hand_pos(s) - tgt) for s in (0, 1)))
    return float(np.mean(errs))


def text_metrics(ev: E.RetrievalEvaluator, chunks: np.ndarray, text_emb: np.ndarray,
                 actions: list[str], real_emb: np.ndarray | None = None) -> dict[str, float]:
    zm, zt = ev.embed_motion(chunks), ev.embed_text(text_emb)
    out = E.r_precision(zm, zt, actions)
    out["MM-Dist"] = E.mm_dist(zm, zt)
    if real_emb is not None:
        out["FID"] = E.fid(real_emb, zm)
    return out


def _valid(frames: np.ndarray, robot: RobotConfig) -> np.ndarray:
    finite = np.all(np.isfinite(frames), axis=-1)
    z_ok = (frames[:, 2] > 0.45) & (frames[:, 2] < 1.0)
    tilt_ok = math3d.tilt(math3d.normalize(frames[:, 3:7])) < 0.6
    q = frames[:, 7:]
    lim = np.all((q >= robot.q_min - 0.1) & (q <= robot.q_max + 0.1), axis=-1)
    return finite & z_ok & tilt_ok & lim


def rollout(planner: Planner, prefix_h: np.ndarray, text_emb: np.ndarray | None,
            target_h: np.ndarray | None, n_frames: int, seed: int) -> np.ndarray:
    """Open-loop AR rollout ``(P + n_frames, 36)``: replan on the last ``P`` frames whenever
    ``N_BUF`` frames of the current chunk remain (the runtime's schedule, no ensembling)."""
    p = planner.prefix_len
    stream = np.array(prefix_h, dtype=np.float64)
    target_w = None if target_h is None else np.asarray(target_h, np.float64)
    k = 0
    while stream.shape[0] < p + n_frames:
        origin, yaw = math3d.heading_frame(stream[-1, :3], stream[-1, 3:7])
        local = math3d.frames_to_heading(stream[-p:], origin, yaw)
        tgt = None if target_w is None else math3d.point_to_heading(target_w, origin, yaw)
        chunk = planner.plan(local.astype(np.float32), text_emb,
                             None if tgt is None else tgt.astype(np.float32), seed=seed + k)
        world = math3d.frames_from_heading(chunk, origin, yaw)
        stream = np.concatenate([stream, world[:planner.chunk_len - N_BUF]])
        k += 1
    return stream[:p + n_frames]


def rollout_metrics(planner: Planner, batch: WindowBatch, lookup: Lookup, robot: RobotConfig,
                    curator: Curator, cfg: EvalConfig) -> dict[str, float]:
    rng = np.random.default_rng(cfg.seed + 99)
    n = min(cfg.n_rollouts, batch.size)
    emb = lookup([t[0] for t in batch.texts[:n]])
    n_frames = int(cfg.rollout_s * FPS)
    survived, t_fail, skate, jerk = [], [], [], []
    for i in range(n):
        pre = np.array(batch.prefix[i], np.float64)
        pre[:, 7:] += rng.normal(0.0, cfg.perturb_joint_rad, size=(1, 29))
        pre[:, 2] += rng.normal(0.0, cfg.perturb_height_m)
        tgt = batch.target[i, 0] if batch.has_target[i, 0] else None
        s = rollout(planner, pre, emb[i], tgt, n_frames, seed=cfg.seed + 1000 * i)
        ok = _valid(s[planner.prefix_len:], robot)
        bad = np.flatnonzero(~ok)
        survived.append(bad.size == 0)
        t_fail.append((bad[0] if bad.size else n_frames) / FPS)
        geo = curator._geometry(s[planner.prefix_len:])
        skate.append(foot_skating(geo["sole_z"], geo["sole_xy"], 0.005, 0.2))
        jerk.append(float(np.mean(np.abs(np.diff(s[:, 7:], n=3, axis=0))) * FPS**3))
    return {"rollouts": n, "rollout_s": cfg.rollout_s, "survival": float(np.mean(survived)),
            "mean_time_to_failure_s": float(np.mean(t_fail)),
            "rollout_foot_skating": float(np.mean(skate)),
            "rollout_jerk_rad_s3": float(np.mean(jerk))}


def evaluate_planner(planner: Planner, corpus: Corpus, ev: E.RetrievalEvaluator,
                     lookup: Lookup, robot: RobotConfig, cfg: EvalConfig | None = None
                     ) -> dict[str, Any]:
    """All metrics for ``planner`` and, as the reference row, for the real test chunks."""
    from rbfm_sdk.training.ik import G1Kinematics

    cfg = cfg or EvalConfig()
    split = "test" if len(corpus.indices("test")) else None
    sampler = WindowSampler(corpus, split, prefix_len=planner.prefix_len,
                            chunk_len=planner.chunk_len)
    batch = sampler.sample(cfg.n_windows, np.random.default_rng(cfg.seed))
    curator, kin = Curator(robot), G1Kinematics(robot)
    emb = lookup([t[0] for t in batch.texts])
    actions = [a[0] for a in batch.actions]
    real = batch.future
    real_z = ev.embed_motion(real)
    gen = generate(planner, batch, lookup, seed=cfg.seed)
    rows = {}
    for name, chunks in (("real", real), ("planner", gen)):
        row = text_metrics(ev, chunks, emb, actions, real_emb=real_z)
        row.update(kinematics(curator, batch.prefix, chunks, robot))
        row["target_error_m"] = target_error(kin, chunks, batch)
        rows[name] = row
    rows["planner"].update(rollout_metrics(planner, batch, lookup, robot, curator, cfg))
    return {"split": split or "all", "windows": batch.size, "rows": rows}


def render_rollouts(planner: Planner, corpus: Corpus, lookup: Lookup, robot: RobotConfig,
                    out_png: str, seconds: float = 8.0, n: int = 6, seed: int = 0) -> str:
    """Roll the planner out from test prefixes of ``n`` different actions and render them."""
    from rbfm_sdk.training.render import render_rows

    split = "test" if len(corpus.indices("test")) else None
    sampler = WindowSampler(corpus, split, prefix_len=planner.prefix_len,
                            chunk_len=planner.chunk_len)
    batch = sampler.sample(256, np.random.default_rng(seed + 5))
    picked: dict[str, int] = {}
    for i, a in enumerate(batch.actions):
        picked.setdefault(a[0], i)
    rows = list(picked.values())[:n]
    emb = lookup([batch.texts[i][0] for i in rows])
    motions, labels, targets = [], [], []
    for k, i in enumerate(rows):
        tgt = batch.target[i, 0] if batch.has_target[i, 0] else None
        motions.append(rollout(planner, batch.prefix[i], emb[k], tgt, int(seconds * FPS),
                               seed=seed + k))
        labels.append(batch.texts[i][0])
        targets.append(tgt)
    return str(render_rows(robot, motions, labels, out_png, target_w=targets))
