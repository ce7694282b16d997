"""Planner and tracker configurations (torch-free, so manifests parse without torch).

Both are frozen dataclasses that round-trip through plain dicts (checkpoints, manifests).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from rbfm_sdk.models.config_io import config_from_dict, config_to_dict
from rbfm_sdk.models.observation import ObsSpec
from rbfm_sdk.motion import CHUNK_LEN, FRAME_DIM, PREFIX_LEN


@dataclass(frozen=True, kw_only=True)
class PlannerConfig:
    """Planner size and sampling settings. ``paper()``: 8 layers, d 512 (appendix
    "Model Architecture"); ``demo()``: small enough for ≤ 50 ms per chunk on one CPU core."""

    n_layers: int = 4
    d_model: int = 128
    n_heads: int = 4
    ff_mult: int = 4
    n_text_tokens: int = 2  # the sentence embedding is projected to this many memory tokens
    text_dim: int = 384  # all-MiniLM-L6-v2
    frame_dim: int = FRAME_DIM
    prefix_len: int = PREFIX_LEN
    chunk_len: int = CHUNK_LEN
    train_steps: int = 1000  # diffusion steps T of the training schedule
    sample_steps: int = 5  # DDIM steps at inference
    guidance_text: float = 2.5  # CFG weights; 1.0 = plain conditional, 0.0 = ignore
    guidance_target: float = 1.5
    dropout: float = 0.0
    # a moving target is asked for where it will be this long after the request
    # (runtime.replan.lead_point); the lead its follow clips were labelled with
    target_lead_s: float = 0.0

    def __post_init__(self) -> None:
        for name in ("n_layers", "d_model", "n_heads", "ff_mult", "n_text_tokens", "text_dim",
                     "frame_dim", "prefix_len", "chunk_len", "train_steps", "sample_steps"):
            if getattr(self, name) < 1:
                raise ValueError(f"PlannerConfig.{name} = {getattr(self, name)}: must be >= 1")
        if self.d_model % self.n_heads:
            raise ValueError(
                f"PlannerConfig.d_model = {self.d_model}: must be divisible by "
                f"n_heads = {self.n_heads}"
            )
        if self.sample_steps > self.train_steps:
            raise ValueError(
                f"PlannerConfig.sample_steps = {self.sample_steps}: must be <= "
                f"train_steps = {self.train_steps}"
            )
        if not 0.0 <= self.dropout < 1.0:
            raise ValueError(f"PlannerConfig.dropout = {self.dropout}: must be in [0, 1)")
        if not 0.0 <= self.target_lead_s <= 3.0:
            raise ValueError(f"PlannerConfig.target_lead_s = {self.target_lead_s}: must be in "
                             f"[0, 3] s")

    @classmethod
    def demo(cls) -> PlannerConfig:
        return cls(n_layers=4, d_model=128, n_heads=4, sample_steps=5)

    @classmethod
    def paper(cls) -> PlannerConfig:
        return cls(n_layers=8, d_model=512, n_heads=8, n_text_tokens=4, sample_steps=10)

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "planner config") -> PlannerConfig:
        return config_from_dict(cls, data, source)


@dataclass(frozen=True, kw_only=True)
class TrackerConfig:
    """Network size plus the observation it reads. ``demo()`` targets ≤ 1 ms per step on one
    CPU core; ``paper()`` is the 4-layer d 256 size measured in DEPENDENCIES.md."""

    n_layers: int = 2
    d_model: int = 64
    n_heads: int = 4
    ff_hidden: int = 0  # 0 → 8/3·d_model rounded up to a multiple of 8 (SwiGLU convention)
    rope_base: float = 10000.0
    obs: ObsSpec = field(default_factory=ObsSpec)

    def __post_init__(self) -> None:
        for name in ("n_layers", "d_model", "n_heads"):
            if getattr(self, name) < 1:
                raise ValueError(f"TrackerConfig.{name} = {getattr(self, name)}: must be >= 1")
        head_dim, rem = divmod(self.d_model, self.n_heads)
        if rem or head_dim % 2:
            raise ValueError(
                f"TrackerConfig.d_model = {self.d_model} / n_heads = {self.n_heads}: the head "
                f"dimension must be an even integer (RoPE)"
            )

    @property
    def ffn_hidden(self) -> int:
        return self.ff_hidden or -(-8 * self.d_model // 3 // 8) * 8

    @classmethod
    def demo(cls) -> TrackerConfig:
        return cls(n_layers=2, d_model=64, n_heads=4, obs=ObsSpec(feedforward="inverse_dynamics"))

    @classmethod
    def paper(cls) -> TrackerConfig:
        return cls(n_layers=4, d_model=256, n_heads=8, obs=ObsSpec(history_len=10))

    def to_dict(self) -> dict:
        return config_to_dict(self)

    @classmethod
    def from_dict(cls, data: dict, source: str = "tracker config") -> TrackerConfig:
        return config_from_dict(cls, data, source)
