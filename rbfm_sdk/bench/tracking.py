"""``rbfm-sdk bench --suite tracking``: the paper's tracker evaluation (appendix "Metrics").

Every motion file of a directory (every format the importers read: LAFAN1 CSV, GMR pickle,
BeyondMimic npz, the corpus's ``frames`` npz; :func:`rbfm_sdk.motion_files.read_motion_frames`,
plausibility-checked, at 50 fps) — or every motion of a corpus directory, e.g. the held-out
``test`` split of ``rbfm-sdk train corpus --verify`` (``--split test``) — is tracked open
loop in the emulator (lockstep MuJoCo, the runtime's
:class:`~rbfm_sdk.runtime.reference.ReferencePlayer`: the motion anchored at the robot's
heading frame, a 1 s lead-in from its stance to the first frame, then the motion), under
each tracker given as a row:

* ``bundle`` — the bundle's tracker (``--bundle DIR``, default the shipped demo bundle);
* a spec policy (e.g. ``twist2``: a shipped spec name or a YAML path, its model from
  ``--tracker-model PATH``, sha256 checked;
  :class:`~rbfm_sdk.runtime.models_source.SpecTrackerModels`);
* ``pd`` — no policy, the reference joints sent straight to the joint PD
  (:class:`~rbfm_sdk.bench.pd_tracker.PDTracker`).

Every row runs the same episodes: the same motions and, with pushes (the default), the same
push on the same half of them (``len // 2`` motions drawn from the seed): the bench's push
model, 100 N for 0.1 s on the torso or the pelvis in a random horizontal direction at a
random time between 30 % and 70 % of the motion.

An episode, over the motion's own ticks (after the lead-in, up to its last frame), fails on
the first of (the paper's criteria):

* a fall: the pelvis or the torso at or below :data:`FALL_HEIGHT_M` (0.30 m; forward
  kinematics of the measured state), or the supervisor's fall fault;
* a single frame's root-relative MPJPE at or above :data:`MPJPE_FAIL_MM` (100 mm);
* the global xy drift (measured pelvis xy against the reference's) at or above
  :data:`DRIFT_FAIL_M` (3 m);

and on any other supervisor fault (a joint over its velocity limit...: the robot is damped,
so it is no longer tracking). Metrics per episode: ``success``, ``fell``, ``fault``,
``failure`` (which criterion first, ``t_fail_s`` when), ``mpjpe_rel_mm`` (mean root-relative
MPJPE: the :data:`~rbfm_sdk.kinematics.TRACKED_BODIES` relative to the root in its heading
frame), ``max_mpjpe_rel_mm``, ``mpjpe_abs_mm`` (mean absolute MPJPE: the same bodies in the
world, so the root's drift counts), ``drift_m`` (the largest global xy drift),
``final_drift_m`` and ``mean_drift_m``, ``joint_err_rad`` (mean absolute joint error),
``survival_s`` (seconds of the motion before a fall or fault; the whole motion without
one) and ``survival`` (its share of the motion). The errors are means over the ticks
before a fall or fault. Aggregates: rates with their 95 % Wilson interval, means with
Student's t interval (:mod:`rbfm_sdk.bench.stats`).

Resumable like the bench's other records: each episode's row goes to
``OUT/episodes/TRACKER/NNN.json`` with its key (the tracker and its model's sha256, the
motion file's name and sha256, the stated fps / quaternion order, seed, push, bundle,
engine, batching); a later run into the same ``OUT`` reruns only what is missing or
changed.
"""

from __future__ import annotations

import json
import math
import re
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.bench.stats import t_interval, wilson
from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.kinematics import TrackedBodies, heading_local
from rbfm_sdk.motion import FPS, JOINTS
from rbfm_sdk.runtime.run_config import Push

#: the paper's failure criteria (appendix "Metrics")
FALL_HEIGHT_M = 0.30
MPJPE_FAIL_MM = 100.0
DRIFT_FAIL_M = 3.0
#: the reference player's lead-in (``ReferencePlayer(blend_s=1.0)``) and the run past the end
LEAD_IN_S = 1.0
TAIL_S = 0.5
PUSH_FORCE_N = 100.0
#: episodes stepped together in one engine batch (bounds the memory of a large directory)
BATCH = 16
BUILTIN = ("bundle", "pd")
_SAFE = re.compile(r"[^A-Za-z0-9_.+-]")


