"""``rbfm-sdk bench``: many closed-loop (and baseline, and ablation) episodes on the batched
engine.

    rbfm-sdk bench --episodes 16 --systems closed,open --seed 0 --out runs/bench
    rbfm-sdk bench --episodes 16 --systems all --workers 2 --exact --out runs/bench
    rbfm-sdk bench --episodes 16 --systems closed --variant no-rollout=bundles/nr --out DIR
    rbfm-sdk bench --episodes 64 --systems all --workers 2 --ray --exact --out DIR

Writes ``DIR/results.json`` (every episode's metrics, the aggregates with their 95 %
intervals, the config, each system's bundle and the sha256 of its manifest, which pins its
model files), ``DIR/table.md`` and the plots ``DIR/success_falls.png`` and
``DIR/survival.png``; systems and metrics: :mod:`rbfm_sdk.bench.suite`, intervals:
:mod:`rbfm_sdk.bench.stats`, plots: :mod:`rbfm_sdk.bench.plots`.

Planner variants: ``--variant NAME=DIR`` (repeatable) adds the system ``NAME``: ``closed``
with the planner and tracker of the bundle at ``DIR`` (e.g. one trained without
self-rollout or without the temporal losses), on the same episodes and seeds as the others;
it is named ``NAME`` in results.json and table.md and its records go to
``DIR/episodes/NAME/``. An option of its own rather than a ``--systems`` entry: a path may
hold commas, and ``--systems`` stays a fixed list of names. Every variant's bundle is loaded
(planner, tracker, text table) before any episode runs; one that does not load is refused
with its path and the problem.

Scale-out: ``--workers W`` splits the pending episodes round-robin into W shares (each a
part of every system), run in W local processes; ``--ray [ADDRESS]`` runs the same shares as
Ray tasks (one CPU each) on the cluster at ADDRESS, or, without it, on a local Ray instance
of W CPUs that the bench starts and shuts down (extra ``rbfm-sdk[ray]``; Ray is imported
only then). A Ray node needs this SDK and the bundle at the same paths (e.g. one image or a
shared file system); records come back to the driver through a queue and it writes them, so
only the driver needs DIR (the open-loop references go to DIR/references as seen by the
node). Every share's finished episodes and progress reach the parent as they happen; the
progress bar (stderr, only on a terminal) counts episodes, a running one by the share of
its duration stepped, and gives the ETA.

Resumable: each episode's result is written to ``DIR/episodes/SYSTEM/NNN.json`` as soon as
it ends, with the key it was run under (system, prompt — kind, text, script, target —, seed,
push, duration, bundle, engine, batching, ensemble and replan settings); a later run into
the same ``DIR`` skips every episode whose record has the same key, so a killed bench picks
up where it stopped. Episodes are drawn from the held-out prompt set the SDK ships
(:data:`rbfm_sdk.bench.suite.PROMPTS`: texts, timed scripts, static and moving targets).

Batching and equality: with the default batching an episode's float32 tracker calls are
stacked with whichever episodes run beside it, and a batched matmul may round the last bit
differently (:mod:`rbfm_sdk.bench.engine`); the closed loop carries that on. So an episode
re-run alone (resume) or in another worker's batch is a valid run but not bit-identical to
the first. ``--exact`` makes one call per episode (slower): then every episode is the
``rbfm-sdk run --lockstep`` run of its config, and a resumed or ``--workers W`` bench gives
exactly the results of one uninterrupted ``--workers 1`` run.
"""

from __future__ import annotations

import argparse
from typing import Any

