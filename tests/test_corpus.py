"""Corpus format round trip, dataset card, splits and training windows."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.training.corpus import (
    CorpusError,
    Motion,
    Segment,
    hash_split,
    load_corpus,
    single_label,
    write_corpus,
)
from rbfm_sdk.training.windows import WindowDataset, WindowSampler


def _walk(n: int, speed: float, yaw0: float, rng: np.random.Generator) -> np.ndarray:
    """A straight line at ``speed`` m/s along heading ``yaw0``, random joints."""
    t = np.arange(n) / 50.0
    f = np.zeros((n, 36), np.float32)
    f[:, 0] = speed * t * np.cos(yaw0)
    f[:, 1] = speed * t * np.sin(yaw0)
    f[:, 2] = 0.78
    f[:, 3:7] = math3d.from_yaw(np.full(n, yaw0))
    f[:, 7:] = 0.1 * np.sin(t[:, None] * 3.0 + rng.normal(size=29))
    return f


@pytest.fixture()
def corpus_dir(tmp_path):
    rng = np.random.default_rng(0)
    motions = [single_label(f"walk_{i}", _walk(150, 0.5 + 0.1 * i, 0.3 * i, rng),
                            "walk", ("walk forward", "stroll ahead"), source="test")
               for i in range(6)]
    f = _walk(200, 0.0, 1.0, rng)
    motions.append(Motion(name="stand_then_reach", frames=f, source="test", segments=(
        Segment(start=0, end=100, action="stand", texts=("stand still",)),
        Segment(start=100, end=200, action="reach", texts=("reach the target",),
                target_w=(1.0, 2.0, 1.0)),
    )))
    write_corpus(motions, tmp_path, name="tiny", curation={"rejected": {"skating": 1}})
    return tmp_path


def test_round_trip_and_card(corpus_dir):
    c = load_corpus(corpus_dir)
    assert len(c.records) == 7
    assert c.frames.shape == (6 * 150 + 200, 36)
    m = c.motion(6)
    assert [s.action for s in m.segments] == ["stand", "reach"]
    assert m.segments[1].target_w == (1.0, 2.0, 1.0)
    card = json.loads((corpus_dir / "card.json").read_text())
    assert card["frames"] == 1100
    assert card["hours"] == pytest.approx(1100 / 50 / 3600, abs=1e-4)
    assert sum(v["motions"] for v in card["splits"].values()) == 7
    assert card["actions"]["walk"]["segments"] == 6
    assert card["curation"]["rejected"]["skating"] == 1
    assert "| walk |" in (corpus_dir / "CARD.md").read_text()


def test_corpora_merge_back_to_back_and_refuse_a_repeated_motion(corpus_dir, tmp_path):
    rng = np.random.default_rng(1)
    other = tmp_path / "other"
    write_corpus([single_label("turn_0", _walk(120, 0.0, 2.0, rng), "turn", ("turn left",),
                               source="test")], other, name="other")
    one, two = load_corpus(corpus_dir), load_corpus(other)
    both = load_corpus([corpus_dir, other])
    assert both.name == "tiny+other"
    assert len(both.records) == 8 and both.frames.shape[0] == 1100 + 120
    np.testing.assert_array_equal(both.motion_frames(7), two.motion_frames(0))
    np.testing.assert_array_equal(both.motion_frames(6), one.motion_frames(6))
    assert both.motion(6).segments[1].target_w == (1.0, 2.0, 1.0)
    assert [m["root"] for m in both.card["merged"]] == [str(corpus_dir), str(other)]
    with pytest.raises(CorpusError, match=r"'walk_0' is in both"):
        load_corpus([corpus_dir, corpus_dir])


def test_corpus_mix_gives_each_directory_its_share_of_the_draws(corpus_dir, tmp_path):
    rng = np.random.default_rng(2)
    other = tmp_path / "other"
    write_corpus([single_label("turn_0", _walk(120, 0.0, 2.0, rng), "turn", ("turn left",),
                               source="test")], other, name="other")
    both = load_corpus([corpus_dir, other])
    np.testing.assert_array_equal(both.part, [0] * 7 + [1])
    plain = WindowSampler(both, split=None)
    mixed = WindowSampler(both, split=None, corpus_mix=(1.0, 1.0))
    turn = int(np.flatnonzero(plain.motion_ids == 7)[0])
    by_size = plain._counts[turn] / plain.n_windows  # 61 of the 748 windows
    for s, share in ((plain, by_size), (mixed, 0.5)):
        m, _ = s._draw(20000, np.random.default_rng(3))
        assert (m == 7).mean() == pytest.approx(share, rel=0.15)
    only_turns, _ = WindowSampler(both, split=None, corpus_mix=(0, 3))._draw(
        500, np.random.default_rng(4))
    assert (only_turns == 7).all()
    with pytest.raises(CorpusError, match="2 corpus directories"):
        WindowSampler(both, split=None, corpus_mix=(1.0,))
    with pytest.raises(CorpusError, match="shares must be >= 0"):
        WindowSampler(both, split=None, corpus_mix=(1.0, -1.0))


def test_split_is_deterministic_and_roughly_proportional():
    names = [f"m{i}" for i in range(2000)]
    splits = [hash_split(n) for n in names]
    assert splits == [hash_split(n) for n in names]
    assert 0.85 < splits.count("train") / 2000 < 0.95


def test_motion_validation_names_the_problem():
    f = np.zeros((10, 36), np.float32)
    with pytest.raises(CorpusError, match="not unit"):
        single_label("bad", f, "x", ("x",), "t")
    f[:, 3] = 1.0
    with pytest.raises(CorpusError, match=r"outside \[0, 10\]"):
        Motion(name="bad", frames=f, segments=(Segment(start=0, end=11, action="x", texts=("x",)),))


def test_windows_are_in_heading_frame_of_last_prefix(corpus_dir):
    s = WindowSampler(load_corpus(corpus_dir), split=None, n_chunks=2)
    b = s.sample(32, np.random.default_rng(1))
    assert b.prefix.shape == (32, 20, 36) and b.future.shape == (32, 80, 36)
    last = b.prefix[:, -1]
    np.testing.assert_allclose(last[:, :2], 0.0, atol=1e-5)
    np.testing.assert_allclose(math3d.yaw(last[:, 3:7]), 0.0, atol=1e-5)
    # walking forward at >= 0.5 m/s: future moves along +x of the heading frame
    walking = [i for i in range(32) if b.actions[i][0] == "walk"]
    assert walking
    assert np.all(b.future[walking, -1, 0] > 0.5 * 1.5)
    np.testing.assert_allclose(b.future[walking, -1, 1], 0.0, atol=1e-4)


def test_target_moves_with_the_heading_frame(corpus_dir):
    c = load_corpus(corpus_dir)
    s = WindowSampler(c, split=None)
    rng = np.random.default_rng(2)
    for _ in range(20):
        b = s.sample(16, rng)
        for i in np.flatnonzero(b.has_target[:, 0]):
            # the stand_then_reach motion stands at origin with yaw 1.0
            expect = math3d.rotate(math3d.from_yaw(-1.0), np.array([1.0, 2.0, 1.0]))
            np.testing.assert_allclose(b.target[i, 0], expect, atol=1e-5)
            assert b.actions[i][0] == "reach"
            return
    pytest.fail("no window with a target was drawn")


def test_cross_motion_transitions_are_continuous_and_relabelled(corpus_dir):
    s = WindowSampler(load_corpus(corpus_dir), split=None, transition_prob=1.0)
    b = s.sample(64, np.random.default_rng(3))
    assert b.transition.any()
    for i in np.flatnonzero(b.transition):
        step = np.linalg.norm(b.future[i, 0, :3] - b.prefix[i, -1, :3])
        assert step < 0.05  # first future frame continues the prefix
        np.testing.assert_allclose(np.linalg.norm(b.future[i, :, 3:7], axis=-1), 1.0, atol=1e-5)
    # only standing futures are crossfaded (blending a gait slides its feet): the walks never
    assert {b.actions[i][0] for i in np.flatnonzero(b.transition)} <= {"stand", "reach"}
    for i in np.flatnonzero(b.transition):
        assert np.linalg.norm(b.future[i, -1, :2] - b.future[i, 0, :2]) < 0.05


def _stand_then_walk(n_stand: int, n_walk: int, rng: np.random.Generator) -> np.ndarray:
    f = np.concatenate([_walk(n_stand, 0.0, 0.0, rng), _walk(n_walk, 0.5, 0.0, rng)])
    f[n_stand:, 0] += f[n_stand - 1, 0]
    return f


def test_gait_starts_are_flagged_and_drawn_start_stop_weight_times_as_often(tmp_path):
    rng = np.random.default_rng(4)
    motions = [single_label(f"start_{i}", _stand_then_walk(100, 200, rng), "walk",
                            ("walk forward",), source="test") for i in range(3)]
    write_corpus(motions, tmp_path, name="starts")
    c = load_corpus(tmp_path)
    plain = WindowSampler(c, split=None)
    weighted = WindowSampler(c, split=None, start_stop_weight=4.0)
    # flagged exactly where the prefix travels < 2 cm and the first chunk > 5 cm: at 1 cm a
    # frame after frame 100, window starts 47 (chunk frames 67..106) to 82 (prefix 82..101)
    m, o = plain._locate(np.flatnonzero(plain.start_stop))
    for k in range(3):
        np.testing.assert_array_equal(o[m == plain.motion_ids[k]], np.arange(47, 83))
    share = plain.start_stop.mean()
    draws = [np.isin(s._draw(20000, np.random.default_rng(5))[1], o).mean()
             for s in (plain, weighted)]
    assert draws[0] == pytest.approx(share, rel=0.1)
    assert draws[1] == pytest.approx(4 * share / (1 + 3 * share), rel=0.1)
    with pytest.raises(CorpusError, match="start_stop_weight"):
        WindowSampler(c, split=None, start_stop_weight=0.0)


def test_dataset_items_are_deterministic(corpus_dir):
    ds = WindowDataset(WindowSampler(load_corpus(corpus_dir), split=None), length=10, seed=5)
    a, b = ds[3], ds[3]
    np.testing.assert_array_equal(a["future"], b["future"])
    assert a["text"] == b["text"]
    with pytest.raises(IndexError):
        ds[10]


def _spoil_shard(corpus_dir, motion: int, frame: int, column: int, value) -> str:
    """Overwrite one value of motion ``motion`` in its shard (as a corrupt or hand-made
    corpus would hold it); returns the motion's name."""
    index = json.loads((corpus_dir / "index.json").read_text())
    rec = index["motions"][motion]
    shard = corpus_dir / index["shards"][rec["shard"]]
    with np.load(shard) as z:
        frames, offsets = z["frames"].copy(), z["offsets"]
    frames[offsets[rec["slot"]] + frame, column] = value
    np.savez(shard, frames=frames, offsets=offsets)
    return rec["name"]


