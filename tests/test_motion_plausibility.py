"""Motion files are read right or refused by name: every reader checks what it decoded
(values, speeds, the start, the quaternion order), and a stated fps or order is honoured.

Motions are written by the tests in each format, from one analytic brisk walk whose joints
peak at 0.63 x the knee's velocity limit, as public walks do (0.38-0.66)."""

from __future__ import annotations

import json
import logging
import pickle
from pathlib import Path

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.errors import MotionFileError
from rbfm_sdk.motion_files import read_motion, read_motion_frames, resample
from rbfm_sdk.motion_plausibility import tilt_rad

KNEE = 3  # left_knee_joint, SDK index


def walk(robot, fps: float = 30.0, seconds: float = 3.0, yaw0: float = 0.4,
         turn_rad: float = 0.0) -> np.ndarray:
    """(T, 36) wxyz: 1.2 m/s along ``yaw0``, turning ``turn_rad`` over the clip, knees at
    2.5 Hz (peak 12.6 rad/s), the pelvis bobbing 2 cm."""
    t = np.arange(int(round(seconds * fps)) + 1) / fps
    f = np.zeros((len(t), 36))
    f[:, 0], f[:, 1] = 1.2 * t * np.cos(yaw0), 1.2 * t * np.sin(yaw0)
    f[:, 2] = 0.78 + 0.02 * np.sin(2 * np.pi * 2.0 * t)
    f[:, 3:7] = math3d.from_yaw(yaw0 + turn_rad * t / seconds)
    f[:, 7:] = robot.default_q
    f[:, 7 + KNEE] = 0.9 + 0.8 * np.sin(2 * np.pi * 2.5 * t)
    f[:, 7 + 9] = 0.9 - 0.8 * np.sin(2 * np.pi * 2.5 * t)  # right knee
    return f


def _stored(frames: np.ndarray, order: str) -> np.ndarray:
    return frames[:, 3:7] if order == "wxyz" else math3d.wxyz_to_xyzw(frames[:, 3:7])


def write_csv(path: Path, frames: np.ndarray, order: str = "xyzw") -> Path:
    rows = frames.copy()
    rows[:, 3:7] = _stored(frames, order)
    np.savetxt(path, rows, delimiter=",")
    return path


def write_pkl(path: Path, frames: np.ndarray, fps: float = 30.0, order: str = "xyzw") -> Path:
    path.write_bytes(pickle.dumps({"fps": fps, "root_pos": frames[:, :3],
                                   "root_rot": _stored(frames, order),
                                   "dof_pos": frames[:, 7:]}))
    return path


def write_npz(path: Path, frames: np.ndarray, fps: float = 30.0, order: str = "wxyz") -> Path:
    qpos = frames.copy()
    qpos[:, 3:7] = _stored(frames, order)
    np.savez(path, fps=np.array([fps]), joint_pos=qpos)  # a MuJoCo qpos, SDK order
    return path


def write_frames(path: Path, frames: np.ndarray, fps: float = 50.0, order: str = "wxyz"
                 ) -> Path:
    out = frames.copy()
    out[:, 3:7] = _stored(frames, order)
    np.savez(path, frames=out)  # the corpus format: 50 fps wxyz by definition
    return path


WRITERS = {"walk.csv": write_csv, "walk.pkl": write_pkl, "walk.npz": write_npz,
           "corpus.npz": write_frames}


def write(tmp_path: Path, name: str, frames: np.ndarray, **kw) -> Path:
    if name == "corpus.npz":
        kw.pop("fps", None)
    return WRITERS[name](tmp_path / name, frames, **kw)


def _fps(name: str) -> float:
    return 50.0 if name == "corpus.npz" else 30.0


# ------------------------------------------------------------------ values


def _joint(f, frame, value):
    f[frame:, 7 + KNEE] = value
    return f


def _jump(f, frame, _):
    f[frame:, 0] += 5000.0
    return f


def _quat(f, frame, value):
    f[frame, 3:7] = value
    return f


def _nan(f, frame, _):
    f[frame, 7 + 20] = np.nan
    return f


def _cm(f, frame, _):
    f[:, 0:3] *= 100.0
    return f