HELP = "evaluate many episodes together (batched lockstep engine): success, falls, MPJPE"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=8, metavar="N",
                        help="episodes per system (default: 8)")
    parser.add_argument("--systems", default="closed,open",
                        help="comma-separated, or 'all': closed (the closed loop), open (the "
                             "planner's own rollout tracked open loop), latest / act / "
                             "crossfade (the closed loop with that chunk ensemble), n-buf=5 / "
                             "n-buf=20 (with that replan threshold), no-ego-reset (planning "
                             "in the episode's start frame); default: closed,open")
    parser.add_argument("--seed", type=int, default=0, help="first seed (default: 0)")
    parser.add_argument("--duration", type=float, default=10.0, metavar="S",
                        help="seconds per episode (default: 10)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="where results.json, table.md and the per-episode records go; "
                             "episodes already recorded there for the same config are skipped")
    parser.add_argument("--bundle", default=None,
                        help="model bundle directory (default: the shipped demo bundle)")
    parser.add_argument("--variant", action="append", default=[], metavar="NAME=DIR",
                        help="repeatable: add the system NAME, the closed loop with the "
                             "planner and tracker of the bundle at DIR (a planner variant), "
                             "on the same episodes and seeds")
    parser.add_argument("--engine", default="torchscript",
                        choices=("auto", "torchscript", "onnx"),
                        help="inference engine (default: torchscript, whose BFM tracker "
                             "takes a batch)")
    parser.add_argument("--no-pushes", action="store_true", help="no pushes")
    parser.add_argument("--workers", type=int, default=1, metavar="W",
                        help="local worker processes splitting the episodes (default: 1)")
    parser.add_argument("--ray", nargs="?", const="", default=None, metavar="ADDRESS",
                        help="run the workers' shares as Ray tasks: on the cluster at ADDRESS "
                             "(e.g. auto, or ray://host:10001), or without it on a local Ray "
                             "instance of --workers CPUs; needs the extra: "
                             'pip install "rbfm-sdk[ray]"')
    parser.add_argument("--exact", action="store_true",
                        help="one tracker call per episode (no batching): results independent "
                             "of which episodes run together, so resumed and --workers runs "
                             "equal a --workers 1 run bit for bit")


_VARIANT_NAME = r"[A-Za-z0-9][A-Za-z0-9_.+-]*"


def parse_variants(specs: list[str], systems: list[str]) -> dict[str, str]:
    """``--variant NAME=DIR`` options as ``{NAME: DIR}``: NAME must be a plain name (it is
    a directory under ``DIR/episodes/``), new, and not a built-in system's."""
    import re

    from rbfm_sdk.bench.suite import SYSTEMS
    from rbfm_sdk.errors import ConfigError

    out: dict[str, str] = {}
    for spec in specs:
        name, sep, path = spec.partition("=")
        if not sep or not path or not re.fullmatch(_VARIANT_NAME, name):
            raise ConfigError(f"--variant {spec!r}: expected NAME=DIR, NAME of letters, "
                              "digits and _.+- (it names the system and its directory)")
        if name in SYSTEMS or name in out or name in systems:
            raise ConfigError(f"--variant {spec!r}: the name {name!r} is taken (built-in "
                              f"systems: {', '.join(SYSTEMS)}; each variant once)")
        out[name] = path
    return out


def check_bundle(name: str, path: str, engine: str) -> tuple[str, str]:
    """Load variant ``name``'s bundle at ``path`` once (manifest, planner, tracker, text
    table) so that a broken one is refused before any episode runs; its resolved path and
    engine. :class:`ConfigError` naming the path and the problem otherwise."""
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.runner import BundleModels, resolve_bundle

    try:
        models = resolve_bundle(path, engine=engine)
        probe = BundleModels(path=models.path, engine=models.engine, preload_text=False)
        _, encoder = probe.load_planner()
        close = getattr(encoder, "close", None)
        if callable(close):
            close()
        probe.load_tracker()
    except Exception as exc:
        raise ConfigError(f"--variant {name}={path}: the bundle at {path} does not load: "
                          f"{type(exc).__name__}: {exc}") from exc
    return models.path, models.engine


def encode_texts(models: Any, todo: list[Any]) -> dict[str, list[float]]:
    """Every text the episodes ``todo`` command (texts and scripts), encoded once here
    with ``models``' encoder (its bundle's table answers the texts it knows), so that no
    worker loads the text encoder itself (~10 CPU-s each); plain lists, for the job."""
    from rbfm_sdk.runtime.commands import parse_script

    texts: set[str] = set()
    for c in todo:
        if c.text:
            texts.add(c.text)
        if c.script:
            texts.update(cmd.text for _, cmd in parse_script(c.script) if cmd.text)
    if not texts:
        return {}
    encoder = models.text_encoder()  # the encoder only: no planner loaded for this
    try:
        return {t: [float(v) for v in encoder.encode(t)] for t in sorted(texts)}
    finally:
        close = getattr(encoder, "close", None)
        if callable(close):
            close()


def _bundle_of(job: dict[str, Any], system: str) -> tuple[str, str]:
    """The bundle path and engine that ``system`` runs on."""
    v = job["variants"].get(system)
    return (job["bundle"], job["engine"]) if v is None else (v["bundle"], v["engine"])


