"""The report's statistics: bootstrap intervals, IQM, Wilson, McNemar and tie-aware ranking."""

import numpy as np
import pytest
from scipy import stats as st

from urbannav_cli.common import stats


def test_iqm_is_the_mean_of_the_middle_half():
    x = np.arange(1, 9, dtype=float)  # 1..8: middle half is 3, 4, 5, 6
    assert stats.iqm(x) == pytest.approx(4.5)
    # robust to one wild seed, unlike the mean
    y = np.array([90.0, 91.0, 92.0, 93.0, 0.0, 94.0, 95.0, 96.0])
    assert stats.iqm(y) > 91.0 > stats.mean(y)


def test_bootstrap_interval_brackets_the_point_and_shrinks_with_runs():
    rng = np.random.default_rng(1)
    few = rng.normal(80.0, 5.0, size=5)
    many = rng.normal(80.0, 5.0, size=200)
    p5, lo5, hi5 = stats.stratified_bootstrap_ci(few)
    p200, lo200, hi200 = stats.stratified_bootstrap_ci(many)
    assert lo5 <= p5 <= hi5 and lo200 <= p200 <= hi200
    assert (hi200 - lo200) < (hi5 - lo5)
    # for many runs the percentile interval of the mean approaches the normal one, ±1.96 s/√n
    half = 1.96 * many.std(ddof=1) / np.sqrt(many.size)
    assert (hi200 - lo200) / 2 == pytest.approx(half, rel=0.15)


def test_bootstrap_is_deterministic_and_one_run_has_no_width():
    x = np.array([[1.0, 2.0], [3.0, 5.0], [4.0, 4.0]])
    assert stats.stratified_bootstrap_ci(x, seed=3) == stats.stratified_bootstrap_ci(x, seed=3)
    assert stats.stratified_bootstrap_ci(np.array([0.7])) == (0.7, 0.7, 0.7)


def test_bootstrap_is_stratified_over_tasks():
    # task 0 is always 0 and task 1 always 1 for every run: a stratified resample keeps one column
    # of each, so every replicate mean is exactly 0.5 and the interval has no width.
    x = np.tile([0.0, 1.0], (6, 1))
    point, lo, hi = stats.stratified_bootstrap_ci(x)
    assert point == lo == hi == 0.5


def test_bootstrap_rejects_bad_shapes():
    with pytest.raises(ValueError, match="shape"):
        stats.stratified_bootstrap_ci(np.zeros((0, 1)))
    with pytest.raises(ValueError, match="confidence"):
        stats.stratified_bootstrap_ci(np.ones(3), confidence=1.5)


def test_wilson_interval_matches_the_closed_form_and_edges():
    lo, hi = stats.wilson_interval(0, 1000)
    assert lo == 0.0 and 0.0 < hi < 0.005
    lo, hi = stats.wilson_interval(500, 1000)
    assert lo == pytest.approx(0.469, abs=1e-3) and hi == pytest.approx(0.531, abs=1e-3)
    assert stats.wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        stats.wilson_interval(5, 3)


def test_mcnemar_counts_discordant_pairs_and_matches_binomial():
    a = np.array([1, 1, 1, 1, 1, 1, 0, 0, 1, 0], bool)
    b = np.array([1, 0, 0, 0, 0, 0, 0, 1, 1, 0], bool)
    out = stats.mcnemar(a, b)
    assert (out["a_only"], out["b_only"]) == (5, 1)
    assert out["p_value"] == pytest.approx(st.binomtest(5, 6, 0.5).pvalue)
    assert stats.mcnemar(a, a)["p_value"] == 1.0
    with pytest.raises(ValueError):
        stats.mcnemar(a, b[:5])


def test_ranking_declares_ties_where_intervals_overlap():
    names = ["A", "B", "C", "D"]
    points = [99.0, 98.0, 80.0, 50.0]
    intervals = [(98.5, 99.5), (97.0, 98.8), (75.0, 85.0), (45.0, 55.0)]
    assert stats.rank_with_ties(names, intervals, points) == [(1, "A"), (1, "B"), (3, "C"), (4, "D")]
    # lower is better (e.g. crash rate)
    assert stats.rank_with_ties(names, intervals, points, higher_is_better=False)[0] == (1, "D")
    # a wide interval overlapping a good and a poor method ties with both, but does not chain them: the
    # poor one is ranked below the good one it is separated from (found in the study's partial report,
    # where open-loop Zermelo [83.9, 88.2] shared rank 1 with methods at [99.6, 100] through one [87.6, 99.6])
    names, points = ["good", "wide", "poor", "worst"], [99.9, 94.7, 86.2, 67.4]
    intervals = [(99.6, 100.0), (87.6, 99.6), (83.9, 88.2), (64.4, 70.2)]
    assert stats.rank_with_ties(names, intervals, points) == [(1, "good"), (1, "wide"), (2, "poor"), (4, "worst")]


def test_iqm_bootstrap_matches_the_per_replicate_loop():
    """The vectorised IQM bootstrap gives the quantiles of the loop over replicates (to rounding)."""
    from urbannav_cli.common.stats import iqm, stratified_bootstrap_ci

    x = np.random.default_rng(3).normal(size=(7, 2))
    point, lo, hi = stratified_bootstrap_ci(x, iqm, n_boot=500, seed=4)
    idx = np.random.default_rng(4).integers(0, 7, size=(500, 7, 2))
    ref = np.array([iqm(x[idx[b], np.arange(2)]) for b in range(500)])
    assert point == iqm(x)
    np.testing.assert_allclose([lo, hi], np.quantile(ref, [0.025, 0.975]), rtol=1e-12, atol=1e-15)


