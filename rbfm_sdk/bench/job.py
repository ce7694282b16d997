"""What every share of a bench needs to run its episodes: :class:`BenchJob`, a frozen value
that goes as it is to worker processes and Ray tasks (pickled), and the texts its episodes
command, encoded once by the driver (:func:`encode_texts`)."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any


@dataclass(frozen=True, kw_only=True)
class BundleChoice:
    """A system's model bundle: its resolved directory and inference engine."""

    bundle: str
    engine: str


@dataclass(frozen=True, kw_only=True)
class BenchJob:
    """One bench's episodes and models. ``out``: the bench's directory (absolute);
    ``variants``: the planner variants' bundles by system name (``--variant NAME=DIR``);
    ``texts``: every commanded text's embedding (plain lists: :func:`encode_texts`), so
    that no worker loads a text encoder."""

    out: str
    episodes: int
    seed: int
    pushes: bool
    duration_s: float
    bundle: str
    engine: str
    exact: bool
    variants: Mapping[str, BundleChoice] = field(default_factory=dict)
    texts: Mapping[str, list[float]] = field(default_factory=dict)

    def bundle_of(self, system: str) -> BundleChoice:
        """The bundle that ``system`` runs on (a variant's, else the bench's)."""
        v = self.variants.get(system)
        return BundleChoice(bundle=self.bundle, engine=self.engine) if v is None else v

    def base_system(self, system: str) -> str:
        """The built-in system ``system`` runs as: ``closed`` for a planner variant."""
        return "closed" if system in self.variants else system

    def cases(self) -> list[Any]:
        """The episodes (:func:`rbfm_sdk.bench.suite.cases`), index by index."""
        from rbfm_sdk.bench.suite import cases

        return cases(self.episodes, self.seed, pushes=self.pushes, duration_s=self.duration_s)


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
