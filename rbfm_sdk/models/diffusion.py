"""Diffusion pieces of the planner: noise schedule, forward noising, seeded noise.

The planner is trained with the standard DDPM objective (Ho et al. 2020) in its
x0-prediction form (paper §3.1, ``L_diff = ||X0 − X̂0||²``) and sampled with a few
deterministic DDIM steps (Song et al. 2021, η = 0).

Noise for sampling comes from :func:`seeded_normal`, a counter-based generator built from
integer tensor ops, so that eager, TorchScript (and any other engine) draw exactly the same
numbers for a given ``seed`` — the export parity check relies on it. Its numpy twin lives
in :mod:`rbfm_sdk.models.noise`, so that an engine without torch never imports it.
"""

from __future__ import annotations

import math

import torch
from torch import Tensor

from rbfm_sdk.models.noise import seeded_normal_np

__all__ = ["cosine_alphas_cumprod", "ddim_timesteps", "q_sample", "seeded_normal",
           "seeded_normal_np"]


def cosine_alphas_cumprod(n_steps: int, s: float = 0.008) -> Tensor:
    """ᾱ_t for t = 0 … n_steps−1, cosine schedule (Nichol & Dhariwal 2021), float32 ``(T,)``."""
    t = torch.arange(n_steps + 1, dtype=torch.float64) / n_steps
    f = torch.cos((t + s) / (1 + s) * math.pi / 2) ** 2
    betas = (1 - f[1:] / f[:-1]).clamp(max=0.999)
    return torch.cumprod(1 - betas, dim=0).float()


def ddim_timesteps(n_train_steps: int, n_sample_steps: int) -> Tensor:
    """Descending, evenly spaced timesteps ``(n_sample_steps,)`` int64, last one 0."""
    if not 1 <= n_sample_steps <= n_train_steps:
        raise ValueError(f"sample_steps = {n_sample_steps}: must be in [1, {n_train_steps}]")
    ts = torch.linspace(n_train_steps - 1, 0, n_sample_steps, dtype=torch.float64)
    return ts.round().long()


def q_sample(x0: Tensor, t: Tensor, noise: Tensor, alphas_cumprod: Tensor) -> Tensor:
    """Forward noising ``x_t = √ᾱ_t x0 + √(1−ᾱ_t) ε``.

    ``x0``/``noise`` ``(B, ...)``, ``t`` ``(B,)`` int64."""
    ab = alphas_cumprod[t].view(-1, *([1] * (x0.dim() - 1)))
    return ab.sqrt() * x0 + (1 - ab).sqrt() * noise


def _mul32(x: Tensor, c: int) -> Tensor:
    """``(x * c) mod 2³²`` for ``x`` < 2³², without int64 overflow (16-bit split of ``c``)."""
    lo = x * (c & 0xFFFF)
    hi = ((x * (c >> 16)) & 0xFFFF) * 65536
    return (lo + hi) & 0xFFFFFFFF


def _hash32(x: Tensor) -> Tensor:
    """An avalanche integer hash on 32-bit values held in int64 (the "lowbias32" mixer)."""
    x = x & 0xFFFFFFFF
    x = x ^ (x >> 16)
    x = _mul32(x, 0x7FEB352D)
    x = x ^ (x >> 15)
    x = _mul32(x, 0x846CA68B)
    return x ^ (x >> 16)


def seeded_normal(n: int, seed: int) -> Tensor:
    """``n`` standard-normal float32 samples determined by ``seed`` alone (Box–Muller)."""
    key = _hash32(_hash32(torch.tensor([seed & 0xFFFFFFFF], dtype=torch.int64)) ^ (seed >> 32))
    counter = torch.arange(2 * n, dtype=torch.int64)
    bits = _hash32(_hash32(counter) ^ key).double()
    u = (bits + 0.5) / 4294967296.0
    u1 = u[0::2]
    u2 = u[1::2]
    z = torch.sqrt(-2.0 * torch.log(u1)) * torch.cos(2.0 * math.pi * u2)
    return z.float()
