"""The browser page (:class:`ViewPage`): the measured robot, the plan's ghost, the target, a
status readout and the timing plots, served on 127.0.0.1 by viser; fed live
(:mod:`rbfm_sdk.view.live`) or from a recording (:mod:`rbfm_sdk.view.playback`)."""

from __future__ import annotations

import logging
import socket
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
