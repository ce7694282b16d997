"""Closed-loop runtime benchmark: deadlines, planner latency, dropped frames, reaction
latency and fault handling (issue 3 "Must show").

    python benchmarks/bench_runtime.py                       # modest defaults (~2 min)
    python benchmarks/bench_runtime.py --lockstep-s 60 --realtime-s 300

Columns: sim_s / wall_s run length; misses = deadlines missed (a tick's work overran the
next deadline), skip = ticks skipped after them; late99/lateMax = tick start lateness (ms);
tick99 = tick compute time p99 (ms); plan50/plan99 = request → reply as seen by the loop
(ms, real time: includes up to one tick of polling); comp50/comp99 = planner time inside
the worker (ms); drop = frames dropped per replan (already executed on arrival); starv =
ticks the buffer ran dry (HOLD); the first, warm-up reply is left out of the latencies.

Sections (each prints the figures it measured, with the configuration):

1. lockstep   — MuJoCo in lockstep, planner in its own process (modelled latency 3 ticks).
2. real time  — MuJoCo in real time (its own physics thread), planner replanning
                continuously; the process worker and the thread worker side by side.
3. reaction   — real time, process worker: ``send`` over the loopback socket → the first
                executed tick whose reference blends a plan made with the new command.
4. faults     — mock HAL fault cues and failing planners: the final mode and the ticks
                from the injection to DAMPING.

Models: the tracker is the fixture pass-through (tests/fixtures) so the emulated robot can
stand; the planner returns the fixture plan **after running the planner of a bundle** on
the same prefix (``--load-bundle DIR``; by default a demo-size bundle with random weights
is exported once into ``--cache``), and new texts pay the real MiniLM encoder's cost. The
timing is that of the demo planner; the motion is the fixture's.
"""

from __future__ import annotations

import argparse
import os
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

from rbfm_sdk.config import load_robot_config  # noqa: E402
from rbfm_sdk.hal.mock import MockBackend, MockFault  # noqa: E402
from rbfm_sdk.runtime.commands import send_command  # noqa: E402
from rbfm_sdk.runtime.replan import ReplanConfig  # noqa: E402
from rbfm_sdk.runtime.runner import RunConfig, Runtime, first_tick_reflecting  # noqa: E402
from tests.fixtures.models import ComputeLoadModels, write_fixture_models  # noqa: E402


def demo_bundle(cache: Path) -> Path:
    """A demo-size bundle with random weights (timing only), exported once."""
    out = cache / "demo_random_bundle"
    if (out / "manifest.json").is_file():
        return out
    import torch

    from rbfm_sdk.exporters.bundle_writer import export_bundle
    from rbfm_sdk.models.planner import PlannerConfig, build_planner
    from rbfm_sdk.models.tracker import TrackerConfig, build_tracker

    torch.manual_seed(0)
    planner = build_planner(PlannerConfig.demo())
    planner.net.set_normalization(torch.zeros(36), torch.ones(36))
    export_bundle(planner=planner, planner_cfg=PlannerConfig.demo(),
                  tracker=build_tracker(TrackerConfig.demo()), tracker_cfg=TrackerConfig.demo(),
                  robot=load_robot_config(), out_dir=out, overwrite=True)
    return out


def fmt(v: float | None, nd: int = 2) -> str:
    return "-" if v is None else f"{v:.{nd}f}"


def row(name: str, s: dict, wall_s: float) -> str:
    lat, pl, dr = s["lateness_ms"], s["planner_latency_ms"], s["frames_dropped"]
    return (f"{name:<22} {s['duration_s']:7.1f} {wall_s:7.1f} {s['deadline_misses']:6d} "
            f"{s['skipped_ticks']:6d} {fmt(lat['p99'], 3):>8} {fmt(lat['max'], 3):>8} "
            f"{fmt(s['tick_compute_ms']['p99'], 3):>8} {fmt(pl['p50']):>7} {fmt(pl['p99']):>7} "
            f"{fmt(s['planner_compute_ms']['p50']):>7} {fmt(s['planner_compute_ms']['p99']):>7} "
            f"{s['replans']:6d} {fmt(dr['per_replan_mean']):>6} {s['starvations']:5d} "
            f"{s['falls']:5d} {s['final_mode']:>8}")


HEADER = (f"{'run':<22} {'sim_s':>7} {'wall_s':>7} {'misses':>6} {'skip':>6} "
          f"{'late99':>8} {'lateMax':>8} {'tick99':>8} {'plan50':>7} {'plan99':>7} "
          f"{'comp50':>7} {'comp99':>7} "
          f"{'replan':>6} {'drop':>6} {'starv':>5} {'falls':>5} {'final':>8}")


