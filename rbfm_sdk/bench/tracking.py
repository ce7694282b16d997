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

Each episode is scored by :mod:`rbfm_sdk.bench.tracking_metrics` (the paper's failure
criteria, root-relative and absolute MPJPE, drift, survival, with 95 % intervals).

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

from rbfm_sdk.bench.records import write_json
from rbfm_sdk.bench.tracking_metrics import (
    DRIFT_FAIL_M,
    FALL_HEIGHT_M,
    LEAD_IN_S,
    MPJPE_FAIL_MM,
    BodyFK,
    aggregate,
    frame_errors,
    table,
    tracking_metrics,
)
from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.motion import FPS
from rbfm_sdk.runtime.run_config import Push

__all__ = ["DRIFT_FAIL_M", "FALL_HEIGHT_M", "LEAD_IN_S", "MPJPE_FAIL_MM", "TAIL_S", "BodyFK",
           "MotionCase", "TrackerChoice", "aggregate", "frame_errors", "load_cases",
           "model_source", "motion_files", "parse_trackers", "run_episodes", "run_suite",
           "table", "tracking_metrics"]

#: the run past the motion's last frame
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
    """The runtime's model source for ``choice`` on ``bundle`` (a ``BundleModels``), as a
    :class:`TrackerOnly`: open-loop episodes need no planner."""
    if choice.kind == "bundle":
        return TrackerOnly(source=bundle)
    if choice.kind == "pd":
        from rbfm_sdk.bench.pd_tracker import PDModels

        return TrackerOnly(source=PDModels(bundle=bundle))
    from rbfm_sdk.runtime.models_source import SpecTrackerModels

    assert choice.spec is not None
    return TrackerOnly(source=SpecTrackerModels(bundle=bundle, spec=choice.spec,
                                                model=choice.model))


class _NoPlanner:
    """The planner of :class:`TrackerOnly`: a reference episode never asks it to plan."""

    prefix_len, chunk_len, text_dim = 20, 40, 0

    def plan(self, prefix_h: np.ndarray, text_emb: np.ndarray | None,
             target_h: np.ndarray | None, seed: int = 0) -> np.ndarray:
        raise AssertionError("the tracking suite plays references: nothing plans")


@dataclass(frozen=True, kw_only=True)
class TrackerOnly:
    """``source``'s tracker with no planner loaded (the batched engine loads one planner
    per engine; the demo bundle's took 15-43 s on the loaded 2-core machine, for nothing
    in an open-loop episode). Picklable."""

    source: Any

    @property
    def path(self) -> str | None:
        return getattr(self.source, "path", None)

    @property
    def engine(self) -> str | None:
        return getattr(self.source, "engine", None)

    def load_planner(self) -> tuple[Any, None]:
        return _NoPlanner(), None

    def load_tracker(self) -> Any:
        return self.source.load_tracker()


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


# --------------------------------------------------------------------------- records and runs


def push_row(case: MotionCase) -> dict[str, Any] | None:
    p = case.push
    return None if p is None else {"t_s": p.t_s, "body": p.body, "force_n": list(p.force_n)}


def record_key(choice: TrackerChoice, case: MotionCase, *, bundle: str, engine: str,
               exact: bool, fps: float | None, quat_order: str | None,
               bundle_sha256: str | None = None) -> dict[str, Any]:
    """What an episode's result depends on; a record is reused only if its key is equal.
    ``bundle_sha256``: the bundle's ``manifest.json`` (which pins its model files), for the
    ``bundle`` row: a candidate re-exported into the same directory reruns."""
    return {"suite": "tracking", "tracker": choice.name, "kind": choice.kind,
            "spec": choice.spec, "model_sha256": choice.model_sha256,
            "bundle_sha256": bundle_sha256 if choice.kind == "bundle" else None,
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
              log: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """The whole suite: every motion of ``motions`` under every tracker, records in
    ``out/episodes`` (resumed), ``out/results.json`` and ``out/table.md``; the results."""
    def say(msg: str) -> None:
        if log is not None:
            log(msg)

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
    from rbfm_sdk.hashing import sha256_file

    manifest = sha256_file(Path(bundle.path) / "manifest.json")
    results["config"]["bundle_sha256"] = manifest
    for choice in trackers:
        def key(c: MotionCase, choice: TrackerChoice = choice) -> dict[str, Any]:
            return record_key(choice, c, bundle=bundle.path, engine=bundle.engine,
                              exact=exact, fps=fps, quat_order=quat_order,
                              bundle_sha256=manifest)

        rows: dict[int, dict[str, Any]] = {}
        for c in cases:
            row = load_record(record_path(out, choice.name, c.index), key(c))
            if row is not None:
                rows[c.index] = row
        todo = [c for c in cases if c.index not in rows]
        if len(rows):
            say(f"{choice.name}: {len(rows)} episodes already recorded in "
                f"{out / 'episodes' / choice.name}: skipped")
        stats: dict[str, Any] = {"ran": 0, "wall_s": 0.0}
        if todo:
            def save(c: MotionCase, ep: Any, choice: TrackerChoice = choice,
                     rows: dict[int, dict[str, Any]] = rows) -> None:
                m = tracking_metrics(ep.recorder.arrays(), ep.recorder.events, fk,
                                     c.n_frames)
                row = {"index": c.index, "motion": c.name, "push": push_row(c),
                       "final_mode": ep.summary.get("final_mode"), **m}
                write_json(record_path(out, choice.name, c.index),
                           {"key": key(c), "row": row})
                rows[c.index] = row

            stats = run_episodes(model_source(choice, bundle), todo, exact=exact,
                                 on_episode=save)
            say(f"{choice.name}: {stats['ran']} episodes in {stats['wall_s']:.1f} s "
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
