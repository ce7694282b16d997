"""``rbfm-sdk bench``: the demo bundle's closed loop and its open-loop baseline on the
batched engine, written to results.json and table.md."""

from __future__ import annotations

import json

import numpy as np

from rbfm_sdk.cli import main


def test_bench_writes_results_and_a_table_for_each_system(tmp_path, capsys):
    out = tmp_path / "bench"
    rc = main(["bench", "--episodes", "2", "--systems", "closed,open", "--seed", "4",
               "--duration", "3", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert list(res["systems"]) == ["closed", "open"]
    for name, sysres in res["systems"].items():
        eps = sysres["episodes"]
        assert [e["seed"] for e in eps] == [4, 5]
        assert [e["text"] for e in eps] == ["wave right hand", "walk forward"]
        for e in eps:
            assert 0.0 <= e["survival"] <= 1.0 and (e["fault"] or e["survival"] == 1.0)
            assert e["fault"] == "fall" if e["fell"] else e["fault"] != "fall"
            if not e["fault"]:
                assert e["tracked_ticks"] > 50, (name, e)
                assert 0.0 < e["mpjpe_mm"] <= e["max_mpjpe_mm"] < 1e4
                assert e["jerk_rad_s3"] > 0.0
            assert abs(np.hypot(*e["push"]["force_n"][:2]) - 100.0) < 1e-9
            assert e["success"] == (not e["fault"] and e["max_mpjpe_mm"] < 100.0)
        agg = sysres["aggregate"]
        assert agg["episodes"] == 2
        assert agg["success_rate"] == sum(e["success"] for e in eps) / 2
        # the batched engine made fewer BFM calls than it served rows
        assert sysres["tracker_calls"]["tracker (torchscript)"] < \
            sysres["tracker_rows"]["tracker (torchscript)"]
    # the two systems are different runs of the same cases: the same pushes, other motions
    closed, opened = (res["systems"][s]["episodes"] for s in ("closed", "open"))
    assert [e["push"] for e in closed] == [e["push"] for e in opened]
    assert [e["mpjpe_mm"] for e in closed] != [e["mpjpe_mm"] for e in opened]
    refs = sorted(p.name for p in (out / "references").iterdir())
    assert refs == ["open_000.npz", "open_001.npz"]
    assert np.load(out / "references" / refs[0])["frames"].shape[1] == 36
    md = (out / "table.md").read_text()
    assert md.splitlines()[0].startswith("| system | episodes | success |")
    assert sum(line.startswith(("| closed |", "| open |")) for line in md.splitlines()) == 2
    assert "| closed | 2 |" in capsys.readouterr().out


def test_bench_refuses_an_unknown_system(tmp_path, capsys):
    rc = main(["bench", "--systems", "closed,teleport", "--out", str(tmp_path)])
    assert rc != 0
    assert "teleport" in capsys.readouterr().err
    assert not (tmp_path / "results.json").exists()
