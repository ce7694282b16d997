"""Emulated trackers: ground truth → an impaired 100 Hz pose-stream (no sockets here).

:class:`StreamEmulator` samples a pose source on a fixed grid (``rate_hz``, paper appendix:
100 Hz) and turns each capture into protocol lines with the impairments of a consumer
tracker (:class:`Impairments`: ~5 mm noise as measured for VIVE Ultimate trackers, G1_FACTS
§5; latency, jitter, random and scheduled dropouts, outliers). Lines are released when the
given clock passes their due time, in order (one sender, one TCP stream). It is driven by a
clock reading, so the same code serves the real-time TCP server (:mod:`.servers`) and
in-process lockstep use (:class:`rbfm_sdk.localization.service.EmulatedSource`).

:class:`TrackerRig` maps a robot-world pelvis pose and target position to what the two
trackers report in the tracker world; :class:`ScriptedScene` adds scripted motion.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.protocol import PoseSample, encode_sample
from rbfm_sdk.localization.so3 import Transform, quat_exp
from rbfm_sdk.localization.targets import Target

PoseDict = Mapping[str, tuple[np.ndarray, np.ndarray]]  # tracker → (pos (3,), quat wxyz (4,))
PoseSource = Callable[[float], PoseDict]  # capture time (s, the stream's clock) → poses


@dataclass(frozen=True, kw_only=True)
class Dropout:
    """A scheduled dropout ``[start_s, start_s + duration_s)`` after the stream starts."""

    start_s: float
    duration_s: float
    trackers: tuple[str, ...] = ()  # () = every tracker


@dataclass(frozen=True, kw_only=True)
class Impairments:
    """What the emulated trackers do wrong. Jitter is the std of a half-normal extra delay."""

    pos_noise_m: float = 0.003  # per axis (3-D RMS ≈ 5.2 mm)
    rot_noise_rad: float = 0.005  # per rotation-vector axis
    latency_s: float = 0.010
    jitter_s: float = 0.002
    dropout_rate_hz: float = 0.0  # random dropouts start at this rate per tracker
    dropout_mean_s: float = 0.05  # their mean (exponential) length
    dropouts: tuple[Dropout, ...] = ()
    outlier_prob: float = 0.0  # per sample
    outlier_m: float = 0.3  # outlier offset, random direction
    invalid_during_dropout: bool = False  # send valid=0 lines instead of silence
    seed: int = 0

    def __post_init__(self) -> None:
        for name in ("pos_noise_m", "rot_noise_rad", "latency_s", "jitter_s", "dropout_rate_hz",
                     "dropout_mean_s", "outlier_m"):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0):
                raise ConfigError(f"Impairments.{name} = {value!r}: must be finite and >= 0")
        if not 0 <= self.outlier_prob <= 1:
            raise ConfigError(f"Impairments.outlier_prob = {self.outlier_prob}: must be in [0, 1]")


class StreamEmulator:
    """Captures ``source`` at ``t0_s + k / rate_hz`` and releases impaired lines by due time."""

    def __init__(
        self, source: PoseSource, trackers: Sequence[str], impairments: Impairments | None = None,
        *, rate_hz: float = 100.0, t0_s: float = 0.0,
    ) -> None:
        if not rate_hz > 0:
            raise ConfigError(f"rate_hz = {rate_hz}: must be > 0")
        self.source, self.trackers = source, tuple(trackers)
        self.imp = impairments or Impairments()
        self.rate_hz, self.t0_s = rate_hz, t0_s
        self._rng = np.random.default_rng(self.imp.seed)
        self._k = 0  # next grid index to capture
        self._seq = dict.fromkeys(self.trackers, 0)
        self._random_drop_until = dict.fromkeys(self.trackers, -math.inf)
        self._pending: deque[tuple[float, bytes]] = deque()
        self._last_due = -math.inf
        self.captured = self.dropped = self.outliers = 0

    def next_event_s(self) -> float:
        """The next capture or release time (for a sleeping driver)."""
        t_next = self.t0_s + self._k / self.rate_hz
        return min(t_next, self._pending[0][0]) if self._pending else t_next

    def advance(self, now_s: float) -> list[bytes]:
        """Capture every grid time ``<= now_s``; return the lines due by ``now_s``, in order."""
        while (t := self.t0_s + self._k / self.rate_hz) <= now_s:
            self._capture(t, self._k / self.rate_hz)
            self._k += 1
        out = []
        while self._pending and self._pending[0][0] <= now_s:
            out.append(self._pending.popleft()[1])
        return out

    def _dropped(self, tracker: str, t_rel: float) -> bool:
        for d in self.imp.dropouts:
            eps = 1e-9  # grid times are k / rate: 0.1 + 0.2 must end the window at k = 30
            if d.start_s - eps <= t_rel < d.start_s + d.duration_s - eps and (
                not d.trackers or tracker in d.trackers
            ):
                return True
        if t_rel < self._random_drop_until[tracker]:
            return True
        p_start = self.imp.dropout_rate_hz / self.rate_hz
        if p_start > 0 and self._rng.random() < p_start:
            length = self._rng.exponential(self.imp.dropout_mean_s)
            self._random_drop_until[tracker] = t_rel + length
            return True
        return False

    def _capture(self, t_s: float, t_rel_s: float) -> None:
        poses = self.source(t_s)
        delay = self.imp.latency_s + self.imp.jitter_s * abs(float(self._rng.standard_normal()))
        due = self._last_due = max(self._last_due, t_s + delay)
        for tracker in self.trackers:
            seq = self._seq[tracker]
            self._seq[tracker] = seq + 1
            self.captured += 1
            if tracker not in poses or self._dropped(tracker, t_rel_s):
                self.dropped += 1
                if self.imp.invalid_during_dropout:
                    self._pending.append((due, _line(t_s, seq, tracker, None)))
                continue
            pos, quat = self._impair(*poses[tracker])
            self._pending.append((due, _line(t_s, seq, tracker, (pos, quat))))

    def _impair(self, pos: np.ndarray, quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        rng, imp = self._rng, self.imp
        pos = np.asarray(pos, dtype=np.float64) + rng.normal(0.0, imp.pos_noise_m, 3)
        quat = math3d.mul(quat_exp(rng.normal(0.0, imp.rot_noise_rad, 3)), quat)
        if imp.outlier_prob > 0 and rng.random() < imp.outlier_prob:
            self.outliers += 1
            direction = rng.normal(size=3)
            pos = pos + imp.outlier_m * direction / np.linalg.norm(direction)
        return pos, math3d.normalize(quat)


def _line(t_s: float, seq: int, tracker: str, pose: tuple[np.ndarray, np.ndarray] | None) -> bytes:
    if t_s < 0:
        raise ConfigError(f"stream clock reads {t_s} s: timestamps must be >= 0")
    pos, quat = pose if pose is not None else (np.zeros(3), np.array([1.0, 0.0, 0.0, 0.0]))
    return encode_sample(PoseSample(
        t_ns=round(t_s * 1e9), seq=seq, tracker=tracker, valid=pose is not None,
        pos_m=tuple(float(v) for v in pos),  # type: ignore[arg-type]
        quat_wxyz=tuple(float(v) for v in quat),  # type: ignore[arg-type]
    ))


# --------------------------------------------------------------------------- scenes


class TrackerRig:
    """Where the trackers are: ``T_tw_rw`` (robot world in the tracker world) and the pelvis
    tracker's mounting ``T_pelvis_tracker``. Robot-world truth → tracker-world poses."""

    def __init__(self, T_tw_rw: Transform, T_pelvis_tracker: Transform,
                 root: str = "pelvis", target: str = "hand") -> None:
        self.T_tw_rw, self.T_pelvis_tracker = T_tw_rw, T_pelvis_tracker
        self.root, self.target = root, target

    def tracker_poses(
        self, pelvis_rw: tuple[np.ndarray, np.ndarray] | None, target_rw_m: np.ndarray | None
    ) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        out = {}
        if pelvis_rw is not None:
            T = self.T_tw_rw @ Transform.of(*pelvis_rw) @ self.T_pelvis_tracker
            out[self.root] = (T.pos_m, T.quat_wxyz)
        if target_rw_m is not None:
            T = self.T_tw_rw @ Transform.of(target_rw_m, [1.0, 0.0, 0.0, 0.0])
            out[self.target] = (T.pos_m, T.quat_wxyz)
        return out


