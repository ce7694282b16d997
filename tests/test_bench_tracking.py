"""``rbfm-sdk bench --suite tracking``: the paper's tracker evaluation on generated motions,
in the emulator, with the shipped bundle's tracker and the PD row; the metrics against
hand computations."""

from __future__ import annotations

import json
import math
from pathlib import Path

import mujoco
import numpy as np
import pytest

from rbfm_sdk.bench.tracking import (
    DRIFT_FAIL_M,
    MPJPE_FAIL_MM,
    BodyFK,
    aggregate,
    frame_errors,
    load_cases,
    parse_trackers,
    tracking_metrics,
)
from rbfm_sdk.cli import main
from rbfm_sdk.config import load_robot_config
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.motion import FPS, JOINTS

ROBOT = load_robot_config()


def stand_frame() -> np.ndarray:
    return np.concatenate([ROBOT.initial_root_pos_m, ROBOT.initial_root_quat_wxyz,
                           ROBOT.default_q])


def sway(seconds: float = 3.0) -> np.ndarray:
    """Standing, the arms swinging 0.3 rad and the waist turning 0.15 rad at 0.5 Hz."""
    t = np.arange(int(seconds * FPS)) / FPS
    frames = np.tile(stand_frame(), (len(t), 1))
    s = np.sin(2 * math.pi * 0.5 * t)
    frames[:, 7 + 12] += 0.15 * s  # waist yaw
    frames[:, 7 + 15] += 0.3 * s  # left shoulder pitch
    frames[:, 7 + 22] -= 0.3 * s  # right shoulder pitch
    return frames


def step() -> np.ndarray:
    """A short walk forward (2 s, ~0.7 m) from the SDK's synthetic generator."""
    from rbfm_sdk.training.synthetic import ScriptItem, SyntheticGenerator

    m = SyntheticGenerator(ROBOT).generate(
        "step", [ScriptItem(action="walk_forward", duration_s=2.0)], seed=0)
    return np.asarray(m.frames, dtype=np.float64)


def glide(seconds: float = 3.0, distance_m: float = 4.0) -> np.ndarray:
    """Standing still while the root slides ``distance_m`` forward: no robot follows it
    (nothing steps), a plausible file (1.3 m/s) that the drift criterion must fail."""
    n = int(seconds * FPS)
    frames = np.tile(stand_frame(), (n, 1))
    frames[:, 0] += np.linspace(0.0, distance_m, n)
    return frames


def lean(seconds: float = 2.5) -> np.ndarray:
    """The pelvis pitched forward to 80 degrees within 1 s at standing height, the joints at
    the default pose: the legs would point backwards off the floor. A plausible file (an
    upright start) that no tracker can follow."""
    from rbfm_sdk import math3d

    n = int(seconds * FPS)
    frames = np.tile(stand_frame(), (n, 1))
    pitch = np.radians(80.0) * np.clip(np.arange(n) / FPS, 0.0, 1.0)
    frames[:, 3:7] = math3d.from_axis_angle(np.array([0.0, 1.0, 0.0]), pitch)
    return frames


def write_csv(path: Path, frames: np.ndarray, fps: float = 30.0) -> None:
    """A LAFAN1-style CSV (root quat xyzw, 30 fps) of 50 fps ``frames``."""
    from rbfm_sdk.motion_files import resample

    f = resample(frames, FPS, fps)
    out = np.concatenate([f[:, 0:3], f[:, [4, 5, 6, 3]], f[:, JOINTS]], axis=1)
    np.savetxt(path, out, delimiter=",", fmt="%.6f")


def motions_dir(root: Path, *, with_glide: bool = True) -> Path:
    d = root / "motions"
    d.mkdir()
    np.savez(d / "sway.npz", frames=sway())  # the corpus format
    write_csv(d / "step.csv", step())  # LAFAN1 CSV
    if with_glide:
        np.savez(d / "glide.npz", frames=glide())
        np.savez(d / "lean.npz", frames=lean())
    return d


# --------------------------------------------------------------------------- metrics by hand


