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


def _stand_rows(robot, n: int, order: str = "xyzw") -> np.ndarray:
    rows = np.zeros((n, 36))
    rows[:, 2] = robot.initial_root_pos_m[2]
    quat = math3d.from_yaw(np.full(n, 1.2))  # facing 69° off +x: the order shows
    rows[:, 3:7] = math3d.wxyz_to_xyzw(quat) if order == "xyzw" else quat
    rows[:, 7:] = robot.default_q
    return rows


def test_import_refuses_an_implausible_file_by_name_and_writes_nothing(tmp_path, robot, capsys):
    np.savetxt(tmp_path / "stand1_subject2.csv", _stand_rows(robot, 60), delimiter=",")
    bad = _stand_rows(robot, 60)
    bad[30:, 7 + 3] = 500.0  # on main: imported, then the curator's joint_limit
    np.savetxt(tmp_path / "broken1_subject2.csv", bad, delimiter=",")
    out = tmp_path / "corpus"
    rc = main(["train", "corpus", "--out", str(out), "--import",
               str(tmp_path / "stand1_subject2.csv"), str(tmp_path / "broken1_subject2.csv")])
    assert rc == 2 and not out.exists()
    assert ("error: broken1_subject2.csv: frame 30: left_knee_joint = 500 rad, outside its "
            "range [-0.08727, 2.88] rad + 0.5 rad margin") in capsys.readouterr().err


def test_import_reads_a_stated_fps_and_quaternion_order(tmp_path, robot, capsys):
    path = tmp_path / "stand1_subject2.csv"
    np.savetxt(path, _stand_rows(robot, 121, order="wxyz"), delimiter=",")  # 1 s at 120 fps
    out = tmp_path / "corpus"
    assert main(["train", "corpus", "--out", str(out), "--import", str(path)]) == 2
    assert "the quaternions look wxyz — state it: --quat-order wxyz" in capsys.readouterr().err
    assert main(["train", "corpus", "--out", str(out), "--import", str(path), "--fps", "120",
                 "--quat-order", "wxyz"]) == 0
    c = load_corpus(out)
    assert c.records[0]["n_frames"] == 51  # 1 s at 50 fps
    # anchored facing +x: the order was read right (the wrong one is tilted 111°)
    np.testing.assert_allclose(c.motion_frames(0)[:, 3:7], [[1.0, 0, 0, 0]] * 51, atol=1e-6)
    assert main(["train", "corpus", "--out", str(out), "--fps", "120"]) == 2