def _key(job: dict[str, Any], system: str, case: Any) -> dict[str, Any]:
    """What an episode's result depends on; a record is reused only if its key is equal."""
    from pathlib import Path

    from rbfm_sdk.bench.suite import run_config

    ref = str(Path(job["out"]) / "references" / f"open_{case.index:03d}.npz")
    base = "closed" if system in job["variants"] else system
    cfg = run_config(base, case, job["duration_s"], ref if system == "open" else None)
    bundle, engine = _bundle_of(job, system)
    return {"system": system, "index": case.index, "kind": case.kind, "text": case.text,
            "script": case.script, "target": case.target, "seed": case.seed,
            "push": _push(case), "duration_s": job["duration_s"], "bundle": bundle,
            "engine": engine, "exact": job["exact"],
            "ensemble": repr(cfg.ensemble), "replan": repr(cfg.replan)}


def _push(case: Any) -> dict[str, Any] | None:
    return None if case.push is None else {"t_s": case.push.t_s, "body": case.push.body,
                                           "force_n": list(case.push.force_n)}


def _record_path(job: dict[str, Any], system: str, index: int) -> Any:
    from pathlib import Path

    return Path(job["out"]) / "episodes" / system / f"{index:03d}.json"


def _load_record(job: dict[str, Any], system: str, case: Any) -> dict[str, Any] | None:
    """The recorded row of this episode, if one was written under the same key."""
    import json

    path = _record_path(job, system, case.index)
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if rec.get("key") != json.loads(json.dumps(_key(job, system, case))):
        return None
    row: dict[str, Any] = rec["row"]
    return row


MILLI = 1000  # progress counts thousandths of an episode


