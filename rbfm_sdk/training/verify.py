"""``rbfm-sdk train corpus --verify --motions DIR``: physically verified motion out of a
directory of motion files — the paper's physical curation (§3 "High-Quality Data
Curation", appendix "Data": raw kinematic motion is executed in a simulator and what is
dynamically invalid is dropped).

Each clip (every file the importers read, :func:`rbfm_sdk.bench.tracking.load_cases`) is
executed open loop in the emulator under a tracker (the bundle's by default, or a spec
policy, or ``pd``), exactly as ``rbfm-sdk bench --suite tracking`` runs it but without
pushes: lockstep MuJoCo, the motion anchored at the robot's heading frame after a 1 s
lead-in. The corpus motion is then **what the robot did**: the measured 50 Hz state of the
motion's ticks (``[root pos (3), root quat wxyz (4), 29 joints SDK order]``, the telemetry's
``measured`` rows from the first motion tick to the last), not the reference. A clip is
dropped on the paper's failure criteria (:mod:`rbfm_sdk.bench.tracking`): a fall (pelvis
or torso at or below 0.30 m), any single frame's root-relative MPJPE at or above 100 mm
(the robot did something else than the clip says), a global xy drift at or above 3 m, or a
supervisor fault; a file the importers refuse is dropped with their reason.

The output is a corpus directory (:func:`rbfm_sdk.training.corpus.write_corpus`: what
``rbfm-sdk train planner`` reads), each kept clip labelled from its file name
(:func:`~rbfm_sdk.training.importers.label_from_name`) and assigned to ``train`` or to the
held-out ``test`` split by a hash of its name (:func:`held_out_names`; ``held_out``: the
share held out), with the dataset card (``card.json`` / ``CARD.md``) and the verification
card (``VERIFY.md`` / ``verify.json``): how many clips were kept, and for each dropped one
why.
"""

from __future__ import annotations

import json
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from rbfm_sdk.bench.tracking import (
    DRIFT_FAIL_M,
    FALL_HEIGHT_M,
    MPJPE_FAIL_MM,
    BodyFK,
    MotionCase,
    TrackerChoice,
    load_cases,
    model_source,
    run_episodes,
    tracking_metrics,
)
from rbfm_sdk.errors import ConfigError

#: why a clip was dropped, by the tracking metrics' first failure
REASONS = {"fall": f"fell (pelvis or torso <= {FALL_HEIGHT_M:.2f} m)",
           "mpjpe": f"a frame's root-relative MPJPE >= {MPJPE_FAIL_MM:.0f} mm",
           "drift": f"global xy drift >= {DRIFT_FAIL_M:.0f} m",
           "ended": "the run ended before the clip's last frame"}


@dataclass(frozen=True, kw_only=True)
class ClipResult:
    """One clip's verification: its metrics, whether it was kept, why not, and (kept) the
    measured frames ``(T, 36)`` that become the corpus motion."""

    case: MotionCase
    metrics: dict[str, Any]
    kept: bool
    reason: str | None
    frames: np.ndarray | None


def reason_of(m: dict[str, Any]) -> str | None:
    """The card's reason for a dropped clip (``None``: kept), with when it happened."""
    f = m["failure"]
    if f is None:
        return None
    what = REASONS.get(f) or f"supervisor fault {f.split(':', 1)[-1]} (the robot was damped)"
    extra = ""
    if f == "mpjpe" and m.get("max_mpjpe_rel_mm") is not None:
        extra = f", worst {m['max_mpjpe_rel_mm']:.0f} mm"
    elif f == "drift" and m.get("drift_m") is not None:
        extra = f", up to {m['drift_m']:.2f} m"
    also = [x for x in m.get("failures", ()) if x != f]
    if also:
        extra += f" (later also: {', '.join(also)})"
    return f"{what} at {m['t_fail_s']:.2f} s of {m['motion_s']:.2f} s{extra}"


def measured_frames(arrays: dict[str, np.ndarray], n_frames: int,
                    lead_in_ticks: int = 50) -> np.ndarray:
    """The measured state of the clip's ``n_frames`` ticks (after the lead-in from the
    first tick with a reference), float64 ``(n_frames, 36)``."""
    has_ref = np.all(np.isfinite(arrays["reference"]), axis=1)
    start = int(np.flatnonzero(has_ref)[0]) + lead_in_ticks
    out = np.array(arrays["measured"][start:start + n_frames], dtype=np.float64)
    if len(out) != n_frames:
        raise ValueError(f"measured_frames: {len(out)} ticks recorded, {n_frames} asked")
    return out


