"""``rbfm-sdk bench``: the demo bundle's closed loop and its open-loop baseline on the
batched engine, written to results.json and table.md."""

from __future__ import annotations

import io
import json
import shutil

import numpy as np
import pytest

from rbfm_sdk.bench.suite import SYSTEMS, cases, load_prompts, run_config
from rbfm_sdk.cli import main
from rbfm_sdk.commands import bench as bench_cmd
from rbfm_sdk.runtime.chunks import EnsembleMode


def test_bench_writes_results_and_a_table_for_each_system(tmp_path, capsys):
    out = tmp_path / "bench"
    rc = main(["bench", "--episodes", "3", "--systems", "closed,open", "--seed", "4",
               "--duration", "3", "--out", str(out)])
    assert rc == 0
    res = json.loads((out / "results.json").read_text())
    assert list(res["systems"]) == ["closed", "open"]
    prompts = load_prompts()
    for name, sysres in res["systems"].items():
        eps = sysres["episodes"]
        assert [e["seed"] for e in eps] == [4, 5, 6]
        # the held-out prompt set's first text, script and target
        assert [(e["kind"], e["text"], e["script"], e["target"]) for e in eps] == \
            [(p.kind, p.text, p.script, p.target) for p in prompts[:3]]
        assert [e["kind"] for e in eps] == ["text", "script", "target"]
        target = eps[2]
        if name == "closed":  # scored by the runtime's reaching session
            assert isinstance(target["reached"], bool) and target["min_distance_m"] > 0.0
        else:
            assert target["reached"] is None
        assert eps[0]["reached"] is None and eps[1]["reached"] is None
        for e in eps:
            assert 0.0 <= e["survival"] <= 1.0 and (e["fault"] or e["survival"] == 1.0)
            assert e["survival_s"] == (e["t_fault_s"] if e["fault"] else 3.0)  # (< 32 s)
            assert e["horizon_s"] == 3.0
            assert e["fault"] == "fall" if e["fell"] else e["fault"] != "fall"
            if not e["fault"]:
                assert e["tracked_ticks"] > 50, (name, e)
                assert 0.0 < e["mpjpe_mm"] <= e["max_mpjpe_mm"] < 1e4
                assert e["jerk_rad_s3"] > 0.0
                assert e["seams"] >= 2, (name, e)  # replans every ~0.6 s
                if name == "closed":  # the planner's seams: a few mm
                    assert 0.0 < e["ref_jump_mm"] < e["smoothness_mm"] < 100.0, e
                else:  # open: chunk after chunk of one fixed motion, seamless
                    assert e["smoothness_mm"] < 1e-9 and e["ref_jump_mm"] < 1e-9, e
            assert abs(np.hypot(*e["push"]["force_n"][:2]) - 100.0) < 1e-9
            assert e["success"] == (not e["fault"] and e["max_mpjpe_mm"] < 100.0)
        agg = sysres["aggregate"]
        assert agg["episodes"] == 3
        assert agg["success_rate"] == sum(e["success"] for e in eps) / 3
        assert agg["reach_episodes"] == (1 if name == "closed" else 0)
        # the batched engine made fewer BFM calls than it served rows
        assert sysres["tracker_calls"]["tracker (torchscript)"] < \
            sysres["tracker_rows"]["tracker (torchscript)"]
    # the two systems are different runs of the same cases: the same pushes, other motions
    closed, opened = (res["systems"][s]["episodes"] for s in ("closed", "open"))
    assert [e["push"] for e in closed] == [e["push"] for e in opened]
    assert [e["mpjpe_mm"] for e in closed] != [e["mpjpe_mm"] for e in opened]
    refs = sorted(p.name for p in (out / "references").iterdir())
    assert refs == ["open_000.npz", "open_001.npz", "open_002.npz"]
    assert np.load(out / "references" / refs[0])["frames"].shape[1] == 36
    md = (out / "table.md").read_text()
    assert md.splitlines()[0].startswith("| system | episodes | success |")
    assert sum(line.startswith(("| closed |", "| open |")) for line in md.splitlines()) == 2
    assert "| closed | 3 |" in capsys.readouterr().out


