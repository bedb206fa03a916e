"""Honest intervals for evaluation results.

- Rates (success, collision) over n episodes: the Wilson score interval, never of zero width
  (50 successes out of 50 give [0.929, 1]; 0 collisions out of 50 give [0, 0.071]).
- Means of per-episode quantities (return, time to goal): a bootstrap interval
  (``scipy.stats.bootstrap``, BCa, seeded).
- Across training seeds: the interquartile mean (IQM) with a stratified bootstrap interval
  (Agarwal et al. 2021, "Deep RL at the Edge of the Statistical Precipice"): runs are
  resampled with replacement within each stratum (environment), the IQM taken over all.
"""

from __future__ import annotations

import numpy as np
from scipy import stats as _stats

#: Confidence level of every interval.
CONFIDENCE = 0.95
#: Bootstrap resamples (enough for stable 95 % ends at the sample sizes here).
RESAMPLES = 2000


def wilson_interval(successes: int, n: int, confidence: float = CONFIDENCE) -> tuple[float, float]:
    """Wilson score interval of a binomial proportion ``successes / n`` (``n ≥ 1``)."""
    if n < 1 or not 0 <= successes <= n:
        raise ValueError(f"need 0 ≤ successes ≤ n and n ≥ 1, got {successes}/{n}")
    z = _stats.norm.ppf(0.5 + confidence / 2)
    p, z2 = successes / n, z * z
    centre = (p + z2 / (2 * n)) / (1 + z2 / n)
    half = z * np.sqrt(p * (1 - p) / n + z2 / (4 * n * n)) / (1 + z2 / n)
    low = 0.0 if successes == 0 else max(0.0, centre - half)
    high = 1.0 if successes == n else min(1.0, centre + half)
    return float(low), float(high)


def bootstrap_mean_interval(
    values, confidence: float = CONFIDENCE, seed: int = 0
) -> tuple[float, float] | None:
    """Bootstrap (BCa) interval of the mean of ``values`` (finite entries only); ``None`` for
    no values, the single value for one value or constant values."""
    x = np.asarray(values, dtype=float)
    x = x[np.isfinite(x)]
    if len(x) == 0:
        return None
    if len(x) == 1 or np.ptp(x) == 0.0:
        return float(x[0]), float(x[0])
    res = _stats.bootstrap(
        (x,),
        np.mean,
        confidence_level=confidence,
        n_resamples=RESAMPLES,
        method="BCa",
        rng=np.random.default_rng(seed),
    )
    return float(res.confidence_interval.low), float(res.confidence_interval.high)


def iqm(values) -> float:
    """Interquartile mean: the mean of the middle 50 % (``scipy.stats.trim_mean(x, 0.25)``)."""
    return float(_stats.trim_mean(np.asarray(values, dtype=float), 0.25))


def iqm_interval(
    strata: list, confidence: float = CONFIDENCE, seed: int = 0
) -> tuple[float, tuple[float, float]]:
    """IQM of all runs' scores and its stratified bootstrap interval.

    strata: one 1-D array of per-run scores (one per training seed) per stratum
    (environment).  Each resample draws, within every stratum, as many runs as it has, with
    replacement; the interval is the percentile interval of the resampled IQMs.
    """
    groups = [np.asarray(s, dtype=float) for s in strata]
    if not groups or any(g.ndim != 1 or len(g) == 0 for g in groups):
        raise ValueError("strata must be non-empty 1-D arrays of per-run scores")
    rng = np.random.default_rng(seed)
    draws = [g[rng.integers(0, len(g), (RESAMPLES, len(g)))] for g in groups]
    resampled = _stats.trim_mean(np.concatenate(draws, axis=1), 0.25, axis=1)
    tail = 50 * (1 - confidence)
    low, high = np.percentile(resampled, [tail, 100 - tail])
    return iqm(np.concatenate(groups)), (float(low), float(high))