@dataclass(frozen=True, kw_only=True)
class ScriptedPelvis:
    """A walking pelvis in the robot world: stands at the origin facing +x for ``still_s``,
    speeds up over ``ramp_s`` onto a counter-clockwise circle of ``radius_m`` (tangent to
    +x at the origin, one lap per ``period_s``), heading along the path, with step bob/sway."""

    height_m: float = 0.78
    radius_m: float = 1.0
    period_s: float = 20.0
    still_s: float = 1.0
    ramp_s: float = 1.0
    bob_m: float = 0.01
    sway_rad: float = 0.03
    step_hz: float = 1.8

    def pose_at(self, t_s: float) -> tuple[np.ndarray, np.ndarray]:
        tau = t_s - self.still_s
        omega = 2.0 * math.pi / self.period_s
        if tau <= 0:
            phi, s = 0.0, 0.0
        elif tau < self.ramp_s:
            phi, s = omega * tau * tau / (2.0 * self.ramp_s), tau / self.ramp_s
        else:
            phi, s = omega * (tau - 0.5 * self.ramp_s), 1.0
        step = 2.0 * math.pi * self.step_hz * max(tau, 0.0)
        pos = np.array([self.radius_m * math.sin(phi), self.radius_m * (1.0 - math.cos(phi)),
                        self.height_m + self.bob_m * s * math.sin(step)])
        roll = math3d.from_axis_angle(np.array([1.0, 0.0, 0.0]),
                                      np.array(self.sway_rad * s * math.sin(0.5 * step)))
        return pos, math3d.mul(math3d.from_yaw(np.array(phi)), roll)


class ScriptedScene:
    """A pose source from scripts: pelvis and target truth (robot world, ``t`` since
    ``t0_s``; ``None`` = the first capture) seen through a :class:`TrackerRig`.
    ``truth(t)`` gives the robot-world values."""

    def __init__(self, rig: TrackerRig, pelvis: ScriptedPelvis | None, target: Target | None,
                 t0_s: float | None = None) -> None:
        self.rig, self.pelvis, self.target, self.t0_s = rig, pelvis, target, t0_s

    def truth(self, t_s: float) -> tuple[tuple[np.ndarray, np.ndarray] | None, np.ndarray | None]:
        if self.t0_s is None:
            self.t0_s = t_s
        t = t_s - self.t0_s
        pelvis = self.pelvis.pose_at(t) if self.pelvis is not None else None
        target = self.target.position_at(t) if self.target is not None else None
        return pelvis, target

    def __call__(self, t_s: float) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        return self.rig.tracker_poses(*self.truth(t_s))