@pytest.mark.parametrize(("column", "value", "error"), [
    (7 + 3, 1e6, r"frame 40: left_knee_joint = 1e\+06 rad, outside its range \[-0.08727, "
                 r"2.88\] rad \+ 0.5 rad margin"),
    (0, 5000.0, r"frame 39 -> 40: the root moves 5000 m \(2.5e\+05 m/s at 50 fps"),
    (slice(3, 7), 0.0, r"root_quat frame 40 is a zero quaternion"),
    (7 + 20, np.nan, r"frame 40: joints left_wrist_pitch_joint = nan"),
])
def test_the_corpus_reader_refuses_an_implausible_motion_by_motion_frame_and_value(
        corpus_dir, column, value, error):
    """On main the corpus reader loaded these into training unchecked."""
    name = _spoil_shard(corpus_dir, 2, 40, column, value)
    with pytest.raises(ValueError, match=rf"shard_000.npz motion '{name}': {error}"):
        load_corpus(corpus_dir)


def test_a_corpus_motion_need_not_start_standing(tmp_path):
    """Corpus motions are windows of longer clips: the start rules of a motion file (an
    upright pelvis, a standing height) do not apply; the per-frame ones do."""
    rng = np.random.default_rng(5)
    f = _walk(100, 0.3, 0.0, rng)
    f[:, 2] = 0.25  # lying, on its back
    f[:, 3:7] = math3d.mul(math3d.from_yaw(np.zeros(100)),
                           np.tile([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0], (100, 1)))
    write_corpus([single_label("get_up_0", f, "get_up", ("get up",), source="test")],
                 tmp_path, name="lying")
    np.testing.assert_allclose(load_corpus(tmp_path).motion_frames(0), f, atol=1e-6)


def test_an_unreadable_shard_is_named(corpus_dir):
    (corpus_dir / "shard_000.npz").write_bytes(b"not a zip")
    with pytest.raises(CorpusError, match=r"shard_000.npz: cannot read the shard"):
        load_corpus(corpus_dir)
