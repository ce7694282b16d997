"""The one fall rule (:mod:`rbfm_sdk.falls`): its boundaries, its monotonicity over seeded
random states, and the thresholds its four callers give it (the supervisor's and the
tracker evaluation's from the firmware config, the paper's 0.3 m; data generation's
earlier stop)."""

from __future__ import annotations

import math

import numpy as np

from rbfm_sdk.falls import FALLING_HEIGHT_M, is_fallen


def test_at_the_height_is_fallen_above_it_is_not():
    assert is_fallen(0.3, 0.3)
    assert not is_fallen(math.nextafter(0.3, 1.0), 0.3)
    assert is_fallen(-0.1, 0.3)  # through the floor (an emulator blow-up)
    assert not is_fallen(math.inf, 0.3)  # no pelvis height known: the tilt alone decides


def test_the_tilt_bound_counts_only_where_it_is_given():
    assert not is_fallen(0.78, 0.3, tilt_rad=3.0)  # no bound: the height alone
    assert not is_fallen(0.78, 0.3, tilt_rad=1.0, tilt_max_rad=1.0)  # at the bound: upright
    assert is_fallen(0.78, 0.3, tilt_rad=math.nextafter(1.0, 2.0), tilt_max_rad=1.0)
    assert is_fallen(math.inf, 0.3, tilt_rad=1.5, tilt_max_rad=1.0)


def test_lower_or_more_tilted_than_a_fallen_state_is_fallen():
    rng = np.random.default_rng(0)
    for _ in range(500):
        z, h = rng.uniform(-0.2, 1.0, size=2)
        tilt, bound = rng.uniform(0.0, math.pi, size=2)
        if is_fallen(z, h, tilt_rad=tilt, tilt_max_rad=bound):
            dz, dt = rng.uniform(0.0, 0.5, size=2)
            assert is_fallen(z - dz, h, tilt_rad=tilt + dt, tilt_max_rad=bound)
        assert is_fallen(z, h) == (z <= h)


def test_the_callers_thresholds(robot):
    from rbfm_sdk.training.expert_corpus import ExpertCorpusConfig
    from rbfm_sdk.training.tracker_bc import EARLY_STOP_HEIGHT_M

    assert robot.safety.fall_height_m == 0.3  # the paper's appendix, "Metrics"
    assert ExpertCorpusConfig().fall_height_m == EARLY_STOP_HEIGHT_M == FALLING_HEIGHT_M
    # data generation stops on the way down: above the paper's fall, below a deep squat
    assert robot.safety.fall_height_m < FALLING_HEIGHT_M < robot.initial_root_pos_m[2] - 0.2
