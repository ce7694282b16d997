"""The chunk buffer: planned reference frames keyed by absolute tick, and their ensembling.

Each planner reply is a chunk of frames for ticks ``k0+1 … k0+40`` (world frame, 36-dim
layout of :mod:`rbfm_sdk.motion`). Replanning starts before the previous chunk is used up,
so a tick can be covered by several predictions; the reference for the tick blends them
(paper §3.2 "Temporal Ensembling and Spatial Alignment"):

* ``act`` — ACT temporal ensembling: weights ``exp(−m·i)`` over the predictions covering
  the tick, ``i = 0`` the oldest, normalised (``m > 0``: older predictions weigh more);
* ``crossfade`` — linear fade from the previous prediction to the newest one over the
  overlap (at most ``crossfade_ticks``), as SONIC does;
* ``latest`` — the newest prediction only.

Joint angles and root positions are averaged; root quaternions are sign-aligned and
normalised (:func:`rbfm_sdk.math3d.weighted_mean`).

Frames for ticks already executed when a chunk arrives are dropped and counted; a tick's
reference only ever uses predictions stored for that same tick. Storage is a ring of
preallocated slots (no allocation per tick beyond small numpy temporaries).

Replanning seams: where an insert stores its first frame on a tick that an earlier
prediction already covers, :attr:`ChunkBuffer.on_seam` (``None`` by default: nothing is
done) is called with that tick, the new chunk's frame and the previous newest prediction
for it — the pair of the paper's replanning smoothness (§4 "Evaluation & Metrics": the
root-relative MPJPE of the first frame across replanning cycles), which ``rbfm-sdk bench``
collects (:mod:`rbfm_sdk.bench.engine`). Only inserts (replans) do this, never a tick.
The previous prediction is the one planned, before any bounded seam (below) edited it, so
that the pair stays the planner's own.

Bounded seams: a chunk whose first frame disagrees with the reference by more than the
ensemble can blend in within :class:`~rbfm_sdk.runtime.transitions.TransitionConfig`'s
velocity bound (after a command change the demo planner's first frame can be 2.4 rad
off) is stored with its first frames replaced by a jerk-limited transition from the
reference's state at the seam (:class:`~rbfm_sdk.runtime.transitions.SeamLimiter`); it
then replaces the older predictions at its ticks (their blend is in the transition's start:
the joints from the reference's own position, velocity and acceleration; the root
crossfaded as the ensemble would). ``EnsembleConfig.transition = None`` turns it off.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from rbfm_sdk import config_checks as check
from rbfm_sdk import math3d
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import FRAME_DIM, JOINTS, ROOT_POS, ROOT_QUAT
from rbfm_sdk.runtime.transitions import SeamLimiter, TransitionConfig


class EnsembleMode(enum.StrEnum):
    ACT = "act"
    CROSSFADE = "crossfade"
    LATEST = "latest"


#: bounds of :class:`EnsembleConfig` (``exp(ACT_M_MAX * (MAX_PREDICTIONS_MAX - 1))`` is finite)
ACT_M_MAX = 10.0
MAX_PREDICTIONS_MAX = 64


@dataclass(frozen=True, kw_only=True)
class EnsembleConfig:
    """``act_m``: the ACT decay ``m`` (ACT's own default 0.01). ``crossfade_ticks``: the
    longest crossfade (SONIC fades over 8 frames). ``max_predictions``: predictions kept per
    tick (the oldest is evicted beyond it).

    The default is ``crossfade``: with the demo planner and the feed-forward tracker (its
    iteration-20 checkpoint) in closed loop (``rbfm-sdk run --hal mujoco --lockstep
    --duration 10 --seed 0|1|2 --ensemble MODE`` on "wave right hand", "stand still", "raise
    both arms", "squat down", "bow") it stayed up in 11 of 15 runs against 7 of 15 with
    ``act``. (Why, as we read it: with ``m = 0.01`` ACT's weights are nearly uniform, so the
    first tick a new chunk covers moves by about half of its disagreement with the old one,
    and the tracker's feed-forward differentiates the reference twice.)

    ``transition``: the bounds of a seam the ensemble cannot absorb (see the module
    docstring); ``None``: every seam blended as it comes (the wave → raise switch then
    faults the demo robot)."""

    mode: EnsembleMode = EnsembleMode.CROSSFADE
    act_m: float = 0.01
    crossfade_ticks: int = 8
    max_predictions: int = 4
    transition: TransitionConfig | None = field(default_factory=TransitionConfig)

    def __post_init__(self) -> None:
        name = "EnsembleConfig"
        object.__setattr__(self, "mode", EnsembleMode(
            check.choice(name, "mode", self.mode, tuple(m.value for m in EnsembleMode))))
        # |m| and the predictions per tick bounded so that exp(|m|·i) stays finite
        check.real(name, "act_m", self.act_m, lo=-ACT_M_MAX, hi=ACT_M_MAX)
        check.integer(name, "crossfade_ticks", self.crossfade_ticks, lo=1)
        check.integer(name, "max_predictions", self.max_predictions, lo=1,
                      hi=MAX_PREDICTIONS_MAX)
        if self.transition is not None and not isinstance(self.transition, TransitionConfig):
            raise ConfigError(f"{name}.transition = {self.transition!r}: must be a "
                              f"TransitionConfig or None")


def act_weights(n: int, m: float, out: np.ndarray | None = None) -> np.ndarray:
    """ACT weights over ``n`` predictions, ``i = 0`` the oldest: ``exp(−m·i) / Σ``."""
    w = np.exp(-m * np.arange(n, dtype=np.float64)) if out is None else out[:n]
    if out is not None:
        np.multiply(np.arange(n, dtype=np.float64), -m, out=w)
        np.exp(w, out=w)
    w /= w.sum()
    return w


@dataclass(frozen=True, kw_only=True)
class InsertResult:
    """What :meth:`ChunkBuffer.insert` did with a chunk."""

    used: int  # frames stored
    dropped_late: int  # frames for ticks already executed (the chunk arrived late)
    overlapped: int  # stored frames that blend with an earlier prediction
    evicted: int  # older predictions pushed out by max_predictions
    transition: int = 0  # frames replaced by a bounded seam transition (0: none needed)


class ChunkBuffer:
    """Reference frames keyed by absolute tick (see the module docstring).

    ``capacity`` ticks of ring storage must exceed the chunk length plus the tracker's
    look-ahead. ``executed`` is the last tick whose reference was taken; inserts never
    touch it or anything before it. ``revision`` changes with every insert and clear, and
    only then: a window read twice at one revision is the same frames (the control loop
    reads the next tick's window ahead, after a tick's command is written).
    """

    def __init__(self, config: EnsembleConfig | None = None, *, capacity: int = 256) -> None:
        self.config = config if config is not None else EnsembleConfig()
        c, p = capacity, self.config.max_predictions
        self.capacity = c
        self._slot_tick = np.full(c, -1, dtype=np.int64)
        self._n = np.zeros(c, dtype=np.int64)
        self._preds = np.zeros((c, p, FRAME_DIM))
        self._raw = np.zeros((c, p, FRAME_DIM))  # as planned (before a bounded seam's edit)
        self._pred_chunk = np.zeros((c, p), dtype=np.int64)  # chunk serial per prediction
        self._chunk_first: dict[int, int] = {}  # serial -> first stored tick
        self._chunk_fade: dict[int, int] = {}  # serial -> crossfade length (ticks)
        self._chunk_tag: dict[int, int] = {}  # serial -> caller's tag (e.g. command seq)
        self._serial = 0
        self._w = np.zeros(p)
        self.last_tick = -1  # newest tick covered by any stored frame
        self.executed = -1
        self.used_tag = -1  # tag of the newest prediction in the last frame() result
        self.used_n = 0  # predictions blended in the last frame() result
        self.revision = 0  # counts inserts and clears: equal revisions, equal frames
        # on_seam(tick, new_frame, previous_frame): see the module docstring; the arrays are
        # the caller's chunk row and a scratch row of this buffer (copy what you keep)
        self.on_seam: Callable[[int, np.ndarray, np.ndarray], None] | None = None
        self._seam_prev = np.zeros(FRAME_DIM)
        # bounded seams: the last three taken joint frames (by tick % 3) and their ticks,
        # the old blend over a new chunk's ticks, and the transition's scratch rows
        t = self.config.transition
        self._limiter = None if t is None else SeamLimiter(JOINTS.stop - JOINTS.start, t)
        self._taken_q = np.zeros((3, JOINTS.stop - JOINTS.start))
        self._taken_tick = np.full(3, -1, dtype=np.int64)
        self._old = np.zeros((c, FRAME_DIM))
        self._old_n = np.zeros(c, dtype=np.int64)
        self._trans = np.zeros((c, JOINTS.stop - JOINTS.start))
        self._chunk = np.zeros((c, FRAME_DIM))
        self.transitions = 0  # seams replaced by a bounded transition
        self.transition_failures = 0  # seams ruckig could not plan (blended as they came)

    # ------------------------------------------------------------------ writing

    def insert(self, frames_w: np.ndarray, first_tick: int, now_tick: int, tag: int = 0
               ) -> InsertResult:
        """Store ``frames_w`` ``(T, 36)`` for ticks ``first_tick …``; frames for ticks
        before ``now_tick`` (already executed, or being executed) are dropped."""
        frames_w = np.asarray(frames_w, dtype=np.float64)
        self.revision += 1
        if frames_w.ndim != 2 or frames_w.shape[1] != FRAME_DIM:
            raise ValueError(f"chunk: shape {frames_w.shape}, expected (T, {FRAME_DIM})")
        if frames_w.shape[0] + 1 >= self.capacity:
            raise ValueError(f"chunk of {frames_w.shape[0]} frames exceeds capacity")
        start = max(first_tick, now_tick, self.executed + 1)
        dropped = start - first_tick
        source = frames_w
        replaced = self._bounded(frames_w, first_tick, start, tag)
        if replaced:
            source = self._chunk[: frames_w.shape[0]]
        serial = self._new_serial(start, tag)
        overlapped = evicted = 0
        seam = False
        for k in range(start, first_tick + frames_w.shape[0]):
            s = k % self.capacity
            if self._slot_tick[s] != k:
                self._slot_tick[s] = k
                self._n[s] = 0
            n = int(self._n[s])
            if replaced and n > 0:  # the transition holds the older predictions' blend
                if k == start and self.on_seam is not None:
                    self._seam_prev[:] = self._raw[s, n - 1]
                    seam = True
                overlapped += 1
                self._n[s] = n = 0
            if n > 0:
                overlapped += 1
                if k == start and self.on_seam is not None:
                    self._seam_prev[:] = self._raw[s, n - 1]  # before any eviction shift
                    seam = True
            if n == self.config.max_predictions:
                self._preds[s, :-1] = self._preds[s, 1:]
                self._raw[s, :-1] = self._raw[s, 1:]
                self._pred_chunk[s, :-1] = self._pred_chunk[s, 1:]
                n -= 1
                evicted += 1
            self._preds[s, n] = source[k - first_tick]
            self._raw[s, n] = frames_w[k - first_tick]
            self._pred_chunk[s, n] = serial
            self._n[s] = n + 1
        used = max(0, first_tick + frames_w.shape[0] - start)
        self._chunk_fade[serial] = max(1, min(self.config.crossfade_ticks, overlapped))
        if used:
            self.last_tick = max(self.last_tick, first_tick + frames_w.shape[0] - 1)
        if seam and self.on_seam is not None:
            self.on_seam(start, frames_w[start - first_tick], self._seam_prev)
        return InsertResult(used=used, dropped_late=min(dropped, frames_w.shape[0]),
                            overlapped=overlapped, evicted=evicted, transition=replaced)

    def _bounded(self, frames_w: np.ndarray, first_tick: int, start: int, tag: int) -> int:
        """Where the chunk's seam at ``start`` needs a transition (see the module
        docstring; a chunk whose ``tag`` differs from the newest prediction's at ``start``
        is a command's first): write the chunk with it into ``self._chunk`` and return the
        frames it replaced; else 0 (nothing written)."""
        lim, t_rows = self._limiter, frames_w.shape[0]
        if lim is None or start >= first_tick + t_rows or not self.covers(start):
            return 0
        i0 = start - first_tick
        old, old_n = self._old, self._old_n
        self.frame(start, old[0])
        s0 = start % self.capacity
        newest = int(self._pred_chunk[s0, self._n[s0] - 1])
        switch = self._chunk_tag.get(newest, tag) != tag
        if not lim.needed(frames_w[i0, JOINTS] - old[0, JOINTS], self.config.crossfade_ticks,
                          switch):
            return 0
        rows = t_rows - i0
        for j in range(rows):  # the old blend over the chunk's ticks
            k = start + j
            s = k % self.capacity
            covered = self._slot_tick[s] == k and self._n[s] > 0
            old_n[j] = self._n[s] if covered else 0
            if covered and j > 0:
                self.frame(k, old[j])
        q0, dq0, ddq0 = self._reference_state(start - 1, old[0, JOINTS])
        try:
            m = lim.plan(q0, dq0, ddq0, frames_w[i0:, JOINTS], self._trans)
        except ValueError:
            self.transition_failures += 1
            return 0
        chunk = self._chunk[:t_rows]
        chunk[:] = frames_w
        chunk[i0:i0 + m, JOINTS] = self._trans[:m]
        covered = int(np.count_nonzero(old_n[:rows]))
        fade = max(1, min(self.config.crossfade_ticks, covered))
        for j in range(rows):  # the root as the crossfade would have blended it
            if old_n[j] == 0:
                continue
            a = min(1.0, (j + 1) / (fade + 1))
            if a >= 1.0:
                break
            chunk[i0 + j, ROOT_POS] = (1.0 - a) * old[j, ROOT_POS] + a * frames_w[i0 + j, ROOT_POS]
            pair = np.stack([old[j, ROOT_QUAT], frames_w[i0 + j, ROOT_QUAT]])
            chunk[i0 + j, ROOT_QUAT] = math3d.weighted_mean(pair, np.array([1.0 - a, a]))
        self.transitions += 1
        return m

    def _reference_state(self, k: int, fallback_q: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Joint position, velocity and acceleration of the reference taken at tick ``k``
        (finite differences over the ticks taken before it; zero where they were not
        taken in a row); ``fallback_q`` where ``k`` itself was not taken."""
        dt = self._limiter.dt_s if self._limiter is not None else 0.02
        ticks, q = self._taken_tick, self._taken_q
        if ticks[k % 3] != k:
            return fallback_q.copy(), np.zeros_like(fallback_q), np.zeros_like(fallback_q)
        p0 = q[k % 3].copy()
        if ticks[(k - 1) % 3] != k - 1:
            return p0, np.zeros_like(p0), np.zeros_like(p0)
        p1 = q[(k - 1) % 3]
        v0 = (p0 - p1) / dt
        if ticks[(k - 2) % 3] != k - 2:
            return p0, v0, np.zeros_like(p0)
        a0 = (p0 - 2.0 * p1 + q[(k - 2) % 3]) / (dt * dt)
        return p0, v0, a0

    def clear(self) -> None:
        """Forget every stored frame (e.g. on HOLD: a later ACTIVE starts from a fresh plan)."""
        self._slot_tick[:] = -1
        self._n[:] = 0
        self._taken_tick[:] = -1
        self.last_tick = self.executed
        self.revision += 1

    def _new_serial(self, start: int, tag: int) -> int:
        self._serial += 1
        s = self._serial
        self._chunk_first[s] = start
        self._chunk_tag[s] = tag
        for old in [c for c in self._chunk_first if c < s - 4 * self.config.max_predictions]:
            del self._chunk_first[old], self._chunk_fade[old], self._chunk_tag[old]
        return s

    # ------------------------------------------------------------------ reading

    def covers(self, k: int) -> bool:
        s = k % self.capacity
        return bool(self._slot_tick[s] == k and self._n[s] > 0)

    def remaining_after(self, k: int) -> int:
        """Frames stored for ticks after ``k`` (the unexecuted frames once ``k`` ran)."""
        return max(0, self.last_tick - k)

    def predictions(self, k: int) -> np.ndarray:
        """The raw predictions stored for tick ``k``, ``(n, 36)`` oldest first (a copy)."""
        s = k % self.capacity
        if self._slot_tick[s] != k:
            return np.zeros((0, FRAME_DIM))
        return self._preds[s, : self._n[s]].copy()

    def weights(self, k: int) -> np.ndarray:
        """The blend weights for tick ``k`` (oldest first; sum to one), or ``(0,)``."""
        s = k % self.capacity
        if not self.covers(k):
            return np.zeros(0)
        return self._weights(s, k, int(self._n[s])).copy()

    def frame(self, k: int, out: np.ndarray) -> bool:
        """Write the blended reference for tick ``k`` into ``out`` ``(36,)``; False (and
        ``out`` untouched) if no prediction covers ``k``."""
        s = k % self.capacity
        if not (self._slot_tick[s] == k and self._n[s] > 0):
            return False
        n = int(self._n[s])
        preds = self._preds[s, :n]
        w = self._weights(s, k, n)
        out[ROOT_POS] = w @ preds[:, ROOT_POS]
        out[JOINTS] = w @ preds[:, JOINTS]
        out[ROOT_QUAT] = preds[0, ROOT_QUAT] if n == 1 else math3d.weighted_mean(
            preds[:, ROOT_QUAT], w)
        return True

    def take(self, k: int, out: np.ndarray) -> bool:
        """:meth:`frame` for the tick being executed: marks ``k`` executed, so no later
        insert can change it or anything before it, and records which predictions were
        used (:attr:`used_n`, :attr:`used_tag` — the tag of the newest one)."""
        ok = self.frame(k, out)
        self.executed = max(self.executed, k)
        s = k % self.capacity
        if ok and self._limiter is not None:
            self._taken_q[k % 3] = out[JOINTS]
            self._taken_tick[k % 3] = k
        if ok:
            n = int(self._n[s])
            self.used_n = int(np.count_nonzero(self._weights(s, k, n)))
            self.used_tag = self._chunk_tag.get(int(self._pred_chunk[s, n - 1]), -1)
        else:
            self.used_n, self.used_tag = 0, -1
        return ok

    def window(self, k: int, offsets: tuple[int, ...], out: np.ndarray) -> int:
        """References for ticks ``k + o`` into ``out`` ``(len(offsets), 36)``. A tick not
        covered (past the newest plan) repeats the entry before it (the first repeats tick
        ``k``). Returns how many offsets were covered; 0 (``out`` untouched) when tick
        ``k`` itself is not covered."""
        if not self.covers(k):
            return 0
        covered = 0
        for i, o in enumerate(offsets):
            if self.frame(k + o, out[i]):
                covered += 1
            elif i > 0:
                out[i] = out[i - 1]
            else:
                self.frame(k, out[0])
        return covered

    def _weights(self, s: int, k: int, n: int) -> np.ndarray:
        w = self._w[:n]
        mode = self.config.mode
        if n == 1 or mode is EnsembleMode.LATEST:
            w[:] = 0.0
            w[n - 1] = 1.0
        elif mode is EnsembleMode.ACT:
            act_weights(n, self.config.act_m, out=self._w)
        else:  # crossfade: from the previous prediction to the newest
            serial = int(self._pred_chunk[s, n - 1])
            fade = self._chunk_fade.get(serial, 1)
            j = k - self._chunk_first.get(serial, k) + 1
            alpha = min(1.0, j / (fade + 1))
            w[:] = 0.0
            w[n - 2] = 1.0 - alpha
            w[n - 1] = alpha
        return w
