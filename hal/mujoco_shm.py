"""The emulator process's shared-memory transport: one block, two regions, each a
:class:`Seqlock`.

The block is ``[header: int64 × 8][state: float64 × n_state][command: float64 × 5 × n]``.
The child writes the state region after every physics step (``[stamp_s, raw sample…, motor
temperature…]``); the loop's side writes the command region (``q, dq, kp, kd, tau_ff`` in
SDK order, :data:`CMD_FIELDS`) on every tick. Each region has one writer and one reader and
its own sequence counter in the header, so a read never sees a torn array and neither side
ever waits for the other.

Memory order: the seqlock relies on the stores of one side becoming visible in program order
to the other, which x86-64 guarantees (TSO); numpy and CPython put no fence between them, so
on a weakly ordered CPU (aarch64) a torn read is unlikely but not excluded.
"""

from __future__ import annotations

from typing import Any

import numpy as np

CMD_FIELDS = ("q_rad", "dq_rad_s", "kp_nm_per_rad", "kd_nm_s_per_rad", "tau_ff_nm")
_HEADER = 8  # int64 words: [state seq, command seq, …spare]
_STATE_SEQ, _CMD_SEQ = 0, 1


class Seqlock:
    """A region of shared memory written by one side and read by the other under a
    sequence counter: the writer makes the counter odd, writes, makes it even; a reader
    copies and retries if the counter was odd or moved meanwhile."""

    def __init__(self, seq: np.ndarray, index: int, data: np.ndarray) -> None:
        self._seq, self._index = seq, index
        self.data = data  # the region itself (flat float64): read it only through read()

    @property
    def count(self) -> int:
        """The sequence counter: even between writes, ``2 × writes`` so far."""
        return int(self._seq[self._index])

    def write(self, *parts: float | np.ndarray) -> None:
        """Publish ``parts`` laid end to end from the region's start, as one sample."""
        seq, i, out = self._seq, self._index, self.data
        seq[i] += 1  # odd: writing
        at = 0
        for part in parts:
            k = np.size(part)
            out[at:at + k] = part
            at += k
        seq[i] += 1  # even: complete

    def read(self, tries: int, unless: int) -> tuple[int, np.ndarray] | None:
        """``(count, a new copy of the region)`` of a complete sample, or ``None`` when the
        counter is still ``unless`` (nothing new: no copy) or the writer was mid-write on
        each of ``tries`` attempts."""
        seq, i = self._seq, self._index
        for _ in range(tries):
            s = int(seq[i])
            if s == unless:
                return None
            if s & 1:
                continue
            snap = self.data.copy()  # the one copy out of shared memory
            if int(seq[i]) == s:
                return s, snap
        return None


class EmulatorBlock:
    """The two regions on a shared-memory buffer ``buf`` (:func:`block_size` bytes)."""

    def __init__(self, buf: Any, n_state: int, n_joints: int) -> None:
        self._seq = np.ndarray((_HEADER,), dtype=np.int64, buffer=buf)
        state = np.ndarray((n_state,), dtype=np.float64, buffer=buf, offset=8 * _HEADER)
        cmd = np.ndarray((len(CMD_FIELDS) * n_joints,), dtype=np.float64, buffer=buf,
                         offset=8 * (_HEADER + n_state))
        self.state = Seqlock(self._seq, _STATE_SEQ, state)
        self.command = Seqlock(self._seq, _CMD_SEQ, cmd)

    def clear(self) -> None:
        """Both counters to zero: nothing written yet."""
        self._seq[:] = 0


def block_size(n_state: int, n_joints: int) -> int:
    return 8 * (_HEADER + n_state + len(CMD_FIELDS) * n_joints)
