"""Real-time pacing for the emulator: a thread that runs one physics step per ``dt_s`` of wall
clock (absolute schedule ``t0 + k·dt_s``, so there is no drift) and measures itself."""

from __future__ import annotations

import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

RESYNC_S = 0.05  # further behind than this: stop catching up, move the schedule instead


@dataclass(frozen=True, kw_only=True)
class RealtimeStats:
    """``factor`` = simulated / wall seconds; lateness of each physics step's start against
    its wall-clock schedule (s), over the last 65536 steps."""

    wall_s: float
    sim_s: float
    factor: float
    steps: int
    late_p50_s: float
    late_p99_s: float
    late_max_s: float
    resyncs: int  # times the thread fell > RESYNC_S behind and moved its schedule


class RealtimePacer:
    """Calls ``step()`` (one physics step, which takes its own lock) every ``dt_s``."""

    def __init__(self, step: Callable[[], None], dt_s: float, name: str = "mujoco-realtime"):
        self._step = step
        self.dt_s = dt_s
        self.error: BaseException | None = None
        self._late = np.zeros(1 << 16)
        self._steps = 0
        self._resyncs = 0
        self._start = 0.0
        self._wall = 0.0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name=name, daemon=True)

    def start(self) -> None:
        self._start = time.monotonic()
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def _loop(self) -> None:
        t0, k = self._start, 0
        try:
            while not self._stop.is_set():
                due = t0 + (k + 1) * self.dt_s
                now = time.monotonic()
                if now < due:
                    time.sleep(due - now)
                    now = time.monotonic()
                late = now - due
                self._late[k % len(self._late)] = late
                if late > RESYNC_S:
                    t0 += late
                    self._resyncs += 1
                self._step()
                k += 1
                self._steps = k
                self._wall = time.monotonic() - self._start
        except BaseException as exc:  # surfaced by the backend's next read/write
            self.error = exc

    def stats(self) -> RealtimeStats:
        steps, wall = self._steps, self._wall
        late = self._late[:min(steps, len(self._late))]
        p50, p99 = np.percentile(late, [50, 99]) if steps else (0.0, 0.0)
        sim = steps * self.dt_s
        return RealtimeStats(wall_s=wall, sim_s=sim, factor=sim / wall if wall > 0 else 0.0,
                             steps=steps, late_p50_s=float(p50), late_p99_s=float(p99),
                             late_max_s=float(late.max()) if steps else 0.0,
                             resyncs=self._resyncs)
