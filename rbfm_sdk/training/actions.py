"""The synthetic corpus's action library: commands, upper-body patterns and paraphrases.

Each action, for one segment of ``n`` frames starting at local time ``tau = 0``, gives

* a body-frame velocity command ``(vx, vy, wz)`` (locomotion actions, else zeros);
* an upper-body pattern: waist + arm joint targets ``(n, 17)`` (SDK joints 12..28), a pelvis
  height offset ``(n,)`` and pitch ``(n,)``;
* optionally a reach: which hand and a target, solved by IK in :mod:`.synthetic`.

Parameters are drawn per segment from the seed's generator; texts are paraphrases (the first
one canonical) so that the text encoder sees varied language for the same behaviour.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

DT_S = 0.02
UPPER = slice(12, 29)
# joint index (SDK) -> column of the upper-body pattern
WAIST_YAW, WAIST_PITCH = 0, 2
L_SH_P, L_SH_R, L_SH_Y, L_EL = 3, 4, 5, 6
R_SH_P, R_SH_R, R_SH_Y, R_EL = 10, 11, 12, 13


@dataclass(frozen=True, kw_only=True)
class SegmentPlan:
    """What one segment contributes, frame by frame (local frames 0..n-1)."""

    action: str
    texts: tuple[str, ...]
    cmd: np.ndarray  # (n, 3) vx, vy (m/s, body frame), wz (rad/s)
    upper: np.ndarray  # (n, 17) absolute joint targets, SDK 12..28
    dz_m: np.ndarray  # (n,) pelvis height offset
    pitch_rad: np.ndarray  # (n,) extra pelvis pitch (bow)
    reach_side: int | None = None  # 0 left, 1 right
    reach_weight: np.ndarray | None = None  # (n,) 0..1 how far along to the target
    reach_offset_h: np.ndarray | None = None  # (3,) target in the heading frame at segment start
    approach: bool = False  # walk toward the target first (cmd computed by the generator)
    extras: dict[str, float] = field(default_factory=dict)


def smooth_ramp(n: int, ramp_frames: int) -> np.ndarray:
    """0 → 1 over the first ``ramp_frames`` and back to 0 over the last ones (smoothstep)."""
    t = np.arange(n, dtype=np.float64)
    up = np.clip((t + 1) / max(ramp_frames, 1), 0, 1)
    down = np.clip((n - t) / max(ramp_frames, 1), 0, 1)
    u = np.minimum(up, down)
    return u * u * (3 - 2 * u)


def _speed_words(v: float, slow: float, fast: float) -> tuple[str, ...]:
    if v < slow:
        return ("slowly", "at a slow pace", "carefully")
    if v > fast:
        return ("quickly", "fast", "briskly")
    return ("", "at a normal pace", "steadily")


def _texts(bases: tuple[str, ...], adverbs: tuple[str, ...], rng: np.random.Generator,
           k: int = 4) -> tuple[str, ...]:
    combos = [f"{b} {a}".strip() for b in bases for a in adverbs]
    pick = rng.permutation(len(combos))[:k]
    return tuple(combos[i] for i in pick)


# --------------------------------------------------------------------------- patterns


def _idle(default: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) * DT_S
    up = np.tile(default, (n, 1))
    f = rng.uniform(0.15, 0.35)
    up[:, L_SH_P] += 0.04 * np.sin(2 * np.pi * f * t + rng.uniform(0, 6))
    up[:, R_SH_P] += 0.04 * np.sin(2 * np.pi * f * t + rng.uniform(0, 6))
    up[:, WAIST_YAW] += 0.05 * np.sin(2 * np.pi * 0.5 * f * t + rng.uniform(0, 6))
    return up


def _wave(default: np.ndarray, n: int, rng: np.random.Generator, side: int) -> np.ndarray:
    t = np.arange(n) * DT_S
    up = _idle(default, n, rng)
    sp, sr, sy, el = (L_SH_P, L_SH_R, L_SH_Y, L_EL) if side == 0 else (R_SH_P, R_SH_R, R_SH_Y, R_EL)
    sign = 1.0 if side == 0 else -1.0
    env = smooth_ramp(n, 30)
    f = rng.uniform(1.2, 2.2)
    up[:, sp] = (1 - env) * up[:, sp] + env * rng.uniform(-0.9, -0.4)
    up[:, sr] = (1 - env) * up[:, sr] + env * sign * rng.uniform(1.1, 1.5)
    up[:, sy] = (1 - env) * up[:, sy] + env * sign * 0.3
    up[:, el] = (1 - env) * up[:, el] + env * (0.9 + 0.4 * np.sin(2 * np.pi * f * t))
    return up


def _raise(default: np.ndarray, n: int, rng: np.random.Generator, sides: tuple[int, ...]
           ) -> np.ndarray:
    up = _idle(default, n, rng)
    env = smooth_ramp(n, int(rng.uniform(40, 70)))
    height = rng.uniform(-2.6, -1.8)
    for side in sides:
        sp, sr, el = (L_SH_P, L_SH_R, L_EL) if side == 0 else (R_SH_P, R_SH_R, R_EL)
        sign = 1.0 if side == 0 else -1.0
        up[:, sp] = (1 - env) * up[:, sp] + env * height
        up[:, sr] = (1 - env) * up[:, sr] + env * sign * 0.35
        up[:, el] = (1 - env) * up[:, el] + env * 0.15
    return up


def _punch(default: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    t = np.arange(n) * DT_S
    up = np.tile(default, (n, 1))
    env = smooth_ramp(n, 25)
    period = rng.uniform(0.6, 1.0)
    guard = {L_SH_P: -0.7, L_SH_R: 0.25, L_EL: 1.6, R_SH_P: -0.7, R_SH_R: -0.25, R_EL: 1.6}
    for j, v in guard.items():
        up[:, j] = (1 - env) * up[:, j] + env * v
    phase = (t / period) % 2.0  # 0..1 left punch, 1..2 right punch
    for side, (sp, el) in enumerate(((L_SH_P, L_EL), (R_SH_P, R_EL))):
        local = np.clip(phase - side, 0.0, 1.0)
        strike = np.sin(np.pi * local) ** 2 * env
        up[:, sp] += strike * -0.8
        up[:, el] -= strike * 1.4
    up[:, WAIST_YAW] += env * 0.25 * np.sin(np.pi * t / period)
    return up


def _arms_forward(default: np.ndarray, n: int, rng: np.random.Generator,
                  env: np.ndarray) -> np.ndarray:
    up = _idle(default, n, rng)
    for sp, el in ((L_SH_P, L_EL), (R_SH_P, R_EL)):
        up[:, sp] = (1 - env) * up[:, sp] + env * -1.3
        up[:, el] = (1 - env) * up[:, el] + env * 0.3
    return up


# --------------------------------------------------------------------------- actions


PlanFn = Callable[[np.ndarray, int, np.random.Generator], SegmentPlan]


def _plan(action: str, texts: tuple[str, ...], n: int, *, up: np.ndarray,
          cmd: tuple[float, float, float] = (0.0, 0.0, 0.0), dz: np.ndarray | None = None,
          pitch: np.ndarray | None = None, **kw: object) -> SegmentPlan:
    return SegmentPlan(action=action, texts=texts, cmd=np.tile(np.array(cmd, np.float64), (n, 1)),
                       upper=up, dz_m=np.zeros(n) if dz is None else dz,
                       pitch_rad=np.zeros(n) if pitch is None else pitch, **kw)  # type: ignore[arg-type]


def stand(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
    texts = _texts(("stand still", "stand idle", "stay in place", "remain standing",
                    "stand and wait"), ("", "relaxed", "quietly"), rng)
    return _plan("stand", texts, n, up=_idle(d, n, rng))


def _locomotion(action: str, bases: tuple[str, ...], cmd: tuple[float, float, float],
                speed: float, slow: float, fast: float) -> PlanFn:
    def fn(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
        texts = _texts(bases, _speed_words(speed, slow, fast), rng)
        return _plan(action, texts, n, up=_idle(d, n, rng), cmd=cmd,
                     extras={"speed": float(speed)})
    return fn


LOCOMOTION_TEXTS: dict[str, tuple[str, ...]] = {
    "walk_forward": ("walk forward", "walk ahead", "move forward", "go straight"),
    "walk_backward": ("walk backward", "step back", "walk backwards", "back up"),
    **{f"walk_{s}": (f"walk to the {s}", f"walk sideways to the {s}", f"sidestep to the {s}",
                     f"shuffle {s}") for s in ("left", "right")},
    **{f"turn_{s}": (f"turn {s}", f"turn around to the {s}", f"rotate to the {s} in place")
       for s in ("left", "right")},
    **{f"walk_arc_{s}": (f"walk in a circle to the {s}", f"walk forward while turning {s}",
                         f"curve {s} while walking") for s in ("left", "right")},
}
"""The text bases of each locomotion action, shared by the synthetic and the expert-recorded
corpora (the synthetic one had no "walk to the left": the planner trained on it planned that
text as a turn)."""


def locomotion(action: str, rng: np.random.Generator) -> PlanFn:
    """A locomotion action with its speed drawn from ``rng``."""
    bases = LOCOMOTION_TEXTS[action]
    if action == "walk_forward":
        v = rng.uniform(0.2, 0.7)
        return _locomotion(action, bases, (v, 0, 0), v, 0.35, 0.55)
    if action == "walk_backward":
        v = rng.uniform(0.15, 0.4)
        return _locomotion(action, bases, (-v, 0, 0), v, 0.22, 0.33)
    if action in ("walk_left", "walk_right"):
        v = rng.uniform(0.1, 0.28)
        return _locomotion(action, bases, (0, v if action == "walk_left" else -v, 0),
                           v, 0.15, 0.23)
    if action in ("turn_left", "turn_right"):
        w = rng.uniform(0.4, 0.9)
        return _locomotion(action, bases, (0, 0, w if action == "turn_left" else -w),
                           w, 0.55, 0.75)
    v, w = rng.uniform(0.3, 0.6), rng.uniform(0.3, 0.55)
    return _locomotion(action, bases, (v, 0, w if action == "walk_arc_left" else -w),
                       v, 0.4, 0.55)


def wave(side: int) -> PlanFn:
    hand = "left" if side == 0 else "right"

    def fn(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
        texts = _texts((f"wave the {hand} hand", f"wave hello with the {hand} hand",
                        f"raise the {hand} hand and wave"), ("", "happily", "in greeting"), rng)
        return _plan(f"wave_{hand}", texts, n, up=_wave(d, n, rng, side))
    return fn


def raise_arms(sides: tuple[int, ...]) -> PlanFn:
    name = {(0, 1): "both", (0,): "left", (1,): "right"}[sides]

    def fn(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
        bases = (("raise both arms", "put both hands up", "lift the arms overhead")
                 if name == "both" else
                 (f"raise the {name} arm", f"lift the {name} hand up", f"put the {name} arm up"))
        return _plan(f"raise_{name}", _texts(bases, ("", "high", "slowly"), rng), n,
                     up=_raise(d, n, rng, sides))
    return fn


def punch(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
    texts = _texts(("throw punches", "punch forward", "box", "punch with both fists"),
                   ("", "quickly", "alternating arms"), rng)
    return _plan("punch", texts, n, up=_punch(d, n, rng))


def squat(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
    depth = rng.uniform(0.1, 0.2)
    t = np.arange(n) * DT_S
    period = rng.uniform(2.0, 3.0)
    env = smooth_ramp(n, 30)
    dz = -depth * env * 0.5 * (1 - np.cos(2 * np.pi * t / period))
    texts = _texts(("squat down", "do squats", "bend the knees and squat", "squat"),
                   ("", "deeply" if depth > 0.16 else "a little", "and stand up again"), rng)
    return _plan("squat", texts, n, up=_arms_forward(d, n, rng, env), dz=dz,
                 pitch=0.6 * dz)


def bow(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
    up = _idle(d, n, rng)
    env = smooth_ramp(n, int(min(n // 3, rng.uniform(40, 70))))
    up[:, WAIST_PITCH] = env * rng.uniform(0.25, 0.45)
    texts = _texts(("bow", "take a bow", "bow politely", "bend forward in a bow"),
                   ("", "deeply", "slowly"), rng)
    return _plan("bow", texts, n, up=up, pitch=env * rng.uniform(0.1, 0.25),
                 dz=-0.03 * env)


def reach_texts(side: int, approach: bool, rng: np.random.Generator) -> tuple[str, ...]:
    """Paraphrases of a reach with hand ``side`` (0 left), walking to the target first or
    not; shared by the synthetic and the expert-recorded reaches."""
    hand = "left" if side == 0 else "right"
    return _texts((f"reach the target with the {hand} hand", f"touch the target with the "
                   f"{hand} hand", f"reach out {hand} to the goal", "go and reach the target"
                   if approach else "reach toward the target"), ("", "carefully"), rng)


def reach(side: int, approach: bool) -> PlanFn:
    hand = "left" if side == 0 else "right"

    def fn(d: np.ndarray, n: int, rng: np.random.Generator) -> SegmentPlan:
        texts = reach_texts(side, approach, rng)
        az = rng.uniform(-0.6, 0.6) + (0.35 if side == 0 else -0.35)
        r = rng.uniform(0.3, 0.42)
        el = rng.uniform(-0.6, 0.5)
        shoulder = np.array([0.0, 0.1 if side == 0 else -0.1, 0.3])  # above the pelvis
        offset = shoulder + r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az),
                                          np.sin(el)])
        if approach:
            dist, ang = rng.uniform(0.8, 2.2), rng.uniform(-1.2, 1.2)
            offset = offset + np.array([dist * np.cos(ang), dist * np.sin(ang), 0.0])
        return _plan(f"reach_{hand}", texts, n, up=_idle(d, n, rng), reach_side=side,
                     reach_weight=np.zeros(n), reach_offset_h=offset, approach=approach)
    return fn


def library(rng: np.random.Generator) -> dict[str, PlanFn]:
    """Every action name → its plan function (locomotion speeds drawn from ``rng``)."""
    lib: dict[str, PlanFn] = {"stand": stand, "punch": punch, "squat": squat, "bow": bow,
                              "wave_left": wave(0), "wave_right": wave(1),
                              "raise_both": raise_arms((0, 1)), "raise_left": raise_arms((0,)),
                              "raise_right": raise_arms((1,)),
                              "reach_left": reach(0, False), "reach_right": reach(1, False),
                              "walk_reach_left": reach(0, True),
                              "walk_reach_right": reach(1, True)}
    for a in ("walk_forward", "walk_backward", "walk_left", "walk_right", "turn_left",
              "turn_right", "walk_arc_left", "walk_arc_right"):
        lib[a] = locomotion(a, rng)
    return lib


LOCOMOTION = ("walk_forward", "walk_backward", "walk_left", "walk_right", "turn_left",
              "turn_right", "walk_arc_left", "walk_arc_right")
GESTURES = ("stand", "punch", "squat", "bow", "wave_left", "wave_right", "raise_both",
            "raise_left", "raise_right")
REACHES = ("reach_left", "reach_right", "walk_reach_left", "walk_reach_right")
