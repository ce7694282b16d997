"""Model latency: planner chunk (the whole DDIM + CFG loop, text and target present) and
tracker step, eager vs TorchScript (vs ONNX Runtime where a format for it is installed), at
the demo and the paper sizes, 1 and 2 threads. Random weights (latency does not depend on
training). Ratios are p50 vs eager at the same size and thread count, in this run.

    /work/venv/bin/python benchmarks/bench_models.py [--quick] [--sizes demo paper]
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np
import torch

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.errors import BundleError
from rbfm_sdk.exporters.base import get_format
from rbfm_sdk.exporters.torchscript import script_module
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.models.adapters import ModelTracker, torch_sample_fn, torch_step_fn
from rbfm_sdk.models.observation import ObservationBuilder
from rbfm_sdk.models.planner import PlannerConfig, build_planner
from rbfm_sdk.models.tracker import TrackerConfig, build_tracker

GOALS = {"planner": 50.0, "tracker": 1.0, "tracker act": 1.0}  # ms p99 on one core (issue 4)


def timed(fns: dict[str, Callable[[], object]], runs: int, warmup: int
          ) -> dict[str, tuple[float, float, float]]:
    """Wall p50/p99 and calling-thread CPU-time p99, ms, per engine. Calls interleave (order
    rotating) so that every engine sees the same background load. The CPU time excludes
    time spent preempted; with one intra-op thread the whole computation runs on the calling
    thread, so it is the latency a dedicated core would give."""
    for fn in fns.values():
        for _ in range(warmup):
            fn()
    names = list(fns)
    wall = {name: np.empty(runs) for name in names}
    cpu = {name: np.empty(runs) for name in names}
    for i in range(runs):
        for k in range(len(names)):
            name = names[(i + k) % len(names)]
            c0, t0 = time.thread_time(), time.perf_counter()
            fns[name]()
            wall[name][i] = time.perf_counter() - t0
            cpu[name][i] = time.thread_time() - c0
    return {name: (float(np.percentile(wall[name], 50) * 1e3),
                   float(np.percentile(wall[name], 99) * 1e3),
                   float(np.percentile(cpu[name], 99) * 1e3)) for name in names}


def engines(planner: torch.nn.Module, tracker: torch.nn.Module) -> dict[str, tuple]:
    return {"eager": (torch_sample_fn(planner), torch_step_fn(tracker)),
            "torchscript": (torch_sample_fn(script_module(planner)),
                            torch_step_fn(script_module(tracker)))}


def export_onnx(planner: torch.nn.Module, pcfg: PlannerConfig, tracker: torch.nn.Module,
                tcfg: TrackerConfig, out: Path) -> Callable[[int], tuple] | None:
    """Write both ONNX files; return a loader taking the intra-op thread count."""
    try:
        fmt = get_format("onnx")
    except BundleError as exc:
        print(f"(onnx engine skipped: {exc})")
        return None
    t0 = time.perf_counter()
    fmt.save_planner(planner, pcfg, out / "planner.onnx")
    fmt.save_tracker(tracker, tcfg.obs, out / "tracker.onnx")
    print(f"(onnx export of the {pcfg.n_layers}-layer planner and {tcfg.n_layers}-layer tracker"
          f" took {time.perf_counter() - t0:.0f} s)")

    def load(n_threads: int) -> tuple:
        os.environ["RBFM_ORT_THREADS"] = str(n_threads)  # read when a session is made
        return (fmt.load_planner(out / "planner.onnx", pcfg),
                fmt.load_tracker(out / "tracker.onnx", tcfg.obs))

    return load


def bench_size(size: str, threads: tuple[int, ...], scale: float, onnx: bool) -> list[tuple]:
    torch.manual_seed(0)
    pcfg: PlannerConfig = getattr(PlannerConfig, size)()
    tcfg: TrackerConfig = getattr(TrackerConfig, size)()
    planner, tracker = build_planner(pcfg), build_tracker(tcfg)
    robot = load_robot_config()
    obs = tcfg.obs
    rng = np.random.default_rng(0)
    prefix = rng.normal(size=(pcfg.prefix_len, 36)).astype(np.float32)
    text = (rng.normal(size=pcfg.text_dim) / np.sqrt(pcfg.text_dim)).astype(np.float32)
    target = np.array([1.0, 0.5, 0.0], np.float32)
    hist = (rng.normal(size=(obs.history_len, obs.proprio_dim)).astype(np.float32),
            rng.normal(size=(obs.history_len - 1, obs.n_joints)).astype(np.float32),
            rng.normal(size=(obs.n_goals, obs.goal_dim)).astype(np.float32))
    p_runs = max(3, int((40 if size == "demo" else 6) * scale))
    t_runs = max(20, int((2000 if size == "demo" else 300) * scale))
    inputs = ((prefix, text, target, pcfg), hist, (obs, robot))
    runs = (p_runs, t_runs)
    rows: list[tuple] = []
    torch_fns = engines(planner, tracker)
    tmp = Path(tempfile.mkdtemp(prefix="bench-onnx-"))
    try:
        load_onnx = export_onnx(planner, pcfg, tracker, tcfg, tmp) if onnx else None
        for n_threads in threads:
            torch.set_num_threads(n_threads)
            engine_fns = dict(torch_fns)
            if load_onnx is not None:
                engine_fns["onnxruntime"] = load_onnx(n_threads)
            rows += _bench_threads(engine_fns, n_threads, size, inputs, runs)
    finally:
        shutil.rmtree(tmp)
    return rows


def _bench_threads(engine_fns: dict[str, tuple], n_threads: int, size: str, inputs: tuple,
                   runs: tuple[int, int]) -> list[tuple]:
    (prefix, text, target, pcfg), hist, (obs, robot) = inputs
    plan = {e: (lambda s=fns[0]: s(prefix, text, target, True, True, 0, pcfg.guidance_text,
                                   pcfg.guidance_target)) for e, fns in engine_fns.items()}
    step = {e: (lambda s=fns[1]: s(*hist)) for e, fns in engine_fns.items()}
    act = {e: _tracker_act(fns[1], obs, robot) for e, fns in engine_fns.items()}
    rows = []
    for workload, fns, n_runs, warm in (("planner", plan, runs[0], 3),
                                        ("tracker", step, runs[1], 20),
                                        ("tracker act", act, runs[1], 20)):
        for engine, (p50, p99, cpu99) in timed(fns, n_runs, warm).items():
            rows.append((workload, size, n_threads, engine, p50, p99, cpu99, n_runs))
    return rows


def _tracker_act(step, obs, robot) -> Callable[[], object]:
    """The full per-tick call the runtime makes: observation building + network + action
    (+ the inverse-dynamics feed-forward when the observation spec has it, as the demo's)."""
    from rbfm_sdk.dynamics import ReferenceDynamics

    n = robot.n_joints
    dynamics = ReferenceDynamics(robot) if obs.feedforward == "inverse_dynamics" else None
    tracker = ModelTracker(step, ObservationBuilder(obs, robot.default_q, np.full(n, 0.25)),
                           kp_nm_per_rad=robot.kp, kd_nm_s_per_rad=robot.kd, dynamics=dynamics)
    state = RobotState(timestamp_s=0.0, q_rad=robot.default_q.copy(), dq_rad_s=np.zeros(n),
                       tau_est_nm=np.zeros(n), imu_quat_wxyz=np.array([1.0, 0, 0, 0]),
                       gyro_rad_s=np.zeros(3), accel_m_s2=np.zeros(3), motor_temp_c=np.zeros(n))
    root = RootPose(pos_m=np.array([0, 0, 0.78]), quat_wxyz=np.array([1.0, 0, 0, 0]),
                    lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3), ground_truth=True)
    goals = np.tile(np.concatenate([[0, 0, 0.78, 1, 0, 0, 0], robot.default_q]),
                    (len(tracker.goal_offsets), 1))
    tracker.reset(state, root)
    return lambda: tracker.act(state, root, goals)


