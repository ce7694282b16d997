"""Moving-target reaching in the runtime (paper §3.2 "Zero-Shot Dynamic Target Reaching via
Ego-Centric Reset"; appendix "Global Localization").

:class:`ReachingConfig` (``RunConfig.reaching``) names a scripted target — a spec for
:func:`~rbfm_sdk.localization.targets.parse_target_spec`, a path in the robot world (origin
at the initial footprint, x along the initial heading) over the seconds since the run
started — and where the pelvis pose and the target come from (``localization``):

* ``off`` — the HAL's own root pose (the emulator's ground truth) and the scripted target
  itself, moved into the HAL's world;
* ``emulated`` — emulated trackers stream the HAL's ground-truth pelvis and the scripted
  target with the impairments of the localisation YAML (noise, latency, jitter, random
  dropouts, outliers) plus the scheduled ``dropouts``; in lockstep in-process
  (:class:`~rbfm_sdk.localization.service.EmulatedSource`, deterministic), in real time
  through an :class:`~rbfm_sdk.localization.servers.EmulatorServer` on loopback TCP;
* ``tcp:HOST:PORT`` — a real pose stream (real time; the token from the YAML's
  ``token_env``); the target is then the hand tracker's (a scripted target, if given, is
  only what the run is scored against);
* ``auto`` — ``emulated`` for a moving target, ``off`` for a static one or none.

With localisation on, the control loop's root pose is the filtered pelvis
(``ControlLoop(root_source=...)``, never the ground truth) and every planner request takes
the filtered hand position of that moment (``target_source``); the ego-centric reset
(:func:`~rbfm_sdk.runtime.egocentric.plan_world`) moves it into the heading frame of that
replan, so a moving target is a sequence of static ones. While the stream is lost the target
is ``None``: requests go out text-only and the ensembled chunks carry the motion on.
:class:`ReachSession` also scores the run (:mod:`rbfm_sdk.runtime.reach_score`).
"""

from __future__ import annotations

import dataclasses
import threading
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from rbfm_sdk import config_checks as check
from rbfm_sdk import math3d
from rbfm_sdk.config import RobotConfig
from rbfm_sdk.errors import ConfigError, RbfmError
from rbfm_sdk.hal.base import RobotBackend
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.localization.config import DEFAULT_LOCALIZATION, load_localization_config
from rbfm_sdk.localization.emulator import Dropout, TrackerRig
from rbfm_sdk.localization.servers import EmulatorServer, ServerConfig
from rbfm_sdk.localization.service import EmulatedSource, Localization
from rbfm_sdk.localization.so3 import Transform
from rbfm_sdk.localization.targets import ReachCriteria, Static, Target, parse_target_spec
from rbfm_sdk.runtime.reach_score import HandPoints, score_reaching

LOCALIZATION_MODES = "auto, off, emulated, tcp:HOST:PORT"
# The emulated tracker world relative to the robot world: any rigid transform (not the
# identity, so that the world calibration has work to do).
EMULATED_TRACKER_WORLD = Transform.of([2.0, -1.0, 0.0], math3d.from_yaw(np.array(0.6)))
MAX_EXTRAPOLATION_S = 0.05  # emulated captures ahead of the newest ground truth (real time)


def parse_localization(spec: str) -> tuple[str, str | None, int | None]:
    """``"auto" | "off" | "emulated" | "tcp:HOST:PORT"`` → ``(kind, host, port)``."""
    if spec in ("auto", "off", "emulated"):
        return spec, None, None
    kind, _, rest = spec.partition(":")
    host, _, port = rest.rpartition(":")
    if kind == "tcp" and host and port.isdigit() and 0 < int(port) <= 65535:
        return "tcp", host, int(port)
    raise ConfigError(f"--localization {spec!r}: valid: {LOCALIZATION_MODES} "
                      f"(PORT in [1, 65535]), e.g. tcp:192.168.1.20:7301")


