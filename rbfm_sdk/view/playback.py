"""The page fed from a recording (:class:`Playback`): play / pause, a time slider and a speed
choice. The recording holds no chunks, so the ghost is the reference the run went on to
follow at the ghost's ticks (the blended plan as executed); the target is the reaching
run's scripted target path, else the command's target."""

from __future__ import annotations

import threading
import time
from typing import Any

import numpy as np

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import FRAME_DIM
from rbfm_sdk.view.page import GHOST_AHEAD, SCENE_HZ, WINDOW_S, ViewPage


class Playback:
    """A recording (:func:`~rbfm_sdk.runtime.recording.read_recording`, whole or cut short)
    in ``page``, with play / pause, a time slider and a speed choice. :meth:`show` draws
    the tick at a run time; a thread plays it at the chosen speed."""

    def __init__(self, page: ViewPage, recording: Any) -> None:
        from rbfm_sdk.localization.targets import parse_target_spec

        self.page = page
        ticks = recording.ticks
        if not ticks:
            raise ConfigError("the recording holds no ticks (cut short before the first one)")
        run = recording.metadata.get("run", {})
        self.dt_s = float(run.get("dt_s", 0.02))
        nan = np.full(FRAME_DIM, np.nan)
        self.tick = np.array([t["tick"] for t in ticks], dtype=np.int64)
        self.measured = np.array([_finite_row(t["measured"], nan) for t in ticks])
        self.reference = np.array([_finite_row(t.get("reference"), nan) for t in ticks])
        self.lateness_s = np.array([t.get("lateness_s") or 0.0 for t in ticks])
        self.compute_s = np.array([t.get("compute_s") or 0.0 for t in ticks])
        self.mode = [t.get("mode_name", str(t.get("mode"))) for t in ticks]
        self.t_s = (self.tick - self.tick[0]) * self.dt_s
        reps = [e for e in recording.events if e.get("kind") == "replan"
                and not e.get("discarded")]
        self.replan_t_s = np.array([(e["tick"] - self.tick[0]) * self.dt_s for e in reps])
        self.replan_latency_s = np.array([e["latency_s"] for e in reps])
        self.commands = [(int(e["tick"]), e.get("text"), e.get("target"))
                         for e in recording.events if e.get("kind") == "command"]
        config = run.get("config") or {}
        self.text = config.get("text")
        spec = (config.get("reaching") or {}).get("target")
        self.target_path = parse_target_spec(spec) if spec else None
        self.state = "complete" if recording.complete else \
            f"cut short ({recording.truncated or 'no summary'})"
        self.index = 0
        self.t_play_s = 0.0  # the playing time (continuous; the drawn tick is at or before)
        self.playing = False
        self._speed = 1.0
        self._stop = threading.Event()
        self._setting = False
        self._lock = threading.Lock()  # show() from the play thread and the slider's callback
        gui = page.server.gui
        duration = float(self.t_s[-1])
        self.play_button = gui.add_button("play / pause")
        self.play_button.on_click(lambda _: self.toggle())
        self.slider = gui.add_slider("run time [s]", min=0.0, max=max(duration, self.dt_s),
                                     step=self.dt_s, initial_value=0.0)
        self.slider.on_update(lambda _: self._seeked())
        self.speed = gui.add_dropdown("speed", ("0.25", "0.5", "1", "2", "4"),
                                      initial_value="1")
        self.speed.on_update(lambda _: self._set_speed())
        self._thread = threading.Thread(target=self._main, name="rbfm-view-playback",
                                        daemon=True)

    def start(self, *, play: bool = True) -> Playback:
        self.show(0.0)
        self.playing = play
        self._thread.start()
        return self

    def toggle(self) -> None:
        if not self.playing and self.index >= len(self.tick) - 1:
            self.index, self.t_play_s = 0, 0.0  # at the end: play from the start
        self.playing = not self.playing

    def _set_speed(self) -> None:
        self._speed = float(self.speed.value)

    def _seeked(self) -> None:
        if not self._setting:
            self.show(float(self.slider.value), move_slider=False)

    def show(self, t_s: float, *, move_slider: bool = True) -> None:
        """Draw the recorded tick at run time ``t_s`` (the last one at or before it)."""
        with self._lock:
            self._show(t_s, move_slider)

    def _show(self, t_s: float, move_slider: bool) -> None:
        i = int(np.clip(np.searchsorted(self.t_s, t_s + 1e-9) - 1, 0, len(self.t_s) - 1))
        self.index, self.t_play_s = i, max(0.0, float(t_s))
        k = int(self.tick[i])
        ahead = np.searchsorted(self.tick, [k + a for a in GHOST_AHEAD])
        ghost = self.reference[ahead[ahead < len(self.tick)]]
        self.page.draw(self.measured[i], ghost if len(ghost) else None, self._target(i))
        lo = max(0, i + 1 - int(WINDOW_S / self.dt_s) - 1)
        seen = self.replan_t_s <= self.t_s[i]
        self.page.plot(self.t_s[lo: i + 1], self.lateness_s[lo: i + 1],
                       self.compute_s[lo: i + 1], self.replan_t_s[seen],
                       self.replan_latency_s[seen])
        text = self.text
        for tick, cmd_text, _ in self.commands:
            if tick <= k:
                text = cmd_text
        self.page.status.content = (
            f"**recording** ({self.state}) · tick {k} · {self.t_s[i]:.2f} of "
            f"{self.t_s[-1]:.2f} s · **{self.mode[i]}** · text {text!r}  \n"
            f"lateness {1e3 * self.lateness_s[i]:.2f} ms · compute "
            f"{1e3 * self.compute_s[i]:.2f} ms · replans {int(seen.sum())}")
        if move_slider:
            self._setting = True
            try:
                self.slider.value = float(round(self.t_s[i] / self.dt_s) * self.dt_s)
            finally:
                self._setting = False

    def _target(self, i: int) -> np.ndarray | None:
        if self.target_path is not None:
            return np.asarray(self.target_path.position_at(float(self.t_s[i])))
        target = None
        for tick, _, t in self.commands:
            if tick <= self.tick[i]:
                target = t
        return None if target is None else np.asarray(target, dtype=np.float64)

    def _main(self) -> None:
        period = 1.0 / SCENE_HZ
        last = time.monotonic()
        while not self._stop.wait(period):
            now = time.monotonic()
            if self.playing:
                t = self.t_play_s + (now - last) * self._speed
                if t >= self.t_s[-1]:
                    t, self.playing = float(self.t_s[-1]), False
                self.show(t)
            last = now

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)


def _finite_row(values: Any, nan: np.ndarray) -> np.ndarray:
    if values is None:
        return nan
    return np.array([np.nan if v is None else v for v in values], dtype=np.float64)
