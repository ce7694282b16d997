"""Zero-shot moving-target reaching benchmark (issue 7 "Must show": reaching success over 10
runs of 40 s; what happens in a 1 s dropout).

Each run is the full runtime in lockstep on the MuJoCo emulator with a moving target and
emulated localisation: the pelvis pose the loop uses and the target of every planner
request come from the filtered stream of emulated trackers (noise, latency, jitter and
outliers of ``firmware_configs/g1_29dof_localization.yaml``) with one scheduled 1 s
dropout of both trackers. Runs differ by seed (planner sampling, tracker noise). The
baseline, measured in the same invocation with the same seeds, runs without localisation
and without the dropout: ground-truth pelvis, the scripted target itself.

    python benchmarks/bench_reaching.py                      # the shipped demo bundle
    python benchmarks/bench_reaching.py --bundle DIR --runs 10 --duration 40
    python benchmarks/bench_reaching.py --fixture            # fixture models (wiring only)
    python benchmarks/bench_reaching.py --target circle:radius=0.15,period=20,cx=0.3,z=0.95 \
        --text "reach the target"                            # within arm's reach, no walking

The default target circles the start point at 1 m: the robot has to walk to it and along
it. The second circles 0.15–0.45 m in front of the standing robot at chest height, within
arm's reach, so it measures reaching a moving target without walking.

Columns: ok = success (the palm of the nearer hand, from the emulator's ground-truth bodies,
within ``--radius`` of the true target by ``--within`` s); first = first time within;
within = seconds within the radius; mean/min = palm-target distance (m) over the run until
it ended; fault = when the first safety fault damped the robot (s), kind = fall, dq (joint
velocity limit), ...; rootRMS / tgtRMS = localisation error of the pelvis the loop used and of the
target it planned with (mm); steady = tgtRMS away from the loss and the 0.5 s after it
(after a loss the filter eases from the held pose for ``recovery_blend_s``, never a step).
Dropout columns: step = largest per-tick change of the commanded joints during the loss and
0.5 s after it (rad) vs else = the largest elsewhere in ACTIVE; d0/dmax/d2 = distance before
the loss, its worst during it, 2 s after it ends; resume = when the first request with a
target went out again (s).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

from rbfm_sdk.config import load_robot_config  # noqa: E402
from rbfm_sdk.localization.emulator import Dropout  # noqa: E402
from rbfm_sdk.runtime.reach_refine import ReachRefineConfig  # noqa: E402
from rbfm_sdk.runtime.reaching import ReachingConfig  # noqa: E402
from rbfm_sdk.runtime.replan import ReplanConfig  # noqa: E402
from rbfm_sdk.runtime.runner import RunConfig, Runtime, resolve_bundle  # noqa: E402


def one_run(args: argparse.Namespace, models: Any, robot: Any, seed: int, target: str,
            localised: bool) -> dict[str, Any]:
    reaching = ReachingConfig(
        target=target, localization="emulated" if localised else "off", seed=seed,
        dropouts=(Dropout(start_s=args.dropout_at, duration_s=1.0),) if localised else (),
        radius_m=args.radius, within_s=args.within)
    cfg = RunConfig(hal="mujoco", lockstep=True, duration_s=args.duration, text=args.text,
                    worker=args.worker, reaching=reaching, replan=ReplanConfig(seed=1000 * seed),
                    reach_refine=None if args.no_reach_refine else ReachRefineConfig(),
                    out_dir=None if args.out is None else
                    str(Path(args.out) / f"{'loc' if localised else 'gt'}_{seed}"))
    t0 = time.monotonic()
    with Runtime(cfg, models, robot=robot) as rt:
        s = rt.run()
    r = s["reaching"]
    fault = next((e for e in rt.recorder.events if e["kind"] == "fault"), None)
    r.update(seed=seed, falls=s["falls"], faults=s["faults"], final_mode=s["final_mode"],
             wall_s=time.monotonic() - t0, replans=s["replans"],
             fault_s=None if fault is None else fault["tick"] * robot.control_dt_s,
             fault=None if fault is None else fault["fault"])
    return r


def _f(v: Any, fmt: str = ".2f", scale: float = 1.0) -> str:
    return "-" if v is None else f"{scale * v:{fmt}}"


def print_row(r: dict[str, Any]) -> None:
    loss = r["losses"][0] if r["losses"] else {}
    print(f"{r['seed']:4d} {'yes' if r['success'] else 'no':>4} {_f(r['first_reach_s']):>6} "
          f"{r['time_within_s']:7.2f} {r['mean_distance_m']:6.3f} {r['min_distance_m']:6.3f} "
          f"{_f(r['fault_s'], '.1f'):>5} {FAULTS.get(r['fault'], r['fault'] or '-'):>5} "
          f"{_f(r['root_error_rms_m'], '.1f', 1e3):>7} "
          f"{_f(r['target_error_rms_m'], '.1f', 1e3):>6} "
          f"{_f(r['target_error_rms_steady_m'], '.1f', 1e3):>6} "
          f"{_f(loss.get('max_joint_step_rad'), '.3f'):>6} "
          f"{_f(loss.get('max_joint_step_elsewhere_rad'), '.3f'):>6} "
          f"{_f(loss.get('distance_before_m'), '.3f'):>6} "
          f"{_f(loss.get('max_distance_during_m'), '.3f'):>6} "
          f"{_f(loss.get('distance_2s_after_m'), '.3f'):>6} "
          f"{_f(loss.get('first_request_with_target_s')):>6} {r['wall_s']:6.1f}")


FAULTS = {"fall": "fall", "joint_velocity": "dq", "non_finite_action": "nan"}
HEADER = (f"{'seed':>4} {'ok':>4} {'first':>6} {'within':>7} {'mean':>6} {'min':>6} "
          f"{'fault':>5} {'kind':>5} {'rootRMS':>7} {'tgtRMS':>6} {'steady':>6} {'step':>6} "
          f"{'else':>6} {'d0':>6} {'dmax':>6} {'d2':>6} {'resume':>6} {'wall':>6}")


def aggregate(name: str, rows: list[dict[str, Any]], duration_s: float) -> dict[str, Any]:
    within = np.array([r["time_within_s"] for r in rows])
    agg = {"runs": len(rows), "success": sum(bool(r["success"]) for r in rows),
           "falls": sum(r["falls"] > 0 for r in rows),
           "faulted": sum(r["faults"] > 0 for r in rows),
           "time_within_s_mean": float(within.mean()),
           "time_within_fraction_mean": float(within.mean() / duration_s),
           "mean_distance_m": float(np.mean([r["mean_distance_m"] for r in rows])),
           "first_reach_s": [r["first_reach_s"] for r in rows]}
    print(f"{name}: success {agg['success']}/{agg['runs']}, falls {agg['falls']}, runs ended "
          f"by a fault {agg['faulted']}, time within "
          f"radius {agg['time_within_s_mean']:.2f} s of {duration_s:.0f} s "
          f"({100 * agg['time_within_fraction_mean']:.1f} %), mean distance "
          f"{agg['mean_distance_m']:.3f} m")
    losses = [r["losses"][0] for r in rows if r["losses"]]
    if losses:
        step = np.array([x["max_joint_step_rad"] or np.nan for x in losses], dtype=float)
        other = np.array([x["max_joint_step_elsewhere_rad"] or np.nan for x in losses],
                         dtype=float)
        resume = [x["first_request_with_target_s"] - x["end_s"] for x in losses
                  if x["first_request_with_target_s"] is not None]
        agg["dropout"] = {"runs_with_loss": len(losses),
                          "step_over_elsewhere_max": float(np.nanmax(step / other)),
                          "resume_after_end_s_max": max(resume) if resume else None,
                          "lost_s_mean": float(np.mean([r["target_lost_s"] for r in rows]))}
        d = agg["dropout"]
        print(f"  1 s dropout: target lost {d['lost_s_mean']:.2f} s on average; largest joint "
              f"step in/after it / largest elsewhere: {d['step_over_elsewhere_max']:.2f}x; "
              f"a request with a target again at most {_f(d['resume_after_end_s_max'])} s "
              f"after the stream came back")
    return agg


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default=None, help="model bundle (default: the demo bundle)")
    ap.add_argument("--fixture", action="store_true",
                    help="tests/fixtures models (a pass-through tracker: stands, never reaches)")
    ap.add_argument("--runs", type=int, default=10)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--target", default="circle:radius=1,period=20")
    ap.add_argument("--text", default="go and reach the target",
                    help="text command with the target ('' for none)")
    ap.add_argument("--dropout-at", type=float, default=20.0, help="start of the 1 s dropout")
    ap.add_argument("--radius", type=float, default=0.15)
    ap.add_argument("--within", type=float, default=5.0)
    ap.add_argument("--worker", choices=("thread", "process"), default="thread",
                    help="planner worker (lockstep: the latency is modelled either way)")
    ap.add_argument("--no-baseline", action="store_true", help="skip the ground-truth runs")
    ap.add_argument("--no-reach-refine", action="store_true",
                    help="runs without the reach refinement (rbfm_sdk.runtime.reach_refine)")
    ap.add_argument("--out", default=None, help="write each run directory under OUT")
    ap.add_argument("--json", default=None, help="write all rows and aggregates here")
    args = ap.parse_args()
    args.text = args.text or None
    robot = load_robot_config()
    if args.fixture:
        from tests.fixtures.models import write_fixture_models

        models: Any = write_fixture_models(Path("/tmp/bench_reaching_fixture"), robot)
        print("models: tests/fixtures (extrapolating planner, pass-through tracker)")
    else:
        models = resolve_bundle(args.bundle, preload_text=args.text is not None)
        print(f"models: bundle {models.path}")
    print(f"{args.runs} runs x {args.duration:.0f} s lockstep, target {args.target}, text "
          f"{args.text!r}, success = palm within {args.radius} m by {args.within} s; "
          f"dropout of both trackers {args.dropout_at:.1f}-{args.dropout_at + 1:.1f} s")
    result: dict[str, Any] = {"args": vars(args)}
    variants = [("localised", True)] + ([] if args.no_baseline else [("ground truth", False)])
    for name, localised in variants:
        print(f"\n{name}" + (" (emulated trackers, 1 s dropout)" if localised
                             else " (no localisation, no dropout)"))
        print(HEADER)
        rows = []
        for seed in range(args.runs):
            rows.append(one_run(args, models, robot, seed, args.target, localised))
            print_row(rows[-1])
        result[name] = {"rows": rows, "aggregate": aggregate(name, rows, args.duration)}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2, default=str) + "\n")


if __name__ == "__main__":
    main()
