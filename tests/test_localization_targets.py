"""Scripted moving targets from spec strings, and the reaching success metric."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.errors import ConfigError
from rbfm_sdk.localization.protocol import PoseSample, encode_sample
from rbfm_sdk.localization.targets import (
    Circle,
    FigureEight,
    RandomWalk,
    ReachCriteria,
    TargetSpecError,
    evaluate_reaching,
    parse_target_spec,
)

T = np.linspace(0.0, 40.0, 2001)


def _path(target) -> np.ndarray:
    return np.array([target.position_at(t) for t in T])


def test_circle_spec():
    c = parse_target_spec("circle:radius=1.5,period=20,cx=0.5,z=1.0")
    assert isinstance(c, Circle) and (c.radius, c.period, c.cx, c.z) == (1.5, 20.0, 0.5, 1.0)
    p = _path(c)
    np.testing.assert_allclose(np.linalg.norm(p[:, :2] - [0.5, 0.0], axis=1), 1.5)
    np.testing.assert_allclose(p[:, 2], 1.0)
    np.testing.assert_allclose(c.position_at(0.0), c.position_at(20.0), atol=1e-12)
    speed = np.linalg.norm(np.diff(p, axis=0), axis=1) / np.diff(T)
    np.testing.assert_allclose(speed, 2 * np.pi * 1.5 / 20, rtol=1e-3)


def test_figure_eight_closes_and_crosses_itself():
    f = parse_target_spec("figure-eight:size=0.8,period=10")
    assert isinstance(f, FigureEight)
    np.testing.assert_allclose(f.position_at(0.0), f.position_at(10.0), atol=1e-12)
    np.testing.assert_allclose(f.position_at(0.0), f.position_at(5.0), atol=1e-12)  # the crossing
    p = _path(f)
    assert np.ptp(p[:, 1]) == pytest.approx(1.6, abs=1e-3)


def test_random_walk_is_seeded_bounded_and_continuous():
    a = parse_target_spec("random_walk:speed=0.4,seed=3,radius=0.5")
    b = parse_target_spec("random_walk:speed=0.4,seed=3,radius=0.5")
    c = parse_target_spec("random_walk:speed=0.4,seed=4,radius=0.5")
    assert isinstance(a, RandomWalk)
    pa, pb, pc = _path(a), _path(b), _path(c)
    np.testing.assert_array_equal(pa, pb)
    assert not np.allclose(pa, pc)
    assert np.linalg.norm(pa[:, :2] - [a.cx, a.cy], axis=1).max() < 1.0  # steered back
    step = np.linalg.norm(np.diff(pa, axis=0), axis=1).max()
    assert step <= 0.4 * (T[1] - T[0]) + 1e-9


def test_recorded_path_from_csv_and_from_stream_lines(tmp_path):
    csv = tmp_path / "hand.csv"
    csv.write_text("# a handheld path\nt_s,x_m,y_m,z_m\n0.0,1,0,1\n1.0,1,1,1\n2.0,0,1,1\n")
    r = parse_target_spec(f"recorded:path={csv},dz=0.1")
    np.testing.assert_allclose(r.position_at(0.5), [1.0, 0.5, 1.1])
    np.testing.assert_allclose(r.position_at(9.0), [0.0, 1.0, 1.1])  # holds the end
    looped = parse_target_spec(f"recorded:path={csv},loop=1,speed=2")
    np.testing.assert_allclose(looped.position_at(2.5), looped.position_at(0.5))
    lines = tmp_path / "stream.txt"
    with lines.open("wb") as fh:
        for k in range(5):
            for tracker, valid in (("hand", k != 2), ("pelvis", True)):
                fh.write(encode_sample(PoseSample(
                    t_ns=10_000_000 * k + 5_000_000_000, seq=k, tracker=tracker, valid=valid,
                    pos_m=(0.1 * k, 0.0, 1.0), quat_wxyz=(1.0, 0.0, 0.0, 0.0))))
    s = parse_target_spec(f"recorded:path={lines}")
    np.testing.assert_allclose(s.position_at(0.02), [0.2, 0.0, 1.0])  # k = 2 interpolated


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("circel:radius=1", "unknown target kind 'circel'; valid: circle, figure8"),
        ("circle:radious=1", "unknown parameter 'radious'; valid: radius \\(default 1.0\\)"),
        ("circle:radius=-1", "radius=-1.0 must be > 0"),
        ("circle:radius=abc", "radius='abc' is not a valid float; parameters: radius"),
        ("circle:radius", "radius needs a value"),
        ("random_walk:seed=1.5", "seed='1.5' is not a valid int"),
        ("recorded:loop=1", "path='' must be a file path"),
        ("recorded:path=/nonexistent/x.csv", "cannot read"),
    ],
)
def test_spec_errors_name_the_parameter(spec, message):
    with pytest.raises(TargetSpecError, match=message):
        parse_target_spec(spec)
    assert issubclass(TargetSpecError, ConfigError)


def test_bad_recorded_file_names_the_line(tmp_path):
    bad = tmp_path / "bad.csv"
    bad.write_text("0,1,2,3\n1,1,2\n")
    with pytest.raises(TargetSpecError, match="bad.csv:2"):
        parse_target_spec(f"recorded:path={bad}")


def test_reach_metric():
    t = np.arange(0.0, 10.0, 0.02)
    target = np.zeros((len(t), 3))
    ee = np.zeros((len(t), 3))
    ee[:, 0] = np.maximum(1.0 - 0.5 * t, 0.0)  # reaches 0.1 m at t = 1.8 s
    ee[(t > 5.0) & (t < 5.5), 0] = 0.5  # leaves the radius for 0.5 s
    res = evaluate_reaching(t, ee, target, ReachCriteria(radius_m=0.1, within_s=2.0))
    assert res.success and res.first_reach_s == pytest.approx(1.8, abs=0.021)
    assert res.longest_gap_s == pytest.approx(0.5, abs=0.03)
    assert 0.9 < res.fraction_within < 1.0
    assert not evaluate_reaching(t, ee, target, ReachCriteria(radius_m=0.1, within_s=1.0)).success
    assert not evaluate_reaching(
        t, ee, target, ReachCriteria(radius_m=0.1, within_s=2.0, max_gap_s=0.2)).success
    never = evaluate_reaching(t, ee + 1.0, target)
    assert not never.success and never.first_reach_s is None and never.fraction_within == 0.0
    with pytest.raises(ValueError, match="expected"):
        evaluate_reaching(t[:-1], ee, target)