def test_mpjpe_of_a_known_pair_of_frames_by_hand():
    fk = BodyFK()
    a = stand_frame()
    # the same pose 0.3 m forward and 0.1 m up: root-relative 0, absolute |(0.3, 0, 0.1)|
    b = a.copy()
    b[0] += 0.3
    b[2] += 0.1
    e = frame_errors(fk, b, a)
    assert e["rel_mm"] == pytest.approx(0.0, abs=1e-9)
    assert e["abs_mm"] == pytest.approx(1e3 * math.hypot(0.3, 0.1), rel=1e-9)
    assert e["drift_m"] == pytest.approx(0.3, rel=1e-12)
    # the left knee bent 0.2 rad more: of the 14 bodies only the left ankle moves, on a
    # circle about the knee's axis: 2 r sin(0.2 / 2), r its distance from the axis
    c = a.copy()
    c[7 + 3] += 0.2
    m, d = fk.fk.model, mujoco.MjData(fk.fk.model)
    d.qpos[:] = a
    mujoco.mj_kinematics(m, d)
    j = m.joint("left_knee_joint").id
    arm = d.xpos[m.body("left_ankle_roll_link").id] - d.xanchor[j]
    axis = d.xaxis[j]
    r = np.linalg.norm(arm - np.dot(arm, axis) * axis)
    e = frame_errors(fk, c, a)
    assert e["rel_mm"] == pytest.approx(1e3 * 2 * r * math.sin(0.1) / 14, rel=1e-6)
    assert e["abs_mm"] == pytest.approx(e["rel_mm"], rel=1e-6)  # the root did not move
    # the same root-relative MPJPE as the system suite's (rbfm_sdk.bench.suite)
    from rbfm_sdk.bench.suite import _mpjpe_mm

    d = c.copy()
    d[3:7] = [math.cos(0.3), 0.0, 0.0, math.sin(0.3)]  # and turned 0.6 rad: no error
    d[0] += 1.0
    assert frame_errors(fk, d, a)["rel_mm"] == pytest.approx(_mpjpe_mm(fk.fk, d, a), rel=1e-9)
    assert frame_errors(fk, d, a)["rel_mm"] == pytest.approx(e["rel_mm"], rel=1e-6)


def _arrays(ref: np.ndarray, meas: np.ndarray) -> dict[str, np.ndarray]:
    n = len(ref)
    return {"tick": np.arange(n), "reference": ref, "measured": meas,
            "tracker_s": np.full(n, 1e-4)}


def test_the_failure_criteria_and_survival_on_made_up_telemetry():
    fk = BodyFK()
    lead, n = 5, 40
    ref = np.tile(stand_frame(), (1 + lead + n + 3, 1))
    ref[0] = np.nan  # the first tick tracks nothing yet
    meas = ref.copy()
    meas[0] = stand_frame()
    ok = tracking_metrics(_arrays(ref, meas), [], fk, n, lead_in_ticks=lead)
    assert ok["success"] and ok["failure"] is None and ok["tracked_ticks"] == n
    assert ok["mpjpe_rel_mm"] == pytest.approx(0.0, abs=1e-9)
    assert ok["survival"] == 1.0 and ok["survival_s"] == pytest.approx(n / FPS)

    # drift: the robot left 3 m behind from motion tick 10 on
    drift = meas.copy()
    drift[1 + lead + 10:, 0] -= DRIFT_FAIL_M
    m = tracking_metrics(_arrays(ref, drift), [], fk, n, lead_in_ticks=lead)
    assert m["failure"] == "drift" and m["t_fail_s"] == pytest.approx(10 / FPS)
    assert m["drift_m"] == pytest.approx(DRIFT_FAIL_M) and not m["fell"]
    assert m["survival"] == 1.0  # drifting is a failure, not a fall
    assert m["mpjpe_rel_mm"] == pytest.approx(0.0, abs=1e-9)
    assert m["mpjpe_abs_mm"] > 2000

    # one frame's root-relative MPJPE over 100 mm (both legs swung 1.5 rad at tick 20)
    bent = meas.copy()
    bent[1 + lead + 20, [7 + 0, 7 + 6]] -= 1.5
    m = tracking_metrics(_arrays(ref, bent), [], fk, n, lead_in_ticks=lead)
    assert m["failure"] == "mpjpe" and m["max_mpjpe_rel_mm"] >= MPJPE_FAIL_MM
    assert m["t_fail_s"] == pytest.approx(20 / FPS)

    # a fall: the pelvis down to 0.25 m at tick 30; the fault's tick ends the tracking
    fallen = meas.copy()
    fallen[1 + lead + 30:, 2] = 0.25
    m = tracking_metrics(_arrays(ref, fallen), [{"kind": "fault", "fault": "fall",
                                                 "tick": 1 + lead + 32}], fk, n,
                         lead_in_ticks=lead)
    assert m["failure"] == "fall" and m["fell"] and not m["success"]
    assert m["survival_s"] == pytest.approx(30 / FPS) and m["tracked_ticks"] == 32
    # another fault (the robot damped) fails it too, with its kind
    m = tracking_metrics(_arrays(ref, meas), [{"kind": "fault", "fault": "joint_velocity",
                                               "tick": 1 + lead + 7}], fk, n,
                         lead_in_ticks=lead)
    assert m["failure"] == "fault:joint_velocity" and not m["fell"]
    assert m["survival_s"] == pytest.approx(7 / FPS)
    agg = aggregate([ok, m])
    assert agg["success_rate"] == 0.5 and agg["failures"] == {"fault:joint_velocity": 1}
    assert agg["success_rate_ci"][0] < 0.5 < agg["success_rate_ci"][1]


