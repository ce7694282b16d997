"""Scoring a reaching run: the end effector against the true target, and what a stream loss did.

* :class:`HandPoints` — the palms of both hands in the HAL's world from the emulator's
  ground-truth bodies (``MujocoBackend.data``, also behind the emulated CAN bank), or by
  forward kinematics of a ground-truth state (e.g. the mock); the palm is the point the
  planner's reach data was made with (:data:`rbfm_sdk.kinematics.HAND_POINT_M`).
* :func:`score_reaching` — :func:`~rbfm_sdk.localization.targets.evaluate_reaching` on the
  nearer hand per tick, time within the radius, localisation errors (all ticks, and
  "steady": away from stream losses and the 0.5 s after them), and per stream loss
  (target ``None`` after it was first seen) the largest per-tick change of the commanded
  joints during the loss and 0.5 s after it against the largest elsewhere in ACTIVE (the
  first 0.5 s of each ACTIVE stretch left out: that is the ramp into the plan).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.types import RobotState
from rbfm_sdk.kinematics import HAND_POINT_M, HANDS
from rbfm_sdk.localization.targets import ReachCriteria, evaluate_reaching

ACTIVE = 3  # rbfm_sdk.runtime.safety.Mode.ACTIVE (not imported: keeps this module light)
SETTLE_S = 0.5  # after a loss, the window in which a late jump would still be counted


class HandPoints:
    """Palm positions ``(2, 3)`` (left, right) in the HAL's world, or ``None`` without truth."""

    def __init__(self, robot: RobotConfig, backend: RobotBackend) -> None:
        self.robot, self.backend = robot, backend
        self._ids: list[int] | None = None
        self._kin: Any = None

    def points(self, state: RobotState | None) -> np.ndarray | None:
        mj = self.backend.emulator()
        if mj is not None and mj.data is not None:
            if self._ids is None:
                self._ids = [mj.model.body(name).id for name in HANDS]
            with mj.lock:
                pos = mj.data.xpos[self._ids].copy()
                rot = mj.data.xmat[self._ids].reshape(-1, 3, 3).copy()
            return pos + rot @ HAND_POINT_M
        if state is None or state.root is None or not state.root.ground_truth:
            return None
        if self._kin is None:
            from rbfm_sdk.kinematics import G1ForwardKinematics

            self._kin = G1ForwardKinematics(self.robot)
        self._kin.set_frame(np.concatenate([state.root.pos_m, state.root.quat_wxyz, state.q_rad]))
        return np.array([self._kin.hand_pos(0), self._kin.hand_pos(1)])


def _episodes(lost: np.ndarray) -> list[tuple[int, int]]:
    """``[start, end)`` index ranges where ``lost`` holds, after it first did not."""
    seen = np.flatnonzero(~lost)
    if seen.size == 0:
        return []
    out, start = [], None
    for i in range(int(seen[0]), len(lost)):
        if lost[i] and start is None:
            start = i
        elif not lost[i] and start is not None:
            out.append((start, i))
            start = None
    if start is not None:
        out.append((start, len(lost)))
    return out


def _joint_steps(ticks: np.ndarray, arrays: dict[str, np.ndarray], dt_s: float) -> np.ndarray:
    """Per monitored tick, the largest |Δ commanded joint| from the previous executed tick,
    where the loop has been ACTIVE for :data:`SETTLE_S` or more (NaN elsewhere: the ramp
    into ACTIVE is not a per-tick change of reaching)."""
    out = np.full(len(ticks), np.nan)
    if not len(arrays.get("tick", ())):
        return out
    active = arrays["mode"] == ACTIVE
    run = np.zeros(len(active), dtype=np.int64)  # consecutive ACTIVE ticks up to each
    for i in range(len(active)):
        run[i] = (run[i - 1] + 1 if i else 1) if active[i] else 0
    settle = int(round(SETTLE_S / dt_s))
    idx = np.searchsorted(arrays["tick"], ticks)
    for j, i in enumerate(idx):
        if 0 < i < len(arrays["tick"]) and arrays["tick"][i] == ticks[j] and run[i] > settle:
            out[j] = float(np.max(np.abs(arrays["command_q"][i] - arrays["command_q"][i - 1])))
    return out