@dataclass(frozen=True, kw_only=True)
class TrackerChoice:
    """One row: ``kind`` ``bundle``, ``pd`` or ``spec`` (``spec``: a shipped name or YAML
    path, ``model``: the user's copy of its model file, ``model_sha256``: what it pins)."""

    name: str
    kind: str
    spec: str | None = None
    model: str | None = None
    model_sha256: str | None = None


def parse_trackers(text: str, model: str | None) -> list[TrackerChoice]:
    """``--trackers`` (comma-separated: ``bundle``, ``pd`` or a spec policy's name / YAML
    path) and ``--tracker-model`` (the model file of the one spec row) checked: every spec
    loads and reads a reference, its model file exists and has the spec's sha256."""
    from rbfm_sdk.hashing import sha256_file
    from rbfm_sdk.policies.spec import load_spec

    names = [s.strip() for s in text.split(",") if s.strip()]
    if not names or len(set(names)) != len(names):
        raise ConfigError(f"--trackers {text!r}: comma-separated, each at most once: "
                          f"{', '.join(BUILTIN)} or a spec policy (e.g. twist2, or a YAML path)")
    specs = [n for n in names if n not in BUILTIN]
    if model is not None and len(specs) != 1:
        raise ConfigError(f"--tracker-model {model}: names the model of the one spec policy "
                          f"in --trackers; --trackers {text!r} has {len(specs)}")
    out = []
    for n in names:
        if n in BUILTIN:
            out.append(TrackerChoice(name=n, kind=n))
            continue
        try:
            s = load_spec(n)
        except RbfmError as exc:
            raise ConfigError(f"--trackers {n!r}: not bundle or pd, and not a spec policy: "
                              f"{exc}") from exc
        if s.ahead_ticks is None:
            raise ConfigError(f"--trackers {n}: the policy {s.name!r} ({s.source_file}) reads "
                              "no reference (a velocity policy): it cannot track a motion")
        if model is not None:
            s = s.with_model(model)
        path = s.model_path()
        if not path.is_file():
            raise ConfigError(f"--trackers {n}: model file {path} not found; give your copy "
                              f"with --tracker-model PATH" + (f" (get it from {s.get})"
                                                              if s.get else ""))
        digest = sha256_file(path)
        if digest != s.sha256:
            raise ConfigError(f"--tracker-model {path}: sha256 {digest}, the spec {n} "
                              f"({s.source_file}) pins {s.sha256}")
        out.append(TrackerChoice(name=_SAFE.sub("_", s.name), kind="spec", spec=n,
                                 model=str(path), model_sha256=digest))
    if len({c.name for c in out}) != len(out):
        raise ConfigError(f"--trackers {text!r}: two rows with the same name")
    return out


def model_source(choice: TrackerChoice, bundle: Any) -> Any:
    """The runtime's model source for ``choice`` on ``bundle`` (a ``BundleModels``)."""
    if choice.kind == "bundle":
        return bundle
    if choice.kind == "pd":
        from rbfm_sdk.bench.pd_tracker import PDModels

        return PDModels(bundle=bundle)
    from rbfm_sdk.runtime.models_source import SpecTrackerModels

    assert choice.spec is not None
    return SpecTrackerModels(bundle=bundle, spec=choice.spec, model=choice.model)


# --------------------------------------------------------------------------- the episodes


@dataclass(frozen=True, kw_only=True)
class MotionCase:
    """One episode: a motion file (``name``: its path in the directory, ``sha256``), its
    50 fps frames written to ``reference`` (what the runtime plays), their count, its seed
    and its push (the same for every tracker)."""

    index: int
    name: str
    sha256: str
    reference: str
    n_frames: int
    seed: int
    push: Push | None

    @property
    def duration_s(self) -> float:
        """The episode's run time: lead-in, motion, tail."""
        return LEAD_IN_S + self.n_frames / FPS + TAIL_S


def motion_files(directory: str | Path) -> list[Path]:
    """Every file under ``directory`` (recursively) that the importers read, sorted."""
    from rbfm_sdk.motion_files import SUFFIXES

    d = Path(directory)
    if not d.is_dir():
        raise ConfigError(f"--motions {directory}: not a directory")
    return sorted(p for p in d.rglob("*") if p.is_file() and p.suffix.lower() in SUFFIXES)