def verify_clips(motions: str | Path, *, tracker: TrackerChoice, bundle: Any,
                 fps: float | None = None, quat_order: str | None = None, exact: bool = False,
                 log: Callable[[str], Any] | None = None
                 ) -> tuple[list[ClipResult], dict[str, str], dict[str, Any]]:
    """Execute every clip of ``motions`` under ``tracker``; the results in file order, the
    files refused by the importers (name → reason) and the engine's counts."""
    fk = BodyFK()
    with tempfile.TemporaryDirectory(prefix="rbfm-verify-") as tmp:
        cases, refused = load_cases(motions, tmp, seed=0, pushes=False, fps=fps,
                                    quat_order=quat_order, log=log)
        results: dict[int, ClipResult] = {}

        def done(c: MotionCase, ep: Any) -> None:
            arrays = ep.recorder.arrays()
            m = tracking_metrics(arrays, ep.recorder.events, fk, c.n_frames)
            why = reason_of(m)
            results[c.index] = ClipResult(
                case=c, metrics=m, kept=why is None, reason=why,
                frames=measured_frames(arrays, c.n_frames) if why is None else None)

        stats: dict[str, Any] = {"ran": 0, "wall_s": 0.0}
        if cases:
            stats = run_episodes(model_source(tracker, bundle), cases, exact=exact,
                                 on_episode=done)
    return [results[c.index] for c in cases], refused, stats


def clip_name(case: MotionCase) -> str:
    """The corpus motion's name: the file's path in the directory, without its suffix."""
    p = Path(case.name)
    return str(p.with_suffix("")).replace("/", "__")


def held_out_names(names: list[str], share: float) -> set[str]:
    """The names of the held-out split: ``round(share * len(names))`` of them (at least one
    where ``share > 0`` and there are two or more), those whose name hashes lowest — so a
    clip's split depends on its name and the directory's size only, not on file order."""
    import hashlib

    if share <= 0.0 or len(names) < 2:
        return set()
    k = min(len(names) - 1, max(1, round(share * len(names))))
    ranked = sorted(names, key=lambda n: hashlib.sha256(n.encode()).hexdigest())
    return set(ranked[:k])


