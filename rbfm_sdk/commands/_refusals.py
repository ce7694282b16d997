"""Refusing bad command-line input before anything acts (no model loaded, no robot started).

Three kinds of check, each failure one line naming the flag and the valid range:

* argparse ``type=`` functions (:func:`port`, :func:`rt_priority`, :func:`latency_ticks`,
  :func:`positive`) for what the flag alone decides;
* :func:`flags_named`, which turns a config's :class:`~rbfm_sdk.config_checks.FieldError`
  (the config dataclasses are the one place their ranges are written) into an error naming
  the flag that set the field;
* checks that need several flags or the robot's model: :func:`push_from_spec` and
  :func:`check_push_bodies`, :func:`check_script`, :func:`check_target_bounds`,
  :func:`check_writable_dir`.
"""

from __future__ import annotations

import argparse
import contextlib
import difflib
import functools
import math
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any, TypeVar

from rbfm_sdk.config_checks import FieldError
from rbfm_sdk.errors import ConfigError

T = TypeVar("T")

PORT_MAX = 65535
RT_PRIORITY_MAX = 99
#: a target path is checked at this many times over its first TARGET_CHECK_S of the run
TARGET_CHECK_POINTS = 200
TARGET_CHECK_S = 120.0


def arg_type(fn: Callable[[str], T]) -> Callable[[str], T]:
    """An argparse ``type=`` from ``fn(text)``: its :class:`ConfigError` (or ``ValueError``)
    message becomes argparse's error for the flag (argparse would otherwise say only
    "invalid <name> value")."""

    @functools.wraps(fn)
    def convert(text: str) -> T:
        try:
            return fn(text)
        except ValueError as exc:
            raise argparse.ArgumentTypeError(f"{text!r}: {exc}") from None

    return convert


def _int(text: str, lo: int, hi: int, what: str = "") -> int:
    try:
        value = int(text)
    except ValueError:
        value = None
    if value is None or not lo <= value <= hi:
        raise ValueError(f"must be an integer in [{lo}, {hi}]{what}")
    return value


@arg_type
def port(text: str) -> int:
    """A TCP port: an integer in [0, 65535] (0: any free port)."""
    return _int(text, 0, PORT_MAX, " (0: any free port)")


@arg_type
def rt_priority(text: str) -> int:
    """A SCHED_FIFO priority in [1, 99], or 0 (normal scheduling)."""
    return _int(text, 0, RT_PRIORITY_MAX, " (0: normal scheduling)")


@arg_type
def latency_ticks(text: str) -> int | None:
    """``N`` ticks (an integer >= 1) or ``measured`` (``None``)."""
    if text == "measured":
        return None
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise ValueError("must be an integer >= 1 (ticks) or 'measured'")
    return value


