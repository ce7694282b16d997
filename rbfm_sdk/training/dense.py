"""A dense motion representation for the representation ablation (paper §3.1: "densely
augmented kinematic representations ... burden the generative planner").

``dense = [compact 36 | root linear velocity (3, heading frame of the window) | root angular
velocity (3, body frame) | joint velocities (29)]`` = 71 dims, velocities by backward
differences at 50 fps (the first frame copies the second's). The compact part comes first so
the sampler's quaternion normalisation (dims 3..6) still applies and :func:`to_compact` is a
slice: the redundant channels are generated but not used, which is how a consumer of only
the pose would run a dense-representation planner.
"""

from __future__ import annotations

import torch
from torch import Tensor

from rbfm_sdk.motion import FPS, FRAME_DIM
from rbfm_sdk.training import torch_frames as tf

DENSE_DIM = FRAME_DIM + 3 + 3 + 29


def to_dense(seq: Tensor) -> Tensor:
    """``(B, T, 36)`` → ``(B, T, 71)`` (velocities from consecutive frames of ``seq``)."""
    d = seq.diff(dim=1) * FPS
    lin = torch.cat([d[:, :1, 0:3], d[:, :, 0:3]], dim=1)
    q = seq[..., 3:7]
    conj = q * torch.tensor([1.0, -1.0, -1.0, -1.0], dtype=q.dtype)
    rel = tf.quat_mul(conj[:, :-1], q[:, 1:])  # body-frame rotation between frames
    rel = torch.where(rel[..., :1] < 0, -rel, rel)
    ang = 2.0 * rel[..., 1:] * FPS
    ang = torch.cat([ang[:, :1], ang], dim=1)
    jv = torch.cat([d[:, :1, 7:], d[:, :, 7:]], dim=1)
    return torch.cat([seq, lin, ang, jv], dim=-1)


def to_compact(dense: Tensor) -> Tensor:
    return dense[..., :FRAME_DIM]


class DensePlanner:
    """:class:`~rbfm_sdk.interfaces.Planner` over a dense-representation sampler: 36-dim
    prefix in (densified), 36-dim chunk out (the compact slice)."""

    def __init__(self, sampler, cfg) -> None:  # noqa: ANN001 - PlannerSampler, PlannerConfig
        self.sampler, self.cfg = sampler, cfg
        self.prefix_len, self.chunk_len, self.text_dim = cfg.prefix_len, cfg.chunk_len, \
            cfg.text_dim

    def plan(self, prefix_h, text_emb, target_h, seed: int = 0):  # noqa: ANN001, ANN201
        import numpy as np

        pre = to_dense(torch.as_tensor(np.asarray(prefix_h), dtype=torch.float32)[None])[0]
        text = torch.zeros(self.text_dim) if text_emb is None else torch.as_tensor(text_emb)
        tgt = torch.zeros(3) if target_h is None else torch.as_tensor(target_h,
                                                                       dtype=torch.float32)
        with torch.inference_mode():
            out = self.sampler(pre, text.float(), tgt, text_emb is not None,
                               target_h is not None, int(seed), self.cfg.guidance_text,
                               self.cfg.guidance_target)
        return to_compact(out).double().numpy()