BAD = [
    (_joint, 40, 500.0, r"frame 40: left_knee_joint = 500 rad, outside its range "
                        r"\[-0.08727, 2.88\] rad \+ 0.5 rad margin"),
    (_joint, 50, 1e6, r"frame 50: left_knee_joint = 1e\+06 rad, outside its range"),
    (_jump, 60, None, r"frame 59 -> 60: the root moves 5000 m \(1.5e\+05 m/s at 30 fps|"
                      r"frame 59 -> 60: the root moves 5000 m \(2.5e\+05 m/s at 50 fps"),
    (_quat, 10, [0.0, 0.0, 0.0, 0.0], r"frame 10 is a zero quaternion"),
    (_quat, 12, [2.0, 0.0, 0.0, 0.0], r"frame 12 has norm 2 .*norm within 0.1 of 1"),
    (_nan, 5, None, r"frame 5: .* left_wrist_pitch_joint = nan: values must be finite"),
    (_cm, 0, None, r"z: the root's median height is 78 m, expected 0.05-2.5 m .*centimetres"),
]


@pytest.mark.parametrize("name", list(WRITERS))
@pytest.mark.parametrize(("spoil", "frame", "value", "error"), BAD,
                         ids=["500rad", "1e6rad", "5km", "zero_quat", "norm2", "nan", "cm"])
def test_every_reader_refuses_an_implausible_motion_by_file_frame_and_value(
        robot, tmp_path, name, spoil, frame, value, error):
    """On main these loaded (the robot thrashed until joint_velocity damped it), or raised a
    bare ValueError (the zero quaternion)."""
    frames = spoil(walk(robot, fps=_fps(name)), frame, value)
    path = write(tmp_path, name, frames)
    with pytest.raises(MotionFileError, match=rf"^{name}: .*({error})"):
        read_motion(path)


def test_a_joint_that_jumps_in_one_frame_is_named_with_its_speed_and_limit(robot, tmp_path):
    f = walk(robot)
    f[40, 7 + KNEE] += 1.5
    path = write_csv(tmp_path / "spike.csv", f)
    with pytest.raises(MotionFileError, match=r"spike.csv: frame 39 -> 40: left_knee_joint "
                                              r"moves 1.\d+ rad \(\d+.\d+ rad/s at 30 fps \(the "
                                              r"LAFAN1 CSV convention\); at most 2 x its 20 "
                                              r"rad/s limit\).*--fps N"):
        read_motion(path)


def test_a_retargeters_leading_frame_is_dropped_and_said_a_later_jump_refused(
        robot, tmp_path, caplog):
    """Three of TWIST2's example pickles start with such a frame: at the origin, 1.8 m high,
    tilted 45°, the motion 1.4-3.2 m away."""
    f = walk(robot)
    glitch = f.copy()
    glitch[0, 0:3] = [-3.0, 1.0, 1.8]
    glitch[0, 3:7] = math3d.mul(math3d.from_yaw(0.4), [np.cos(0.4), np.sin(0.4), 0.0, 0.0])
    path = write_pkl(tmp_path / "g.pkl", glitch)
    with caplog.at_level(logging.WARNING):
        read = read_motion(path)
    assert read.dropped == 1 and "g.pkl: dropped the first 1 frame(s): frame 0 -> 1" in \
        caplog.text
    np.testing.assert_allclose(read.frames, f[1:], atol=1e-12)
    late = f.copy()
    late[20:, 0] += 3.0  # 0.67 s in: not a leading frame
    with pytest.raises(MotionFileError, match=r"late.pkl: frame 19 -> 20: the root moves 3.0\d* m"):
        read_motion(write_pkl(tmp_path / "late.pkl", late))


# ------------------------------------------------------------------ fps