class _Progress:
    """One engine batch's progress, sent through ``report`` with every finished episode's
    record, and in between every tenth of an episode's ticks or every 0.5 s, whichever
    comes first (so the number of updates does not depend on how fast the machine is): in
    episodes, an episode still running counted by the share of its duration stepped (at
    most 0.99 until it ends), so the bar moves between the batch's ends and its ETA is one
    of simulated time."""

    STEPS_PER_EPISODE = 10  # updates between an episode's start and its end, at least

    def __init__(self, report: Any, n: int, ticks_per_episode: float) -> None:
        import time

        self._time = time.monotonic
        self.report, self.n, self.tpe = report, n, max(1.0, ticks_per_episode)
        self._every = max(1, int(self.tpe) // self.STEPS_PER_EPISODE)
        self.done, self.ticks, self.sent, self._last = 0, 0, 0, self._time()
        self._last_tick = 0

    def value(self) -> int:
        """Progress in thousandths of an episode (integers: they add up exactly)."""
        return MILLI * self.done + int((self.n - self.done) * MILLI
                                       * min(self.ticks / self.tpe, 0.99))

    def tick(self, ticks: int) -> None:
        self.ticks = ticks
        if ticks - self._last_tick >= self._every or self._time() - self._last >= 0.5:
            self.send()

    def send(self, **msg: Any) -> None:
        v = self.value()
        self.report({"progress": v - self.sent, **msg})
        self.sent, self._last, self._last_tick = v, self._time(), self.ticks


_REPORT: Any = None  # a worker process's queue to the parent (set by _init_worker)


def _init_worker(queue: Any) -> None:
    global _REPORT
    _REPORT = queue.put


def _run_share(job: dict[str, Any], tasks: list[tuple[str, int]],
               report: Any = None) -> dict[str, dict[str, Any]]:
    """Run ``tasks`` (system, episode index), one engine batch per system. Each finished
    episode goes to ``report`` at once as ``{"system", "index", "record", "progress"}``
    (the parent writes the record: the workers need no access to DIR's file system), and
    progress in between as ``{"progress"}`` (:class:`_Progress`); ``report``: a callable
    (in-process), else the worker process's queue (:func:`_init_worker`). Module-level so
    that a spawned process or a Ray task can run it; returns per-system counts (episodes
    run, wall seconds, tracker calls and rows)."""
    import os
    import time
    from dataclasses import replace
    from pathlib import Path

    import numpy as np

    os.environ.setdefault("MUJOCO_GL", "egl")
    from rbfm_sdk.bench.engine import BatchedEngine, Episode
    from rbfm_sdk.bench.suite import (
        episode_metrics,
        open_loop_reference,
        reach_metrics,
        run_config,
        write_reference,
    )
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.g1_model import build_model
    from rbfm_sdk.kinematics import TrackedBodies
    from rbfm_sdk.runtime.runner import resolve_bundle

    report = report if report is not None else _REPORT
    assert report is not None, "_run_share: no report callable and no worker queue"
    out = Path(job["out"])
    todo = _cases(job)
    engines: dict[tuple[str, str], BatchedEngine] = {}  # one per bundle, loaded once
    fk = TrackedBodies(build_model(load_robot_config()))  # the engines' robot (default)
    stats: dict[str, dict[str, Any]] = {}
    for system in dict.fromkeys(s for s, _ in tasks):
        bundle, engine_name = _bundle_of(job, system)
        engine = engines.get((bundle, engine_name))
        if engine is None:  # the texts come encoded (job["texts"]): no encoder loads here
            models = replace(resolve_bundle(bundle, engine=engine_name, preload_text=False),
                             texts={t: np.asarray(e, dtype=np.float32)
                                    for t, e in job["texts"].items()})
            engine = engines[(bundle, engine_name)] = BatchedEngine(
                models, batch_models=not job["exact"])
            engine._load(1)
        assert engine._pool is not None
        base = "closed" if system in job["variants"] else system
        mine = [todo[i] for s, i in tasks if s == system]
        configs = []
        for c in mine:
            ref = None
            if system == "open":
                server = engine._pool.server
                frames = open_loop_reference(server.planner, server.encoder, engine.robot,
                                             c, job["duration_s"])
                ref = write_reference(out / "references", f"open_{c.index:03d}", frames)
            configs.append(run_config(base, c, job["duration_s"], ref))
        progress = _Progress(report, len(mine), job["duration_s"] / engine.robot.control_dt_s)

        def save(i: int, ep: Episode, system: str = system, mine: list = mine,
                 engine: BatchedEngine = engine, progress: _Progress = progress) -> None:
            c = mine[i]
            m = episode_metrics(ep.recorder.arrays(), ep.recorder.events, fk,
                                job["duration_s"], engine.robot.control_dt_s, ep.seams)
            row = {"index": c.index, "kind": c.kind, "text": c.text, "script": c.script,
                   "target": c.target, "seed": c.seed, "push": _push(c),
                   "final_mode": ep.summary.get("final_mode"), **m,
                   **reach_metrics(ep.summary)}
            progress.done += 1
            progress.send(system=system, index=c.index,
                          record={"key": _key(job, system, c), "row": row})

        ts = time.perf_counter()
        engine.run(configs, on_episode=save, on_tick=progress.tick)
        wall = time.perf_counter() - ts
        stats[system] = {"ran": len(mine), "wall_s": wall,
                         "tracker_calls": dict(engine.stats.tracker_calls),
                         "tracker_rows": dict(engine.stats.tracker_rows)}
    return stats


def _write_record(job: dict[str, Any], msg: dict[str, Any]) -> None:
    """Write a finished episode's record (a killed run leaves no half-written one)."""
    import json
    import os

    path = _record_path(job, msg["system"], msg["index"])
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(msg["record"]) + "\n")
    os.replace(tmp, path)


def _split(pending: list[tuple[str, int]], n: int) -> list[list[tuple[str, int]]]:
    """Round-robin per system, so that every share gets a part of every system."""
    split: list[list[tuple[str, int]]] = [[] for _ in range(n)]
    for i, task in enumerate(pending):
        split[i % n].append(task)
    return [share for share in split if share]


def progress_bar(episodes: int, file: Any = None) -> Any:
    """The bench's progress bar, counted in thousandths of an episode (:data:`MILLI`;
    ``update`` takes integers), shown in episodes (fractions: episodes under way) with the
    elapsed time and ETA, on stderr; off where that is not a terminal (``disable=None``),
    so logs of a redirected run get no bar lines."""
    import sys

    from tqdm import tqdm

    return tqdm(total=MILLI * episodes, file=file if file is not None else sys.stderr,
                disable=None, unit="episode", unit_scale=1.0 / MILLI, mininterval=0.5,
                smoothing=0.1,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total} episodes "
                           "[{elapsed}<{remaining}]", desc="bench")