def test_bench_refuses_an_unknown_system(tmp_path, capsys):
    rc = main(["bench", "--systems", "closed,teleport", "--out", str(tmp_path)])
    assert rc != 0
    err = capsys.readouterr().err
    assert "teleport" in err
    for name in SYSTEMS:  # the error lists every valid name
        assert name in err
    assert not (tmp_path / "results.json").exists()


def test_each_ablation_is_the_closed_loop_with_one_setting_changed():
    case = cases(1, 7, pushes=True, duration_s=3.0)[0]
    closed = run_config("closed", case, 3.0, None)
    assert set(SYSTEMS) == {"closed", "open", "latest", "act", "crossfade", "n-buf=5",
                            "n-buf=20", "no-ego-reset"}
    for mode in EnsembleMode:
        c = run_config(mode.value, case, 3.0, None)
        assert c.ensemble.mode is mode
        assert c.replan == closed.replan and c.text == closed.text
        assert c.pushes == closed.pushes and c.duration_s == closed.duration_s
    for n in (5, 20):
        c = run_config(f"n-buf={n}", case, 3.0, None)
        assert c.replan.n_buf == n and c.replan.seed == closed.replan.seed == 7
        assert c.ensemble == closed.ensemble
    assert closed.replan.n_buf == 10 and closed.ensemble.mode is EnsembleMode.CROSSFADE


EXACT = ["--episodes", "2", "--systems", "closed,crossfade,latest", "--seed", "2",
         "--duration", "2", "--exact"]


def _outcome(res):
    """What must not depend on how the episodes were split: every row and aggregate."""
    return {s: (r["episodes"], r["aggregate"]) for s, r in res["systems"].items()}


@pytest.fixture(scope="module")
def exact_run(tmp_path_factory):
    """One uninterrupted ``--exact --workers 1`` bench: the reference of the tests below."""
    out = tmp_path_factory.mktemp("exact") / "bench"
    assert main(["bench", *EXACT, "--out", str(out)]) == 0
    return out


def test_ablations_run_on_the_same_episodes_with_intervals(exact_run):
    res = json.loads((exact_run / "results.json").read_text())
    closed, cross, latest = (res["systems"][s] for s in ("closed", "crossfade", "latest"))
    # crossfade is the runtime's default: the ablation path changes nothing else
    assert cross["episodes"] == closed["episodes"]
    assert [e["push"] for e in latest["episodes"]] == [e["push"] for e in closed["episodes"]]
    assert [e["mpjpe_mm"] for e in latest["episodes"]] != \
        [e["mpjpe_mm"] for e in closed["episodes"]]
    for sysres in res["systems"].values():
        a = sysres["aggregate"]
        assert sysres["ran"] == 2
        for key in ("success_rate", "fall_rate"):
            lo, hi = a[key + "_ci"]
            assert 0.0 <= lo <= a[key] <= hi <= 1.0
        for key in ("survival", "survival_s", "mpjpe_mm", "smoothness_mm", "ref_jump_mm",
                    "jerk_rad_s3"):
            lo, hi = a[key + "_ci"]
            assert lo <= a[key] <= hi
        assert a["survival_s_ci"][1] <= 3.0  # not past the episodes' 3 s
    md = (exact_run / "table.md").read_text()
    assert "Wilson" in md and "Student's t" in md and "| smoothness mm |" in md
    # latest executes each seam's jump whole, crossfade blends it in
    for e in latest["episodes"]:
        assert e["ref_jump_mm"] == pytest.approx(e["smoothness_mm"], rel=1e-9)
    for e in closed["episodes"]:
        assert e["ref_jump_mm"] < 0.5 * e["smoothness_mm"]
    assert "| latest | 2 |" in md and " [" in md.splitlines()[2]


