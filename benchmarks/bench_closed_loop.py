"""Closed-loop commands from a standstill: does the robot stay up and move as asked?

    python benchmarks/bench_closed_loop.py [--bundle DIR] [--seeds 0,1,2] [--jobs 2]

Every case runs the full closed loop (planner process-free: a thread worker; tracker, safety
supervisor, MuJoCo emulator, lockstep, 20 s for walks and scripts, 10 s for stationary
skills) on the bundle and, **as the baseline in the same run**, on the same bundle with its
``locomotion_expert`` removed (the BFM tracker alone). Pushes: 100 N for 0.1 s at 4 s on
torso and pelvis in 4 directions, while waving and while walking. A run *stays up* when no
fall fault fires; it *moves as asked* by the checks in :data:`CASES` (displacements in the
robot's initial heading frame, joint ranges of the arms that should move).
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

WALK_S, SKILL_S = 20.0, 10.0
RIGHT_ARM = ("right_shoulder_pitch_joint", "right_shoulder_roll_joint", "right_elbow_joint")
LEFT_ARM = ("left_shoulder_pitch_joint", "left_shoulder_roll_joint", "left_elbow_joint")
SCRIPT = "0:walk forward;8:stop;12:wave right hand"


def _moved(d: np.ndarray, direction_rad: float, min_m: float) -> bool:
    """At least ``min_m`` of displacement, within 60° of ``direction_rad`` (heading frame)."""
    dist = float(np.hypot(*d))
    if dist < min_m:
        return False
    err = np.arctan2(d[1], d[0]) - direction_rad
    return abs(np.arctan2(np.sin(err), np.cos(err))) < np.pi / 3


def _arm_range(r: dict, joints: tuple[str, ...], t0: float = 0.0, t1: float = 1e9) -> float:
    ok = (r["t"] >= t0) & (r["t"] <= t1)
    q = r["q"][ok][:, [r["names"].index(j) for j in joints]]
    return float((q.max(0) - q.min(0)).max()) if len(q) else 0.0


# text -> (duration, check(result) -> bool, what the check is)
CASES = {
    "walk forward": (WALK_S, lambda r: _moved(r["d"], 0.0, 4.0), ">= 4 m ahead (±60°)"),
    "walk backward": (WALK_S, lambda r: _moved(r["d"], np.pi, 1.5), ">= 1.5 m back"),
    "walk to the left": (WALK_S, lambda r: _moved(r["d"], np.pi / 2, 1.5), ">= 1.5 m left"),
    "turn left": (WALK_S, lambda r: r["yaw"] >= np.pi / 2, ">= 90° left"),
    "turn right": (WALK_S, lambda r: r["yaw"] <= -np.pi / 2, ">= 90° right"),
    SCRIPT: (WALK_S, lambda r: _moved(r["d8"], 0.0, 1.0) and _arm_range(r, RIGHT_ARM, 12) > 0.3,
             ">= 1 m ahead by 8 s, right arm moves > 0.3 rad after 12 s"),
    "wave right hand": (SKILL_S, lambda r: _arm_range(r, RIGHT_ARM) > 0.3 and r["drift"] < 0.5,
                        "right arm > 0.3 rad, drift < 0.5 m"),
    "raise both arms": (SKILL_S, lambda r: min(_arm_range(r, RIGHT_ARM),
                                              _arm_range(r, LEFT_ARM)) > 0.3
                        and r["drift"] < 0.5, "both arms > 0.3 rad, drift < 0.5 m"),
    "bow": (SKILL_S, lambda r: r["pitch_max"] > 0.25 and r["drift"] < 0.5,
            "pelvis pitches > 0.25 rad, drift < 0.5 m"),
    "punch forward": (SKILL_S, lambda r: max(_arm_range(r, RIGHT_ARM),
                                            _arm_range(r, LEFT_ARM)) > 0.3
                      and r["drift"] < 0.5, "an arm > 0.3 rad, drift < 0.5 m"),
    "squat down": (SKILL_S, lambda r: r["z_drop"] > 0.08 and r["drift"] < 0.5,
                   "pelvis drops > 8 cm, drift < 0.5 m"),
}
PUSH_DIRS = ((100.0, 0.0), (-100.0, 0.0), (0.0, 100.0), (0.0, -100.0))


def run_case(bundle: str, text: str, seed: int, duration_s: float,
             push: tuple[str, float, float] | None = None) -> dict:
    import torch

    from rbfm_sdk import math3d
    from rbfm_sdk.config import load_robot_config
    from rbfm_sdk.runtime.replan import ReplanConfig
    from rbfm_sdk.runtime.runner import BundleModels, Push, RunConfig, Runtime

    torch.set_num_threads(1)
    robot = load_robot_config()
    kw: dict = {"script": text} if ":" in text else {"text": text}
    pushes = () if push is None else (Push(t_s=4.0, body=push[0],
                                           force_n=(push[1], push[2], 0.0)),)
    cfg = RunConfig(hal="mujoco", lockstep=True, duration_s=duration_s, worker="thread",
                    replan=ReplanConfig(seed=seed), pushes=pushes, **kw)
    with Runtime(cfg, BundleModels(path=bundle), robot=robot) as rt:
        summary = rt.run()
        a = rt.recorder.arrays()
    m = a["measured"]
    t = (a["tick"] - a["tick"][0]) * robot.control_dt_s
    yaw0 = float(math3d.yaw(m[0, 3:7]))
    c, s = np.cos(yaw0), np.sin(yaw0)

    def local(i: int) -> np.ndarray:
        d = m[i, :2] - m[0, :2]
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]])

    yaws = np.unwrap(math3d.yaw(m[:, 3:7]))
    fwd = math3d.rotate(m[:, 3:7], np.array([1.0, 0.0, 0.0]))  # pelvis x axis in the world
    pitch = np.arcsin(np.clip(-fwd[:, 2], -1.0, 1.0))
    r = {"t": t, "q": m[:, 7:], "names": list(robot.joint_names), "d": local(-1),
         "d8": local(int(np.searchsorted(t, 8.0)) if t[-1] > 8 else -1),
         "yaw": float(yaws[-1] - yaws[0]), "drift": float(np.hypot(*local(-1))),
         "pitch_max": float(pitch.max()), "z_drop": float(m[0, 2] - m[:, 2].min())}
    stayed_up = summary["falls"] == 0
    return {"text": text, "seed": seed, "push": push, "up": stayed_up,
            "asked": bool(stayed_up and (push is not None or CASES[text][1](r))),
            "d": r["d"].round(2).tolist(), "yaw": round(r["yaw"], 2)}


def without_expert(bundle: Path, tmp: Path) -> Path:
    """The same bundle, its ``locomotion_expert`` removed: the BFM tracker alone."""
    out = tmp / "bfm_only"
    shutil.copytree(bundle, out)
    manifest = json.loads((out / "manifest.json").read_text())
    manifest.pop("locomotion_expert", None)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))
    return out


def main(argv: list[str] | None = None) -> int:
    from rbfm_sdk.runtime.runner import DEMO_BUNDLE

    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--bundle", default=str(DEMO_BUNDLE))
    ap.add_argument("--seeds", default="0,1,2")
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--no-baseline", action="store_true")
    ap.add_argument("--no-pushes", action="store_true")
    ap.add_argument("--only", default=None, help="comma-separated case texts")
    ap.add_argument("--json", default=None, metavar="OUT", help="write every run's result")
    args = ap.parse_args(argv)
    seeds = [int(s) for s in args.seeds.split(",")]
    cases = [c for c in CASES if args.only is None or c in args.only.split(",")]
    t0 = time.monotonic()
    with tempfile.TemporaryDirectory() as tmp:
        variants = {"bundle": args.bundle}
        if not args.no_baseline:
            variants["BFM alone (baseline)"] = str(without_expert(Path(args.bundle), Path(tmp)))
        jobs = []
        for name, path in variants.items():
            for text in cases:
                for seed in seeds:
                    jobs.append((name, (path, text, seed, CASES[text][0])))
            if not args.no_pushes:
                for text in ("wave right hand", "walk forward"):
                    for body in ("torso_link", "pelvis"):
                        for fx, fy in PUSH_DIRS:
                            jobs.append((name, (path, text, 0, SKILL_S, (body, fx, fy))))
        with ProcessPoolExecutor(args.jobs) as pool:
            futures = [(name, pool.submit(run_case, *a)) for name, a in jobs]
            results = [(name, f.result()) for name, f in futures]
    print(f"{len(results)} runs in {time.monotonic() - t0:.0f} s ({args.jobs} jobs)\n")
    print("| command | check | " + " | ".join(f"{v}: up / as asked" for v in variants) + " |")
    print("|---|---|" + "---|" * len(variants))
    for text in cases:
        cells = []
        for v in variants:
            rs = [r for n, r in results if n == v and r["text"] == text and r["push"] is None]
            cells.append(f"{sum(r['up'] for r in rs)}/{len(rs)} / "
                         f"{sum(r['asked'] for r in rs)}/{len(rs)}")
        print(f"| {text} | {CASES[text][2]} | " + " | ".join(cells) + " |")
    for v in variants:
        plain = [r for n, r in results if n == v and r["push"] is None]
        print(f"\n{v}: stays up {sum(r['up'] for r in plain)}/{len(plain)}, moves as asked "
              f"{sum(r['asked'] for r in plain)}/{len(plain)} "
              f"({100 * sum(r['asked'] for r in plain) / max(1, len(plain)):.0f} %)")
        for text in ("wave right hand", "walk forward"):
            pushed = [r for n, r in results if n == v and r["push"] and r["text"] == text]
            if pushed:
                falls = sum(not r["up"] for r in pushed)
                print(f"  pushes while {text!r}: {falls}/{len(pushed)} falls "
                      f"({100 * falls / len(pushed):.0f} %)")
    if args.json:
        Path(args.json).write_text(json.dumps([{"variant": n, **r} for n, r in results],
                                              indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