def _execute(job: dict[str, Any], pending: list[tuple[str, int]], workers: int,
             ray_address: str | None) -> list[dict[str, dict[str, Any]]]:
    """Run ``pending`` in-process, on ``workers`` local processes or on Ray, writing each
    episode's record as it arrives and moving the progress bar; the shares' counts."""
    import multiprocessing
    import queue as queue_mod
    import time

    received, moved = 0, 0
    total = MILLI * len(pending)
    bar = progress_bar(len(pending))

    def handle(msg: dict[str, Any]) -> None:
        nonlocal received, moved
        if "record" in msg:
            _write_record(job, msg)
            received += 1
        moved += msg["progress"]
        to = total if received == len(pending) else min(moved, total - 1)
        if to > bar.n:
            bar.update(to - bar.n)

    def drain(get_batch: Any, finished: Any, results: Any) -> list[dict[str, dict[str, Any]]]:
        """Handle messages until every share has returned and every record has come."""
        deadline = None
        while True:
            for msg in get_batch():
                handle(msg)
            if finished():
                shares = results()  # raises a share's error
                if received >= len(pending):
                    return shares
                deadline = deadline or time.monotonic() + 30.0
                if time.monotonic() > deadline:  # cannot happen unless a queue lost data
                    raise RuntimeError(f"bench: {len(pending) - received} episode records "
                                       "never arrived from the workers")

    try:
        if ray_address is not None:
            return _execute_ray(job, pending, workers, ray_address, drain)
        if workers == 1:
            return [_run_share(job, pending, handle)]
        from concurrent.futures import ProcessPoolExecutor

        ctx = multiprocessing.get_context("spawn")
        q = ctx.Queue()

        def get_batch() -> list[dict[str, Any]]:
            try:
                out = [q.get(timeout=0.2)]
            except queue_mod.Empty:
                return []
            while True:
                try:
                    out.append(q.get_nowait())
                except queue_mod.Empty:
                    return out

        with ProcessPoolExecutor(workers, mp_context=ctx, initializer=_init_worker,
                                 initargs=(q,)) as pool:
            futures = [pool.submit(_run_share, job, share) for share in _split(pending,
                                                                                  workers)]
            return drain(get_batch, lambda: all(f.done() for f in futures),
                         lambda: [f.result() for f in futures])
    finally:
        bar.close()


def _execute_ray(job: dict[str, Any], pending: list[tuple[str, int]], workers: int,
                 address: str, drain: Any) -> list[dict[str, dict[str, Any]]]:
    """``--ray``: the shares as Ray tasks (one CPU each) on the cluster at ``address``, or
    on a local instance of ``workers`` CPUs started here (``address`` empty) and shut down
    after; an instance already initialised in this process is used as it is. Messages come
    back through a :class:`ray.util.queue.Queue`."""
    ray = import_ray()
    from ray.util.queue import Queue

    started = False
    if not ray.is_initialized():
        if address:
            ray.init(address=address, log_to_driver=False)
        else:
            ray.init(num_cpus=workers, include_dashboard=False, log_to_driver=False)
        started = True
    try:
        q = Queue()
        task = ray.remote(num_cpus=1)(_ray_share)
        refs = [task.remote(job, share, q) for share in _split(pending, workers)]

        def get_batch() -> list[dict[str, Any]]:
            ray.wait(refs, num_returns=len(refs), timeout=0.2)
            return list(q.get_nowait_batch(q.qsize()))

        def finished() -> bool:
            return len(ray.wait(refs, num_returns=len(refs), timeout=0)[0]) == len(refs)

        return drain(get_batch, finished, lambda: ray.get(refs))
    finally:
        if started:
            ray.shutdown()


def import_ray() -> Any:
    """The ``ray`` module (imported only for ``--ray``), or a :class:`ConfigError` naming
    the extra to install."""
    from rbfm_sdk.errors import ConfigError

    try:
        import ray
    except ImportError as exc:
        raise ConfigError(f"--ray: Ray is not installed ({exc}); install the extra: "
                          'pip install "rbfm-sdk[ray]"') from exc
    return ray


def _ray_share(job: dict[str, Any], tasks: list[tuple[str, int]],
               queue: Any) -> dict[str, dict[str, Any]]:
    """A Ray task: :func:`_run_share` reporting through the driver's queue."""
    return _run_share(job, tasks, queue.put)


