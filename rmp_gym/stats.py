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


def mcnemar_exact(a, b) -> dict:
    """McNemar's exact test of paired binary outcomes (success of two controllers on the same
    episodes).

    a, b: ``(n,)`` arrays of outcomes (truthy = success), entry ``i`` of both on episode ``i``.
    Only the discordant pairs carry information: ``a_only`` (A succeeds, B fails) and
    ``b_only``; under the null hypothesis each discordant pair falls either way with
    probability 1/2, so the two-sided p-value is that of a binomial test of ``a_only`` out of
    ``a_only + b_only`` at 1/2: ``min(1, 2·P[X ≤ min(a_only, b_only)])``, 1 with no discordant
    pair.
    """
    x, y = _paired(a, b)
    x, y = x.astype(bool), y.astype(bool)
    a_only, b_only = int(np.sum(x & ~y)), int(np.sum(~x & y))
    n = a_only + b_only
    p = 1.0 if n == 0 else min(1.0, 2.0 * float(_stats.binom.cdf(min(a_only, b_only), n, 0.5)))
    return {"n": len(x), "a_only": a_only, "b_only": b_only, "p_value": p}


def signed_rank_null_counts(n: int) -> np.ndarray:
    """Counts of the ``2**n`` sign patterns of ranks ``1..n`` by their sum of positive ranks:
    entry ``t`` is how many give ``T+ = t``, ``t = 0 .. n(n+1)/2`` (the exact null distribution
    of the Wilcoxon signed-rank statistic, times ``2**n``)."""
    counts = np.zeros(n * (n + 1) // 2 + 1)
    counts[0] = 1.0
    for rank in range(1, n + 1):
        counts[rank:] = counts[rank:] + counts[:-rank].copy()
    return counts


#: Largest number of non-zero differences for which the signed-rank test is exact.
EXACT_SIGNED_RANK_MAX = 50


def wilcoxon_signed_rank(a, b) -> dict:
    """Wilcoxon's signed-rank test of paired values ``a - b`` (time to goal of two controllers
    on the episodes both solve), two-sided.

    a, b: ``(n,)`` arrays, entry ``i`` of both on episode ``i``.  Zero differences are dropped
    (Wilcoxon's rule); the differences' absolute values are ranked (ties share their mean
    rank); the statistic is ``T+``, the sum of the ranks of positive differences.  The p-value
    is exact (``signed_rank_null_counts``) for at most ``EXACT_SIGNED_RANK_MAX`` non-zero
    differences without ties, else the normal approximation with the tie-corrected variance
    ``n(n+1)(2n+1)/24 - Σ(t³-t)/48`` and no continuity correction.  Also the median
    difference and the matched-pairs rank-biserial correlation ``(T+ − T−) / (T+ + T−)`` in
    [-1, 1] (``rank_biserial``: the test's direction and effect size; positive where ``a``
    exceeds ``b``).  ``p_value`` is ``None`` for no non-zero difference.
    """
    x, y = _paired(a, b)
    d = x.astype(float) - y.astype(float)
    if not np.all(np.isfinite(d)):
        raise ValueError("wilcoxon_signed_rank needs finite paired values")
    out = {"n": len(d), "median_difference": float(np.median(d)) if len(d) else None}
    d = d[d != 0]
    m = len(d)
    out["nonzero"] = m
    if m == 0:
        return {**out, "statistic": None, "p_value": None, "method": None, "rank_biserial": None}
    ranks = _stats.rankdata(np.abs(d))
    t_plus = float(ranks[d > 0].sum())
    out["rank_biserial"] = float((2 * t_plus - ranks.sum()) / ranks.sum())
    _, ties = np.unique(np.abs(d), return_counts=True)
    if m <= EXACT_SIGNED_RANK_MAX and np.all(ties == 1):
        counts = signed_rank_null_counts(m)
        low = min(t_plus, m * (m + 1) / 2 - t_plus)
        p = min(1.0, 2.0 * counts[: int(low) + 1].sum() / 2.0**m)
        method = "exact"
    else:
        mean = m * (m + 1) / 4
        var = m * (m + 1) * (2 * m + 1) / 24 - np.sum(ties**3 - ties) / 48
        z = (t_plus - mean) / np.sqrt(var) if var > 0 else 0.0
        p = float(min(1.0, 2.0 * _stats.norm.sf(abs(z))))
        method = "normal"
    return {**out, "statistic": t_plus, "p_value": float(p), "method": method}


def paired_comparison(success_a, success_b, time_a, time_b) -> dict:
    """Controller A against B on the same episodes: McNemar's exact test of success and the
    signed-rank test of time to goal (s) on the episodes both solve.

    success_a, success_b: ``(n,)`` outcomes; time_a, time_b: ``(n,)`` times to goal, NaN where
    the episode was not solved.  ``time``: the signed-rank result with ``both_solved`` and the
    mean difference A − B (s) with its paired bootstrap interval (``None`` when no episode is
    solved by both).
    """
    sa, sb = _paired(success_a, success_b)
    ta, tb = _paired(time_a, time_b)
    if len(ta) != len(sa):
        raise ValueError(f"success and time arrays differ in length: {len(sa)} and {len(ta)}")
    both = sa.astype(bool) & sb.astype(bool) & np.isfinite(ta) & np.isfinite(tb)
    diff = ta[both] - tb[both]
    time = wilcoxon_signed_rank(ta[both], tb[both])
    time["both_solved"] = int(both.sum())
    time["mean_difference"] = float(diff.mean()) if len(diff) else None
    time["mean_difference_ci"] = bootstrap_mean_interval(diff)
    return {"success": mcnemar_exact(sa, sb), "time_to_goal": time}


def _paired(a, b) -> tuple[np.ndarray, np.ndarray]:
    """``a, b`` as 1-D arrays of one length (``ValueError`` otherwise)."""
    x, y = np.asarray(a), np.asarray(b)
    if x.ndim != 1 or x.shape != y.shape:
        raise ValueError(
            f"paired samples need two 1-D arrays of one length, got {x.shape}, {y.shape}"
        )
    return x, y


def headroom_share(agent, base, ceiling, confidence: float = CONFIDENCE, seed: int = 0) -> dict:
    """How much of the headroom above ``base`` that ``ceiling`` shows ``agent`` takes, on the
    same episodes: ``(n,)`` bool successes each (``ceiling``: a certified lower bound per
    episode, which must include every success of ``base``).

    Returns the net episodes the agent gains over the base (``won − lost``), the headroom
    (episodes the ceiling solves and the base does not), the share ``net / headroom`` with a
    percentile bootstrap interval over episodes (episodes resampled with replacement, the
    ratio recomputed; resamples with no headroom left out), and ``above_ceiling``: episodes
    the agent solves and the ceiling does not (a sound ceiling has none)."""
    a, b = _paired(np.asarray(agent, dtype=bool), np.asarray(base, dtype=bool))
    c, _ = _paired(np.asarray(ceiling, dtype=bool), b)
    if np.any(b & ~c):
        raise ValueError(f"the ceiling misses {int((b & ~c).sum())} of the base's successes")
    gain = a.astype(int) - b.astype(int)
    room = (c & ~b).astype(int)
    out = {
        "won": int((a & ~b).sum()),
        "lost": int((b & ~a).sum()),
        "net": int(gain.sum()),
        "headroom": int(room.sum()),
        "above_ceiling": int((a & ~c).sum()),
    }
    if not room.any():
        return {**out, "share": None, "share_ci": None}
    rng = np.random.default_rng(seed)
    idx = rng.integers(0, len(a), size=(RESAMPLES, len(a)))
    num, den = gain[idx].sum(axis=1), room[idx].sum(axis=1)
    ratio = num[den > 0] / den[den > 0]
    tail = 50 * (1 - confidence)
    lo, hi = np.percentile(ratio, [tail, 100 - tail])
    return {**out, "share": out["net"] / out["headroom"], "share_ci": (float(lo), float(hi))}
