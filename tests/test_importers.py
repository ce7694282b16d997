"""Importers for LAFAN1 CSV, GMR pickles and BeyondMimic npz, on files the tests write."""

from __future__ import annotations

import functools
import pickle

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.training.importers import (
    ISAAC_TO_SDK,
    MotionImportError,
    import_motion,
    isaac_to_sdk,
    label_from_name,
    resample,
    sdk_to_isaac,
)


def _motion_30fps(n: int = 31) -> np.ndarray:
    """Root turning at 1 rad/s and moving at 0.6 m/s, joints ramping: easy to interpolate."""
    t = np.arange(n) / 30.0
    f = np.zeros((n, 36))
    f[:, 0] = 0.6 * t + 1.0
    f[:, 1] = -2.0
    f[:, 2] = 0.78
    f[:, 3:7] = math3d.from_yaw(1.0 * t + 0.5)
    f[:, 7:] = np.linspace(-0.5, 0.5, 29)[None, :] * t[:, None]
    return f


def test_resample_preserves_duration_and_interpolates_exactly_on_linear_signals():
    f30 = _motion_30fps(31)  # 1.0 s
    f50 = resample(f30, 30.0)
    assert f50.shape == (51, 36)
    t = np.arange(51) / 50.0
    np.testing.assert_allclose(f50[:, 0], 0.6 * t + 1.0, atol=1e-9)
    np.testing.assert_allclose(f50[:, 7:], np.linspace(-0.5, 0.5, 29)[None] * t[:, None],
                               atol=1e-9)
    # slerp of a constant-rate yaw is exact
    np.testing.assert_allclose(math3d.yaw(f50[:, 3:7]), t + 0.5, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(f50[:, 3:7], axis=1), 1.0, atol=1e-12)


def test_resample_takes_the_short_arc_across_a_sign_flip():
    f = _motion_30fps(4)
    f[2, 3:7] *= -1.0  # same rotation, other sign
    out = resample(f, 30.0)
    np.testing.assert_allclose(np.abs(math3d.yaw(out[:, 3:7]) - (np.arange(6) / 50 + 0.5)),
                               0.0, atol=1e-9)


def test_isaac_order_round_trip_and_known_entries():
    q = np.arange(29.0)
    sdk = isaac_to_sdk(q)
    assert sdk[0] == 0 and sdk[6] == 1 and sdk[12] == 2  # L hip pitch, R hip pitch, waist yaw
    assert sdk[28] == 28 and sdk[22] == 12  # R wrist yaw, R shoulder pitch
    np.testing.assert_array_equal(sdk_to_isaac(sdk), q)
    assert sorted(ISAAC_TO_SDK) == list(range(29))


def test_lafan_csv(tmp_path):
    f = _motion_30fps()
    raw = f.copy()
    raw[:, 3:7] = math3d.wxyz_to_xyzw(f[:, 3:7])
    path = tmp_path / "walk1_subject5.csv"
    np.savetxt(path, raw, delimiter=",")
    m = import_motion(path, anchor=False)
    assert m.n_frames == 51 and m.source == "lafan_csv"
    assert m.segments[0].texts == ("walk",)
    np.testing.assert_allclose(m.frames[0], f[0], atol=1e-6)
    np.testing.assert_allclose(m.frames[-1], f[-1], atol=1e-5)


def test_lafan_csv_wrong_columns(tmp_path):
    path = tmp_path / "bad.csv"
    np.savetxt(path, np.zeros((3, 37)), delimiter=",")
    with pytest.raises(MotionImportError, match="37 columns, expected 36"):
        import_motion(path)


