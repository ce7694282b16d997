"""The batched lockstep engine against one-at-a-time ``rbfm-sdk run --lockstep`` runs.

    python benchmarks/bench_engine.py [--bundle DIR] [--engine torchscript|onnx|auto]
                                      [--batches 1,4,8,16] [--duration 5] [--baseline 4]
                                      [--cli 2]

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
    a = ap.parse_args(argv)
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
    for c in _configs(a.baseline, a.duration):
        t0 = time.perf_counter()
        with Runtime(c, models) as rt:
            t1 = time.perf_counter()
            s = rt.run()
            step_s += time.perf_counter() - t1
        build_s += t1 - t0
        ticks += len(rt.recorder.arrays()["tick"])
        del s
    total = time.perf_counter() - t_all
    rows.append(("one at a time (Runtime)", 1, a.baseline, ticks * dt, step_s, build_s, total,
                 "-"))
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
        ticks = sum(len(ep.recorder.arrays()["tick"]) for ep in episodes)
        calls = st.tracker_calls.get("tracker (torchscript)") or st.tracker_calls.get(
            "tracker (onnx)", 0)
        per = f"{calls / max(st.ticks, 1):.2f}"
        name = f"batched engine B={b}" + ("" if engine.batch_models else
                                           ", one network call per episode")
        rows.append((name, b, b, ticks * dt, st.step_s, st.setup_s, total, per))
        print(f"B={b}: stepped {st.step_s:.1f} s (tracker phase {st.tracker_s:.1f} s, "
              f"planner {st.planner_s:.1f} s for {st.planner_requests} requests), "
              f"calls {st.tracker_calls}, rows {st.tracker_rows}", flush=True)
    print()
    print(f"demo bundle ({models.engine}), {a.duration:g} s episodes, torch threads 1, "
          f"{os.cpu_count()} CPUs")
    print("| system | B | episodes | sim s | step s | build s | sim-s / wall-s (step) | "
          "vs one at a time | episodes / min (all) | vs one at a time | BFM calls / tick | "
          "1,000 episodes (est.) min |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, b, n, sim, step, build, total, per in rows:
        rate, epm = (sim / step if step else float("nan")), 60.0 * n / total
        print(f"| {name} | {b} | {n} | {sim:.1f} | {step:.1f} | {build:.1f} | {rate:.2f} | "
              f"{rate / base_rate:.2f}x | {epm:.1f} | {epm / base_epm:.2f}x | {per} | "
              f"{1000.0 / epm:.0f} |")
    return 0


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
            total, "-")


if __name__ == "__main__":
    raise SystemExit(main())
