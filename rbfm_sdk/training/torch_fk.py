"""Differentiable forward kinematics of the G1's feet in torch, for training losses.

The chains (pelvis → hip pitch/roll/yaw → knee → ankle pitch/roll) and the four sole
spheres of each foot are read from the SDK's MuJoCo model (:func:`rbfm_sdk.g1_model.build_model`),
so the soles are where the emulator and :class:`rbfm_sdk.dynamics.ReferenceDynamics` put them
(a test holds the two to 1e-9 m). Frames are the 36-dim layout of :mod:`rbfm_sdk.motion`
(root pos, root quat wxyz, joints in SDK order: the MuJoCo qpos layout).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import torch
from torch import Tensor

from rbfm_sdk.config import RobotConfig

FEET = ("left_ankle_roll_link", "right_ankle_roll_link")
N_SOLE = 4


def quat_to_matrix(q: Tensor) -> Tensor:
    """``(..., 4)`` wxyz (any norm) → ``(..., 3, 3)``."""
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(1e-8)
    w, x, y, z = q.unbind(-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def axis_angle_matrix(axis: Tensor, angle: Tensor) -> Tensor:
    """Rotation about unit ``axis`` ``(3,)`` by ``angle`` ``(...)`` → ``(..., 3, 3)``."""
    k = torch.zeros(3, 3, dtype=axis.dtype)
    k[0, 1], k[0, 2], k[1, 2] = -axis[2], axis[1], -axis[0]
    k = k - k.T
    s, c = torch.sin(angle)[..., None, None], torch.cos(angle)[..., None, None]
    return torch.eye(3, dtype=axis.dtype) + s * k + (1 - c) * (k @ k)


class FootKinematics(torch.nn.Module):
    """``forward(frames (..., 36))`` → sole sphere bottoms ``(..., 2, 4, 3)`` (left, right),
    in the frames' own coordinates."""

    if TYPE_CHECKING:  # buffers registered in __init__
        offset_p: Tensor
        offset_r: Tensor
        axes: Tensor
        soles: Tensor
        bottom: Tensor

    def __init__(self, robot: RobotConfig) -> None:
        super().__init__()
        from rbfm_sdk.g1_model import build_model

        m = build_model(robot)
        self.chains: list[list[tuple[int, int]]] = []  # per foot: (body, frame index or -1)
        offsets_p: list[np.ndarray] = []
        offsets_r: list[np.ndarray] = []
        axes: list[np.ndarray] = []
        for foot in FEET:
            body, chain = m.body(foot).id, []
            while m.body_parentid[body] != 0:  # up to the pelvis (the free-joint body)
                chain.append(body)
                body = int(m.body_parentid[body])
            chain.reverse()
            links = []
            for b in chain:
                n_j = int(m.body_jntnum[b])
                if n_j > 1:
                    raise ValueError(f"body {m.body(b).name}: {n_j} joints (expected <= 1)")
                col = -1
                axis = np.zeros(3)
                if n_j == 1:
                    j = int(m.body_jntadr[b])
                    if np.any(m.jnt_pos[j] != 0.0):
                        raise ValueError(f"joint {m.joint(j).name}: anchor off the body origin")
                    col, axis = int(m.jnt_qposadr[j]), m.jnt_axis[j]
                links.append((len(offsets_p), col))
                offsets_p.append(m.body_pos[b])
                offsets_r.append(m.body_quat[b])
                axes.append(axis)
            self.chains.append(links)
        soles = np.array([[m.geom_pos[m.geom(f"{side}_sole_{k}").id] for k in range(N_SOLE)]
                          for side in ("left", "right")])
        radius = float(m.geom_size[m.geom("left_sole_0").id, 0])
        self.register_buffer("offset_p", torch.tensor(np.array(offsets_p)))
        self.register_buffer("offset_r", quat_to_matrix(torch.tensor(np.array(offsets_r))))
        self.register_buffer("axes", torch.tensor(np.array(axes)))
        self.register_buffer("soles", torch.tensor(soles))
        self.register_buffer("bottom", torch.tensor([0.0, 0.0, radius]))

    def forward(self, frames: Tensor) -> Tensor:
        f = frames.to(self.offset_p.dtype)
        root_r = quat_to_matrix(f[..., 3:7])
        feet = []
        for side, links in enumerate(self.chains):
            r, p = root_r, f[..., 0:3]
            for i, col in links:
                p = p + (r @ self.offset_p[i][:, None])[..., 0]
                r = r @ self.offset_r[i]
                if col >= 0:
                    r = r @ axis_angle_matrix(self.axes[i], f[..., col])
            sole = (r[..., None, :, :] @ self.soles[side][..., None])[..., 0]
            feet.append(p[..., None, :] + sole)
        return (torch.stack(feet, dim=-3) - self.bottom).to(frames.dtype)