def test_gmr_pickle(tmp_path):
    f = _motion_30fps()
    path = tmp_path / "dance.pkl"
    with path.open("wb") as fh:
        pickle.dump({"fps": 30, "root_pos": f[:, :3], "root_rot": math3d.wxyz_to_xyzw(f[:, 3:7]),
                     "dof_pos": f[:, 7:], "local_body_pos": None, "link_body_list": None}, fh)
    m = import_motion(path, texts=("dance happily",), action="dance")
    assert m.segments[0].action == "dance" and m.n_frames == 51
    # anchored: starts at the origin facing +x, height kept
    np.testing.assert_allclose(m.frames[0, :3], [0.0, 0.0, 0.78], atol=1e-6)
    np.testing.assert_allclose(math3d.yaw(m.frames[0, 3:7]), 0.0, atol=1e-6)
    np.testing.assert_allclose(m.frames[:, 7:], resample(f, 30.0)[:, 7:], atol=1e-6)


def test_gmr_pickle_missing_key(tmp_path):
    path = tmp_path / "x.pkl"
    path.write_bytes(pickle.dumps({"fps": 30, "root_pos": np.zeros((2, 3))}))
    with pytest.raises(MotionImportError, match="missing keys"):
        import_motion(path)


def test_beyondmimic_npz_maps_isaac_order(tmp_path):
    f = _motion_30fps()
    f50 = resample(f, 30.0)
    n_bodies = 3
    body_pos = np.repeat(f50[:, None, :3], n_bodies, axis=1)
    body_quat = np.repeat(f50[:, None, 3:7], n_bodies, axis=1)
    path = tmp_path / "kick.npz"
    np.savez(path, fps=np.array([50]), joint_pos=sdk_to_isaac(f50[:, 7:]),
             joint_vel=np.zeros_like(f50[:, 7:]), body_pos_w=body_pos, body_quat_w=body_quat)
    m = import_motion(path, anchor=False)
    np.testing.assert_allclose(m.frames, f50, atol=1e-6)


def test_label_from_name():
    assert label_from_name("walk1_subject5") == "walk"
    assert label_from_name("fight_and_sports2_subject1") == "fight and sports"


# ------------------------------------------------------------------ BeyondMimic layouts


@functools.cache
def _robot_joint_names() -> tuple[str, ...]:
    from rbfm_sdk.config import load_robot_config

    return load_robot_config().joint_names


def test_beyondmimic_qpos_layout_with_and_without_names(tmp_path):
    f50 = resample(_motion_30fps(), 30.0)
    path = tmp_path / "qpos.npz"
    np.savez(path, fps=np.array([50.0]), joint_pos=f50)  # (T, 36): a MuJoCo qpos, SDK order
    np.testing.assert_allclose(import_motion(path, anchor=False).frames, f50, atol=1e-6)
    names = np.array(_robot_joint_names())
    perm = np.random.default_rng(0).permutation(29)
    shuffled = np.concatenate([f50[:, :7], f50[:, 7:][:, perm]], axis=1)
    np.savez(path, fps=np.array([50.0]), joint_pos=shuffled, joint_names=names[perm])
    np.testing.assert_allclose(import_motion(path, anchor=False).frames, f50, atol=1e-6)
    # names without the _joint suffix are matched too
    short = np.array([n.removesuffix("_joint") for n in names[perm]])
    np.savez(path, fps=np.array([50.0]), joint_pos=shuffled, joint_names=short)
    np.testing.assert_allclose(import_motion(path, anchor=False).frames, f50, atol=1e-6)


def test_beyondmimic_joints_by_name_and_the_pelvis_by_body_name(tmp_path):
    f50 = resample(_motion_30fps(), 30.0)
    names = np.array(_robot_joint_names())
    perm = np.random.default_rng(1).permutation(29)
    body_pos = np.zeros((len(f50), 3, 3))
    body_quat = np.tile([1.0, 0, 0, 0], (len(f50), 3, 1))
    body_pos[:, 2], body_quat[:, 2] = f50[:, :3], f50[:, 3:7]
    path = tmp_path / "named.npz"
    np.savez(path, fps=np.array([50]), joint_pos=f50[:, 7:][:, perm], joint_names=names[perm],
             body_pos_w=body_pos, body_quat_w=body_quat,
             body_names=np.array(["left_hand", "torso_link", "pelvis"]))
    np.testing.assert_allclose(import_motion(path, anchor=False).frames, f50, atol=1e-6)


