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


def test_wilson_holds_its_rate_for_every_count():
    """0 of 125 once gave a lower end of 1.7e-18 (float rounding): a negative error bar,
    and ``rbfm-sdk bench``'s plot raised after a 1,000-episode run."""
    for n in range(1, 301):
        for k in range(n + 1):
            lo, hi = wilson(k, n)
            assert 0.0 <= lo <= k / n <= hi <= 1.0, (k, n, lo, hi)
    assert wilson(0, 125)[0] == 0.0 and wilson(125, 125)[1] == 1.0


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


def test_the_survival_interval_ends_at_the_episodes_horizon():
    """Survival seconds cannot exceed the episodes' length (or the 32 s cap): its mean's
    interval is clipped there, not at 32 s (it read 9.9 [9.6, 10.1] s for 10 s episodes)."""
    from rbfm_sdk.bench.suite import aggregate

    rows = [{"success": True, "fell": False, "reached": None, "survival": s / 10.0,
             "survival_s": s, "horizon_s": 10.0} for s in (10.0,) * 124 + (0.5,)]
    a = aggregate(rows)
    assert a["survival_s"] < 10.0 and a["survival_s_ci"][1] == 10.0
    old = [{k: v for k, v in r.items() if k != "horizon_s"} for r in rows]
    assert aggregate(old)["survival_s_ci"][1] > 10.0  # old records: the 32 s cap
