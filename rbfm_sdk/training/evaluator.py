"""A small motion–text retrieval evaluator trained on the corpus (the G1 analogue of the
HumanML3D evaluator, which does not apply to a 36-dim G1 state; PRIOR_ART §3: train your own,
as MotionStreamer and Kimodo do).

Motion encoder: a 1D-conv net over one 40-frame chunk (heading frame of the frame before it,
normalised) → 128-d; text encoder: an MLP over the sentence embedding → 128-d. Trained with a
symmetric InfoNCE loss in which windows of the same canonical action count as positives.
Embeddings are L2-normalised and scaled by ``EMBED_SCALE`` so that distances read like the
paper's MM-Dist / FID numbers (HumanML3D evaluators embed at a similar magnitude).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch
from torch import Tensor, nn

from rbfm_sdk.training.windows import WindowSampler

EMBED_DIM = 128
EMBED_SCALE = 8.0


class MotionEncoder(nn.Module):
    def __init__(self, frame_dim: int = 36, width: int = 128) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(frame_dim))
        self.register_buffer("std", torch.ones(frame_dim))
        self.net = nn.Sequential(
            nn.Conv1d(frame_dim, width, 5, padding=2), nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2), nn.GELU(),
            nn.Conv1d(width, width, 5, stride=2, padding=2), nn.GELU(),
        )
        self.head = nn.Linear(2 * width, EMBED_DIM)

    def forward(self, chunk: Tensor) -> Tensor:
        """``chunk`` ``(B, C, 36)`` → ``(B, EMBED_DIM)`` with norm ``EMBED_SCALE``."""
        x = ((chunk - self.mean) / self.std).transpose(1, 2)
        h = self.net(x)
        z = self.head(torch.cat([h.mean(-1), h.amax(-1)], dim=-1))
        return EMBED_SCALE * nn.functional.normalize(z, dim=-1)


class TextHead(nn.Module):
    def __init__(self, text_dim: int) -> None:
        super().__init__()
        self.net = nn.Sequential(nn.Linear(text_dim, 256), nn.GELU(), nn.Linear(256, EMBED_DIM))

    def forward(self, emb: Tensor) -> Tensor:
        return EMBED_SCALE * nn.functional.normalize(self.net(emb), dim=-1)


class RetrievalEvaluator(nn.Module):
    def __init__(self, text_dim: int) -> None:
        super().__init__()
        self.motion = MotionEncoder()
        self.text = TextHead(text_dim)
        self.log_temp = nn.Parameter(torch.tensor(0.0))

    @torch.no_grad()
    def embed_motion(self, chunks: np.ndarray, batch: int = 256) -> np.ndarray:
        self.eval()
        out = [self.motion(torch.as_tensor(chunks[i:i + batch], dtype=torch.float32))
               for i in range(0, len(chunks), batch)]
        return torch.cat(out).numpy()

    @torch.no_grad()
    def embed_text(self, emb: np.ndarray) -> np.ndarray:
        self.eval()
        return self.text(torch.as_tensor(emb, dtype=torch.float32)).numpy()


def train_evaluator(sampler: WindowSampler, text_lookup: Callable[[list[str]], np.ndarray],
                    text_dim: int, steps: int = 1500, batch: int = 128, seed: int = 0,
                    log: Callable[[int, float], None] | None = None) -> RetrievalEvaluator:
    """Contrastive training on ``sampler`` windows (future chunk vs its text)."""
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    ev = RetrievalEvaluator(text_dim)
    stats = sampler.sample(1024, np.random.default_rng(seed + 1)).future.reshape(-1, 36)
    ev.motion.mean.copy_(torch.tensor(stats.mean(0)))
    ev.motion.std.copy_(torch.tensor(np.maximum(stats.std(0), 1e-2)))
    opt = torch.optim.AdamW(ev.parameters(), lr=1e-3, weight_decay=1e-4)
    for step in range(steps):
        b = sampler.sample(batch, rng)
        chunk = torch.from_numpy(b.future[:, :sampler.chunk_len])
        text = torch.from_numpy(text_lookup([t[0] for t in b.texts]))
        actions = np.array([a[0] for a in b.actions])
        same = torch.from_numpy(actions[:, None] == actions[None, :]).float()
        zm, zt = ev.motion(chunk), ev.text(text)
        logits = zm @ zt.T / EMBED_SCALE**2 * ev.log_temp.exp().clamp(max=100.0) * 10.0
        target = same / same.sum(1, keepdim=True)
        loss = -(target * logits.log_softmax(1)).sum(1).mean() \
            - (target.T * logits.log_softmax(0).T).sum(1).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        if log is not None and (step + 1) % 100 == 0:
            log(step + 1, float(loss))
    return ev.eval()


def save_evaluator(ev: RetrievalEvaluator, path: Path) -> None:
    torch.save({"text_dim": ev.text.net[0].in_features, "state_dict": ev.state_dict()}, path)


def load_evaluator(path: Path) -> RetrievalEvaluator:
    st = torch.load(path, map_location="cpu", weights_only=True)
    ev = RetrievalEvaluator(int(st["text_dim"]))
    ev.load_state_dict(st["state_dict"])
    return ev.eval()


# --------------------------------------------------------------------------- metrics


def r_precision(zm: np.ndarray, zt: np.ndarray, actions: list[str], pool: int = 16,
                top: tuple[int, ...] = (1, 3), seed: int = 0) -> dict[str, float]:
    """R@k: each motion ranks its own text among ``pool − 1`` texts of *other* actions."""
    rng = np.random.default_rng(seed)
    acts = np.array(actions)
    hits = {k: 0 for k in top}
    n = len(zm)
    for i in range(n):
        others = np.flatnonzero(acts != acts[i])
        if others.size == 0:
            continue
        pick = rng.choice(others, size=min(pool - 1, others.size), replace=False)
        cands = np.concatenate([[i], pick])
        d = np.linalg.norm(zt[cands] - zm[i], axis=1)
        rank = int(np.sum(d < d[0]))
        for k in top:
            hits[k] += rank < k
    return {f"R@{k}": hits[k] / max(1, n) for k in top}


def mm_dist(zm: np.ndarray, zt: np.ndarray) -> float:
    """Mean distance between each motion embedding and its own text embedding."""
    return float(np.mean(np.linalg.norm(zm - zt, axis=1)))


def fid(a: np.ndarray, b: np.ndarray) -> float:
    """Fréchet distance between Gaussians fitted to two embedding sets ``(N, D)``."""
    mu1, mu2 = a.mean(0), b.mean(0)
    s1, s2 = np.cov(a, rowvar=False), np.cov(b, rowvar=False)
    w1, v1 = np.linalg.eigh(s1)
    root1 = (v1 * np.sqrt(np.clip(w1, 0, None))) @ v1.T
    w = np.linalg.eigvalsh(root1 @ s2 @ root1)
    d = (np.sum((mu1 - mu2) ** 2) + np.trace(s1) + np.trace(s2)
         - 2.0 * np.sum(np.sqrt(np.clip(w, 0, None))))
    return float(max(0.0, d))  # >= 0 up to round-off