@dataclass(frozen=True, kw_only=True)
class ReachingConfig:
    """See the module docstring. ``seed``: the emulated trackers' noise; ``radius_m`` and
    ``within_s``: the success criterion (:class:`~rbfm_sdk.localization.targets.ReachCriteria`)."""

    target: str | None = None
    localization: str = "auto"
    localization_config: str = DEFAULT_LOCALIZATION
    dropouts: tuple[Dropout, ...] = ()
    seed: int = 0
    radius_m: float = ReachCriteria.radius_m
    within_s: float = ReachCriteria.within_s
    connect_timeout_s: float = 5.0

    def __post_init__(self) -> None:
        parse_localization(self.localization)
        if self.target is not None:
            parse_target_spec(self.target)  # errors name the bad parameter
        check.real("ReachingConfig", "radius_m", self.radius_m, lo=0.0, hi=10.0, lo_open=True)
        check.real("ReachingConfig", "within_s", self.within_s, lo=0.0, hi=60.0, lo_open=True)
        check.real("ReachingConfig", "connect_timeout_s", self.connect_timeout_s, lo=0.0,
                   hi=600.0, lo_open=True)
        check.integer("ReachingConfig", "seed", self.seed, lo=0, hi=2**32 - 1)

    def path(self) -> Target | None:
        return None if self.target is None else parse_target_spec(self.target)

    def resolved(self) -> tuple[str, str | None, int | None]:
        kind, host, port = parse_localization(self.localization)
        if kind == "auto":
            moving = self.target is not None and not isinstance(self.path(), Static)
            kind = "emulated" if moving else "off"
        return kind, host, port


