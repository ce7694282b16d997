"""The ``Localization`` facade the runtime wires in: samples in, poses at tick times out.

::

    loc = Localization.tcp(load_localization_config())   # or Localization(cfg, EmulatedSource(...))
    with loc:                                            # start() ... close()
        root = loc.root_pose_at(t_s)      # RootPose (robot world, ground_truth=False) or None
        ControlLoop(..., root_source=loc.root_source(robot.initial_root_pos_m[2]))
        target = loc.target_at(t_s)       # (3,) robot world, or None when lost / not calibrated
        target_h = loc.target_in_heading(t_s, root)   # the planner's ego-frame target (§3.2)
        st = loc.status(t_s)              # calibrated, root_stale, target_stale, counters

``t_s`` is in the caller's clock (``RobotBackend.clock_s()``). With ``clock_sync: source``
the stream's timestamps are taken to be in that clock (the emulator server stamps with it);
with ``offset`` the sender clock's offset is estimated as the running minimum of
``arrival − stamp`` (this folds the smallest network delay into the offset).

Samples of the root tracker anchor the world first (:class:`~.world.WorldCalibration`:
the robot must stand still for ``calibration.samples``), then every sample is moved into the
robot world (pelvis via its mounting offset) and fused by its tracker's Kalman filter.
The root pose never disappears once calibrated: while stale it is held
(``status().root_stale``, ``RootPose.held``); the runtime's supervisor damps when it stays held
for ``SupervisorConfig.root_lost_damping_s`` (``localization_lost``). The target is reported
``None`` while stale so that reaching pauses instead of chasing a frozen point. A burst of
outliers is gated and never re-seeds a filter (:class:`~.filter.ReseedConfig`).
"""

from __future__ import annotations

import threading
import time
from collections import deque
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.localization.client import ClientConfig, Received, TcpPoseClient
from rbfm_sdk.localization.config import LocalizationConfig
from rbfm_sdk.localization.emulator import Impairments, PoseSource, StreamEmulator
from rbfm_sdk.localization.filter import FilteredPose, TrackerFilter, UpdateResult
from rbfm_sdk.localization.protocol import ProtocolError, parse_line
from rbfm_sdk.localization.world import WorldCalibration


class SampleSource(Protocol):
    def start(self) -> object: ...

    def drain(self, now_s: float | None = None) -> list[Received]: ...

    def close(self) -> None: ...


class EmulatedSource:
    """The emulated trackers in-process, for lockstep: ``drain(now_s)`` advances a
    :class:`StreamEmulator` to ``now_s`` (simulated time) and parses its lines, so the same
    noise, latency, dropouts and outliers reach the filter deterministically."""

    def __init__(self, source: PoseSource, trackers: Sequence[str],
                 impairments: Impairments | None = None, *, rate_hz: float = 100.0,
                 t0_s: float = 0.0) -> None:
        self.emulator = StreamEmulator(source, trackers, impairments, rate_hz=rate_hz, t0_s=t0_s)
        self.malformed = 0

    def start(self) -> EmulatedSource:
        return self

    def drain(self, now_s: float | None = None) -> list[Received]:
        if now_s is None:
            raise ValueError("EmulatedSource.drain needs now_s (it is driven by simulated time)")
        out = []
        for line in self.emulator.advance(now_s):
            try:
                out.append(Received(parse_line(line), now_s))
            except ProtocolError:
                self.malformed += 1
        return out

    def close(self) -> None:
        pass


class BufferedSource:
    """Samples the caller pushes (a tee between several facades, a recorded feed)."""

    def __init__(self) -> None:
        self._items: list[Received] = []
        self._lock = threading.Lock()

    def push(self, items: Sequence[Received]) -> None:
        with self._lock:
            self._items.extend(items)

    def start(self) -> BufferedSource:
        return self

    def drain(self, now_s: float | None = None) -> list[Received]:
        with self._lock:
            out, self._items = self._items, []
        return out

    def close(self) -> None:
        pass


@dataclass(frozen=True, kw_only=True)
class LocalizationStatus:
    calibrated: bool
    root_stale: bool  # True until the first root sample, and after stale_after_s without one
    target_stale: bool
    root_age_s: float  # since the last accepted sample (inf if none)
    target_age_s: float
    root_pos_std_m: float
    used: int  # samples fused
    invalid: int  # valid=0 samples
    unknown: int  # samples of trackers not in the config
    gated: int  # Mahalanobis outliers dropped (all trackers)
    late: int  # out-of-order samples dropped


class _ClockSync:
    def __init__(self, mode: str, window: int = 500) -> None:
        self.mode = mode
        self._offsets: deque[float] = deque(maxlen=window)

    def local_time(self, r: Received) -> float:
        if self.mode == "source":
            return r.sample.t_s
        self._offsets.append(r.arrival_s - r.sample.t_s)
        return r.sample.t_s + min(self._offsets)


