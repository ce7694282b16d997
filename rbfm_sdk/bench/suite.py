"""``rbfm-sdk bench``'s episodes, systems and metrics, on the batched engine.

Episodes (:func:`cases`) cycle through the held-out prompt set the SDK ships
(:data:`PROMPTS`, ``prompts.yaml``: text commands, timed command scripts, static and moving
targets with their text, none verbatim a training text), each with its seed and, by
default, one 100 N / 0.1 s push.

Systems (each episode of one system pairs with the same episode of the others: same
command, seed and push):

* ``closed`` — the closed loop: replans from the measured state (``rbfm-sdk run``);
* ``open`` — the paper's open-loop baseline: the same planner rolls the whole episode out
  up front from the standing pose, on its own predictions (chunk after chunk, each
  prefix the previous chunks' last frames), and the tracker follows that fixed motion
  (:class:`~rbfm_sdk.runtime.reference.ReferencePlayer`, ``rbfm-sdk run --reference``);
* ablations of ``closed``, one setting changed each (:data:`ABLATIONS`), so that a
  difference to ``closed`` is that setting's: ``latest`` / ``act`` / ``crossfade`` — the
  chunk ensemble's modes (:class:`~rbfm_sdk.runtime.chunks.EnsembleMode`; ``crossfade`` is
  the runtime's default, so it is ``closed`` again: the pair shows that the ablation path
  changes nothing else) — ``n-buf=5`` / ``n-buf=20``, the replan threshold
  (``ReplanConfig.n_buf``, default 10), and ``no-ego-reset``, the ablation of the paper's
  ego-centric reset (§3.2): the planner plans in the heading frame fixed at the episode's
  start instead of the newest measured frame's (``ReplanConfig.frame = "start"``, the same
  :func:`~rbfm_sdk.runtime.egocentric.plan_world` with another origin). Each is a
  :class:`RunConfig` on the same :class:`~rbfm_sdk.runtime.runner.Runtime` path as
  ``closed``;
* planner variants (``rbfm-sdk bench --variant NAME=DIR``): ``closed`` with another
  bundle's planner and tracker, on the same episodes and seeds (:func:`run_config` of
  ``closed``; the bundle is the engine's).

Metrics per episode, from its telemetry: ``fell`` (a fall fault), ``fault`` (the first
fault of any kind: a fall, a joint over its velocity limit...; the supervisor damps on it),
``survival`` (share of the episode before that fault; 1 without one), ``survival_s`` (the
paper's survival time: seconds up to that fault or the episode's end, capped at
:data:`SURVIVAL_CAP_S`), ``mpjpe_mm`` (mean
root-relative MPJPE of the tracked bodies against the executed reference, while tracking
and before a fault), ``max_mpjpe_mm``, ``jerk_rad_s3`` (mean absolute third difference of
the measured joints over those ticks: the motion's smoothness), ``smoothness_mm`` (the
paper's replanning smoothness, §4 "Evaluation & Metrics": the mean root-relative MPJPE of
the first frame across replanning cycles — at each replan whose chunk lands on a tick the
previous plan covers, the new chunk's first executed frame against the previous plan's frame
for that tick, before a fault; the planner's consistency from plan to plan, whatever the
ensemble makes of it), ``ref_jump_mm`` (at the same seams, the executed reference — the
ensemble's blend — against the previous plan's frame: the jump the tracker sees; equal to
``smoothness_mm`` under ``latest``, about ``1 / (crossfade_ticks + 1)`` of it under
``crossfade``), ``seams`` (their number; ``open`` replays one fixed motion, so its seams
are 0 mm to rounding) and ``success`` (no fault and every frame's MPJPE < 100 mm, the tracker
benchmark's criteria without its drift check: a closed-loop reference moves with the
robot). Aggregates carry 95 % intervals
(:mod:`rbfm_sdk.bench.stats`): Wilson for the rates, Student's t for the means.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.bench.engine import Seam
from rbfm_sdk.bench.stats import t_interval, wilson, with_interval
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.kinematics import TrackedBodies
from rbfm_sdk.motion import FPS, JOINTS, PREFIX_LEN
from rbfm_sdk.runtime.chunks import EnsembleConfig, EnsembleMode
from rbfm_sdk.runtime.egocentric import plan_world
from rbfm_sdk.runtime.replan import ReplanConfig
from rbfm_sdk.runtime.runner import Push, RunConfig

#: the survival metric's cap (paper §4 "Evaluation & Metrics": survival time capped at 32 s)
SURVIVAL_CAP_S = 32.0

#: closed-loop ablations: system name -> the RunConfig fields it changes from ``closed``
#: (``replan``: the :class:`ReplanConfig` fields it changes)
ABLATIONS: dict[str, dict[str, Any]] = {
    **{m.value: {"ensemble": EnsembleConfig(mode=m)} for m in EnsembleMode},
    "n-buf=5": {"replan": {"n_buf": 5}},
    "n-buf=20": {"replan": {"n_buf": 20}},
    "no-ego-reset": {"replan": {"frame": "start"}},
}
SYSTEMS = ("closed", "open", *ABLATIONS)
MPJPE_FAIL_MM = 100.0
#: the held-out prompt set the SDK ships (its own comments say what is in it)
PROMPTS = Path(__file__).resolve().parent / "prompts.yaml"
PROMPT_KINDS = ("text", "script", "target")


@dataclass(frozen=True, kw_only=True)
class Prompt:
    """One entry of the prompt set: a ``text`` command, a timed ``script`` (the runtime's
    ``SECONDS:text;...``) or a ``target`` spec with the ``text`` sent with it."""

    kind: str
    text: str | None = None
    script: str | None = None
    target: str | None = None


def load_prompts(path: str | Path | None = None) -> list[Prompt]:
    """The prompt set at ``path`` (default: :data:`PROMPTS`) in episode order: the kinds in
    turn (text 0, script 0, target 0, text 1, ...). Every entry is checked (a script parses
    and holds texts only, a target spec parses); a :class:`ConfigError` names the entry,
    the field and what is valid."""
    import yaml

    from rbfm_sdk.localization.targets import parse_target_spec
    from rbfm_sdk.runtime.commands import parse_script

    p = Path(path) if path is not None else PROMPTS
    raw = yaml.safe_load(p.read_text())
    if not isinstance(raw, dict) or set(raw) - {"texts", "scripts", "targets"} or not raw:
        raise ConfigError(f"prompt set {p}: expected a mapping of texts, scripts, targets")
    groups: dict[str, list[Prompt]] = {}
    for key, kind in (("texts", "text"), ("scripts", "script"), ("targets", "target")):
        entries = raw.get(key) or []
        if not isinstance(entries, list):
            raise ConfigError(f"prompt set {p}: {key} must be a list")
        out = groups[kind] = []
        for i, e in enumerate(entries):
            where = f"prompt set {p}: {key}[{i}]"
            if kind == "text":
                if not isinstance(e, str) or not e.strip():
                    raise ConfigError(f"{where} = {e!r}: must be a non-empty text")
                out.append(Prompt(kind=kind, text=" ".join(e.split())))
            elif kind == "script":
                if not isinstance(e, str):
                    raise ConfigError(f"{where} = {e!r}: must be a script string")
                cmds = parse_script(e)  # errors name the bad entry
                if not cmds or any(c.text is None for _, c in cmds):
                    raise ConfigError(f"{where} = {e!r}: must hold SECONDS:text entries "
                                      "only (the planner takes text; no cmd_vel)")
                out.append(Prompt(kind=kind, script=e))
            else:
                if not isinstance(e, dict) or set(e) != {"target", "text"} or not all(
                        isinstance(v, str) and v.strip() for v in e.values()):
                    raise ConfigError(f"{where} = {e!r}: must be {{target: SPEC, text: TEXT}}")
                parse_target_spec(e["target"])  # errors name the bad parameter
                out.append(Prompt(kind=kind, text=" ".join(e["text"].split()),
                                  target=e["target"]))
    order: list[Prompt] = []
    for i in range(max(len(g) for g in groups.values())):
        order += [g[i] for g in groups.values() if i < len(g)]
    if not order:
        raise ConfigError(f"prompt set {p}: no prompts")
    return order


def prompt_texts(prompt: Prompt) -> list[str]:
    """Every text the prompt sends (a script's in order)."""
    if prompt.script is not None:
        from rbfm_sdk.runtime.commands import parse_script

        return [c.text for _, c in parse_script(prompt.script) if c.text is not None]
    return [prompt.text] if prompt.text else []


@dataclass(frozen=True, kw_only=True)
class Case:
    """One episode: its prompt (``kind``: text, script or target), seed and optional push
    (the same for every system)."""

    index: int
    text: str | None
    seed: int
    push: Push | None
    kind: str = "text"
    script: str | None = None
    target: str | None = None


def cases(n: int, seed: int, *, pushes: bool, duration_s: float,
          prompts: list[Prompt] | None = None) -> list[Case]:
    """``n`` episodes cycling through ``prompts`` (default: the shipped held-out set,
    :func:`load_prompts`); with ``pushes`` each gets a 100 N, 0.1 s push on the torso or
    pelvis in a random horizontal direction at a random time in the middle of the episode
    (drawn from ``seed``)."""
    prompts = load_prompts() if prompts is None else prompts
    rng = np.random.default_rng(seed)
    out = []
    for i in range(n):
        push = None
        if pushes:
            ang = float(rng.uniform(-math.pi, math.pi))
            push = Push(t_s=round(float(rng.uniform(0.3, 0.7) * duration_s), 2),
                        body=("torso_link", "pelvis")[int(rng.integers(2))],
                        force_n=(100.0 * math.cos(ang), 100.0 * math.sin(ang), 0.0))
        pr = prompts[i % len(prompts)]
        out.append(Case(index=i, text=pr.text, seed=seed + i, push=push, kind=pr.kind,
                        script=pr.script, target=pr.target))
    return out


def _command_at(case: Case, t_s: float) -> tuple[str | None, str | None]:
    """The case's text and target spec in force at run time ``t_s``."""
    if case.script is None:
        return case.text, case.target
    from rbfm_sdk.runtime.commands import parse_script

    text = None
    for t, c in parse_script(case.script):
        if t <= t_s + 1e-9:
            text = c.text
    return text, None


def open_loop_reference(planner: Any, encoder: Any, robot: RobotConfig, case: Case,
                        duration_s: float) -> np.ndarray:
    """The planner's own rollout from the standing pose: ``(T, 36)`` world frames, 50 fps,
    at least ``duration_s`` long (chunk ``i`` planned with seed ``case.seed + i``, with the
    text — a script's in force at the chunk's start — and the target's position at that
    time: the open loop knows the script and the target's path in advance, but never
    where the robot is)."""
    from rbfm_sdk.localization.targets import parse_target_spec
    from rbfm_sdk.math3d import heading_frame, point_from_heading

    stand = np.concatenate([robot.initial_root_pos_m, robot.initial_root_quat_wxyz,
                            robot.default_q])
    motion = np.tile(stand, (PREFIX_LEN, 1))
    # the robot world (targets' frame) in the world: the initial footprint and heading
    origin, yaw0 = heading_frame(stand[0:3], stand[3:7])
    n = PREFIX_LEN + int(math.ceil(duration_s * FPS))
    i = 0
    embs: dict[str, np.ndarray] = {}
    while len(motion) < n:
        t_s = (len(motion) - PREFIX_LEN) / FPS
        text, spec = _command_at(case, t_s)
        emb = None
        if text:
            emb = embs.get(text)
            if emb is None:
                emb = embs[text] = np.asarray(encoder.encode(text), dtype=np.float32)
        target = None
        if spec is not None:
            target = point_from_heading(parse_target_spec(spec).position_at(t_s), origin, yaw0)
        chunk = plan_world(planner, motion[-PREFIX_LEN:], emb, target, case.seed + i)
        motion = np.concatenate([motion, chunk])
        i += 1
    return motion[PREFIX_LEN:]


def run_config(system: str, case: Case, duration_s: float, reference: str | None,
               engine_threads: int = 1) -> RunConfig:
    """The episode's :class:`RunConfig` (lockstep, emulated G1): its text, script, or
    target (``RunConfig.reaching``) with its text; ``open`` tracks ``reference``."""
    common: dict[str, Any] = {"hal": "mujoco", "lockstep": True, "duration_s": duration_s,
                              "pushes": () if case.push is None else (case.push,),
                              "replan": ReplanConfig(seed=case.seed),
                              "torch_threads": engine_threads}
    if system == "open":
        assert reference is not None
        return RunConfig(reference=reference, **common)
    if system not in SYSTEMS:
        raise ConfigError(f"system {system!r}: valid: {', '.join(SYSTEMS)}")
    change = dict(ABLATIONS.get(system, {}))
    if "replan" in change:
        common["replan"] = replace(common["replan"], **change.pop("replan"))
    if case.script is not None:
        return RunConfig(script=case.script, **common, **change)
    if case.target is not None:
        from rbfm_sdk.runtime.reaching import ReachingConfig

        # ground-truth pelvis and target (no emulated localisation): the planner and the
        # tracker are measured, not the trackers' noise
        reaching = ReachingConfig(target=case.target, localization="off", seed=case.seed)
        return RunConfig(text=case.text, reaching=reaching, **common, **change)
    return RunConfig(text=case.text, **common, **change)


def reach_metrics(summary: dict[str, Any]) -> dict[str, Any]:
    """``reached`` (the runtime's reaching criterion: a hand within 0.15 m of the target by
    5 s, :class:`~rbfm_sdk.localization.targets.ReachCriteria`) and ``min_distance_m`` of a
    target episode's run summary; ``None`` for the others and for ``open`` (the runtime
    tracks a reference without a reaching session, so it is not scored)."""
    r = summary.get("reaching") or {}
    return {"reached": r.get("success"), "min_distance_m": r.get("min_distance_m")}


def _mpjpe_mm(fk: TrackedBodies, a: np.ndarray, b: np.ndarray) -> float:
    """Root-relative MPJPE of the tracked bodies between frames ``a`` and ``b``, mm."""
    return float(np.linalg.norm(fk.local(a) - fk.local(b), axis=-1).mean()) * 1e3


def seam_metrics(arrays: dict[str, np.ndarray], seams: Sequence[Seam], fk: TrackedBodies,
                 fault_tick: int | None = None) -> dict[str, Any]:
    """``smoothness_mm``, ``ref_jump_mm`` and ``seams`` (module docstring) of an episode's
    replanning seams (:attr:`~rbfm_sdk.bench.engine.Episode.seams`) before ``fault_tick``;
    the means are ``None`` without a seam."""
    ticks = arrays["tick"]
    plan, jump = [], []
    for k, new, old in seams:
        if fault_tick is not None and k >= fault_tick:
            break
        plan.append(_mpjpe_mm(fk, new, old))
        row = int(np.searchsorted(ticks, k))
        if row < len(ticks) and ticks[row] == k and np.all(np.isfinite(
                arrays["reference"][row])):
            jump.append(_mpjpe_mm(fk, arrays["reference"][row], old))
    return {"smoothness_mm": float(np.mean(plan)) if plan else None,
            "ref_jump_mm": float(np.mean(jump)) if jump else None, "seams": len(plan)}


def episode_metrics(arrays: dict[str, np.ndarray], events: list[dict], fk: TrackedBodies,
                    duration_s: float, dt_s: float,
                    seams: Sequence[Seam] | None = None) -> dict[str, Any]:
    """The metrics of the module docstring for one episode's telemetry (and its seams;
    without them the seam metrics are ``None``)."""
    ticks = arrays["tick"]
    faults = [e for e in events if e.get("kind") == "fault"]
    falls = [e for e in faults if e.get("fault") == "fall"]
    t0 = int(ticks[0]) if len(ticks) else 0
    t_fault = (faults[0]["tick"] - t0) * dt_s if faults else None
    tracking = (arrays["tracker_s"] > 0) & np.all(np.isfinite(arrays["reference"]), axis=1)
    if faults:
        tracking &= ticks < faults[0]["tick"]
    idx = np.flatnonzero(tracking)
    errs = [_mpjpe_mm(fk, arrays["measured"][i], arrays["reference"][i]) for i in idx]
    q = arrays["measured"][idx][:, JOINTS]
    jerk = float(np.abs(np.diff(q, n=3, axis=0)).mean()) / dt_s ** 3 if len(q) > 3 else None
    mpjpe = float(np.mean(errs)) if errs else None
    worst = float(np.max(errs)) if errs else None
    return {"fell": bool(falls), "fault": faults[0].get("fault") if faults else None,
            "t_fault_s": t_fault,
            "survival": 1.0 if t_fault is None else min(1.0, t_fault / duration_s),
            "survival_s": min(SURVIVAL_CAP_S, duration_s if t_fault is None else t_fault),
            "horizon_s": min(SURVIVAL_CAP_S, duration_s),  # the most survival_s can be
            "mpjpe_mm": mpjpe, "max_mpjpe_mm": worst, "jerk_rad_s3": jerk,
            "tracked_ticks": int(len(idx)),
            **(seam_metrics(arrays, seams, fk, faults[0]["tick"] if faults else None)
               if seams is not None else {"smoothness_mm": None, "ref_jump_mm": None,
                                          "seams": None}),
            "success": bool(not faults and worst is not None and worst < MPJPE_FAIL_MM)}


def aggregate(episodes: list[dict[str, Any]]) -> dict[str, Any]:
    """Rates and means over a system's episodes (``None`` where no episode has the value),
    each with its 95 % interval as ``KEY_ci = [low, high]`` (``None`` where there is none:
    a mean of fewer than two values; a mean's clipped to the metric's range)."""
    out: dict[str, Any] = {"episodes": len(episodes)}
    for key, field_ in (("success_rate", "success"), ("fall_rate", "fell"),
                        ("reach_rate", "reached")):
        scored = [e for e in episodes if e.get(field_) is not None]  # reached: targets only
        k = sum(bool(e[field_]) for e in scored)
        out[key] = k / len(scored) if scored else None
        ci = wilson(k, len(scored))
        out[key + "_ci"] = None if ci is None else list(ci)
    out["reach_episodes"] = sum(e.get("reached") is not None for e in episodes)
    # (records from before horizon_s existed: the cap)
    horizon = max((float(e.get("horizon_s", SURVIVAL_CAP_S)) for e in episodes),
                  default=SURVIVAL_CAP_S)
    for key, high in (("survival", 1.0), ("survival_s", horizon), ("mpjpe_mm", None),
                      ("smoothness_mm", None), ("ref_jump_mm", None), ("jerk_rad_s3", None)):
        # (records resumed from before a metric existed lack it: left out of its mean)
        vals = [float(e[key]) for e in episodes if e.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
        ci = t_interval(vals, low=0.0, high=high)
        out[key + "_ci"] = None if ci is None else list(ci)
    return out


def table(results: dict[str, Any]) -> str:
    """``table.md``: one row per system."""
    f = with_interval
    lines = ["| system | episodes | success | falls | reached | survival s | MPJPE mm "
             "| smoothness mm | ref. jump mm | jerk rad/s³ |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, sysres in results["systems"].items():
        a = sysres["aggregate"]
        lines.append(f"| {name} | {a['episodes']} | {f(a, 'success_rate', '.0%')} | "
                     f"{f(a, 'fall_rate', '.0%')} | {f(a, 'reach_rate', '.0%')} | "
                     f"{f(a, 'survival_s', '.1f')} | "
                     f"{f(a, 'mpjpe_mm', '.1f')} | {f(a, 'smoothness_mm', '.1f')} | "
                     f"{f(a, 'ref_jump_mm', '.1f')} | {f(a, 'jerk_rad_s3', '.0f')} |")
    c = results["config"]
    lines += ["", f"{c['episodes']} episodes of {c['duration_s']:g} s per system, seed "
              f"{c['seed']}, pushes {'on' if c['pushes'] else 'off'}, bundle {c['bundle']} "
              f"({c['engine']}); wall {results['wall_s']:.0f} s. Brackets: 95 % intervals, "
              "Wilson score for success and falls, Student's t over the episodes for the "
              "means (survival, MPJPE, smoothness, jump, jerk; clipped to the metric's range). "
              "Reached: the target episodes' share with a hand within 0.15 m by 5 s (not "
              "scored for open). "
              "Smoothness: the paper's replanning smoothness, the new plan's first executed "
              "frame against the previous plan's (root-relative MPJPE); ref. jump: the "
              "executed (ensembled) reference against the previous plan's at that tick."]
    for name, v in (c.get("variants") or {}).items():
        lines.append(f"\n{name}: the closed loop with the planner and tracker of "
                     f"{v['bundle']} ({v['engine']}).")
    return "\n".join(lines) + "\n"


def write_reference(directory: Path, name: str, frames: np.ndarray) -> str:
    directory.mkdir(parents=True, exist_ok=True)
    path = directory / f"{name}.npz"
    np.savez(path, frames=frames)
    return str(path)
