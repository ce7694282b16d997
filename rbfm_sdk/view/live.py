"""The page fed live from a running loop (:class:`LiveView`).

The view is a listener of the run's :class:`~rbfm_sdk.runtime.telemetry.RunRecorder`:
on the tick path it costs one integer store per tick (the newest row, a latest-value slot)
and one bounded deque append per event (dropped and counted when full); it never calls
viser there. Its own thread reads the rows the recorder has finished (written once, never
changed, as the MCAP writer reads them), poses the robot at ≤ ``SCENE_HZ`` and redraws the
plots at ``PLOT_HZ``. In real time it works in the loop's idle time, judged as the MCAP
writer judges it (from the newest row's start and compute time: after the tick's work,
not within 3 ms of the next deadline), so that the interpreter lock is free when a tick
runs. A frame it could not draw in time (its slot passed while it was still drawing the
one before) is dropped, never queued: ``ViewStats.frames_dropped``. The scene always shows
the newest tick; the plots get every tick.

The ghost is the newest plan: the newest prediction the loop's chunk buffer stores for
``GHOST_AHEAD`` ticks ahead (read-only copies from the view's thread; an insert that runs
meanwhile shows at the next frame). The target: a reaching run's true target, else the
command's target.
"""

from __future__ import annotations

import collections
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from rbfm_sdk.view.page import GHOST_AHEAD, PLOT_HZ, SCENE_HZ, WINDOW_S, ViewPage

_AFTER_TICK_S = 1e-3  # as the MCAP writer: a tick's telemetry and hooks after its compute
_BEFORE_TICK_S = 3e-3  # leave the interpreter lock free this long before the next deadline


@dataclass
class ViewStats:
    """What the view did (live: also what it left out)."""

    ticks_seen: int = 0  # rows the view read (its plots)
    frames_drawn: int = 0  # robot poses sent to the browser
    frames_dropped: int = 0  # frame slots missed while drawing the frame before
    chunks_drawn: int = 0  # ghost updates with a plan
    events_seen: int = 0
    events_dropped: int = 0  # events not queued for the view (its queue was full)


def _mode_names() -> dict[int, str]:
    from rbfm_sdk.runtime.safety import Mode

    return {int(m): m.name for m in Mode}