class Localization:
    """See the module docstring. Thread-safe; every query first drains the source."""

    def __init__(self, config: LocalizationConfig, source: SampleSource) -> None:
        self.config, self.source = config, source
        self._root = config.root
        self._target = config.target
        self.calibration = WorldCalibration(self._root.mount, config.calibration)
        self.filters = {t.name: TrackerFilter(t.filter) for t in config.trackers}
        self._clock = _ClockSync(config.stream.clock_sync)
        self._lock = threading.Lock()
        self._n = {"used": 0, "invalid": 0, "unknown": 0}

    @classmethod
    def tcp(cls, config: LocalizationConfig, *, token: str | None = None,
            host: str | None = None, port: int | None = None,
            clock: Callable[[], float] = time.monotonic) -> Localization:
        """A facade over a :class:`TcpPoseClient` configured from ``config.stream``."""
        s = config.stream
        client = TcpPoseClient(ClientConfig(
            host=host or s.host, port=port or s.port, token=token or s.token(),
            connect_timeout_s=s.connect_timeout_s, backoff_min_s=s.backoff_min_s,
            backoff_max_s=s.backoff_max_s,
        ), clock=clock)
        return cls(config, client)

    def start(self) -> Localization:
        self.source.start()
        return self

    def close(self) -> None:
        self.source.close()

    def __enter__(self) -> Localization:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ ingest

    def update(self, now_s: float) -> None:
        """Fuse everything the source has received (called by every query)."""
        with self._lock:
            for r in self.source.drain(now_s):
                self._ingest(r)

    def _ingest(self, r: Received) -> None:
        s = r.sample
        if s.tracker not in self.filters:
            self._n["unknown"] += 1
            return
        if not s.valid:
            self._n["invalid"] += 1
            return
        t = self._clock.local_time(r)
        pos, quat = np.array(s.pos_m), np.array(s.quat_wxyz)
        if not self.calibration.done:
            # the sample that completes the calibration also starts the root filter
            if s.tracker != self._root.name or not self.calibration.add(pos, quat):
                return
        if s.tracker == self._root.name:
            pos, quat = self.calibration.pelvis_in_robot_world(pos, quat)
        else:
            mount = next(t.mount for t in self.config.trackers if t.name == s.tracker)
            pos, quat = self.calibration.tracker_in_robot_world(pos, quat, mount)
        if self.filters[s.tracker].update(t, pos, quat) in (UpdateResult.ACCEPTED,
                                                            UpdateResult.INITIALISED,
                                                            UpdateResult.RESET):
            self._n["used"] += 1

    # ------------------------------------------------------------------ queries

    @property
    def calibrated(self) -> bool:
        return self.calibration.done

    def estimate(self, tracker: str, t_s: float) -> FilteredPose | None:
        """The full filter estimate of ``tracker`` at ``t_s`` (robot world), or ``None``."""
        self.update(t_s)
        with self._lock:
            return self.filters[tracker].estimate(t_s)

    def root_pose_at(self, t_s: float) -> RootPose | None:
        """Pelvis pose at ``t_s`` in the robot world; ``None`` until calibrated. Held (not
        extrapolated) past ``max_extrapolation_s`` without samples; see ``status()``."""
        est = self.estimate(self._root.name, t_s)
        if est is None:
            return None
        return RootPose(pos_m=est.pos_m, quat_wxyz=est.quat_wxyz, lin_vel_m_s=est.lin_vel_m_s,
                        ang_vel_rad_s=est.ang_vel_rad_s, ground_truth=False, held=est.held)

    def root_source(self, default_height_m: float) -> Callable[[RobotState], RootPose]:
        """An adapter for ``ControlLoop(root_source=...)``: the root pose at the state's
        timestamp; until calibrated, the footprint origin at ``default_height_m`` with the
        IMU orientation (by definition of the world frame, where the robot stands then)."""

        def source(state: RobotState) -> RootPose:
            root = self.root_pose_at(state.timestamp_s)
            if root is not None:
                return root
            return RootPose(pos_m=np.array([0.0, 0.0, default_height_m]),
                            quat_wxyz=np.asarray(state.imu_quat_wxyz, dtype=np.float64),
                            lin_vel_m_s=np.zeros(3), ang_vel_rad_s=np.zeros(3),
                            ground_truth=False, held=True)

        return source

    def target_at(self, t_s: float) -> np.ndarray | None:
        """Hand target position (3,) in the robot world at ``t_s``; ``None`` if not
        configured, not calibrated, never seen or stale."""
        if self._target is None:
            return None
        est = self.estimate(self._target.name, t_s)
        if est is None or est.stale:
            return None
        return est.pos_m

    def target_in_heading(self, t_s: float, root: RootPose) -> np.ndarray | None:
        """The target in the heading frame of ``root`` (the ego-centric reset of §3.2: the
        planner's ``target_h``), or ``None``."""
        target = self.target_at(t_s)
        if target is None:
            return None
        origin, yaw = math3d.heading_frame(root.pos_m, root.quat_wxyz)
        return math3d.point_to_heading(target, origin, yaw)

    def status(self, t_s: float) -> LocalizationStatus:
        self.update(t_s)
        with self._lock:
            root = self.filters[self._root.name].estimate(t_s)
            target = (self.filters[self._target.name].estimate(t_s)
                      if self._target is not None else None)
            stats = [f.stats() for f in self.filters.values()]
            return LocalizationStatus(
                calibrated=self.calibration.done,
                root_stale=root is None or root.stale,
                target_stale=target is None or target.stale,
                root_age_s=root.age_s if root is not None else float("inf"),
                target_age_s=target.age_s if target is not None else float("inf"),
                root_pos_std_m=root.pos_std_m if root is not None else float("inf"),
                gated=sum(s.gated for s in stats), late=sum(s.late for s in stats), **self._n,
            )
