"""Evaluation at scale: the batched lockstep engine (:mod:`rbfm_sdk.bench.engine`), on which
``rbfm-sdk bench``, data generation and DAgger run many episodes together."""

from rbfm_sdk.bench.engine import BatchedEngine, EngineStats, Episode

__all__ = ["BatchedEngine", "EngineStats", "Episode"]