class LiveView:
    """Feeds ``page`` from a running :class:`~rbfm_sdk.runtime.runner.Runtime` (see the
    module docstring). :meth:`attach` after the runtime is open and before ``run()``;
    :meth:`close` after it."""

    def __init__(self, page: ViewPage, *, scene_hz: float = SCENE_HZ,
                 plot_hz: float = PLOT_HZ, queue_size: int = 1024) -> None:
        self.page = page
        self.stats = ViewStats()
        self.scene_period_s = 1.0 / scene_hz
        self.plot_period_s = 1.0 / plot_hz
        self._latest = -1  # the newest complete row (written by the loop's thread)
        self._events: collections.deque[dict[str, Any]] = collections.deque()
        self._queue_size = queue_size
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._rt: Any = None
        self._modes = _mode_names()
        self._replans: list[tuple[int, float]] = []  # (tick, latency_s)
        self._state = "-"
        self._text: str | None = None
        self._target: np.ndarray | None = None

    # ------------------------------------------------------------------ loop side

    def tick(self, row: int) -> None:
        """Row ``row`` of the recorder's arrays is complete (the tick path: one store)."""
        self._latest = row

    def event(self, event: dict[str, Any]) -> None:
        """An event (any thread): queued for the view's thread, or dropped when full."""
        if len(self._events) < self._queue_size:
            self._events.append(event)
        else:
            self.stats.events_dropped += 1

    # ------------------------------------------------------------------ view thread

    def attach(self, rt: Any) -> None:
        """Listen to ``rt``'s recorder and start drawing."""
        self._rt = rt
        self._dt = float(rt.robot.control_dt_s)
        self._realtime = not rt.config.lockstep
        self._text = rt.config.text
        rt.recorder.listeners.append(self)
        self._thread = threading.Thread(target=self._main, name="rbfm-view", daemon=True)
        self._thread.start()

    def _main(self) -> None:
        next_frame = next_plot = time.monotonic()
        drawn = plotted = -1
        while not self._stop.is_set():
            now = time.monotonic()
            if drawn > plotted and now >= next_plot:  # every tick up to the one drawn
                if self._realtime and not self._in_idle_time(self._latest):
                    continue
                self._plot(self._rt.recorder.arrays(), drawn)
                self.stats.ticks_seen += drawn - plotted
                plotted = drawn
                next_plot = time.monotonic() + self.plot_period_s
                continue
            if now < next_frame:
                self._stop.wait(min(next_frame, next_plot) - now if drawn > plotted
                                else next_frame - now)
                continue
            i = self._latest
            if i <= drawn:
                self._stop.wait(self._dt / 2)
                continue
            if self._realtime and not self._in_idle_time(i):
                continue
            self._drain_events()
            a = self._rt.recorder.arrays()
            if len(a["tick"]) <= i:  # grown meanwhile: the new arrays, next time
                continue
            self.page.draw(a["measured"][i], self._ghost(int(a["tick"][i])), self._target_now())
            self.stats.frames_drawn += 1
            drawn = i
            now = time.monotonic()
            next_frame += self.scene_period_s
            if now > next_frame:  # the slots passed while drawing: dropped, not caught up
                missed = int((now - next_frame) / self.scene_period_s) + 1
                self.stats.frames_dropped += missed
                next_frame += missed * self.scene_period_s

    def _in_idle_time(self, i: int) -> bool:
        """Real time: wait until the loop is idle after row ``i``'s tick (its work done);
        False when that time has passed (the next tick is near), after sleeping until the
        next tick's work is likely done (so that the view never polls while a tick runs)."""
        a = self._rt.recorder.arrays()
        if len(a["tick"]) <= i:
            return False
        start = float(a["t_wall_s"][i])
        busy_until = start + float(a["compute_s"][i]) + _AFTER_TICK_S
        deadline = start + self._dt - _BEFORE_TICK_S
        now = time.monotonic()
        if now < busy_until:
            self._stop.wait(busy_until - now)
            now = time.monotonic()
        if now < deadline or now > start + 2.0 * self._dt:  # (no row since: not ticking)
            return True
        self._stop.wait(max(5e-4, busy_until + self._dt - now))
        return False

    def _drain_events(self) -> None:
        q = self._events
        while q:
            e = q.popleft()
            self.stats.events_seen += 1
            kind = e.get("kind")
            if kind == "replan" and not e.get("discarded"):
                self._replans.append((int(e["tick"]), float(e["latency_s"])))
            elif kind == "state":
                self._state = str(e.get("to"))
            elif kind == "command":
                self._text = e.get("text")
                t = e.get("target")
                self._target = None if t is None else np.asarray(t, dtype=np.float64)

    def _ghost(self, tick: int) -> np.ndarray | None:
        buffer = getattr(self._rt.loop, "buffer", None)
        if buffer is None:
            return None
        frames = []
        for ahead in GHOST_AHEAD:
            p = buffer.predictions(tick + ahead)
            if not len(p):
                break
            frames.append(p[-1])
        if not frames:
            return None
        self.stats.chunks_drawn += 1
        return np.asarray(frames)

    def _target_now(self) -> np.ndarray | None:
        reach = self._rt.reach
        if reach is not None:
            markers = reach.markers()
            return np.asarray(markers[0]) if markers else None
        return self._target

    def _plot(self, a: dict[str, np.ndarray], i: int) -> None:
        ticks = a["tick"][: i + 1]
        k0 = int(ticks[0])
        lo = max(0, i + 1 - int(WINDOW_S / self._dt) - 1)
        t = (ticks[lo:] - k0) * self._dt
        reps = np.asarray(self._replans, dtype=np.float64).reshape(-1, 2)
        self.page.plot(t, a["lateness_s"][lo: i + 1], a["compute_s"][lo: i + 1],
                       (reps[:, 0] - k0) * self._dt, reps[:, 1])
        mode = self._modes.get(int(a["mode"][i]), str(a["mode"][i]))
        s = self.stats
        self.page.status.content = (
            f"**live** · tick {int(ticks[-1])} · {(ticks[-1] - k0) * self._dt:.1f} s · "
            f"**{mode}** · text {self._text!r}  \n"
            f"lateness {1e3 * a['lateness_s'][i]:.2f} ms · compute "
            f"{1e3 * a['compute_s'][i]:.2f} ms · replans {len(self._replans)}  \n"
            f"view: {s.frames_drawn} frames drawn, {s.frames_dropped} dropped, "
            f"{s.events_dropped} events dropped")

    def close(self) -> ViewStats:
        """Stop drawing and stop listening (the page stays up until :meth:`ViewPage.close`)."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        if self._rt is not None and self in self._rt.recorder.listeners:
            self._rt.recorder.listeners.remove(self)
        return self.stats

    def summary(self) -> dict[str, Any]:
        return asdict(self.stats)