def test_a_resumed_bench_reruns_only_the_missing_episodes(exact_run, tmp_path):
    out = tmp_path / "bench"
    shutil.copytree(exact_run, out)
    first = json.loads((out / "results.json").read_text())
    (out / "episodes" / "latest" / "001.json").unlink()  # killed before it was written
    stale = out / "episodes" / "closed" / "000.json"  # recorded under another config
    rec = json.loads(stale.read_text())
    rec["key"]["duration_s"] = 5.0
    stale.write_text(json.dumps(rec))
    kept = out / "episodes" / "crossfade" / "000.json"
    kept_text = kept.read_text()
    assert main(["bench", *EXACT, "--out", str(out)]) == 0
    res = json.loads((out / "results.json").read_text())
    assert {s: r["ran"] for s, r in res["systems"].items()} == \
        {"closed": 1, "crossfade": 0, "latest": 1}
    assert kept.read_text() == kept_text
    assert json.loads(stale.read_text())["key"]["duration_s"] == 2.0
    assert _outcome(res) == _outcome(first)


def test_the_job_crosses_to_the_workers_as_it_is(tmp_path):
    """The job goes to worker processes and Ray tasks pickled: it comes back equal, frozen,
    and keys and places the records as the driver does."""
    import dataclasses
    import pickle

    from rbfm_sdk.bench.job import BenchJob, BundleChoice
    from rbfm_sdk.bench.records import record_key, record_path

    job = BenchJob(out=str(tmp_path), episodes=2, seed=4, pushes=True, duration_s=2.0,
                   bundle="b", engine="torchscript", exact=True,
                   variants={"v": BundleChoice(bundle="vb", engine="onnx")},
                   texts={"walk forward": [0.5, -0.25]})
    back = pickle.loads(pickle.dumps(job))
    assert back == job
    with pytest.raises(dataclasses.FrozenInstanceError):
        back.seed = 5  # type: ignore[misc]
    c = job.cases()[1]
    assert record_key(back, "v", c) == record_key(job, "v", c)
    assert record_key(job, "v", c)["bundle"] == "vb" and job.base_system("v") == "closed"
    assert record_key(job, "closed", c)["engine"] == "torchscript"
    assert record_path(back, "v", 1) == tmp_path / "episodes" / "v" / "001.json"


class _Terminal(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_the_progress_bar_shows_an_eta_on_a_terminal_only():
    tty = _Terminal()
    bar = bench_cmd.progress_bar(4, file=tty)
    bar.update(500)  # thousandths of an episode
    bar.update(1500)
    bar.close()
    text = tty.getvalue()
    assert "2.0/4.0 episodes" in text and "<" in text  # elapsed<remaining
    log = io.StringIO()  # a redirected run: no bar lines in its log
    bar = bench_cmd.progress_bar(4, file=log)
    bar.update(4000)
    bar.close()
    assert log.getvalue() == ""


def test_two_workers_give_what_one_gives(exact_run, tmp_path, monkeypatch):
    updates: list[float] = []
    tty = _Terminal()
    inner = bench_cmd.progress_bar

    def spy(total, file=None):
        bar = inner(total, file=tty)
        update = bar.update
        bar.update = lambda n: (updates.append(n), update(n))[1]
        return bar

    monkeypatch.setattr(bench_cmd, "progress_bar", spy)
    out = tmp_path / "bench"
    assert main(["bench", *EXACT, "--workers", "2", "--out", str(out)]) == 0
    # the workers' progress reached the parent, also between the episodes' ends
    assert sum(updates) == 6 * bench_cmd.MILLI
    assert sum(0 < u < bench_cmd.MILLI for u in updates) >= 2, updates
    assert "6.0/6.0 episodes" in tty.getvalue()
    res = json.loads((out / "results.json").read_text())
    assert res["config"]["workers"] == 2
    assert {s: r["ran"] for s, r in res["systems"].items()} == \
        {"closed": 2, "crossfade": 2, "latest": 2}
    assert _outcome(res) == _outcome(json.loads((exact_run / "results.json").read_text()))
