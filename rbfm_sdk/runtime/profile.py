"""Where the time of a tick goes (``rbfm-sdk run --profile``) and what start-up costs.

**Ticks.** :class:`TickProfiler` splits every tick of :class:`~rbfm_sdk.runtime.loop.ControlLoop`
into the stages of :data:`STAGES` by *laps*: ``begin()`` takes a timestamp when the clock hands
the loop its tick, and each ``lap(stage)`` adds the time since the previous timestamp to that
stage's cell of the tick's row. The stages therefore partition the tick: per tick, the stage
times sum to the tick total exactly (integer nanoseconds), and work the loop does not name
lands in the next stage that is lapped, never nowhere. The tick total is the loop's compute
(clock hand-over → end of the tick); the wait for the next deadline (and, in lockstep, the
simulator step inside it) is not part of it.

One clock, :func:`time.perf_counter_ns` (``CLOCK_MONOTONIC`` on Linux, the clock the loop's
``compute_s`` / ``tracker_s`` are read on), into an int64 array preallocated for the run,
one row per tick and one column per stage (doubled if a run outlives it). Per lap that is
one clock read and one int add into the open tick's reused row; at the tick's end that row is
copied into the array: no lists, dicts or strings are made per tick. Without ``--profile``
the loop holds :data:`NULL_PROFILER`, whose methods do nothing, and the tracker holds no laps
at all.

A tracker that splits its own call (:class:`~rbfm_sdk.models.adapters.ModelTracker`: the
observation, the network step, the inverse-dynamics feed-forward) marks those stages through
:class:`~rbfm_sdk.interfaces.TrackerLaps`; :func:`attach_tracker` hands them to it through its
``set_laps``, which a composite tracker (the gait blend of a bundle's locomotion expert)
forwards.

**Start-up.** :class:`StartupTimer` does the same with a handful of :func:`time.perf_counter`
marks from process start (where the OS tells, see :func:`process_age_s`) or from the
runtime's construction to the first tick; it is cheap enough to run on every run.
"""

from __future__ import annotations

import os
import time
from typing import Any, Protocol

import numpy as np

from rbfm_sdk.interfaces import StageLapping

STAGES: tuple[str, ...] = (
    "housekeeping",   # pushes, command schedule / socket poll, stop checks; end-of-run check
    "read",           # HAL read_state
    "measure",        # state checks (staleness, faults), measured frame, state history
    "reference",      # this tick's reference from the chunk buffer, the tracker's goal window
    "tracker_other",  # the tracker call outside the three stages below (see STAGE_DOC)
    "observe",        # the tracker's observation (proprioception history, goals)
    "infer",          # the tracker network step and its action → joint targets
    "feedforward",    # inverse dynamics of the reference (ObsSpec.feedforward)
    "safety",         # supervisor: mode logic, clamps, the joint command
    "write",          # HAL write_command
    "replan",         # replan rule, state-history snapshot, request posted to the planner
    "receive",        # planner replies for the next tick → chunk buffer (lockstep: the wait)
    "prepare",        # the next tick's window and the tracker's reference-only work on it
    "telemetry",      # the run recorder's row
    "hooks",          # on_tick hooks: video frames, the reaching session
)
(HOUSEKEEPING, READ, MEASURE, REFERENCE, TRACKER_OTHER, OBSERVE, INFER, FEEDFORWARD, SAFETY,
 WRITE, REPLAN, RECEIVE, PREPARE, TELEMETRY, HOOKS) = range(len(STAGES))

_TOTAL, _TICK = len(STAGES), len(STAGES) + 1  # the columns after the stages

STAGE_DOC = {
    "receive": "after the write, planner replies into the chunk buffer for the next tick on; "
               "in lockstep this includes waiting for the reply whose modelled arrival tick "
               "is the next one (simulated time stands still "
               "meanwhile), so it measures the planner, not the loop",
    "tracker_other": "the tracker call outside observe / infer / feedforward: all of it for a "
                     "tracker that does not split its call (an RL policy, a fixture); with a "
                     "bundle's locomotion expert, the expert policy and the torque blend",
    "prepare": "after the command is written: the next tick's reference window and the "
               "tracker's work on the reference alone (its prepare: the feed-forward, the "
               "planned soles); the next tick uses them unless a plan arrives in between",
}


class Profiler(Protocol):
    """What the control loop calls on every tick (a :class:`TickProfiler` or the null one)."""

    enabled: bool

    def begin(self, tick: int) -> None: ...

    def lap(self, stage: int) -> None: ...

    def end(self, stage: int) -> None: ...


class NullProfiler:
    """The profiler of an unprofiled run: every call returns at once."""

    enabled = False

    def begin(self, tick: int) -> None:
        pass

    def lap(self, stage: int) -> None:
        pass

    def end(self, stage: int) -> None:
        pass


NULL_PROFILER = NullProfiler()