def is_corpus(directory: str | Path) -> bool:
    """Whether ``directory`` is a corpus directory (``rbfm-sdk train corpus``'s output)."""
    return (Path(directory) / "index.json").is_file()


def corpus_motions(directory: str | Path, split: str | None
                   ) -> tuple[list[tuple[str, str, np.ndarray]], dict[str, str]]:
    """The motions of a corpus directory (those of ``split``; ``None``: all) as ``(name,
    sha256 of the frames, frames)``, checked for plausibility as the corpus reader does."""
    import hashlib

    from rbfm_sdk.training.corpus import SPLITS, load_corpus

    if split is not None and split not in SPLITS:
        raise ConfigError(f"--split {split}: valid: {', '.join(SPLITS)}")
    try:
        corpus = load_corpus(directory)
    except (ValueError, RbfmError) as exc:
        raise ConfigError(f"--motions {directory}: {exc}") from exc
    out = []
    for i in corpus.indices(split):
        f = np.asarray(corpus.motion_frames(int(i)), dtype=np.float64)
        out.append((str(corpus.records[int(i)]["name"]),
                    hashlib.sha256(np.ascontiguousarray(f).tobytes()).hexdigest(), f))
    if not out:
        raise ConfigError(f"--motions {directory}: no motion in split {split!r}")
    return out, {}


