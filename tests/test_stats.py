"""Interval functions against known values, and the evaluation summary's intervals."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from rmp_gym.evaluation import summarize
from rmp_gym.stats import (
    bootstrap_mean_interval,
    headroom_share,
    iqm,
    iqm_interval,
    wilson_interval,
)


@pytest.mark.parametrize(
    ("k", "n", "low", "high"),
    [
        # independent values: the Wilson score formula evaluated by hand (z = 1.959964)
        (50, 50, 0.92865, 1.0),  # all successes: the lower end is n / (n + z²)
        (0, 50, 0.0, 0.07135),  # no collision: the upper end is z² / (n + z²)
        (7, 20, 0.18119, 0.56715),  # p = 0.35: centre 0.374, half-width 0.193
        (1, 1, 0.20654, 1.0),
    ],
)
def test_wilson_interval_known_values(k, n, low, high):
    lo, hi = wilson_interval(k, n)
    assert lo == pytest.approx(low, abs=1e-5) and hi == pytest.approx(high, abs=1e-5)
    assert hi > lo  # never of zero width


def test_wilson_interval_covers_at_its_level():
    rng = np.random.default_rng(0)
    n, p = 40, 0.3
    hits = [
        lo <= p <= hi for lo, hi in (wilson_interval(rng.binomial(n, p), n) for _ in range(2000))
    ]
    assert 0.93 <= np.mean(hits) <= 0.97


def test_wilson_interval_rejects_bad_counts():
    with pytest.raises(ValueError, match="successes"):
        wilson_interval(3, 2)


def test_bootstrap_interval_of_the_mean():
    x = np.random.default_rng(1).normal(5.0, 2.0, 200)
    lo, hi = bootstrap_mean_interval(x)
    t_lo, t_hi = stats.t.interval(0.95, len(x) - 1, loc=x.mean(), scale=stats.sem(x))
    assert lo == pytest.approx(t_lo, abs=0.05) and hi == pytest.approx(t_hi, abs=0.05)
    assert bootstrap_mean_interval([3.0, 3.0]) == (3.0, 3.0)
    assert bootstrap_mean_interval([np.nan]) is None


def test_iqm_and_its_stratified_interval():
    assert iqm([0, 1, 2, 3, 4, 5, 6, 100]) == pytest.approx(np.mean([2, 3, 4, 5]))
    scores = [np.array([0.8, 0.9, 0.85, 0.95, 0.7]), np.array([0.2, 0.3, 0.25, 0.1, 0.4])]
    value, (lo, hi) = iqm_interval(scores)
    assert value == pytest.approx(iqm(np.concatenate(scores)))
    assert lo < value < hi
    # strata are resampled separately: a constant stratum contributes no spread
    _, (lo1, hi1) = iqm_interval([np.full(5, 0.5), np.full(5, 0.5)])
    assert lo1 == hi1 == 0.5


def test_summary_rates_and_means_carry_intervals():
    n = 50
    m = {
        "success": np.ones(n),
        "collision": np.zeros(n),
        "cost": np.zeros(n),
        "return": np.linspace(0, 1, n),
        "time_to_goal": np.linspace(5, 6, n),
        "min_clearance": np.full(n, 0.3),
        "projection_rate": np.full(n, 0.5),
        "lyapunov_violations": np.zeros(n),
        "rate_violations": np.zeros(n),
        "infeasible_steps": np.zeros(n),
        "steps": np.full(n, 10.0),
    }
    row = summarize(m)
    assert row["success_rate"] == 1.0 and row["success_rate_ci"][0] == pytest.approx(
        0.92865, abs=1e-5
    )
    assert row["collision_rate"] == 0.0 and row["collision_rate_ci"][1] == pytest.approx(
        0.07135, abs=1e-5
    )
    lo, hi = row["mean_time_to_goal_ci"]
    assert lo < row["mean_time_to_goal"] < hi


def test_headroom_share_counts_and_covers():
    # 20 episodes: base solves 10, the ceiling those and 8 more, the agent wins 5 of the 8
    # and loses 1 of the base's: net 4 of a headroom of 8
    base = np.r_[np.ones(10), np.zeros(10)].astype(bool)
    ceiling = np.r_[np.ones(18), np.zeros(2)].astype(bool)
    agent = base.copy()
    agent[[10, 11, 12, 13, 14]] = True
    agent[0] = False
    r = headroom_share(agent, base, ceiling)
    assert (r["won"], r["lost"], r["net"], r["headroom"], r["above_ceiling"]) == (5, 1, 4, 8, 0)
    assert r["share"] == 0.5
    lo, hi = r["share_ci"]
    assert lo < 0.5 < hi and hi <= 1.0
    agent[19] = True  # a success the ceiling does not have
    assert headroom_share(agent, base, ceiling)["above_ceiling"] == 1


def test_headroom_share_refuses_a_ceiling_below_the_base():
    base, ceiling = np.array([1, 1, 0], bool), np.array([1, 0, 1], bool)
    with pytest.raises(ValueError, match="misses 1 of the base"):
        headroom_share(base, base, ceiling)
    r = headroom_share(base, base, base)  # no headroom: no share
    assert r["share"] is None and r["headroom"] == 0
