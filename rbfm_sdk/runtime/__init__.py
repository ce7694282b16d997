"""The closed-loop runtime (paper §3.2 "Closed-Loop System & Real-World Deployment").

A 50 Hz :class:`ControlLoop` on a :class:`WallClock` (absolute deadlines) or a
:class:`StepClock` (lockstep with the emulator) reads the HAL, keeps the measured state
history, takes its reference from a :class:`ChunkBuffer` (frames keyed by absolute tick,
ACT-style temporal ensembling), runs the tracker, filters through the safety
:class:`Supervisor` and writes the HAL. A :class:`Replanner` posts requests to the planner
worker (its own process by default) when fewer than ``N_buf`` planned frames remain; each
request is planned in the robot's heading frame (ego-centric reset) and comes back in the
world frame. :class:`RunRecorder` writes the run directory. :class:`Runtime` assembles it
all from one :class:`RunConfig` (what ``rbfm-sdk run`` does).

Names are imported lazily: ``import rbfm_sdk.runtime`` imports no torch.
"""

from __future__ import annotations

import importlib
from typing import Any

_EXPORTS = {
    "Clock": "clock", "WallClock": "clock", "StepClock": "clock",
    "ChunkBuffer": "chunks", "EnsembleConfig": "chunks", "EnsembleMode": "chunks",
    "ControlLoop": "loop", "StateHistory": "loop",
    "Supervisor": "safety", "SupervisorConfig": "safety", "Mode": "safety",
    "PlannerWorker": "planner_worker", "ProcessPlannerWorker": "planner_worker",
    "ThreadPlannerWorker": "planner_worker", "PlanRequest": "planner_worker",
    "PlanReply": "planner_worker", "make_worker": "planner_worker",
    "Replanner": "replan", "ReplanConfig": "replan",
    "CommandState": "commands", "CommandServer": "commands", "send_command": "commands",
    "RunRecorder": "telemetry",
    "plan_world": "egocentric",
    "Runtime": "runner", "RunConfig": "runner", "Push": "runner", "BundleModels": "runner",
    "resolve_bundle": "runner", "run_once": "runner",
}
__all__ = sorted(_EXPORTS)


def __getattr__(name: str) -> Any:
    module = _EXPORTS.get(name)
    if module is None:
        raise AttributeError(f"module 'rbfm_sdk.runtime' has no attribute {name!r}")
    return getattr(importlib.import_module(f"rbfm_sdk.runtime.{module}"), name)
