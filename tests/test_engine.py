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


def test_an_older_onnx_planner_is_left_to_torchscript_by_auto_and_refused_by_name(tmp_path):
    """A bundle exported before the guidance branches became an input axis (format
    onnx-opset18-1): ``auto`` runs it on TorchScript; ``--engine onnx`` says what to do."""
    import onnx
    from onnx import TensorProto, helper

    from rbfm_sdk.errors import BundleError
    from rbfm_sdk.exporters.onnx import OnnxFormat
    from rbfm_sdk.models.configs import PlannerConfig

    old = tmp_path / "bundle"
    shutil.copytree(DEMO_BUNDLE, old)
    manifest = json.loads((old / "manifest.json").read_text())
    manifest["engines"]["onnx"]["format_version"] = "onnx-opset18-1"
    (old / "manifest.json").write_text(json.dumps(manifest))
    assert pick_engine(old) == "torchscript"
    assert pick_engine(old, "onnx") == "onnx"  # asked for: the loader decides

    names = ("prefix", "text", "target", "has_text", "has_target", "noise", "w_text", "w_target")
    inputs = [helper.make_tensor_value_info(n, TensorProto.FLOAT, None) for n in names]
    out = helper.make_tensor_value_info("out", TensorProto.FLOAT, None)
    graph = helper.make_graph([helper.make_node("Identity", ["noise"], ["out"])], "v1",
                              inputs, [out])
    path = tmp_path / "planner.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), path)
    with pytest.raises(BundleError, match=r"planner.onnx: inputs .*has_text.*older exporter; "
                                          r"export the bundle again"):
        OnnxFormat().load_planner(path, PlannerConfig.demo())
