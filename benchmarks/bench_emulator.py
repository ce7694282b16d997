"""Emulator speed: the ``mujoco`` backend against a plain ``mj_step`` loop, in the same run.

The G1 stands on PD (the config's standby gains) on the floor, feet in contact, so contact
and the constraint solver are part of every step. Measured (wall clock, one thread):

* **baseline: plain mj_step** — ``mujoco.mj_step(model, data)`` in a Python loop on the same
  compiled model, actuators left as built (standing gains), no HAL;
* **baseline: mj_step nstep=10** — the same with the loop inside MuJoCo (10 steps per call);
* **backend: advance only** — ``MujocoBackend.advance(0.02)`` (10 physics steps, the per-step
  torque clamp, events) with a fixed command;
* **backend: 50 Hz control tick** — ``write_command`` (validation) + ``advance(0.02)`` +
  ``read_state`` (fresh sensors): what a lockstep control loop pays per 20 ms tick;
* **real time** — ``lockstep=False`` for ``--realtime-s`` wall seconds while a 50 Hz loop
  reads and writes at absolute deadlines: the real-time factor (simulated / wall seconds),
  the lateness of physics steps against their schedule, and the control-tick jitter (how
  late each 50 Hz wake-up is).

Steps/s and × real time (simulated seconds per wall second) are printed for each lockstep row.

    python benchmarks/bench_emulator.py
    python benchmarks/bench_emulator.py --seconds 60 --realtime-s 20 --timestep 0.005
"""

from __future__ import annotations

import argparse
import os
import time

import mujoco
import numpy as np

from rbfm_sdk.config import load_robot_config
from rbfm_sdk.g1_model import KEY_DEFAULT, build_model
from rbfm_sdk.hal import JointCommand
from rbfm_sdk.hal.mujoco_backend import MujocoBackend, MujocoOptions

CONTROL_DT_S = 0.02


def _row(label: str, steps: int, wall_s: float, dt_s: float) -> None:
    print(f"  {label:<34} {steps / wall_s:>10,.0f} steps/s   {steps * dt_s / wall_s:>7.1f} x RT")


def bench_plain(robot, seconds: float, dt_s: float, nstep: int) -> tuple[int, float]:
    model = build_model(robot, timestep_s=dt_s)
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key(KEY_DEFAULT).id)
    n = int(round(seconds / dt_s)) // nstep * nstep
    t0 = time.perf_counter()
    if nstep == 1:
        for _ in range(n):
            mujoco.mj_step(model, data)
    else:
        for _ in range(n // nstep):
            mujoco.mj_step(model, data, nstep=nstep)
    wall = time.perf_counter() - t0
    assert data.qpos[2] > 0.7, "baseline robot fell"
    return n, wall


def bench_backend(robot, seconds: float, dt_s: float, full_tick: bool) -> tuple[int, float]:
    cmd = JointCommand.position(robot, robot.default_q)
    ticks = int(round(seconds / CONTROL_DT_S))
    with MujocoBackend(robot, MujocoOptions(timestep_s=dt_s)) as sim:
        sim.write_command(cmd)
        t0 = time.perf_counter()
        for _ in range(ticks):
            if full_tick:
                sim.write_command(cmd)
            sim.advance(CONTROL_DT_S)
            if full_tick:
                state = sim.read_state()
        wall = time.perf_counter() - t0
        state = sim.read_state()
    assert state.root.pos_m[2] > 0.7, "backend robot fell"
    return ticks * int(round(CONTROL_DT_S / dt_s)), wall


def bench_realtime(robot, seconds: float, dt_s: float) -> None:
    cmd = JointCommand.position(robot, robot.default_q)
    ticks = int(round(seconds / CONTROL_DT_S))
    late = np.zeros(ticks)
    with MujocoBackend(robot, MujocoOptions(timestep_s=dt_s, lockstep=False)) as sim:
        t0 = time.monotonic()
        for k in range(ticks):
            deadline = t0 + k * CONTROL_DT_S
            remaining = deadline - time.monotonic()
            if remaining > 0:
                time.sleep(remaining)
            late[k] = time.monotonic() - deadline
            sim.read_state()
            sim.write_command(cmd)
        stats = sim.realtime_stats()
        height = sim.read_state().root.pos_m[2]
    ms = 1e3
    print(f"  real-time factor {stats.factor:.4f} ({stats.sim_s:.2f} s simulated in "
          f"{stats.wall_s:.2f} s wall, {stats.steps} physics steps, {stats.resyncs} resyncs); "
          f"pelvis {height:.3f} m")
    print(f"  physics step lateness  p50 {stats.late_p50_s * ms:.3f} ms  p99 "
          f"{stats.late_p99_s * ms:.3f} ms  max {stats.late_max_s * ms:.3f} ms "
          f"(step period {dt_s * ms:.1f} ms)")
    p50, p99 = np.percentile(late, [50, 99])
    print(f"  50 Hz control-tick jitter  p50 {p50 * ms:.3f} ms  p99 {p99 * ms:.3f} ms  max "
          f"{late.max() * ms:.3f} ms  (std {late.std() * ms:.3f} ms, {ticks} ticks)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=20.0,
                        help="simulated seconds per lockstep row (default 20)")
    parser.add_argument("--realtime-s", type=float, default=10.0,
                        help="wall seconds of real-time mode (default 10)")
    parser.add_argument("--timestep", type=float, default=0.002, help="physics step (s)")
    args = parser.parse_args()
    robot = load_robot_config()
    dt = args.timestep
    print(f"G1 emulator, physics step {dt * 1e3:.1f} ms, {args.seconds:.0f} s simulated per row, "
          f"mujoco {mujoco.__version__}, {os.cpu_count()} CPUs "
          f"(load average {os.getloadavg()[0]:.2f})")
    print("lockstep, headless:")
    _row("baseline: plain mj_step", *bench_plain(robot, args.seconds, dt, 1), dt)
    _row("baseline: mj_step nstep=10", *bench_plain(robot, args.seconds, dt, 10), dt)
    _row("backend: advance only", *bench_backend(robot, args.seconds, dt, False), dt)
    _row("backend: 50 Hz control tick", *bench_backend(robot, args.seconds, dt, True), dt)
    print(f"real time ({args.realtime_s:.0f} s wall, physics thread + 50 Hz loop):")
    bench_realtime(robot, args.realtime_s, dt)


if __name__ == "__main__":
    main()