def run(cfg: RunConfig, models, **kw) -> tuple[dict, float, Runtime]:
    t = time.monotonic()
    with Runtime(cfg, models, **kw) as rt:
        s = rt.run()
    return s, time.monotonic() - t, rt


def section_lockstep(models, seconds: float, out: Path) -> None:
    print(f"\n== 1. lockstep: MuJoCo, planner process, modelled latency 3 ticks, {seconds} s ==")
    cfg = RunConfig(hal="mujoco", lockstep=True, duration_s=seconds, text="wave right hand",
                    worker="process", out_dir=str(out / "lockstep"))
    s, wall, _ = run(cfg, models)
    print(HEADER)
    print(row("lockstep/process", s, wall))
    pc = s["planner_compute_ms"]
    print(f"   planner compute in the worker: p50 {fmt(pc['p50'])} p99 {fmt(pc['p99'])} ms")
    print("   (lockstep: lateness is 0 by construction; planner latency = worker compute time)")


def section_realtime(models, seconds: float, baseline_s: float, out: Path,
                     fifo: int | None) -> None:
    print(f"\n== 2. real time: MuJoCo physics thread, continuous replanning, {seconds} s each ==")
    print(f"   load average before: {os.getloadavg()}  (2 shared cores)")
    print(HEADER)
    runs = [("mujoco", "process", seconds), ("mujoco", "thread", seconds)]
    if baseline_s > 0:  # the mock HAL: no physics thread sharing the loop's GIL
        runs.append(("mock", "process", baseline_s))
    if fifo is not None:  # the process worker again, the loop's thread under SCHED_FIFO
        runs.append(("mujoco", "process", seconds))
    for i, (hal, worker, dur) in enumerate(runs):
        prio = fifo if fifo is not None and i == len(runs) - 1 else None
        name = f"realtime/{hal}/{worker}" + ("/fifo" if prio is not None else "")
        cfg = RunConfig(hal=hal, lockstep=False, duration_s=dur,
                        script="0:wave right hand;10:raise both arms;20:walk forward",
                        worker=worker, rt_priority=prio,
                        out_dir=str(out / name.replace("/", "_")))
        s, wall, rt = run(cfg, models)
        print(row(name, s, wall), flush=True)
        if prio is not None:
            print(f"   ({rt.recorder.meta.get('rt_priority')})")
    print(f"   load average after: {os.getloadavg()}")


def section_reaction(models, n: int, out: Path) -> None:
    print(f"\n== 3. reaction latency: send → first executed frame reflecting it ({n} sends) ==")
    texts = ["wave right hand", "raise both arms", "bow", "punch forward", "squat down"]
    cfg = RunConfig(hal="mujoco", lockstep=False, duration_s=3.0 + 2.0 * n,
                    text="stand still", worker="process", port=0,
                    out_dir=str(out / "reaction"))
    sends: list[tuple[int, float]] = []
    with Runtime(cfg, models) as rt:
        port = rt.server.port

        def client() -> None:
            time.sleep(2.0)
            for i in range(n):
                t = time.monotonic()
                answer = send_command({"text": texts[i % len(texts)] + f" #{i}"}, port=port)
                sends.append((answer["seq"], t))
                time.sleep(2.0)

        th = threading.Thread(target=client, daemon=True)
        th.start()
        s = rt.run()
        th.join(timeout=5)
        arrays = rt.recorder.arrays()
        applied = {live: (cmd, tick) for live, cmd, tick, _ in rt.loop.commands.applied}
    lat_ms, lat_ticks = [], []
    for live, t_send in sends:
        if live not in applied:
            continue
        cmd_seq, _ = applied[live]
        i = first_tick_reflecting(arrays, cmd_seq)
        if i is None:
            continue
        lat_ms.append(1e3 * (arrays["t_wall_s"][i] - t_send))
        lat_ticks.append(int(arrays["tick"][i]) - applied[live][1])
    lat = np.array(lat_ms)
    print(f"   reflected {len(lat)}/{len(sends)}; latency ms p50 {fmt(np.median(lat))} "
          f"p90 {fmt(np.percentile(lat, 90))} max {fmt(lat.max())}; ticks from applied to "
          f"executed p50 {np.median(lat_ticks):.0f} max {max(lat_ticks)}; "
          f"planner p50 {fmt(s['planner_latency_ms']['p50'])} ms")


