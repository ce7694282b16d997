"""Where a run's models come from: a bundle directory (:class:`BundleModels`), which engine
runs it (:func:`pick_engine`), and the shipped demo bundle (:data:`DEMO_BUNDLE`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.errors import BundleError, ConfigError
from rbfm_sdk.interfaces import Planner, TextEncoder, Tracker

if TYPE_CHECKING:
    from rbfm_sdk.text import MiniLMTextEncoder

DEMO_BUNDLE = Path(__file__).resolve().parent.parent / "bundles" / "demo"


class ModelSource(Protocol):
    """Where the models come from. Picklable: ``load_planner`` runs in the planner worker
    (its own process by default), ``load_tracker`` in the loop's process."""

    def load_planner(self) -> tuple[Planner, TextEncoder | None]: ...

    def load_tracker(self) -> Tracker: ...


ENGINES = ("auto", "torchscript", "onnx")


def pick_engine(path: str | Path, engine: str = "auto") -> str:
    """The engine a bundle's models run on. ``auto``: ONNX Runtime where the bundle has
    parity-checked ONNX models (``export`` checks them against TorchScript) of this SDK's
    ONNX format version and onnxruntime is installed, else TorchScript (every bundle has
    it). Measured on this project's 2-core machine, ``rbfm-sdk inspect BUNDLE --engine
    torchscript|onnx`` on the demo models, one thread: tracker step p50 3.06 → 2.02 ms,
    p99 5.25 → 2.37 ms; planner chunk p50 51.5 → 41.8 ms."""
    if engine not in ENGINES:
        raise ConfigError(f"engine = {engine!r}: valid: {', '.join(ENGINES)}")
    if engine != "auto":
        return engine
    import importlib.util
    import json

    try:
        engines = json.loads((Path(path) / "manifest.json").read_text()).get("engines") or {}
    except (OSError, ValueError, AttributeError):  # AttributeError: not an object
        return "torchscript"  # the bundle check on load names what is wrong
    from rbfm_sdk.exporters.onnx import OnnxFormat

    onnx = engines.get("onnx") if isinstance(engines, dict) else None
    if (isinstance(onnx, dict) and onnx.get("format_version") == OnnxFormat.version
            and importlib.util.find_spec("onnxruntime")):
        return "onnx"
    return "torchscript"  # an older exporter's ONNX files: ``--engine onnx`` says so


@dataclass(frozen=True, kw_only=True)
class BundleModels:
    """The planner, tracker and text encoder of a bundle directory. ``preload_text``:
    load the text encoder with the planner (else on the first text command). ``engine``:
    ``auto`` (default) is resolved here, once, by :func:`pick_engine`. ``texts``:
    embeddings computed elsewhere, added to the bundle's table (``rbfm-sdk bench`` encodes
    its episodes' texts once for all its workers)."""

    path: str
    robot: str = "g1_29dof"
    engine: str = "auto"
    preload_text: bool = True
    texts: dict[str, np.ndarray] | None = None

    def __post_init__(self) -> None:
        object.__setattr__(self, "engine", pick_engine(self.path, self.engine))

    def load_planner(self) -> tuple[Planner, TextEncoder | None]:
        """In the planner's process: the planner only (no tracker, no feed-forward model)."""
        from rbfm_sdk.bundle import load_planner

        planner, manifest = load_planner(self.path, load_robot_config(self.robot), self.engine)
        encoder = self.text_encoder(manifest)
        if self.preload_text and encoder.known:
            encoder.serve_from_process()  # the table answers the trained texts meanwhile
        elif self.preload_text:
            encoder.encode("stand still")  # load it now, not on the first command
        return planner, encoder

    def text_encoder(self, manifest: Any = None) -> MiniLMTextEncoder:
        """The bundle's text encoder, not loaded: its table (the bundle's texts and
        :attr:`texts`) answers what it knows; the model loads on the first other text.
        ``manifest``: the bundle's, if already read."""
        from rbfm_sdk.bundle import load_text_table, read_manifest
        from rbfm_sdk.text import MODEL_NAME, MiniLMTextEncoder

        if manifest is None:
            manifest = read_manifest(self.path, load_robot_config(self.robot))
        name = manifest.text_encoder.get("name")
        if name != MODEL_NAME:
            raise BundleError(f"bundle {self.path}: text encoder {name!r} is not available "
                              f"here (this SDK ships {MODEL_NAME})")
        return MiniLMTextEncoder(known={**load_text_table(manifest), **(self.texts or {})})

    @property
    def target_lead_s(self) -> float:
        """The planner's ``PlannerConfig.target_lead_s`` (the Replanner leads targets by it)."""
        import json

        from rbfm_sdk.models.configs import PlannerConfig

        manifest = json.loads((Path(self.path) / "manifest.json").read_text())
        return PlannerConfig.from_dict(manifest["planner"]["config"]).target_lead_s

    def load_tracker(self) -> Tracker:
        """In the control loop's process: the tracker only (the runtime warms it up)."""
        from rbfm_sdk.bundle import load_tracker

        return load_tracker(self.path, load_robot_config(self.robot), self.engine,
                            warmup=False)[0]


