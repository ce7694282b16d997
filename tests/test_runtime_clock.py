"""Clocks: absolute deadlines without drift, overruns skipped (never caught up), lockstep."""

from __future__ import annotations

import numpy as np
import pytest

from rbfm_sdk.hal import create_backend
from rbfm_sdk.runtime.clock import StepClock, WallClock


class FakeTime:
    """A monotonic clock that only moves when slept on (or by a tiny step per reading, so
    the clock's final spin terminates)."""

    def __init__(self, t0: float = 100.0, step_s: float = 1e-5) -> None:
        self.t = t0
        self.step_s = step_s
        self.sleeps: list[float] = []

    def monotonic(self) -> float:
        self.t += self.step_s
        return self.t

    def sleep(self, d: float) -> None:
        self.sleeps.append(d)
        self.t += d

    def work(self, d: float) -> None:
        self.t += d


def make_clock(ft: FakeTime, **kw) -> WallClock:
    return WallClock(0.02, monotonic=ft.monotonic, sleep=ft.sleep, **kw)


def test_deadlines_are_absolute_and_do_not_drift():
    ft = FakeTime()
    clock = make_clock(ft)
    clock.start()
    rng = np.random.default_rng(0)
    starts = []
    for _ in range(2000):
        k = clock.wait()
        starts.append((k, ft.t))
        ft.work(rng.uniform(0.0, 0.018))  # always inside the period
    ks = np.array([k for k, _ in starts])
    ts = np.array([t for _, t in starts])
    assert np.array_equal(ks, np.arange(2000))
    err = ts - (clock.t0_s + ks * 0.02)
    assert err.min() >= 0.0
    assert err.max() < 1e-4  # bounded by the fake clock's reading step, not growing with k
    assert abs(err[-100:].mean() - err[:100].mean()) < 1e-5
    assert clock.misses == 0 and clock.skipped_ticks == 0
    assert all(s > 0.02 - 0.0015 - 0.018 - 1e-3 for s in ft.sleeps if s > 0)


def test_an_overrun_skips_to_the_next_future_deadline_and_counts():
    ft = FakeTime()
    clock = make_clock(ft)
    clock.start()
    seen = []
    for i in range(6):
        seen.append(clock.wait())
        if i == 2:
            ft.work(0.05)  # tick 2's work eats deadlines 3 and 4
    assert seen == [0, 1, 2, 5, 6, 7]
    assert clock.misses == 1
    assert clock.skipped_ticks == 2
    assert clock.lateness_s < 1e-4  # tick 5 started on its own deadline, not late


def test_wall_clock_paces_a_simulated_backend_by_elapsed_time():
    ft = FakeTime()
    advanced = []
    clock = make_clock(ft, on_tick=advanced.append)
    clock.start()
    clock.wait()
    clock.wait()
    ft.work(0.045)
    clock.wait()
    assert advanced == pytest.approx([0.02, 0.06])  # deadlines 2 and 3 were skipped
    assert clock.tick == 4


def test_bad_periods_are_refused():
    with pytest.raises(ValueError, match="dt_s"):
        WallClock(0.0)
    with pytest.raises(ValueError, match="spin_s"):
        WallClock(0.02, spin_s=0.03)


def test_step_clock_advances_the_backend_one_period_per_tick(robot):
    with create_backend("mock", robot) as mock:
        clock = StepClock(mock, 0.02)
        clock.start()
        ticks = [clock.wait() for _ in range(5)]
        assert ticks == [0, 1, 2, 3, 4]
        assert mock.clock_s() == pytest.approx(0.08)
        assert clock.now_s() == pytest.approx(0.08)
        assert clock.misses == 0 and clock.lateness_s == 0.0