FAULTS = [
    ("HAL fall (pelvis on the floor)", MockFault.FALL, 1),
    ("HAL NaN state", MockFault.NAN_STATE, 1),
    ("HAL motor error flag", MockFault.MOTOR_ERROR, 1),
    ("HAL read timeout ×3", MockFault.READ_TIMEOUT, 3),
    ("HAL read timeout ×50", MockFault.READ_TIMEOUT, 50),
    ("HAL stale state ×50", MockFault.STALE_STATE, 50),
]
PLANNER_FAULTS = [("planner raises", "raise"), ("planner NaN chunk", "nan"),
                  ("planner hangs 3 s", "sleep"), ("planner process exits", "exit")]


def _damp_tick(rt: Runtime) -> int | None:
    d = [e["tick"] for e in rt.recorder.events if e["kind"] == "state" and e["to"] == "DAMPING"]
    return d[0] if d else None


def section_faults(models, robot) -> None:
    print("\n== 4. fault injection (mock HAL, lockstep; injected at tick 100) ==")
    print(f"{'fault':<32} {'final':>8} {'ticks to DAMPING':>17}  path")
    for name, fault, count in FAULTS:
        backend = MockBackend(robot)
        backend.inject(fault, at_read=101, count=count)  # read 0 warms the tracker
        cfg = RunConfig(hal="mock", lockstep=True, duration_s=4.0, worker="thread")
        s, _, rt = run(cfg, models, backend=backend, robot=robot)
        k = _damp_tick(rt)
        stopped = "STOPPING->DAMPING" in s["transitions"]
        ticks = "-" if k is None or stopped else str(k - 100)
        print(f"{name:<32} {s['final_mode']:>8} {ticks:>17}  "
              f"{' '.join(s['transitions'][2:])} {s['fault_kinds']}")
    for name, fault in PLANNER_FAULTS:
        bad = replace(models, fault=fault, fault_after=3, sleep_s=3.0)
        cfg = RunConfig(hal="mock", lockstep=True, duration_s=5.0, worker="process",
                        replan=ReplanConfig(timeout_s=0.5))
        s, _, rt = run(cfg, bad, backend=MockBackend(robot), robot=robot)
        fails = [e for e in rt.recorder.events if e["kind"] == "planner_failure"]
        k, k_fail = _damp_tick(rt), (fails[0]["tick"] if fails else None)
        ticks = "-" if k is None or k_fail is None else str(k - k_fail)
        print(f"{name:<32} {s['final_mode']:>8} {ticks:>17}  "
              f"{' '.join(s['transitions'][2:])} {s['fault_kinds']} "
              f"({fails[0]['detail'][:40] if fails else ''})")
    print("   ticks counted from the injection (HAL) or from the first planner failure")


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lockstep-s", type=float, default=20.0)
    ap.add_argument("--realtime-s", type=float, default=30.0)
    ap.add_argument("--baseline-s", type=float, default=20.0,
                    help="real-time run on the mock HAL (0: skip)")
    ap.add_argument("--fifo", type=int, default=None, metavar="PRIO",
                    help="add a real-time run with the loop under SCHED_FIFO PRIO")
    ap.add_argument("--reaction-n", type=int, default=8)
    ap.add_argument("--load-bundle", default=None, help="bundle whose planner sets the load")
    ap.add_argument("--cache", default="/tmp/rbfm_bench_runtime")
    ap.add_argument("--out", default="/tmp/rbfm_bench_runtime/runs")
    ap.add_argument("--only", default="1234", help="sections to run, e.g. 24")
    args = ap.parse_args()
    robot = load_robot_config()
    cache, out = Path(args.cache), Path(args.out)
    cache.mkdir(parents=True, exist_ok=True)
    fixture = write_fixture_models(cache / "fixture_models", robot)
    bundle = Path(args.load_bundle) if args.load_bundle else demo_bundle(cache)
    models = ComputeLoadModels(**{**fixture.__dict__, "load_bundle": str(bundle)})
    print(f"models: fixture pass-through tracker; planner load: {bundle}")
    if "1" in args.only:
        section_lockstep(models, args.lockstep_s, out)
    if "2" in args.only:
        section_realtime(models, args.realtime_s, args.baseline_s, out, args.fifo)
    if "3" in args.only:
        section_reaction(models, args.reaction_n, out)
    if "4" in args.only:
        section_faults(fixture, robot)
    print(f"\nrun directories under {out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
