"""The page (:class:`ViewPage`), fed live from a running loop (:class:`LiveView`) or from a
recording (:class:`Playback`).

Live, the view is a listener of the run's :class:`~rbfm_sdk.runtime.telemetry.RunRecorder`:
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

The ghost is the newest plan: live, the newest prediction the loop's chunk buffer stores for
``GHOST_AHEAD`` ticks ahead (read-only copies from the view's thread; an insert that runs
meanwhile shows at the next frame). The recording holds no chunks, so in playback the ghost
is the reference the run went on to follow at those ticks (the blended plan as executed).
The target: a reaching run's true target (live) or its scripted target path (playback),
else the command's target.
"""

from __future__ import annotations

import collections
import logging
import socket
import threading
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import FRAME_DIM
from rbfm_sdk.view.scene import GHOST_COLOR, RobotDrawing, RobotGeometry

DEFAULT_PORT = 8080
SCENE_HZ = 20.0  # robot poses sent to the browser, at most
PLOT_HZ = 4.0  # plots and the status readout
WINDOW_S = 10.0  # the plots' time window
GHOST_AHEAD = (10, 20, 30, 40)  # ticks ahead of the newest tick drawn as the ghost
_AFTER_TICK_S = 1e-3  # as the MCAP writer: a tick's telemetry and hooks after its compute
_BEFORE_TICK_S = 3e-3  # leave the interpreter lock free this long before the next deadline
INSTALL_HINT = 'pip install "rbfm-sdk[view]"'


def require_viser() -> Any:
    """The viser module, or a :class:`ConfigError` saying how to install it."""
    try:
        import viser
    except ImportError:
        raise ConfigError(f"the browser view needs viser, which is not installed: "
                          f"{INSTALL_HINT}") from None
    return viser


def check_port(port: int, option: str = "--view") -> None:
    """``port`` is valid (0: any free port) and free on 127.0.0.1, else a
    :class:`ConfigError` naming it (viser itself would quietly take the next free port)."""
    if not isinstance(port, int) or not 0 <= port <= 65535:
        raise ConfigError(f"{option} {port}: not a port (1-65535; 0 picks a free one)")
    if port == 0:
        return
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server binds it
    try:
        s.bind(("127.0.0.1", port))
    except OSError as exc:
        raise ConfigError(f"{option} {port}: port {port} on 127.0.0.1 is not free "
                          f"({exc.strerror}); give another with {option} PORT") from None
    finally:
        s.close()


@dataclass
class ViewStats:
    """What the view did (live: also what it left out)."""

    ticks_seen: int = 0  # rows the view read (its plots)
    frames_drawn: int = 0  # robot poses sent to the browser
    frames_dropped: int = 0  # frame slots missed while drawing the frame before
    chunks_drawn: int = 0  # ghost updates with a plan
    events_seen: int = 0
    events_dropped: int = 0  # events not queued for the view (its queue was full)


