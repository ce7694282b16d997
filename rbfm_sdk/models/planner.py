"""The auto-regressive motion diffusion planner (paper §3.1 "Planner Architecture",
"Planner Optimization"; appendix "Model Architecture").

* Motion stream: the temporal concatenation of the ``prefix_len`` observed frames and the
  ``chunk_len`` noisy future frames, processed with **bidirectional** self-attention
  (motion inpainting: the prefix is given clean, only the future is denoised).
* Memory stream: ``[diffusion-step token, text tokens, target token]``, injected into every
  layer by cross-attention. Absent conditions are masked out of the cross-attention (the
  step token is always present, so no query ever sees an empty memory).
* The network predicts ``x0`` (the clean future) in normalised units; the frame
  normalisation (per-dimension mean/std) lives in the module as buffers.
* :class:`PlannerSampler` is what a bundle ships: the whole few-step DDIM loop with
  classifier-free guidance, seeded noise and unit quaternions on output, in one call.

Frames are the 36-dim layout of :mod:`rbfm_sdk.motion`, in the heading frame of the newest
prefix frame (ego-centric reset, §3.2). Shapes: ``B`` batch, ``P`` prefix_len,
``C`` chunk_len, ``F`` = 36, ``D`` d_model.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import torch
from torch import Tensor, nn

from rbfm_sdk.models.configs import PlannerConfig
from rbfm_sdk.models.diffusion import (
    cosine_alphas_cumprod,
    ddim_timesteps,
    q_sample,
    seeded_normal,
)
from rbfm_sdk.models.layers import Attention, GeluMLP, sinusoidal_embedding

__all__ = ["PlannerConfig", "PlannerNet", "PlannerSampler", "StaticPlannerSampler", "build_planner"]


class DecoderLayer(nn.Module):
    """Pre-norm decoder layer: bidirectional self-attention, cross-attention, FFN."""

    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.norm1 = nn.LayerNorm(d)
        self.self_attn = Attention(d, cfg.n_heads)
        self.norm2 = nn.LayerNorm(d)
        self.cross_attn = Attention(d, cfg.n_heads)
        self.norm3 = nn.LayerNorm(d)
        self.ffn = GeluMLP(d, cfg.ff_mult * d, cfg.dropout)
        self.drop = nn.Dropout(cfg.dropout)

    def forward(self, x: Tensor, memory: Tensor, memory_mask: Tensor) -> Tensor:
        h = self.norm1(x)
        x = x + self.drop(self.self_attn(h, h))
        x = x + self.drop(self.cross_attn(self.norm2(x), memory, memory_mask))
        return x + self.ffn(self.norm3(x))


class PlannerNet(nn.Module):
    """The x0-predicting denoiser. Training calls :meth:`forward`; sampling uses
    :meth:`encode_conditions` once and :meth:`denoise` per step."""

    if TYPE_CHECKING:  # buffers registered in __init__ (not class annotations: TorchScript
        # cannot resolve string annotations under `from __future__ import annotations`)
        state_mean: Tensor
        state_std: Tensor
        alphas_cumprod: Tensor

    def __init__(self, cfg: PlannerConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.d_model = d
        self.n_text_tokens = cfg.n_text_tokens
        self.in_proj = nn.Linear(cfg.frame_dim, d)
        self.pos = nn.Parameter(0.02 * torch.randn(cfg.prefix_len + cfg.chunk_len, d))
        self.segment = nn.Parameter(0.02 * torch.randn(2, d))  # 0 = prefix, 1 = future
        self.step_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
        self.text_proj = nn.Linear(cfg.text_dim, cfg.n_text_tokens * d)
        self.target_mlp = nn.Sequential(nn.Linear(3, d), nn.SiLU(), nn.Linear(d, d))
        self.memory_type = nn.Parameter(0.02 * torch.randn(3, d))  # step, text, target
        self.memory_norm = nn.LayerNorm(d)
        self.layers = nn.ModuleList([DecoderLayer(cfg) for _ in range(cfg.n_layers)])
        self.out_norm = nn.LayerNorm(d)
        self.out_proj = nn.Linear(d, cfg.frame_dim)
        self.register_buffer("state_mean", torch.zeros(cfg.frame_dim))
        self.register_buffer("state_std", torch.ones(cfg.frame_dim))
        self.register_buffer("alphas_cumprod", cosine_alphas_cumprod(cfg.train_steps))

    # ------------------------------------------------------------------ normalisation
    @torch.jit.export
    def normalize(self, frames: Tensor) -> Tensor:
        return (frames - self.state_mean) / self.state_std

    @torch.jit.export
    def denormalize(self, frames: Tensor) -> Tensor:
        return frames * self.state_std + self.state_mean

    @torch.jit.unused
    def set_normalization(self, mean: Tensor, std: Tensor, min_std: float = 1e-3) -> None:
        """Set the per-dimension frame statistics ``(F,)`` (std clamped to ``min_std``)."""
        self.state_mean.copy_(mean.to(self.state_mean))
        self.state_std.copy_(std.to(self.state_std).clamp_min(min_std))

    # ------------------------------------------------------------------ network
    def encode_conditions(
        self, text_emb: Tensor, text_mask: Tensor, target: Tensor, target_mask: Tensor
    ) -> tuple[Tensor, Tensor]:
        """Condition tokens ``(B, n_text+1, D)`` and their mask ``(B, n_text+1)`` bool.

        ``text_emb`` ``(B, text_dim)``, ``target`` ``(B, 3)`` metres (heading frame);
        ``*_mask`` ``(B,)`` True where the condition is present.
        """
        b = text_emb.shape[0]
        text = self.text_proj(text_emb).view(b, self.n_text_tokens, self.d_model)
        text = text + self.memory_type[1]
        goal = (self.target_mlp(target) + self.memory_type[2]).unsqueeze(1)
        tokens = torch.cat([text, goal], dim=1)
        mask = torch.cat(
            [text_mask.unsqueeze(1).expand(b, self.n_text_tokens), target_mask.unsqueeze(1)],
            dim=1,
        )
        return tokens, mask

    def denoise(
        self, x_t: Tensor, t: Tensor, prefix: Tensor, cond_tokens: Tensor, cond_mask: Tensor
    ) -> Tensor:
        """Predict normalised ``x0`` ``(B, C, F)`` from normalised ``x_t`` ``(B, C, F)``,
        timesteps ``t`` ``(B,)`` and the normalised clean prefix ``(B, P, F)``."""
        b, p = prefix.shape[0], prefix.shape[1]
        step = self.step_mlp(sinusoidal_embedding(t, self.d_model)) + self.memory_type[0]
        memory = self.memory_norm(torch.cat([step.unsqueeze(1), cond_tokens], dim=1))
        always = torch.ones(b, 1, dtype=torch.bool, device=cond_mask.device)
        memory_mask = torch.cat([always, cond_mask], dim=1).view(b, 1, 1, -1)
        x = self.in_proj(torch.cat([prefix, x_t], dim=1)) + self.pos
        x = torch.cat([x[:, :p] + self.segment[0], x[:, p:] + self.segment[1]], dim=1)
        for layer in self.layers:
            x = layer(x, memory, memory_mask)
        return self.out_proj(self.out_norm(x[:, p:]))

    def forward(
        self,
        x_t: Tensor,
        t: Tensor,
        prefix: Tensor,
        text_emb: Tensor,
        text_mask: Tensor,
        target: Tensor,
        target_mask: Tensor,
    ) -> Tensor:
        """Training entry: normalised ``x_t`` ``(B, C, F)``, ``t`` ``(B,)`` int64,
        normalised prefix ``(B, P, F)``, conditions as in :meth:`encode_conditions`."""
        cond, mask = self.encode_conditions(text_emb, text_mask, target, target_mask)
        return self.denoise(x_t, t, prefix, cond, mask)

    @torch.jit.unused
    def q_sample(self, x0: Tensor, t: Tensor, noise: Tensor) -> Tensor:
        """Noise normalised clean futures ``x0`` ``(B, C, F)`` to timesteps ``t`` ``(B,)``."""
        return q_sample(x0, t, noise, self.alphas_cumprod)


class PlannerSampler(nn.Module):
    """The exported planner: DDIM (η = 0) with classifier-free guidance, one call per chunk.

    Guidance over text and target with independent weights, in the nested form
    ``x0 = x0(∅) + w_text·(x0(text) − x0(∅)) + w_target·(x0(text, target) − x0(text))``
    (with only one condition present its single term remains). The guided branches run as
    one batch. With both weights 1 the result is the plain conditional sample.
    """

    if TYPE_CHECKING:  # the buffer registered in __init__ (see PlannerNet)
        timesteps: Tensor

    def __init__(self, net: PlannerNet, cfg: PlannerConfig) -> None:
        super().__init__()
        self.net = net
        self.chunk_len = cfg.chunk_len
        self.frame_dim = cfg.frame_dim
        self.register_buffer("timesteps", ddim_timesteps(cfg.train_steps, cfg.sample_steps))

    def forward(
        self,
        prefix: Tensor,
        text_emb: Tensor,
        target: Tensor,
        has_text: bool,
        has_target: bool,
        seed: int,
        w_text: float,
        w_target: float,
    ) -> Tensor:
        """``prefix`` ``(P, F)``, ``text_emb`` ``(text_dim,)``, ``target`` ``(3,)`` (ignored
        where ``has_*`` is False) → future ``(C, F)``, quaternions unit-norm."""
        text_rows = [False]
        target_rows = [False]
        if has_text:
            text_rows.append(True)
            target_rows.append(False)
        if has_target:
            text_rows.append(has_text)
            target_rows.append(True)
        n = len(text_rows)
        text_mask = torch.tensor(text_rows, dtype=torch.bool)
        target_mask = torch.tensor(target_rows, dtype=torch.bool)
        cond, cond_mask = self.net.encode_conditions(
            text_emb.unsqueeze(0).expand(n, -1), text_mask,
            target.unsqueeze(0).expand(n, -1), target_mask,
        )
        prefix_n = self.net.normalize(prefix).unsqueeze(0).expand(n, -1, -1)
        x = seeded_normal(self.chunk_len * self.frame_dim, seed).view(
            1, self.chunk_len, self.frame_dim
        )
        ac = self.net.alphas_cumprod
        steps = self.timesteps.shape[0]
        for i in range(steps):
            t = self.timesteps[i]
            x0s = self.net.denoise(x.expand(n, -1, -1), t.expand(n), prefix_n, cond, cond_mask)
            x0 = x0s[0]
            if has_text:
                x0 = x0 + w_text * (x0s[1] - x0s[0])
            if has_target:
                base = x0s[1] if has_text else x0s[0]
                x0 = x0 + w_target * (x0s[n - 1] - base)
            x0 = x0.unsqueeze(0)
            if i + 1 < steps:
                ab = ac[t]
                ab_prev = ac[self.timesteps[i + 1]]
                eps = (x - ab.sqrt() * x0) / (1.0 - ab).sqrt()
                x = ab_prev.sqrt() * x0 + (1.0 - ab_prev).sqrt() * eps
            else:
                x = x0
        out = self.net.denormalize(x[0])
        quat = out[:, 3:7]  # motion.ROOT_QUAT
        quat = quat / quat.norm(2.0, -1, True).clamp_min(1e-8)
        return torch.cat([out[:, :3], quat, out[:, 7:]], dim=-1)


class StaticPlannerSampler(nn.Module):
    """:class:`PlannerSampler` with no Python control flow, for formats that trace (ONNX):
    the DDIM loop unrolled, the initial noise an input (from
    :func:`~rbfm_sdk.models.noise.seeded_normal_np`), and the guidance as data — ``B``
    branches (a dynamic axis) with their condition masks and the weights ``mix`` that
    combine their ``x0`` (:func:`guidance_branches` writes them from the presence flags
    and the guidance weights). Only the branches a command needs run: two for a text
    command (the usual case), three for text and target, one for neither; a fixed three
    cost a text command a third more (measured, one thread: a denoising step 15.5 ms for
    two branches against 20.3 ms for three).

    ``forward(prefix (P, F), text (D,), target (3,), text_mask (B,), target_mask (B,),
    mix (B,), noise (C, F)) → (C, F)``; masks are float, 1 = present.
    """

    def __init__(self, sampler: PlannerSampler) -> None:
        super().__init__()
        self.net = sampler.net
        ts = [int(t) for t in sampler.timesteps.tolist()]
        ab = sampler.net.alphas_cumprod
        self._ab = [float(ab[t]) for t in ts]
        self._t = [float(t) for t in ts]

    def forward(self, prefix: Tensor, text: Tensor, target: Tensor, text_mask: Tensor,
                target_mask: Tensor, mix: Tensor, noise: Tensor) -> Tensor:
        n = mix.shape[0]
        cond, cond_mask = self.net.encode_conditions(
            text.unsqueeze(0).expand(n, -1), text_mask > 0.5,
            target.unsqueeze(0).expand(n, -1), target_mask > 0.5)
        prefix_n = self.net.normalize(prefix).unsqueeze(0).expand(n, -1, -1)
        weights = mix.view(n, 1, 1)
        x = noise.unsqueeze(0)
        for i, (t, ab) in enumerate(zip(self._t, self._ab, strict=True)):
            steps = torch.full_like(mix, t)
            x0s = self.net.denoise(x.expand(n, -1, -1), steps, prefix_n, cond, cond_mask)
            x0 = (weights * x0s).sum(0, keepdim=True)
            if i + 1 < len(self._t):
                ab_prev = self._ab[i + 1]
                eps = (x - ab ** 0.5 * x0) / (1.0 - ab) ** 0.5
                x = ab_prev ** 0.5 * x0 + (1.0 - ab_prev) ** 0.5 * eps
            else:
                x = x0
        out = self.net.denormalize(x[0])
        quat = out[:, 3:7]
        quat = quat / quat.norm(2.0, -1, True).clamp_min(1e-8)
        return torch.cat([out[:, :3], quat, out[:, 7:]], dim=-1)


def build_planner(cfg: PlannerConfig, state_dict: dict | None = None) -> PlannerSampler:
    """An eval-mode sampler around a fresh or loaded :class:`PlannerNet`."""
    net = PlannerNet(cfg)
    if state_dict is not None:
        net.load_state_dict(state_dict)
    return PlannerSampler(net, cfg).eval()
