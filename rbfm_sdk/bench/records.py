"""The bench's record store: each finished episode's row in ``DIR/episodes/SYSTEM/NNN.json``
with the key it was run under (:func:`record_key`: everything its result depends on), so
that a later bench into the same directory reuses it only if the key is equal."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from rbfm_sdk.bench.job import BenchJob


def record_key(job: BenchJob, system: str, case: Any) -> dict[str, Any]:
    """What an episode's result depends on; a record is reused only if its key is equal."""
    from rbfm_sdk.bench.suite import run_config

    ref = str(Path(job.out) / "references" / f"open_{case.index:03d}.npz")
    cfg = run_config(job.base_system(system), case, job.duration_s,
                     ref if system == "open" else None)
    choice = job.bundle_of(system)
    return {"system": system, "index": case.index, "kind": case.kind, "text": case.text,
            "script": case.script, "target": case.target, "seed": case.seed,
            "push": push_row(case), "duration_s": job.duration_s, "bundle": choice.bundle,
            "engine": choice.engine, "exact": job.exact,
            "ensemble": repr(cfg.ensemble), "replan": repr(cfg.replan)}


def push_row(case: Any) -> dict[str, Any] | None:
    """An episode's push as it is written in its row and key (``None``: no push)."""
    return None if case.push is None else {"t_s": case.push.t_s, "body": case.push.body,
                                           "force_n": list(case.push.force_n)}


def record_path(job: BenchJob, system: str, index: int) -> Path:
    return Path(job.out) / "episodes" / system / f"{index:03d}.json"


def load_record(job: BenchJob, system: str, case: Any) -> dict[str, Any] | None:
    """The recorded row of this episode, if one was written under the same key."""
    path = record_path(job, system, case.index)
    try:
        rec = json.loads(path.read_text())
    except (OSError, ValueError):
        return None
    if rec.get("key") != json.loads(json.dumps(record_key(job, system, case))):
        return None
    row: dict[str, Any] = rec["row"]
    return row


def write_record(job: BenchJob, system: str, index: int, record: dict[str, Any]) -> None:
    """Write a finished episode's record (a killed run leaves no half-written one)."""
    write_json(record_path(job, system, index), record)


def write_json(path: Path, record: dict[str, Any]) -> None:
    """Write ``record`` to ``path`` as JSON atomically (a temporary file, then a rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(record) + "\n")
    os.replace(tmp, path)
