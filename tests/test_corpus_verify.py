"""``rbfm-sdk train corpus --verify``: clips executed in the emulator, the measured frames
kept, the infeasible dropped with the reason on the card."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rbfm_sdk.cli import main
from rbfm_sdk.training.corpus import load_corpus
from tests.test_bench_tracking import lean, sway


@pytest.fixture(scope="module")
def verified(tmp_path_factory):
    root = tmp_path_factory.mktemp("verify")
    d = root / "motions"
    (d / "sub").mkdir(parents=True)
    np.savez(d / "sway.npz", frames=sway())
    np.savez(d / "sub" / "lean.npz", frames=lean())
    out = root / "corpus"
    rc = main(["train", "corpus", "--verify", "--motions", str(d), "--tracker", "pd",
               "--held-out", "0", "--out", str(out)])
    assert rc == 0
    return d, out


def test_the_feasible_clip_is_kept_and_the_infeasible_dropped_with_why(verified):
    d, out = verified
    card = json.loads((out / "verify.json").read_text())
    assert card["checked"] == 2 and card["kept"] == 1 and card["dropped"] == 1
    assert card["verified_under"]["tracker"] == "pd"
    assert list(card["dropped_clips"]) == ["sub/lean.npz"]
    why = card["dropped_clips"]["sub/lean.npz"]
    assert "root-relative MPJPE >= 100 mm" in why or "fell" in why, why
    md = (out / "VERIFY.md").read_text()
    assert "1 of 2 clips kept" in md and "sub/lean.npz" in md and why in md
    # the corpus the planner reads: the kept clip only, on the train split
    corpus = load_corpus(out)
    assert [r["name"] for r in corpus.records] == ["sway"]
    assert corpus.records[0]["split"] == "train" and card["splits"] == {"train": 1, "test": 0}
    dc = json.loads((out / "card.json").read_text())
    assert dc["curation"]["kept"] == 1 and "sub/lean.npz" in dc["curation"]["dropped_clips"]


def test_the_kept_frames_are_the_measured_state_of_a_plain_lockstep_run(verified, tmp_path):
    """Re-run the clip as ``rbfm-sdk run --lockstep --reference`` does, alone, and compare
    the corpus motion with what the robot measured there (not with the reference)."""
    from rbfm_sdk.bench.pd_tracker import PDModels
    from rbfm_sdk.bench.tracking import LEAD_IN_S, TAIL_S
    from rbfm_sdk.runtime.runner import RunConfig, Runtime, resolve_bundle

    d, out = verified
    frames = sway()
    ref = tmp_path / "sway.npz"
    np.savez(ref, frames=frames)
    cfg = RunConfig(hal="mujoco", lockstep=True, reference=str(ref),
                    duration_s=LEAD_IN_S + len(frames) / 50 + TAIL_S)
    with Runtime(cfg, PDModels(bundle=resolve_bundle(None, preload_text=False))) as rt:
        rt.run()
        a = rt.recorder.arrays()
    start = int(np.flatnonzero(np.all(np.isfinite(a["reference"]), axis=1))[0]) + 50
    measured = a["measured"][start:start + len(frames)]
    corpus = load_corpus(out)
    kept = corpus.motion_frames(0)
    assert kept.shape == (len(frames), 36)
    np.testing.assert_array_equal(kept, measured.astype(np.float32))
    # what the robot did, not what it was told: the arms lag the reference
    assert np.abs(kept[:, 7:] - frames[:, 7:]).max() > 1e-3


def test_verify_refuses_without_motions_and_names_the_flag(tmp_path, capsys):
    assert main(["train", "corpus", "--verify", "--out", str(tmp_path / "c")]) == 2
    assert "--motions" in capsys.readouterr().err
    assert main(["train", "corpus", "--verify", "--motions", str(tmp_path), "--tracker",
                 "bundle,pd", "--out", str(tmp_path / "c")]) == 2
    assert "--tracker" in capsys.readouterr().err
    assert main(["train", "corpus", "--verify", "--motions", str(tmp_path), "--held-out",
                 "1.5", "--out", str(tmp_path / "c")]) == 2
    assert "--held-out" in capsys.readouterr().err


def test_the_tracking_suite_reads_a_split_of_the_verified_corpus(verified, tmp_path, capsys):
    d, corpus = verified
    out = tmp_path / "bench"
    assert main(["bench", "--suite", "tracking", "--motions", str(corpus), "--split", "train",
                 "--trackers", "pd", "--no-pushes", "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    (ep,) = res["trackers"]["pd"]["episodes"]
    # the measured sway, played back under the same PD: tracked as closely as before
    assert ep["motion"] == "sway" and ep["success"], ep
    assert res["config"]["split"] == "train"
    capsys.readouterr()
    assert main(["bench", "--suite", "tracking", "--motions", str(corpus), "--split", "test",
                 "--trackers", "pd", "--out", str(out)]) == 2
    assert "no motion in split 'test'" in capsys.readouterr().err
    assert main(["bench", "--suite", "tracking", "--motions", str(d), "--split", "test",
                 "--trackers", "pd", "--out", str(out)]) == 2
    assert "not a corpus directory" in capsys.readouterr().err
