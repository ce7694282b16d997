"""Scripted moving targets for zero-shot dynamic reaching (paper §3.2), and a success metric.

A target is a path ``position_at(t_s) -> (3,)`` in the **robot world** (z up, origin at the
initial footprint, x along the initial heading), ``t_s`` seconds since the run started.
Build one from a spec string, the form the CLI takes::

    circle:radius=1,period=20          figure8:size=0.8,period=16,cx=1.2
    random_walk:speed=0.3,seed=4       recorded:path=hand.csv,loop=1       static:x=1,z=1

Unknown kinds, unknown parameters and bad values raise :class:`TargetSpecError`, which names
the parameter and lists the valid ones. A recorded path is a file of ``t_s,x_m,y_m,z_m``
rows (``#`` comments, an optional header) or of pose-stream ``P`` lines (valid samples of
``tracker``), its positions taken as robot-world coordinates shifted by ``dx, dy, dz``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Protocol

import numpy as np

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.protocol import ProtocolError, parse_line


class TargetSpecError(ConfigError):
    """A target spec string is malformed."""


class Target(Protocol):
    def position_at(self, t_s: float) -> np.ndarray:  # (3,) robot world, m
        ...


def _require(kind: str, name: str, ok: bool, valid: str, value: Any) -> None:
    if not ok:
        raise TargetSpecError(f"target {kind!r}: {name}={value!r} must be {valid}")


@dataclass(frozen=True, kw_only=True)
class Circle:
    """Counter-clockwise circle of ``radius`` around ``(cx, cy)`` at height ``z``, starting at
    angle ``phase`` (0 = straight ahead of the centre along +x)."""

    kind: ClassVar[str] = "circle"
    radius: float = 1.0
    period: float = 20.0
    cx: float = 0.0
    cy: float = 0.0
    z: float = 0.9
    phase: float = 0.0

    def __post_init__(self) -> None:
        _require(self.kind, "radius", self.radius > 0, "> 0 (m)", self.radius)
        _require(self.kind, "period", self.period > 0, "> 0 (s)", self.period)

    def position_at(self, t_s: float) -> np.ndarray:
        a = self.phase + 2.0 * math.pi * t_s / self.period
        return np.array([self.cx + self.radius * math.cos(a), self.cy + self.radius * math.sin(a),
                         self.z])


@dataclass(frozen=True, kw_only=True)
class FigureEight:
    """Lissajous 1:2 eight in front of the robot: ``y = size·sin(ωt)``,
    ``x = cx + size/2·sin(2ωt)``; one loop per ``period``."""

    kind: ClassVar[str] = "figure8"
    size: float = 1.0
    period: float = 20.0
    cx: float = 1.0
    cy: float = 0.0
    z: float = 0.9

    def __post_init__(self) -> None:
        _require(self.kind, "size", self.size > 0, "> 0 (m)", self.size)
        _require(self.kind, "period", self.period > 0, "> 0 (s)", self.period)

    def position_at(self, t_s: float) -> np.ndarray:
        a = 2.0 * math.pi * t_s / self.period
        return np.array([self.cx + 0.5 * self.size * math.sin(2.0 * a),
                         self.cy + self.size * math.sin(a), self.z])


@dataclass(frozen=True, kw_only=True)
class RandomWalk:
    """Constant-speed walk whose heading diffuses (``turn`` rad/√s) and is steered back
    inside ``radius`` of ``(cx, cy)``; deterministic for a ``seed``, simulated on a 10 ms grid."""

    kind: ClassVar[str] = "random_walk"
    speed: float = 0.3
    turn: float = 1.5
    radius: float = 0.6
    cx: float = 1.0
    cy: float = 0.0
    z: float = 0.9
    seed: int = 0
    _cache: list[np.ndarray] = field(default_factory=list, init=False, repr=False, compare=False)
    _dt: ClassVar[float] = 0.01

    def __post_init__(self) -> None:
        for name in ("speed", "turn", "radius"):
            value = getattr(self, name)
            _require(self.kind, name, value > 0, "> 0", value)
        _require(self.kind, "seed", self.seed >= 0, ">= 0", self.seed)

    def _extend(self, n: int) -> None:
        rng = np.random.default_rng(self.seed)
        pts: list[np.ndarray] = [np.array([self.cx, self.cy])]
        heading = 0.0
        centre = np.array([self.cx, self.cy])
        for _ in range(n):
            heading += self.turn * math.sqrt(self._dt) * float(rng.standard_normal())
            away = pts[-1] - centre
            if np.linalg.norm(away) > self.radius:  # steer back towards the centre
                back = math.atan2(-away[1], -away[0])
                heading += 0.2 * math.remainder(back - heading, 2.0 * math.pi)
            pts.append(pts[-1] + self.speed * self._dt * np.array([math.cos(heading),
                                                                    math.sin(heading)]))
        self._cache[:] = pts

    def position_at(self, t_s: float) -> np.ndarray:
        u = max(t_s, 0.0) / self._dt
        i = int(u)
        if i + 1 >= len(self._cache):
            self._extend(max(2 * (i + 2), 6000))
        xy = self._cache[i] + (u - i) * (self._cache[i + 1] - self._cache[i])
        return np.array([xy[0], xy[1], self.z])


@dataclass(frozen=True, kw_only=True)
class Recorded:
    """A recorded handheld path from ``path``, linearly interpolated, time scaled by
    ``speed``; it holds its last point at the end unless ``loop`` is 1."""

    kind: ClassVar[str] = "recorded"
    path: str = ""
    tracker: str = "hand"
    speed: float = 1.0
    loop: int = 0
    dx: float = 0.0
    dy: float = 0.0
    dz: float = 0.0
    _t: np.ndarray = field(init=False, repr=False, compare=False)
    _p: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        _require(self.kind, "path", bool(self.path), "a file path", self.path)
        _require(self.kind, "speed", self.speed > 0, "> 0", self.speed)
        _require(self.kind, "loop", self.loop in (0, 1), "0 or 1", self.loop)
        t, p = load_path(Path(self.path), self.tracker)
        object.__setattr__(self, "_t", t - t[0])
        object.__setattr__(self, "_p", p + np.array([self.dx, self.dy, self.dz]))

    def position_at(self, t_s: float) -> np.ndarray:
        u = max(t_s, 0.0) * self.speed
        duration = float(self._t[-1])
        if self.loop and duration > 0:
            u = math.fmod(u, duration)
        return np.array([np.interp(u, self._t, self._p[:, k]) for k in range(3)])


@dataclass(frozen=True, kw_only=True)
class Static:
    kind: ClassVar[str] = "static"
    x: float = 1.0
    y: float = 0.0
    z: float = 0.9

    def position_at(self, t_s: float) -> np.ndarray:
        return np.array([self.x, self.y, self.z])


TARGET_KINDS: dict[str, Any] = {
    "circle": Circle, "figure8": FigureEight, "figure-eight": FigureEight,
    "random_walk": RandomWalk, "random-walk": RandomWalk, "recorded": Recorded, "static": Static,
}


def load_path(path: Path, tracker: str = "hand") -> tuple[np.ndarray, np.ndarray]:
    """``(t_s (N,), pos_m (N, 3))`` from a CSV ``t_s,x_m,y_m,z_m`` file or pose-stream lines."""
    try:
        lines = path.read_text(encoding="ascii").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise TargetSpecError(f"target 'recorded': path={str(path)!r}: cannot read: {exc}") from exc
    rows: list[tuple[float, float, float, float]] = []
    for n, line in enumerate(lines, 1):
        line = line.strip()
        if not line or line.startswith("#") or line.startswith("t_s"):
            continue
        try:
            if line.startswith("P,"):
                s = parse_line(line)
                if s.valid and s.tracker == tracker:
                    rows.append((s.t_s, *s.pos_m))
                continue
            values = [float(v) for v in line.split(",")]
            if len(values) != 4 or not all(math.isfinite(v) for v in values):
                raise ValueError("expected 4 finite numbers t_s,x_m,y_m,z_m")
            rows.append(tuple(values))  # type: ignore[arg-type]
        except (ValueError, ProtocolError) as exc:
            raise TargetSpecError(f"{path.name}:{n}: {exc}") from exc
    data = np.array(rows, dtype=np.float64).reshape(-1, 4)
    if len(data) < 2 or np.any(np.diff(data[:, 0]) <= 0):
        raise TargetSpecError(
            f"{path.name}: needs >= 2 rows with increasing t_s (got {len(data)} usable rows)"
        )
    return data[:, 0], data[:, 1:4]


def _convert(kind: str, name: str, text: str, typ: Any, valid: str) -> Any:
    try:
        if typ in ("float", float):
            value = float(text)
            if not math.isfinite(value):
                raise ValueError
            return value
        if typ in ("int", int):
            return int(text)
        return text
    except ValueError:
        raise TargetSpecError(
            f"target {kind!r}: {name}={text!r} is not a valid {typ}; parameters: {valid}"
        ) from None


def parse_target_spec(spec: str) -> Target:
    """``"circle:radius=1,period=20"`` → a :class:`Target` (see the module docstring)."""
    kind, _, rest = spec.strip().partition(":")
    cls = TARGET_KINDS.get(kind)
    if cls is None:
        raise TargetSpecError(f"unknown target kind {kind!r}; valid: {', '.join(TARGET_KINDS)}")
    params = {f.name: f for f in dataclasses.fields(cls) if f.init and not f.name.startswith("_")}
    valid = ", ".join(f"{n} (default {f.default})" for n, f in params.items())
    values: dict[str, Any] = {}
    for item in filter(None, rest.split(",")):
        name, eq, text = item.partition("=")
        name = name.strip()
        if name not in params:
            raise TargetSpecError(
                f"target {cls.kind!r}: unknown parameter {name!r}; valid: {valid}"
            )
        if not eq:
            raise TargetSpecError(f"target {cls.kind!r}: {name} needs a value ({name}=...)")
        values[name] = _convert(cls.kind, name, text.strip(), params[name].type, valid)
    return cls(**values)


# --------------------------------------------------------------------------- success metric


@dataclass(frozen=True, kw_only=True)
class ReachCriteria:
    """Success: the end effector comes within ``radius_m`` of the target no later than
    ``within_s`` after the start and (if set) never stays out longer than ``max_gap_s``."""

    radius_m: float = 0.15
    within_s: float = 5.0
    max_gap_s: float | None = None


@dataclass(frozen=True, kw_only=True)
class ReachResult:
    success: bool
    first_reach_s: float | None  # since the first sample
    fraction_within: float  # of the samples after the first reach
    mean_distance_m: float
    min_distance_m: float
    longest_gap_s: float  # longest stretch out of the radius after the first reach


def evaluate_reaching(
    t_s: np.ndarray, ee_pos_m: np.ndarray, target_pos_m: np.ndarray,
    criteria: ReachCriteria | None = None,
) -> ReachResult:
    """Score one run: ``t_s`` (T,), end-effector and target positions (T, 3), same frame."""
    c = criteria or ReachCriteria()
    t = np.asarray(t_s, dtype=np.float64)
    dist = np.linalg.norm(np.asarray(ee_pos_m) - np.asarray(target_pos_m), axis=-1)
    if t.ndim != 1 or dist.shape != t.shape or len(t) == 0:
        raise ValueError(f"t_s {t.shape}, ee/target {dist.shape}: expected (T,) and (T, 3)")
    inside = dist <= c.radius_m
    if not inside.any():
        return ReachResult(success=False, first_reach_s=None, fraction_within=0.0,
                           mean_distance_m=float(dist.mean()), min_distance_m=float(dist.min()),
                           longest_gap_s=float(t[-1] - t[0]))
    i0 = int(np.argmax(inside))
    gap = longest = 0.0
    for k in range(i0 + 1, len(t)):
        gap = 0.0 if inside[k] else gap + float(t[k] - t[k - 1])
        longest = max(longest, gap)
    first = float(t[i0] - t[0])
    ok = first <= c.within_s and (c.max_gap_s is None or longest <= c.max_gap_s)
    return ReachResult(success=bool(ok), first_reach_s=first,
                       fraction_within=float(inside[i0:].mean()),
                       mean_distance_m=float(dist.mean()), min_distance_m=float(dist.min()),
                       longest_gap_s=longest)
