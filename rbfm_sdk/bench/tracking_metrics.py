"""The tracker evaluation's metrics (the paper's appendix "Metrics"), from one episode's
telemetry: :func:`tracking_metrics` per episode, :func:`aggregate` per tracker row,
:func:`table` for ``table.md``.

An episode, over the motion's own ticks (after the lead-in, up to its last frame), fails on
the first of (the paper's criteria):

* a fall: the pelvis or the torso at or below :data:`FALL_HEIGHT_M` (0.30 m; forward
  kinematics of the measured state), or the supervisor's fall fault;
* a single frame's root-relative MPJPE at or above :data:`MPJPE_FAIL_MM` (100 mm);
* the global xy drift (measured pelvis xy against the reference's) at or above
  :data:`DRIFT_FAIL_M` (3 m);

and on any other supervisor fault (a joint over its velocity limit...: the robot is damped,
so it is no longer tracking). Metrics per episode: ``success``, ``fell``, ``fault``,
``failure`` (which criterion first, ``t_fail_s`` when), ``mpjpe_rel_mm`` (mean root-relative
MPJPE: the :data:`~rbfm_sdk.kinematics.TRACKED_BODIES` relative to the root in its heading
frame), ``max_mpjpe_rel_mm``, ``mpjpe_abs_mm`` (mean absolute MPJPE: the same bodies in the
world, so the root's drift counts), ``drift_m`` (the largest global xy drift),
``final_drift_m`` and ``mean_drift_m``, ``joint_err_rad`` (mean absolute joint error),
``survival_s`` (seconds of the motion before a fall or fault; the whole motion without
one) and ``survival`` (its share of the motion). The errors are means over the ticks
before a fall or fault. Aggregates: rates with their 95 % Wilson interval, means with
Student's t interval (:mod:`rbfm_sdk.bench.stats`).
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from rbfm_sdk.bench.stats import t_interval, wilson, with_interval
from rbfm_sdk.kinematics import TrackedBodies, heading_local
from rbfm_sdk.motion import FPS, JOINTS

#: the paper's failure criteria (appendix "Metrics")
FALL_HEIGHT_M = 0.30
MPJPE_FAIL_MM = 100.0
DRIFT_FAIL_M = 3.0
#: the reference player's lead-in (``ReferencePlayer(blend_s=1.0)``): not scored
LEAD_IN_S = 1.0


class BodyFK:
    """World and root-relative positions of the tracked bodies for a 36-dim frame."""

    def __init__(self, model: Any = None) -> None:
        if model is None:
            from rbfm_sdk.config import load_robot_config
            from rbfm_sdk.g1_model import build_model

            model = build_model(load_robot_config())
        self.fk = TrackedBodies(model)
        names = [model.body(int(i)).name for i in self.fk.ids]
        self.pelvis, self.torso = names.index("pelvis"), names.index("torso_link")

    def world(self, frame: np.ndarray) -> np.ndarray:
        """``(k, 3)`` world positions of the tracked bodies."""
        fk = self.fk
        fk.data.qpos[:] = frame
        fk._mj.mj_kinematics(fk.model, fk.data)
        return np.array(fk.data.xpos[fk.ids])

    @staticmethod
    def local(world: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """``world`` relative to ``frame``'s root, in its heading frame (as the bench's)."""
        return heading_local(world, frame[0:3], frame[3:7])


def frame_errors(fk: BodyFK, measured: np.ndarray, reference: np.ndarray
                 ) -> dict[str, float]:
    """One tick's errors: root-relative and absolute MPJPE (mm), pelvis xy drift (m), the
    measured pelvis and torso heights (m)."""
    wm, wr = fk.world(measured), fk.world(reference)
    rel = np.linalg.norm(fk.local(wm, measured) - fk.local(wr, reference), axis=-1).mean()
    return {"rel_mm": float(rel) * 1e3,
            "abs_mm": float(np.linalg.norm(wm - wr, axis=-1).mean()) * 1e3,
            "drift_m": float(np.linalg.norm(measured[:2] - reference[:2])),
            "pelvis_z_m": float(wm[fk.pelvis, 2]), "torso_z_m": float(wm[fk.torso, 2])}


def tracking_metrics(arrays: dict[str, np.ndarray], events: Sequence[dict[str, Any]],
                     fk: BodyFK, n_frames: int, lead_in_ticks: int = int(LEAD_IN_S * FPS)
                     ) -> dict[str, Any]:
    """The module docstring's metrics of one episode from its telemetry (``measured`` and
    ``reference`` frames per tick, the fault events): over the ``n_frames`` motion ticks
    that follow the lead-in of ``lead_in_ticks`` from the first tick with a reference."""
    ticks = arrays["tick"]
    has_ref = np.all(np.isfinite(arrays["reference"]), axis=1)
    motion_s = n_frames / FPS
    faults = [e for e in events if e.get("kind") == "fault"]
    first = int(np.flatnonzero(has_ref)[0]) if has_ref.any() else len(ticks)
    start = first + lead_in_ticks
    end = start + n_frames
    fault_row = None
    if faults:
        fault_row = int(np.searchsorted(ticks, faults[0]["tick"]))
    stop = min(end, len(ticks), fault_row if fault_row is not None else end)
    rows = [r for r in range(start, stop) if has_ref[r]]
    errs = [frame_errors(fk, arrays["measured"][r], arrays["reference"][r]) for r in rows]

    def first_row(bad: Callable[[dict[str, float]], bool]) -> int | None:
        return next((r for r, e in zip(rows, errs, strict=True) if bad(e)), None)

    fail_rows: dict[str, int] = {}
    fall_row = first_row(lambda e: min(e["pelvis_z_m"], e["torso_z_m"]) <= FALL_HEIGHT_M)
    fall_fault = next((e for e in faults if e.get("fault") == "fall"), None)
    if fall_fault is not None:
        r = int(np.searchsorted(ticks, fall_fault["tick"]))
        if r < end:
            fall_row = r if fall_row is None else min(fall_row, r)
    if fall_row is not None:
        fail_rows["fall"] = fall_row
    if fault_row is not None and fault_row < end and (fall_fault is None
                                                      or fall_fault is not faults[0]):
        fail_rows[f"fault:{faults[0].get('fault')}"] = fault_row
    mp = first_row(lambda e: e["rel_mm"] >= MPJPE_FAIL_MM)
    if mp is not None:
        fail_rows["mpjpe"] = mp
    dr = first_row(lambda e: e["drift_m"] >= DRIFT_FAIL_M)
    if dr is not None:
        fail_rows["drift"] = dr
    if not fail_rows and len(ticks) < end:
        fail_rows["ended"] = len(ticks)  # the run stopped before the motion's end
    failure = min(fail_rows, key=lambda k: fail_rows[k]) if fail_rows else None
    down = [r for k, r in fail_rows.items() if k == "fall" or k.startswith("fault")
            or k == "ended"]
    survival_s = motion_s if not down else max(0.0, (min(down) - start) / FPS)
    survival_s = min(survival_s, motion_s)

    def mean(key: str) -> float | None:
        return float(np.mean([e[key] for e in errs])) if errs else None

    m, r_ = arrays["measured"][rows], arrays["reference"][rows]
    return {"success": failure is None, "fell": "fall" in fail_rows,
            "fault": faults[0].get("fault") if faults else None,
            "failure": failure,
            "t_fail_s": None if failure is None else round((fail_rows[failure] - start) / FPS,
                                                           2),
            "failures": sorted(fail_rows),
            "mpjpe_rel_mm": mean("rel_mm"),
            "max_mpjpe_rel_mm": max((e["rel_mm"] for e in errs), default=None),
            "mpjpe_abs_mm": mean("abs_mm"),
            "drift_m": max((e["drift_m"] for e in errs), default=None),
            "final_drift_m": errs[-1]["drift_m"] if errs else None,
            "mean_drift_m": mean("drift_m"),
            "joint_err_rad": float(np.abs(m[:, JOINTS] - r_[:, JOINTS]).mean())
            if len(rows) else None,
            "motion_s": round(motion_s, 2), "survival_s": round(survival_s, 2),
            "survival": survival_s / motion_s if motion_s > 0 else 0.0,
            "tracked_ticks": len(rows)}


def aggregate(episodes: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """A row's rates (Wilson) and means (Student's t), each with ``KEY_ci``; the failures
    by first criterion."""
    out: dict[str, Any] = {"episodes": len(episodes)}
    for key, field_ in (("success_rate", "success"), ("fall_rate", "fell")):
        k = sum(bool(e[field_]) for e in episodes)
        out[key] = k / len(episodes) if episodes else None
        ci = wilson(k, len(episodes))
        out[key + "_ci"] = None if ci is None else list(ci)
    for key, high in (("mpjpe_rel_mm", None), ("mpjpe_abs_mm", None), ("drift_m", None),
                      ("mean_drift_m", None), ("joint_err_rad", None), ("survival", 1.0),
                      ("survival_s", None)):
        vals = [float(e[key]) for e in episodes if e.get(key) is not None]
        out[key] = float(np.mean(vals)) if vals else None
        ci = t_interval(vals, low=0.0, high=high)
        out[key + "_ci"] = None if ci is None else list(ci)
    counts: dict[str, int] = {}
    for e in episodes:
        if e["failure"] is not None:
            counts[e["failure"]] = counts.get(e["failure"], 0) + 1
    out["failures"] = dict(sorted(counts.items()))
    return out


def table(results: dict[str, Any]) -> str:
    """``table.md``: one row per tracker, then what each row's failures were."""
    f = with_interval
    lines = ["| tracker | episodes | success | falls | E_r MPJPE mm | E_a MPJPE mm "
             "| max xy drift m | joint err rad | survival | first failures |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for name, row in results["trackers"].items():
        a = row["aggregate"]
        fails = ", ".join(f"{k} {v}" for k, v in a["failures"].items()) or "-"
        lines.append(f"| {name} | {a['episodes']} | {f(a, 'success_rate', '.0%')} | "
                     f"{f(a, 'fall_rate', '.0%')} | {f(a, 'mpjpe_rel_mm', '.1f')} | "
                     f"{f(a, 'mpjpe_abs_mm', '.0f')} | {f(a, 'drift_m', '.2f')} | "
                     f"{f(a, 'joint_err_rad', '.3f')} | {f(a, 'survival', '.0%')} | "
                     f"{fails} |")
    c = results["config"]
    pushed = sum(e["push"] is not None for e in
                 next(iter(results["trackers"].values()))["episodes"]) \
        if results["trackers"] else 0
    lines += ["", f"{c['motions_run']} motions of {c['motions']} ({c['motion_s']:.0f} s) "
              f"tracked open loop per tracker, lockstep MuJoCo, seed {c['seed']}, "
              f"{'pushes on ' + str(pushed) + ' (100 N, 0.1 s)' if c['pushes'] else 'no pushes'}"
              f"; bundle {c['bundle']} ({c['engine']}); wall {results['wall_s']:.0f} s. "
              "Success: no fall (pelvis or torso <= 0.30 m), every frame's root-relative "
              "MPJPE < 100 mm, global xy drift < 3 m, no supervisor fault. Brackets: 95 % "
              "intervals (Wilson for rates, Student's t for means). E_r: root-relative, E_a: "
              "absolute (world) MPJPE of the 14 tracked bodies, over the motion's ticks "
              "before a fall or fault."]
    for name, why in (c.get("refused") or {}).items():
        lines.append(f"\nnot run: {name}: {why}")
    return "\n".join(lines) + "\n"
