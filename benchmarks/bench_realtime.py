"""Real-time loop on the demo bundle: the emulator's physics as a thread of the loop's process
(the old path) against the emulator in its own process (the new one), in the same invocation
(issue 14, "The real-time loop holds 50 Hz on a slow two-core computer").

    python benchmarks/bench_realtime.py                    # 60 s a path (~3 min)
    python benchmarks/bench_realtime.py --duration 600 --json out.json   # the issue's target

Both runs: the shipped demo bundle (rbfm_sdk/bundles/demo: planner in its own process,
BFM tracker + locomotion expert in the loop's process), real time, replanning whenever fewer
than n_buf planned frames remain, a new text command every ``--every`` s (a ``--script``),
``--profile`` on (the same cost in both). ``thread`` is ``--emulator thread``
(``MujocoOptions.process=False``); ``process`` the default, with the CPU placement the
runtime applies (``RunConfig.pin_cpus``: the loop's thread on one CPU, emulator and planner on
the others); ``process/nopin`` the same, placed by the scheduler. A short warm-up run first
(``--warmup``), so that neither path pays the cold imports.

Columns (ms unless said): run_s = ticks run (s; a fall or fault ends a run early, so compare
rates); misses = deadline misses (a tick's work overran the next deadline), miss/10s per 10 s;
tick50/tick99 = tick compute; late99/lateMax = tick start lateness; read99 = the HAL read stage
(profile); trk99 = tracker step inside the loop; plan99 = planner chunk compute (in its
worker, the replies of this run; warm-up reply left out); starv = starvation events (HOLD for
want of a plan); falls; start_s = set-up to the first tick (s, Runtime construction on);
phys = the emulator's real-time factor / physics step lateness p99 (ms).

Beside (``--beside train``): the same rows again with a training run beside the robot's
software — a process doing what ``rbfm-sdk train`` does to a CPU (a transformer's forward and
backward passes on torch's 2 threads), unpinned, started before the run and stopped after it
(paths ``…+train``; ``train/s``: its optimiser steps per second while the robot ran, what
the robot's software costs it). Scheduling (``--sched``): the runtime's default, the loop's
thread at SCHED_FIFO ``DEFAULT_RT_PRIORITY`` where the OS permits it (``RunConfig.rt_priority``, how
the loop protects itself from the rest of the machine), or ``normal`` (``rt_priority=None``:
the old path, paths ``…[normal]``), or a row of each. Idle (``--idle``): the runtime's
default, a spinner process at SCHED_IDLE keeps the pinned loop's CPU busy between ticks
(``RunConfig.idle_spinner``), or ``sleep`` (none: the CPU halts between ticks, the old
path, paths ``…[sleep]``), or a row of each. ``--repeat N`` runs the whole set of rows N
times, alternating (host noise comes in bursts: an A/B needs its rows interleaved).

Timings depend on what else runs on the machine: compare the rows of one invocation.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
os.environ.setdefault("MUJOCO_GL", "egl")

from rbfm_sdk.runtime.clock import DEFAULT_RT_PRIORITY  # noqa: E402
from rbfm_sdk.runtime.runner import RunConfig, Runtime, resolve_bundle  # noqa: E402

# gestures the demo bundle holds in lockstep (docs/demo_bundle.md); "raise both arms" and
# "squat down" make its BFM stumble backwards, and in real time under load every path
# (thread and process) faulted on them within 1 s of the command, ending the runs at 20 s
TEXTS = ("wave right hand", "wave left hand", "bow", "punch forward")


def script(duration_s: float, every_s: float) -> str:
    """A new text every ``every_s`` seconds from 0, cycling through :data:`TEXTS`."""
    n = max(1, int(duration_s // every_s) + (duration_s % every_s > 0))
    return ";".join(f"{i * every_s:g}:{TEXTS[i % len(TEXTS)]}" for i in range(n))


def train_load(stop: Any, steps: Any) -> None:
    """A training run's load until ``stop`` is set: forward and backward passes of a small
    transformer encoder (the planner's size) with Adam, on torch's 2 threads; counts its
    optimiser steps in ``steps`` (what the robot's software costs it)."""
    import torch

    torch.set_num_threads(2)
    net = torch.nn.TransformerEncoder(torch.nn.TransformerEncoderLayer(
        128, 4, 512, batch_first=True), 4)
    opt = torch.optim.Adam(net.parameters(), 1e-4)
    x = torch.randn(32, 60, 128)
    while not stop.is_set():
        loss = net(x).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
        steps.value += 1


def run(name: str, *, process: bool, duration_s: float, every_s: float, pin: bool,
        out: Path | None, engine: str = "auto", beside: bool = False,
        rt_priority: int | None = None, spinner: bool = True) -> dict[str, Any]:
    cfg = RunConfig(hal="mujoco", lockstep=False, duration_s=duration_s,
                    script=script(duration_s, every_s), hal_options={"process": process},
                    pin_cpus=pin, profile=True, rt_priority=rt_priority,
                    idle_spinner=spinner,
                    out_dir=None if out is None else str(out / name))
    load = None
    if beside:
        ctx = multiprocessing.get_context("spawn")
        stop, steps = ctx.Event(), ctx.Value("q", 0, lock=False)
        load = (ctx.Process(target=train_load, args=(stop, steps), daemon=True), stop)
        load[0].start()
        time.sleep(3.0)  # its imports done: the load is on when the robot starts
    t0 = time.monotonic()
    try:
        with Runtime(cfg, resolve_bundle(None, engine=engine)) as rt:
            n0, t_loop = (steps.value if load else 0), time.monotonic()
            s = rt.run()
            if load is not None:  # the training run's rate while the robot ran
                s["train_steps_per_s"] = round((steps.value - n0)
                                               / (time.monotonic() - t_loop), 2)
    finally:
        if load is not None:
            load[1].set()
            load[0].join(timeout=10.0)
            if load[0].is_alive():
                load[0].kill()
    s["wall_s"] = round(time.monotonic() - t0, 2)
    s["load_avg"] = os.getloadavg()
    return s


def row(name: str, s: dict[str, Any]) -> dict[str, Any]:
    def g(d: dict[str, Any] | None, k: str) -> float | None:
        return None if d is None else d.get(k)

    prof = s.get("profile") or {}
    phys = s.get("emulator_realtime") or {}
    run_s = s["ticks"] * 0.02  # to the end of the run (early on a fall or fault)
    return {
        "path": name, "run_s": round(run_s, 1), "misses": s["deadline_misses"],
        "miss/10s": round(10.0 * s["deadline_misses"] / run_s, 1) if run_s else None,
        "tick50": g(s["tick_compute_ms"], "p50"), "tick99": g(s["tick_compute_ms"], "p99"),
        "late99": g(s["lateness_ms"], "p99"), "lateMax": g(s["lateness_ms"], "max"),
        "read99": g((prof.get("stages_ms") or {}).get("read"), "p99"),
        "trk99": g(s["tracker_ms"], "p99"), "plan99": g(s["planner_compute_ms"], "p99"),
        "starv": s["starvations"], "falls": s["falls"],
        "start_s": (s.get("startup_s") or {}).get("total"),
        "phys_factor": phys.get("factor"),
        "phys_late99": None if phys.get("late_p99_s") is None else 1e3 * phys["late_p99_s"],
        "final": s.get("final_mode"), "faults": ",".join(s["fault_kinds"]) or "-",
        "ticks": s["ticks"], "train/s": s.get("train_steps_per_s"),
    }


COLUMNS = ("path", "run_s", "misses", "miss/10s", "tick50", "tick99", "late99", "lateMax",
           "read99", "trk99", "plan99", "starv", "falls", "start_s", "phys_factor",
           "phys_late99", "final", "faults", "train/s")


def fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.3f}" if abs(v) < 10 else f"{v:.1f}"
    return str(v)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=60.0, help="seconds a path (default 60)")
    ap.add_argument("--every", type=float, default=20.0, help="seconds between commands")
    ap.add_argument("--warmup", type=float, default=3.0, help="warm-up run seconds (0: none)")
    ap.add_argument("--pin", choices=("on", "off", "both"), default="both",
                    help="CPU placement of the process path: the runtime's (on), the "
                         "scheduler's (off), or a row of each (default)")
    ap.add_argument("--only", choices=("thread", "process"), default=None)
    ap.add_argument("--engine", default="auto",
                    help="inference engine(s), comma-separated: each path runs on each "
                         "(e.g. torchscript,onnx)")
    ap.add_argument("--beside", choices=("none", "train", "both"), default="none",
                    help="run each path with a training run beside it (train), without "
                         "(none, default), or a row of each (both)")
    ap.add_argument("--sched", choices=("fifo", "normal", "both"), default="fifo",
                    help="the loop thread's scheduling: the runtime's default SCHED_FIFO "
                         f"{DEFAULT_RT_PRIORITY} (fifo, default), normal, or a row of each")
    ap.add_argument("--idle", choices=("spin", "sleep", "both"), default="spin",
                    help="the pinned loop's CPU between ticks: kept busy by the runtime's "
                         "SCHED_IDLE spinner (spin, default), left to halt (sleep), or a row "
                         "of each")
    ap.add_argument("--repeat", type=int, default=1, metavar="N",
                    help="run all rows N times, alternating (default 1)")
    ap.add_argument("--out", default=None, help="run directories under this folder")
    ap.add_argument("--json", default=None, metavar="OUT", help="write rows and summaries")
    args = ap.parse_args()
    out = Path(args.out) if args.out else None
    print(f"bench_realtime: demo bundle, real time, {args.duration:g} s a path, a new command "
          f"every {args.every:g} s; {os.cpu_count()} CPUs, load average {os.getloadavg()}")
    if args.warmup > 0:
        run("warmup", process=False, duration_s=args.warmup, every_s=args.every, pin=False,
            out=None)
    paths = [("thread", False, False)]
    if args.pin in ("on", "both"):
        paths.append(("process", True, True))
    if args.pin in ("off", "both"):
        paths.append(("process/nopin", True, False))
    if args.only:
        paths = [p for p in paths if p[0].split("/")[0] == args.only]
    engines = args.engine.split(",")
    if len(engines) > 1:
        paths = [(f"{name}[{e}]", process, pin, e) for name, process, pin in paths
                 for e in engines]
    else:
        paths = [(name, process, pin, engines[0]) for name, process, pin in paths]
    loads: list[tuple[str, bool, int | None]] = []
    for suffix, beside in (("", False), ("+train", True)):
        if args.beside in ("both", "train" if beside else "none"):
            if args.sched in ("fifo", "both"):
                loads.append((suffix, beside, DEFAULT_RT_PRIORITY))
            if args.sched in ("normal", "both"):
                loads.append((suffix + "[normal]", beside, None))
    idles = [(sfx, on) for sfx, on in (("", True), ("[sleep]", False))
             if args.idle in ("both", "spin" if on else "sleep")]
    rows, summaries = [], {}
    for rep, (base, process, pin, engine), (suffix, beside, prio), (isfx, spinner) in (
            (r, p, ld, i) for r in range(args.repeat) for p in paths for ld in loads
            for i in idles):
        name = base + suffix + isfx + (f" #{rep + 1}" if args.repeat > 1 else "")
        s = run(name.replace("/", "_").replace(" #", "_"), process=process,
                duration_s=args.duration, every_s=args.every, pin=pin, out=out,
                engine=engine, beside=beside, rt_priority=prio, spinner=spinner)
        summaries[name] = s
        rows.append(row(name, s))
        s["path"] = name
        print(f"  {name}: {s['ticks']} ticks in {s['wall_s']} s wall; engine {s['engine']}; "
              f"emulator {s['emulator']}; "
              f"placement {s['placement']}; load average after {s['load_avg']}", flush=True)
    widths = {c: max(len(c), *(len(fmt(r[c])) for r in rows)) for c in COLUMNS}
    print("  ".join(c.rjust(widths[c]) for c in COLUMNS))
    for r in rows:
        print("  ".join(fmt(r[c]).rjust(widths[c]) for c in COLUMNS))
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "rows": rows,
                                               "summaries": summaries}, indent=2,
                                              default=str) + "\n")
        print(f"wrote {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