@pytest.mark.parametrize(("arrays", "error"), [
    ({"joint_pos": np.zeros((10, 30))}, r"joint_pos has shape \(10, 30\); accepted: \(T, 29\) "
     r"joints with body_pos_w/body_quat_w for the root, or \(T, 36\) root pos"),
    ({"joint_pos": np.zeros((10, 29, 1))}, r"joint_pos has shape \(10, 29, 1\); accepted"),
    ({"joint_pos": np.zeros((0, 36))}, r"joint_pos has shape \(0, 36\); accepted"),
    ({"joint_pos": np.zeros((10, 29))}, r"the root pose needs \['body_pos_w', 'body_quat_w'\]"),
    ({"joint_pos": np.zeros((10, 36)), "fps": None}, r"missing keys \['fps'\]"),
    ({"joint_pos": np.zeros((10, 36)), "fps": np.array([0.0])}, r"fps = \[0.0\].*\[1, 1000\]"),
    ({"joint_pos": np.zeros((10, 36)), "fps": np.array([50, 30])}, r"fps = \[50.0, 30.0\]"),
    ({"joint_pos": np.zeros((10, 36), np.complex64)}, "joint_pos has dtype complex64"),
    ({"joint_pos": np.full((10, 36), "a")}, "joint_pos has dtype <U1"),
    ({"joint_pos": np.zeros((10, 36))}, r"joint_pos\[:, 3:7\] frame 0 is a zero quaternion"),
    ({"joint_pos": np.full((10, 36), np.nan)}, r"frame 0: joint_pos\[:, 0:3\] x = nan: values "
                                               r"must be finite"),
    ({"joint_pos": np.full((10, 36), 1e300)}, r"frame 0: joint_pos\[:, 0:3\] x = 1e\+300 m, "
                                              r"beyond ±10000 m"),
    ({"joint_pos": np.ones((10, 36)), "joint_names": np.array(["a"] * 29)},
     "joint_names repeats a name"),
    ({"joint_pos": np.ones((10, 36)), "joint_names": np.array(["a"])},
     "joint_names has 1 names for 29 joint columns"),
    ({"joint_pos": np.ones((10, 36)), "joint_names": np.arange(29)},
     "joint_names has dtype int64"),
    ({"joint_pos": np.ones((10, 36)), "joint_names": np.array([f"j{i}" for i in range(29)])},
     r"joint_names do not match the robot's joints: missing \['left_hip_pitch_joint'"),
    ({"joint_pos": np.ones((10, 29)), "body_pos_w": np.ones((10, 3)),
      "body_quat_w": np.ones((10, 1, 4))}, r"body_pos_w has shape \(10, 3\), expected "
                                           r"\(T, n_bodies, 3\)"),
    ({"joint_pos": np.ones((10, 29)), "body_pos_w": np.ones((9, 1, 3)),
      "body_quat_w": np.ones((10, 1, 4))}, "differ in length"),
    ({"joint_pos": np.zeros((10, 29)), "body_pos_w": np.ones((10, 1, 3)),
      "body_quat_w": np.tile([1.0, 0, 0, 0], (10, 1, 1)), "body_names": np.array(["torso"])},
     "joint_pos"),  # no pelvis named: body 0, loads (checked below)
])
def test_malformed_beyondmimic_files_name_the_key_and_shapes(tmp_path, arrays, error):
    """Each of these ended in a raw ValueError / IndexError / KeyError (or loaded garbage)."""
    arrays = {"fps": np.array([50.0]), **arrays}
    path = tmp_path / "bad.npz"
    np.savez(path, **{k: v for k, v in arrays.items() if v is not None})
    if error == "joint_pos":
        assert import_motion(path).n_frames == 10
        return
    with pytest.raises(MotionImportError, match=error):
        import_motion(path)