class TickProfiler:
    """Per-tick stage times in nanoseconds: ``stage_ns`` ``(n, len(STAGES))``, ``total_ns``
    ``(n,)`` and the absolute ``tick`` ``(n,)`` of each row (see the module docstring).

    Laps outside ``begin()`` … ``end()`` (a tracker warmed up before the first tick) are
    never reported."""

    enabled = True

    def __init__(self, capacity: int = 3000) -> None:
        capacity = max(1, int(capacity))
        self.n = 0
        # one row per tick: the stages, then the tick total and the tick's index
        self._rows = np.zeros((capacity, len(STAGES) + 2), dtype=np.int64)
        # the open tick's row as plain ints (an int add per lap, no numpy scalars), copied
        # into the array once, at end()
        self._cur = [0] * (len(STAGES) + 2)
        self._zeros = [0] * (len(STAGES) + 2)
        self._open = False
        self._t0_ns = 0
        self._last_ns = 0

    # ------------------------------------------------------------------ per tick

    def begin(self, tick: int) -> None:
        """Start the row of ``tick`` (call as soon as the clock hands it over). A tick that
        never ended (an exception inside it) is dropped."""
        self._cur[:] = self._zeros
        self._cur[_TICK] = tick
        self._open = True
        self._t0_ns = self._last_ns = time.perf_counter_ns()

    def lap(self, stage: int) -> None:
        """Close ``stage``: the time since the previous mark is added to it."""
        now = time.perf_counter_ns()
        self._cur[stage] += now - self._last_ns
        self._last_ns = now

    def end(self, stage: int) -> None:
        """Close ``stage`` and the tick."""
        self.lap(stage)
        if not self._open:
            return
        self._open = False
        if self.n == len(self._rows):
            self._rows = np.concatenate([self._rows, np.zeros_like(self._rows)])
        self._cur[_TOTAL] = self._last_ns - self._t0_ns
        self._rows[self.n] = self._cur
        self.n += 1

    # the tracker's marks (rbfm_sdk.interfaces.TrackerLaps)
    def lap_other(self) -> None:
        self.lap(TRACKER_OTHER)

    def lap_observe(self) -> None:
        self.lap(OBSERVE)

    def lap_infer(self) -> None:
        self.lap(INFER)

    def lap_feedforward(self) -> None:
        self.lap(FEEDFORWARD)

    # ------------------------------------------------------------------ results

    def arrays(self) -> dict[str, np.ndarray]:
        """The rows recorded (views): ``tick``, ``stage_ns``, ``total_ns``, ``stages``."""
        rows = self._rows[: self.n]
        return {"tick": rows[:, _TICK], "stage_ns": rows[:, : len(STAGES)],
                "total_ns": rows[:, _TOTAL], "stages": np.array(STAGES)}

    def summary(self, period_s: float) -> dict[str, Any]:
        """p50 / p99 / max in ms of every stage over the ticks it ran in (``ticks``), of
        the tick total over all ticks, and the share of the period ``period_s`` each p99
        takes (``p99_period_pct``)."""
        a = self.arrays()
        period_ms = 1e3 * period_s
        stages = {}
        for j, name in enumerate(STAGES):
            col = a["stage_ns"][:, j]
            stages[name] = _stats_ms(col[col > 0], period_ms)
        return {"clock": "time.perf_counter_ns", "period_ms": period_ms, "ticks": self.n,
                "stages_ms": stages, "tick_ms": _stats_ms(a["total_ns"], period_ms),
                "notes": dict(STAGE_DOC)}


def _stats_ms(ns: np.ndarray, period_ms: float) -> dict[str, Any]:
    if ns.size == 0:
        return {"p50": None, "p99": None, "max": None, "ticks": 0, "p99_period_pct": None}
    p50, p99, top = (float(v) * 1e-6 for v in np.percentile(ns, (50, 99, 100)))
    return {"p50": round(p50, 4), "p99": round(p99, 4), "max": round(top, 4),
            "ticks": int(ns.size), "p99_period_pct": round(100.0 * p99 / period_ms, 2)}


def attach_tracker(tracker: object, laps: Any) -> bool:
    """Hand ``laps`` (a :class:`~rbfm_sdk.interfaces.TrackerLaps`, or ``None`` to detach)
    to ``tracker`` through its ``set_laps`` (a composite such as the gait blend forwards it
    to the tracker whose call it splits). True if the tracker marks its own stages
    (declares :class:`~rbfm_sdk.interfaces.StageLapping`)."""
    if not isinstance(tracker, StageLapping):
        return False
    tracker.set_laps(laps)
    return True


# ---------------------------------------------------------------------- start-up


class StartupTimer:
    """Seconds of each start-up stage, in order: ``mark(stage)`` closes ``stage`` at the
    time since the previous mark (:func:`time.perf_counter`). ``origin_s``: seconds that
    had already passed at construction, reported as the ``process`` stage (see
    :meth:`from_process_start`)."""

    def __init__(self, origin_s: float | None = None) -> None:
        self.stages_s: dict[str, float] = {}
        if origin_s is not None:
            self.stages_s["process"] = origin_s
        self._last_s = time.perf_counter()

    @classmethod
    def from_process_start(cls) -> StartupTimer:
        """A timer whose first stage, ``process``, is the time from this process's start
        to now (interpreter, imports, argument parsing), where the OS tells it."""
        return cls(process_age_s())

    def mark(self, stage: str) -> None:
        now = time.perf_counter()
        self.stages_s[stage] = self.stages_s.get(stage, 0.0) + now - self._last_s
        self._last_s = now

    def summary(self) -> dict[str, float]:
        """The stages in ms-rounded seconds, and their ``total``."""
        out = {k: round(v, 3) for k, v in self.stages_s.items()}
        out["total"] = round(sum(self.stages_s.values()), 3)
        return out


def process_age_s() -> float | None:
    """Seconds since this process started (Linux: ``/proc/self/stat`` start time against
    ``CLOCK_BOOTTIME``, resolution one clock tick, 10 ms); ``None`` elsewhere."""
    try:
        with open("/proc/self/stat") as f:
            stat = f.read()
        start_ticks = int(stat.rsplit(")", 1)[1].split()[19])  # field 22, after comm
        hz = os.sysconf("SC_CLK_TCK")
        return max(0.0, time.clock_gettime(time.CLOCK_BOOTTIME) - start_ticks / hz)
    except (OSError, ValueError, IndexError, AttributeError):
        return None
