"""``export_bundle`` / ``rbfm-sdk export``: real TorchScript round trips, parity, refusal,
checkpoints loaded with ``weights_only=True``, the manifest contents."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from rbfm_sdk.bundle import load_bundle, sha256_file
from rbfm_sdk.cli import main
from rbfm_sdk.errors import BundleError
from rbfm_sdk.exporters.bundle_writer import ExportResult, export_bundle, relative_error
from rbfm_sdk.exporters.torchscript import TorchScriptFormat
from rbfm_sdk.models.adapters import torch_sample_fn, torch_step_fn
from rbfm_sdk.models.checkpoint import (
    load_planner_checkpoint,
    load_tracker_checkpoint,
    read_checkpoint,
    save_checkpoint,
    tracker_gains,
)
from rbfm_sdk.models.planner import PlannerConfig, build_planner
from rbfm_sdk.models.tracker import TrackerConfig, build_tracker

TINY_PLANNER = PlannerConfig(n_layers=1, d_model=32, n_heads=2, sample_steps=2)
TINY_TRACKER = TrackerConfig(n_layers=1, d_model=16, n_heads=2)


def tiny_models(seed: int = 0):
    torch.manual_seed(seed)
    planner = build_planner(TINY_PLANNER)
    planner.net.set_normalization(torch.linspace(-1, 1, 36), torch.linspace(0.5, 2, 36))
    return planner, build_tracker(TINY_TRACKER)


def make_tiny_bundle(robot, out: Path, seed: int = 0, **kwargs) -> ExportResult:
    planner, tracker = tiny_models(seed)
    return export_bundle(planner=planner, planner_cfg=TINY_PLANNER, tracker=tracker,
                         tracker_cfg=TINY_TRACKER, robot=robot, out_dir=out, **kwargs)


def test_export_writes_hashed_files_and_a_complete_manifest(robot, tmp_path):
    result = make_tiny_bundle(robot, tmp_path / "b")
    files = sorted(p.name for p in (tmp_path / "b").iterdir())
    assert files == ["manifest.json", "planner.pt", "tracker.pt"]
    assert [p.name for p in tmp_path.iterdir()] == ["b"]  # no temporary left behind
    m = json.loads((tmp_path / "b" / "manifest.json").read_text())
    assert m == result.manifest
    assert m["schema_version"] == 1
    assert m["robot"]["joint_names"] == list(robot.joint_names) and m["robot"]["fps"] == 50
    assert (m["motion"]["prefix_len"], m["motion"]["chunk_len"]) == (20, 40)
    assert m["planner"]["config"] == TINY_PLANNER.to_dict()
    np.testing.assert_allclose(m["planner"]["state_std"], np.linspace(0.5, 2, 36), rtol=1e-6)
    assert m["tracker"]["obs"]["goal_offsets"] == list(TINY_TRACKER.obs.goal_offsets)
    assert m["action"]["semantics"] == "q_target_rad = default_q_rad + action_scale * a"
    assert m["action"]["kp_nm_per_rad"] == list(robot.kp)
    assert m["text_encoder"]["dim"] == 384 and "Apache-2.0" in m["text_encoder"]["licence_note"]
    assert m["versions"]["torch"] == torch.__version__
    for name in ("planner.pt", "tracker.pt"):
        assert m["files"][name]["sha256"] == sha256_file(tmp_path / "b" / name)
    assert set(result.parity) == {"torchscript/planner.pt", "torchscript/tracker.pt"}
    assert all(err <= 1e-5 for err in result.parity.values())


def test_torchscript_round_trip_reproduces_eager(robot, tmp_path):
    planner, tracker = tiny_models(3)
    fmt = TorchScriptFormat()
    fmt.save_planner(planner, TINY_PLANNER, tmp_path / "planner.pt")
    fmt.save_tracker(tracker, TINY_TRACKER.obs, tmp_path / "tracker.pt")
    loaded_p = fmt.load_planner(tmp_path / "planner.pt", TINY_PLANNER)
    loaded_t = fmt.load_tracker(tmp_path / "tracker.pt", TINY_TRACKER.obs)
    eager_p, eager_t = torch_sample_fn(planner), torch_step_fn(tracker)
    rng = np.random.default_rng(0)
    for has_text, has_target in ((False, False), (True, True), (False, True)):
        args = (rng.normal(size=(20, 36)).astype(np.float32),
                rng.normal(size=384).astype(np.float32),
                rng.normal(size=3).astype(np.float32), has_text, has_target, 11, 2.5, 1.5)
        assert relative_error(loaded_p(*args), eager_p(*args)) <= 1e-5
    obs = TINY_TRACKER.obs
    args = (rng.normal(size=(obs.history_len, obs.proprio_dim)).astype(np.float32),
            rng.normal(size=(obs.history_len - 1, 29)).astype(np.float32),
            rng.normal(size=(obs.n_goals, obs.goal_dim)).astype(np.float32))
    assert relative_error(loaded_t(*args), eager_t(*args)) <= 1e-5


def test_a_bundles_frozen_models_read_back_into_their_eager_weights(robot, tmp_path):
    planner, tracker = tiny_models(5)
    make_tiny_bundle(robot, tmp_path / "b", seed=5)
    for kind, model in (("planner", planner.net), ("tracker", tracker)):
        cfg, state = read_checkpoint(tmp_path / "b", kind)
        assert cfg == (TINY_PLANNER if kind == "planner" else TINY_TRACKER).to_dict()
        want = model.state_dict()
        assert sorted(state) == sorted(want)
        for k, v in want.items():
            assert torch.equal(state[k], v), (kind, k)
    assert tracker_gains(tmp_path / "b") == (list(robot.kp), list(robot.kd))
    # a bundle re-exported from a bundle computes what it did
    assert main(["export", "--planner", str(tmp_path / "b"), "--tracker", str(tmp_path / "b"),
                 "--out", str(tmp_path / "again")]) == 0
    fmt, rng = TorchScriptFormat(), np.random.default_rng(0)
    args = (rng.normal(size=(20, 36)).astype(np.float32), rng.normal(size=384).astype(np.float32),
            rng.normal(size=3).astype(np.float32), True, True, 11, 2.5, 1.5)
    a, b = (fmt.load_planner(tmp_path / d / "planner.pt", TINY_PLANNER)(*args)
            for d in ("b", "again"))
    np.testing.assert_array_equal(a, b)
    again = json.loads((tmp_path / "again" / "manifest.json").read_text())
    assert again["action"]["kp_nm_per_rad"] == list(robot.kp)
    # another architecture's bundle is refused, naming the file
    m = json.loads((tmp_path / "b" / "manifest.json").read_text())
    m["planner"]["config"] = PlannerConfig(n_layers=1, d_model=32, n_heads=2,
                                           sample_steps=3).to_dict()
    (tmp_path / "b" / "manifest.json").write_text(json.dumps(m))
    with pytest.raises(BundleError, match=r"planner.pt: not frozen from .* code differs"):
        read_checkpoint(tmp_path / "b", "planner")


class _DriftingTorchScript(TorchScriptFormat):
    """A format whose written planner differs from the eager one (a broken exporter)."""

    def save_planner(self, sampler, cfg, path):
        drifted = build_planner(cfg)
        drifted.net.load_state_dict(sampler.net.state_dict())
        with torch.no_grad():
            drifted.net.out_proj.bias.add_(0.01)
        super().save_planner(drifted, cfg, path)


def test_export_refuses_a_bundle_that_fails_parity(robot, tmp_path):
    with pytest.raises(BundleError) as info:
        make_tiny_bundle(robot, tmp_path / "b", formats=(_DriftingTorchScript(),))
    msg = str(info.value)
    assert "parity check against eager failed, bundle not written" in msg
    assert "torchscript planner.pt: max relative error" in msg and "> 1e-05" in msg
    assert "tracker.pt" not in msg  # only the broken file is named
    assert list(tmp_path.iterdir()) == []  # nothing written, temporary removed


def test_export_refuses_to_overwrite_unless_asked(robot, tmp_path):
    make_tiny_bundle(robot, tmp_path / "b")
    with pytest.raises(BundleError, match="already exists"):
        make_tiny_bundle(robot, tmp_path / "b")
    before = sha256_file(tmp_path / "b" / "planner.pt")
    make_tiny_bundle(robot, tmp_path / "b", seed=1, overwrite=True)
    assert sha256_file(tmp_path / "b" / "planner.pt") != before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b"]


def test_checkpoints_round_trip_and_cli_export(robot, tmp_path, capsys):
    planner, tracker = tiny_models(5)
    save_checkpoint(tmp_path / "p.ckpt", "planner", TINY_PLANNER, planner, extra={"step": 7})
    kp = [float(v) for v in np.linspace(20, 80, 29)]
    save_checkpoint(tmp_path / "t.ckpt", "tracker", TINY_TRACKER, tracker,
                    extra={"kp_nm_per_rad": kp, "kd_nm_s_per_rad": [2.0] * 29})
    cfg, loaded = load_planner_checkpoint(tmp_path / "p.ckpt")
    assert cfg == TINY_PLANNER
    torch.testing.assert_close(loaded.net.state_std, planner.net.state_std)
    assert load_tracker_checkpoint(tmp_path / "t.ckpt")[0] == TINY_TRACKER
    rc = main(["export", "--planner", str(tmp_path / "p.ckpt"), "--tracker",
               str(tmp_path / "t.ckpt"), "--out", str(tmp_path / "bundle")])
    assert rc == 0
    out = capsys.readouterr().out
    assert "parity torchscript/planner.pt" in out and "random-init" not in out
    planner_b, _, manifest = load_bundle(tmp_path / "bundle", robot, warmup=False)
    assert manifest.planner == TINY_PLANNER
    np.testing.assert_array_equal(manifest.kp_nm_per_rad, kp)  # the tracker's own gains
    np.testing.assert_array_equal(manifest.kd_nm_s_per_rad, 2.0)
    prefix = np.tile(np.linspace(-1, 1, 36), (20, 1))
    want = torch_sample_fn(planner)(prefix.astype(np.float32), np.zeros(384, np.float32),
                                    np.ones(3, np.float32), False, True, 2, 2.5, 1.5)
    got = planner_b.plan(prefix, None, np.ones(3), seed=2)
    assert relative_error(got, want) <= 1e-5


def test_export_ships_the_planners_texts_encoded_and_the_bundle_serves_them(robot, tmp_path):
    """export --planner CKPT with a training run's text_embeddings.npz beside it: the bundle
    holds those texts (plus --texts) encoded by the SDK's encoder, hashed and named in the
    manifest; the runtime's planner side answers them without the model; a table the
    manifest names but does not hash is refused."""
    from rbfm_sdk.bundle import load_text_table, read_manifest
    from rbfm_sdk.runtime.runner import BundleModels
    from rbfm_sdk.text import MiniLMTextEncoder

    planner, tracker = tiny_models(3)
    run = tmp_path / "run"
    run.mkdir()
    save_checkpoint(run / "planner.pt", "planner", TINY_PLANNER, planner)
    save_checkpoint(tmp_path / "t.ckpt", "tracker", TINY_TRACKER, tracker)
    np.savez(run / "text_embeddings.npz", texts=np.array(["walk forward", "turn left"]),
             emb=np.zeros((2, 384), np.float32))  # a training table: only its texts are used
    (tmp_path / "more.txt").write_text("wave right hand\n\n")
    assert main(["export", "--planner", str(run / "planner.pt"), "--tracker",
                 str(tmp_path / "t.ckpt"), "--texts", str(tmp_path / "more.txt"),
                 "--out", str(tmp_path / "b")]) == 0
    manifest = read_manifest(tmp_path / "b", robot)
    assert manifest.text_embeddings == "text_embeddings.npz"
    assert "text_embeddings.npz" in manifest.raw["files"]
    table = load_text_table(manifest)
    assert sorted(table) == ["turn left", "walk forward", "wave right hand"]
    reference = MiniLMTextEncoder()
    for text, emb in table.items():
        np.testing.assert_array_equal(emb, reference.encode(text))  # what a run computes
    _, encoder = BundleModels(path=str(tmp_path / "b"), engine="torchscript",
                              preload_text=False).load_planner()
    assert encoder is not None and encoder.known == 3
    raw = json.loads((tmp_path / "b" / "manifest.json").read_text())
    del raw["files"]["text_embeddings.npz"]
    (tmp_path / "b" / "manifest.json").write_text(json.dumps(raw))
    with pytest.raises(BundleError, match="text_encoder.embeddings = 'text_embeddings.npz': "
                                          "not among the hashed files"):
        read_manifest(tmp_path / "b", robot)


def test_checkpoint_errors_name_the_file(tmp_path):
    torch.save({"format": "rbfm-tracker", "version": 1}, tmp_path / "t.ckpt")
    with pytest.raises(BundleError, match=r"t\.ckpt: format = 'rbfm-tracker', expected "
                                          r"'rbfm-planner'"):
        load_planner_checkpoint(tmp_path / "t.ckpt")
    # weights_only=True refuses arbitrary pickled objects
    torch.save({"format": "rbfm-planner", "obj": _DriftingTorchScript()}, tmp_path / "x.ckpt")
    with pytest.raises(BundleError, match=r"x\.ckpt: not a loadable checkpoint"):
        load_planner_checkpoint(tmp_path / "x.ckpt")
    planner, _ = tiny_models()
    save_checkpoint(tmp_path / "p.ckpt", "planner", PlannerConfig(n_layers=2, d_model=32,
                                                                   n_heads=2), planner)
    with pytest.raises(BundleError, match=r"p\.ckpt: weights do not match the config"):
        load_planner_checkpoint(tmp_path / "p.ckpt")


def test_cli_export_random_init_and_usage_error(tmp_path, capsys):
    assert main(["export", "--out", str(tmp_path / "x")]) == 2
    assert "needs --planner and --tracker checkpoints, or --random-init" in (
        capsys.readouterr().err)
    assert main(["export", "--random-init", "--size", "demo", "--out",
                 str(tmp_path / "demo")]) == 0
    out = capsys.readouterr().out
    assert "random-init planner and tracker (demo size" in out
    manifest = json.loads((tmp_path / "demo" / "manifest.json").read_text())
    assert manifest["planner"]["config"] == PlannerConfig.demo().to_dict()
    assert manifest["tracker"]["config"] == TrackerConfig.demo().to_dict()


@pytest.mark.slow
def test_onnx_copy_matches_torchscript_engine(robot, tmp_path):
    """Both formats in one bundle; ONNX Runtime reproduces the TorchScript engine's outputs
    (same seeded noise) for every condition combination, and the tracker step."""
    result = make_tiny_bundle(robot, tmp_path / "b", formats=("torchscript", "onnx"))
    assert {"onnx/planner.onnx", "onnx/tracker.onnx"} <= set(result.parity)
    assert all(err <= 1e-5 for err in result.parity.values())
    assert result.manifest["engines"]["onnx"]["planner"] == "planner.onnx"
    ts_planner, ts_tracker, _ = load_bundle(tmp_path / "b", robot, warmup=False)
    ox_planner, ox_tracker, _ = load_bundle(tmp_path / "b", robot, engine="onnx", warmup=False)
    rng = np.random.default_rng(4)
    prefix = rng.normal(size=(20, 36))
    text = rng.normal(size=384)
    for t, g in ((None, None), (text, None), (None, np.ones(3)), (text, np.ones(3))):
        want = ts_planner.plan(prefix, t, g, seed=21)
        assert relative_error(ox_planner.plan(prefix, t, g, seed=21), want) <= 1e-5
    obs = TINY_TRACKER.obs
    args = (rng.normal(size=(obs.history_len, obs.proprio_dim)).astype(np.float32),
            rng.normal(size=(obs.history_len - 1, 29)).astype(np.float32),
            rng.normal(size=(obs.n_goals, obs.goal_dim)).astype(np.float32))
    assert relative_error(ox_tracker.forward_raw(*args), ts_tracker.forward_raw(*args)) <= 1e-5


def test_a_model_with_a_non_finite_output_fails_parity_and_nothing_is_written(robot, tmp_path):
    """A NaN anywhere, eager or exported, is never 'at parity' (``max(0.0, nan)`` is 0.0:
    the worst-case fold used to drop it and such a tracker was exported)."""
    assert relative_error(np.array([1.0, np.nan]), np.array([1.0, 2.0])) == float("inf")
    assert relative_error(np.array([1.0, 2.0]), np.array([np.inf, 2.0])) == float("inf")
    assert relative_error(np.array([1.0, 2.0]), np.array([1.0, 2.0])) == 0.0
    planner, tracker = tiny_models(0)
    with torch.no_grad():
        next(tracker.parameters()).fill_(float("nan"))
    with pytest.raises(BundleError, match=r"parity check against eager failed, bundle not "
                                          r"written: torchscript tracker.pt: a non-finite "
                                          r"output \(exported or eager\) or a wrong shape"):
        export_bundle(planner=planner, planner_cfg=TINY_PLANNER, tracker=tracker,
                      tracker_cfg=TINY_TRACKER, robot=robot, out_dir=tmp_path / "b")
    assert not (tmp_path / "b").exists()
