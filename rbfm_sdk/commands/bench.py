"""``rbfm-sdk bench``: many closed-loop (and baseline) episodes on the batched engine.

    rbfm-sdk bench --episodes 16 --systems closed,open --seed 0 --out runs/bench

Writes ``DIR/results.json`` (every episode's metrics, the aggregates, the config) and
``DIR/table.md``; systems and metrics: :mod:`rbfm_sdk.bench.suite`.
"""

from __future__ import annotations

import argparse

HELP = "evaluate many episodes together (batched lockstep engine): success, falls, MPJPE"


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--episodes", type=int, default=8, metavar="N",
                        help="episodes per system (default: 8)")
    parser.add_argument("--systems", default="closed,open",
                        help="comma-separated: closed (the closed loop), open (the planner's "
                             "own rollout tracked open loop); default: closed,open")
    parser.add_argument("--seed", type=int, default=0, help="first seed (default: 0)")
    parser.add_argument("--duration", type=float, default=10.0, metavar="S",
                        help="seconds per episode (default: 10)")
    parser.add_argument("--out", required=True, metavar="DIR",
                        help="where results.json and table.md go")
    parser.add_argument("--bundle", default=None,
                        help="model bundle directory (default: the shipped demo bundle)")
    parser.add_argument("--engine", default="torchscript",
                        choices=("auto", "torchscript", "onnx"),
                        help="inference engine (default: torchscript, whose BFM tracker "
                             "takes a batch)")
    parser.add_argument("--no-pushes", action="store_true", help="no pushes")


def run(args: argparse.Namespace) -> int:
    import json
    import os
    import time
    from pathlib import Path

    os.environ.setdefault("MUJOCO_GL", "egl")
    from rbfm_sdk.bench.engine import BatchedEngine
    from rbfm_sdk.bench.suite import (
        SYSTEMS,
        aggregate,
        cases,
        episode_metrics,
        open_loop_reference,
        run_config,
        table,
        write_reference,
    )
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.runner import resolve_bundle

    systems = [s.strip() for s in args.systems.split(",") if s.strip()]
    bad = [s for s in systems if s not in SYSTEMS]
    if bad or not systems:
        raise ConfigError(f"--systems {args.systems!r}: valid: {', '.join(SYSTEMS)}")
    if args.episodes < 1:
        raise ConfigError(f"--episodes {args.episodes}: must be >= 1")
    if not args.duration > 0:
        raise ConfigError(f"--duration {args.duration}: must be > 0")
    t0 = time.perf_counter()
    out = Path(args.out)
    models = resolve_bundle(args.bundle, engine=args.engine)
    engine = BatchedEngine(models)
    engine._load(1)
    assert engine._pool is not None
    from rbfm_sdk.g1_model import build_model
    from rbfm_sdk.kinematics import TrackedBodies

    fk = TrackedBodies(build_model(engine.robot))
    todo = cases(args.episodes, args.seed, pushes=not args.no_pushes,
                 duration_s=args.duration)
    results: dict = {"config": {"episodes": args.episodes, "systems": systems,
                                "seed": args.seed, "duration_s": args.duration,
                                "pushes": not args.no_pushes, "bundle": models.path,
                                "engine": models.engine},
                     "systems": {}}
    for system in systems:
        configs = []
        for c in todo:
            ref = None
            if system == "open":
                server = engine._pool.server
                frames = open_loop_reference(server.planner, server.encoder, engine.robot,
                                             c.text, c.seed, args.duration)
                ref = write_reference(out / "references", f"open_{c.index:03d}", frames)
            configs.append(run_config(system, c, args.duration, ref))
        ts = time.perf_counter()
        episodes = engine.run(configs)
        wall = time.perf_counter() - ts
        rows = []
        for c, ep in zip(todo, episodes, strict=True):
            m = episode_metrics(ep.recorder.arrays(), ep.recorder.events, fk, args.duration,
                                engine.robot.control_dt_s)
            rows.append({"index": c.index, "text": c.text, "seed": c.seed,
                         "push": None if c.push is None else {
                             "t_s": c.push.t_s, "body": c.push.body,
                             "force_n": list(c.push.force_n)},
                         "final_mode": ep.summary.get("final_mode"), **m})
        results["systems"][system] = {"aggregate": aggregate(rows), "episodes": rows,
                                      "wall_s": round(wall, 2),
                                      "tracker_calls": dict(engine.stats.tracker_calls),
                                      "tracker_rows": dict(engine.stats.tracker_rows)}
        print(f"{system}: {len(rows)} episodes in {wall:.1f} s", flush=True)
    results["wall_s"] = time.perf_counter() - t0
    out.mkdir(parents=True, exist_ok=True)
    (out / "results.json").write_text(json.dumps(results, indent=2) + "\n")
    md = table(results)
    (out / "table.md").write_text(md)
    print(md, end="")
    return 0
