"""ChunkBuffer: ensembling weights, stale-frame rules and continuity, over random chunk
schedules (hypothesis)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rbfm_sdk import math3d
from rbfm_sdk.motion import FRAME_DIM, JOINTS, ROOT_POS, ROOT_QUAT
from rbfm_sdk.runtime.chunks import ChunkBuffer, EnsembleConfig, EnsembleMode, act_weights

MODES = list(EnsembleMode)
CHUNK = 40


def trajectory(ticks: np.ndarray, speed: float, offset: float = 0.0) -> np.ndarray:
    """Smooth reference frames ``(T, 36)``: every coordinate moves at most ``speed`` per
    tick (joints, position) and the yaw by ``speed`` rad per tick; ``offset`` shifts all."""
    t = ticks.astype(np.float64)
    f = np.zeros((len(t), FRAME_DIM))
    f[:, ROOT_POS] = speed * t[:, None] * np.array([1.0, 0.5, 0.0]) + offset
    f[:, 2] += 0.78
    f[:, ROOT_QUAT] = math3d.from_yaw(speed * t + offset)
    f[:, JOINTS] = np.sin(speed * t[:, None] + np.arange(29) + offset)
    return f


schedules = st.lists(  # (gap to the next request, latency in ticks, offset of that chunk)
    st.tuples(st.integers(1, 35), st.integers(1, 12), st.floats(-0.05, 0.05)),
    min_size=2, max_size=6,
)


def run_schedule(buf: ChunkBuffer, schedule, speed: float, *, with_offsets: bool):
    """Replay requests at ticks k0 with replies arriving k0+latency; take every tick."""
    arrivals: dict[int, list[tuple[int, float]]] = {}
    k0 = 0
    for gap, lat, off in schedule:
        arrivals.setdefault(k0 + lat, []).append((k0, off if with_offsets else 0.0))
        k0 += gap
    end = max(arrivals) + CHUNK + 5
    refs, covered, expected_sets = {}, {}, {}
    inserted: list[tuple[int, int, float]] = []  # (k0, arrival, offset)
    out = np.zeros(FRAME_DIM)
    for k in range(end):
        for k0, off in arrivals.get(k, []):
            frames = trajectory(np.arange(k0 + 1, k0 + 1 + CHUNK), speed, off)
            buf.insert(frames, k0 + 1, now_tick=k, tag=k0)
            inserted.append((k0, k, off))
        expected_sets[k] = [(k0, off) for k0, arr, off in inserted
                            if k0 + 1 <= k <= k0 + CHUNK and arr <= k]
        covered[k] = buf.take(k, out)
        refs[k] = out.copy()
    return refs, covered, expected_sets


@given(n=st.integers(1, 8), m=st.floats(-1.0, 1.0))
def test_act_weights_sum_to_one_and_favour_the_oldest_for_positive_m(n, m):
    w = act_weights(n, m)
    assert w.sum() == pytest.approx(1.0)
    assert np.all(w > 0)
    if m > 1e-6 and n > 1:
        assert np.all(np.diff(w) < 0)
    assert np.all(np.diff(w) <= 0) if m >= 0 else np.all(np.diff(w) >= 0)


@settings(max_examples=60, deadline=None)
@given(schedule=schedules, mode=st.sampled_from(MODES), m=st.floats(0.0, 0.5))
def test_weights_sum_to_one_for_every_covered_tick(schedule, mode, m):
    buf = ChunkBuffer(EnsembleConfig(mode=mode, act_m=m))
    _, covered, _ = run_schedule(buf, schedule, 0.01, with_offsets=True)
    for k in covered:
        if buf.covers(k):
            w = buf.weights(k)
            assert w.sum() == pytest.approx(1.0) and np.all(w >= 0)


@settings(max_examples=60, deadline=None)
@given(schedule=schedules, mode=st.sampled_from(MODES))
def test_no_stale_frame_is_ever_used(schedule, mode):
    """A tick's reference only blends predictions for that tick that had arrived by the
    time it executed; ticks already executed never change."""
    buf = ChunkBuffer(EnsembleConfig(mode=mode, max_predictions=8))
    refs, covered, expected = run_schedule(buf, schedule, 0.01, with_offsets=True)
    out = np.zeros(FRAME_DIM)
    for k, ok in covered.items():
        assert ok == bool(expected[k])
        if not ok:
            continue
        # the stored predictions are exactly the arrived chunks covering k, oldest first
        want = np.stack([trajectory(np.array([k]), 0.01, off)[0] for _, off in expected[k]])
        assert np.allclose(buf.predictions(k), want)
        lo, hi = want[:, JOINTS].min(axis=0), want[:, JOINTS].max(axis=0)
        assert np.all(refs[k][JOINTS] >= lo - 1e-12) and np.all(refs[k][JOINTS] <= hi + 1e-12)
        assert buf.frame(k, out) and np.allclose(out, refs[k])  # unchanged after execution


def test_late_frames_are_dropped_and_counted():
    buf = ChunkBuffer()
    for k in range(3):
        buf.take(k, np.zeros(FRAME_DIM))
    frames = trajectory(np.arange(1, 1 + CHUNK), 0.01)
    res = buf.insert(frames, 1, now_tick=5)
    assert res.dropped_late == 4 and res.used == CHUNK - 4
    assert not buf.covers(4) and buf.covers(5)
    assert buf.remaining_after(5) == CHUNK - 5


@settings(max_examples=60, deadline=None)
@given(schedule=schedules, mode=st.sampled_from(MODES), m=st.floats(0.0, 0.2))
def test_consistent_chunks_reproduce_the_trajectory_exactly(schedule, mode, m):
    """Chunks that agree where they overlap ensemble to the trajectory itself: no seam."""
    buf = ChunkBuffer(EnsembleConfig(mode=mode, act_m=m))
    refs, covered, _ = run_schedule(buf, schedule, 0.02, with_offsets=False)
    for k, ok in covered.items():
        if ok:
            want = trajectory(np.array([k]), 0.02)[0]
            assert np.allclose(refs[k][ROOT_POS], want[ROOT_POS], atol=1e-9)
            assert np.allclose(refs[k][JOINTS], want[JOINTS], atol=1e-9)
            assert abs(np.dot(refs[k][ROOT_QUAT], want[ROOT_QUAT])) == pytest.approx(1.0)


# In-order replanning as the runtime does it: one request in flight, a fixed latency, each
# reply arriving while the previous chunk still covers >= crossfade_ticks (8) ticks from its
# arrival (gap + latency <= 33 with 40-frame chunks) and >= 9 ticks after the previous one
# (so the previous crossfade has finished).
replans = st.integers(1, 12).flatmap(lambda lat: st.lists(
    st.integers(9, 33 - lat), min_size=2, max_size=6).map(
    lambda gaps: [(g, lat, 0.0) for g in gaps]))


def _alternating(schedule, eps: float):
    """Consecutive chunks offset by +eps / -eps: every seam exposes a disagreement of 2·eps
    (exactly 2·eps on the root position, up to 2·eps on the joints)."""
    return [(g, lat, eps if i % 2 == 0 else -eps) for i, (g, lat, _) in enumerate(schedule)]


def _max_steps(refs, covered):
    ks = [k for k, ok in covered.items() if ok]
    q = pos = 0.0
    for a, b in zip(ks, ks[1:], strict=False):
        if b == a + 1:
            q = max(q, float(np.max(np.abs(refs[b][JOINTS] - refs[a][JOINTS]))))
            pos = max(pos, float(np.max(np.abs(refs[b][ROOT_POS] - refs[a][ROOT_POS]))))
    return q, pos


@settings(max_examples=60, deadline=None)
@given(schedule=replans, mode=st.sampled_from([EnsembleMode.ACT, EnsembleMode.CROSSFADE]),
       m=st.floats(0.0, 0.2))
def test_continuity_at_chunk_boundaries(schedule, mode, m):
    """Consecutive chunks that disagree by 2·eps: between consecutive covered ticks the
    reference moves at most a prediction's own step (speed) plus the share of the
    disagreement the blend exposes in one tick: 1/(fade + 1) of it for the crossfade (its
    weight on the new chunk grows by 1/9 a tick), at most the largest ACT weight for ACT
    (a change of the blended set moves at most that much weight). ``latest`` exposes all
    of it at once and breaks either bound (checked on the same schedule)."""
    speed, eps = 0.01, 0.05
    schedule = _alternating(schedule, eps)
    buf = ChunkBuffer(EnsembleConfig(mode=mode, act_m=m, crossfade_ticks=8))
    q_step, pos_step = _max_steps(*run_schedule(buf, schedule, speed, with_offsets=True)[:2])
    share = 1.0 / 9.0 if mode is EnsembleMode.CROSSFADE else float(act_weights(2, m)[0])
    bound = speed + share * 2 * eps + 1e-9
    assert q_step <= bound and pos_step <= bound
    latest = ChunkBuffer(EnsembleConfig(mode=EnsembleMode.LATEST))
    _, latest_pos = _max_steps(*run_schedule(latest, schedule, speed, with_offsets=True)[:2])
    assert latest_pos >= 2 * eps - 1e-9 > bound  # z: the whole 2·eps in one tick


def test_crossfade_is_smoother_than_latest_at_a_seam():
    """Two chunks that disagree by 0.1: latest-only jumps the whole 0.1 at arrival, the
    crossfade moves by at most 0.1 / (fade + 1) per tick."""
    steps = {}
    for mode in (EnsembleMode.LATEST, EnsembleMode.CROSSFADE, EnsembleMode.ACT):
        buf = ChunkBuffer(EnsembleConfig(mode=mode, crossfade_ticks=8))
        out = np.zeros(FRAME_DIM)
        seq = []
        for k in range(60):
            if k == 0:
                buf.insert(trajectory(np.arange(1, 41), 0.0), 1, now_tick=0)
            if k == 33:
                buf.insert(trajectory(np.arange(31, 71), 0.0, 0.1), 31, now_tick=33)
            if buf.take(k, out):
                seq.append(out[JOINTS][0])
        steps[mode] = np.max(np.abs(np.diff(seq)))
    assert steps[EnsembleMode.LATEST] == pytest.approx(abs(np.sin(0.1) - np.sin(0.0)), rel=1e-6)
    assert steps[EnsembleMode.CROSSFADE] <= steps[EnsembleMode.LATEST] / 8 + 1e-9
    assert steps[EnsembleMode.ACT] < steps[EnsembleMode.LATEST]


@pytest.mark.parametrize(("mode", "w_new"), [(EnsembleMode.ACT, 0.5),
                                             (EnsembleMode.CROSSFADE, 5.0 / 9.0),
                                             (EnsembleMode.LATEST, 1.0)])
def test_quaternions_are_sign_aligned_before_blending(mode, w_new):
    """Two chunks 0.2 rad of yaw apart, the newer stored on the other hemisphere (−q).
    The weight on the newer one at tick 5 by the documented rules: ACT with m = 0: 1/2;
    crossfade: 40 overlapping frames → fade 8, first tick 1, so 5/(8 + 1); latest: 1. The
    aligned blend normalises (1 − w)·q(0) + w·q(0.2): yaw 2·atan2(w·sin 0.1,
    1 − w + w·cos 0.1). An unaligned sum of q(0) and −q(0.2) would point about π away."""
    buf = ChunkBuffer(EnsembleConfig(mode=mode, act_m=0.0, crossfade_ticks=8))
    f = trajectory(np.arange(1, 41), 0.0)
    g = f.copy()
    g[:, ROOT_QUAT] = -math3d.from_yaw(np.full(40, 0.2))
    buf.insert(f, 1, now_tick=0)
    buf.insert(g, 1, now_tick=0)
    out = np.zeros(FRAME_DIM)
    assert buf.take(5, out)
    want_yaw = 2.0 * np.arctan2(w_new * np.sin(0.1), 1.0 - w_new + w_new * np.cos(0.1))
    assert np.linalg.norm(out[ROOT_QUAT]) == pytest.approx(1.0)
    assert abs(np.dot(out[ROOT_QUAT], math3d.from_yaw(want_yaw))) == pytest.approx(1.0, abs=1e-12)


def test_window_repeats_the_last_planned_frame_past_the_plan():
    buf = ChunkBuffer()
    f = trajectory(np.arange(1, 41), 0.05)
    buf.insert(f, 1, now_tick=0)
    out = np.zeros((3, FRAME_DIM))
    assert buf.window(38, (0, 2, 5), out) == 2  # ticks 38, 40 covered; 43 repeats 40
    assert np.allclose(out[1], f[39]) and np.allclose(out[2], f[39])
    assert buf.window(41, (0, 2), out) == 0


def test_a_chunk_longer_than_the_ring_is_refused():
    with pytest.raises(ValueError, match="capacity"):
        ChunkBuffer(capacity=32).insert(np.zeros((40, FRAME_DIM)), 1, now_tick=0)
