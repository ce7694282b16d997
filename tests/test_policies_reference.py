"""Reference-driven policies (TWIST2's contract) on generated ONNX models of the same shape:
the observation built term by term against one written out by hand from TWIST2's deploy
formulas, the sha256 and source checks, and a lockstep run with ``--reference`` through the
runtime, the supervisor and the MuJoCo emulator (the spec's gains reaching the HAL)."""

from __future__ import annotations

import copy
import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import yaml

from rbfm_sdk import math3d
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.hal.types import RobotState, RootPose
from rbfm_sdk.policies.reference_terms import ReferenceTerms, roll_pitch, window_offsets
from rbfm_sdk.policies.reference_tracker import SpecTracker
from rbfm_sdk.policies.spec import SPEC_DIR, load_spec

TWIST2_YAML = SPEC_DIR / "twist2.yaml"
OBS, ACT, FRAME, CMD = 1432, 29, 127, 35
ANKLES = (4, 5, 10, 11)  # SDK indices of the ankle pitch / roll joints
DT = 0.02


def write_linear_onnx(path: Path, w: np.ndarray, b: np.ndarray, meta: dict | None = None,
                      names: tuple[str, str] = ("input", "output")) -> Path:
    """``output = input @ w + b`` (tensor names ``names``, a free batch axis), with the
    metadata ``meta``."""
    from onnx import TensorProto, helper, numpy_helper, save

    graph = helper.make_graph(
        [helper.make_node("MatMul", [names[0], "W"], ["mm"]),
         helper.make_node("Add", ["mm", "B"], [names[1]])], "linear",
        [helper.make_tensor_value_info(names[0], TensorProto.FLOAT, ["batch", w.shape[0]])],
        [helper.make_tensor_value_info(names[1], TensorProto.FLOAT, ["batch", w.shape[1]])],
        initializer=[numpy_helper.from_array(w.astype(np.float32), "W"),
                     numpy_helper.from_array(b.astype(np.float32), "B")])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    if meta:
        helper.set_model_props(model, meta)
    save(model, str(path))
    return path


def spec_for(model: Path, tmp_path: Path, edit=None) -> Path:
    """The shipped TWIST2 spec reading ``model`` (its sha256 pinned), optionally edited."""
    raw = yaml.safe_load(TWIST2_YAML.read_text())
    raw["source"] = {"path": str(model), "license": "test",
                     "sha256": hashlib.sha256(model.read_bytes()).hexdigest()}
    if edit is not None:
        edit(raw)
    out = tmp_path / f"spec_{len(list(tmp_path.glob('spec_*')))}.yaml"
    out.write_text(yaml.safe_dump(raw))
    return out


@pytest.fixture(scope="module")
def random_model(tmp_path_factory):
    """Biases large enough that some raw actions pass the ±10 clip; small weights on the
    fed-back actions, so that the raw feedback stays bounded."""
    rng = np.random.default_rng(3)
    w = rng.normal(0.0, 0.05, (OBS, ACT))
    w[FRAME - ACT:FRAME] *= 0.1
    path = tmp_path_factory.mktemp("ref_onnx") / "random.onnx"
    return write_linear_onnx(path, w, rng.normal(0.0, 10.0, ACT))


@pytest.fixture(scope="module")
def passthrough_model(tmp_path_factory):
    """A PD passthrough in TWIST2's contract: raw = 2 (ref_dof_pos − default), so the
    target default + 0.5 · raw is the reference's joints."""
    spec = load_spec("twist2")
    default = np.array([spec.default_q_rad[n] for n in spec.joint_names or ()])
    w = np.zeros((OBS, ACT))
    w[6 + np.arange(ACT), np.arange(ACT)] = 2.0  # ref_dof_pos: columns 6..34 of the frame
    path = tmp_path_factory.mktemp("ref_onnx") / "passthrough.onnx"
    return write_linear_onnx(path, w, -2.0 * default)


# ---------------------------------------------------------------- the hand-written contract