def resolve_bundle(path: str | None, *, preload_text: bool = True,
                   engine: str = "auto") -> BundleModels:
    """The bundle at ``path`` or the shipped demo bundle, with a clear error if absent."""
    p = Path(path) if path else DEMO_BUNDLE
    if not (p / "manifest.json").is_file():
        raise BundleError(
            f"no model bundle at {p} (manifest.json missing). Make one with "
            f"`rbfm-sdk export --planner CKPT --tracker CKPT --out {p}` "
            f"or pass --bundle DIR")
    return BundleModels(path=str(p), preload_text=preload_text, engine=engine)


@dataclass(frozen=True, kw_only=True)
class TrackerOverride:
    """A bundle's planner (and what a run records of the bundle: its path, engine and target
    lead) with another tracker: a subclass gives :meth:`load_tracker` (picklable)."""

    bundle: BundleModels
    robot: str = "g1_29dof"

    @property
    def path(self) -> str:
        """The bundle the planner comes from (recorded with the run)."""
        return self.bundle.path

    @property
    def engine(self) -> str:
        return self.bundle.engine

    @property
    def target_lead_s(self) -> float:
        return self.bundle.target_lead_s

    def load_planner(self) -> tuple[Planner, TextEncoder | None]:
        return self.bundle.load_planner()

    def load_tracker(self) -> Tracker:
        raise NotImplementedError


@dataclass(frozen=True, kw_only=True)
class SpecTrackerModels(TrackerOverride):
    """A bundle's planner with a spec policy as the tracker (``rbfm-sdk run --tracker
    twist2 --tracker-model PATH``): ``load_tracker`` returns the
    :class:`~rbfm_sdk.policies.reference_tracker.SpecTracker` of ``spec`` (a shipped name or
    a YAML path) reading its model from ``model`` (else from the spec's own source), so the
    loop hosts it as it hosts the bundle's tracker. The spec, its model file and its sha256
    are checked when this is made, before anything starts."""

    spec: str
    model: str | None = None

    def __post_init__(self) -> None:
        from rbfm_sdk.hashing import sha256_file
        from rbfm_sdk.policies.spec import load_spec

        s = load_spec(self.spec)
        if self.model is not None:
            s = s.with_model(self.model)
        path = s.model_path()
        where = f"policy {s.name!r} ({s.source_file})"
        if not path.is_file():
            raise ConfigError(f"{where}: model file {path} not found" + (
                f"; get it from {s.get}" if s.get else ""))
        digest = sha256_file(path)
        if digest != s.sha256:
            raise ConfigError(f"{where}: {path} has sha256 {digest}, the spec pins {s.sha256}"
                              + (f" (get the right file from {s.get})" if s.get else ""))

    def load_tracker(self) -> Tracker:
        from rbfm_sdk.policies.reference_tracker import SpecTracker

        return SpecTracker.load(self.spec, load_robot_config(self.robot), self.model)
