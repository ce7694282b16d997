"""The batched lockstep engine against one-at-a-time ``rbfm-sdk run --lockstep`` runs.

    python benchmarks/bench_engine.py [--bundle DIR] [--engine torchscript|onnx|auto]
                                      [--batches 1,4,8,16] [--duration 5] [--baseline 4]
                                      [--cli 2] [--breakdown]

Every episode is the full closed loop on the emulated G1 (planner, gait-blend tracker,
supervisor, chunk ensemble, MuJoCo; lockstep) with a command, a seed and, every other
episode, a 100 N push. **The baseline, in the same run**: ``--baseline`` episodes run one
after another through :class:`~rbfm_sdk.runtime.runner.Runtime` (thread planner worker, as
``bench_closed_loop.py``: no process start per run). Then, for each ``B`` of ``--batches``,
``B`` episodes through :class:`~rbfm_sdk.bench.engine.BatchedEngine` (models loaded once,
before the timings), and the largest ``B`` again with ``batch_models=False`` (one network
call per episode: what batching itself gains). ``step`` is the seconds from the first
tick to the last; ``build`` the seconds to build the episodes (emulators, supervisors,
tracker copies). Throughput is simulated seconds per wall second of stepping, and episodes
per minute including building.

``--cli N`` adds the baseline as a user meets it: ``N`` episodes of the same configs, each
its own ``rbfm-sdk run --lockstep`` process (interpreter start, model load, the default
process planner worker, the run directory written), timed from launch to exit; ``0`` skips
it. The last column extrapolates each row's episodes per minute to 1,000 episodes of this
duration (the issue's goal is 1,000 episodes of up to 32 s in 30 min on these 2 cores).

Every row also gives the process's CPU seconds while stepping and the CPU milliseconds per
episode-tick: on a machine shared with other jobs the wall time swings with their load, the
CPU time much less (it still rises some with contention: shared caches). ``--breakdown``
runs the largest ``B`` once more with stage timers (thread CPU time around the physics
step, the HAL read, the RL expert's ONNX call, the BFM network, the feed-forward, the
planner and the loop's phases) and prints each stage in CPU ms per episode-tick; the
timers' own cost (about 1 us a call) lands in the stage that makes the call.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

TEXTS = ("wave right hand", "walk forward", "raise both arms", "turn left", "bow",
         "walk backward", "squat down", "punch forward")


def _configs(n: int, duration_s: float, first_seed: int = 0):
    from rbfm_sdk.runtime.replan import ReplanConfig
    from rbfm_sdk.runtime.runner import Push, RunConfig

    out = []
    for i in range(n):
        s = first_seed + i
        pushes = (Push(t_s=min(2.0, duration_s / 2), body="torso_link",
                       force_n=(100.0 * (-1) ** (i // 2), 0.0, 0.0)),) if i % 2 else ()
        out.append(RunConfig(hal="mujoco", worker="thread", duration_s=duration_s,
                             text=TEXTS[i % len(TEXTS)], pushes=pushes,
                             replan=ReplanConfig(seed=s)))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default=None)
    ap.add_argument("--engine", default="torchscript")
    ap.add_argument("--batches", default="1,4,8,16")
    ap.add_argument("--duration", type=float, default=5.0)
    ap.add_argument("--baseline", type=int, default=4, help="one-at-a-time episodes")
    ap.add_argument("--cli", type=int, default=2,
                    help="one-at-a-time `rbfm-sdk run --lockstep` processes (0: none)")
    ap.add_argument("--breakdown", action="store_true",
                    help="the largest B once more with stage timers (CPU ms per episode-tick)")
    a = ap.parse_args(argv)
    if a.baseline < 1:
        ap.error(f"--baseline {a.baseline}: must be >= 1 (the engine is compared with it)")
    os.environ.setdefault("MUJOCO_GL", "egl")
    import torch

    torch.set_num_threads(1)
    from rbfm_sdk.bench.engine import BatchedEngine
    from rbfm_sdk.runtime.runner import Runtime, resolve_bundle

    # no background text-encoder load per Runtime (the bundle's table answers its texts):
    # it would take CPU from the baseline's stepping on a 2-core machine
    models = resolve_bundle(a.bundle, engine=a.engine, preload_text=False)
    dt = 0.02
    rows = []
    # baseline: one Runtime after another (each loads its tracker, planner thread, encoder)
    t_all = time.perf_counter()
    step_s = build_s = 0.0
    ticks = 0
    cpu_s = 0.0
    for c in _configs(a.baseline, a.duration):
        t0 = time.perf_counter()
        with Runtime(c, models) as rt:
            t1, c1 = time.perf_counter(), time.process_time()
            s = rt.run()
            step_s += time.perf_counter() - t1
            cpu_s += time.process_time() - c1  # the thread planner worker's included
        build_s += t1 - t0
        ticks += len(rt.recorder.arrays()["tick"])
        del s
    total = time.perf_counter() - t_all
    rows.append(("one at a time (Runtime)", 1, a.baseline, ticks * dt, step_s, build_s, total,
                 "-", cpu_s, ticks))
    base_rate = ticks * dt / step_s
    base_epm = 60.0 * a.baseline / total
    if a.cli:
        rows.append(_cli_runs(a, models))
    engine = BatchedEngine(models, batch_models=True)
    t0 = time.perf_counter()
    engine._load(1)
    print(f"engine model load (once): {time.perf_counter() - t0:.1f} s", flush=True)
    batches = [int(x) for x in a.batches.split(",")]
    for b in batches + [-max(batches)]:  # last: the largest batch, one call per episode
        engine.batch_models = b > 0
        b = abs(b)
        t0 = time.perf_counter()
        episodes = engine.run(_configs(b, a.duration))
        total = time.perf_counter() - t0
        st = engine.stats
        cpu_s = st.step_cpu_s
        ticks = sum(len(ep.recorder.arrays()["tick"]) for ep in episodes)
        calls = st.tracker_calls.get("tracker (torchscript)") or st.tracker_calls.get(
            "tracker (onnx)", 0)
        per = f"{calls / max(st.ticks, 1):.2f}"
        name = f"batched engine B={b}" + ("" if engine.batch_models else
                                           ", one network call per episode")
        rows.append((name, b, b, ticks * dt, st.step_s, st.setup_s, total, per, cpu_s,
                     st.episode_ticks))
        print(f"B={b}: stepped {st.step_s:.1f} s (tracker phase {st.tracker_s:.1f} s, "
              f"planner {st.planner_s:.1f} s for {st.planner_requests} requests), "
              f"calls {st.tracker_calls}, rows {st.tracker_rows}, "
              f"load average {os.getloadavg()[0]:.2f}", flush=True)
    print()
    print(f"demo bundle ({models.engine}), {a.duration:g} s episodes, torch threads 1, "
          f"{os.cpu_count()} CPUs, load average at the end {os.getloadavg()[0]:.2f}")
    print("| system | B | episodes | sim s | step s | build s | sim-s / wall-s (step) | "
          "vs one at a time | step CPU s | CPU ms / episode-tick | episodes / min (all) | "
          "vs one at a time | BFM calls / tick | 1,000 episodes (est.) min |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, b, n, sim, step, build, total, per, cpu, eticks in rows:
        rate, epm = (sim / step if step else float("nan")), 60.0 * n / total
        print(f"| {name} | {b} | {n} | {sim:.1f} | {step:.1f} | {build:.1f} | {rate:.2f} | "
              f"{rate / base_rate:.2f}x | {cpu:.1f} | {1e3 * cpu / max(eticks, 1):.2f} | "
              f"{epm:.1f} | {epm / base_epm:.2f}x | {per} | {1000.0 / epm:.0f} |")
    if a.breakdown:
        engine.batch_models = True
        _breakdown(engine, _configs(max(batches), a.duration))
    return 0


def _breakdown(engine, configs) -> None:
    """One engine run of ``configs`` with stage timers (thread CPU time; wall time beside
    it), printed per episode-tick. The stages wrap methods of the classes for this run
    only (restored after): physics is the lockstep clock's advance (MuJoCo steps and the
    per-step force-range clamp); the RL expert's and the BFM's network calls are their own
    rows, the feed-forward (inverse dynamics) too; "tracker, rest" is the tracker phase's
    Python (observations, the blend, the policy's bookkeeping, the engine's rounds)."""
    import functools

    from rbfm_sdk.bench import engine as engine_mod
    from rbfm_sdk.hal import mujoco_backend
    from rbfm_sdk.models import adapters
    from rbfm_sdk.policies import onnx_policy
    from rbfm_sdk.runtime import loop

    acc: dict[str, list[float]] = {}
    targets = [(mujoco_backend.MujocoBackend, "advance", "physics"),
               (mujoco_backend.MujocoBackend, "_read_state", "hal read"),
               (loop.ControlLoop, "begin_tick", "begin_tick"),
               (loop.ControlLoop, "end_tick", "end_tick"),
               (engine_mod.BatchedEngine, "_track", "tracker"),
               (adapters.TorchStep, "batch", "bfm"), (adapters.TorchStep, "__call__", "bfm"),
               (adapters.ModelTracker, "feedforward", "feedforward"),
               (onnx_policy.OnnxPolicy, "infer", "expert"),
               (engine_mod.PlanPool, "serve", "planner")]
    saved = [(cls, name, cls.__dict__[name]) for cls, name, _ in targets]

    def timed(f, label):
        @functools.wraps(f)
        def w(*args, **kw):
            t0, c0 = time.perf_counter(), time.thread_time()
            try:
                return f(*args, **kw)
            finally:
                r = acc.setdefault(label, [0.0, 0.0])
                r[0] += time.thread_time() - c0
                r[1] += time.perf_counter() - t0
        return w

    for cls, name, label in targets:
        setattr(cls, name, timed(cls.__dict__[name], label))
    try:
        t0, c0 = time.perf_counter(), time.process_time()
        engine.run(configs)
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    finally:
        for cls, name, f in saved:
            setattr(cls, name, f)
    st = engine.stats
    n = max(st.episode_ticks, 1)

    def g(k: str, i: int) -> float:
        return acc.get(k, [0.0, 0.0])[i]

    rows = []
    for i, tot in ((0, cpu), (1, wall)):
        other = tot - g("begin_tick", i) - g("tracker", i) - g("end_tick", i) - g("planner", i)
        rows.append({
            "physics (10 MuJoCo steps + clamp)": g("physics", i),
            "HAL read (mj_forward, state)": g("hal read", i),
            "begin_tick, rest (safety, chunks, measure)":
                g("begin_tick", i) - g("physics", i) - g("hal read", i),
            "RL expert (ONNX, one call per episode)": g("expert", i),
            "BFM tracker network (batched)": g("bfm", i),
            "feed-forward (inverse dynamics)": g("feedforward", i),
            "tracker, rest (observations, blend, engine rounds)":
                g("tracker", i) - g("expert", i) - g("bfm", i) - g("feedforward", i),
            "end_tick (safety filter, HAL write, replan, telemetry)": g("end_tick", i),
            "planner (one call per request)": g("planner", i),
            "engine rest (building, closing, bookkeeping)": other,
        })
    print()
    print(f"breakdown: B={len(configs)}, {st.episode_ticks} episode-ticks, "
          f"{st.planner_requests} planner requests, CPU {cpu:.1f} s, wall {wall:.1f} s, "
          f"load average {os.getloadavg()[0]:.2f}")
    print("| stage | CPU ms / episode-tick | share of CPU | wall ms / episode-tick |")
    print("|---|---|---|---|")
    for k in rows[0]:
        print(f"| {k} | {1e3 * rows[0][k] / n:.3f} | {100 * rows[0][k] / cpu:.0f} % | "
              f"{1e3 * rows[1][k] / n:.3f} |")
    print(f"| total | {1e3 * cpu / n:.3f} | 100 % | {1e3 * wall / n:.3f} |")


def _cli_runs(a: argparse.Namespace, models) -> tuple:
    """``a.cli`` episodes, each one ``rbfm-sdk run --lockstep`` process, one after another;
    a row of the table. Stepping cannot be timed apart from outside the process: its
    ``step`` is the whole process time, so its sim-s / wall-s is end to end; its sim s are
    the runs' ticks (``summary.json``), as the other rows'."""
    import json
    import subprocess
    import tempfile

    total = 0.0
    ticks = 0
    with tempfile.TemporaryDirectory() as tmp:
        for i, c in enumerate(_configs(a.cli, a.duration)):
            cmd = [sys.executable, "-c", "from rbfm_sdk.cli import main; "
                   "raise SystemExit(main())", "run", "--lockstep", "--hal", "mujoco",
                   "--bundle", models.path, "--engine", models.engine, "--text", c.text,
                   "--seed", str(c.replan.seed), "--duration", f"{a.duration:g}",
                   "--out", str(Path(tmp) / f"run{i}")]
            for p in c.pushes:
                fx, fy, fz = p.force_n
                cmd += ["--push", f"{p.t_s:g}:{p.body}:{fx:g},{fy:g},{fz:g}:{p.duration_s:g}"]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True, stdout=subprocess.DEVNULL)
            total += time.perf_counter() - t0
            ticks += json.loads((Path(tmp) / f"run{i}" / "summary.json").read_text())["ticks"]
    sim = ticks * 0.02
    print(f"rbfm-sdk run --lockstep x{a.cli}: {total:.1f} s", flush=True)
    return ("one at a time (`rbfm-sdk run --lockstep` processes)", 1, a.cli, sim, total, 0.0,
            total, "-", float("nan"), ticks)


if __name__ == "__main__":
    raise SystemExit(main())