class GroundTruth:
    """The HAL's ground-truth pelvis poses (thread-safe): the emulated trackers capture at
    100 Hz between the loop's 50 Hz reads (interpolated; extrapolated by the velocity for at
    most :data:`MAX_EXTRAPOLATION_S`). ``anchor`` is the robot world in the HAL's world: the
    heading frame of the first pose (the initial footprint); ``t0_s`` its time."""

    def __init__(self, keep: int = 64) -> None:
        self._poses: deque[tuple[float, RootPose]] = deque(maxlen=keep)
        self._lock = threading.Lock()
        self.anchor: Transform | None = None
        self.t0_s: float | None = None

    def add(self, t_s: float, root: RootPose) -> None:
        with self._lock:
            if self._poses and t_s <= self._poses[-1][0]:
                return
            if self.anchor is None:
                origin, yaw = math3d.heading_frame(root.pos_m, root.quat_wxyz)
                self.anchor, self.t0_s = Transform.of(origin, math3d.from_yaw(np.array(yaw))), t_s
            self._poses.append((t_s, root))

    def pose_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray] | None:
        """Pelvis ``(pos, quat)`` at ``t_s`` in the HAL's world, or ``None`` before any."""
        with self._lock:
            poses = list(self._poses)
        if not poses:
            return None
        t_last, last = poses[-1]
        if t_s >= t_last:
            dt = min(t_s - t_last, MAX_EXTRAPOLATION_S)
            return last.pos_m + dt * last.lin_vel_m_s, last.quat_wxyz
        for (ta, a), (tb, b) in zip(poses[-2::-1], poses[:0:-1], strict=False):
            if ta <= t_s:
                u = (t_s - ta) / (tb - ta)
                return a.pos_m + u * (b.pos_m - a.pos_m), math3d.slerp(a.quat_wxyz, b.quat_wxyz, u)
        return poses[0][1].pos_m, poses[0][1].quat_wxyz

    def to_robot_world(self, pose: tuple[np.ndarray, np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        assert self.anchor is not None
        T = self.anchor.inverse() @ Transform.of(*pose)
        return T.pos_m, T.quat_wxyz

    def to_world(self, p_rw: np.ndarray) -> np.ndarray:
        """A robot-world point in the HAL's world (identity before the first pose)."""
        return p_rw if self.anchor is None else self.anchor.apply(p_rw)


class ReachSession:
    """Localisation, the loop's root and target sources and the per-tick score of one run.
    ``open()`` before the loop runs, ``close()`` after; see the module docstring."""

    def __init__(self, config: ReachingConfig, robot: RobotConfig, backend: RobotBackend, *,
                 lockstep: bool, emit: Callable[..., None] | None = None) -> None:
        self.config, self.robot, self.backend, self.lockstep = config, robot, backend, lockstep
        self.emit = emit
        self.kind, self._host, self._port = config.resolved()
        if self.kind == "tcp" and lockstep:
            raise ConfigError("--localization tcp:HOST:PORT is a wall-clock stream: use it "
                              "with --realtime (lockstep runs use --localization emulated)")
        self.target = config.path()
        self.truth = GroundTruth()
        self.loc: Localization | None = None
        self.server: EmulatorServer | None = None
        self._hands = HandPoints(robot, backend)
        self._rig: TrackerRig | None = None
        self._loc_root: Any = None
        self._last: tuple[RobotState, RootPose] | None = None
        self._logged_t: float | None = None
        self._calibrated = False
        self._log: dict[str, list[Any]] = {k: [] for k in (
            "t_s", "tick", "ee_w", "side", "target_w", "available", "root_err_m", "target_err_m")}
        self.requests: list[tuple[float, bool]] = []  # (run time, with a target)

    # ------------------------------------------------------------------ lifecycle

    def open(self) -> None:
        if self.kind == "off":
            return
        cfg = load_localization_config(self.config.localization_config)
        clock = self.backend.clock_s  # the clock of the states' timestamps
        if self.kind == "tcp":
            self._start(Localization.tcp(cfg, host=self._host, port=self._port, clock=clock))
            return
        names = [cfg.root.name] + ([cfg.target.name] if cfg.target and self.target else [])
        self._rig = TrackerRig(EMULATED_TRACKER_WORLD, cfg.root.mount, root=cfg.root.name,
                               target=cfg.target.name if cfg.target else "hand")
        imp = dataclasses.replace(cfg.emulator, dropouts=self.config.dropouts,
                                  seed=self.config.seed)
        if self.lockstep:  # the stream starts with simulated time (dropouts count from it)
            t0 = self.backend.clock_s()
            self._start(Localization(cfg, EmulatedSource(self._capture, names, imp,
                                                         rate_hz=cfg.stream.rate_hz, t0_s=t0)))
            return
        token = cfg.stream.token()
        self.server = EmulatorServer(ServerConfig(port=0, token=token), self._capture, names,
                                     imp, rate_hz=cfg.stream.rate_hz, clock=clock).start()
        self._start(Localization.tcp(cfg, host="127.0.0.1", port=self.server.port, token=token,
                                     clock=clock))
        if not self.server.wait_for_client(self.config.connect_timeout_s):
            raise RbfmError(f"emulated localisation: the client did not connect to 127.0.0.1:"
                            f"{self.server.port} within {self.config.connect_timeout_s} s")

    def _start(self, loc: Localization) -> None:
        self.loc = loc.start()
        self._loc_root = loc.root_source(float(self.robot.initial_root_pos_m[2]))

    @property
    def provides_target(self) -> bool:
        """Whether requests take their target from here (a scripted target, or a real
        stream's hand tracker) rather than from the live command channel."""
        return self.target is not None or self.kind == "tcp"

    def _check_first_state(self, state: RobotState) -> None:
        """Emulated trackers need ground truth to emulate (a simulated backend)."""
        if self.kind == "emulated" and (state.root is None or not state.root.ground_truth):
            raise ConfigError(f"--localization emulated streams the simulator's ground truth; "
                              f"backend {self.backend.name!r} has none (use tcp:HOST:PORT)")

    def close(self) -> None:
        for part in (self.loc, self.server):
            if part is not None:
                part.close()

    # ------------------------------------------------------------------ loop hooks

    def _capture(self, t_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """The emulated trackers' pose source: robot-world truth at capture time ``t_s``."""
        assert self._rig is not None
        pose = self.truth.pose_at(t_s)
        if pose is None or self.truth.t0_s is None:
            return {}
        target = self.target.position_at(t_s - self.truth.t0_s) if self.target else None
        return self._rig.tracker_poses(self.truth.to_robot_world(pose), target)

    def root_source(self, state: RobotState) -> RootPose:
        """``ControlLoop(root_source=...)``: the filtered pelvis with localisation on, else
        the state's own root. Records the ground truth first (the emulator captures it)."""
        if self._last is not None and self._last[0] is state:
            return self._last[1]
        if self._last is None:
            self._check_first_state(state)
        if state.root is not None and state.root.ground_truth:
            self.truth.add(state.timestamp_s, state.root)
        if self._loc_root is not None:
            root = self._loc_root(state)
        elif state.root is not None:
            root = state.root
        else:
            root = RootPose(pos_m=np.array(self.robot.initial_root_pos_m, dtype=np.float64),
                            quat_wxyz=np.asarray(state.imu_quat_wxyz, dtype=np.float64),
                            lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3),
                            ground_truth=False)
        self._last = (state, root)
        return root

    def plan_gate(self, state: RobotState) -> bool:
        """``ControlLoop(plan_gate=...)``: no plans until the world frame is anchored (the
        robot holds still meanwhile: the calibration needs a still pelvis)."""
        if self.loc is None or self._calibrated:
            return True
        if not self.loc.calibrated:
            return False
        self._calibrated = True
        if self.emit is not None:
            tick = self._log["tick"][-1] + 1 if self._log["tick"] else 0  # this tick
            self.emit("localization_calibrated", tick,
                      run_time_s=round(self._run_time(state), 3))
        return True

    def _run_time(self, state: RobotState) -> float:
        return state.timestamp_s - (self.truth.t0_s if self.truth.t0_s is not None
                                    else state.timestamp_s)

    def _true_target_w(self, t_run_s: float) -> np.ndarray | None:
        if self.target is None:
            return None
        return self.truth.to_world(self.target.position_at(t_run_s))

    def target_source(self, state: RobotState) -> np.ndarray | None:
        """``ControlLoop(target_source=...)``: the target of the request posted now (world)."""
        target = self.target_now(state)
        self.requests.append((self._run_time(state), target is not None))
        return target

    def target_now(self, state: RobotState) -> np.ndarray | None:
        """The target seen at ``state`` (world): the filtered hand tracker's with
        localisation on, else the scripted one; ``None`` while the stream is lost."""
        return (self.loc.target_at(state.timestamp_s) if self.loc is not None
                else self._true_target_w(self._run_time(state)))

    def on_tick(self, tick: int) -> None:
        """Score this tick (after its command went out): hands, true and seen target."""
        if self._last is None:
            return
        state, root = self._last
        if self._logged_t is not None and state.timestamp_s <= self._logged_t:
            return  # no fresh state this tick
        self._logged_t = state.timestamp_s
        t_run = self._run_time(state)
        truth_w = self._true_target_w(t_run)
        seen = self.loc.target_at(state.timestamp_s) if self.loc is not None else truth_w
        hands = self._hands.points(state)
        nan3 = np.full(3, np.nan)
        side = -1
        if hands is not None and truth_w is not None:
            side = int(np.argmin(np.linalg.norm(hands - truth_w, axis=1)))
        root_err = target_err = np.nan
        if self.loc is not None and state.root is not None and self.truth.anchor is not None:
            true_rw = self.truth.to_robot_world((state.root.pos_m, state.root.quat_wxyz))[0]
            root_err = float(np.linalg.norm(root.pos_m - true_rw))
            if seen is not None and self.target is not None:
                target_err = float(np.linalg.norm(seen - self.target.position_at(t_run)))
        log = self._log
        log["t_s"].append(t_run)
        log["tick"].append(tick)
        log["ee_w"].append(hands[side] if side >= 0 and hands is not None else nan3)
        log["side"].append(side)
        log["target_w"].append(truth_w if truth_w is not None else nan3)
        log["available"].append(seen is not None)
        log["root_err_m"].append(root_err)
        log["target_err_m"].append(target_err)

    def markers(self) -> list[np.ndarray]:
        """The true target of the newest scored tick (HAL world), to draw in a video."""
        points = self._log["target_w"]
        return [points[-1]] if points and np.all(np.isfinite(points[-1])) else []

    # ------------------------------------------------------------------ results

    def arrays(self, duration_s: float | None = None) -> dict[str, np.ndarray]:
        """The per-tick log (``t_s`` < ``duration_s`` if given) as arrays."""
        out = {k: np.asarray(v) for k, v in self._log.items()}
        out["ee_w"] = out["ee_w"].reshape(-1, 3)
        out["target_w"] = out["target_w"].reshape(-1, 3)
        out["available"] = out["available"].astype(bool)
        if duration_s is not None:
            keep = out["t_s"] < duration_s - 1e-9
            out = {k: v[keep] for k, v in out.items()}
        return out

    def summary(self, recorder_arrays: dict[str, np.ndarray], duration_s: float,
                dt_s: float) -> dict[str, Any]:
        requests = np.array(self.requests, dtype=np.float64).reshape(-1, 2)
        criteria = ReachCriteria(radius_m=self.config.radius_m, within_s=self.config.within_s)
        out: dict[str, Any] = {"target": self.config.target, "localization": self.kind}
        out.update(score_reaching(self.arrays(duration_s), requests, recorder_arrays, criteria,
                                  dt_s))
        if self.loc is not None and self._last is not None:
            st = self.loc.status(self._last[0].timestamp_s)
            out["stream"] = {k: getattr(st, k) for k in ("calibrated", "used", "invalid",
                                                          "unknown", "gated", "late")}
        return out
