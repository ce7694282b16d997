"""The ego-centric reset around one planner call (paper §3.2 "Zero-Shot Dynamic Target
Reaching via Ego-Centric Reset").

At every replan the measured prefix and the target are moved into the heading frame of the
newest measured frame (origin at its xy on the floor, x along its heading), the planner
plans there, and the chunk is moved back into the world frame. The planner therefore only
ever sees scenes that start at its own origin; momentum is carried by the prefix.

``frame_w`` names another frame to plan in, for the ablation of this reset (the paper's
§4 ablations; ``ReplanConfig.frame = "start"``, ``rbfm-sdk bench --systems no-ego-reset``):
the heading frame fixed at the episode's start, so that the planner sees the scene drift
away from its origin as the robot moves. Both go through this one transform; only the
origin differs.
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
    frame_w: np.ndarray | None = None,
) -> np.ndarray:
    """Plan one chunk from a world-frame prefix ``(prefix_len, 36)`` and target ``(3,)``, in
    the heading frame of ``frame_w`` (a world-frame frame ``(36,)``, or its root position
    and wxyz quaternion ``(7,)``; default: the newest frame of the prefix, the ego-centric
    reset).

    Returns the chunk ``(chunk_len, 36)`` in the world frame with unit quaternions. Raises
    :class:`PlannerError` for a wrong shape or non-finite output.
    """
    prefix_w = np.asarray(prefix_w, dtype=np.float64)
    ref = prefix_w[-1] if frame_w is None else np.asarray(frame_w, dtype=np.float64)
    origin, yaw = math3d.heading_frame(ref[ROOT_POS], ref[ROOT_QUAT])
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
