"""The behaviour-foundation-model tracker (appendix "Model Architecture", Controller).

Context sequence, oldest first, ``2L`` tokens::

    (z^s_{t−L+1}, z^a_{t−L+1}, …, z^s_{t−1}, z^a_{t−1}, z^s_t, e)

proprio tokens ``z^s`` and action tokens ``z^a`` come from one tokeniser per modality (shared
over time); ``e`` is a learnable query token. Task tokens: each future goal frame with its
temporal offset → MLP → RMSNorm ("maps the goal embeddings onto a bounded sphere").
Each layer: causal self-attention with RoPE (context tokens never see the query; the query,
last, sees everything), cross-attention to the task tokens, SwiGLU FFN, RMSNorm pre-norms.
A linear head on the query's final state gives the raw action ``a`` ``(n_joints,)``;
the joint target is ``default_q + action_scale · a`` (see :mod:`rbfm_sdk.models.observation`).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from rbfm_sdk.models.configs import TrackerConfig
from rbfm_sdk.models.layers import Attention, RMSNorm, SwiGLU, rope_tables, sinusoidal_embedding

OFFSET_FEATURES = 8  # sinusoidal features of a goal's offset in seconds
__all__ = ["TrackerConfig", "TrackerNet", "build_tracker"]


class TrackerLayer(nn.Module):
    def __init__(self, cfg: TrackerConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.norm1 = RMSNorm(d)
        self.self_attn = Attention(d, cfg.n_heads, bias=False)
        self.norm2 = RMSNorm(d)
        self.cross_attn = Attention(d, cfg.n_heads, bias=False)
        self.norm3 = RMSNorm(d)
        self.ffn = SwiGLU(d, cfg.ffn_hidden)

    def forward(self, x: Tensor, tasks: Tensor, cos: Tensor, sin: Tensor) -> Tensor:
        h = self.norm1(x)
        x = x + self.self_attn(h, h, None, cos, sin, True)
        x = x + self.cross_attn(self.norm2(x), tasks)
        return x + self.ffn(self.norm3(x))


class TrackerNet(nn.Module):
    """``forward(proprio (B, L, P), actions (B, L−1, n), goals (B, N, G)) → a (B, n)``."""

    if TYPE_CHECKING:  # buffers registered in __init__ (not class annotations: TorchScript
        # cannot resolve string annotations under `from __future__ import annotations`)
        offset_features: Tensor
        rope_cos: Tensor
        rope_sin: Tensor

    def __init__(self, cfg: TrackerConfig) -> None:
        super().__init__()
        obs = cfg.obs
        d = cfg.d_model
        self.proprio_tok = nn.Linear(obs.proprio_dim, d)
        self.action_tok = nn.Linear(obs.n_joints, d)
        self.query = nn.Parameter(0.02 * torch.randn(d))
        self.goal_mlp = nn.Sequential(
            nn.Linear(obs.goal_dim + OFFSET_FEATURES, d), nn.SiLU(), nn.Linear(d, d)
        )
        self.goal_norm = RMSNorm(d)
        self.layers = nn.ModuleList([TrackerLayer(cfg) for _ in range(cfg.n_layers)])
        self.out_norm = RMSNorm(d)
        self.head = nn.Linear(d, obs.n_joints)
        offsets_s = torch.tensor(obs.goal_offsets, dtype=torch.float32) / obs.fps
        # sinusoid periods of ~16 … 500 ticks: resolves the 1-tick spacing of near goals
        self.register_buffer("offset_features", sinusoidal_embedding(offsets_s * 20.0,
                                                                     OFFSET_FEATURES, 100.0))
        cos, sin = rope_tables(2 * obs.history_len, d // cfg.n_heads, cfg.rope_base)
        self.register_buffer("rope_cos", cos)
        self.register_buffer("rope_sin", sin)

    def forward(self, proprio: Tensor, actions: Tensor, goals: Tensor) -> Tensor:
        b = proprio.shape[0]
        s = self.proprio_tok(proprio)  # (B, L, D)
        a = self.action_tok(actions)  # (B, L-1, D)
        pairs = torch.stack([s[:, :-1], a], dim=2).flatten(1, 2)  # s0 a0 s1 a1 ...
        query = self.query.view(1, 1, -1).expand(b, 1, -1)
        x = torch.cat([pairs, s[:, -1:], query], dim=1)  # (B, 2L, D)
        offsets = self.offset_features.unsqueeze(0).expand(b, -1, -1)
        tasks = self.goal_norm(self.goal_mlp(torch.cat([goals, offsets], dim=-1)))
        for layer in self.layers:
            x = layer(x, tasks, self.rope_cos, self.rope_sin)
        return self.head(self.out_norm(x[:, -1]))


def build_tracker(cfg: TrackerConfig, state_dict: dict | None = None) -> TrackerNet:
    """An eval-mode tracker, freshly initialised or loaded."""
    net = TrackerNet(cfg)
    if state_dict is not None:
        net.load_state_dict(state_dict)
    return net.eval()
