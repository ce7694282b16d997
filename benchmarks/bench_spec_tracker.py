"""Open-loop tracking of every motion of a directory, one spec-policy tracker against the
bundle's own (the baseline row, measured in the same invocation): a thin front end of the
tracker evaluation, ``rbfm-sdk bench --suite tracking`` (:mod:`rbfm_sdk.bench.tracking`),
without pushes, printing the joint and pelvis errors per motion.

    python benchmarks/bench_spec_tracker.py --motions DIR --tracker twist2 \
        --tracker-model /path/twist2_1017_20k.onnx [--bundle DIR] [--skip-s 0.1]

Each motion runs as ``rbfm-sdk run --hal mujoco --lockstep --reference FILE`` does (the
reference player's 1 s lead-in from the robot's stance to the motion's first frame, then the
motion) on the suite's batched engine. Per motion: its duration, how the run ended before
the motion's last frame (``up``; ``fall``; or the supervisor's fault kind, e.g.
``joint_velocity``: either way the robot was damped, so it is not "up"), and over the
motion's own ticks before that the mean absolute joint error (rad, all 29 joints) and the
mean pelvis xy error (m) between the measured and the reference frame of the tick; the
suite's success (the paper's criteria) and root-relative MPJPE beside them. The importers
drop a retargeter's implausible first frames (TWIST2's example pickles: 40-95 m/s root
jumps) and say so; ``--skip-s`` drops more. For pushes, intervals and the PD row use the
suite itself.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np


def legacy_row(e: dict[str, Any]) -> dict[str, Any]:
    """A suite episode as this script's row."""
    down = e["fell"] or e["fault"] is not None
    ended = "up" if not down else ("fall" if e["fell"] and e["fault"] in (None, "fall")
                                   else str(e["fault"]))
    return {"duration_s": e["motion_s"], "fell": bool(down), "ended": ended,
            "tracked_s": round(e["tracked_ticks"] / 50, 2),
            "joint_err_rad": e["joint_err_rad"], "pelvis_xy_err_m": e.get("mean_drift_m"),
            "mpjpe_rel_mm": e["mpjpe_rel_mm"], "success": e["success"]}


def print_table(name: str, rows: dict[str, dict[str, Any]], wall_s: float) -> dict[str, Any]:
    print(f"\n{name}")
    print(f"  {'motion':<34}{'dur s':>7}{'ended':>16}{'joint rad':>11}{'pelvis xy m':>13}"
          f"{'E_r mm':>8}{'success':>9}")

    def f(v: float | None, w: int, p: int) -> str:
        return f"{'-':>{w}}" if v is None else f"{v:>{w}.{p}f}"

    for motion, r in rows.items():
        print(f"  {motion:<34}{r['duration_s']:>7.1f}{r['ended']:>16}"
              f"{f(r['joint_err_rad'], 11, 3)}{f(r['pelvis_xy_err_m'], 13, 3)}"
              f"{f(r['mpjpe_rel_mm'], 8, 1)}{'yes' if r['success'] else 'no':>9}")
    vals = list(rows.values())
    joint = [r["joint_err_rad"] for r in vals if r["joint_err_rad"] is not None]
    xy = [r["pelvis_xy_err_m"] for r in vals if r["pelvis_xy_err_m"] is not None]
    summary = {"motions": len(vals), "up": sum(not r["fell"] for r in vals),
               "success": sum(bool(r["success"]) for r in vals),
               "duration_s": round(sum(r["duration_s"] for r in vals), 1),
               "joint_err_rad": float(np.mean(joint)) if joint else None,
               "pelvis_xy_err_m": float(np.mean(xy)) if xy else None,
               "wall_s": round(wall_s, 1)}
    label = f"all ({summary['up']}/{summary['motions']} up, {summary['success']} success)"
    print(f"  {label:<34}{summary['duration_s']:>7.1f}{'':>16}"
          f"{f(summary['joint_err_rad'], 11, 3)}{f(summary['pelvis_xy_err_m'], 13, 3)}"
          f"   wall {summary['wall_s']:.1f} s")
    return summary


def trimmed_copies(src: Path, dst: Path, skip_s: float, max_motions: int) -> Path:
    """``src``'s motions (the first ``max_motions``; 0: all) with their first ``skip_s``
    seconds dropped, as corpus npz files under ``dst`` (``src`` itself when nothing is)."""
    from rbfm_sdk.bench.tracking import motion_files
    from rbfm_sdk.runtime.reference import load_reference

    if skip_s <= 0 and max_motions <= 0:
        return src
    skip = int(round(skip_s * 50))
    for p in motion_files(src)[: max_motions or None]:
        out = dst / p.relative_to(src)
        out.parent.mkdir(parents=True, exist_ok=True)
        np.savez(out.with_name(out.name + ".npz"), frames=load_reference(p)[skip:])
    return dst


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

    from rbfm_sdk.bench.tracking import parse_trackers, run_suite
    from rbfm_sdk.runtime.models_source import resolve_bundle

    names = ([args.tracker] if args.tracker else []) + ([] if args.no_baseline else ["bundle"])
    if not names:
        print("nothing to run: --no-baseline without --tracker", file=sys.stderr)
        return 2
    trackers = parse_trackers(",".join(names), args.tracker_model)
    bundle = resolve_bundle(args.bundle, engine="torchscript", preload_text=False)
    out: dict[str, Any] = {"command": " ".join(sys.argv), "skip_s": args.skip_s, "systems": {}}
    with tempfile.TemporaryDirectory() as tmp:
        motions = trimmed_copies(Path(args.motions), Path(tmp) / "motions", args.skip_s,
                                 args.max_motions)
        res = run_suite(motions=motions, out=Path(tmp) / "suite", trackers=trackers,
                        bundle=bundle, pushes=False, log=lambda m: print(m, flush=True))
    c = res["config"]
    print(f"{c['motions_run']} motions from {args.motions} ({c['motion_s']:.0f} s), first "
          f"{args.skip_s:g} s of each dropped; lockstep MuJoCo, --reference, no pushes")
    for name, row in res["trackers"].items():
        label = f"{name} (spec policy)" if row["kind"] == "spec" else "bundle tracker (baseline)"
        rows = {e["motion"]: legacy_row(e) for e in row["episodes"]}
        out["systems"][label] = {"motions": rows,
                                 "summary": print_table(label, rows, row.get("wall_s", 0.0)),
                                 "aggregate": row["aggregate"]}
    if args.out:
        Path(args.out).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
