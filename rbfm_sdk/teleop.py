"""Keyboard teleoperation of a running ``rbfm-sdk run``: keys → command messages.

The key map is pure (no terminal, no socket), so it is tested on its own;
:mod:`rbfm_sdk.commands.teleop` reads the keys from a terminal and sends each message through
the run's command socket (:func:`rbfm_sdk.runtime.commands.send_command`), the same channel
``rbfm-sdk send`` uses. Two modes:

- ``text`` (a planner run): each key sends a preset text command (``w`` "walk forward", …).
- ``velocity`` (a ``--policy`` run): keys step a velocity command ``[vx, vy, wz]``
  (heading frame) by :attr:`Teleop.step`, clamped to the channel's range.

In both, ``space`` stands still (the text "stand still", or a zero velocity) and ``x`` stops
the run: the supervisor ramps to the default pose and damps. Leaving teleop (``Esc``,
``Ctrl-C``, ``Ctrl-D``) sends nothing: the robot keeps its last command.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.runtime.commands import CMD_VEL_MAX

TEXT_KEYS: dict[str, str] = {
    "w": "walk forward", "s": "walk backward", "a": "walk to the left",
    "d": "walk to the right", "q": "turn left", "e": "turn right", " ": "stand still",
    "1": "wave right hand", "2": "wave left hand", "3": "raise both arms", "4": "squat down",
    "5": "bow",
}
# velocity mode: key -> (axis of [vx, vy, wz], sign)
VELOCITY_KEYS: dict[str, tuple[int, float]] = {
    "w": (0, 1.0), "s": (0, -1.0), "a": (1, 1.0), "d": (1, -1.0), "q": (2, 1.0),
    "e": (2, -1.0),
}
STOP_KEY = "x"
QUIT_KEYS = frozenset({"\x1b", "\x03", "\x04"})  # Esc, Ctrl-C, Ctrl-D
MODES = ("text", "velocity")


@dataclass
class Teleop:
    """The key map of one teleop session. :meth:`message` gives what a key sends (``None``:
    nothing); ``velocity`` is the velocity mode's current command."""

    mode: str = "text"
    step: float = 0.1  # velocity mode: m/s (vx, vy) or rad/s (wz) a key press
    texts: dict[str, str] = field(default_factory=lambda: dict(TEXT_KEYS))
    velocity: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])

    def __post_init__(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"--mode {self.mode!r}: valid: {', '.join(MODES)}")
        if not 0.0 < self.step <= CMD_VEL_MAX:
            raise ConfigError(f"--step {self.step}: must be in (0, {CMD_VEL_MAX}] "
                              "(m/s or rad/s a key press)")

    def message(self, key: str) -> dict[str, Any] | None:
        """The command message ``key`` sends, or ``None`` for a key that sends nothing."""
        if key == STOP_KEY:
            return {"stop": True}
        if self.mode == "text":
            text = self.texts.get(key)
            return None if text is None else {"text": text}
        if key == " ":
            self.velocity = [0.0, 0.0, 0.0]
        elif key in VELOCITY_KEYS:
            axis, sign = VELOCITY_KEYS[key]
            v = round(self.velocity[axis] + sign * self.step, 6)
            self.velocity[axis] = max(-CMD_VEL_MAX, min(CMD_VEL_MAX, v))
        else:
            return None
        return {"cmd_vel": list(self.velocity)}

    def help(self) -> str:
        """The key map, one line per key."""
        lines = [f"rbfm-sdk teleop ({self.mode} mode)"]
        if self.mode == "text":
            lines += [f"  {_name(k)}  {t}" for k, t in self.texts.items()]
        else:
            lines += ["  w/s  vx +/-", "  a/d  vy +/-", "  q/e  wz +/-",
                      "  space  zero velocity"]
        lines += ["  x  stop the run (ramp to the default pose, then damp)",
                  "  Esc / Ctrl-C  leave teleop (the robot keeps its last command)"]
        return "\n".join(lines)


def parse_preset(spec: str) -> tuple[str, str]:
    """``"KEY=TEXT"`` (``--preset``) → ``(key, text)``; the key one printable character, not
    one of the reserved keys."""
    key, sep, text = spec.partition("=")
    if not sep or len(key) != 1 or not key.isprintable() or not text.strip():
        raise ConfigError(f"--preset {spec!r}: expected KEY=TEXT with KEY one character, "
                          "e.g. '6=walk in a circle'")
    if key == STOP_KEY:
        raise ConfigError(f"--preset {spec!r}: {STOP_KEY!r} is the stop key")
    return key, text.strip()


def _name(key: str) -> str:
    return "space" if key == " " else key
