"""The run's meta (:func:`run_meta`, written when the loop is built) and its summary
(:func:`finish`, written when it ends): what a run directory's ``summary.json`` says
beyond the recorder's own counts."""

from __future__ import annotations

import dataclasses
import sys
import time
from typing import TYPE_CHECKING, Any

import numpy as np

from rbfm_sdk.hal.base import Paced, RobotBackend

if TYPE_CHECKING:
    from rbfm_sdk.runtime.runner import Runtime


def run_meta(rt: Runtime) -> dict[str, Any]:
    """The run's meta: what was configured, and where it listened."""
    c = rt.config
    return {"hal": c.hal, "lockstep": c.lockstep, "worker": c.worker,
            "ensemble": c.ensemble.mode.value, "act_m": c.ensemble.act_m,
            "n_buf": c.replan.n_buf, "lockstep_latency_ticks": c.replan.lockstep_latency_ticks,
            "text": c.text, "script": c.script, "duration_s": c.duration_s,
            "models": type(rt.models).__name__ if c.policy is None else None,
            "policy": c.policy, "cmd_vel": list(c.cmd_vel),
            "port": None if rt.server is None else rt.server.port,
            "reaching": None if c.reaching is None else {
                **dataclasses.asdict(c.reaching),
                "localization": rt.reach.kind if rt.reach else None},
            "started_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())}


def finish(rt: Runtime) -> dict[str, Any]:
    """Write the run directory and return the summary: the loop's counters, where the
    emulator ran and how it paced, placement and scheduling, the watchdog, start-up
    stages, and with a profiler / reaching / reach refiner their own parts."""
    loop = rt.loop
    extra: dict[str, Any] = {}
    if loop is not None:
        rp = loop.replanner
        extra = {"final_mode": loop.sup.mode.name, "deadline_misses": loop.clock.misses,
                 "skipped_ticks": loop.clock.skipped_ticks, "planner_requests": rp.requests,
                 "late_replies": rp.late_replies, "planner_dead": rp.dead,
                 "commands_applied": len(loop.commands.applied),
                 "commands_malformed": 0 if rt.server is None else rt.server.malformed,
                 "command_channel": None if rt.server is None
                 else dataclasses.asdict(rt.server.stats())}
    extra["emulator"] = emulator_kind(rt.backend)
    # the physics broke down (also after the supervisor stopped looking, e.g. a robot
    # flung into DAMPING): the summary says so (hal/mujoco_stability.py)
    extra["emulator_instability"] = (rt.backend.instability
                                     if rt.backend is not None else None)
    extra["placement"] = rt.placement
    # the loop thread's scheduling in real time: "SCHED_FIFO N", "refused: …" or normal
    extra["scheduling"] = (None if rt.config.lockstep else {
        "loop": rt.recorder.meta.get("rt_priority", "normal"),
        **rt.recorder.meta.get("rt_priority_others", {})})
    wd = rt.watchdog
    extra["watchdog"] = None if wd is None else {
        "bound_s": wd.bound_s, "busy_bound_s": wd.busy_bound_s, "tripped": wd.tripped,
        "damp_sent": wd.damp_sent, "tripped_after_s": wd.tripped_after_s}
    extra["engine"] = getattr(rt.models, "engine", None) if rt.config.policy is None \
        else None
    if extra["emulator"] in ("process", "thread") and isinstance(rt.backend, Paced):
        try:
            extra["emulator_realtime"] = dataclasses.asdict(rt.backend.realtime_stats())
        except Exception as exc:  # a dead emulator process: say so, keep the summary
            extra["emulator_realtime"] = {"error": str(exc)}
    extra["startup_s"] = rt.startup.summary()
    extra["planner_startup_s"] = ({k: round(v, 3) for k, v in rt.worker.startup_s.items()}
                                  if rt.worker is not None else None)
    extra["active_after_s"] = active_after_s(rt)
    if rt.profiler is not None:
        extra["profile"] = rt.profiler.summary(rt.robot.control_dt_s)
        if rt.recorder.out_dir is not None and rt.recorder.summary is None:
            rt.recorder.out_dir.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(rt.recorder.out_dir / "profile.npz",
                                **rt.profiler.arrays())  # type: ignore[arg-type]  # numpy stubs: ** may fill allow_pickle
    if rt.reach is not None and rt.recorder.summary is None:
        extra["reaching"] = rt.reach.summary(rt.recorder.arrays(), rt.config.duration_s,
                                             rt.robot.control_dt_s)
        if rt.recorder.out_dir is not None:
            rt.recorder.out_dir.mkdir(parents=True, exist_ok=True)
            np.savez_compressed(rt.recorder.out_dir / "reaching.npz",
                                **rt.reach.arrays())  # type: ignore[arg-type]  # numpy stubs: ** may fill allow_pickle
    refiner = rt.loop.refiner if rt.loop is not None else None
    if refiner is not None and rt.recorder.summary is None:
        extra["reach_refine"] = {"max_share": round(refiner.max_weight, 3)}
    return rt.recorder.finish(extra)


def active_after_s(rt: Runtime) -> float | None:
    """Run time from the first tick to ACTIVE (the ramp to the default pose and the
    hold before tracking starts), or ``None`` if the run never got there."""
    a = rt.recorder.arrays()
    if not len(a["tick"]):
        return None
    for e in rt.recorder.events:
        if e["kind"] == "state" and e.get("to") == "ACTIVE":
            return round((e["tick"] - int(a["tick"][0])) * rt.robot.control_dt_s, 3)
    return None


def emulator_kind(backend: RobotBackend | None) -> str | None:
    """Where the emulator's physics ran: ``process``, ``thread`` (real time, in the loop's
    process), ``lockstep``, or ``None`` for a backend that is no emulator."""
    inproc = sys.modules.get("rbfm_sdk.hal.mujoco_backend")  # not imported: no emulator
    if inproc is not None and isinstance(backend, inproc.MujocoBackend):
        return "lockstep" if backend.lockstep else "thread"
    proc = sys.modules.get("rbfm_sdk.hal.mujoco_process")
    if proc is not None and isinstance(backend, proc.MujocoProcessBackend):
        return "process"
    return None
