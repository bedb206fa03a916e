"""Paired tests (McNemar's exact test, Wilcoxon's signed-rank test) against reference values,
and ``train.evaluate --paired``: identical starts for every controller, refused otherwise."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from scipy import stats

from rmp_gym.stats import (
    mcnemar_exact,
    paired_comparison,
    signed_rank_null_counts,
    wilcoxon_signed_rank,
)


def outcomes(a_only: int, b_only: int, both: int = 3, neither: int = 2):
    """Paired success arrays with the given discordant and concordant counts."""
    a = [1] * a_only + [0] * b_only + [1] * both + [0] * neither
    b = [0] * a_only + [1] * b_only + [1] * both + [0] * neither
    return np.array(a), np.array(b)


@pytest.mark.parametrize(
    ("a_only", "b_only", "p"),
    [
        (0, 6, 2 / 64),  # every discordant pair one way: 2 · 2⁻⁶
        (1, 9, 2 * 11 / 1024),  # 2 · (C(10,0) + C(10,1)) / 2¹⁰
        (5, 5, 1.0),
        (0, 0, 1.0),  # no discordant pair: nothing to test
    ],
)
def test_mcnemar_exact_known_values(a_only, b_only, p):
    r = mcnemar_exact(*outcomes(a_only, b_only))
    assert (r["a_only"], r["b_only"]) == (a_only, b_only)
    assert r["p_value"] == pytest.approx(p, rel=1e-12)


def test_mcnemar_exact_equals_the_binomial_test_on_discordant_pairs():
    for a_only, b_only in itertools.product(range(0, 25, 3), range(0, 40, 7)):
        if a_only + b_only == 0:
            continue
        ref = stats.binomtest(a_only, a_only + b_only, 0.5).pvalue
        r = mcnemar_exact(*outcomes(a_only, b_only, both=7, neither=4))
        assert r["p_value"] == pytest.approx(ref, rel=1e-10), (a_only, b_only)
        swapped = mcnemar_exact(*outcomes(b_only, a_only))
        assert swapped["p_value"] == pytest.approx(r["p_value"], rel=1e-12)


def test_signed_rank_null_distribution_by_enumeration():
    for n in range(1, 11):
        sums = np.zeros(n * (n + 1) // 2 + 1)
        for signs in itertools.product((0, 1), repeat=n):
            sums[sum(r for r, s in zip(range(1, n + 1), signs) if s)] += 1
        np.testing.assert_array_equal(signed_rank_null_counts(n), sums)
    # the table value: n = 10, P[T ≤ 8] = 25/1024 (two-sided 0.0488, significant at 5 %)
    assert signed_rank_null_counts(10)[:9].sum() == 25


@pytest.mark.parametrize("n", [3, 8, 20, 50, 51, 120])
def test_wilcoxon_signed_rank_against_scipy(n):
    rng = np.random.default_rng(n)
    for shift in (0.0, 0.4, -1.0):
        a = rng.normal(size=n)
        b = a + rng.normal(shift, 1.0, size=n)
        r = wilcoxon_signed_rank(a, b)
        ref = stats.wilcoxon(a, b)
        assert r["method"] == ("exact" if n <= 50 else "normal")
        assert r["p_value"] == pytest.approx(ref.pvalue, rel=1e-9)
        m = n * (n + 1) / 2
        assert min(r["statistic"], m - r["statistic"]) == pytest.approx(ref.statistic)


def test_wilcoxon_signed_rank_ties_and_zeros():
    rng = np.random.default_rng(3)
    a = np.round(rng.normal(size=40), 1)  # ties among the differences, and zeros
    b = np.round(a + rng.normal(0.3, 0.5, size=40), 1)
    b[:5] = a[:5]
    r = wilcoxon_signed_rank(a, b)
    ref = stats.wilcoxon(a, b, zero_method="wilcox", method="approx")
    assert r["method"] == "normal" and r["nonzero"] == 40 - np.sum(a == b)
    assert r["p_value"] == pytest.approx(ref.pvalue, rel=1e-9)
    # rank-biserial: +1 when every difference is positive, −1 when negative, 0 when balanced
    assert wilcoxon_signed_rank([3.0, 5.0, 9.0], [1.0, 2.0, 3.0])["rank_biserial"] == 1.0
    assert wilcoxon_signed_rank([1.0, 2.0], [3.0, 5.0])["rank_biserial"] == -1.0
    assert wilcoxon_signed_rank([2.0, 0.0], [1.0, 1.0])["rank_biserial"] == 0.0
    empty = wilcoxon_signed_rank(a, a)
    assert empty["p_value"] is None and empty["median_difference"] == 0.0


def test_paired_inputs_are_checked():
    with pytest.raises(ValueError, match="one length"):
        mcnemar_exact([1, 0, 1], [1, 0])
    with pytest.raises(ValueError, match="finite"):
        wilcoxon_signed_rank([1.0, np.nan], [0.0, 1.0])
    with pytest.raises(ValueError, match="length"):
        paired_comparison([1, 1], [1, 1], [1.0], [2.0])


def test_paired_comparison_times_only_where_both_solve():
    sa = np.array([1, 1, 1, 0, 1, 1, 1, 1])
    sb = np.array([1, 1, 0, 1, 1, 1, 1, 1])
    ta = np.array([3.0, 4.0, 5.0, np.nan, 6.0, 2.5, 8.0, 7.5])
    tb = np.array([4.1, 6.0, np.nan, 9.0, 6.8, 3.0, 9.5, 8.25])  # no tied differences
    r = paired_comparison(sa, sb, ta, tb)
    both = [0, 1, 4, 5, 6, 7]
    assert r["time_to_goal"]["both_solved"] == 6
    assert r["time_to_goal"]["mean_difference"] == pytest.approx(np.mean(ta[both] - tb[both]))
    ref = stats.wilcoxon(ta[both], tb[both])
    assert r["time_to_goal"]["p_value"] == pytest.approx(ref.pvalue)
    assert (r["success"]["a_only"], r["success"]["b_only"]) == (1, 1)


# --- train.evaluate: the episodes are paired by their starts -------------------------------

gym = pytest.importorskip("gymnasium")
evaluate = pytest.importorskip("train.evaluate")


def test_every_controller_meets_the_same_starts():
    env_id = "rmp_gym/ClutteredGoalReaching2D-v0"
    digests = {}
    for name in ("gds", "potential", "path-steer"):
        _, kwargs, _ = evaluate.resolve_controller(name, env_id, 0)
        env = gym.make_vec(env_id, num_envs=4, vectorization_mode="vector_entry_point", **kwargs)
        digests[name] = evaluate.start_digests(env, 123)
        other = evaluate.start_digests(env, 124)
        env.close()
        assert len(set(digests[name])) == 4 and set(other).isdisjoint(digests[name])
    assert digests["gds"] == digests["potential"] == digests["path-steer"]


def test_paired_cli_tests_each_pair(tmp_path):
    out = tmp_path / "r.json"
    argv = ["--env", "rmp_gym/GoalReaching2D-v0", "--controllers", "gds,potential"]
    argv += ["--episodes", "6", "--seed", "3", "--json", str(out), "--paired", "potential,gds"]
    rows = evaluate.main(argv)
    result = json.loads(out.read_text())
    (c,) = result["paired"]
    succ = {r["controller"]: np.array(r["per_episode"]["success"]) for r in rows}
    ref = mcnemar_exact(succ["potential"], succ["gds"])
    assert (c["a"], c["b"]) == ("potential", "gds") and c["success"] == ref
    assert c["time_to_goal"]["both_solved"] == int(np.sum(succ["potential"] * succ["gds"]))
    # a pair whose starts differ is refused, and so are names not evaluated
    rows[1]["per_episode"]["start"][0] = "0" * 16
    with pytest.raises(ValueError, match="same episodes"):
        evaluate.paired_rows(rows, [("gds", "potential")])
    with pytest.raises(SystemExit):
        evaluate.main(argv[:-1] + ["spiral,gds"])
    with pytest.raises(ValueError, match="two different"):
        evaluate.parse_pairs(["gds,gds"])