def load_cases(directory: str | Path, out: str | Path, *, seed: int, pushes: bool,
               fps: float | None = None, quat_order: str | None = None,
               split: str | None = None, log: Callable[[str], Any] | None = None
               ) -> tuple[list[MotionCase], dict[str, str]]:
    """The episodes of every readable motion under ``directory`` (their 50 fps frames
    written to ``out/references/NNN.npz``) and, by name, the files refused with the
    importer's reason (the file, the frame, the fix). ``fps`` / ``quat_order``: what the
    user states of the files (``--fps``, ``--quat-order``). A corpus directory
    (:func:`is_corpus`) gives its motions, those of ``split`` where given (e.g. ``test``,
    the held-out split of ``train corpus --verify``)."""
    from rbfm_sdk.hashing import sha256_file
    from rbfm_sdk.motion_files import read_motion_frames

    d = Path(directory)
    refs = Path(out) / "references"
    read: list[tuple[str, str, np.ndarray]] = []
    refused: dict[str, str] = {}
    if is_corpus(d):
        read, refused = corpus_motions(d, split)
        files = []
    else:
        if split is not None:
            raise ConfigError(f"--split {split}: --motions {directory} is not a corpus "
                              "directory (no index.json)")
        files = motion_files(d)
        if not files:
            raise ConfigError(f"--motions {directory}: no motion file (.csv, .pkl, .npz) "
                              "in it")
    refs.mkdir(parents=True, exist_ok=True)
    for p in files:
        name = str(p.relative_to(d))
        try:
            frames = read_motion_frames(p, fps=fps, quat_order=quat_order)
        except (ValueError, RbfmError) as exc:
            refused[name] = str(exc)
            if log is not None:
                log(f"{name}: refused: {exc}")
            continue
        if len(frames) < 2:
            refused[name] = f"{name}: {len(frames)} frame(s) at 50 fps: nothing to track"
            continue
        read.append((name, sha256_file(p), frames))
    n = len(read)
    pushed = set(np.random.default_rng(seed).permutation(n)[: n // 2].tolist()) \
        if pushes else set()
    cases = []
    for i, (name, digest, frames) in enumerate(read):
        path = refs / f"{i:03d}.npz"
        np.savez(path, frames=frames)
        # stated, so that the runtime's reader need not say which convention it assumed
        path.with_name(path.name + ".json").write_text('{"fps": 50, "quat_order": "wxyz"}\n')
        push = None
        if i in pushed:
            rng = np.random.default_rng([seed, i])
            ang = float(rng.uniform(-math.pi, math.pi))
            t = LEAD_IN_S + float(rng.uniform(0.3, 0.7)) * len(frames) / FPS
            push = Push(t_s=round(t, 2), body=("torso_link", "pelvis")[int(rng.integers(2))],
                        force_n=(PUSH_FORCE_N * math.cos(ang), PUSH_FORCE_N * math.sin(ang),
                                 0.0))
        cases.append(MotionCase(index=i, name=name, sha256=digest, reference=str(path),
                                n_frames=len(frames), seed=seed + i, push=push))
    return cases, refused


def run_config(case: MotionCase, *, torch_threads: int = 1) -> Any:
    """The episode's :class:`RunConfig`: lockstep emulated G1 tracking ``case.reference``."""
    from rbfm_sdk.runtime.replan import ReplanConfig
    from rbfm_sdk.runtime.runner import RunConfig

    return RunConfig(hal="mujoco", lockstep=True, reference=case.reference,
                     duration_s=case.duration_s,
                     pushes=() if case.push is None else (case.push,),
                     replan=ReplanConfig(seed=case.seed), torch_threads=torch_threads)


# --------------------------------------------------------------------------- the metrics


class BodyFK:
    """World and root-relative positions of the tracked bodies for a 36-dim frame."""

    def __init__(self, model: Any = None) -> None:
        if model is None:
            from rbfm_sdk.config import load_robot_config
            from rbfm_sdk.g1_model import build_model

            model = build_model(load_robot_config())
        self.fk = TrackedBodies(model)
        names = [model.body(int(i)).name for i in self.fk.ids]
        self.pelvis, self.torso = names.index("pelvis"), names.index("torso_link")

    def world(self, frame: np.ndarray) -> np.ndarray:
        """``(k, 3)`` world positions of the tracked bodies."""
        fk = self.fk
        fk.data.qpos[:] = frame
        fk._mj.mj_kinematics(fk.model, fk.data)
        return np.array(fk.data.xpos[fk.ids])

    @staticmethod
    def local(world: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """``world`` relative to ``frame``'s root, in its heading frame (as the bench's)."""
        return heading_local(world, frame[0:3], frame[3:7])


def frame_errors(fk: BodyFK, measured: np.ndarray, reference: np.ndarray
                 ) -> dict[str, float]:
    """One tick's errors: root-relative and absolute MPJPE (mm), pelvis xy drift (m), the
    measured pelvis and torso heights (m)."""
    wm, wr = fk.world(measured), fk.world(reference)
    rel = np.linalg.norm(fk.local(wm, measured) - fk.local(wr, reference), axis=-1).mean()
    return {"rel_mm": float(rel) * 1e3,
            "abs_mm": float(np.linalg.norm(wm - wr, axis=-1).mean()) * 1e3,
            "drift_m": float(np.linalg.norm(measured[:2] - reference[:2])),
            "pelvis_z_m": float(wm[fk.pelvis, 2]), "torso_z_m": float(wm[fk.torso, 2])}


def tracking_metrics(arrays: dict[str, np.ndarray], events: Sequence[dict[str, Any]],
                     fk: BodyFK, n_frames: int, lead_in_ticks: int = int(LEAD_IN_S * FPS)
                     ) -> dict[str, Any]:
    """The module docstring's metrics of one episode from its telemetry (``measured`` and
    ``reference`` frames per tick, the fault events): over the ``n_frames`` motion ticks
    that follow the lead-in of ``lead_in_ticks`` from the first tick with a reference."""
    ticks = arrays["tick"]
    has_ref = np.all(np.isfinite(arrays["reference"]), axis=1)
    motion_s = n_frames / FPS
    faults = [e for e in events if e.get("kind") == "fault"]
    first = int(np.flatnonzero(has_ref)[0]) if has_ref.any() else len(ticks)
    start = first + lead_in_ticks
    end = start + n_frames
    fault_row = None
    if faults:
        fault_row = int(np.searchsorted(ticks, faults[0]["tick"]))
    stop = min(end, len(ticks), fault_row if fault_row is not None else end)
    rows = [r for r in range(start, stop) if has_ref[r]]
    errs = [frame_errors(fk, arrays["measured"][r], arrays["reference"][r]) for r in rows]

    def first_row(bad: Callable[[dict[str, float]], bool]) -> int | None:
        return next((r for r, e in zip(rows, errs, strict=True) if bad(e)), None)

    fail_rows: dict[str, int] = {}
    fall_row = first_row(lambda e: min(e["pelvis_z_m"], e["torso_z_m"]) <= FALL_HEIGHT_M)
    fall_fault = next((e for e in faults if e.get("fault") == "fall"), None)
    if fall_fault is not None:
        r = int(np.searchsorted(ticks, fall_fault["tick"]))
        if r < end:
            fall_row = r if fall_row is None else min(fall_row, r)
    if fall_row is not None:
        fail_rows["fall"] = fall_row
    if fault_row is not None and fault_row < end and (fall_fault is None
                                                      or fall_fault is not faults[0]):
        fail_rows[f"fault:{faults[0].get('fault')}"] = fault_row
    mp = first_row(lambda e: e["rel_mm"] >= MPJPE_FAIL_MM)
    if mp is not None:
        fail_rows["mpjpe"] = mp
    dr = first_row(lambda e: e["drift_m"] >= DRIFT_FAIL_M)
    if dr is not None:
        fail_rows["drift"] = dr
    if not fail_rows and len(ticks) < end:
        fail_rows["ended"] = len(ticks)  # the run stopped before the motion's end
    failure = min(fail_rows, key=lambda k: fail_rows[k]) if fail_rows else None
    down = [r for k, r in fail_rows.items() if k == "fall" or k.startswith("fault")
            or k == "ended"]
    survival_s = motion_s if not down else max(0.0, (min(down) - start) / FPS)
    survival_s = min(survival_s, motion_s)

    def mean(key: str) -> float | None:
        return float(np.mean([e[key] for e in errs])) if errs else None

    m, r_ = arrays["measured"][rows], arrays["reference"][rows]
    return {"success": failure is None, "fell": "fall" in fail_rows,
            "fault": faults[0].get("fault") if faults else None,
            "failure": failure,
            "t_fail_s": None if failure is None else round((fail_rows[failure] - start) / FPS,
                                                           2),
            "failures": sorted(fail_rows),
            "mpjpe_rel_mm": mean("rel_mm"),
            "max_mpjpe_rel_mm": max((e["rel_mm"] for e in errs), default=None),
            "mpjpe_abs_mm": mean("abs_mm"),
            "drift_m": max((e["drift_m"] for e in errs), default=None),
            "final_drift_m": errs[-1]["drift_m"] if errs else None,
            "mean_drift_m": mean("drift_m"),
            "joint_err_rad": float(np.abs(m[:, JOINTS] - r_[:, JOINTS]).mean())
            if len(rows) else None,
            "motion_s": round(motion_s, 2), "survival_s": round(survival_s, 2),
            "survival": survival_s / motion_s if motion_s > 0 else 0.0,
            "tracked_ticks": len(rows)}


def aggregate(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A row's rates (Wilson) and means (Student's t), each with ``KEY_ci``; the failures
    by first criterion."""
    out: dict[str, Any] = {"episodes": len(episodes)}
    for key, field_ in (("success_rate", "success"), ("fall_rate", "fell")):
        k = sum(bool(e[field_]) for e in episodes)
        out[key] = k / len(episodes) if episodes else None
        ci = wilson(k, len(episodes))
        out[key + "_ci"] = None if ci is None else list(ci)
    for key, high in (("mpjpe_rel_mm", None), ("mpjpe_abs_mm", None), ("drift_m", None),
                      ("mean_drift_m", None), ("joint_err_rad", None), ("survival", 1.0),
                      ("survival_s", None)):
        vals = [float(e[key]) for e in episodes if e.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
        ci = t_interval(vals, low=0.0, high=high)
        out[key + "_ci"] = None if ci is None else list(ci)
    counts: dict[str, int] = {}
    for e in episodes:
        if e["failure"] is not None:
            counts[e["failure"]] = counts.get(e["failure"], 0) + 1
    out["failures"] = dict(sorted(counts.items()))
    return out


def table(results: dict[str, Any]) -> str:
    """``table.md``: one row per tracker, then what each row's failures were."""
    def f(a: dict[str, Any], key: str, fmt: str) -> str:
        v, ci = a[key], a.get(key + "_ci")
        if v is None:
            return "-"
        return format(v, fmt) + ("" if ci is None else
                                 f" [{format(ci[0], fmt)}, {format(ci[1], fmt)}]")

    lines = ["| tracker | episodes | success | falls | E_r MPJPE mm | E_a MPJPE mm "
             "| max xy drift m | joint err rad | survival | first failures |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in results["trackers"].items():
        a = row["aggregate"]
        fails = ", ".join(f"{k} {v}" for k, v in a["failures"].items()) or "-"
        lines.append(f"| {name} | {a['episodes']} | {f(a, 'success_rate', '.0%')} | "
                     f"{f(a, 'fall_rate', '.0%')} | {f(a, 'mpjpe_rel_mm', '.1f')} | "
                     f"{f(a, 'mpjpe_abs_mm', '.0f')} | {f(a, 'drift_m', '.2f')} | "
                     f"{f(a, 'joint_err_rad', '.3f')} | {f(a, 'survival', '.0%')} | "
                     f"{fails} |")
    c = results["config"]
    pushed = sum(e["push"] is not None for e in
                 next(iter(results["trackers"].values()))["episodes"]) \
        if results["trackers"] else 0
    lines += ["", f"{c['motions_run']} motions of {c['motions']} ({c['motion_s']:.0f} s) "
              f"tracked open loop per tracker, lockstep MuJoCo, seed {c['seed']}, "
              f"{'pushes on ' + str(pushed) + ' (100 N, 0.1 s)' if c['pushes'] else 'no pushes'}"
              f"; bundle {c['bundle']} ({c['engine']}); wall {results['wall_s']:.0f} s. "
              "Success: no fall (pelvis or torso <= 0.30 m), every frame's root-relative "
              "MPJPE < 100 mm, global xy drift < 3 m, no supervisor fault. Brackets: 95 % "
              "intervals (Wilson for rates, Student's t for means). E_r: root-relative, E_a: "
              "absolute (world) MPJPE of the 14 tracked bodies, over the motion's ticks "
              "before a fall or fault."]
    for name, why in (c.get("refused") or {}).items():
        lines.append(f"\nnot run: {name}: {why}")
    return "\n".join(lines) + "\n"


# --------------------------------------------------------------------------- records and runs


def push_row(case: MotionCase) -> dict[str, Any] | None:
    p = case.push
    return None if p is None else {"t_s": p.t_s, "body": p.body, "force_n": list(p.force_n)}


def record_key(choice: TrackerChoice, case: MotionCase, *, bundle: str, engine: str,
               exact: bool, fps: float | None, quat_order: str | None) -> dict[str, Any]:
    """What an episode's result depends on; a record is reused only if its key is equal."""
    return {"suite": "tracking", "tracker": choice.name, "kind": choice.kind,
            "spec": choice.spec, "model_sha256": choice.model_sha256,
            "motion": case.name, "sha256": case.sha256, "n_frames": case.n_frames,
            "fps": fps, "quat_order": quat_order, "seed": case.seed, "push": push_row(case),
            "bundle": bundle, "engine": engine, "exact": exact, "lead_in_s": LEAD_IN_S,
            "tail_s": TAIL_S}


def record_path(out: str | Path, tracker: str, index: int) -> Path:
    return Path(out) / "episodes" / tracker / f"{index:03d}.json"


def load_record(path: Path, key: dict[str, Any]) -> dict[str, Any] | None:
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if rec.get("key") != json.loads(json.dumps(key)):
        return None
    row: dict[str, Any] = rec["row"]
    return row


def write_record(path: Path, record: dict[str, Any]) -> None:
    """Write a finished episode's record (a killed run leaves no half-written one)."""
    import os

    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(record) + "\n")
    os.replace(tmp, path)


def run_episodes(source: Any, cases: Sequence[MotionCase], *, exact: bool,
                 on_episode: Callable[[MotionCase, Any], None],
                 on_tick: Callable[[int], None] | None = None) -> dict[str, Any]:
    """Run ``cases`` under ``source``'s tracker on the batched engine (:data:`BATCH`
    episodes stepping together, longest first so a batch's episodes end close together;
    ``exact``: one tracker call per episode), calling ``on_episode(case, episode)`` as each
    ends. The engine's counts summed over the batches."""
    from rbfm_sdk.bench.engine import BatchedEngine, Episode

    engine = BatchedEngine(source, batch_models=not exact)
    order = sorted(cases, key=lambda c: -c.n_frames)
    stats: dict[str, Any] = {"ran": 0, "wall_s": 0.0, "tracker_s": 0.0, "episode_ticks": 0,
                             "tracker_calls": {}, "tracker_rows": {}}
    t0 = time.perf_counter()
    for b in range(0, len(order), BATCH):
        batch = order[b:b + BATCH]

        def done(i: int, ep: Episode, batch: Sequence[MotionCase] = batch) -> None:
            on_episode(batch[i], ep)

        engine.run([run_config(c) for c in batch], on_episode=done, on_tick=on_tick)
        st = engine.stats
        stats["ran"] += len(batch)
        stats["tracker_s"] += st.tracker_s
        stats["episode_ticks"] += st.episode_ticks
        for k, v in st.tracker_calls.items():
            stats["tracker_calls"][k] = stats["tracker_calls"].get(k, 0) + v
        for k, v in st.tracker_rows.items():
            stats["tracker_rows"][k] = stats["tracker_rows"].get(k, 0) + v
    stats["wall_s"] = round(time.perf_counter() - t0, 2)
    stats["tracker_s"] = round(stats["tracker_s"], 2)
    return stats


def run_suite(*, motions: str | Path, out: str | Path, trackers: Sequence[TrackerChoice],
              bundle: Any, seed: int = 0, pushes: bool = True, exact: bool = False,
              fps: float | None = None, quat_order: str | None = None,
              split: str | None = None,
              log: Callable[[str], Any] = print) -> dict[str, Any]:
    """The whole suite: every motion of ``motions`` under every tracker, records in
    ``out/episodes`` (resumed), ``out/results.json`` and ``out/table.md``; the results."""
    t0 = time.perf_counter()
    out = Path(out)
    cases, refused = load_cases(motions, out, seed=seed, pushes=pushes, fps=fps,
                                quat_order=quat_order, split=split, log=log)
    fk = BodyFK()
    results: dict[str, Any] = {"config": {
        "suite": "tracking", "motions_dir": str(motions), "split": split,
        "motions": len(cases) + len(refused),
        "motions_run": len(cases), "motion_s": sum(c.n_frames for c in cases) / FPS,
        "refused": refused, "seed": seed, "pushes": pushes, "exact": exact,
        "bundle": bundle.path, "engine": bundle.engine, "fps": fps, "quat_order": quat_order,
        "criteria": {"fall_height_m": FALL_HEIGHT_M, "mpjpe_fail_mm": MPJPE_FAIL_MM,
                     "drift_fail_m": DRIFT_FAIL_M}},
        "trackers": {}}
    for choice in trackers:
        def key(c: MotionCase, choice: TrackerChoice = choice) -> dict[str, Any]:
            return record_key(choice, c, bundle=bundle.path, engine=bundle.engine,
                              exact=exact, fps=fps, quat_order=quat_order)

        rows: dict[int, dict[str, Any]] = {}
        for c in cases:
            row = load_record(record_path(out, choice.name, c.index), key(c))
            if row is not None:
                rows[c.index] = row
        todo = [c for c in cases if c.index not in rows]
        if len(rows):
            log(f"{choice.name}: {len(rows)} episodes already recorded in "
                f"{out / 'episodes' / choice.name}: skipped")
        stats: dict[str, Any] = {"ran": 0, "wall_s": 0.0}
        if todo:
            def save(c: MotionCase, ep: Any, choice: TrackerChoice = choice,
                     rows: dict[int, dict[str, Any]] = rows) -> None:
                m = tracking_metrics(ep.recorder.arrays(), ep.recorder.events, fk,
                                     c.n_frames)
                row = {"index": c.index, "motion": c.name, "push": push_row(c),
                       "final_mode": ep.summary.get("final_mode"), **m}
                write_record(record_path(out, choice.name, c.index),
                             {"key": key(c), "row": row})
                rows[c.index] = row

            stats = run_episodes(model_source(choice, bundle), todo, exact=exact,
                                 on_episode=save)
            log(f"{choice.name}: {stats['ran']} episodes in {stats['wall_s']:.1f} s "
                f"(tracker {stats['tracker_s']:.1f} s, calls {stats['tracker_calls']}, "
                f"rows {stats['tracker_rows']})")
        eps = [rows[c.index] for c in cases]
        results["trackers"][choice.name] = {
            "kind": choice.kind, "spec": choice.spec, "model": choice.model,
            "model_sha256": choice.model_sha256, "aggregate": aggregate(eps),
            "episodes": eps, **stats}
    results["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    (out / "table.md").write_text(table(results))
    return results
