"""The ego-centric reset around one planner call (paper §3.2 "Zero-Shot Dynamic Target
Reaching via Ego-Centric Reset").

At every replan the measured prefix and the target are moved into the heading frame of the
newest measured frame (origin at its xy on the floor, x along its heading), the planner
plans there, and the chunk is moved back into the world frame. The planner therefore only
ever sees scenes that start at its own origin; momentum is carried by the prefix.
"""

from __future__ import annotations

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.errors import PlannerError
from rbfm_sdk.interfaces import Planner
from rbfm_sdk.motion import FRAME_DIM, ROOT_POS, ROOT_QUAT


def plan_world(
    planner: Planner,
    prefix_w: np.ndarray,
    text_emb: np.ndarray | None,
    target_w: np.ndarray | None,
    seed: int = 0,
) -> np.ndarray:
    """Plan one chunk from a world-frame prefix ``(prefix_len, 36)`` and target ``(3,)``.

    Returns the chunk ``(chunk_len, 36)`` in the world frame with unit quaternions. Raises
    :class:`PlannerError` for a wrong shape or non-finite output.
    """
    prefix_w = np.asarray(prefix_w, dtype=np.float64)
    newest = prefix_w[-1]
    origin, yaw = math3d.heading_frame(newest[ROOT_POS], newest[ROOT_QUAT])
    prefix_h = math3d.frames_to_heading(prefix_w, origin, yaw)
    target_h = None if target_w is None else math3d.point_to_heading(target_w, origin, yaw)
    chunk_h = np.asarray(planner.plan(prefix_h, text_emb, target_h, seed), dtype=np.float64)
    expected = (planner.chunk_len, FRAME_DIM)
    if chunk_h.shape != expected:
        raise PlannerError(f"planner returned a chunk of shape {chunk_h.shape}, "
                           f"expected {expected}")
    if not np.all(np.isfinite(chunk_h)):
        bad = int(np.flatnonzero(~np.isfinite(chunk_h).all(axis=1))[0])
        raise PlannerError(f"planner returned non-finite values (first at frame {bad})")
    chunk_w = math3d.frames_from_heading(chunk_h, origin, yaw)
    chunk_w[:, ROOT_QUAT] = math3d.normalize(chunk_w[:, ROOT_QUAT])
    return chunk_w
