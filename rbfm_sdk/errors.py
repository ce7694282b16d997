"""One exception root for the SDK, with stage-named subclasses.

Each subclass also inherits the builtin it refines, so callers can catch either
``RbfmError`` (everything from this SDK) or the builtin (``ValueError``...).
Causes are chained with ``raise ... from``.
"""

from __future__ import annotations


class RbfmError(Exception):
    """Root of every error raised by rbfm-sdk."""


class ConfigError(RbfmError, ValueError):
    """A firmware config, run config or bundle manifest is malformed."""


class CommandError(RbfmError, ValueError):
    """A joint command was refused (NaN, wrong shape, outside the joint limits)."""


class HalError(RbfmError, RuntimeError):
    """A hardware backend failed (connect, read, write)."""


class HalTimeoutError(HalError, TimeoutError):
    """A backend did not answer within its deadline."""


class BackendNotFoundError(RbfmError, KeyError):
    """No backend is registered under the requested name."""

    def __str__(self) -> str:  # KeyError quotes its message; keep it readable
        return str(self.args[0]) if self.args else ""


class BundleError(RbfmError, ValueError):
    """A model bundle is missing, corrupted or does not match the robot."""


class MotionFileError(RbfmError, ValueError):
    """A motion file cannot be read, or what it decodes to is not a plausible G1 motion
    (names the file, the frame, the field or joint, the value, the valid range and the fix)."""


class PlannerError(RbfmError, RuntimeError):
    """The planner failed (exception, timeout, non-finite output, dead worker)."""