class ViewPage:
    """The browser page on ``127.0.0.1:port`` (0: any free port): the measured robot, the
    plan's ghost, the target, a status readout and the timing plots. ``title``: the panel's
    label."""

    def __init__(self, robot: RobotConfig, port: int = DEFAULT_PORT, *,
                 title: str = "rbfm-sdk", option: str = "--view") -> None:
        viser = require_viser()
        check_port(port, option)
        logging.getLogger("websockets").setLevel(logging.WARNING)  # a line per connection
        self.robot = robot
        self.geometry = RobotGeometry(robot)
        self.server = viser.ViserServer(host="127.0.0.1", port=port, label=title,
                                        verbose=False)
        if port and self.server.get_port() != port:  # taken between the check and the bind
            self.server.stop()
            raise ConfigError(f"{option} {port}: port {port} on 127.0.0.1 is not free; "
                              f"give another with {option} PORT")
        self.port = int(self.server.get_port())
        s = self.server
        s.scene.set_up_direction("+z")
        s.initial_camera.position = (2.4, -2.4, 1.5)
        s.initial_camera.look_at = (0.0, 0.0, 0.6)
        s.scene.add_grid("/ground", width=20.0, height=20.0, cell_size=0.5, section_size=1.0,
                          shadow_opacity=0.0)
        self.measured = RobotDrawing(s.scene, "/robot", self.geometry,
                                     frame=self._standing())
        self.ghost = RobotDrawing(s.scene, "/plan", self.geometry, copies=len(GHOST_AHEAD),
                                  color=GHOST_COLOR, opacity=0.3)
        self.target = s.scene.add_icosphere("/target", radius=0.05, color=(230, 40, 40),
                                            visible=False)
        self.status = s.gui.add_markdown("waiting for the first tick")
        self.follow = s.gui.add_checkbox("keep the robot in view", initial_value=True)
        self.offset: np.ndarray = np.zeros(2)  # the world's xy drawn at the origin (m)
        empty = np.zeros(0)
        self.timing_plot = s.gui.add_uplot(
            (empty, empty, empty),
            ({"label": "run time [s]"},
             {"label": "lateness [ms]", "stroke": "#d62728", "width": 1},
             {"label": "tick compute [ms]", "stroke": "#1f77b4", "width": 1}),
            title="tick timing", aspect=1.6, scales={"x": {"time": False}})
        self.planner_plot = s.gui.add_uplot(
            (empty, empty),
            ({"label": "run time [s]"},
             {"label": "planner latency [ms]", "stroke": "#2ca02c", "width": 1,
              "points": {"show": True, "size": 4}}),
            title="planner latency", aspect=1.6, scales={"x": {"time": False}})

    @property
    def url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def _standing(self) -> np.ndarray:
        f = np.zeros(FRAME_DIM)
        f[:3] = self.robot.initial_root_pos_m
        f[3:7] = self.robot.initial_root_quat_wxyz
        f[7:] = self.robot.default_q
        return f

    def draw(self, measured: np.ndarray, ghost: np.ndarray | None,
             target: np.ndarray | None) -> None:
        """One frame: the robot at ``measured`` (36,), the ghost at ``ghost`` (n, 36) or
        hidden, the target (3,) or hidden. Non-finite frames are not drawn. With "keep the
        robot in view" on, everything is drawn shifted by the pelvis' xy rounded to whole
        metres: the robot stays near the origin, where the cameras look, and the grid (1 m
        sections) looks the same after every shift, so the walk still reads on it."""
        ok = bool(np.isfinite(measured).all())
        if ok and self.follow.value:
            self.offset = np.round(np.asarray(measured[:2], dtype=np.float64))
        elif not self.follow.value:
            self.offset = np.zeros(2)
        with self.server.atomic():
            if ok:
                self.measured.show(self._shifted(measured[None]))
            if ghost is not None:
                ghost = self._shifted(ghost[np.isfinite(ghost).all(axis=1)])
            self.ghost.show(ghost)
            if target is not None and np.isfinite(target).all():
                p = np.asarray(target, dtype=np.float64).copy()
                p[:2] -= self.offset
                self.target.position = tuple(float(v) for v in p)
                self.target.visible = True
            elif self.target.visible:
                self.target.visible = False

    def _shifted(self, frames: np.ndarray) -> np.ndarray:
        out = np.array(frames, dtype=np.float64)
        out[:, :2] -= self.offset
        return out

    def plot(self, t_s: np.ndarray, lateness_s: np.ndarray, compute_s: np.ndarray,
             replan_t_s: np.ndarray, replan_latency_s: np.ndarray) -> None:
        """The timing plots over the last ``WINDOW_S`` of the given series (s, shown ms)."""
        if len(t_s):
            keep = t_s >= t_s[-1] - WINDOW_S
            self.timing_plot.data = (t_s[keep], 1e3 * lateness_s[keep], 1e3 * compute_s[keep])
            r = replan_t_s >= t_s[-1] - WINDOW_S
            self.planner_plot.data = (replan_t_s[r], 1e3 * replan_latency_s[r])

    def close(self) -> None:
        self.server.stop()


def _mode_names() -> dict[int, str]:
    from rbfm_sdk.runtime.safety import Mode

    return {int(m): m.name for m in Mode}


# ---------------------------------------------------------------------- live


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


# ---------------------------------------------------------------------- playback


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