def test_pushes_land_on_half_the_motions_the_same_for_every_seed_run(tmp_path):
    d = tmp_path / "m"
    d.mkdir()
    for i in range(6):
        np.savez(d / f"s{i}.npz", frames=sway(1.0 + 0.1 * i))
    a, _ = load_cases(d, tmp_path / "o1", seed=3, pushes=True)
    b, _ = load_cases(d, tmp_path / "o2", seed=3, pushes=True)
    assert [c.push for c in a] == [c.push for c in b]
    pushed = [c for c in a if c.push is not None]
    assert len(pushed) == 3
    for c in pushed:  # 100 N, horizontal, inside the motion's middle
        assert math.hypot(*c.push.force_n[:2]) == pytest.approx(100.0)
        assert 1.0 + 0.3 * c.n_frames / FPS - 0.01 <= c.push.t_s \
            <= 1.0 + 0.7 * c.n_frames / FPS + 0.01
    none, _ = load_cases(d, tmp_path / "o3", seed=3, pushes=False)
    assert all(c.push is None for c in none)


def test_refusals_name_the_flag(tmp_path):
    with pytest.raises(ConfigError, match="--trackers 'nope'"):
        parse_trackers("bundle,nope", None)
    with pytest.raises(ConfigError, match="--trackers holosoma-loco: .* reads no reference"):
        parse_trackers("holosoma-loco", None)
    with pytest.raises(ConfigError, match="--tracker-model"):
        parse_trackers("bundle,pd", "/some/model.onnx")
    with pytest.raises(ConfigError, match="--motions"):
        load_cases(tmp_path / "absent", tmp_path, seed=0, pushes=False)
    bad = tmp_path / "bad"
    bad.mkdir()
    f = sway()
    f[:, 3:7] *= 3.0  # not unit quaternions
    np.savez(bad / "broken.npz", frames=f)
    np.savez(bad / "fine.npz", frames=sway())
    cases, refused = load_cases(bad, tmp_path / "o", seed=0, pushes=False)
    assert [c.name for c in cases] == ["fine.npz"] and list(refused) == ["broken.npz"]
    assert "broken.npz" in refused["broken.npz"]


# --------------------------------------------------------------------------- the suite, run


@pytest.fixture(scope="module")
def suite_run(tmp_path_factory):
    root = tmp_path_factory.mktemp("tracking")
    d = motions_dir(root)
    out = root / "out"
    rc = main(["bench", "--suite", "tracking", "--motions", str(d), "--trackers", "bundle,pd",
               "--no-pushes", "--out", str(out)])
    assert rc == 0
    return d, out


