"""``rbfm-sdk bench --variant NAME=DIR`` (the closed loop on another bundle, same episodes and
seeds) and the plots written with results.json."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
from PIL import Image

from rbfm_sdk.bench.plots import SURVIVAL_CAP_S, survival_curve
from rbfm_sdk.cli import main
from rbfm_sdk.runtime.runner import DEMO_BUNDLE, BundleModels

RUN = ["--episodes", "1", "--systems", "closed", "--seed", "3", "--duration", "1.5",
       "--exact"]


@pytest.fixture(scope="module")
def copy_bundle(tmp_path_factory):
    d = tmp_path_factory.mktemp("variant") / "demo_copy"
    shutil.copytree(DEMO_BUNDLE, d)
    return d


@pytest.fixture(scope="module")
def variant_run(copy_bundle, tmp_path_factory):
    """closed on the demo bundle and ``copy`` on a copy of it; which bundles' trackers the
    engines loaded."""
    loaded: list[str] = []
    inner = BundleModels.load_tracker

    def spy(self):
        loaded.append(self.path)
        return inner(self)

    mp = pytest.MonkeyPatch()
    mp.setattr(BundleModels, "load_tracker", spy)
    out = tmp_path_factory.mktemp("bench") / "bench"
    try:
        assert main(["bench", *RUN, "--variant", f"copy={copy_bundle}", "--out",
                     str(out)]) == 0
    finally:
        mp.undo()
    return out, loaded


def test_a_variant_is_closed_on_its_own_bundle_with_the_same_episodes(variant_run,
                                                                       copy_bundle):
    out, loaded = variant_run
    res = json.loads((out / "results.json").read_text())
    assert list(res["systems"]) == ["closed", "copy"]
    closed, copy = res["systems"]["closed"], res["systems"]["copy"]
    assert copy["bundle"] == str(copy_bundle) and closed["bundle"] == str(DEMO_BUNDLE)
    assert copy["variant_of"] == "closed" and closed["variant_of"] is None
    assert res["config"]["variants"] == {"copy": {"bundle": str(copy_bundle),
                                                  "engine": "torchscript"}}
    # the copy's files are the demo's: same manifest hash and, exact, the same episodes
    assert copy["bundle_sha256"] == closed["bundle_sha256"]
    assert copy["episodes"] == closed["episodes"] and copy["ran"] == 1
    # both bundles were loaded: checked up front (the copy), then by each engine
    assert loaded.count(str(copy_bundle)) == 2 and str(DEMO_BUNDLE) in loaded
    rec = json.loads((out / "episodes" / "copy" / "000.json").read_text())
    assert rec["key"]["bundle"] == str(copy_bundle)
    md = (out / "table.md").read_text()
    assert "| copy | 1 |" in md and f"copy: the closed loop with the planner and tracker " \
        f"of {copy_bundle}" in md


def test_plots_are_written_with_the_results(variant_run):
    out, _ = variant_run
    for name, min_size in (("success_falls.png", (500, 350)), ("survival.png", (500, 350))):
        path = out / name
        assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert path.stat().st_size > 10_000, name  # axes, bars / lines and labels
        with Image.open(path) as im:
            assert im.size[0] >= min_size[0] and im.size[1] >= min_size[1], (name, im.size)
            px = np.asarray(im.convert("RGB"))
        colours = len(np.unique(px.reshape(-1, 3), axis=0))
        assert colours > 20, (name, colours)  # not a blank canvas


def test_survival_curve_steps_down_at_each_fault_and_is_capped():
    eps = [{"t_fault_s": None}, {"t_fault_s": 2.5}, {"t_fault_s": 1.0}, {"t_fault_s": 40.0}]
    t, up = survival_curve(eps, 60.0)
    np.testing.assert_allclose(t, [0.0, 1.0, 2.5, SURVIVAL_CAP_S])
    np.testing.assert_allclose(up, [1.0, 0.75, 0.5, 0.5])
    t, up = survival_curve(eps[:1], 10.0)
    np.testing.assert_allclose(t, [0.0, 10.0])
    np.testing.assert_allclose(up, [1.0, 1.0])


def _refused(tmp_path, capsys, spec: str, *words: str) -> None:
    out = tmp_path / "bench"
    rc = main(["bench", *RUN, "--variant", spec, "--out", str(out)])
    assert rc != 0
    err = capsys.readouterr().err
    for w in words:
        assert w in err, (w, err)
    assert not out.exists()  # refused before any episode ran


def test_a_bundle_that_does_not_load_is_refused_before_any_episode(tmp_path, capsys,
                                                                    copy_bundle):
    broken = tmp_path / "broken"
    shutil.copytree(copy_bundle, broken)
    with open(broken / "planner.pt", "r+b") as f:  # a flipped byte: not the manifest's file
        f.seek(1000)
        b = f.read(1)
        f.seek(1000)
        f.write(bytes([b[0] ^ 0xFF]))
    _refused(tmp_path, capsys, f"bad={broken}", str(broken), "does not load",
             "planner.pt", "sha256")
    _refused(tmp_path, capsys, f"gone={tmp_path / 'nowhere'}", str(tmp_path / "nowhere"),
             "manifest.json missing")


def test_a_variant_needs_a_new_plain_name(tmp_path, capsys, copy_bundle):
    _refused(tmp_path, capsys, f"closed={copy_bundle}", "'closed' is taken")
    _refused(tmp_path, capsys, f"a/b={copy_bundle}", "NAME=DIR")
    _refused(tmp_path, capsys, str(copy_bundle), "NAME=DIR")
