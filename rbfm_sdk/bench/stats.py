"""95 % confidence intervals for ``rbfm-sdk bench``'s aggregates.

A bench runs few episodes (8 by default), so a rate of 7/8 says little on its own; every
aggregate goes out with its interval so that two systems are only called different when
their intervals say so.

* rates (success, falls): the Wilson score interval — unlike the normal (Wald) interval it
  stays inside [0, 1] and is not empty at 0/n or n/n, which a short bench hits often;
* means (MPJPE, smoothness, survival): Student's t interval on the episodes' values,
  ``mean ± t(1 - α/2, n - 1) · s / √n`` — deterministic (no resampling seed to record) and
  exact for normal data; with 8 episodes it is wider than a bootstrap's, which is the
  honest side to err on. It needs two values; with one (or none) there is no interval.
  The interval is symmetric, so on skewed data (one episode far off, as MPJPE often is)
  it can reach past what the metric can be; it is clipped to the metric's range
  (``low`` / ``high``: 0 for MPJPE and jerk, [0, 1] for survival).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

from scipy import stats as _stats


def _z(confidence: float) -> float:
    if not 0.0 < confidence < 1.0:
        raise ValueError(f"confidence = {confidence}: must be in (0, 1)")
    return float(_stats.norm.ppf(0.5 + confidence / 2.0))


def wilson(successes: int, n: int, confidence: float = 0.95) -> tuple[float, float] | None:
    """The Wilson score interval of ``successes`` out of ``n`` (``None`` for ``n = 0``)."""
    if n < 0 or not 0 <= successes <= max(n, 0):
        raise ValueError(f"wilson({successes}, {n}): need 0 <= successes <= n")
    if n == 0:
        return None
    z = _z(confidence)
    p = successes / n
    centre = (p + z * z / (2 * n)) / (1 + z * z / n)
    half = z / (1 + z * z / n) * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    # the interval holds p: clamped to it, as float rounding put the lower end of 0 / 125
    # at 1.7e-18 (a negative error bar in the plot)
    return min(max(0.0, centre - half), p), max(min(1.0, centre + half), p)


def t_interval(values: Sequence[float], confidence: float = 0.95, *,
               low: float | None = None,
               high: float | None = None) -> tuple[float, float] | None:
    """Student's t interval of the mean of ``values`` (``None`` for fewer than two),
    clipped to ``[low, high]`` where given (the range the metric can take)."""
    _z(confidence)
    n = len(values)
    if n < 2:
        return None
    mean = math.fsum(values) / n
    sd = math.sqrt(math.fsum((v - mean) ** 2 for v in values) / (n - 1))
    half = float(_stats.t.ppf(0.5 + confidence / 2.0, n - 1)) * sd / math.sqrt(n)
    lo, hi = mean - half, mean + half
    if low is not None:
        lo = max(lo, low)
    if high is not None:
        hi = min(hi, high)
    return lo, hi


def with_interval(aggregate: dict[str, Any], key: str, fmt: str) -> str:
    """``aggregate[key]`` formatted with ``fmt`` and its ``key_ci`` interval in brackets
    (``"-"`` for a metric no episode had): one cell of a bench's ``table.md``."""
    v, ci = aggregate[key], aggregate.get(key + "_ci")
    if v is None:
        return "-"
    return format(v, fmt) + ("" if ci is None else
                             f" [{format(ci[0], fmt)}, {format(ci[1], fmt)}]")
