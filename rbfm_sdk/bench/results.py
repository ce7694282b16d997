"""A bench's ``results.json``: every system's episodes read back from the record store, their
aggregates with intervals (:func:`rbfm_sdk.bench.suite.aggregate`), the shares' counts
summed, each system's bundle and the sha256 of its manifest (which pins its model files)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

from rbfm_sdk.bench.job import BenchJob
from rbfm_sdk.bench.records import load_record, record_path


def _summed(counts: list[dict[str, int]]) -> dict[str, int]:
    out: dict[str, int] = {}
    for c in counts:
        for k, v in c.items():
            out[k] = out.get(k, 0) + v
    return out


def system_results(job: BenchJob, system: str, todo: list[Any],
                   shares: list[dict[str, dict[str, Any]]]) -> dict[str, Any]:
    """``system``'s entry of ``results.json``: its rows (one record per episode of
    ``todo``; a :class:`ConfigError` naming the file of a missing one) and this run's
    counts."""
    from rbfm_sdk.bench.suite import aggregate
    from rbfm_sdk.bundle import sha256_file
    from rbfm_sdk.errors import ConfigError

    rows = []
    for c in todo:
        row = load_record(job, system, c)
        if row is None:
            raise ConfigError(f"bench: no record of {system} episode {c.index} after the "
                              f"run ({record_path(job, system, c.index)})")
        rows.append(row)
    ran = [sh[system] for sh in shares if system in sh]
    choice = job.bundle_of(system)
    return {"bundle": choice.bundle, "engine": choice.engine,
            "bundle_sha256": sha256_file(Path(choice.bundle) / "manifest.json"),
            "variant_of": "closed" if system in job.variants else None,
            "aggregate": aggregate(rows), "episodes": rows,
            "ran": sum(st["ran"] for st in ran),
            "wall_s": round(sum(st["wall_s"] for st in ran), 2),
            "tracker_calls": _summed([st["tracker_calls"] for st in ran]),
            "tracker_rows": _summed([st["tracker_rows"] for st in ran])}
