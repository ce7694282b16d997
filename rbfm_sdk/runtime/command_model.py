"""What a command is: :class:`Command`, its valid ranges, and the ``--script`` schedule.

A command sets (or clears) the planner's text condition, its target, or a velocity policy's
``cmd_vel``, or asks the run to stop. A text command carries its embedding once the
command side has encoded it (:mod:`rbfm_sdk.runtime.command_text`): the planner never
encodes on its own path.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from rbfm_sdk.errors import ConfigError

MAX_TEXT_LEN = 500
TARGET_MAX_M = 100.0  # |x|, |y|, |z| of a target (m, world)
CMD_VEL_MAX = 5.0  # |vx|, |vy| (m/s), |wz| (rad/s)


@dataclass(frozen=True, kw_only=True)
class Command:
    """One accepted command. ``None`` fields leave that part unchanged unless ``clear``
    names it. ``text_emb``: the embedding of ``text`` ``(D,)`` float32, read-only (``None``
    until encoded)."""

    text: str | None = None
    target_w: tuple[float, float, float] | None = None
    cmd_vel: tuple[float, float, float] | None = None  # [vx, vy, wz] heading frame
    clear: tuple[str, ...] = ()
    stop: bool = False
    received_s: float = 0.0  # time.monotonic() on arrival
    source: str = "cli"
    text_emb: np.ndarray | None = field(default=None, compare=False, repr=False)

    @property
    def changes(self) -> bool:
        """Whether applying it changes the command (a lone stop does not)."""
        return (self.text is not None or self.target_w is not None
                or self.cmd_vel is not None or bool(self.clear))


def command_fields(cmd: Command, *, live: bool) -> dict[str, Any]:
    """``cmd`` as the ``applied`` entry of a ``command`` event (JSON): what it set, cleared or
    asked, and whether it came live (socket, replay) or from the script."""
    return {"live": live, "text": cmd.text,
            "target": None if cmd.target_w is None else list(cmd.target_w),
            "cmd_vel": None if cmd.cmd_vel is None else list(cmd.cmd_vel),
            "clear": list(cmd.clear), "stop": cmd.stop}


def command_from_fields(d: dict[str, Any]) -> Command:
    """The inverse of :func:`command_fields` (``rbfm-sdk replay``)."""
    target, vel = d.get("target"), d.get("cmd_vel")
    return Command(text=d.get("text"),
                   target_w=None if target is None else (target[0], target[1], target[2]),
                   cmd_vel=None if vel is None else (vel[0], vel[1], vel[2]),
                   clear=tuple(d.get("clear") or ()), stop=bool(d.get("stop", False)),
                   source="replay")


def parse_script(script: str) -> list[tuple[float, Command]]:
    """``"T:text;T:cmd_vel=VX,VY,WZ"`` → sorted ``[(t_s, Command)]``; errors name the bad
    entry."""
    out = []
    for i, entry in enumerate(p.strip() for p in script.split(";")):
        if not entry:
            continue
        t, sep, text = entry.partition(":")
        try:
            t_s = float(t)
        except ValueError:
            t_s = math.nan
        if not sep or not text.strip() or not math.isfinite(t_s) or t_s < 0:
            raise ConfigError(f"--script entry {i} {entry!r}: expected 'SECONDS:text' or "
                              f"'SECONDS:cmd_vel=VX,VY,WZ' with SECONDS >= 0, e.g. "
                              f"'0:walk forward;5:turn left'")
        text = text.strip()
        if text.startswith("cmd_vel="):
            try:
                vel = parse_cmd_vel(text.removeprefix("cmd_vel="))
            except ConfigError as exc:
                raise ConfigError(f"--script entry {i} {entry!r}: {exc}") from None
            out.append((t_s, Command(cmd_vel=vel)))
        else:
            out.append((t_s, Command(text=text)))
    return sorted(out, key=lambda e: e[0])


def parse_cmd_vel(spec: str) -> tuple[float, float, float]:
    """``"VX,VY,WZ"`` (m/s, m/s, rad/s, heading frame) → a tuple of three finite floats."""
    try:
        values = tuple(float(v) for v in spec.split(","))
    except ValueError:
        values = ()
    if len(values) != 3 or not all(math.isfinite(v) and abs(v) <= CMD_VEL_MAX for v in values):
        raise ConfigError(f"cmd_vel {spec!r}: expected VX,VY,WZ (three finite numbers in "
                          f"[-{CMD_VEL_MAX:g}, {CMD_VEL_MAX:g}]: m/s, m/s, rad/s), e.g. 0.5,0,0")
    return values[0], values[1], values[2]
