"""The measured state history: the last ``PREFIX_LEN`` frames, the planner's prefix."""

from __future__ import annotations

import numpy as np

from rbfm_sdk.motion import FRAME_DIM, PREFIX_LEN


class StateHistory:
    """The last ``n`` measured frames ``(n, 36)`` in a ring; until ``n`` were measured the
    oldest one is repeated."""

    def __init__(self, n: int = PREFIX_LEN) -> None:
        self._ring = np.zeros((n, FRAME_DIM))
        self._n = n
        self.count = 0

    def push(self, frame: np.ndarray) -> None:
        if self.count == 0:
            self._ring[:] = frame
        self._ring[self.count % self._n] = frame
        self.count += 1

    def snapshot(self) -> np.ndarray:
        """Oldest first (a new array: it travels to the planner)."""
        start = self.count % self._n if self.count >= self._n else 0
        if self.count < self._n:
            out = np.empty_like(self._ring)
            out[: self._n - self.count] = self._ring[0]
            out[self._n - self.count:] = self._ring[: self.count]
            return out
        return np.roll(self._ring, -start, axis=0)