def test_a_stated_fps_reads_a_120_fps_csv_right(robot, tmp_path):
    f120 = walk(robot, fps=120.0)
    path = write_csv(tmp_path / "walk.csv", f120)
    known_good = resample(f120, 120.0)  # what a right decode gives, at 50 fps
    np.testing.assert_allclose(read_motion_frames(path, fps=120), known_good, atol=1e-12)
    (tmp_path / "walk.csv.json").write_text(json.dumps({"fps": 120}))
    read = read_motion(path)
    assert read.source.fps == 120.0 and read.source.fps_from == "walk.csv.json"
    np.testing.assert_allclose(read_motion_frames(path), known_good, atol=1e-12)
    # the same walk written at 30 fps decodes to the same 50 fps motion (lerp error only)
    f30 = write_csv(tmp_path / "walk30.csv", walk(robot, fps=30.0))
    np.testing.assert_allclose(read_motion_frames(f30), known_good, atol=0.03)


@pytest.mark.parametrize("how", ["flag", "sidecar"])
def test_an_fps_stated_4x_too_high_is_refused_by_its_speeds(robot, tmp_path, how):
    path = write_csv(tmp_path / "walk.csv", walk(robot, fps=30.0))
    if how == "sidecar":
        (tmp_path / "walk.csv.json").write_text('{"fps": 120}')
    source = "--fps" if how == "flag" else "walk.csv.json"
    with pytest.raises(MotionFileError, match=rf"walk.csv: frame \d+ -> \d+: \w+_knee_joint "
                                              rf"moves .* at 120 fps \({source}\); at most 2 x "
                                              rf"its 20 rad/s limit"):
        read_motion(path, fps=120 if how == "flag" else None)


def test_formats_that_carry_their_fps_are_read_at_it_and_a_statement_overrides(
        robot, tmp_path):
    f60 = walk(robot, fps=60.0)
    for path in (write_pkl(tmp_path / "w.pkl", f60, fps=60.0),
                 write_npz(tmp_path / "w.npz", f60, fps=60.0)):
        read = read_motion(path)
        assert read.source.fps == 60.0 and read.source.fps_from == "the file's fps"
        np.testing.assert_allclose(read.frames, f60, atol=1e-12)
        assert read_motion(path, fps=120.0).source.fps == 120.0
    assert read_motion(write_frames(tmp_path / "c.npz", walk(robot, fps=50.0))).source.fps == 50


def test_a_rate_stated_too_low_only_plays_slower(robot, tmp_path):
    """The documented limit: a 120 fps file read at 30 fps is a 4x slower, plausible walk."""
    path = write_csv(tmp_path / "walk.csv", walk(robot, fps=120.0))
    assert len(read_motion_frames(path)) == pytest.approx(4 * len(
        read_motion_frames(path, fps=120)), rel=0.01)


# ------------------------------------------------------------------ quaternion order


CONVENTION = {"walk.csv": "xyzw", "walk.pkl": "xyzw", "walk.npz": "wxyz", "corpus.npz": "wxyz"}


def _other(order: str) -> str:
    return "wxyz" if order == "xyzw" else "xyzw"


@pytest.mark.parametrize("name", list(WRITERS))
def test_a_wrong_quaternion_order_is_refused_and_read_right_when_stated(robot, tmp_path, name):
    f = walk(robot, fps=_fps(name), yaw0=1.2)  # facing 69° off +x: tilted in the other order
    wrong = _other(CONVENTION[name])
    path = write(tmp_path, name, f, order=wrong)
    with pytest.raises(MotionFileError, match=rf"^{name}: read as {CONVENTION[name]} \(the "
                                              rf".* (convention|format)\) the pelvis is tilted "
                                              rf"\d+° from upright at frame 0, \d+° read as "
                                              rf"{wrong}: the quaternions look {wrong} — state "
                                              rf"it: --quat-order {wrong}"):
        read_motion(path)
    np.testing.assert_allclose(read_motion(path, quat_order=wrong).frames, f, atol=1e-12)
    Path(f"{path}.json").write_text(json.dumps({"quat_order": wrong}))
    np.testing.assert_allclose(read_motion(path).frames, f, atol=1e-12)
    # and a statement that is wrong is refused the same way
    with pytest.raises(MotionFileError, match=rf"read as {CONVENTION[name]} \(--quat-order\)"):
        read_motion(path, quat_order=CONVENTION[name])


