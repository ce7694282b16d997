"""Which inference engine a bundle runs on (``run --engine auto|torchscript|onnx``)."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.runtime.runner import DEMO_BUNDLE, BundleModels, pick_engine


def test_auto_picks_onnx_runtime_where_the_bundle_has_onnx_models(tmp_path):
    assert pick_engine(DEMO_BUNDLE) == "onnx"  # the demo bundle ships both, parity-checked
    assert pick_engine(DEMO_BUNDLE, "torchscript") == "torchscript"
    assert BundleModels(path=str(DEMO_BUNDLE)).engine == "onnx"
    ts_only = tmp_path / "bundle"
    shutil.copytree(DEMO_BUNDLE, ts_only, ignore=shutil.ignore_patterns("*.onnx"))
    manifest = json.loads((ts_only / "manifest.json").read_text())
    del manifest["engines"]["onnx"]
    for name in ("planner.onnx", "tracker.onnx"):
        del manifest["files"][name]
    (ts_only / "manifest.json").write_text(json.dumps(manifest))
    assert BundleModels(path=str(ts_only)).engine == "torchscript"


def test_an_unknown_engine_is_refused_with_the_valid_ones():
    with pytest.raises(ConfigError, match="engine = 'tensorrt': valid: auto, torchscript, onnx"):
        BundleModels(path=str(DEMO_BUNDLE), engine="tensorrt")


def test_both_engines_of_the_demo_bundle_give_the_same_tracker_targets(robot):
    """The loop's tracker on ONNX Runtime and on TorchScript, the same observations."""
    from rbfm_sdk.hal.mock import MockBackend

    with MockBackend(robot) as hal:
        state = hal.read_state()
    root = state.root
    assert root is not None
    frame = np.concatenate([root.pos_m, root.quat_wxyz, state.q_rad])
    out = {}
    for engine in ("torchscript", "onnx"):
        tracker = BundleModels(path=str(DEMO_BUNDLE), engine=engine).load_tracker()
        goals = np.tile(frame, (len(tracker.goal_offsets), 1))
        tracker.reset(state, root)
        out[engine] = [np.array(tracker.act(state, root, goals)) for _ in range(5)]
    np.testing.assert_allclose(out["onnx"], out["torchscript"], atol=1e-4)