# ---- paired difference over seeds and pairs --------------------------------------------------------

def _simulated(rng, n_seeds, pairs, shift, seed_sd=0.4):
    """0/1 outcomes (n_seeds, n_pairs) of a method whose logit is pair difficulty + shift + a seed effect."""
    logit = pairs[None, :] + shift + rng.normal(0.0, seed_sd, (n_seeds, 1))
    return (rng.random(logit.shape) < 1.0 / (1.0 + np.exp(-logit))).astype(float)


def test_paired_difference_of_identical_and_opposite_outcomes_is_exact():
    x = np.random.default_rng(0).random((3, 50)) < 0.7
    same = stats.paired_difference(x, x)  # the same runs seen as two methods: no per-pair difference,
    assert same["difference"] == 0.0 and same["low"] == -same["high"] < 0  # but each side's seed spread
    one = stats.paired_difference(x[:1], x[:1])  # one deterministic run each: nothing varies
    assert one["difference"] == one["low"] == one["high"] == 0.0
    ones, zeros = np.ones((3, 40)), np.zeros((1, 40))
    apart = stats.paired_difference(ones, zeros)
    assert (apart["difference"], apart["low"], apart["high"]) == (1.0, 1.0, 1.0)
    swapped = stats.paired_difference(zeros, ones)
    assert swapped["difference"] == -1.0


def test_paired_difference_covers_the_true_difference_about_as_often_as_stated():
    """Monte Carlo: 3 seeds against 3 seeds, seed effects and pair difficulties drawn afresh each time;
    the true difference is that of the model's expected success over the pair and seed distributions."""
    rng = np.random.default_rng(1)
    truth_pairs = rng.normal(1.0, 1.5, 200_000)
    seeds = rng.normal(0.0, 0.4, (200, 1))

    def expected(shift):
        return float(np.mean(1.0 / (1.0 + np.exp(-(truth_pairs[None, :2000] + shift + seeds)))))

    true = expected(0.3) - expected(0.0)
    covered, trials = 0, 300
    for _ in range(trials):
        pairs = rng.normal(1.0, 1.5, 300)
        r = stats.paired_difference(_simulated(rng, 3, pairs, 0.3), _simulated(rng, 3, pairs, 0.0))
        covered += r["low"] <= true <= r["high"]
    assert 0.88 <= covered / trials <= 0.995, covered / trials


def test_three_seed_mean_interval_covers_as_stated_where_the_seed_bootstrap_does_not():
    """Monte Carlo, 3 seeds of one method: mean_interval covers the expected success about 95 % of the
    time; the percentile bootstrap over the 3 seeds (their range, at best) covers far less."""
    rng = np.random.default_rng(2)
    truth_pairs = rng.normal(1.0, 1.5, 200_000)
    seed_effects = rng.normal(0.0, 0.6, (400, 1))
    true = float(np.mean(1.0 / (1.0 + np.exp(-(truth_pairs[None, :2000] + seed_effects)))))
    covered = bootstrap_covered = 0
    trials = 300
    for _ in range(trials):
        x = _simulated(rng, 3, rng.normal(1.0, 1.5, 300), 0.0, seed_sd=0.6)
        r = stats.mean_interval(x)
        assert r["n_seeds"] == 3 and r["mean"] == pytest.approx(x.mean())
        covered += r["low"] <= true <= r["high"]
        _, lo, hi = stats.stratified_bootstrap_ci(x.mean(axis=1), n_boot=200, seed=0)
        bootstrap_covered += lo <= true <= hi
    assert 0.90 <= covered / trials <= 0.995, covered / trials
    assert bootstrap_covered / trials < 0.85, bootstrap_covered / trials


def test_paired_difference_rejects_mismatched_pairs():
    with pytest.raises(ValueError, match="same >= 2 pairs"):
        stats.paired_difference(np.zeros((2, 10)), np.zeros((2, 9)))


def test_difference_verdicts():
    assert stats.difference_verdict(0.5, 2.0) == "A above B"
    assert stats.difference_verdict(-2.0, -0.1) == "B above A"
    assert stats.difference_verdict(-0.4, 0.3) == "not resolved"
    assert stats.difference_verdict(-0.4, 0.3, claimed=1.9) == "not resolved; the claimed +1.9 excluded"
    assert stats.difference_verdict(12.0, 15.0, claimed=36.3) == "A above B; the claimed +36.3 excluded"
    assert stats.difference_verdict(-0.4, 2.3, claimed=1.9) == "not resolved"


def test_holm_matches_the_step_down_rule_and_keeps_the_order():
    p = [0.01, 0.04, 0.03, 0.005]
    # sorted 0.005, 0.01, 0.03, 0.04 → ×4, ×3, ×2, ×1 → 0.02, 0.03, 0.06, 0.06 (monotone)
    assert stats.holm(p) == pytest.approx([0.03, 0.06, 0.06, 0.02])
    assert stats.holm([0.5, 0.9]) == pytest.approx([1.0, 1.0])
    assert stats.holm([]) == []