def _euler_rp(q_wxyz: np.ndarray) -> np.ndarray:
    """Roll, pitch from the rotation matrix (R = Rz(yaw) Ry(pitch) Rx(roll))."""
    m = math3d.to_matrix(q_wxyz)
    return np.array([np.arctan2(m[2, 1], m[2, 2]), -np.arcsin(m[2, 0])])


def _reference(t_s: np.ndarray, q0: np.ndarray) -> np.ndarray:
    """Frames at times ``t_s``: the root moving at a constant world velocity and turning
    at a constant yaw rate over a fixed tilt, the joints drifting at constant rates."""
    v_w, wz, tilt = np.array([0.4, -0.15, 0.02]), 0.6, math3d.normalize(
        np.array([0.995, 0.06, -0.08, 0.0]))
    frames = np.zeros((len(t_s), 36))
    frames[:, 0:3] = np.array([1.0, 2.0, 0.78]) + t_s[:, None] * v_w
    frames[:, 3:7] = math3d.mul(math3d.from_yaw(0.3 + wz * t_s),
                                np.broadcast_to(tilt, (len(t_s), 4)))
    frames[:, 7:] = q0 + t_s[:, None] * np.linspace(-0.5, 0.5, 29)
    return frames


def _expected_command(t_ahead: float, q0: np.ndarray) -> np.ndarray:
    """TWIST2's mimic command (server_motion_lib.py build_mimic_obs) for the analytic
    reference: velocities exact, so central differences must reproduce them."""
    f = _reference(np.array([t_ahead]), q0)[0]
    r = math3d.to_matrix(f[3:7])
    v_b = r.T @ np.array([0.4, -0.15, 0.02])
    w_b = r.T @ np.array([0.0, 0.0, 0.6])
    return np.concatenate([v_b[:2], [f[2]], _euler_rp(f[3:7]), [w_b[2]], f[7:]])


def _state(rng: np.random.Generator, robot) -> RobotState:
    quat = math3d.normalize(np.array([1.0, *rng.normal(0, 0.08, 3)]))
    return RobotState(timestamp_s=0.0, q_rad=robot.default_q + rng.normal(0, 0.1, 29),
                      dq_rad_s=rng.normal(0, 1.0, 29), tau_est_nm=np.zeros(29),
                      imu_quat_wxyz=quat, gyro_rad_s=rng.normal(0, 0.5, 3),
                      accel_m_s2=np.array([0.0, 0.0, 9.81]), motor_temp_c=np.full(29, 30.0))


def _root(state: RobotState) -> RootPose:
    return RootPose(pos_m=np.zeros(3), quat_wxyz=state.imu_quat_wxyz, lin_vel_m_s=np.zeros(3),
                    ang_vel_rad_s=np.zeros(3), ground_truth=True)


def test_the_observation_is_twist2s_term_by_term(robot, random_model, tmp_path):
    tracker = SpecTracker.load(spec_for(random_model, tmp_path), robot)
    policy = tracker.policy
    assert tracker.goal_offsets == (0, 1, 2) and policy.obs_dim == OBS
    default = np.array([-0.2, 0, 0, 0.4, -0.2, 0] * 2 + [0] * 3
                       + [0, 0.4, 0, 1.2, 0, 0, 0] + [0, -0.4, 0, 1.2, 0, 0, 0])
    np.testing.assert_allclose(policy.default_q, default)
    w, b = _onnx_weights(random_model)
    rng = np.random.default_rng(0)
    q0 = robot.default_q.copy()
    frames_seen: list[np.ndarray] = []
    last_raw = np.zeros(ACT)
    tracker.reset(*(lambda s: (s, _root(s)))(_state(rng, robot)))
    clipped_somewhere = False
    for k in range(13):  # past the 10-frame history
        state = _state(rng, robot)
        goals = _reference(DT * (k + np.array(tracker.goal_offsets)), q0)
        q_cmd = tracker.act(state, _root(state), goals)
        command = _expected_command(DT * (k + 1), q0)  # the frame 0.02 s ahead
        dq = state.dq_rad_s.copy()
        dq[list(ANKLES)] = 0.0
        proprio = np.concatenate([state.gyro_rad_s * 0.25, _euler_rp(state.imu_quat_wxyz),
                                  state.q_rad - default, dq * 0.05, last_raw])
        frame = np.concatenate([command, proprio])
        history = [np.zeros(FRAME)] * (10 - len(frames_seen[-10:])) + frames_seen[-10:]
        expected = np.concatenate([frame, *history, command])
        got = policy._obs[0].astype(np.float64)
        if not np.allclose(got, expected, rtol=1e-5, atol=1e-5):
            pytest.fail(f"tick {k}: {_first_diff(got, expected)}")
        raw = policy._obs[0] @ w + b  # the network on what it was given (float32)
        np.testing.assert_allclose(q_cmd, default + 0.5 * np.clip(raw, -10, 10), atol=1e-4)
        clipped_somewhere |= bool(np.any(np.abs(raw) > 10))
        frames_seen.append(frame)
        last_raw = raw.astype(np.float64)  # fed back before the clip
    assert clipped_somewhere  # the clip and the raw feedback were both exercised