def positive(hi: float, unit: str) -> Callable[[str], float]:
    """A ``type=`` for a finite number in (0, ``hi``] (``unit`` for the message)."""

    @arg_type
    def number(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            value = math.nan
        if not (math.isfinite(value) and 0 < value <= hi):
            raise ValueError(f"must be a finite number in (0, {hi:g}] {unit}")
        return value

    number.__name__ = f"positive_{unit}"
    return number


@contextlib.contextmanager
def flags_named(flags: Mapping[str, str]) -> Iterator[None]:
    """Re-raise a config's :class:`FieldError` for a field in ``flags`` (``"Class.field"`` →
    ``"--flag"``) as a :class:`ConfigError` naming the flag, the value and the range."""
    try:
        yield
    except FieldError as exc:
        flag = flags.get(exc.qualname)
        if flag is None:
            raise
        raise ConfigError(f"{flag} {exc.value!r}: {exc.valid}") from None


def push_from_spec(spec: str, run_s: float) -> Any:
    """``T[:BODY[:FX,FY,FZ[:DUR]]]`` → :class:`~rbfm_sdk.runtime.run_config.Push`, its time
    within the run's ``run_s``; errors name the spec and the bad part."""
    from rbfm_sdk.runtime.run_config import Push

    parts = spec.split(":")
    try:
        t = float(parts[0])
        body = parts[1] if len(parts) > 1 and parts[1] else "torso_link"
        force = tuple(float(v) for v in parts[2].split(",")) if len(parts) > 2 else (100.0, 0, 0)
        dur = float(parts[3]) if len(parts) > 3 else 0.1
        if len(force) != 3 or len(parts) > 4:
            raise ValueError
    except (ValueError, IndexError):
        raise ConfigError(f"--push {spec!r}: expected T[:BODY[:FX,FY,FZ[:DUR]]], "
                          f"e.g. 3:torso_link:100,0,0:0.1") from None
    try:
        push = Push(t_s=t, body=body, force_n=force, duration_s=dur)
    except FieldError as exc:
        unit = " s" if exc.field in ("t_s", "duration_s") else ""
        raise ConfigError(f"--push {spec!r}: {exc.field} = {exc.value!r}: {exc.valid}{unit}"
                          ) from None
    if not push.t_s < run_s:
        raise ConfigError(f"--push {spec!r}: t_s = {t!r}: must be within the run, "
                          f"[0, {run_s:g}) s (--duration)")
    return push


def check_script(script: str, run_s: float) -> None:
    """``--script``: well formed (errors name the entry), every entry within the run."""
    from rbfm_sdk.runtime.commands import parse_script

    for t_s, _ in parse_script(script):
        if not t_s < run_s:
            raise ConfigError(f"--script {script!r}: an entry at {t_s:g} s: must be within the "
                              f"run, [0, {run_s:g}) s (--duration)")


def pushable_bodies(hal: str, hal_options: Mapping[str, Any]) -> tuple[str, ...] | None:
    """The bodies a push may act on with this backend (the emulator's body table), or
    ``None`` when the backend cannot push."""
    from rbfm_sdk.g1_model import DEFAULT_BODIES, load_body_table
    from rbfm_sdk.hal import backend_class

    if not callable(getattr(backend_class(hal), "push", None)):
        return None
    table = load_body_table(hal_options.get("body_table", DEFAULT_BODIES))
    return tuple(b.name for b in table.bodies)


def check_push_bodies(pushes: Sequence[Any], specs: Sequence[str], hal: str,
                      hal_options: Mapping[str, Any]) -> None:
    """Each push's body exists in the robot model the backend simulates."""
    if not pushes:
        return
    bodies = pushable_bodies(hal, hal_options)
    if bodies is None:
        raise ConfigError(f"--push: backend {hal!r} cannot push (pushes are applied by the "
                          f"emulator: --hal mujoco)")
    for push, spec in zip(pushes, specs, strict=True):
        if push.body not in bodies:
            close = difflib.get_close_matches(push.body, bodies, n=3, cutoff=0.6)
            hint = (f"did you mean {', '.join(close)}?" if close
                    else f"valid: {', '.join(bodies)}")
            raise ConfigError(f"--push {spec!r}: no body {push.body!r} in the robot's "
                              f"model; {hint}")


def check_target_bounds(spec: str, run_s: float, bound_m: float) -> None:
    """The target path of ``spec`` stays within ±``bound_m`` on every axis (the command
    channel's bound), checked at :data:`TARGET_CHECK_POINTS` times of the run."""
    from rbfm_sdk.localization.targets import parse_target_spec

    path = parse_target_spec(spec)  # malformed specs were refused by the reaching config
    horizon = min(run_s, TARGET_CHECK_S)
    for i in range(TARGET_CHECK_POINTS):
        t = horizon * i / (TARGET_CHECK_POINTS - 1)
        p = [float(v) for v in path.position_at(t)]
        if not all(math.isfinite(v) and abs(v) <= bound_m for v in p):
            where = ", ".join(f"{v:.6g}" for v in p)
            raise ConfigError(f"--target {spec!r}: at {t:.3g} s the target is at ({where}) m: "
                              f"each coordinate must be finite and within ±{bound_m:g} m "
                              f"(the command channel's bound)")


def check_writable_dir(path: str | os.PathLike[str], flag: str) -> None:
    """``path`` is, or can be made, a writable directory; nothing is left behind (the
    directories made to find out are removed again)."""
    target = Path(path)
    made: list[Path] = []
    try:
        missing = [p for p in (target, *target.parents) if not p.exists()]
        for p in reversed(missing):
            p.mkdir()
            made.append(p)
        if not target.is_dir():
            raise ConfigError(f"{flag} {str(path)!r}: not a directory")
        fd, probe = tempfile.mkstemp(dir=target, prefix=".rbfm-write-probe-")
        os.close(fd)
        os.unlink(probe)
    except OSError as exc:
        raise ConfigError(f"{flag} {str(path)!r}: cannot write a run directory there "
                          f"({exc.strerror or exc})") from None
    finally:
        for p in reversed(made):
            with contextlib.suppress(OSError):
                p.rmdir()
