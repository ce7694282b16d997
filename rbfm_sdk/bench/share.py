"""One share of a bench: its episodes run on the batched engine, one engine batch per
system, in whichever process runs it (the driver, a local worker process or a Ray task).
Each finished episode goes back to the driver as a message, with its record, as it ends:
the driver writes the records, so a share needs no access to the bench's directory beyond
the open-loop references."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from rbfm_sdk.bench.job import BenchJob
from rbfm_sdk.bench.progress import Progress
from rbfm_sdk.bench.records import push_row, record_key

Report = Callable[[dict[str, Any]], Any]

_REPORT: Report | None = None  # a worker process's queue to the parent (init_worker)


def init_worker(queue: Any) -> None:
    """A local worker process's initialiser: its shares report through ``queue``."""
    global _REPORT
    _REPORT = queue.put


def run_share(job: BenchJob, tasks: list[tuple[str, int]],
              report: Report | None = None) -> dict[str, dict[str, Any]]:
    """Run ``tasks`` (system, episode index), one engine batch per system. Each finished
    episode goes to ``report`` at once as ``{"system", "index", "record", "progress"}``,
    and progress in between as ``{"progress"}`` (:class:`~rbfm_sdk.bench.progress.Progress`);
    ``report``: a callable (in-process), else the worker process's queue
    (:func:`init_worker`). Module-level so that a spawned process or a Ray task can run it;
    returns per-system counts (episodes run, wall seconds, tracker calls and rows)."""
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
    assert report is not None, "run_share: no report callable and no worker queue"
    out = Path(job.out)
    todo = job.cases()
    engines: dict[tuple[str, str], BatchedEngine] = {}  # one per bundle, loaded once
    fk = TrackedBodies(build_model(load_robot_config()))  # the engines' robot (default)
    stats: dict[str, dict[str, Any]] = {}
    for system in dict.fromkeys(s for s, _ in tasks):
        choice = job.bundle_of(system)
        engine = engines.get((choice.bundle, choice.engine))
        if engine is None:  # the texts come encoded (job.texts): no encoder loads here
            models = replace(resolve_bundle(choice.bundle, engine=choice.engine,
                                            preload_text=False),
                             texts={t: np.asarray(e, dtype=np.float32)
                                    for t, e in job.texts.items()})
            engine = engines[(choice.bundle, choice.engine)] = BatchedEngine(
                models, batch_models=not job.exact)
            engine._load(1)
        assert engine._pool is not None
        base = job.base_system(system)
        mine = [todo[i] for s, i in tasks if s == system]
        configs = []
        for c in mine:
            ref = None
            if system == "open":
                server = engine._pool.server
                frames = open_loop_reference(server.planner, server.encoder, engine.robot,
                                             c, job.duration_s)
                ref = write_reference(out / "references", f"open_{c.index:03d}", frames)
            configs.append(run_config(base, c, job.duration_s, ref))
        progress = Progress(report, len(mine), job.duration_s / engine.robot.control_dt_s)

        def save(i: int, ep: Episode, system: str = system, mine: list = mine,
                 engine: BatchedEngine = engine, progress: Progress = progress) -> None:
            c = mine[i]
            m = episode_metrics(ep.recorder.arrays(), ep.recorder.events, fk,
                                job.duration_s, engine.robot.control_dt_s, ep.seams)
            row = {"index": c.index, "kind": c.kind, "text": c.text, "script": c.script,
                   "target": c.target, "seed": c.seed, "push": push_row(c),
                   "final_mode": ep.summary.get("final_mode"), **m,
                   **reach_metrics(ep.summary)}
            progress.done += 1
            progress.send(system=system, index=c.index,
                          record={"key": record_key(job, system, c), "row": row})

        ts = time.perf_counter()
        engine.run(configs, on_episode=save, on_tick=progress.tick)
        wall = time.perf_counter() - ts
        stats[system] = {"ran": len(mine), "wall_s": wall,
                         "tracker_calls": dict(engine.stats.tracker_calls),
                         "tracker_rows": dict(engine.stats.tracker_rows)}
    return stats


def ray_share(job: BenchJob, tasks: list[tuple[str, int]],
              queue: Any) -> dict[str, dict[str, Any]]:
    """A Ray task: :func:`run_share` reporting through the driver's queue."""
    return run_share(job, tasks, queue.put)
