"""Tick clocks behind one interface: a wall clock with absolute deadlines and a step clock
in lockstep with a simulated backend.

Tick ``k`` is the 20 ms control period that starts at deadline ``t0 + k·dt`` (appendix
"Additional Details": the controller runs at 50 Hz). Ticks are keyed absolutely: when the
wall clock skips ticks after an overrun, the tick index jumps, so every consumer (chunk
buffer, telemetry) stays aligned with time.

The control loop calls ``start()`` once, then per tick ``wait()`` (blocks until the next
tick is due and returns its index). Statistics are plain counters, readable at any time.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Protocol

from rbfm_sdk.hal.base import RobotBackend

#: the SCHED_FIFO priority of the loop's thread in real time, where the OS permits it
#: (``RunConfig.rt_priority``; ros2_control's default too): the loop's ticks then preempt
#: whatever else runs on its CPU. Measured, ``benchmarks/bench_realtime.py --beside both
#: --sched both``: see docs/realtime.md ("Real-time scheduling").
DEFAULT_RT_PRIORITY = 50


class Clock(Protocol):
    """What the control loop needs from a clock."""

    dt_s: float
    tick: int  # index of the current tick (-1 before the first wait())
    lateness_s: float  # how late the current tick started (0 in lockstep)
    misses: int  # deadlines missed (work of a tick overran the next deadline)
    skipped_ticks: int  # ticks never run because their deadline had passed

    def start(self) -> None: ...

    def wait(self) -> int:
        """Block until the next tick is due; return its (absolute) index."""
        ...

    def now_s(self) -> float:
        """Seconds since ``start()`` in this clock's time base."""
        ...


class WallClock:
    """Absolute-deadline scheduler on ``time.monotonic`` (no drift: deadlines are
    ``t0 + k·dt_s``, never "previous wake + dt").

    ``wait()`` sleeps until ``spin_s`` before the deadline, then spins to it. When the work
    of tick ``k`` overruns deadline ``k+1``, that is one miss; the clock does not run the
    late ticks back to back to catch up, it skips to the next deadline still in the future
    and counts the ticks it skipped.

    ``on_tick(elapsed_s)`` (optional) is called in every wait after the first, before
    sleeping, with the time from the previous tick to the next one (``dt_s``, or more after
    skipped ticks); a simulated backend paced in real time passes its ``advance`` here so
    simulated time keeps up with the wall clock.
    """

    def __init__(
        self,
        dt_s: float = 0.02,
        *,
        spin_s: float = 0.0015,
        on_tick: Callable[[float], None] | None = None,
        monotonic: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        if not dt_s > 0:
            raise ValueError(f"WallClock.dt_s = {dt_s}: must be > 0")
        if not 0 <= spin_s < dt_s:
            raise ValueError(f"WallClock.spin_s = {spin_s}: must be in [0, dt_s = {dt_s})")
        self.dt_s = dt_s
        self.spin_s = spin_s
        self._on_tick = on_tick
        self._monotonic = monotonic
        self._sleep = sleep
        self.t0_s = 0.0
        self.tick = -1
        self.lateness_s = 0.0
        self.misses = 0
        self.skipped_ticks = 0
        self.max_lateness_s = 0.0

    def start(self) -> None:
        self.t0_s = self._monotonic()
        self.tick = -1

    def now_s(self) -> float:
        return self._monotonic() - self.t0_s

    def deadline_s(self, k: int) -> float:
        """Absolute (monotonic) start time of tick ``k``."""
        return self.t0_s + k * self.dt_s

    def wait(self) -> int:
        k = self.tick + 1
        now = self._monotonic()
        if now > self.deadline_s(k) and self.tick >= 0:
            # overran: deadline k is gone; skip to the next one still in the future
            self.misses += 1
            k_next = int((now - self.t0_s) // self.dt_s) + 1
            self.skipped_ticks += k_next - k
            k = k_next
        if self._on_tick is not None and self.tick >= 0:
            self._on_tick((k - self.tick) * self.dt_s)
        self._sleep_until(self.deadline_s(k))
        self.tick = k
        self.lateness_s = max(0.0, self._monotonic() - self.deadline_s(k))
        if self.lateness_s > self.max_lateness_s:
            self.max_lateness_s = self.lateness_s
        return k

    def _sleep_until(self, deadline: float) -> None:
        remaining = deadline - self._monotonic()
        if remaining > self.spin_s:
            self._sleep(remaining - self.spin_s)
        while self._monotonic() < deadline:
            pass


class StepClock:
    """Lockstep clock: each ``wait()`` after the first advances ``backend`` by ``dt_s`` of
    simulated time and returns the next consecutive tick. Never late, never skips."""

    def __init__(self, backend: RobotBackend, dt_s: float = 0.02) -> None:
        if not dt_s > 0:
            raise ValueError(f"StepClock.dt_s = {dt_s}: must be > 0")
        self.backend = backend
        self.dt_s = dt_s
        self.tick = -1
        self.lateness_s = 0.0
        self.misses = 0
        self.skipped_ticks = 0
        self._t0_s = 0.0

    def start(self) -> None:
        self.tick = -1
        self._t0_s = self.backend.clock_s()

    def now_s(self) -> float:
        return self.backend.clock_s() - self._t0_s

    def wait(self) -> int:
        if self.tick >= 0:
            self.backend.advance(self.dt_s)
        self.tick += 1
        return self.tick
