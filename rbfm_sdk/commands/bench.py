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

This module is the verb (its flags, their checks, the run and what it prints); the rest is
in :mod:`rbfm_sdk.bench`: the job every share gets (``job``), a share's episodes (``share``),
where the shares run (``executor``), the record store (``records``), the progress
(``progress``) and ``results.json`` (``results``).

The tracker evaluation (``--suite tracking``, :mod:`rbfm_sdk.bench.tracking`): every motion
file of a directory tracked open loop, with a push on half of them, under each tracker of
``--trackers`` (``bundle``: ``--bundle DIR``'s tracker, e.g. a candidate's; ``pd``: the
reference joints straight to the joint PD; a spec policy such as ``twist2`` with
``--tracker-model PATH``), scored by the paper's criteria (appendix "Metrics")::

    rbfm-sdk bench --suite tracking --motions DIR --trackers bundle,twist2,pd \
        --tracker-model twist2_1017_20k.onnx --out runs/tracking
"""

from __future__ import annotations

import argparse

from rbfm_sdk.bench.job import BenchJob, BundleChoice, encode_texts
from rbfm_sdk.bench.progress import MILLI, progress_bar

__all__ = ["HELP", "MILLI", "add_arguments", "check_bundle", "encode_texts", "parse_variants",
           "progress_bar", "run"]

HELP = "evaluate many episodes together (batched lockstep engine): success, falls, MPJPE"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--suite", choices=("system", "tracking"), default="system",
                        help="system (default): closed-loop and open-loop systems on the "
                             "shipped prompts; tracking: the tracker evaluation, every "
                             "motion of --motions DIR tracked open loop under each of "
                             "--trackers")
    parser.add_argument("--motions", default=None, metavar="DIR",
                        help="--suite tracking: the directory of motion files (LAFAN1 CSV, "
                             "GMR pkl, BeyondMimic npz, corpus npz; searched recursively)")
    parser.add_argument("--trackers", default="bundle,pd", metavar="LIST",
                        help="--suite tracking: comma-separated rows: bundle (the bundle's "
                             "tracker), pd (reference joints to the joint PD, no policy), "
                             "or a spec policy (e.g. twist2, or a YAML path); default "
                             "bundle,pd")
    parser.add_argument("--tracker-model", default=None, metavar="PATH",
                        help="--suite tracking: your copy of the spec policy's model file "
                             "(sha256 checked against the spec)")
    parser.add_argument("--fps", type=float, default=None, metavar="N",
                        help="--suite tracking: the motion files' frame rate, where they "
                             "do not say (or say wrong)")
    parser.add_argument("--quat-order", choices=("wxyz", "xyzw"), default=None,
                        help="--suite tracking: the files' root quaternion order")
    parser.add_argument("--split", choices=("train", "val", "test"), default=None,
                        help="--suite tracking with a corpus directory as --motions: only "
                             "the motions of this split (test: the held-out split of "
                             "train corpus --verify); default: all")
    parser.add_argument("--episodes", type=int, default=None, metavar="N",
                        help="episodes per system (default: 8; --suite tracking: one per "
                             "motion file)")
    parser.add_argument("--systems", default="closed,open",
                        help="comma-separated, or 'all': closed (the closed loop), open (the "
                             "planner's own rollout tracked open loop), latest / act / "
                             "crossfade (the closed loop with that chunk ensemble), n-buf=5 / "
                             "n-buf=20 (with that replan threshold), no-ego-reset (planning "
                             "in the episode's start frame); default: closed,open")
    parser.add_argument("--seed", type=int, default=0, help="first seed (default: 0)")
    parser.add_argument("--duration", type=float, default=None, metavar="S",
                        help="seconds per episode (default: 10; --suite tracking: each "
                             "motion's own)")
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
    parser.add_argument("--pushes", action=argparse.BooleanOptionalAction, default=True,
                        help="a 100 N, 0.1 s push per episode (--suite tracking: on half "
                             "the episodes, drawn from --seed); default on")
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


def _systems(args: argparse.Namespace) -> tuple[list[str], dict[str, str]]:
    """``--systems`` and ``--variant`` checked: the built-in systems and the variants'
    directories by name; a :class:`ConfigError` naming the flag otherwise."""
    from rbfm_sdk.bench.suite import SYSTEMS
    from rbfm_sdk.errors import ConfigError

    systems = [s.strip() for s in args.systems.split(",") if s.strip()]
    if systems == ["all"]:
        systems = list(SYSTEMS)
    bad = [s for s in systems if s not in SYSTEMS]
    if bad or not systems or len(set(systems)) != len(systems):
        raise ConfigError(f"--systems {args.systems!r}: valid: {', '.join(SYSTEMS)}, or all "
                          "(each at most once)")
    variant_dirs = parse_variants(args.variant, systems)
    if args.episodes is None:
        args.episodes = 8
    if args.duration is None:
        args.duration = 10.0
    if args.episodes < 1:
        raise ConfigError(f"--episodes {args.episodes}: must be >= 1")
    if not args.duration > 0:
        raise ConfigError(f"--duration {args.duration}: must be > 0")
    if args.workers < 1:
        raise ConfigError(f"--workers {args.workers}: must be >= 1")
    return systems, variant_dirs


def run(args: argparse.Namespace) -> int:
    import json
    import time
    from dataclasses import asdict, replace
    from pathlib import Path

    from rbfm_sdk.bench.executor import execute, import_ray
    from rbfm_sdk.bench.plots import write_plots
    from rbfm_sdk.bench.records import load_record
    from rbfm_sdk.bench.results import system_results
    from rbfm_sdk.bench.suite import table
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.runner import resolve_bundle

    if args.suite == "tracking":
        return _run_tracking(args)
    for flag, given in (("--motions", args.motions), ("--tracker-model", args.tracker_model),
                        ("--fps", args.fps), ("--quat-order", args.quat_order),
                        ("--split", args.split)):
        if given is not None:
            raise ConfigError(f"{flag} belongs to --suite tracking")
    systems, variant_dirs = _systems(args)
    if args.ray is not None:
        import_ray()  # refused before any episode runs
    t0 = time.perf_counter()
    out = Path(args.out)
    models = resolve_bundle(args.bundle, engine=args.engine)
    variants = {}
    for name, path in variant_dirs.items():
        vpath, vengine = check_bundle(name, path, args.engine)
        variants[name] = BundleChoice(bundle=vpath, engine=vengine)
    systems += list(variants)
    job = BenchJob(out=str(out.resolve()), episodes=args.episodes, seed=args.seed,
                   pushes=args.pushes, duration_s=args.duration, bundle=models.path,
                   engine=models.engine, exact=args.exact, variants=variants)
    todo = job.cases()
    pending = [(s, c.index) for s in systems for c in todo
               if load_record(job, s, c) is None]
    skipped = len(systems) * len(todo) - len(pending)
    if skipped:
        print(f"{skipped} episodes already recorded in {out / 'episodes'}: skipped",
              flush=True)
    waiting = {i for _, i in pending}
    job = replace(job, texts=encode_texts(models, [c for c in todo if c.index in waiting]))
    shares = []
    if pending:
        bar = progress_bar(len(pending))
        try:
            shares = execute(job, pending, args.workers, args.ray, bar.update)
        finally:
            bar.close()
    for system in systems:
        ran = [sh[system] for sh in shares if system in sh]
        if ran:
            print(f"{system}: {sum(st['ran'] for st in ran)} episodes in "
                  f"{max(st['wall_s'] for st in ran):.1f} s", flush=True)
    results: dict = {"config": {"episodes": args.episodes, "systems": systems,
                                "seed": args.seed, "duration_s": args.duration,
                                "pushes": job.pushes, "bundle": models.path,
                                "engine": models.engine, "exact": args.exact,
                                "workers": args.workers, "ray": args.ray,
                                "variants": {n: asdict(v) for n, v in variants.items()}},
                     "systems": {s: system_results(job, s, todo, shares) for s in systems}}
    results["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    md = table(results)
    (out / "table.md").write_text(md)
    write_plots(results, out)
    print(md, end="")
    return 0


def _run_tracking(args: argparse.Namespace) -> int:
    """``--suite tracking``: :func:`rbfm_sdk.bench.tracking.run_suite` with the flags
    checked (the system suite's own flags refused by name)."""
    import time

    from rbfm_sdk.bench.tracking import parse_trackers, run_suite, table
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.runner import resolve_bundle

    if not args.motions:
        raise ConfigError("--suite tracking needs --motions DIR (a directory of motion files)")
    for flag, bad in (("--episodes", args.episodes is not None),
                      ("--duration", args.duration is not None),
                      ("--variant", bool(args.variant)), ("--workers", args.workers != 1),
                      ("--ray", args.ray is not None),
                      ("--systems", args.systems != "closed,open")):
        if bad:
            raise ConfigError(f"{flag} is not an option of --suite tracking (one episode "
                              "per motion file, its own length; rows: --trackers; "
                              "candidate tracker: --bundle DIR)")
    t0 = time.perf_counter()
    trackers = parse_trackers(args.trackers, args.tracker_model)
    bundle = resolve_bundle(args.bundle, engine=args.engine, preload_text=False)
    results = run_suite(motions=args.motions, out=args.out, trackers=trackers, bundle=bundle,
                        seed=args.seed, pushes=args.pushes, exact=args.exact, fps=args.fps,
                        quat_order=args.quat_order, split=args.split,
                        log=lambda m: print(m, flush=True))
    print(table(results), end="")
    print(f"wall {time.perf_counter() - t0:.1f} s")
    return 0
