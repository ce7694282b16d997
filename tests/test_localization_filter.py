"""PoseFilter: noise reduction, prediction to the tick, gating, dropouts, orientation."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk import math3d
from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.filter import (
    FilterConfig,
    PoseFilter,
    ReseedConfig,
    TrackerFilter,
    UpdateResult,
)
from rbfm_sdk.localization.so3 import quat_angle, quat_exp, quat_log

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])
SEEDS = range(4)


def _motion(seed: int):
    """A random smooth trajectory: 1 m/s in a random direction + a slow sinusoid, constant
    spin."""
    rng = np.random.default_rng(seed)
    v, a, w = rng.normal(0, 1, 3), rng.normal(0, 0.1, 3), rng.normal(0, 0.5, 3)
    v /= np.linalg.norm(v)
    q0 = math3d.normalize(rng.normal(size=4))

    def pose(t: float) -> tuple[np.ndarray, np.ndarray]:
        return v * t + a * np.sin(t), math3d.mul(quat_exp(w * t), q0)

    return pose, rng


def _run(seed: int, lead_s: float, n: int = 600):
    pose, rng = _motion(seed)
    f = TrackerFilter(FilterConfig(pos_noise_m=0.003, rot_noise_rad=0.005))
    raw_p, filt_p, raw_r, filt_r = [], [], [], []
    for k in range(n):
        t = 0.01 * k
        p, q = pose(t)
        pm = p + rng.normal(0, 0.003, 3)
        qm = math3d.mul(quat_exp(rng.normal(0, 0.005, 3)), q)
        f.update(t, pm, qm)
        if k > 100:
            est = f.estimate(t + lead_s)
            p1, q1 = pose(t + lead_s)
            raw_p.append(np.linalg.norm(pm - p1))
            filt_p.append(np.linalg.norm(est.pos_m - p1))
            raw_r.append(quat_angle(qm, q1))
            filt_r.append(quat_angle(est.quat_wxyz, q1))
    rms = lambda e: float(np.sqrt(np.mean(np.square(e))))  # noqa: E731
    return rms(raw_p), rms(filt_p), rms(raw_r), rms(filt_r), f


@pytest.mark.parametrize("seed", SEEDS)
def test_filter_beats_the_raw_samples(seed):
    raw_p, filt_p, raw_r, filt_r, f = _run(seed, lead_s=0.0)
    assert filt_p < 0.8 * raw_p
    assert filt_r < 0.8 * raw_r
    assert f.stats().gated <= 2  # χ² at 0.999: good samples are almost never gated


@pytest.mark.parametrize("seed", SEEDS)
def test_prediction_to_a_later_tick_compensates_latency(seed):
    """Holding the newest sample 20 ms late costs ~v·20 ms (20 mm); predicting does not."""
    raw_p, filt_p, *_ = _run(seed, lead_s=0.02)
    assert filt_p < 0.5 * raw_p


def test_orientation_handles_the_quaternion_double_cover():
    f = TrackerFilter()
    w = np.array([0.0, 0.0, 2.0])  # fast spin: crosses ±π several times
    for k in range(300):
        q = quat_exp(w * 0.01 * k)
        f.update(0.01 * k, np.zeros(3), -q if k % 2 else q)  # alternate signs
    est = f.estimate(2.99)
    assert quat_angle(est.quat_wxyz, quat_exp(w * 2.99)) < 0.01
    np.testing.assert_allclose(est.ang_vel_rad_s, w, atol=0.05)


def test_an_outlier_is_gated_without_touching_the_state():
    f = TrackerFilter()
    for k in range(50):
        f.update(0.01 * k, np.array([0.01 * k, 0.0, 0.0]), IDENTITY)
    before = f.estimate(0.5)
    assert f.update(0.5, np.array([0.8, 0.3, 0.0]), IDENTITY) is UpdateResult.GATED
    after = f.estimate(0.5)
    np.testing.assert_array_equal(before.pos_m, after.pos_m)
    # an orientation outlier alone is gated too: one joint gate
    assert f.update(0.51, np.array([0.51, 0.0, 0.0]), quat_exp(np.array([0.5, 0, 0]))) \
        is UpdateResult.GATED
    assert f.stats().gated == 2


def test_a_real_jump_resets_after_a_consistent_run_of_rejections():
    cfg = FilterConfig(reset_after_rejections=3, recovery_blend_s=0.0)
    f = TrackerFilter(cfg)
    for k in range(50):
        f.update(0.01 * k, np.zeros(3), IDENTITY)
    jumped = np.array([1.0, 0.0, 0.0])
    # the tracker really moved (a re-localisation): samples that agree with each other for
    # min_span_s = 0.2 s; the filter holds its pose meanwhile, then re-seeds once
    results = [f.update(0.5 + 0.01 * k, jumped, IDENTITY) for k in range(21)]
    assert results == [UpdateResult.GATED] * 20 + [UpdateResult.RESET]
    np.testing.assert_allclose(f.estimate(0.70).pos_m, jumped)


@pytest.mark.parametrize("same_offset", [True, False])
def test_a_burst_of_outliers_never_reseeds_the_filter_onto_them(same_offset):
    """5 outliers in a row (the old re-seed count) 0.3 m off — all at one offset (a
    reflection) or in random directions (the emulator's outliers) — then good samples: the
    filter stays on the truth; 15 random ones (3x the old count) form no run either. (Past
    ~0.2 s without an accepted sample the grown covariance lets a 0.3 m sample through the
    gate: that is the stale-recovery path, not a re-seed.)"""
    f = TrackerFilter(FilterConfig(recovery_blend_s=0.0))
    for k in range(50):
        f.update(0.01 * k, np.zeros(3), IDENTITY)
    rng = np.random.default_rng(5)
    for k in range(5 if same_offset else 15):
        d = np.array([1.0, 0, 0]) if same_offset else rng.standard_normal(3)
        res = f.update(0.5 + 0.01 * k, 0.3 * d / np.linalg.norm(d), IDENTITY)
        assert res is UpdateResult.GATED, k
    t = 0.5 + 0.01 * (5 if same_offset else 15)
    assert f.update(t, np.zeros(3), IDENTITY) is UpdateResult.ACCEPTED
    assert np.linalg.norm(f.estimate(t).pos_m) < 0.01 and f.stats().resets == 0


def test_the_reseed_rule_is_configurable_and_checked():
    f = TrackerFilter(FilterConfig(reset_after_rejections=5, recovery_blend_s=0.0),
                      ReseedConfig(min_span_s=0.0))
    for k in range(50):
        f.update(0.01 * k, np.zeros(3), IDENTITY)
    jumped = np.array([0.0, 1.0, 0.0])
    results = [f.update(0.5 + 0.01 * k, jumped, IDENTITY) for k in range(5)]
    assert results[-1] is UpdateResult.RESET  # without the span: the old count of 5
    with pytest.raises(ConfigError, match="ReseedConfig.agree_m = -1"):
        ReseedConfig(agree_m=-1)


def test_dropout_grows_uncertainty_flags_stale_and_holds():
    cfg = FilterConfig(stale_after_s=0.1, max_extrapolation_s=0.1, recovery_blend_s=0.0)
    f = TrackerFilter(cfg)
    v = np.array([0.5, 0.0, 0.0])
    for k in range(100):
        f.update(0.01 * k, v * 0.01 * k, IDENTITY)
    t_last = 0.99
    ests = [f.estimate(t_last + dt) for dt in (0.02, 0.08, 0.15, 0.5, 1.0)]
    stds = [e.pos_std_m for e in ests]
    assert stds == sorted(stds) and stds[-1] > 5 * stds[0]
    assert [e.stale for e in ests] == [False, False, True, True, True]
    assert [e.held for e in ests] == [False, False, True, True, True]
    # extrapolated up to the horizon, then held there with zero velocity
    np.testing.assert_allclose(ests[1].pos_m, v * (t_last + 0.08), atol=2e-3)
    np.testing.assert_allclose(ests[3].pos_m, ests[4].pos_m)
    np.testing.assert_allclose(ests[4].pos_m, v * (t_last + 0.1), atol=2e-3)
    assert not ests[4].lin_vel_m_s.any()
    # samples come back: accepted despite the distance (the covariance grew), stale clears
    back = v * 2.0
    assert f.update(2.0, back, IDENTITY) is UpdateResult.ACCEPTED
    est = f.estimate(2.0)
    assert not est.stale and np.linalg.norm(est.pos_m - back) < 0.01


def test_recovery_blends_instead_of_jumping():
    blended, plain = TrackerFilter(FilterConfig(recovery_blend_s=0.3)), TrackerFilter(
        FilterConfig(recovery_blend_s=0.0))
    turned = quat_exp(np.array([0.0, 0.0, 0.4]))
    for f in (blended, plain):
        for k in range(50):
            f.update(0.01 * k, np.zeros(3), IDENTITY)
    held = blended.estimate(1.5)  # what a consumer saw just before the samples came back
    for f in (blended, plain):
        f.update(1.5, np.array([0.3, 0.0, 0.0]), turned)  # after a 1 s gap: moved and turned
    ticks = 1.5 + 0.02 * np.arange(20)
    path = [blended.estimate(t) for t in ticks]
    jump = [plain.estimate(t) for t in ticks]
    steps = np.linalg.norm(np.diff([held.pos_m] + [e.pos_m for e in path], axis=0), axis=1)
    assert np.linalg.norm(jump[0].pos_m - held.pos_m) > 0.25  # unblended: one big step
    assert steps.max() < 0.03  # blended: eased over 15 ticks
    np.testing.assert_allclose(path[0].pos_m, held.pos_m, atol=1e-9)
    assert quat_angle(path[0].quat_wxyz, held.quat_wxyz) < 1e-9
    for e, j in zip(path[15:], jump[15:], strict=True):  # after 0.3 s: the filter itself
        np.testing.assert_allclose(e.pos_m, j.pos_m, atol=1e-12)
        assert quat_angle(e.quat_wxyz, j.quat_wxyz) < 1e-9


def test_late_and_duplicate_samples_are_dropped():
    f = TrackerFilter()
    assert f.update(1.0, np.zeros(3), IDENTITY) is UpdateResult.INITIALISED
    assert f.update(1.01, np.zeros(3), IDENTITY) is UpdateResult.ACCEPTED
    assert f.update(1.01, np.ones(3), IDENTITY) is UpdateResult.LATE
    assert f.update(1.0, np.ones(3), IDENTITY) is UpdateResult.LATE
    assert f.stats().late == 2
    assert TrackerFilter().estimate(0.0) is None


def test_q_matches_filterpys_continuous_white_noise():
    from filterpy.common import Q_continuous_white_noise

    cfg = FilterConfig(accel_psd_m2_s3=0.7, ang_accel_psd_rad2_s3=3.0)
    for dt in (0.004, 0.01, 0.037):
        _, Q = TrackerFilter(cfg)._transition(dt)
        np.testing.assert_allclose(Q[:6, :6], Q_continuous_white_noise(2, dt, 0.7, 3, False))
        np.testing.assert_allclose(Q[6:, 6:], Q_continuous_white_noise(2, dt, 3.0, 3, False))
        assert not Q[:6, 6:].any()


def test_rotation_vector_maps_are_inverse():
    rng = np.random.default_rng(0)
    for _ in range(50):
        r = rng.normal(size=3)
        r *= min(1.0, 3.0 / np.linalg.norm(r))  # |angle| < π
        np.testing.assert_allclose(quat_log(quat_exp(r)), r, atol=1e-9)


def test_pose_filter_routes_by_tracker_and_names_unknown_ones():
    pf = PoseFilter({"pelvis": FilterConfig(), "hand": FilterConfig()})
    pf.update("hand", 0.0, np.ones(3), IDENTITY)
    assert pf.estimate("pelvis", 0.0) is None
    np.testing.assert_allclose(pf.estimate("hand", 0.0).pos_m, np.ones(3))
    with pytest.raises(ConfigError, match="'foot'; configured: hand, pelvis"):
        pf.estimate("foot", 0.0)


def test_config_validation_names_the_field():
    with pytest.raises(ConfigError, match="FilterConfig.gate_chi2"):
        FilterConfig(gate_chi2=0.0)
    with pytest.raises(ConfigError, match="stale_after_s"):
        FilterConfig(stale_after_s=float("nan"))
    FilterConfig(recovery_blend_s=0.0)  # 0 disables the blend
