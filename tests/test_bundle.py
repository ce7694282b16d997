"""``load_bundle``: the Protocols it returns, and one clear message per problem (corrupted
file, wrong joint order, wrong schema version, fps, engine), all in one BundleError."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import yaml

from rbfm_sdk.bundle import load_bundle, read_manifest
from rbfm_sdk.cli import main
from rbfm_sdk.config import config_path, parse_robot_config
from rbfm_sdk.errors import BundleError
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.interfaces import Planner, Tracker
from rbfm_sdk.runtime.runner import pick_engine
from tests.test_export import TINY_PLANNER, TINY_TRACKER, make_tiny_bundle


@pytest.fixture(scope="module")
def pristine(robot, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bundles") / "tiny"
    make_tiny_bundle(robot, out)
    return out


@pytest.fixture
def bundle(pristine, tmp_path) -> Path:
    return Path(shutil.copytree(pristine, tmp_path / "bundle"))


def _robot_variant(edit) -> object:
    raw = yaml.safe_load(config_path("g1_29dof").read_text())
    edit(raw)
    return parse_robot_config(raw, source="variant.yaml")


def _edit_manifest(bundle: Path, edit) -> None:
    path = bundle / "manifest.json"
    m = json.loads(path.read_text())
    edit(m)
    path.write_text(json.dumps(m))


def _problems(exc: pytest.ExceptionInfo) -> list[str]:
    return [line[4:] for line in str(exc.value).splitlines() if line.startswith("  - ")]


def test_load_returns_working_planner_and_tracker(robot, bundle):
    planner, tracker, manifest = load_bundle(bundle, robot)
    assert isinstance(planner, Planner) and isinstance(tracker, Tracker)
    assert (planner.prefix_len, planner.chunk_len, planner.text_dim) == (20, 40, 384)
    assert manifest.planner == TINY_PLANNER and manifest.tracker == TINY_TRACKER
    stand = np.concatenate([[0, 0, 0.78, 1, 0, 0, 0], robot.default_q])
    chunk = planner.plan(np.tile(stand, (20, 1)), None, np.array([1.0, 0.5, 0.0]), seed=3)
    assert chunk.shape == (40, 36) and chunk.dtype == np.float64
    np.testing.assert_allclose(np.linalg.norm(chunk[:, 3:7], axis=1), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(
        chunk, planner.plan(np.tile(stand, (20, 1)), None, np.array([1.0, 0.5, 0.0]), seed=3))
    n = robot.n_joints
    state = RobotState(timestamp_s=0.0, q_rad=robot.default_q.copy(), dq_rad_s=np.zeros(n),
                       tau_est_nm=np.zeros(n), imu_quat_wxyz=np.array([1.0, 0, 0, 0]),
                       gyro_rad_s=np.zeros(3), accel_m_s2=np.zeros(3), motor_temp_c=np.zeros(n))
    root = RootPose(pos_m=stand[:3].copy(), quat_wxyz=stand[3:7].copy(), lin_vel_m_s=np.zeros(3),
                    ang_vel_rad_s=np.zeros(3), ground_truth=True)
    tracker.reset(state, root)
    q = tracker.act(state, root, np.tile(stand, (len(tracker.goal_offsets), 1)))
    assert q.shape == (n,) and np.all(np.isfinite(q))
    np.testing.assert_array_equal(tracker.kp_nm_per_rad, robot.kp)
    with pytest.raises(Exception, match="planner input prefix_h: shape"):
        planner.plan(np.zeros((19, 36)), None, None)
    # each process's half alone (planner worker / control loop) gives the same models
    from rbfm_sdk.bundle import load_planner, load_tracker

    only_planner, _ = load_planner(bundle, robot)
    np.testing.assert_array_equal(
        only_planner.plan(np.tile(stand, (20, 1)), None, np.array([1.0, 0.5, 0.0]), seed=3), chunk)
    only_tracker, _ = load_tracker(bundle, robot)
    only_tracker.reset(state, root)
    np.testing.assert_array_equal(
        only_tracker.act(state, root, np.tile(stand, (len(tracker.goal_offsets), 1))), q)


def test_corrupted_file_is_named(robot, bundle):
    data = bytearray((bundle / "tracker.pt").read_bytes())
    data[len(data) // 2] ^= 0xFF
    (bundle / "tracker.pt").write_bytes(bytes(data))
    with pytest.raises(BundleError) as info:
        load_bundle(bundle, robot)
    (problem,) = _problems(info)
    assert problem.startswith("tracker.pt: sha256 mismatch (manifest ")
    assert problem.endswith("the file is corrupted or was modified")


def test_missing_file_is_named(robot, bundle):
    (bundle / "planner.pt").unlink()
    with pytest.raises(BundleError, match="planner.pt: listed in the manifest but missing"):
        load_bundle(bundle, robot)


def test_wrong_joint_order_names_each_joint(bundle):
    def swap(raw):
        raw["joints"][3], raw["joints"][4] = raw["joints"][4], raw["joints"][3]

    with pytest.raises(BundleError) as info:
        load_bundle(bundle, _robot_variant(swap))
    assert _problems(info) == [
        "robot.joint_names[3]: bundle has 'left_knee_joint' where variant.yaml has "
        "'left_ankle_pitch_joint' (joint order must be the SDK motor order)",
        "robot.joint_names[4]: bundle has 'left_ankle_pitch_joint' where variant.yaml has "
        "'left_knee_joint' (joint order must be the SDK motor order)",
    ]


def test_wrong_schema_version_is_named(robot, bundle):
    _edit_manifest(bundle, lambda m: m.update(schema_version=2))
    with pytest.raises(BundleError) as info:
        load_bundle(bundle, robot)
    assert _problems(info) == ["manifest.json: schema_version = 2; this SDK reads 1 "
                               "(re-export the bundle with this SDK)"]


def test_all_problems_are_collected_into_one_error(bundle):
    _edit_manifest(bundle, lambda m: m.update(schema_version=0))
    (bundle / "planner.pt").write_bytes(b"not a model")

    def other_robot(raw):
        raw["robot_id"] = "unitree_h1"
        raw["control_dt_s"] = 0.01

    with pytest.raises(BundleError) as info:
        read_manifest(bundle, _robot_variant(other_robot))
    problems = _problems(info)
    assert str(info.value).startswith(f"bundle {bundle} rejected (5 problems):")
    assert problems[0].startswith("manifest.json: schema_version = 0")
    assert problems[1].startswith("planner.pt: sha256 mismatch")
    assert problems[2] == ("robot.robot_id: bundle is for 'unitree_g1_29dof_rev_1_0', "
                           "variant.yaml is 'unitree_h1'")
    assert problems[3].startswith("robot.fps = 50: variant.yaml runs at 100 Hz")
    assert problems[4].startswith("tracker.obs.fps = 50: variant.yaml runs at 100 Hz")
    assert len(problems) == 5


def test_dimension_and_action_problems_name_the_field(robot, bundle):
    def edit(m):
        m["planner"]["state_std"] = m["planner"]["state_std"][:35]
        m["action"]["default_q_rad"][3] = 9.0
        m["action"]["kd_nm_s_per_rad"][0] = -1.0

    _edit_manifest(bundle, edit)
    with pytest.raises(BundleError) as info:
        read_manifest(bundle, robot)
    assert _problems(info) == [
        "planner.state_std length = 35, expected 36",
        "action.kd_nm_s_per_rad[0] (left_hip_pitch_joint) = -1.0: must be >= 0",
        "action.default_q_rad[3] (left_knee_joint) = 9: outside [-0.087267, 2.8798] of "
        "g1_29dof.yaml",
    ]


def test_engine_and_missing_bundle_errors(robot, bundle, tmp_path):
    with pytest.raises(BundleError, match="has no 'onnx' models; it has: torchscript"):
        load_bundle(bundle, robot, engine="onnx")
    with pytest.raises(BundleError, match="unknown engine 'tensorrt'; valid: torchscript, onnx"):
        _edit_manifest(bundle, lambda m: m["engines"].update(tensorrt=m["engines"]["torchscript"]))
        load_bundle(bundle, robot, engine="tensorrt")
    with pytest.raises(BundleError, match=r"not a bundle \(manifest.json is missing\)"):
        load_bundle(tmp_path / "nowhere", robot)


def test_cli_inspect_prints_manifest_and_smoke_timing(bundle, capsys):
    assert main(["inspect", str(bundle), "--runs", "2"]) == 0
    out = capsys.readouterr().out
    for text in ("schema          1", "unitree_g1_29dof_rev_1_0, 29 joints", "Apache-2.0",
                 "q_target_rad = default_q_rad + action_scale * a", "planner chunk  p50",
                 "tracker step   p50", "finite True", "|quat| in [1.000000, 1.000000]"):
        assert text in out
    (bundle / "tracker.pt").write_bytes(b"x")
    assert main(["inspect", str(bundle), "--no-smoke"]) == 2
    assert "tracker.pt: sha256 mismatch" in capsys.readouterr().err


def test_planner_accepts_read_only_inputs_without_warning(robot, tmp_path):
    """Cached text embeddings are read-only arrays; torch.from_numpy would warn on them
    (an error under -W error), so the planner adapter copies its inputs."""
    import warnings

    import numpy as np

    from rbfm_sdk.bundle import load_bundle
    from tests.test_export import make_tiny_bundle

    make_tiny_bundle(robot, tmp_path / "b")
    planner, _, _ = load_bundle(tmp_path / "b", robot)
    emb = np.zeros(planner.text_dim, np.float32)
    prefix = np.zeros((planner.prefix_len, 36), np.float32)
    prefix[:, 3] = 1.0
    prefix[:, 7:] = robot.default_q
    for a in (emb, prefix):
        a.flags.writeable = False
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = planner.plan(prefix, emb, None)
    assert out.shape == (planner.chunk_len, 36) and np.all(np.isfinite(out))


# ------------------------------------------------------------------ hostile manifests


def _add_file(bundle: Path, name: str, engine_field: str | None = "tracker") -> None:
    """List ``name`` in the manifest with its true sha256 (and point the torchscript
    ``engine_field`` at it): the hash alone never makes a path acceptable."""
    from rbfm_sdk.bundle import sha256_file

    target = bundle / name

    def edit(m):
        m["files"][name] = {"sha256": sha256_file(target) if target.is_file() else "0" * 64}
        if engine_field:
            m["engines"]["torchscript"][engine_field] = name

    _edit_manifest(bundle, edit)


def test_paths_outside_the_bundle_are_refused_naming_the_field(robot, bundle, tmp_path):
    outside = tmp_path / "outside.pt"
    shutil.copy(bundle / "tracker.pt", outside)  # a valid model, correctly hashed
    _add_file(bundle, "../outside.pt")
    with pytest.raises(BundleError) as info:
        load_bundle(bundle, robot)
    problems = _problems(info)
    assert ("files['../outside.pt'] = '../outside.pt': resolves outside the bundle directory "
            f"({outside.resolve()}); refused") in problems
    assert any(p.startswith("engines.torchscript.tracker = '../outside.pt': resolves outside")
               for p in problems)


def test_a_symlink_leading_out_of_the_bundle_is_refused(robot, bundle, tmp_path):
    outside = tmp_path / "elsewhere" / "tracker.pt"
    outside.parent.mkdir()
    shutil.copy(bundle / "tracker.pt", outside)
    (bundle / "link.pt").symlink_to(outside)
    (bundle / "sub").mkdir()
    (bundle / "sub" / "up").symlink_to(tmp_path / "elsewhere", target_is_directory=True)
    _add_file(bundle, "link.pt")
    _add_file(bundle, "sub/up/tracker.pt", engine_field=None)
    with pytest.raises(BundleError) as info:
        read_manifest(bundle, robot)
    problems = " | ".join(_problems(info))
    assert "files['link.pt'] = 'link.pt': resolves outside the bundle directory" in problems
    assert "files['sub/up/tracker.pt'] = 'sub/up/tracker.pt': resolves outside" in problems
    assert "engines.torchscript.tracker = 'link.pt': resolves outside" in problems


def test_absolute_and_odd_paths_are_refused_but_an_inside_detour_loads(robot, bundle):
    _add_file(bundle, str((bundle / "tracker.pt").resolve()))
    with pytest.raises(BundleError, match=r"engines.torchscript.tracker = '/.*': an absolute "
                                          r"path; refused"):
        read_manifest(bundle, robot)
    _edit_manifest(bundle, lambda m: m["files"].pop(str((bundle / "tracker.pt").resolve())))
    (bundle / "sub").mkdir()
    _add_file(bundle, "sub/../tracker.pt")  # stays inside: fine
    _, tracker, manifest = load_bundle(bundle, robot, warmup=False)
    assert manifest.engines["torchscript"]["tracker"] == "sub/../tracker.pt"
    assert isinstance(tracker, Tracker)
    # a manifest altered after the check cannot point the loader outside either
    from rbfm_sdk.bundle import _model_file

    manifest.engines["torchscript"]["tracker"] = "../../tracker.pt"
    with pytest.raises(BundleError, match="engines.torchscript.tracker = '../../tracker.pt': "
                                          "resolves outside"):
        _model_file(manifest, "torchscript", "tracker")


@pytest.mark.parametrize(("edit", "field"), [
    (lambda m: m.pop("action"), "action.default_q_rad: missing"),
    (lambda m: m.update(action=[1, 2]), r"action = a list \(2 items\): expected an object"),
    (lambda m: m["action"].update(kp_nm_per_rad="high"), "action.kp_nm_per_rad = 'high'"),
    (lambda m: m["action"]["kd_nm_s_per_rad"].__setitem__(2, None),
     r"action.kd_nm_s_per_rad\[2\] = null: expected a number"),
    (lambda m: m["action"]["action_scale"].__setitem__(0, 10**400), "beyond float64"),
    (lambda m: m.update(robot="g1"), "robot = 'g1': expected an object"),
    (lambda m: m["robot"].update(joint_names="left_hip"), "robot.joint_names = 'left_hip'"),
    (lambda m: m["robot"]["joint_names"].__setitem__(0, 7), "robot.joint_names: expected a "
                                                           "list of strings"),
    (lambda m: m["robot"].update(fps="50"), "robot.fps = '50': expected an integer"),
    (lambda m: m["robot"].update(fps=True), "robot.fps = True: expected an integer"),
    (lambda m: m["robot"].pop("robot_id"), "robot.robot_id: missing"),
    (lambda m: m["planner"].update(config=[]), "planner.config = a list"),
    (lambda m: m["planner"]["config"].update(d_model="x"), "planner.config.d_model = 'x'"),
    (lambda m: m["tracker"].pop("config"), "tracker.config: missing"),
    (lambda m: m.update(text_encoder=[]), "text_encoder = a list"),
    (lambda m: m["text_encoder"].pop("dim"), "text_encoder.dim: missing"),
    (lambda m: m.update(engines=["torchscript"]), "engines = a list"),
    (lambda m: m["engines"].update(torchscript="planner.pt"),
     "engines.torchscript.planner = null: not among the hashed files"),
    (lambda m: m["engines"]["torchscript"].update(tracker=["tracker.pt"]),
     r"engines.torchscript.tracker = a list \(1 items\): not among"),
    (lambda m: m["files"].update({"tracker.pt": "be7c"}), "tracker.pt: no sha256"),
    (lambda m: m.update(files=[]), "'files' must list every file"),
    (lambda m: m.update(created_utc=None), "created_utc = null: expected a string"),
    (lambda m: m.update(locomotion_expert=[]), "locomotion_expert must be an object"),
    (lambda m: m.update(locomotion_expert={"policy": "../../../tmp/evil", "model_sha256": "0",
                                           "blend": {}}),
     "locomotion_expert.policy = '../../../tmp/evil': valid: holosoma-loco"),
    (lambda m: m.update(locomotion_expert={"policy": "holosoma-loco", "model_sha256": "0",
                                           "blend": {}}), "locomotion_expert.model_sha256"),
])
def test_a_malformed_manifest_is_a_bundle_error_naming_the_field(robot, bundle, edit, field):
    """Each of these raised KeyError / TypeError / AttributeError / OverflowError (or read
    a YAML outside the SDK) before."""
    _edit_manifest(bundle, edit)
    with pytest.raises(BundleError, match=field):
        read_manifest(bundle, robot)


@pytest.mark.parametrize("top", [[], "manifest", 5, {"engines": 5}, {"engines": ["onnx"]}])
def test_run_side_engine_pick_survives_a_manifest_of_the_wrong_shape(robot, bundle, top):
    """``pick_engine`` (run --engine auto) read the manifest before the bundle check and
    raised AttributeError/TypeError on a manifest that is not an object."""
    from rbfm_sdk.runtime.runner import BundleModels

    (bundle / "manifest.json").write_text(json.dumps(top))
    assert pick_engine(bundle) == "torchscript"
    with pytest.raises(BundleError):
        BundleModels(path=str(bundle)).load_tracker()


def _paths(node, prefix=()):
    yield prefix
    items = (node.items() if isinstance(node, dict)
             else enumerate(node) if isinstance(node, list) else ())
    for key, child in items:
        yield from _paths(child, (*prefix, key))


def test_fuzz_manifest_mutations_give_a_bundle_error_or_load(robot, bundle):
    import random

    rng = random.Random(1234)
    original = json.loads((bundle / "manifest.json").read_text())
    values = [None, True, False, 0, -1, 3.5, 10**400, "", "x", "../tracker.pt", "/etc/passwd",
              "../../../../etc/passwd", [], {}, [1, 2, 3], {"a": 1}, ["tracker.pt"],
              {"sha256": None}, float("nan")]
    outcomes = {"error": 0, "loaded": 0}
    for _ in range(250):
        m = json.loads(json.dumps(original))
        for _ in range(rng.randint(1, 3)):
            path = rng.choice(list(_paths(m))[1:])
            parent = m
            for key in path[:-1]:
                parent = parent[key]
            key = path[-1]
            op = rng.choice(["delete", "replace", "wrap_list", "wrap_dict", "rename"])
            if op == "delete" or (op == "rename" and isinstance(parent, list)):
                del parent[key]
            elif op == "replace":
                parent[key] = rng.choice(values)
            elif op == "wrap_list":
                parent[key] = [parent[key]]
            elif op == "wrap_dict":
                parent[key] = {"value": parent[key]}
            else:
                parent[f"{key}_"] = parent.pop(key)
            if rng.random() < 0.3:
                break
        if rng.random() < 0.1:
            m = rng.choice([[m], "manifest", 7, None])
        (bundle / "manifest.json").write_text(json.dumps(m))
        assert pick_engine(bundle) in ("torchscript", "onnx")  # `run` picks before the check
        try:
            manifest = read_manifest(bundle, robot)
        except BundleError:
            outcomes["error"] += 1
            continue
        # accepted: every model path it names is inside the bundle and hashed
        for files in manifest.engines.values():
            for kind in ("planner", "tracker"):
                assert (bundle / files[kind]).resolve().parent == bundle.resolve()
                assert files[kind] in manifest.files
        outcomes["loaded"] += 1
    assert outcomes["error"] > 150 and outcomes["loaded"] > 5, outcomes


# ---------------------------------------------------------------------- load what you run


@pytest.fixture(scope="module")
def pristine_onnx(robot, tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("bundles") / "tiny_onnx"
    make_tiny_bundle(robot, out, formats=("torchscript", "onnx"))
    return out


def _poison_onnx(bundle: Path, name: str) -> None:
    """Multiply the first output of ``bundle/name`` by NaN (one ``Mul`` after the graph's
    last node; the model still loads and runs) and fix its sha256 in the manifest, as a
    broken export that passes every hash check would look."""
    import onnx
    from onnx import helper, numpy_helper

    from rbfm_sdk.bundle import sha256_file

    model = onnx.load(bundle / name)
    graph = model.graph
    out = graph.output[0].name
    for node in graph.node:
        node.output[:] = [f"{out}_finite" if o == out else o for o in node.output]
    dtype = helper.tensor_dtype_to_np_dtype(graph.output[0].type.tensor_type.elem_type)
    graph.initializer.append(numpy_helper.from_array(np.array(np.nan, dtype=dtype), "nan"))
    graph.node.append(helper.make_node("Mul", [f"{out}_finite", "nan"], [out]))
    onnx.checker.check_model(model)
    onnx.save(model, bundle / name)
    _edit_manifest(bundle, lambda m: m["files"][name].update(sha256=sha256_file(bundle / name)))


@pytest.fixture
def nan_tracker(pristine_onnx, tmp_path) -> Path:
    bundle = Path(shutil.copytree(pristine_onnx, tmp_path / "bundle"))
    _poison_onnx(bundle, "tracker.onnx")
    return bundle


def test_a_tracker_that_outputs_nan_on_one_engine_is_refused_on_that_engine(robot, nan_tracker):
    from rbfm_sdk.bundle import load_tracker
    from rbfm_sdk.runtime.models_source import BundleModels

    want = (rf"bundle {nan_tracker}: tracker on engine 'onnx' fails its smoke inference "
            r"\(standing at the default pose\): output action has 29 non-finite of 29 "
            r"values, first a\[0\] \(left_hip_pitch_joint\) = nan; refused")
    with pytest.raises(BundleError, match=want):
        load_bundle(nan_tracker, robot, engine="onnx")
    with pytest.raises(BundleError, match=want):  # the run's path: no warm-up, still checked
        load_tracker(nan_tracker, robot, engine="onnx", warmup=False)
    models = BundleModels(path=str(nan_tracker))  # auto: the ONNX engine, as `run` picks it
    assert models.engine == "onnx"
    with pytest.raises(BundleError, match=want):
        models.load_tracker()
    _, tracker, _ = load_bundle(nan_tracker, robot)  # TorchScript's copy is fine
    obs = tracker.observation
    assert np.isfinite(tracker.forward_raw(obs.proprio, obs.actions, obs.goals)).all()


def test_a_planner_that_outputs_nan_is_refused_naming_engine_and_condition(robot,
                                                                          pristine_onnx,
                                                                          tmp_path):
    from rbfm_sdk.bundle import load_planner

    bundle = Path(shutil.copytree(pristine_onnx, tmp_path / "bundle"))
    _poison_onnx(bundle, "planner.onnx")
    with pytest.raises(BundleError, match=r"planner on engine 'onnx' fails its smoke inference "
                                          r"\(standing prefix, text on, target on\): planner "
                                          r"output: shape \(40, 36\) .*, 1440 non-finite values"):
        load_planner(bundle, robot, engine="onnx", warmup=False)
    with pytest.raises(BundleError, match=r"\(standing prefix, text off, target off\)"):
        load_planner(bundle, robot, engine="onnx")  # the warm-up's first combination
    load_planner(bundle, robot, engine="torchscript", warmup=False)


def test_inspect_smoke_tests_every_engine_and_fails_on_a_nan_one(nan_tracker, capsys):
    assert main(["inspect", str(nan_tracker), "--runs", "1"]) == 2
    captured = capsys.readouterr()
    out = captured.out
    ts, ox = out.index("smoke inference (torchscript"), out.index("smoke inference (onnx")
    assert "planner chunk  p50" in out[ts:ox] and "tracker step   p50" in out[ts:ox]
    assert "FAILED: bundle" in out[ox:] and "tracker on engine 'onnx'" in out[ox:]
    assert "the smoke inference fails on engine onnx (see above)" in captured.err
    assert main(["inspect", str(nan_tracker), "--runs", "1", "--engine", "torchscript"]) == 0
    assert "smoke inference (onnx" not in capsys.readouterr().out


def test_a_run_on_a_nan_engine_never_starts(nan_tracker, tmp_path, capsys):
    """`rbfm-sdk run` picks the ONNX engine for this bundle and refuses it at load, before
    the loop's first tick (no run directory, exit 2 with one line)."""
    out = tmp_path / "run"
    code = main(["run", "--bundle", str(nan_tracker), "--hal", "mock", "--lockstep",
                 "--duration", "2", "--port", "0", "--out", str(out)])
    err = capsys.readouterr().err
    assert code == 2, err
    assert "tracker on engine 'onnx' fails its smoke inference" in err
    assert not (out / "ticks.npz").exists()


def test_inspect_skips_an_engine_whose_runtime_is_missing_and_says_so(pristine_onnx, capsys,
                                                                      monkeypatch):
    from rbfm_sdk.exporters.onnx import OnnxFormat

    monkeypatch.setattr(OnnxFormat, "available", classmethod(lambda cls: "pip install x"))
    assert main(["inspect", str(pristine_onnx), "--runs", "1"]) == 0
    out = capsys.readouterr().out
    assert ("skipped: the onnx engine is not available here (engine 'onnx' is not available: "
            "pip install x)") in out
    assert "planner chunk  p50" in out  # TorchScript ran
    assert main(["inspect", str(pristine_onnx), "--runs", "1", "--engine", "onnx"]) == 2
    assert "engine 'onnx' is not available: pip install x" in capsys.readouterr().err
