"""Embed the closed-loop runtime in your own program.

Two ways, both with the same parts as ``rbfm-sdk run``:

1. ``Runtime(RunConfig(...))`` — everything assembled from one config; you drive commands
   from your code (here: a text change and a target while it runs).
2. ``ControlLoop`` by hand — your own backend instance, clock and supervisor settings,
   ticking the loop yourself (e.g. from your own scheduler).

    python examples/embed_runtime.py                       # the shipped demo bundle
    python examples/embed_runtime.py --bundle DIR --hal mock

The planner runs in its own *spawned* process: keep the entry point under
``if __name__ == "__main__":`` (spawn re-imports this module in the child).
"""

from __future__ import annotations

import argparse

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.hal import create_backend
from rbfm_sdk.runtime import (
    ChunkBuffer,
    CommandState,
    ControlLoop,
    EnsembleConfig,
    ReplanConfig,
    Replanner,
    RunConfig,
    RunRecorder,
    Runtime,
    StepClock,
    Supervisor,
    make_worker,
    resolve_bundle,
)
from rbfm_sdk.runtime.commands import Command


def with_runtime(bundle: str | None, hal: str) -> None:
    """The whole runtime from one config; commands pushed from this program."""
    config = RunConfig(hal=hal, lockstep=True, duration_s=6.0, text="stand still",
                       out_dir="runs/embed_example")
    with Runtime(config, resolve_bundle(bundle)) as rt:
        loop = rt.loop
        loop.at(2.0, lambda: loop.commands.push(Command(text="wave right hand")))
        loop.at(4.0, lambda: loop.commands.push(Command(target_w=(1.0, 0.5, 0.8))))
        summary = rt.run()
    print(f"runtime: {summary['ticks']} ticks, {summary['replans']} replans, "
          f"final mode {summary['final_mode']}, run directory runs/embed_example")


def by_hand(bundle: str | None, hal: str) -> None:
    """The same loop assembled from its parts, ticked by this program."""
    robot = load_robot_config()
    models = resolve_bundle(bundle, preload_text=True)
    recorder = RunRecorder(None, dt_s=robot.control_dt_s)  # in memory only
    with make_worker("process", models) as worker, create_backend(hal, robot) as backend:
        worker.wait_ready(120.0)
        loop = ControlLoop(
            robot, backend, StepClock(backend, robot.control_dt_s), models.load_tracker(),
            Replanner(worker, ReplanConfig(lockstep_latency_ticks=2), dt_s=robot.control_dt_s,
                      lockstep=True),
            Supervisor(robot, emit=recorder.emit), ChunkBuffer(EnsembleConfig(mode="crossfade")),
            recorder, CommandState(text="walk forward"))
        loop.clock.start()
        while not loop.done:
            loop.step(duration_s=3.0)  # your code may do other things between ticks
            if loop.tick % 50 == 0:
                print(f"  tick {loop.tick:4d} {loop.status().mode}")
    print(f"by hand: {recorder.summarize()['transitions']}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--bundle", default=None, help="bundle directory (default: the demo)")
    ap.add_argument("--hal", default="mujoco", help="a simulated backend: mujoco or mock")
    args = ap.parse_args()
    with_runtime(args.bundle, args.hal)
    by_hand(args.bundle, args.hal)


if __name__ == "__main__":
    main()