def _first_diff(got: np.ndarray, expected: np.ndarray) -> str:
    names = (["ref_vx", "ref_vy", "ref_z", "ref_roll", "ref_pitch", "ref_wz"]
             + [f"ref_q{i}" for i in range(29)] + ["gyro_x", "gyro_y", "gyro_z", "roll", "pitch"]
             + [f"q{i}" for i in range(29)] + [f"dq{i}" for i in range(29)]
             + [f"a{i}" for i in range(29)])
    i = int(np.flatnonzero(~np.isclose(got, expected, rtol=1e-5, atol=1e-5))[0])
    block, col = ("frame", i) if i < FRAME else (("history", (i - FRAME) % FRAME)
                                                  if i < 11 * FRAME else ("tail", i - 11 * FRAME))
    return f"first mismatch at {i} ({block} {names[col]}): {got[i]} != {expected[i]}"


def _onnx_weights(path: Path) -> tuple[np.ndarray, np.ndarray]:
    import onnx
    from onnx import numpy_helper

    init = {t.name: numpy_helper.to_array(t) for t in onnx.load(str(path)).graph.initializer}
    return init["W"], init["B"]


def test_a_profiled_spec_tracker_marks_observe_and_infer_once_a_tick(robot, random_model,
                                                                      tmp_path):
    class Laps:
        def __init__(self) -> None:
            self.marks: list[str] = []

        def lap_other(self) -> None:
            self.marks.append("other")

        def lap_observe(self) -> None:
            self.marks.append("observe")

        def lap_infer(self) -> None:
            self.marks.append("infer")

        def lap_feedforward(self) -> None:
            self.marks.append("feedforward")

    tracker = SpecTracker.load(spec_for(random_model, tmp_path), robot)
    laps = Laps()
    tracker.set_laps(laps)
    state = _state(np.random.default_rng(1), robot)
    goals = _reference(DT * np.array(tracker.goal_offsets), robot.default_q)
    q = tracker.act(state, _root(state), goals)
    tracker.set_laps(None)
    assert laps.marks == ["other", "observe", "infer"]
    np.testing.assert_array_equal(tracker.act(state, _root(state), goals).shape, q.shape)


def test_reference_terms_read_velocities_by_central_differences(robot):
    """Seeded random constant-rate references: the terms are exact for them."""
    rng = np.random.default_rng(7)
    for ahead in (0, 1, 3):
        terms = ReferenceTerms(ahead, np.arange(29))
        offsets = window_offsets(ahead)
        for _ in range(20):
            v, wz = rng.normal(0, 1, 3), rng.normal(0, 2)
            t = DT * np.array(offsets)
            frames = np.zeros((3, 36))
            frames[:, 0:3] = v * t[:, None]
            frames[:, 3:7] = math3d.from_yaw(wz * t)
            frames[:, 7:] = rng.normal(0, 0.1, 29) + t[:, None] * 0.3
            terms.update(frames)
            r = math3d.to_matrix(frames[1, 3:7])
            np.testing.assert_allclose(terms.lin_vel_b, r.T @ v, atol=1e-9)
            np.testing.assert_allclose(terms.ang_vel_b, [0, 0, wz], atol=1e-9)
            np.testing.assert_allclose(terms.dof_vel, 0.3, atol=1e-9)
            np.testing.assert_allclose(terms.dof_pos, frames[1, 7:])
    for _ in range(50):
        q = math3d.normalize(rng.normal(0, 1, 4))
        np.testing.assert_allclose(roll_pitch(q, np.zeros(2)), _euler_rp(q), atol=1e-9)