def print_table(rows: list[tuple]) -> None:
    eager = {(w, s, t): p50 for w, s, t, e, p50, *_ in rows if e == "eager"}
    print(f"{'workload':<12} {'size':<6} {'thr':>3} {'engine':<12} {'p50 ms':>9} {'p99 ms':>9} "
          f"{'cpu p99':>9} {'runs':>5} {'vs eager':>9} {'goal p99 (wall/cpu)':>20}")
    for w, s, t, e, p50, p99, cpu99, runs in rows:
        ratio = eager[(w, s, t)] / p50
        goal = ""
        if t == 1:
            verdict = ["ok" if v <= GOALS[w] else "MISS" for v in (p99, cpu99)]
            goal = f"{GOALS[w]:g} ms: {verdict[0]}/{verdict[1]}"
        print(f"{w:<12} {s:<6} {t:>3} {e:<12} {p50:>9.3f} {p99:>9.3f} "
              f"{cpu99 if t == 1 else float('nan'):>9.3f} {runs:>5} {ratio:>8.2f}x {goal:>20}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", nargs="+", default=["demo", "paper"],
                        choices=["demo", "paper"])
    parser.add_argument("--threads", nargs="+", type=int, default=[1, 2])
    parser.add_argument("--quick", action="store_true", help="a tenth of the runs")
    parser.add_argument("--onnx", choices=("all", "demo", "none"), default="all",
                        help="sizes to export to ONNX (paper-size planner export is slow)")
    args = parser.parse_args()
    print(f"torch {torch.__version__}; random weights; planner: text + target present "
          f"(3-branch CFG batch); 'tracker act' = observation building + network")
    print(f"load average at start: {os.getloadavg()[0]:.2f} on {os.cpu_count()} CPUs")
    rows = []
    for size in args.sizes:
        onnx = args.onnx == "all" or args.onnx == size
        rows += bench_size(size, tuple(args.threads), 0.1 if args.quick else 1.0, onnx)
    print_table(rows)
    print(f"load average at end: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
