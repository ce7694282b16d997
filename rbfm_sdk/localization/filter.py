"""PoseFilter: one filterpy ``KalmanFilter`` per tracker, predicting to each control tick.

State (12,), world frame, z up::

    x = [p (3) m, v (3) m/s, δθ (3) rad, ω (3) rad/s],   q = exp(δθ) ⊗ q_ref

Position and orientation share **one** constant-velocity filter: ``F(dt)`` and ``H`` are built
by hand (DEPENDENCIES.md: ``kinematic_kf`` is wrong in filterpy 2.0), ``Q`` is
built by hand as the continuous white-noise model (the same matrix as filterpy's
``Q_continuous_white_noise``, precomputed as ``dt³/3·A + dt²/2·B + dt·C`` so irregular ``dt``
costs three scaled adds): white acceleration / angular acceleration of the given spectral
densities, consistent for any ``dt``. Orientation is an error state: the
rotation vector ``δθ`` (world frame, left-multiplied) around a reference quaternion ``q_ref``
that absorbs ``δθ`` after every predict and update, so ``δθ`` stays small and the filter stays
linear. Because both halves sit in one filter they get the same timing, the same prediction
to the tick, one joint Mahalanobis gate (6 dof, χ² threshold) and the same staleness — the
orientation is smoothed *consistently* with the position by construction.

Outliers (``d² > gate_chi2``) are dropped without touching the state. The filter
re-initialises at the newest measurement (the tracker really moved, e.g. a re-localisation)
only after a **consistent run** of rejected samples (:class:`ReseedConfig`): at least
``reset_after_rejections`` of them in a row, each agreeing with the one before (within
``agree_m`` + ``max_speed_m_s``·dt and ``agree_rad`` + ``max_ang_speed_rad_s``·dt), spanning at
least ``min_span_s``. A burst of outliers — a handful of samples, or samples scattered in
random directions — never re-seeds the filter onto an outlier: it stays gated, the pose is
held and turns stale, and the runtime's supervisor damps if that lasts
(``SupervisorConfig.root_lost_damping_s``). Queries more than
``max_extrapolation_s`` after the last accepted sample hold the pose reached at that horizon
(velocities reported 0), while the covariance keeps growing with the full age, and ``stale``
turns on after ``stale_after_s``. When samples come back after a stale spell (or after a
reset) the estimate jumps to them; the *output* instead eases from the held pose to the
filter over ``recovery_blend_s`` (a linearly decaying offset), so a consumer never sees a step.
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, fields

import numpy as np

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.so3 import qconj, qmul, qnormalize, quat_exp, quat_log

CHI2_6DOF_P999 = 22.458  # χ²(6) quantile 0.999: one false rejection per ~1000 good samples


@dataclass(frozen=True, kw_only=True)
class FilterConfig:
    """Noise model and fault thresholds of one tracker's filter (SI units)."""

    pos_noise_m: float = 0.003  # measurement std per axis (VIVE Ultimate ≈ 5 mm, G1_FACTS §5)
    rot_noise_rad: float = 0.005  # measurement std per rotation-vector axis
    accel_psd_m2_s3: float = 1.0  # white-acceleration spectral density
    ang_accel_psd_rad2_s3: float = 0.5  # white angular-acceleration spectral density
    init_vel_std_m_s: float = 1.0
    init_ang_vel_std_rad_s: float = 2.0
    gate_chi2: float = CHI2_6DOF_P999
    reset_after_rejections: int = 5
    stale_after_s: float = 0.1
    max_extrapolation_s: float = 0.1
    recovery_blend_s: float = 0.3  # after a stale spell or a reset, ease the output over (0 = jump)

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            ok = isinstance(value, int | float) and math.isfinite(value)
            if not ok or value < 0 or (value == 0 and f.name != "recovery_blend_s"):
                raise ConfigError(f"FilterConfig.{f.name} = {value!r}: must be a finite number > 0"
                                  + (" (or 0)" if f.name == "recovery_blend_s" else ""))


@dataclass(frozen=True, kw_only=True)
class ReseedConfig:
    """When a run of rejected samples is a real move rather than an outlier burst (see the
    module docstring). The defaults: a 5-sample burst at 100 Hz spans 0.04 s (< 0.2 s), and
    two outliers 0.3 m off in random directions agree within 5 cm < 1 % of the time."""

    min_span_s: float = 0.2
    agree_m: float = 0.03
    agree_rad: float = 0.05
    max_speed_m_s: float = 2.0
    max_ang_speed_rad_s: float = 4.0

    def __post_init__(self) -> None:
        for f in fields(self):
            value = getattr(self, f.name)
            if not (isinstance(value, int | float) and math.isfinite(value) and value >= 0):
                raise ConfigError(f"ReseedConfig.{f.name} = {value!r}: must be finite and >= 0")


class UpdateResult(enum.IntEnum):
    """What :meth:`TrackerFilter.update` did with a measurement."""

    ACCEPTED = 0
    INITIALISED = 1
    GATED = 2  # Mahalanobis outlier, dropped
    RESET = 3  # a consistent run of rejected samples: re-initialised at this measurement
    LATE = 4  # not newer than the last accepted one, dropped