def test_a_beyondmimic_style_tracker_is_expressed_in_the_same_vocabulary(robot, tmp_path):
    """Motion command = reference q and q̇, the anchor orientation as a 6-d rotation, joints in
    Isaac Lab order with names, gains and per-joint action scales in CSV metadata."""
    from scipy.spatial.transform import Rotation

    from rbfm_sdk.motion_files import ISAAC_TO_SDK

    isaac = [robot.joint_names[i] for i in ISAAC_TO_SDK]  # policy order
    rng = np.random.default_rng(11)
    kp, kd = rng.uniform(20, 90, 29), rng.uniform(1, 4, 29)
    scale = rng.uniform(0.1, 0.6, 29)
    csv = ",".join
    model = write_linear_onnx(
        tmp_path / "bm.onnx", rng.normal(0, 0.05, (154, 29)), rng.normal(0, 1, 29),
        meta={"joint_names": csv(isaac), "joint_stiffness": csv(map(str, kp)),
              "joint_damping": csv(map(str, kd)), "action_scale": csv(map(str, scale))},
        names=("obs", "actions"))
    spec = {
        "name": "bm-style", "description": "test", "rate_hz": 50,
        "source": {"path": str(model), "license": "test",
                   "sha256": hashlib.sha256(model.read_bytes()).hexdigest()},
        "model": {"input": "obs", "output": "actions", "metadata_encoding": "csv"},
        "joints": {"names_metadata": "joint_names", "kp_metadata": "joint_stiffness",
                   "kd_metadata": "joint_damping",
                   "default_q_rad": dict(zip(robot.joint_names, robot.default_q.tolist(),
                                             strict=True))},
        "reference": {"ahead_ticks": 0},
        "observation": {"order": "listed", "history_length": 1, "terms": [
            {"name": n} for n in ("ref_dof_pos", "ref_dof_vel", "ref_anchor_ori_6d",
                                  "base_ang_vel", "dof_pos", "dof_vel", "actions")]},
        "action": {"scale_metadata": "action_scale", "clip": 100.0, "feedback": "raw"}}
    path = tmp_path / "bm.yaml"
    path.write_text(yaml.safe_dump(spec))
    tracker = SpecTracker.load(path, robot)
    idx = np.array(ISAAC_TO_SDK)  # SDK index of each policy joint
    np.testing.assert_allclose(tracker.kp_nm_per_rad[idx], kp)
    np.testing.assert_allclose(tracker.kd_nm_s_per_rad[idx], kd)
    assert tracker.goal_offsets == (0, 0, 1)
    state = _state(rng, robot)
    goals = _reference(DT * np.array(tracker.goal_offsets), robot.default_q)
    q_cmd = tracker.act(state, _root(state), goals)
    xyzw = lambda q: np.roll(q, -1)  # noqa: E731
    rel = (Rotation.from_quat(xyzw(state.imu_quat_wxyz)).inv()
           * Rotation.from_quat(xyzw(goals[0, 3:7]))).as_matrix()
    expected = np.concatenate([
        goals[0, 7:][idx], (goals[2, 7:] - goals[0, 7:])[idx] / DT, rel[:, :2].reshape(6),
        state.gyro_rad_s, (state.q_rad - robot.default_q)[idx], state.dq_rad_s[idx],
        np.zeros(29)])
    got = tracker.policy._obs[0]
    np.testing.assert_allclose(got, expected, rtol=1e-5, atol=1e-5)
    raw = got @ _onnx_weights(model)[0] + _onnx_weights(model)[1]
    np.testing.assert_allclose(q_cmd[idx], robot.default_q[idx] + scale * raw, atol=1e-4)


