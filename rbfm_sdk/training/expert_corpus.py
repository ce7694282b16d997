"""A dynamically verified locomotion corpus: what the emulated G1 *did* under the RL expert.

The paper's planner corpus is dynamically verified — part of it synthesised by executing a
pretrained physics policy in simulation (§3.1, appendix; PhysHSI). Here the physics policy
is holosoma's loco expert (:mod:`rbfm_sdk.policies`), driven by scripted velocity programs
that **start and end at a standstill** (the gait starts and stops the kinematic corpus
lacked), in the project's MuJoCo emulator, with domain randomisation per clip (floor
friction, link masses, command latency) and pushes on a share of the clips. Every frame is
the measured 36-dim state at 50 Hz; a clip in which the pelvis drops to
``fall_height_m`` (:func:`rbfm_sdk.falls.is_fallen`) is discarded, never repaired.

Programs (one clip each): walk forward / backward / sideways at a drawn speed, turn in place,
walk in an arc, a speed change, and *walk to a target* (a pursuit controller feeding the
expert's command until the pelvis is within ``stop_radius_m`` of a target placed around the
robot; the target is recorded with the segment, the planner's target condition), and *walk
to a target and reach it* (the PhysHSI stream of the paper: the pursuit stops at arm's length,
``reach_stop_radius_m``, and one hand reaches the target and holds it — the expert keeps the
legs and the balance, the arm's targets come from hand IK on the measured frame, corrected
tick by tick so the palm ends on the target whatever the arm's PD sags; a clip whose palm
ends more than ``reach_tolerance_m`` away is discarded), and *follow a moving target and
reach it while walking* (``moving_fraction`` of the target clips: the target circles, or
wanders, at 0.1–0.35 m/s; a follow controller feeds the target's velocity forward and holds
the pelvis at arm's length facing it, and the hand reaches and keeps the palm on it while
the robot walks along — what the 1 m circle of ``bench_reaching`` asks, which a pursuit
that stops before it reaches never shows). Segments: ``stand`` before and after, the
action in between; a pushed clip labels the second after the push ``recover_balance``; a
moving target is labelled in :data:`FOLLOW_SEGMENT_TICKS` segments, each with the target
where it was when a chunk whose middle lies in the segment was planned (the planner's
condition at a replan is the target's position then, §3.2) — or, with ``follow_lead_s``,
where it was going then (:func:`~rbfm_sdk.runtime.replan.lead_point`: its position plus
``follow_lead_s`` times its velocity), the point the runtime asks a planner trained so with
(``PlannerConfig.target_lead_s``).

The rooms: the configuration (:mod:`~rbfm_sdk.training.expert_config`), the command
programs and controllers (:mod:`~rbfm_sdk.training.expert_control`), the reaching arm's hand
IK (:mod:`~rbfm_sdk.training.expert_reach`), the loop that runs a clip under the expert
(:mod:`~rbfm_sdk.training.expert_recorder`); here, the clips drawn and labelled, and the
corpus written.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.motion import CHUNK_LEN, FPS
from rbfm_sdk.runtime.replan import LEAD_BASELINE_S, lead_point
from rbfm_sdk.training.actions import LOCOMOTION_TEXTS, _speed_words, _texts, reach_texts
from rbfm_sdk.training.corpus import Motion, Segment, write_corpus
from rbfm_sdk.training.expert_config import ExpertCorpusConfig
from rbfm_sdk.training.expert_control import (
    RAMP_S,
    follow_command,
    hold_command,
    moving_target,
    pursuit_command,
    velocity_program,
)
from rbfm_sdk.training.expert_reach import ReachPlan
from rbfm_sdk.training.expert_recorder import DT_S, FOLLOW_PURSUE_S, ExpertRecorder

__all__ = ["DT_S", "FOLLOW_PURSUE_S", "FOLLOW_SEGMENT_TICKS", "PROGRAMS", "RAMP_S",
           "RECOVER_TEXTS", "STAND_TEXTS", "STOP_TEXTS", "TARGET_TEXTS", "ExpertCorpusConfig",
           "ExpertRecorder", "ReachPlan", "build_expert_corpus", "corpus_follow_lead_s",
           "follow_command", "hold_command", "moving_target", "pursuit_command",
           "stop_texts", "velocity_program"]

# action -> (text bases, command sampler (rng -> [vx, vy, wz]), slow, fast thresholds)
PROGRAMS: dict[str, tuple[tuple[str, ...], Callable[[np.random.Generator], np.ndarray],
                          float, float]] = {
    a: (LOCOMOTION_TEXTS[a], sample, slow, fast) for a, (sample, slow, fast) in {
        "walk_forward": (lambda r: np.array([r.uniform(0.2, 0.7), 0.0, 0.0]), 0.35, 0.55),
        "walk_backward": (lambda r: np.array([-r.uniform(0.15, 0.45), 0.0, 0.0]), 0.22, 0.33),
        "walk_left": (lambda r: np.array([0.0, r.uniform(0.15, 0.4), 0.0]), 0.2, 0.3),
        "walk_right": (lambda r: np.array([0.0, -r.uniform(0.15, 0.4), 0.0]), 0.2, 0.3),
        "turn_left": (lambda r: np.array([0.0, 0.0, r.uniform(0.4, 1.0)]), 0.55, 0.75),
        "turn_right": (lambda r: np.array([0.0, 0.0, -r.uniform(0.4, 1.0)]), 0.55, 0.75),
        "walk_arc_left": (lambda r: np.array([r.uniform(0.3, 0.6), 0.0, r.uniform(0.3, 0.6)]),
                          0.4, 0.55),
        "walk_arc_right": (lambda r: np.array([r.uniform(0.3, 0.6), 0.0,
                                               -r.uniform(0.3, 0.6)]), 0.4, 0.55),
    }.items()
}
TARGET_TEXTS = ("walk to the target", "go to the target", "approach the target",
                "walk over to the goal")
STAND_TEXTS = ("stand still", "stand idle", "stay in place", "remain standing")
RECOVER_TEXTS = ("recover balance", "catch your balance", "regain balance after a push")
STOP_TEXTS = ("stop", "stop walking", "halt", "come to a stop")


def stop_texts(seed: int, clip: int) -> tuple[str, ...]:
    """Paraphrases of the stand that ends a clip's motion — a stop, which a script such as
    ``8:stop`` asks for (without them "stop" is nearest to "step back" in the text space).
    Drawn from their own stream, so adding them changed none of the clips."""
    rng = np.random.default_rng((seed, clip))
    return _texts(STOP_TEXTS, ("",), rng, k=2) + _texts(STAND_TEXTS, ("",), rng, k=2)


FOLLOW_SEGMENT_TICKS = 10  # a moving target's label is refreshed this often (0.2 s)


def _seg(start: int, end: int, action: str, texts: tuple[str, ...],
         target: np.ndarray | None = None) -> Segment:
    return Segment(start=start, end=end, action=action, texts=texts,
                   target_w=None if target is None else (float(target[0]), float(target[1]),
                                                         float(target[2])))


def corpus_follow_lead_s(corpora: list[str] | tuple[str, ...]) -> float:
    """The ``follow_lead_s`` the expert corpora among ``corpora`` labelled their moving
    targets with (0 without any): the ``PlannerConfig.target_lead_s`` of a planner trained
    on them. Corpora with follow clips labelled with different leads are refused."""
    import json

    leads: dict[float, str] = {}
    for c in corpora:
        card = Path(c) / "card.json"
        if not card.is_file():
            continue
        cur = json.loads(card.read_text()).get("curation") or {}
        rand = cur.get("randomisation") or {}
        if cur.get("generator") == "expert" and rand.get("moving_fraction", 0.0) > 0.0:
            leads.setdefault(float(rand.get("follow_lead_s", 0.0)), str(c))
    if len(leads) > 1:
        raise ValueError("corpora label moving targets with different leads: " + ", ".join(
            f"{c} follow_lead_s={lead:g}" for lead, c in sorted(leads.items())))
    return next(iter(leads), 0.0)


def _follow_clip(rec: ExpertRecorder, i: int, rng: np.random.Generator, stand0: int,
                 stand_texts: tuple[str, ...]) -> Motion | None:
    """A follow clip: stand, then follow the moving target and reach it while walking; the
    target relabelled every :data:`FOLLOW_SEGMENT_TICKS` ticks (see the module docstring)."""
    reach = ReachPlan(side=int(rng.integers(2)), settle=int(rng.uniform(0.2, 0.4) * FPS),
                      reach=int(rng.uniform(1.0, 1.5) * FPS),
                      hold=int(rng.uniform(4.0, 12.0) * FPS))
    out = rec.record_follow(moving_target(rng), rng, pursue_from=stand0, reach=reach)
    if out is None:
        return None
    frames, targets, _ = out
    action = "reach_left" if reach.side == 0 else "reach_right"
    texts = reach_texts(reach.side, True, rng)
    before = CHUNK_LEN // 2  # a chunk's label is read at its middle frame, planned this earlier
    baseline = int(round(LEAD_BASELINE_S * FPS))
    segs = [_seg(0, stand0, "stand", stand_texts)]
    for a in range(stand0, len(frames), FOLLOW_SEGMENT_TICKS):
        b = min(a + FOLLOW_SEGMENT_TICKS, len(frames))
        k = max(0, (a + b) // 2 - before)
        label = lead_point(targets[k], targets[max(0, k - baseline)], LEAD_BASELINE_S,
                           rec.cfg.follow_lead_s)
        segs.append(_seg(a, b, action, texts, label))
    return Motion(name=f"expert_s{rec.cfg.seed}_follow_{i:05d}",
                  frames=frames.astype(np.float32), segments=tuple(segs),
                  source="expert:holosoma-loco")


def _clip(rec: ExpertRecorder, i: int, rng: np.random.Generator) -> Motion | None:
    c = rec.cfg
    stand0 = int(rng.uniform(*c.stand_s) * FPS)
    stand1 = int((rng.uniform(*c.stand_s) + 1.0) * FPS)
    hold = int(rng.uniform(*c.hold_s) * FPS)
    ramp = int(round(RAMP_S * FPS))
    stand_texts = _texts(STAND_TEXTS, ("",), rng)
    pushed = rng.uniform() < c.push_fraction
    if rng.uniform() < c.target_fraction:
        rm = np.random.default_rng((c.seed, i, 2))  # own stream, as the reaches' below
        if rm.uniform() < c.moving_fraction:
            return _follow_clip(rec, i, rm, stand0, stand_texts)
        dist, ang = rng.uniform(1.0, 3.0), rng.uniform(-np.pi, np.pi)
        target = np.array([dist * np.cos(ang), dist * np.sin(ang), rng.uniform(0.8, 1.1)])
        rr = np.random.default_rng((c.seed, i, 1))  # own stream: the other clips unchanged
        reach = None
        if rr.uniform() < c.reach_fraction:
            reach = ReachPlan(side=int(rr.integers(2)), settle=int(rr.uniform(0.2, 0.5) * FPS),
                              reach=int(rr.uniform(1.0, 1.6) * FPS),
                              hold=int(rr.uniform(1.0, 2.0) * FPS))
        out = rec.record(None, rng, target_w=target, max_ticks=int(20 * FPS),
                         pursue_from=stand0, reach=reach)
        if out is None:
            return None
        frames, sent = out
        if reach is not None:  # one segment, as the synthetic walk-and-reach: approach + reach
            action = "reach_left" if reach.side == 0 else "reach_right"
            segs = [_seg(0, stand0, "stand", stand_texts),
                    _seg(stand0, len(frames), action, reach_texts(reach.side, True, rr),
                         target)]
            return Motion(name=f"expert_s{c.seed}_reach_{i:05d}",
                          frames=frames.astype(np.float32), segments=tuple(segs),
                          source="expert:holosoma-loco")
        moving = np.flatnonzero(np.abs(sent).sum(1) > 0)
        end = int(moving[-1]) + 1 if moving.size else stand0 + 1
        segs = [_seg(0, stand0, "stand", stand_texts),
                _seg(stand0, end, "walk_to_target", _texts(TARGET_TEXTS, ("",), rng), target)]
        if end < len(frames):
            segs.append(_seg(end, len(frames), "stand", stop_texts(c.seed, i)))
        return Motion(name=f"expert_s{c.seed}_target_{i:05d}", frames=frames.astype(np.float32),
                      segments=tuple(segs), source="expert:holosoma-loco")
    action = str(rng.choice(list(PROGRAMS)))
    bases, sample, slow, fast = PROGRAMS[action]
    cmd = sample(rng)
    cmd2 = None
    if rng.uniform() < c.change_fraction and action in ("walk_forward", "walk_backward"):
        cmd2 = sample(rng)
    program = velocity_program(cmd, stand0, hold, stand1, cmd2)
    speed = float(np.hypot(cmd[0], cmd[1]) or abs(cmd[2]))
    push_tick = int(rng.integers(stand0 + ramp, stand0 + ramp + hold)) if pushed else None
    out = rec.record(program, rng, push_tick=push_tick)
    if out is None:
        return None
    frames, _ = out
    words = ("",) if cmd2 is not None else _speed_words(speed, slow, fast)
    a0, a1 = stand0, stand0 + 2 * ramp + hold
    segs = [_seg(0, a0, "stand", stand_texts), _seg(a0, a1, action, _texts(bases, words, rng)),
            _seg(a1, len(frames), "stand", stop_texts(c.seed, i))]
    if push_tick is not None:  # the second after the push: a recovery, labelled as such
        p0, p1 = push_tick, min(push_tick + FPS, a1)
        segs = [segs[0], _seg(a0, p0, action, segs[1].texts),
                _seg(p0, p1, "recover_balance", _texts(RECOVER_TEXTS, ("",), rng)),
                *([_seg(p1, a1, action, segs[1].texts)] if p1 < a1 else []), segs[2]]
    name = f"expert_s{c.seed}_{action}_{i:05d}{'_push' if pushed else ''}"
    return Motion(name=name, frames=frames.astype(np.float32), segments=tuple(segs),
                  source="expert:holosoma-loco")


def build_expert_corpus(robot: RobotConfig, out_dir: str | Path, *, hours: float,
                        cfg: ExpertCorpusConfig | None = None,
                        progress: Callable[[str, int, int], None] | None = None) -> dict:
    """Record clips until ``hours`` of kept motion; write the corpus and its card (how many
    hours the expert made, with which randomisation, how many clips fell)."""
    cfg = cfg or ExpertCorpusConfig()
    rng = np.random.default_rng(cfg.seed)
    rec = ExpertRecorder(robot, cfg)
    motions: list[Motion] = []
    frames = fell = 0
    goal = int(hours * 3600 * FPS)
    t0 = time.monotonic()
    i = 0
    while frames < goal:
        m = _clip(rec, i, rng)
        i += 1
        if m is None:
            fell += 1
            continue
        motions.append(m)
        frames += m.n_frames
        if progress is not None:
            progress("expert clips", frames, goal)
    wall = time.monotonic() - t0
    curation = {"generator": "expert", "policy": cfg.policy, "clips": i, "kept": len(motions),
                "discarded_fell_or_missed": fell, "wall_s": round(wall, 1),
                "randomisation": asdict(cfg)}
    return write_corpus(motions, out_dir, name=f"rbfm-expert-{cfg.policy}-seed{cfg.seed}",
                        curation=curation)
