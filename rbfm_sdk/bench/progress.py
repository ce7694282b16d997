"""The bench's progress: what a share reports while its episodes run (:class:`Progress`),
and the bar the command shows (:func:`progress_bar`), both counted in thousandths of an
episode (:data:`MILLI`: integers, so the shares' updates add up exactly)."""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

MILLI = 1000  # progress counts thousandths of an episode


class Progress:
    """One engine batch's progress, sent through ``report`` with every finished episode's
    record, and in between every tenth of an episode's ticks or every 0.5 s, whichever
    comes first (so the number of updates does not depend on how fast the machine is): in
    episodes, an episode still running counted by the share of its duration stepped (at
    most 0.99 until it ends), so the bar moves between the batch's ends and its ETA is one
    of simulated time."""

    STEPS_PER_EPISODE = 10  # updates between an episode's start and its end, at least

    def __init__(self, report: Callable[[dict[str, Any]], Any], n: int,
                 ticks_per_episode: float) -> None:
        self._time = time.monotonic
        self.report, self.n, self.tpe = report, n, max(1.0, ticks_per_episode)
        self._every = max(1, int(self.tpe) // self.STEPS_PER_EPISODE)
        self.done, self.ticks, self.sent, self._last = 0, 0, 0, self._time()
        self._last_tick = 0

    def value(self) -> int:
        """Progress in thousandths of an episode (integers: they add up exactly)."""
        return MILLI * self.done + int((self.n - self.done) * MILLI
                                       * min(self.ticks / self.tpe, 0.99))

    def tick(self, ticks: int) -> None:
        self.ticks = ticks
        if ticks - self._last_tick >= self._every or self._time() - self._last >= 0.5:
            self.send()

    def send(self, **msg: Any) -> None:
        v = self.value()
        self.report({"progress": v - self.sent, **msg})
        self.sent, self._last, self._last_tick = v, self._time(), self.ticks


def progress_bar(episodes: int, file: Any = None) -> Any:
    """The bench's progress bar, counted in thousandths of an episode (:data:`MILLI`;
    ``update`` takes integers), shown in episodes (fractions: episodes under way) with the
    elapsed time and ETA, on stderr; off where that is not a terminal (``disable=None``),
    so logs of a redirected run get no bar lines."""
    import sys

    from tqdm import tqdm

    return tqdm(total=MILLI * episodes, file=file if file is not None else sys.stderr,
                disable=None, unit="episode", unit_scale=1.0 / MILLI, mininterval=0.5,
                smoothing=0.1,
                bar_format="{desc}: {percentage:3.0f}%|{bar}| {n:.1f}/{total} episodes "
                           "[{elapsed}<{remaining}]", desc="bench")
