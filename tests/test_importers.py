"""Importers for LAFAN1 CSV, GMR pickles and BeyondMimic npz, on files the tests write."""

from __future__ import annotations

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