def _rms(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return None if v.size == 0 else round(float(np.sqrt(np.mean(v * v))), 5)


def _max(v: np.ndarray) -> float | None:
    v = v[np.isfinite(v)]
    return None if v.size == 0 else round(float(v.max()), 5)


def loss_report(log: dict[str, np.ndarray], dist: np.ndarray, steps: np.ndarray,
                requests: np.ndarray, dt_s: float) -> list[dict[str, Any]]:
    """One entry per stream loss: when, joint steps in and after it vs elsewhere, distance
    to the target before / at worst / 2 s after, and when the first request with a target
    went out again (reaching resumes)."""
    t, lost = log["t_s"], ~log["available"]
    eps = _episodes(lost)
    settle = int(round(SETTLE_S / dt_s))
    near = np.zeros(len(t), dtype=bool)
    for a, b in eps:
        near[a:min(b + settle, len(t))] = True
    out = []
    for a, b in eps:
        window = slice(a, min(b + settle, len(t)))
        after = min(b + int(round(2.0 / dt_s)), len(t) - 1)
        resumed = requests[(requests[:, 0] >= t[b - 1]) & (requests[:, 1] > 0)] \
            if len(requests) else np.zeros((0, 2))
        out.append({
            "start_s": round(float(t[a]), 3), "end_s": round(float(t[b - 1] + dt_s), 3),
            "max_joint_step_rad": _max(steps[window]),
            "max_joint_step_elsewhere_rad": _max(steps[~near]),
            "p99_joint_step_elsewhere_rad": None if not np.isfinite(steps[~near]).any()
            else round(float(np.nanpercentile(steps[~near], 99)), 5),
            "distance_before_m": round(float(dist[max(a - 1, 0)]), 4),
            "max_distance_during_m": round(float(dist[a:b].max()), 4),
            "distance_2s_after_m": round(float(dist[after]), 4),
            "first_request_with_target_s": None if not len(resumed)
            else round(float(resumed[0, 0]), 3),
        })
    return out


def score_reaching(log: dict[str, np.ndarray], requests: np.ndarray, arrays: dict[str, np.ndarray],
                   criteria: ReachCriteria, dt_s: float) -> dict[str, Any]:
    """The ``reaching`` section of a run summary from the per-tick ``log`` (``t_s``, ``tick``,
    ``ee_w``, ``target_w``, ``available``, ``root_err_m``, ``target_err_m``), the planner
    requests ``(t_s, has_target)`` and the recorder's per-tick arrays."""
    t = log["t_s"]
    out: dict[str, Any] = {"radius_m": criteria.radius_m, "within_s": criteria.within_s}
    scored = len(t) > 0 and np.isfinite(log["ee_w"]).all() and np.isfinite(log["target_w"]).all()
    if scored:
        res = evaluate_reaching(t, log["ee_w"], log["target_w"], criteria)
        dist = np.linalg.norm(log["ee_w"] - log["target_w"], axis=1)
        out.update(scored=True, success=res.success, first_reach_s=res.first_reach_s,
                   time_within_s=round(float((dist <= criteria.radius_m).sum() * dt_s), 3),
                   fraction_within=round(res.fraction_within, 4),
                   mean_distance_m=round(res.mean_distance_m, 4),
                   min_distance_m=round(res.min_distance_m, 4),
                   final_distance_m=round(float(dist[-1]), 4),
                   longest_gap_s=round(res.longest_gap_s, 3))
    else:
        dist = np.full(len(t), np.nan)
        out.update(scored=False, success=None,
                   reason="no scripted target or no ground-truth bodies to score against")
    steps = _joint_steps(log["tick"], arrays, dt_s)
    eps = _episodes(~log["available"])
    steady = np.ones(len(t), dtype=bool)  # away from losses and the 0.5 s after them
    for a, b in eps:
        steady[a:b + int(round(SETTLE_S / dt_s))] = False
    out.update(
        scored_s=round(float(len(t) * dt_s), 3),
        target_lost_s=round(float(sum(b - a for a, b in eps) * dt_s), 3),
        root_error_rms_m=_rms(log["root_err_m"]), target_error_rms_m=_rms(log["target_err_m"]),
        root_error_rms_steady_m=_rms(log["root_err_m"][steady]),
        target_error_rms_steady_m=_rms(log["target_err_m"][steady]),
        requests=int(len(requests)),
        requests_with_target=int(requests[:, 1].sum()) if len(requests) else 0,
        losses=loss_report(log, dist, steps, requests, dt_s) if len(t) else [])
    return out