def _cases(job: dict[str, Any]) -> list[Any]:
    from rbfm_sdk.bench.suite import cases

    return cases(job["episodes"], job["seed"], pushes=job["pushes"],
                 duration_s=job["duration_s"])


def run(args: argparse.Namespace) -> int:
    import json
    import time
    from pathlib import Path

    from rbfm_sdk.bench.plots import write_plots
    from rbfm_sdk.bench.suite import SYSTEMS, aggregate, cases, table
    from rbfm_sdk.bundle import sha256_file
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.runner import resolve_bundle

    systems = [s.strip() for s in args.systems.split(",") if s.strip()]
    if systems == ["all"]:
        systems = list(SYSTEMS)
    bad = [s for s in systems if s not in SYSTEMS]
    if bad or not systems or len(set(systems)) != len(systems):
        raise ConfigError(f"--systems {args.systems!r}: valid: {', '.join(SYSTEMS)}, or all "
                          "(each at most once)")
    variant_dirs = parse_variants(args.variant, systems)
    if args.episodes < 1:
        raise ConfigError(f"--episodes {args.episodes}: must be >= 1")
    if not args.duration > 0:
        raise ConfigError(f"--duration {args.duration}: must be > 0")
    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: must be >= 1")
    if args.ray is not None:
        import_ray()  # refused before any episode runs
    t0 = time.perf_counter()
    out = Path(args.out)
    models = resolve_bundle(args.bundle, engine=args.engine)
    variants = {}
    for name, path in variant_dirs.items():
        vpath, vengine = check_bundle(name, path, args.engine)
        variants[name] = {"bundle": vpath, "engine": vengine}
    systems += list(variants)
    job = {"out": str(out.resolve()), "episodes": args.episodes, "seed": args.seed,
           "pushes": not args.no_pushes, "duration_s": args.duration, "bundle": models.path,
           "engine": models.engine, "exact": args.exact, "variants": variants}
    todo = cases(args.episodes, args.seed, pushes=job["pushes"], duration_s=args.duration)
    pending = [(s, c.index) for s in systems for c in todo
               if _load_record(job, s, c) is None]
    skipped = len(systems) * len(todo) - len(pending)
    if skipped:
        print(f"{skipped} episodes already recorded in {out / 'episodes'}: skipped",
              flush=True)
    waiting = {i for _, i in pending}
    job["texts"] = encode_texts(models, [c for c in todo if c.index in waiting])
    shares = _execute(job, pending, args.workers, args.ray) if pending else []
    for system in systems:
        ran = [sh[system] for sh in shares if system in sh]
        if ran:
            print(f"{system}: {sum(st['ran'] for st in ran)} episodes in "
                  f"{max(st['wall_s'] for st in ran):.1f} s", flush=True)
    results: dict = {"config": {"episodes": args.episodes, "systems": systems,
                                "seed": args.seed, "duration_s": args.duration,
                                "pushes": job["pushes"], "bundle": models.path,
                                "engine": models.engine, "exact": args.exact,
                                "workers": args.workers, "ray": args.ray,
                                "variants": variants},
                     "systems": {}}
    for system in systems:
        rows = []
        for c in todo:
            row = _load_record(job, system, c)
            if row is None:
                raise ConfigError(f"bench: no record of {system} episode {c.index} after the "
                                  f"run ({_record_path(job, system, c.index)})")
            rows.append(row)
        ran = [sh[system] for sh in shares if system in sh]
        calls: dict[str, int] = {}
        rows_n: dict[str, int] = {}
        for st in ran:
            for k, v in st["tracker_calls"].items():
                calls[k] = calls.get(k, 0) + v
            for k, v in st["tracker_rows"].items():
                rows_n[k] = rows_n.get(k, 0) + v
        bundle, engine_name = _bundle_of(job, system)
        results["systems"][system] = {
            "bundle": bundle, "engine": engine_name,
            "bundle_sha256": sha256_file(Path(bundle) / "manifest.json"),
            "variant_of": "closed" if system in variants else None,
            "aggregate": aggregate(rows), "episodes": rows,
            "ran": sum(st["ran"] for st in ran),
            "wall_s": round(sum(st["wall_s"] for st in ran), 2),
            "tracker_calls": calls, "tracker_rows": rows_n}
    results["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    md = table(results)
    (out / "table.md").write_text(md)
    write_plots(results, out)
    print(md, end="")
    return 0
