"""Field checks for the config dataclasses' ``__post_init__``.

Every failure is a :class:`FieldError`, a :class:`~rbfm_sdk.errors.ConfigError` that names
the field, the value and the valid range, and keeps them apart so that the command line can
say the same with the flag's name instead of the field's. Numbers must be finite (NaN and
±inf never pass a range check) and integers may not be booleans."""

from __future__ import annotations

import math
import numbers
from typing import Any

from rbfm_sdk.errors import ConfigError

#: the longest run or stand (s): each tick preallocates ~0.9 kB of telemetry, so a day is
#: ~4 GB; here, not in the configs' modules, so that the CLI's parser imports no physics
MAX_DURATION_S = 86400.0


class FieldError(ConfigError):
    """``owner.field = value: valid`` (``owner`` the config class, ``valid`` the rule)."""

    def __init__(self, owner: str, field: str, value: Any, valid: str) -> None:
        self.owner, self.field, self.value, self.valid = owner, field, value, valid
        super().__init__(f"{owner}.{field} = {value!r}: {valid}")

    def __reduce__(self) -> Any:  # picklable across worker processes
        return (type(self), (self.owner, self.field, self.value, self.valid))

    @property
    def qualname(self) -> str:
        return f"{self.owner}.{self.field}"


def range_text(lo: float | None, hi: float | None, lo_open: bool = False,
               hi_open: bool = False) -> str:
    """``"> 0"``, ``">= 1"``, ``"in [1, 99]"``, ``"in (0, 50]"``."""
    if lo is not None and hi is not None:
        return f"in {'(' if lo_open else '['}{_num(lo)}, {_num(hi)}{')' if hi_open else ']'}"
    if lo is not None:
        return f"{'>' if lo_open else '>='} {_num(lo)}"
    if hi is not None:
        return f"{'<' if hi_open else '<='} {_num(hi)}"
    return ""


def _num(x: float) -> str:
    """``4294967295`` for an integer bound, ``0.5`` / ``1e-06`` otherwise."""
    return str(int(x)) if float(x).is_integer() and abs(x) < 1e16 else f"{x:g}"


def _within(x: float, lo: float | None, hi: float | None, lo_open: bool, hi_open: bool) -> bool:
    return ((lo is None or (x > lo if lo_open else x >= lo))
            and (hi is None or (x < hi if hi_open else x <= hi)))


def real(owner: str, field: str, value: Any, *, lo: float | None = None,
         hi: float | None = None, lo_open: bool = False, hi_open: bool = False) -> float:
    """``value`` as a finite float within the range, else :class:`FieldError`."""
    rule = " ".join(filter(None, ("must be a finite number", range_text(lo, hi, lo_open,
                                                                        hi_open))))
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise FieldError(owner, field, value, rule)
    x = float(value)
    if not (math.isfinite(x) and _within(x, lo, hi, lo_open, hi_open)):
        raise FieldError(owner, field, value, rule)
    return x


def integer(owner: str, field: str, value: Any, *, lo: int | None = None,
            hi: int | None = None) -> int:
    """``value`` as an int within ``[lo, hi]``, else :class:`FieldError`."""
    rule = " ".join(filter(None, ("must be an integer", range_text(lo, hi))))
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise FieldError(owner, field, value, rule)
    if not _within(int(value), lo, hi, False, False):
        raise FieldError(owner, field, value, rule)
    return int(value)


def flag(owner: str, field: str, value: Any) -> bool:
    """``value`` if it is a bool, else :class:`FieldError`."""
    if not isinstance(value, bool):
        raise FieldError(owner, field, value, "must be True or False")
    return value


def choice(owner: str, field: str, value: Any, valid: tuple[str, ...]) -> str:
    """``value`` if it is one of ``valid``, else :class:`FieldError` listing them."""
    if value not in valid:
        raise FieldError(owner, field, value, "valid: " + ", ".join(repr(v) for v in valid))
    return str(value)
