"""Open-loop tracking of every motion of a directory through the SDK's runtime, one tracker
against the bundle's own (the baseline row, measured in the same invocation).

    python benchmarks/bench_spec_tracker.py --motions DIR --tracker twist2 \
        --tracker-model /path/twist2_1017_20k.onnx [--bundle DIR] [--skip-s 0.1]

Each motion runs as ``rbfm-sdk run --hal mujoco --lockstep --reference FILE`` does (the
:class:`~rbfm_sdk.runtime.runner.Runtime` with a :class:`RunConfig` whose ``reference`` is
the file; the reference player's 1 s lead-in from the robot's stance to the motion's first
frame, then the motion), with the bundle's tracker or the spec policy as the loop's tracker
(:class:`~rbfm_sdk.runtime.models_source.SpecTrackerModels`). Per motion: its duration, how
the run ended before the motion's last frame (``up``; ``fall``: the supervisor's fall; or the
supervisor's fault kind, e.g. ``joint_velocity``: either way the robot was damped, so it is
not "up"), and over the motion's own ticks (after the lead-in, up to its last frame or the
end) the mean absolute joint error (rad, all 29 joints) and the mean pelvis xy error (m)
between the measured and the reference frame of the tick. The importers drop a retargeter's
implausible first frames (TWIST2's example pickles: 40-95 m/s root jumps) and say so;
``--skip-s`` drops more.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

LEAD_IN_TICKS = 50  # ReferencePlayer's blend_s = 1.0 at 50 Hz


def run_motion(frames: np.ndarray, npz: Path, models: Any) -> dict[str, Any]:
    """One lockstep run of ``frames`` (saved to ``npz``) under ``models``' tracker."""
    from rbfm_sdk.runtime.runner import RunConfig, Runtime
    from rbfm_sdk.runtime.safety import Mode

    np.savez(npz, frames=frames)
    n = len(frames)
    config = RunConfig(hal="mujoco", lockstep=True, reference=str(npz), port=None,
                       out_dir=None, duration_s=(n + LEAD_IN_TICKS) / 50 + 0.5)
    t0 = time.monotonic()
    with Runtime(config, models) as rt:
        summary = rt.run()
        a = rt.recorder.arrays()
        faults = [e["fault"] for e in rt.recorder.events if e["kind"] == "fault"]
    wall_s = time.monotonic() - t0
    has_ref = ~np.isnan(a["reference"][:, 0])
    first = int(np.flatnonzero(has_ref)[0]) if has_ref.any() else len(has_ref)
    start, end = first + LEAD_IN_TICKS, first + LEAD_IN_TICKS + n
    window = np.zeros(len(has_ref), dtype=bool)
    window[start:end] = True
    active = a["mode"] == int(Mode.ACTIVE)
    fell = summary["falls"] > 0 or not np.all(active[start:min(end, len(active))]) \
        or len(active) < end
    ended = (faults[0] if faults else "fall") if fell else "up"  # the first fault
    use = window & active & has_ref
    m, r = a["measured"][use], a["reference"][use]
    return {"duration_s": round(n / 50, 2), "fell": bool(fell), "ended": ended,
            "tracked_s": round(int(use.sum()) / 50, 2),
            "joint_err_rad": float(np.abs(m[:, 7:] - r[:, 7:]).mean()) if len(m) else None,
            "pelvis_xy_err_m": float(np.linalg.norm(m[:, :2] - r[:, :2], axis=1).mean())
            if len(m) else None, "wall_s": round(wall_s, 1)}


def print_table(name: str, rows: dict[str, dict[str, Any]]) -> dict[str, Any]:
    print(f"\n{name}")
    print(f"  {'motion':<34}{'dur s':>7}{'ended':>16}{'joint rad':>11}{'pelvis xy m':>13}"
          f"{'wall s':>8}")

    def f(v: float | None, w: int, p: int) -> str:
        return f"{'-':>{w}}" if v is None else f"{v:>{w}.{p}f}"

    for motion, r in rows.items():
        print(f"  {motion:<34}{r['duration_s']:>7.1f}{r['ended']:>16}"
              f"{f(r['joint_err_rad'], 11, 3)}{f(r['pelvis_xy_err_m'], 13, 3)}{r['wall_s']:>8.1f}")
    vals = list(rows.values())
    joint = [r["joint_err_rad"] for r in vals if r["joint_err_rad"] is not None]
    xy = [r["pelvis_xy_err_m"] for r in vals if r["pelvis_xy_err_m"] is not None]
    summary = {"motions": len(vals), "up": sum(not r["fell"] for r in vals),
               "duration_s": round(sum(r["duration_s"] for r in vals), 1),
               "joint_err_rad": float(np.mean(joint)) if joint else None,
               "pelvis_xy_err_m": float(np.mean(xy)) if xy else None,
               "wall_s": round(sum(r["wall_s"] for r in vals), 1)}
    label = f"all ({summary['up']}/{summary['motions']} up)"
    print(f"  {label:<34}{summary['duration_s']:>7.1f}{'':>16}"
          f"{f(summary['joint_err_rad'], 11, 3)}{f(summary['pelvis_xy_err_m'], 13, 3)}"
          f"{summary['wall_s']:>8.1f}")
    return summary


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--motions", required=True, help="directory of motion files")
    parser.add_argument("--tracker", default=None, metavar="NAME|SPEC.yaml",
                        help="the spec policy to run as the tracker (e.g. twist2); without "
                             "it only the bundle's tracker runs")
    parser.add_argument("--tracker-model", default=None, metavar="PATH")
    parser.add_argument("--bundle", default=None, help="default: the shipped demo bundle")
    parser.add_argument("--no-baseline", action="store_true",
                        help="skip the bundle tracker's rows")
    parser.add_argument("--skip-s", type=float, default=0.0,
                        help="seconds dropped at the start of each file (default 0)")
    parser.add_argument("--max-motions", type=int, default=0, help="0: all")
    parser.add_argument("--out", default=None, help="write the tables as JSON here")
    args = parser.parse_args()

    import torch

    from rbfm_sdk.runtime.models_source import SpecTrackerModels, resolve_bundle
    from rbfm_sdk.runtime.reference import load_reference

    torch.set_num_threads(1)
    files = sorted(p for p in Path(args.motions).iterdir()
                   if p.suffix in (".pkl", ".csv", ".npz"))[: args.max_motions or None]
    if not files:
        print(f"no .pkl / .csv / .npz motion in {args.motions}", file=sys.stderr)
        return 2
    skip = int(round(args.skip_s * 50))
    motions = {p.name: load_reference(p)[skip:] for p in files}
    bundle = resolve_bundle(args.bundle, preload_text=False)
    systems: dict[str, Any] = {}
    if args.tracker:
        systems[f"{args.tracker} (spec policy)"] = SpecTrackerModels(
            bundle=bundle, spec=args.tracker, model=args.tracker_model)
    if not args.no_baseline:
        systems["bundle tracker (baseline)"] = bundle
    print(f"{len(motions)} motions from {args.motions} ({sum(map(len, motions.values())) / 50:.0f}"
          f" s), first {args.skip_s:g} s of each dropped; lockstep MuJoCo, --reference")
    out: dict[str, Any] = {"command": " ".join(sys.argv), "skip_s": args.skip_s, "systems": {}}
    with tempfile.TemporaryDirectory() as tmp:
        for name, models in systems.items():
            rows = {m: run_motion(fr, Path(tmp) / f"{Path(m).stem}.npz", models)
                    for m, fr in motions.items()}
            out["systems"][name] = {"motions": rows, "summary": print_table(name, rows)}
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