def verify_corpus(motions: str | Path, out: str | Path, *, tracker: TrackerChoice,
                  bundle: Any, held_out: float = 0.1, fps: float | None = None,
                  quat_order: str | None = None, exact: bool = False,
                  log: Callable[[str], Any] | None = None) -> dict[str, Any]:
    """Verify every clip of ``motions`` (module docstring) and write the corpus of the kept
    ones to ``out``; returns the dataset card (its ``curation`` the verification card).
    :class:`ConfigError` when no clip is kept (the verification card is written anyway)."""
    from rbfm_sdk.training.corpus import single_label, write_corpus
    from rbfm_sdk.training.importers import label_from_name

    if not 0.0 <= held_out < 1.0:
        raise ConfigError(f"--held-out {held_out}: must be in [0, 1)")
    t0 = time.perf_counter()
    clips, refused, stats = verify_clips(motions, tracker=tracker, bundle=bundle, fps=fps,
                                         quat_order=quat_order, exact=exact, log=log)
    motions_out = []
    rows = []
    test = held_out_names([clip_name(r.case) for r in clips if r.kept], held_out)
    for r in clips:
        name = clip_name(r.case)
        split = "test" if name in test else "train"
        m = r.metrics
        rows.append({"clip": r.case.name, "name": name, "kept": r.kept, "reason": r.reason,
                     "split": split if r.kept else None, "seconds": m["motion_s"],
                     "mpjpe_rel_mm": m["mpjpe_rel_mm"], "max_mpjpe_rel_mm":
                     m["max_mpjpe_rel_mm"], "drift_m": m["drift_m"],
                     "joint_err_rad": m["joint_err_rad"]})
        if r.kept:
            assert r.frames is not None
            label = label_from_name(Path(r.case.name).stem)
            mo = single_label(name, r.frames.astype(np.float32), label.replace(" ", "_"),
                              (label,), source=f"verified:{tracker.name}")
            motions_out.append(replace(mo, split=split))
    kept = [r for r in rows if r["kept"]]
    card_v = {
        "verified_under": {"tracker": tracker.name, "kind": tracker.kind, "spec": tracker.spec,
                           "model_sha256": tracker.model_sha256, "bundle": bundle.path,
                           "engine": bundle.engine},
        "criteria": {"fall_height_m": FALL_HEIGHT_M, "mpjpe_fail_mm": MPJPE_FAIL_MM,
                     "drift_fail_m": DRIFT_FAIL_M, "supervisor_fault": True,
                     "pushes": False},
        "frames": "measured 50 Hz state of the motion's ticks (after a 1 s lead-in)",
        "motions_dir": str(motions), "files": len(clips) + len(refused),
        "checked": len(clips), "kept": len(kept), "dropped": len(clips) - len(kept),
        "refused": len(refused), "kept_s": round(sum(r["seconds"] for r in kept), 2),
        "held_out": held_out,
        "splits": {s: sum(r["split"] == s for r in kept) for s in ("train", "test")},
        "dropped_clips": {r["clip"]: r["reason"] for r in rows if not r["kept"]},
        "refused_files": refused, "clips": rows,
        "wall_s": round(time.perf_counter() - t0, 1), "engine_stats": stats}
    outp = Path(out)
    outp.mkdir(parents=True, exist_ok=True)
    (outp / "verify.json").write_text(json.dumps(card_v, indent=1) + "\n")
    (outp / "VERIFY.md").write_text(verify_markdown(card_v))
    if not motions_out:
        raise ConfigError(f"--verify: no clip of {motions} passed under {tracker.name} "
                          f"({len(clips)} checked, {len(refused)} refused); see "
                          f"{outp / 'VERIFY.md'}")
    summary = {k: card_v[k] for k in ("verified_under", "criteria", "files", "checked", "kept",
                                       "dropped", "refused", "kept_s", "splits",
                                       "dropped_clips", "refused_files")}
    return write_corpus(motions_out, outp, name=f"verified ({tracker.name})",
                        curation=summary)


def verify_markdown(card: dict[str, Any]) -> str:
    """``VERIFY.md``: the counts, the criteria, then one row per clip."""
    v = card["verified_under"]
    lines = [f"# Verification card: {card['motions_dir']}", "",
             f"{card['kept']} of {card['checked']} clips kept ({card['kept_s']:.1f} s: train "
             f"{card['splits']['train']}, held-out test {card['splits']['test']}), "
             f"{card['dropped']} dropped, {card['refused']} files refused by the importers; "
             f"executed open loop under `{v['tracker']}` ("
             + (f"spec policy {v['spec']}, model sha256 {v['model_sha256'][:12]}…"
                if v["spec"] else {"bundle": "the bundle's tracker",
                                   "pd": "reference joints to the joint PD"}[v["kind"]])
             + f") in the emulator, bundle {v['bundle']} ({v['engine']}), no "
             f"pushes; wall {card['wall_s']:.0f} s.", "",
             "Kept frames: the *measured* 50 Hz state of the robot over the clip's ticks "
             "(root position, root quaternion wxyz, 29 joints), not the reference. Dropped "
             f"on the paper's failure criteria: a fall (pelvis or torso <= "
             f"{FALL_HEIGHT_M:.2f} m), a frame's root-relative MPJPE >= "
             f"{MPJPE_FAIL_MM:.0f} mm, global xy drift >= {DRIFT_FAIL_M:.0f} m, or a "
             "supervisor fault.", "",
             "| clip | s | kept | split | E_r MPJPE mm (max) | max drift m | why dropped |",
             "|---|---|---|---|---|---|---|"]

    def f(x: float | None, p: int) -> str:
        return "-" if x is None else f"{x:.{p}f}"

    for r in card["clips"]:
        lines.append(f"| {r['clip']} | {r['seconds']:.1f} | {'yes' if r['kept'] else 'no'} | "
                     f"{r['split'] or '-'} | {f(r['mpjpe_rel_mm'], 1)} "
                     f"({f(r['max_mpjpe_rel_mm'], 0)}) | {f(r['drift_m'], 2)} | "
                     f"{r['reason'] or ''} |")
    for name, why in card["refused_files"].items():
        lines.append(f"| {name} | - | no | - | - | - | refused: {why} |")
    return "\n".join(lines) + "\n"

