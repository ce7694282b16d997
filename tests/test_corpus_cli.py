"""`rbfm-sdk train corpus --import`: files in, curated corpus with a card out."""

from __future__ import annotations

import json

import numpy as np

from rbfm_sdk import math3d
from rbfm_sdk.cli import main
from rbfm_sdk.training.corpus import load_corpus


def test_import_lafan_csv_through_the_cli(tmp_path, robot, capsys):
    n = 60  # 2 s at 30 fps: standing in the default pose, sunk 3 cm (repaired)
    rows = np.zeros((n, 36))
    rows[:, 2] = robot.initial_root_pos_m[2] - 0.03
    rows[:, 3:7] = math3d.wxyz_to_xyzw(np.tile([1.0, 0, 0, 0], (n, 1)))
    rows[:, 7:] = robot.default_q
    np.savetxt(tmp_path / "stand1_subject2.csv", rows, delimiter=",")
    bad = rows.copy()
    bad[:, 7 + 3] = 3.1  # knee 0.22 rad beyond its limit: read, then rejected by the curator
    np.savetxt(tmp_path / "broken1_subject2.csv", bad, delimiter=",")
    out = tmp_path / "corpus"
    assert main(["train", "corpus", "--out", str(out), "--import",
                 str(tmp_path / "stand1_subject2.csv"), str(tmp_path / "broken1_subject2.csv"),
                 "--text", "stand still"]) == 0
    c = load_corpus(out)
    assert [r["name"] for r in c.records] == ["stand1_subject2"]
    assert c.records[0]["n_frames"] == 99  # (60 - 1) / 30 s at 50 fps, plus the first frame
    card = json.loads((out / "card.json").read_text())
    assert card["curation"]["rejected"]["joint_limit"] == 1
    assert card["curation"]["repaired"] == {"height_offset": 1}
    assert c.segments(0)[0].texts == ("stand still",)
    assert "1 motions" in capsys.readouterr().out
