"""Batched torch versions of the heading-frame moves the recipe needs during self-rollout.

Frames ``(B, T, 36)``: root pos, root quat wxyz, joints (as :mod:`rbfm_sdk.motion`).
"""

from __future__ import annotations

import torch
from torch import Tensor


def quat_mul(a: Tensor, b: Tensor) -> Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack([
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    ], dim=-1)


def quat_yaw(q: Tensor) -> Tensor:
    w, x, y, z = q.unbind(-1)
    return torch.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))


def yaw_quat(yaw: Tensor) -> Tensor:
    h = 0.5 * yaw
    zero = torch.zeros_like(h)
    return torch.stack([torch.cos(h), zero, zero, torch.sin(h)], dim=-1)


def to_heading(frames: Tensor, ref: Tensor) -> Tensor:
    """Move ``frames`` ``(B, T, 36)`` into the heading frame of ``ref`` ``(B, 36)``:
    origin at the ref root's xy (z kept), x along its yaw. Quaternions renormalised."""
    yaw = quat_yaw(ref[:, 3:7])  # (B,)
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    dx = frames[..., 0] - ref[:, None, 0]
    dy = frames[..., 1] - ref[:, None, 1]
    pos = torch.stack([c * dx + s * dy, -s * dx + c * dy, frames[..., 2]], dim=-1)
    q = frames[..., 3:7]
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    q = quat_mul(yaw_quat(-yaw)[:, None, :].expand_as(q), q)
    q = torch.where(q[..., :1] < 0, -q, q)  # w >= 0: rotations within ±π of the new heading
    return torch.cat([pos, q, frames[..., 7:]], dim=-1)


def point_to_heading(p: Tensor, ref: Tensor) -> Tensor:
    """Points ``(B, 3)`` into the heading frame of ``ref`` ``(B, 36)``."""
    yaw = quat_yaw(ref[:, 3:7])
    c, s = torch.cos(yaw), torch.sin(yaw)
    dx, dy = p[:, 0] - ref[:, 0], p[:, 1] - ref[:, 1]
    return torch.stack([c * dx + s * dy, -s * dx + c * dy, p[:, 2]], dim=-1)


def point_from_heading(p: Tensor, ref: Tensor) -> Tensor:
    """Inverse of :func:`point_to_heading`."""
    yaw = quat_yaw(ref[:, 3:7])
    c, s = torch.cos(yaw), torch.sin(yaw)
    return torch.stack([c * p[:, 0] - s * p[:, 1] + ref[:, 0],
                        s * p[:, 0] + c * p[:, 1] + ref[:, 1], p[:, 2]], dim=-1)


def from_heading(frames: Tensor, ref: Tensor) -> Tensor:
    """Inverse of :func:`to_heading` for frames ``(B, T, 36)`` given in the heading frame of
    ``ref`` ``(B, 36)`` (a frame in the outer frame)."""
    yaw = quat_yaw(ref[:, 3:7])
    c, s = torch.cos(yaw)[:, None], torch.sin(yaw)[:, None]
    x, y = frames[..., 0], frames[..., 1]
    pos = torch.stack([c * x - s * y + ref[:, None, 0], s * x + c * y + ref[:, None, 1],
                       frames[..., 2]], dim=-1)
    q = quat_mul(yaw_quat(yaw)[:, None, :].expand_as(frames[..., 3:7]), frames[..., 3:7])
    return torch.cat([pos, q, frames[..., 7:]], dim=-1)