def test_the_suite_writes_a_row_per_tracker_with_every_episode(suite_run):
    d, out = suite_run
    res = json.loads((out / "results.json").read_text())
    assert list(res["trackers"]) == ["bundle", "pd"]
    md = (out / "table.md").read_text()
    assert "| bundle | 4 |" in md and "| pd | 4 |" in md
    for name, row in res["trackers"].items():
        eps = {e["motion"]: e for e in row["episodes"]}
        assert set(eps) == {"sway.npz", "step.csv", "glide.npz", "lean.npz"}
        assert all(e["push"] is None for e in eps.values())
        a = row["aggregate"]
        assert a["episodes"] == 4
        # a pelvis pitched 80 degrees with the legs straight: no tracker follows that
        assert not eps["lean.npz"]["success"], (name, eps["lean.npz"])
        assert a["success_rate"] == pytest.approx(np.mean([e["success"] for e in eps.values()]))
        # the episode's records are on disk with their keys
        for i in range(4):
            rec = json.loads((out / "episodes" / name / f"{i:03d}.json").read_text())
            assert rec["key"]["tracker"] == name and rec["row"]["index"] == i
    bundle = {e["motion"]: e for e in res["trackers"]["bundle"]["episodes"]}
    pd = {e["motion"]: e for e in res["trackers"]["pd"]["episodes"]}
    # the bundle's BFM tracks a standing sway
    assert bundle["sway.npz"]["success"], bundle["sway.npz"]
    assert bundle["sway.npz"]["mpjpe_rel_mm"] < 60
    # nothing steps under the PD row: the gliding root leaves the robot 3 m behind
    assert not pd["glide.npz"]["success"]
    assert "drift" in pd["glide.npz"]["failures"] or pd["glide.npz"]["fell"]
    assert pd["glide.npz"]["mpjpe_abs_mm"] > 1000


def test_a_resumed_suite_reruns_nothing_and_gives_the_same_table(suite_run, capsys):
    d, out = suite_run
    before = json.loads((out / "results.json").read_text())
    capsys.readouterr()
    assert main(["bench", "--suite", "tracking", "--motions", str(d), "--trackers",
                 "bundle,pd", "--no-pushes", "--out", str(out)]) == 0
    said = capsys.readouterr().out
    assert "bundle: 4 episodes already recorded" in said and "pd: 4 episodes already" in said
    after = json.loads((out / "results.json").read_text())
    for name in ("bundle", "pd"):
        assert after["trackers"][name]["episodes"] == before["trackers"][name]["episodes"]


def test_the_system_suite_flags_are_refused_under_tracking(tmp_path, capsys):
    assert main(["bench", "--suite", "tracking", "--motions", str(tmp_path), "--episodes",
                 "4", "--out", str(tmp_path / "o")]) == 2
    assert "--episodes" in capsys.readouterr().err
    assert main(["bench", "--motions", str(tmp_path), "--out", str(tmp_path / "o")]) == 2
    assert "--motions belongs to --suite tracking" in capsys.readouterr().err


def test_a_changed_bundle_reruns_its_row_only(tmp_path, capsys):
    """The bundle row's records are keyed by the bundle's manifest: a candidate exported
    again into the same directory is measured again; the PD row is reused."""
    import shutil

    from rbfm_sdk.runtime.models_source import DEMO_BUNDLE

    bundle = tmp_path / "candidate"
    shutil.copytree(DEMO_BUNDLE, bundle)
    d = tmp_path / "m"
    d.mkdir()
    np.savez(d / "sway.npz", frames=sway(1.0))
    args = ["bench", "--suite", "tracking", "--motions", str(d), "--trackers", "bundle,pd",
            "--bundle", str(bundle), "--no-pushes", "--out", str(tmp_path / "o")]
    assert main(args) == 0
    capsys.readouterr()
    m = json.loads((bundle / "manifest.json").read_text())
    m["note"] = "re-exported"
    (bundle / "manifest.json").write_text(json.dumps(m))
    assert main(args) == 0
    said = capsys.readouterr().out
    assert "pd: 1 episodes already recorded" in said
    assert "bundle: 1 episodes in" in said and "bundle: 1 episodes already" not in said