def test_the_policies_never_import_the_bundle():
    import subprocess
    import sys

    code = ("import sys, rbfm_sdk.policies, rbfm_sdk.policies.reference_tracker; "
            "bad = [m for m in sys.modules if m.startswith(('rbfm_sdk.bundle', "
            "'rbfm_sdk.runtime'))]; assert not bad, bad")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert done.returncode == 0, done.stderr


# ---------------------------------------------------------------- load-time checks


def test_a_model_with_another_hash_is_refused(robot, random_model, passthrough_model,
                                               tmp_path):
    spec = load_spec(spec_for(random_model, tmp_path))
    with pytest.raises(ConfigError, match="sha256 .* the spec pins"):
        SpecTracker.load(spec, robot, model=passthrough_model)
    from rbfm_sdk.runtime.models_source import SpecTrackerModels, resolve_bundle

    with pytest.raises(ConfigError, match="sha256 .* the spec pins"):
        SpecTrackerModels(bundle=resolve_bundle(None), spec="twist2", model=str(random_model))


def test_the_shipped_twist2_spec_says_where_to_get_its_model(robot, monkeypatch, tmp_path):
    monkeypatch.delenv("RBFM_TWIST2_MODEL", raising=False)
    with pytest.raises(ConfigError, match=r"not shipped .*amazon-far/TWIST2.*--tracker-model"):
        SpecTracker.load("twist2", robot)
    with pytest.raises(ConfigError, match="not found; get it from .*amazon-far/TWIST2"):
        SpecTracker.load("twist2", robot, model=tmp_path / "nowhere.onnx")
    monkeypatch.setenv("RBFM_TWIST2_MODEL", str(tmp_path / "nowhere.onnx"))
    with pytest.raises(ConfigError, match="nowhere.onnx not found"):
        SpecTracker.load("twist2", robot)


@pytest.mark.parametrize(("edit", "message"), [
    (lambda r: r.pop("reference"), "no reference: section"),
    (lambda r: r["observation"].update(frame_history=9), "make 1305 values .* takes 1432"),
    (lambda r: r["observation"].update(history_length=2), "history_length .* must then be 1"),
    (lambda r: r["observation"]["terms"][8].update(zero_joints=["left_ankle_joint"]),
     "zero_joints names left_ankle_joint"),
    (lambda r: r["observation"]["terms"][5].update(zero_joints=["left_knee_joint"]),
     "base_ang_vel is not a per-joint term"),
    (lambda r: r["reference"].update(ahead_ticks=-1), "ahead_ticks"),
    (lambda r: r["joints"]["kp"].__setitem__(20, 900.0), r"kp_nm_per_rad\[20\] "
     r"\(left_wrist_pitch_joint\) = 900: outside"),
])
def test_a_reference_spec_that_does_not_fit_is_refused(robot, random_model, tmp_path, edit,
                                                       message):
    with pytest.raises(ConfigError, match=message):
        SpecTracker.load(spec_for(random_model, tmp_path, edit), robot)


def test_a_velocity_policy_is_not_a_reference_tracker(robot):
    with pytest.raises(ConfigError, match="reads no reference term"):
        SpecTracker.load("holosoma-loco", robot)


# ---------------------------------------------------------------- through the runtime


def _wave(robot, default: np.ndarray, seconds: float) -> np.ndarray:
    """Standing with the default legs, the right arm waving (50 fps frames)."""
    t = np.arange(int(seconds * 50)) / 50
    frames = np.zeros((len(t), 36))
    frames[:, 0:3] = robot.initial_root_pos_m
    frames[:, 3] = 1.0
    frames[:, 7:] = default
    sh = robot.joint_index("right_shoulder_pitch_joint")
    frames[:, 7 + sh] = -0.3 * (1 - np.cos(2 * np.pi * 0.5 * t))
    return frames