@dataclass(frozen=True, kw_only=True)
class FilteredPose:
    """A filter estimate at ``t_s``, world frame (z up), quaternion wxyz."""

    t_s: float
    pos_m: np.ndarray  # (3,)
    quat_wxyz: np.ndarray  # (4,)
    lin_vel_m_s: np.ndarray  # (3,)
    ang_vel_rad_s: np.ndarray  # (3,)
    pos_std_m: float  # sqrt of the largest position variance
    rot_std_rad: float
    age_s: float  # since the last accepted measurement
    stale: bool
    held: bool  # past max_extrapolation_s: pose frozen at that horizon


@dataclass(frozen=True, kw_only=True)
class FilterStats:
    accepted: int
    gated: int
    resets: int
    late: int


_H = np.zeros((6, 12))
_H[0:3, 0:3] = np.eye(3)
_H[3:6, 6:9] = np.eye(3)


def _q_terms(psd_lin: float, psd_ang: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Constant parts of ``Q(dt) = dt³/3·A + dt²/2·B + dt·C`` for ``[p, v, δθ, ω]``."""
    a, b, c = np.zeros((12, 12)), np.zeros((12, 12)), np.zeros((12, 12))
    for base, psd in ((0, psd_lin), (6, psd_ang)):
        for i in range(3):
            p, v = base + i, base + 3 + i
            a[p, p] = psd
            b[p, v] = b[v, p] = psd
            c[v, v] = psd
    return a, b, c


class TrackerFilter:
    """The Kalman filter of one tracker (see the module docstring)."""

    def __init__(self, config: FilterConfig | None = None,
                 reseed: ReseedConfig | None = None) -> None:
        self.config = config or FilterConfig()
        self.reseed = reseed or ReseedConfig()
        self._run: list[tuple[float, np.ndarray, np.ndarray]] = []  # the rejected run
        c = self.config
        # imported here: filterpy's package import pulls scipy.stats (2.7 s of a text-only
        # run's start on the 2-core machine, which never builds a filter)
        from filterpy.kalman import KalmanFilter

        self._kf = KalmanFilter(dim_x=12, dim_z=6)
        self._kf.H = _H.copy()
        self._kf.R = np.diag([c.pos_noise_m**2] * 3 + [c.rot_noise_rad**2] * 3)
        self._q_ref = np.array([1.0, 0.0, 0.0, 0.0])
        self._F = np.eye(12)
        self._Q_terms = _q_terms(c.accel_psd_m2_s3, c.ang_accel_psd_rad2_s3)
        self.t_s = -math.inf  # time of the last accepted (or initialising) measurement
        self.initialised = False
        self._rejections = 0
        self._blend: tuple[float, np.ndarray, np.ndarray] | None = None  # (t, dpos, drot)
        self._counts = {"accepted": 0, "gated": 0, "resets": 0, "late": 0}

    # ------------------------------------------------------------------ model

    def _transition(self, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """``F(dt)`` (12, 12) and ``Q(dt)`` (12, 12); no process noise backwards in time."""
        F = self._F
        for i in (0, 1, 2, 6, 7, 8):
            F[i, i + 3] = dt_s
        if dt_s <= 0:
            return F, np.zeros((12, 12))
        a, b, c = self._Q_terms
        return F, (dt_s**3 / 3.0) * a + (dt_s**2 / 2.0) * b + dt_s * c

    def _fold(self) -> None:
        """Move the rotation error δθ into ``q_ref`` (small-angle reset, P unchanged)."""
        x = self._kf.x
        self._q_ref = qnormalize(qmul(quat_exp(x[6:9, 0]), self._q_ref))
        x[6:9, 0] = 0.0

    def _init(self, t_s: float, pos_m: np.ndarray, quat_wxyz: np.ndarray) -> None:
        c = self.config
        self._kf.x = np.zeros((12, 1))
        self._kf.x[0:3, 0] = pos_m
        self._q_ref = qnormalize(quat_wxyz)
        self._kf.P = np.diag(
            [c.pos_noise_m**2] * 3 + [c.init_vel_std_m_s**2] * 3
            + [c.rot_noise_rad**2] * 3 + [c.init_ang_vel_std_rad_s**2] * 3
        )
        self.t_s = t_s
        self.initialised = True
        self._rejections = 0
        self._run = []

    # ------------------------------------------------------------------ API

    def update(self, t_s: float, pos_m: np.ndarray, quat_wxyz: np.ndarray) -> UpdateResult:
        """Fuse one measurement taken at ``t_s`` (position (3,) m, quaternion (4,) wxyz)."""
        pos_m = np.asarray(pos_m, dtype=np.float64)
        quat_wxyz = qnormalize(quat_wxyz)
        if not self.initialised:
            self._init(t_s, pos_m, quat_wxyz)
            return UpdateResult.INITIALISED
        dt = t_s - self.t_s
        if not dt > 0:
            self._counts["late"] += 1
            return UpdateResult.LATE
        before = self.estimate(t_s) if dt > self.config.stale_after_s else None
        F, Q = self._transition(dt)
        x_pred, P_pred = self._kf.get_prediction(F=F, Q=Q)
        z = np.concatenate([pos_m, quat_log(qmul(quat_wxyz, qconj(self._q_ref)))])
        y = z - (_H @ x_pred)[:, 0]
        S = _H @ P_pred @ _H.T + self._kf.R
        if float(y @ np.linalg.solve(S, y)) > self.config.gate_chi2:
            self._rejections += 1
            if not self._extend_run(t_s, pos_m, quat_wxyz):
                self._counts["gated"] += 1
                return UpdateResult.GATED
            self._counts["resets"] += 1
            before = self.estimate(t_s)
            self._init(t_s, pos_m, quat_wxyz)
            self._start_blend(t_s, before)
            return UpdateResult.RESET
        self._kf.x, self._kf.P = x_pred, P_pred
        self._kf.update(z[:, None])
        self._fold()
        self.t_s = t_s
        self._rejections = 0
        self._run = []
        self._counts["accepted"] += 1
        self._start_blend(t_s, before)
        return UpdateResult.ACCEPTED

    def _extend_run(self, t_s: float, pos_m: np.ndarray, quat_wxyz: np.ndarray) -> bool:
        """Add a rejected sample to the run of mutually agreeing ones (a disagreeing sample
        starts a new run); whether the run now makes a re-seed."""
        r = self.reseed
        if self._run:
            t0, p0, q0 = self._run[-1]
            dt = max(t_s - t0, 0.0)
            angle = float(np.linalg.norm(quat_log(qmul(quat_wxyz, qconj(q0)))))
            if (np.linalg.norm(pos_m - p0) > r.agree_m + r.max_speed_m_s * dt
                    or angle > r.agree_rad + r.max_ang_speed_rad_s * dt):
                self._run = []
        self._run.append((t_s, pos_m.copy(), quat_wxyz.copy()))
        return (len(self._run) >= self.config.reset_after_rejections
                and self._run[-1][0] - self._run[0][0] >= r.min_span_s - 1e-9)

    def _start_blend(self, t_s: float, before: FilteredPose | None) -> None:
        if before is None or self.config.recovery_blend_s <= 0:
            return
        self._blend = None
        after = self._predict(t_s)
        self._blend = (t_s, before.pos_m - after.pos_m,
                       quat_log(qmul(before.quat_wxyz, qconj(after.quat_wxyz))))

    def estimate(self, t_s: float) -> FilteredPose | None:
        """The pose predicted to ``t_s`` (e.g. a control tick); ``None`` before any sample.
        Includes the recovery blend, if one is running."""
        est = self._predict(t_s) if self.initialised else None
        if est is None or self._blend is None:
            return est
        t_b, dpos, drot = self._blend
        w = 1.0 - (t_s - t_b) / self.config.recovery_blend_s
        if w <= 0.0:
            return est
        w = min(w, 1.0)
        return dataclasses.replace(
            est, pos_m=est.pos_m + w * dpos,
            quat_wxyz=qnormalize(qmul(quat_exp(w * drot), est.quat_wxyz)),
        )

    def _predict(self, t_s: float) -> FilteredPose:
        c = self.config
        age = t_s - self.t_s
        held = age > c.max_extrapolation_s
        F, Q = self._transition(min(age, c.max_extrapolation_s))
        x, P = self._kf.get_prediction(F=F, Q=Q)
        if held:  # the mean stops at the horizon, the uncertainty does not
            F, Q = self._transition(age)
            _, P = self._kf.get_prediction(F=F, Q=Q)
        elif age < 0:
            P = self._kf.P.copy()
        x = x[:, 0]
        zero = np.zeros(3)
        return FilteredPose(
            t_s=t_s,
            pos_m=x[0:3].copy(),
            quat_wxyz=qnormalize(qmul(quat_exp(x[6:9]), self._q_ref)),
            lin_vel_m_s=zero if held else x[3:6].copy(),
            ang_vel_rad_s=zero.copy() if held else x[9:12].copy(),
            pos_std_m=float(np.sqrt(np.max(np.diag(P)[0:3]))),
            rot_std_rad=float(np.sqrt(np.max(np.diag(P)[6:9]))),
            age_s=age,
            stale=age > c.stale_after_s,
            held=held,
        )

    def stats(self) -> FilterStats:
        return FilterStats(**self._counts)


class PoseFilter:
    """A :class:`TrackerFilter` per tracker name, each with its own :class:`FilterConfig`."""

    def __init__(self, configs: dict[str, FilterConfig]) -> None:
        self.filters = {name: TrackerFilter(cfg) for name, cfg in configs.items()}

    def _get(self, tracker: str) -> TrackerFilter:
        try:
            return self.filters[tracker]
        except KeyError:
            valid = ", ".join(sorted(self.filters))
            raise ConfigError(f"no filter for tracker {tracker!r}; configured: {valid}") from None

    def update(self, tracker: str, t_s: float, pos_m: np.ndarray, quat: np.ndarray) -> UpdateResult:
        return self._get(tracker).update(t_s, pos_m, quat)

    def estimate(self, tracker: str, t_s: float) -> FilteredPose | None:
        return self._get(tracker).estimate(t_s)
