"""Success-rate intervals against scipy's implementations and hand-computed cases."""

import numpy as np
import pytest
from scipy import stats as sps

from rgbs_jax import stats


@pytest.mark.parametrize("k,n", [(0, 10), (3, 10), (10, 10), (95, 121), (1, 1)])
def test_wilson_matches_scipy(k, n):
    ci = sps.binomtest(k, n).proportion_ci(confidence_level=0.95, method="wilson")
    np.testing.assert_allclose(stats.wilson_interval(k, n), (ci.low, ci.high), atol=1e-12)
    ci90 = sps.binomtest(k, n).proportion_ci(confidence_level=0.9, method="wilson")
    np.testing.assert_allclose(stats.wilson_interval(k, n, 0.9), (ci90.low, ci90.high), atol=1e-12)


def test_t_interval_by_hand():
    # mean 0.85, sd 0.05, t_{0.975, 2} = 4.302653: half width 0.124207
    lo, hi = stats.t_interval([0.8, 0.9, 0.85])
    assert lo == pytest.approx(0.85 - 0.124207, abs=1e-6) and hi == pytest.approx(0.85 + 0.124207, abs=1e-6)
    assert stats.t_interval([0.97, 0.99, 1.0])[1] == 1.0  # clipped to [0, 1]
    assert stats.t_interval([0.5]) is None


def test_bootstrap_one_seed_matches_scipy_percentile_bootstrap():
    o = np.r_[np.ones(70), np.zeros(51)]
    ours = stats.bootstrap_interval([o], n_boot=20000)
    ref = sps.bootstrap((o,), np.mean, n_resamples=20000, method="percentile", random_state=1).confidence_interval
    np.testing.assert_allclose(ours, (ref.low, ref.high), atol=0.012)  # Monte Carlo error of both


def test_bootstrap_counts_the_seed_spread():
    same = [np.r_[np.ones(60), np.zeros(61)]] * 3
    spread = [np.r_[np.ones(n), np.zeros(121 - n)] for n in (30, 60, 90)]
    w_same = np.diff(stats.bootstrap_interval(same))[0]
    w_spread = np.diff(stats.bootstrap_interval(spread))[0]
    assert w_spread > 2 * w_same  # seeds that disagree widen the interval
    assert stats.bootstrap_interval(spread) == stats.bootstrap_interval(spread)  # reproducible


def test_bad_input():
    with pytest.raises(ValueError, match="successes"):
        stats.wilson_interval(11, 10)
    with pytest.raises(ValueError, match="n must be"):
        stats.wilson_interval(0, 0)
    with pytest.raises(ValueError, match="level"):
        stats.t_interval([0.1, 0.2], level=95)
    with pytest.raises(ValueError, match="at least one seed"):
        stats.bootstrap_interval([[]])


@pytest.mark.parametrize("a_only,b_only", [(0, 0), (1, 0), (5, 1), (1, 5), (3, 3), (10, 2), (0, 12), (30, 41), (48, 9)])
def test_mcnemar_exact_matches_scipy_binomtest(a_only, b_only):
    ref = 1.0 if a_only + b_only == 0 else sps.binomtest(a_only, a_only + b_only, 0.5).pvalue
    assert stats.mcnemar_exact_p(a_only, b_only) == pytest.approx(ref, rel=1e-12, abs=1e-15)


def test_mcnemar_by_hand():
    # 6 discordant states, 5 to 1: P(X <= 1) = (1 + 6) / 64, two-sided 14 / 64 = 0.21875
    a = [1, 1, 1, 1, 1, 0, 1, 0, 0, 1]
    b = [0, 0, 0, 0, 0, 1, 1, 0, 0, 1]
    t = stats.mcnemar_test(a, b)
    assert (t["n"], t["both"], t["a_only"], t["b_only"], t["neither"]) == (10, 2, 5, 1, 2)
    assert t["p_value"] == pytest.approx(14 / 64, abs=1e-15)
    assert t["rate_a"] == 0.7 and t["rate_b"] == 0.3 and t["diff"] == pytest.approx(0.4)
    # symmetric in the two sides; the concordant states do not change it
    assert stats.mcnemar_test(b, a)["p_value"] == t["p_value"]
    assert stats.mcnemar_test(a + [1] * 50, b + [1] * 50)["p_value"] == t["p_value"]
    # all 8 to 0: 2 / 256; identical outcomes: 1
    assert stats.mcnemar_exact_p(8, 0) == pytest.approx(2 / 256, abs=1e-15)
    assert stats.mcnemar_test([True, False], [True, False])["p_value"] == 1.0


def test_paired_episodes():
    a = [{"index": 3, "success": True}, {"index": 1, "success": False}, {"index": 7, "success": True}]
    b = [{"index": 1, "success": True}, {"index": 3, "success": True}, {"index": 9, "success": False}]
    assert stats.paired_episodes(a, b) == ([True, False], [True, True])  # states 3 and 1, in a's order
    two = [{"seed": s, "index": 0, "success": s == 0} for s in (0, 1)]
    assert stats.paired_episodes(two, two[::-1], key=("seed", "index")) == ([True, False], [True, False])
    with pytest.raises(ValueError, match="two episodes with"):
        stats.paired_episodes(two, two)


def test_mcnemar_bad_input():
    with pytest.raises(ValueError, match="same non-zero length"):
        stats.mcnemar_test([1, 0], [1])
    with pytest.raises(ValueError, match="same non-zero length"):
        stats.mcnemar_test([], [])
    with pytest.raises(ValueError, match="b must hold successes"):
        stats.mcnemar_test([1, 0], [1, 2])
    with pytest.raises(ValueError, match="a_only must be a count"):
        stats.mcnemar_exact_p(-1, 3)
    with pytest.raises(ValueError, match="b_only must be a count"):
        stats.mcnemar_exact_p(1, 2.5)


def test_wilson_interval_holds_its_rate_exactly_at_zero_and_all_successes():
    """0 / n and n / n give bounds of exactly 0 and 1 (0 / 24 gave a lower bound of 1.4e-17 by
    round-off, above the rate itself, which crashed `evaluate.bar_chart_png`'s error bars)."""
    for n in range(1, 301):
        assert stats.wilson_interval(0, n)[0] == 0.0 and stats.wilson_interval(n, n)[1] == 1.0
        for k in (0, 1, n // 2, n - 1, n):
            lo, hi = stats.wilson_interval(k, n)
            assert lo <= k / n <= hi