def _stiff(raw: dict, robot) -> None:
    """Gains a PD passthrough stands on (TWIST2's own, ankles at 40 N·m/rad, balance only
    with its policy: the passthrough fell in 1.3 s), distinct from the robot's defaults."""
    raw["joints"].update(kp=(0.9 * robot.kp).tolist(), kd=robot.kd.tolist())


def test_a_lockstep_reference_run_tracks_through_the_runtime_and_supervisor(
        robot, passthrough_model, tmp_path):
    from hal import create_backend
    from rbfm_sdk.runtime.models_source import SpecTrackerModels, resolve_bundle
    from rbfm_sdk.runtime.runner import RunConfig, Runtime
    from rbfm_sdk.runtime.safety import Mode

    spec_path = spec_for(passthrough_model, tmp_path, lambda r: _stiff(r, robot))
    spec = load_spec(spec_path)
    default = np.array([spec.default_q_rad[n] for n in robot.joint_names])
    motion = tmp_path / "wave.npz"
    np.savez(motion, frames=_wave(robot, default, 4.0))
    models = SpecTrackerModels(bundle=resolve_bundle(None), spec=str(spec_path),
                               model=str(passthrough_model))
    backend = create_backend("mujoco", robot, lockstep=True)
    config = RunConfig(hal="mujoco", lockstep=True, reference=str(motion), duration_s=5.5,
                       port=None, out_dir=None)
    sent: list[np.ndarray] = []
    with Runtime(config, models, backend=backend) as rt:
        hook = rt.loop.on_tick

        def record(k: int) -> None:
            if rt.loop.sup.mode is Mode.ACTIVE and backend.last_command is not None:
                sent.append(backend.last_command.kp_nm_per_rad.copy())
            if hook is not None:
                hook(k)

        rt.loop.on_tick = record
        summary = rt.run()
        a = rt.recorder.arrays()
    assert summary["falls"] == 0 and summary["faults"] == 0
    assert not np.allclose(spec.kp, robot.kp)  # the spec's gains, not the robot's defaults
    assert len(sent) > 200 and all(np.array_equal(kp, spec.kp) for kp in sent)
    ok = (a["mode"] == int(Mode.ACTIVE)) & ~np.isnan(a["reference"][:, 0])
    err = np.abs(a["measured"][ok, 7:] - a["reference"][ok, 7:])
    sh = robot.joint_index("right_shoulder_pitch_joint")
    assert np.ptp(a["reference"][ok, 7 + sh]) > 0.5  # the arm was asked to wave ...
    assert err[:, sh].mean() < 0.15  # ... and followed


def test_the_cli_runs_a_spec_tracker_on_a_reference(robot, passthrough_model, tmp_path):
    from rbfm_sdk.cli import main

    spec_path = spec_for(passthrough_model, tmp_path, lambda r: _stiff(r, robot))
    spec = load_spec(spec_path)
    default = np.array([spec.default_q_rad[n] for n in robot.joint_names])
    motion = tmp_path / "wave.npz"
    np.savez(motion, frames=_wave(robot, default, 2.0))
    out = tmp_path / "run"
    rc = main(["run", "--hal", "mujoco", "--lockstep", "--reference", str(motion),
               "--tracker", str(spec_path), "--tracker-model", str(passthrough_model),
               "--duration", "2.5", "--no-listen", "--out", str(out)])
    summary = json.loads((out / "summary.json").read_text())
    assert rc == 0 and summary["falls"] == 0 and summary["ticks"] >= 125
    bad = copy.deepcopy(yaml.safe_load(spec_path.read_text()))
    bad["source"]["sha256"] = "0" * 64
    bad_path = tmp_path / "bad.yaml"
    bad_path.write_text(yaml.safe_dump(bad))
    assert main(["run", "--hal", "mujoco", "--lockstep", "--reference", str(motion),
                 "--tracker", str(bad_path), "--no-listen", "--duration", "1"]) == 2
