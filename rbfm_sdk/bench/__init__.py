"""Evaluation at scale: the batched lockstep engine (:mod:`rbfm_sdk.bench.engine`), on which
``rbfm-sdk bench``, data generation and DAgger run many episodes together.

The bench's rooms: :mod:`~rbfm_sdk.bench.suite` (episodes, systems, metrics),
:mod:`~rbfm_sdk.bench.job` (what every share needs), :mod:`~rbfm_sdk.bench.share` (one
share's episodes on the engine), :mod:`~rbfm_sdk.bench.executor` (in-process, local
processes, Ray), :mod:`~rbfm_sdk.bench.records` (the resumable record store),
:mod:`~rbfm_sdk.bench.progress`, :mod:`~rbfm_sdk.bench.results`, :mod:`~rbfm_sdk.bench.stats`
and :mod:`~rbfm_sdk.bench.plots`. The engine's names are imported on first use, so that
the command line's light modules (progress, records) import no runtime.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from rbfm_sdk.bench.engine import BatchedEngine, EngineStats, Episode

__all__ = ["BatchedEngine", "EngineStats", "Episode"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from rbfm_sdk.bench import engine

        return getattr(engine, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
