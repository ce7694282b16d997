"""Training windows from a :class:`~rbfm_sdk.training.corpus.Corpus`.

A window is ``prefix_len`` frames followed by ``n_chunks * chunk_len`` future frames, all
moved into the heading frame of the **last prefix frame** (the paper's ego-centric reset,
§3 "Zero-Shot Dynamic Target Reaching"). Each future chunk carries the text (a random
paraphrase), canonical action and target of the segment at its middle frame.

Simulated cross-motion transitions (§3.1 "Replanning Smoothness and Condition Adherence"):
with probability ``transition_prob`` the future is a crossfade from the prefix motion's own
continuation into the future of a window from another action (both in their own heading
frames, so both start at the origin), with the *new* action's text and target: the model
learns to leave the current motion smoothly when a new command arrives mid-execution.
Only windows whose futures both stand in place are crossfaded: blending two gaits (or a
gait and a stance) averages foot positions that are on the floor in different places, so
the blended feet slide. Starting and stopping to walk is learnt from the corpus's own
transitions, which ``start_stop_weight`` draws more often (gait starts are ~3 % of the demo
corpus's windows; a planner trained on them uniformly slid its feet when asked to walk from
a standstill).

Merged corpora are drawn in proportion to their windows unless ``corpus_mix`` gives each
directory its share of the draws: fine-tuning on a large expert locomotion corpus beside the
synthetic skills drowned the skills (the skills and reaches were 25 % of the merged windows;
the fine-tuned planner walked, and forgot how to bow).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.motion import CHUNK_LEN, PREFIX_LEN
from rbfm_sdk.training.corpus import Corpus, CorpusError, Segment, to_heading_batch

NO_TEXT = ""
STILL_M = 0.02  # root xy travel over a span below which it stands in place...
STILL_RAD = 0.05  # ...and heading change
MOVING_M = 0.05  # a future travelling further (or turning further) walks
MOVING_RAD = 0.15


@dataclass(frozen=True, kw_only=True)
class WindowBatch:
    """A batch of windows, heading frame of ``prefix[:, -1]``; float32 arrays."""

    prefix: np.ndarray  # (B, P, 36)
    future: np.ndarray  # (B, K * C, 36)
    texts: list[list[str]]  # [B][K] one paraphrase per chunk
    actions: list[list[str]]  # [B][K] canonical action per chunk
    target: np.ndarray  # (B, K, 3) zeros where has_target is False
    has_target: np.ndarray  # (B, K) bool
    transition: np.ndarray  # (B,) bool: future crossfades into another action

    @property
    def size(self) -> int:
        return int(self.prefix.shape[0])


class WindowSampler:
    """Over the valid window starts of one split (longer motions give more windows):
    uniform, except that windows where a gait starts or stops (the prefix stands and the first
    chunk walks, or the reverse) are ``start_stop_weight`` times as likely."""

    def __init__(self, corpus: Corpus, split: str | None = "train", *,
                 prefix_len: int = PREFIX_LEN, chunk_len: int = CHUNK_LEN, n_chunks: int = 1,
                 transition_prob: float = 0.0, blend_frames: int = 20,
                 start_stop_weight: float = 1.0,
                 corpus_mix: tuple[float, ...] = ()) -> None:
        if not 0.0 <= transition_prob <= 1.0:
            raise CorpusError(f"transition_prob = {transition_prob}, expected in [0, 1]")
        if start_stop_weight <= 0.0:
            raise CorpusError(f"start_stop_weight = {start_stop_weight}, expected > 0")
        self.corpus = corpus
        self.prefix_len, self.chunk_len, self.n_chunks = prefix_len, chunk_len, n_chunks
        self.window_len = prefix_len + n_chunks * chunk_len
        self.transition_prob = transition_prob
        self.blend_frames = blend_frames
        ids = corpus.indices(split)
        n_frames = np.array([corpus.records[i]["n_frames"] for i in ids], dtype=np.int64)
        keep = n_frames >= self.window_len
        self.motion_ids = ids[keep]
        counts = n_frames[keep] - self.window_len + 1
        if counts.size == 0:
            raise CorpusError(f"split {split!r}: no motion has {self.window_len} frames")
        self._counts = counts
        self._cum = np.cumsum(counts)
        self._starts = self.corpus.starts[self.motion_ids]
        self.start_stop, self._standing = self._classify_windows()
        weights = np.where(self.start_stop, start_stop_weight, 1.0)
        if corpus_mix:
            weights = self._mixed(weights, corpus_mix)
        self._wcum = np.cumsum(weights)
        self._segments = {int(i): corpus.segments(int(i)) for i in self.motion_ids}
        self._seg_ends = {i: np.array([s.end for s in segs]) for i, segs in self._segments.items()}
        self.actions = sorted({s.action for segs in self._segments.values() for s in segs})

    @property
    def n_windows(self) -> int:
        return int(self._cum[-1])

    def _mixed(self, weights: np.ndarray, mix: tuple[float, ...]) -> np.ndarray:
        """``weights`` rescaled so that each merged directory's windows hold its share
        ``mix[k] / sum(mix)`` of the draws."""
        c = self.corpus
        if len(mix) != c.n_parts:
            raise CorpusError(f"corpus_mix has {len(mix)} shares for {c.n_parts} corpus "
                              "directories; give one per directory")
        if any(not np.isfinite(m) or m < 0 for m in mix) or sum(mix) <= 0:
            raise CorpusError(f"corpus_mix = {list(mix)}: shares must be >= 0, not all 0")
        part = np.zeros(self.motion_ids.size, np.int64) if c.part is None else c.part[
            self.motion_ids]
        window_part = np.repeat(part, self._counts)
        out = np.zeros_like(weights)
        for k, share in enumerate(mix):
            sel = window_part == k
            if share > 0 and not sel.any():
                raise CorpusError(f"corpus_mix: directory {k} has no windows in this split "
                                  f"but a share of {share}")
            if sel.any():
                out[sel] = weights[sel] * (share / sum(mix)) / weights[sel].sum()
        return out

    def _travel(self, first: np.ndarray, last: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Root xy distance and |heading change| between corpus frames ``first`` and ``last``."""
        f = self.corpus.frames
        d = np.linalg.norm(f[last, :2] - f[first, :2], axis=-1)
        turn = np.abs(math3d.wrap_angle(math3d.yaw(f[last, 3:7]) - math3d.yaw(f[first, 3:7])))
        return d, turn

    def _classify_windows(self) -> tuple[np.ndarray, np.ndarray]:
        """Per flat window index: does a gait start or stop between the prefix and the first
        chunk? And the flat indices of the windows whose whole future stands in place."""
        k = np.repeat(np.arange(self.motion_ids.size), self._counts)
        offsets = np.arange(self.n_windows) - np.repeat(self._cum - self._counts, self._counts)
        s = self._starts[k] + offsets
        p, c = self.prefix_len, self.chunk_len
        pd, pt = self._travel(s, s + p - 1)
        fd, ft = self._travel(s + p, s + p + c - 1)
        still_pre = (pd < STILL_M) & (pt < STILL_RAD)
        still_fut = (fd < STILL_M) & (ft < STILL_RAD)
        moving_pre = (pd > MOVING_M) | (pt > MOVING_RAD)
        moving_fut = (fd > MOVING_M) | (ft > MOVING_RAD)
        standing = np.flatnonzero(self._stands(s))
        return (still_pre & moving_fut) | (moving_pre & still_fut), standing

    def _stands(self, start: np.ndarray) -> np.ndarray:
        """Does the future (all chunks) of the windows starting at corpus frames ``start``
        stand in place?"""
        first = start + self.prefix_len
        d, turn = self._travel(first, first + self.n_chunks * self.chunk_len - 1)
        return (d < MOVING_M) & (turn < MOVING_RAD)

    def _locate(self, flat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        k = np.searchsorted(self._cum, flat, side="right")
        offset = flat - np.concatenate([[0], self._cum[:-1]])[k]
        return self.motion_ids[k], offset

    def _draw(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        return self._locate(np.searchsorted(self._wcum, rng.random(n) * self._wcum[-1],
                                            side="right"))

    def _segment_at(self, motion: int, frame: int) -> Segment:
        k = int(np.searchsorted(self._seg_ends[motion], frame, side="right"))
        return self._segments[motion][min(k, len(self._segments[motion]) - 1)]

    def _windows(self, motions: np.ndarray, offsets: np.ndarray) -> np.ndarray:
        starts = self.corpus.starts[motions] + offsets
        idx = starts[:, None] + np.arange(self.window_len)[None, :]
        raw = self.corpus.frames[idx].astype(np.float64)
        return to_heading_batch(raw, raw[:, self.prefix_len - 1])

    def _labels(self, motions: np.ndarray, offsets: np.ndarray, windows_w: np.ndarray,
                rng: np.random.Generator) -> tuple[list[list[str]], list[list[str]],
                                                   np.ndarray, np.ndarray]:
        b, k_n = motions.shape[0], self.n_chunks
        texts, actions = [], []
        target = np.zeros((b, k_n, 3))
        has_target = np.zeros((b, k_n), dtype=bool)
        for i in range(b):
            row_t, row_a = [], []
            for k in range(k_n):
                mid = int(offsets[i]) + self.prefix_len + k * self.chunk_len + self.chunk_len // 2
                seg = self._segment_at(int(motions[i]), mid)
                row_t.append(seg.texts[int(rng.integers(len(seg.texts)))])
                row_a.append(seg.action)
                if seg.target_w is not None:
                    target[i, k] = _target_to_heading(np.array(seg.target_w), windows_w[i])
                    has_target[i, k] = True
            texts.append(row_t)
            actions.append(row_a)
        return texts, actions, target, has_target

    def sample(self, batch_size: int, rng: np.random.Generator) -> WindowBatch:
        motions, offsets = self._draw(batch_size, rng)
        win = self._windows(motions, offsets)
        ref_w = self.corpus.frames[self.corpus.starts[motions] + offsets + self.prefix_len - 1]
        texts, actions, target, has_target = self._labels(motions, offsets, ref_w, rng)
        transition = rng.random(batch_size) < self.transition_prob
        if transition.any():
            self._apply_transitions(win, transition, motions, offsets, texts, actions, target,
                                    has_target, rng)
        p = self.prefix_len
        return WindowBatch(prefix=win[:, :p].astype(np.float32),
                           future=win[:, p:].astype(np.float32), texts=texts, actions=actions,
                           target=target.astype(np.float32), has_target=has_target,
                           transition=transition)

    def _apply_transitions(self, win: np.ndarray, transition: np.ndarray, motions: np.ndarray,
                           offsets: np.ndarray, texts: list[list[str]], actions: list[list[str]],
                           target: np.ndarray, has_target: np.ndarray,
                           rng: np.random.Generator) -> None:
        """In place: crossfade the future of the flagged rows into another action's future."""
        transition &= self._stands(self.corpus.starts[motions] + offsets)
        if self._standing.size == 0:
            transition[:] = False
        rows = np.flatnonzero(transition)
        m2, o2 = self._locate(rng.choice(self._standing, size=rows.size)) if rows.size else (
            np.zeros(0, np.int64), np.zeros(0, np.int64))
        other = self._windows(m2, o2)
        ref2 = self.corpus.frames[self.corpus.starts[m2] + o2 + self.prefix_len - 1]
        t2, a2, tg2, ht2 = self._labels(m2, o2, ref2, rng)
        p = self.prefix_len
        n_future = win.shape[1] - p
        ramp = np.clip(np.arange(1, n_future + 1) / max(self.blend_frames, 1), 0.0, 1.0)
        w = ramp * ramp * (3.0 - 2.0 * ramp)  # smoothstep, 0 -> 1 over blend_frames
        for j, i in enumerate(rows):
            if a2[j][0] == actions[i][0]:  # same action: not a transition
                transition[i] = False
                continue
            fa, fb = win[i, p:], other[j, p:]
            blended = (1.0 - w[:, None]) * fa + w[:, None] * fb
            blended[:, 3:7] = math3d.slerp(fa[:, 3:7], fb[:, 3:7], w)
            win[i, p:] = blended
            texts[i], actions[i] = t2[j], a2[j]
            target[i], has_target[i] = tg2[j], ht2[j]


def _target_to_heading(target_w: np.ndarray, ref_frame_w: np.ndarray) -> np.ndarray:
    origin = np.array([ref_frame_w[0], ref_frame_w[1], 0.0])
    return math3d.point_to_heading(target_w, origin, float(math3d.yaw(ref_frame_w[3:7])))


class WindowDataset:
    """A map-style ``torch.utils.data.Dataset``-compatible view: item ``i`` is one window,
    deterministic in ``(seed, i)``. Returns a dict of numpy arrays / strings."""

    def __init__(self, sampler: WindowSampler, length: int, seed: int = 0) -> None:
        self.sampler, self.length, self.seed = sampler, length, seed

    def __len__(self) -> int:
        return self.length

    def __getitem__(self, i: int) -> dict[str, object]:
        if not 0 <= i < self.length:
            raise IndexError(i)
        b = self.sampler.sample(1, np.random.default_rng((self.seed, i)))
        return {"prefix": b.prefix[0], "future": b.future[0], "text": b.texts[0],
                "action": b.actions[0], "target": b.target[0], "has_target": b.has_target[0],
                "transition": bool(b.transition[0])}