def test_an_object_array_in_an_npz_is_refused_without_unpickling(tmp_path):
    marker = tmp_path / "ran"
    path = tmp_path / "obj.npz"
    np.savez(path, fps=np.array([50]), joint_pos=np.array([_Boom(marker)], dtype=object))
    with pytest.raises(MotionImportError, match=r"joint_pos: Object arrays cannot be loaded.*"
                                                r"refused"):
        import_motion(path)
    assert not marker.exists()


# ------------------------------------------------------------------ pickles


class _Boom:
    """Unpickling this runs a shell command (the classic pickle attack)."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        import os

        return os.system, (f"touch {self.marker}",)


class _Eval:
    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        return eval, (f"open({str(self.marker)!r}, 'w').close()",)


class _Gadget:
    """A numpy helper that execs a string: allowed-looking module, still refused."""

    def __init__(self, marker) -> None:
        self.marker = marker

    def __reduce__(self):
        from numpy.testing._private.utils import runstring

        return runstring, (f"open({str(self.marker)!r}, 'w').close()", {})


def _gmr(f: np.ndarray, **extra) -> dict:
    return {"fps": 30, "root_pos": f[:, :3], "root_rot": math3d.wxyz_to_xyzw(f[:, 3:7]),
            "dof_pos": f[:, 7:], **extra}


@pytest.mark.parametrize("cls", [_Boom, _Eval, _Gadget])
@pytest.mark.parametrize("where", ["top", "value", "object_array"])
def test_a_pickle_that_would_run_code_is_refused_without_running(tmp_path, cls, where):
    marker = tmp_path / "ran"
    evil = cls(marker)
    payload = {"top": evil, "value": _gmr(_motion_30fps(), local_body_pos=evil),
               "object_array": _gmr(_motion_30fps(), extra=np.array([1, evil], dtype=object))
               }[where]
    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps(payload))
    with pytest.raises(MotionImportError, match=r"evil.pkl: refused to load global "
                                                r"(posix|os|builtins|numpy\.testing\S*)\."
                                                r"(system|eval|runstring)"):
        import_motion(path)
    assert not marker.exists()
    # the plain pickle module would have run it: the test's attack is real
    if where == "top":
        pickle.loads(path.read_bytes())
        assert marker.exists()


@pytest.mark.parametrize("protocol", [2, 4, 5])
def test_gmr_pickles_of_every_protocol_and_numpy_1_names_load(tmp_path, protocol):
    f = _motion_30fps()
    data = pickle.dumps(_gmr(f, fps=np.float64(30.0), link_body_list=["pelvis"],
                             local_body_pos=None), protocol=protocol)
    path = tmp_path / "m.pkl"
    blobs = [data]
    if protocol == 2:  # text GLOBAL opcodes: rename as numpy 1.x wrote them
        blobs.append(data.replace(b"numpy._core", b"numpy.core"))
        assert b"numpy.core.multiarray\n" in blobs[1]
    for blob in blobs:
        path.write_bytes(blob)
        m = import_motion(path, anchor=False)
        np.testing.assert_allclose(m.frames, resample(f, 30.0), atol=1e-6)


def test_reference_accepts_every_importer_format(tmp_path):
    """``rbfm-sdk run --reference`` reads what the importers read (and the corpus npz)."""
    from rbfm_sdk.errors import ConfigError
    from rbfm_sdk.runtime.reference import load_reference

    f = _motion_30fps()
    f50 = resample(f, 30.0)
    csv = f.copy()
    csv[:, 3:7] = math3d.wxyz_to_xyzw(f[:, 3:7])
    np.savetxt(tmp_path / "a.csv", csv, delimiter=",")
    (tmp_path / "b.pkl").write_bytes(pickle.dumps(_gmr(f)))
    np.savez(tmp_path / "c.npz", fps=np.array([30]), joint_pos=f)
    np.savez(tmp_path / "d.npz", frames=f50.astype(np.float32))
    for name in ("a.csv", "b.pkl", "c.npz", "d.npz"):
        np.testing.assert_allclose(load_reference(tmp_path / name), f50, atol=1e-6)
    (tmp_path / "e.pkl").write_bytes(pickle.dumps(_Boom(tmp_path / "ran")))
    with pytest.raises(ConfigError, match="--reference e.pkl: refused to load global"):
        load_reference(tmp_path / "e.pkl")
    with pytest.raises(ConfigError, match="unknown format None"):
        load_reference(tmp_path / "x.bvh")
    assert not (tmp_path / "ran").exists()


# ------------------------------------------------------------------ fuzz


_DTYPES = [np.float64, np.float32, np.float16, np.int16, np.uint8, np.bool_, np.complex64,
           "U4", "S3", "datetime64[s]", object]


def _random_array(rng: np.random.Generator, t: int) -> object:
    shape = [t, int(rng.choice([0, 1, 3, 4, 7, 29, 30, 36]))]
    if rng.random() < 0.3:
        shape = shape[:int(rng.integers(0, 3))] or []
    if rng.random() < 0.2:
        shape.append(int(rng.choice([1, 3, 4])))
    dtype = _DTYPES[int(rng.integers(len(_DTYPES)))] if rng.random() < 0.3 else np.float64
    values = rng.normal(size=shape) * float(rng.choice([1e-9, 1.0, 10.0, 1e6, 1e300]))
    if rng.random() < 0.1 and values.size:
        values.flat[int(rng.integers(values.size))] = rng.choice([np.nan, np.inf])
    if dtype is object:
        return np.array([values, "x", None], dtype=object)
    with np.errstate(all="ignore"):
        return values.astype(dtype) if np.dtype(dtype).kind in "fiucb" else \
            np.full(shape, "1", dtype=dtype) if np.dtype(dtype).kind in "US" else \
            np.zeros(shape, dtype=dtype)


def _check_outcome(path, marker) -> str:
    try:
        m = import_motion(path)
    except MotionImportError:
        return "refused"
    finally:
        assert not marker.exists(), f"{path.name} ran code"
    assert m.frames.ndim == 2 and m.frames.shape[1] == 36 and np.all(np.isfinite(m.frames))
    return "loaded"


def _pick(rng: np.random.Generator, options: list) -> object:
    return options[int(rng.integers(len(options)))]


def test_fuzz_malformed_npz_and_pickle_files(tmp_path):
    rng = np.random.default_rng(2024)
    marker = tmp_path / "ran"
    good = resample(_motion_30fps(), 30.0)
    outcomes = {"refused": 0, "loaded": 0}
    for i in range(160):
        t = int(_pick(rng, [0, 1, 2, 31]))
        npz = {
            "fps": _pick(rng, [np.array([50.0]), np.array([30]), np.array([]), np.array(-1.0),
                               np.array([np.nan]), np.array([1e9]), np.array(["50"])]),
            "joint_pos": (good[:t] if rng.random() < 0.4 else good[:t, 7:] if rng.random() < 0.5
                          else _random_array(rng, t)),
            "joint_names": _pick(rng, [np.array(_robot_joint_names()), np.array(["x"] * 29),
                                       np.arange(29)]),
            "body_pos_w": (np.repeat(good[:t, None, :3], 2, axis=1) if rng.random() < 0.5
                           else _random_array(rng, t)),
            "body_quat_w": (np.repeat(good[:t, None, 3:7], 2, axis=1) if rng.random() < 0.5
                            else _random_array(rng, t)),
            "body_names": _pick(rng, [np.array(["pelvis", "torso"]), np.array(["a"]),
                                      np.zeros(2)]),
        }
        keys = [k for k in npz if rng.random() < 0.9]
        path = tmp_path / f"f{i}.npz"
        with path.open("wb") as fh:
            np.savez(fh, **{k: npz[k] for k in keys})
        outcomes[_check_outcome(path, marker)] += 1
        gmr = {"fps": _pick(rng, [30, 0, -5, "30", None, [30], np.float32(30), 10**400]),
               "root_pos": good[:t, :3] if rng.random() < 0.6 else _random_array(rng, t),
               "root_rot": (good[:t, 3:7] if rng.random() < 0.6 else _random_array(rng, t)),
               "dof_pos": good[:t, 7:] if rng.random() < 0.6 else _random_array(rng, t),
               "extra": _pick(rng, [None, [1, 2], {"a": (1, 2)}, _Boom(marker), _Eval(marker)],
                                   ) if rng.random() < 0.5 else None}
        if rng.random() < 0.4:
            gmr["root_pos"] = _pick(rng, [[[1, 2, 3]], [[1, 2], [3]], "pos", {"x": 1}])
        payload = {k: v for k, v in gmr.items() if rng.random() < 0.85}
        if rng.random() < 0.1:
            payload = _pick(rng, [[payload], "x", 7])
        blob = pickle.dumps(payload, protocol=int(_pick(rng, [2, 4, 5])))
        if rng.random() < 0.2:  # truncated or bit-flipped
            cut = bytearray(blob[:int(rng.integers(1, len(blob)))])
            if cut:
                cut[int(rng.integers(len(cut)))] ^= 0xFF
            blob = bytes(cut)
        path = tmp_path / f"g{i}.pkl"
        path.write_bytes(blob)
        outcomes[_check_outcome(path, marker)] += 1
    # most are refused (malformed, or implausible: random values fail the joint ranges and
    # speeds); the well-formed ones load
    assert outcomes["refused"] > 100 and outcomes["loaded"] >= 3, outcomes


# ------------------------------------------------------------------ plausibility, per importer


def test_each_importer_refuses_a_wrong_quaternion_order_and_reads_a_stated_one(tmp_path):
    """Every layout: a file in the other order than its format's is refused by name, and
    read right when the order is stated (more cases: tests/test_motion_plausibility.py)."""
    f = _motion_30fps()
    f[:, 3:7] = math3d.from_yaw(np.arange(len(f)) / 30.0 + 1.2)  # 69° off +x: the order shows
    f50 = resample(f, 30.0)
    xyzw = math3d.wxyz_to_xyzw(f[:, 3:7])
    csv = f.copy()
    csv[:, 3:7] = f[:, 3:7]  # wxyz, where the LAFAN1 convention is xyzw
    np.savetxt(tmp_path / "a.csv", csv, delimiter=",")
    (tmp_path / "b.pkl").write_bytes(pickle.dumps({**_gmr(f), "root_rot": f[:, 3:7]}))
    np.savez(tmp_path / "c.npz", fps=np.array([30]), joint_pos=sdk_to_isaac(f[:, 7:]),
             body_pos_w=f[:, None, :3], body_quat_w=xyzw[:, None])  # xyzw, convention wxyz
    for name, right in (("a.csv", "wxyz"), ("b.pkl", "wxyz"), ("c.npz", "xyzw")):
        with pytest.raises(MotionImportError, match=rf"{name}: read as \w+ \(the .* "
                                                    rf"convention\) the pelvis is tilted .* "
                                                    rf"look {right}"):
            import_motion(tmp_path / name)
        m = import_motion(tmp_path / name, anchor=False, quat_order=right)
        np.testing.assert_allclose(m.frames, f50, atol=1e-6)


def test_each_importer_reads_a_stated_fps(tmp_path):
    f = _motion_30fps(61)  # 2 s at 30 fps, or 1 s at 60
    f[:, 7:] *= 0.5  # the joints' ramp kept inside their ranges over 2 s
    raw = f.copy()
    raw[:, 3:7] = math3d.wxyz_to_xyzw(f[:, 3:7])
    np.savetxt(tmp_path / "a.csv", raw, delimiter=",")
    (tmp_path / "b.pkl").write_bytes(pickle.dumps(_gmr(f)))
    np.savez(tmp_path / "c.npz", fps=np.array([30]), joint_pos=f)
    for name in ("a.csv", "b.pkl", "c.npz"):
        assert import_motion(tmp_path / name).n_frames == 101
        m = import_motion(tmp_path / name, anchor=False, fps=60.0)
        np.testing.assert_allclose(m.frames, resample(f, 60.0), atol=1e-6)
        assert m.n_frames == 51