def test_an_ambiguous_wrong_order_is_refused_a_right_one_read(robot, tmp_path):
    """Facing -x, wxyz [0, 0, 0, 1] is upright read as xyzw too (facing +x): the start
    cannot tell. Over the clip the turn reads as a roll in the wrong order."""
    f = walk(robot, yaw0=np.pi, turn_rad=np.pi / 2)
    path = write_csv(tmp_path / "back.csv", f, order="wxyz")
    assert tilt_rad(np.roll(f[0, 3:7], 1)) < 1e-9  # read as xyzw, frame 0 is upright
    with pytest.raises(MotionFileError, match=r"back.csv: quaternion order ambiguous: frame 0 "
                                              r"is upright read either way, but over the clip "
                                              r"the pelvis is tilted \d+° on average read as "
                                              r"xyzw \(the LAFAN1 CSV convention\) against 0° "
                                              r"as wxyz: the quaternions look wxyz"):
        read_motion(path)
    np.testing.assert_allclose(read_motion(path, quat_order="wxyz").frames, f, atol=1e-12)
    # the same turn written right (xyzw, starting at [0, 0, 0, 1]) is read as it is
    g = walk(robot, yaw0=0.0, turn_rad=np.pi / 2)
    np.testing.assert_allclose(read_motion(write_csv(tmp_path / "fwd.csv", g)).frames, g,
                               atol=1e-12)


def test_a_motion_that_never_turns_reads_the_same_either_way_and_is_kept(robot, tmp_path):
    f = walk(robot, yaw0=0.0)
    read = read_motion_frames(write_csv(tmp_path / "stand.csv", f))
    np.testing.assert_allclose(read, resample(f, 30.0), atol=1e-12)


def test_a_start_not_upright_in_either_order_is_refused(robot, tmp_path):
    f = walk(robot)
    f[:, 3:7] = math3d.mul(math3d.from_yaw(np.full(len(f), 0.4)),
                           np.tile([np.cos(np.pi / 4), 0.0, np.sin(np.pi / 4), 0.0], (len(f), 1)))
    with pytest.raises(MotionFileError, match=r"lying.csv: read as xyzw \(the LAFAN1 CSV "
                                              r"convention\) the pelvis is tilted 90° from "
                                              r"upright at frame 0 \(\d+° read as wxyz\); a "
                                              r"motion starts standing \(at most 30°\)"):
        read_motion(write_csv(tmp_path / "lying.csv", f))


# ------------------------------------------------------------------ what is stated


@pytest.mark.parametrize(("sidecar", "error"), [
    ('{"fps": 30, "order": "wxyz"}', r"w.csv.json: unknown sidecar keys \['order'\]; valid: "
                                     r"fps, quat_order"),
    ("{fps: 30}", r"w.csv.json: cannot read the sidecar as JSON"),
    ('{"fps": -3}', r"w.csv.json: fps = -3: the file's frame rate, a number in \[1, 1000\]"),
    ('{"fps": true}', r"w.csv.json: fps = True"),
    ('{"quat_order": "zyxw"}', r"w.csv.json: quat_order = 'zyxw': .* one of wxyz, xyzw"),
    ("[30]", r"w.csv.json: unknown sidecar keys"),
])
def test_a_bad_sidecar_is_refused_by_name(robot, tmp_path, sidecar, error):
    path = write_csv(tmp_path / "w.csv", walk(robot))
    (tmp_path / "w.csv.json").write_text(sidecar)
    with pytest.raises(MotionFileError, match=error):
        read_motion(path)


@pytest.mark.parametrize(("kw", "error"), [({"fps": 0.0}, r"--fps = 0.0: the file's frame rate"),
                                           ({"fps": float("nan")}, r"--fps = nan"),
                                           ({"quat_order": "wxzy"}, r"--quat-order = 'wxzy'")])
def test_a_bad_statement_is_refused_by_flag(robot, tmp_path, kw, error):
    with pytest.raises(MotionFileError, match=error):
        read_motion(write_csv(tmp_path / "w.csv", walk(robot)), **kw)


def test_the_convention_used_for_a_csv_is_said(robot, tmp_path, caplog):
    with caplog.at_level(logging.INFO):
        read_motion(write_csv(tmp_path / "w.csv", walk(robot)))
    assert "w.csv: read at 30 fps (the LAFAN1 CSV convention; the file does not say" in \
        caplog.text
