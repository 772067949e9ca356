"""Tail statistics of P(s) comparisons (pyclog.analysis.tails) on synthetic samples.

The synthetic runs: a body s ~ Geometric (escape probability 0.85 per grain, mean ~6, like the
small hopper's P(s)), and a fraction of near-draining runs with s uniform in [N/3, N) for N = 300
grains, half of them censored (drained). 300 runs per sample, as the YADE comparison.
"""

import math

import numpy as np
import pytest
from scipy import stats

from pyclog.analysis.tails import clopper_pearson, compare_samples, default_thresholds, survival_figure, tail_fraction

N, T = 300, 100


def sample(rng, n, tail):
    s = rng.geometric(1 - 0.85, n) - 1
    big = rng.random(n) < tail
    s[big] = rng.integers(T, N, big.sum())
    clog = np.ones(n, bool)
    clog[big] = rng.random(big.sum()) < 0.5
    return s, clog


def detection_rates(tail_a, tail_b, reps=400, seed=2024):
    rng = np.random.default_rng(seed)
    hits = {"fisher": 0, "ks": 0, "ad": 0}
    for _ in range(reps):
        r = compare_samples(*sample(rng, 300, tail_a), *sample(rng, 300, tail_b), [T])
        hits["fisher"] += r["tails"][0]["fisher_p"] < 0.05
        hits["ks"] += r["ks_p"] < 0.05
        hits["ad"] += r["ad_p"] < 0.05
    return {k: v / reps for k, v in hits.items()}


def test_clopper_pearson_is_the_exact_interval():
    for k, n in ((0, 10), (3, 10), (10, 10), (17, 300)):
        ref = stats.binomtest(k, n).proportion_ci(0.95, method="exact")
        lo, hi = clopper_pearson(k, n)
        assert math.isclose(lo, ref.low, abs_tol=1e-12) and math.isclose(hi, ref.high, abs_tol=1e-12)
    assert math.isclose(clopper_pearson(0, 10)[1], 1 - 0.025 ** 0.1, rel_tol=1e-10)  # closed form at k = 0
    assert clopper_pearson(0, 0) == [None, None]


def test_tail_fraction_counts_censored_runs_as_lower_bounds():
    sizes = [5, 120, 150, 40, 10]
    clogged = [True, True, False, False, True]  # 150 censored: in the tail; 40 censored: undetermined
    f = tail_fraction(sizes, clogged, 100)
    assert (f["k"], f["n"], f["n_undetermined"]) == (2, 4, 1) and f["value"] == 0.5
    assert default_thresholds(300, 40) == [100, 40] and default_thresholds(300, 100) == [100]


def test_no_tail_difference_is_detected_at_the_nominal_rate():
    """Same distribution on both sides (5% near-draining runs): over 400 repetitions Fisher's test rejects
    at 5% about 5% of the time. Bounds: 5% +- 3 binomial standard deviations (sqrt(.05 .95 / 400) = 1.1%),
    with a floor of 1% (Fisher's test is conservative on a discrete table, not blind). Measured 4.0%."""
    r = detection_rates(0.05, 0.05)
    assert 0.01 <= r["fisher"] <= 0.083
    assert r["ks"] <= 0.083 and r["ad"] <= 0.083


def test_a_tail_difference_is_detected_where_ks_does_not_see_it():
    """3% of near-draining runs on one side, none on the other: Fisher's test on s >= N/3 detects it in
    most repetitions (measured 88%; asserted >= 75%); KS on the clogged sizes almost never (measured 2%),
    the blindness the tail test is there for."""
    r = detection_rates(0.0, 0.03)
    assert r["fisher"] >= 0.75
    assert r["ks"] <= 0.2
    r2 = detection_rates(0.02, 0.06, reps=200, seed=7)
    assert r2["fisher"] >= 0.5 and r2["fisher"] > 3 * r2["ks"]


def test_survival_figure(tmp_path):
    rng = np.random.default_rng(1)
    out = survival_figure({"a": sample(rng, 300, 0.0), "b": sample(rng, 300, 0.05)}, tmp_path / "s.png", [T])
    assert (tmp_path / "s.png").stat().st_size > 10_000 and out.endswith("s.png")


@pytest.mark.parametrize("n_a", [0, 1])
def test_small_samples_give_none_not_errors(n_a):
    r = compare_samples([3] * n_a, [True] * n_a, [1, 2, 3], [True] * 3, [2])
    assert r["ks_p"] is None


def test_mcnemar_exact():
    from pyclog.analysis.tails import mcnemar_exact

    assert mcnemar_exact(0, 0) == 1.0
    assert mcnemar_exact(5, 0) == pytest.approx(2 * 0.5**5)  # all 5 discordant pairs one way
    assert mcnemar_exact(3, 9) == mcnemar_exact(9, 3)
    assert mcnemar_exact(3, 9) == pytest.approx(stats.binomtest(3, 12, 0.5).pvalue)
    assert mcnemar_exact(6, 6) == 1.0
