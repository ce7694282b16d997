"""The bench's confidence intervals against values computed by hand / published tables."""

from __future__ import annotations

import pytest

from rbfm_sdk.bench.stats import t_interval, wilson


def test_wilson_matches_known_values():
    # 8 of 10 at 95 %: 0.4902 - 0.9433 (Newcombe 1998, method 3)
    lo, hi = wilson(8, 10)
    assert lo == pytest.approx(0.4902, abs=1e-4) and hi == pytest.approx(0.9433, abs=1e-4)
    # the edges stay inside [0, 1] and are not empty
    lo, hi = wilson(0, 8)
    assert lo == 0.0 and hi == pytest.approx(0.3244, abs=1e-4)
    lo, hi = wilson(8, 8)
    assert hi == 1.0 and lo == pytest.approx(0.6756, abs=1e-4)
    assert wilson(0, 0) is None
    with pytest.raises(ValueError, match="successes <= n"):
        wilson(3, 2)


def test_t_interval_matches_a_hand_computation():
    # mean 3, sd sqrt(2.5), n 5: t(0.975, 4) = 2.7764 -> 3 +- 1.9633
    lo, hi = t_interval([1.0, 2.0, 3.0, 4.0, 5.0])
    assert lo == pytest.approx(3 - 1.9633, abs=1e-4) and hi == pytest.approx(3 + 1.9633, abs=1e-4)
    # 90 % is narrower: t(0.95, 4) = 2.1318
    lo90, hi90 = t_interval([1.0, 2.0, 3.0, 4.0, 5.0], 0.90)
    assert hi90 - lo90 == pytest.approx(2 * 2.1318 * (2.5 ** 0.5) / 5 ** 0.5, abs=1e-4)
    assert t_interval([2.0, 2.0, 2.0]) == (2.0, 2.0)
    assert t_interval([1.0]) is None
    # skewed values: the symmetric interval reaches below 0, clipped to the metric's range
    lo, hi = t_interval([10.0, 12.0, 11.0, 300.0])
    assert lo < 0.0 < hi
    assert t_interval([10.0, 12.0, 11.0, 300.0], low=0.0) == (0.0, hi)
    assert t_interval([0.2, 1.0, 1.0], low=0.0, high=1.0)[1] == 1.0
    with pytest.raises(ValueError, match="confidence"):
        t_interval([1.0, 2.0], 1.5)
