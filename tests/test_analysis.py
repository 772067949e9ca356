"""Statistics and figures (issue 5): synthetic data with known answers.

Every random test uses a fixed seed, so it is deterministic; the tolerances say why a correct
estimator passes and what a wrong one would do. Coverage tests draw many independent data sets and
check that a nominal 95 % interval contains the truth in a fraction compatible with 95 %: with M data
sets the fraction has a binomial standard deviation sqrt(0.95 * 0.05 / M).
"""

import json
import math
from pathlib import Path

import numpy as np
import pytest
from tiny_hopper import tiny

from pyclog.analysis import (
    analyze,
    compare_mean_size_models,
    fit_divergent,
    geometric_fit,
    group_runs,
    kaplan_meier,
    km_median,
    logistic_threshold_fit,
    main,
    power_law_fit,
    wilson_interval,
)
from pyclog.analysis.distributions import bootstrap_summaries, peak_size, percentile_interval, size_histogram
from pyclog.analysis.fits import information_criteria, p_from_mean
from pyclog.analysis.summary import mean_size_series, summarize_sample
from pyclog.core.constants import PAPER_DIVERGENCE
from pyclog.hopper.protocol import RunResult
from pyclog.results.store import write_runs

PAPER = PAPER_DIVERGENCE  # A, D_c, gamma of the paper's fit


def geometric(rng, p, n):
    """n(s) = p^s (1 - p), s = 0, 1, 2, ... (numpy's geometric starts at 1)."""
    return rng.geometric(1 - p, n) - 1


def record(s, clogged=True, D=3.0, theta=0.0, n_grains=5000, seed=0, reason=None):
    return {"avalanche_size": int(s), "clogged": bool(clogged), "censored": not clogged,
            "end_reason": reason or ("clogged" if clogged else "max_discharge_time"), "outlet_d": D,
            "theta_deg": theta, "n_grains": n_grains, "seed": seed, "exit_times_s": np.zeros(int(s))}


def paper_like_records(rng, runs_per_d=300, runs_per_theta=150):
    """Flat hopper at 5 outlet sizes with <s>(D) = A / (D_c - D)^gamma (peaked, negative binomial sizes)
    and a cone-angle series at D = 3 d whose runs stop clogging above 77 deg."""
    recs = []
    for D in (3.0, 3.25, 3.5, 3.75, 4.0):
        m = PAPER["A"] / (PAPER["D_c"] - D) ** PAPER["gamma"]
        for s in rng.negative_binomial(3, 3 / (3 + m), runs_per_d):
            recs.append(record(s, D=D * (1 + 1e-15), seed=len(recs)))  # D as a float ratio: grouped by rounding
    for theta in (15, 45, 60, 75, 77, 80, 85):
        p_flow = 1 / (1 + math.exp(-(theta - 77) / 2))
        for _ in range(runs_per_theta):
            if rng.random() < p_flow:
                recs.append(record(5000, False, theta=theta, reason="emptied", seed=len(recs)))
            elif theta > 45 and rng.random() < 0.3:
                recs.append(record(rng.integers(0, 3), theta=theta, seed=len(recs)))
            else:
                recs.append(record(rng.negative_binomial(3, 0.2), theta=theta, seed=len(recs)))
    return recs


# ---- distributions --------------------------------------------------------------------------------


def test_wilson_interval_matches_closed_form():
    z2 = 1.959963984540054**2
    lo, hi = wilson_interval(0, 10)
    assert lo == 0 and hi == pytest.approx(z2 / (10 + z2), rel=1e-12)  # k = 0: upper = z^2 / (n + z^2)
    lo, hi = wilson_interval(5, 10)
    assert (lo, hi) == pytest.approx((0.2365931, 0.7634069), abs=1e-6)  # textbook value
    assert np.isnan(wilson_interval(0, 0)[0])


def test_histogram_normalised_by_all_runs_censored_not_counted():
    sizes = np.array([1, 1, 2, 5, 7])
    clogged = np.array([True, True, True, False, True])
    h = size_histogram(sizes, clogged, width=1)
    assert h.count.tolist() == [0, 2, 1, 0, 0, 0, 0, 1]  # the censored run at s = 5 is not a clog
    assert h.density.sum() == pytest.approx(4 / 5)  # sum of P(s) = fraction of runs that clogged
    assert peak_size(sizes, clogged) == 1
    assert peak_size(sizes, clogged, s_min=2) == 2


# ---- geometric law --------------------------------------------------------------------------------


def test_geometric_fit_recovers_p():
    rng = np.random.default_rng(1)
    p = 0.9
    s = geometric(rng, p, 4000)
    fit = geometric_fit(s, np.ones(s.size, bool))
    se = math.sqrt(p * (1 - p) ** 2 / s.size)  # inverse Fisher information of the geometric law
    assert fit["p_ci"][0] < p < fit["p_ci"][1]
    assert abs(fit["p"] - p) < 3 * se
    assert fit["p_ci"][1] - fit["p_ci"][0] == pytest.approx(2 * 1.96 * se, rel=0.1)  # LR ~ Wald here
    # no memory: the runs with s >= 5 give the same p
    tail = geometric_fit(s, np.ones(s.size, bool), s_start=5)
    assert tail["p_ci"][0] < p < tail["p_ci"][1] and tail["n_runs"] == int((s >= 5).sum())
    assert tail["gof"]["p_value"] > 0.001  # the geometric law fits geometric data
    assert fit["decay_size"] == pytest.approx(-1 / math.log(fit["p"]))


def test_geometric_interval_coverage():
    """400 data sets of 200 runs: the fraction of 95 % intervals containing p is 0.95 +- 0.011 (1 sd)."""
    rng = np.random.default_rng(2)
    p = 0.8
    hits = 0
    for _ in range(400):
        s = geometric(rng, p, 200)
        lo, hi = geometric_fit(s, np.ones(s.size, bool))["p_ci"]
        hits += lo < p < hi
    assert 0.915 <= hits / 400 <= 0.985  # +- 3 sd


def test_p_from_mean_bootstrap_coverage():
    """p = <s> / (1 + <s>) with the bootstrap interval of <s>: 150 data sets of 150 runs; a percentile
    bootstrap of a skewed mean slightly undercovers at this size, so the lower limit is 0.88
    (0.95 - 4 sd), and a correct one cannot exceed 0.99."""
    rng = np.random.default_rng(3)
    p = 0.85
    hits = 0
    for _ in range(150):
        s = geometric(rng, p, 150)
        c = np.ones(s.size, bool)
        boot = bootstrap_summaries(s, c, 400, rng)
        est = p_from_mean(s.mean(), percentile_interval(boot["mean"]))
        hits += est["p_ci"][0] < p < est["p_ci"][1]
    assert 0.88 <= hits / 150 <= 0.99


def test_geometric_fit_with_censoring():
    """Censored runs enter as P(S >= s): the estimate stays on the truth; dropping them (or counting them
    as clogs) biases p low, far outside the interval."""
    rng = np.random.default_rng(4)
    p = 0.95
    true_s = geometric(rng, p, 3000)
    limit = rng.integers(5, 60, true_s.size)  # each run stops at its own time limit
    clogged = true_s < limit
    s = np.where(clogged, true_s, limit)
    fit = geometric_fit(s, clogged)
    assert fit["p_ci"][0] < p < fit["p_ci"][1]
    naive = geometric_fit(s, np.ones(s.size, bool))["p"]  # censored runs taken as clogs
    assert naive < fit["p_ci"][0] - 0.005


# ---- power law ------------------------------------------------------------------------------------


def test_power_law_fit_recovers_exponent():
    rng = np.random.default_rng(5)
    support = np.arange(1, 11)
    w = support**1.5
    s = rng.choice(support, 3000, p=w / w.sum())
    fit = power_law_fit(s, np.ones(s.size, bool), s_max=10)
    assert fit["alpha_ci"][0] < 1.5 < fit["alpha_ci"][1]
    assert fit["alpha_ci"][1] - fit["alpha_ci"][0] < 0.3  # se = 1 / sqrt(n Var ln s) ~ 0.045
    assert power_law_fit(s, np.ones(s.size, bool), s_max=2)["alpha"] is None  # 2 sizes: no fit


def test_paper_shaped_distribution_peak_and_both_fits():
    """The paper's picture at D = 3 d: P(s) ~ s^1.5 up to the peak s = 6, then ~ 0.8^s. From 10000 runs
    the peak is found at 6 (P(6) / P(5) = 1.31 and P(6) / P(7) = 1.25: about 5 sd apart at this size),
    alpha (on 1 <= s <= 6) and p (on s >= 6) are recovered inside their intervals."""
    rng = np.random.default_rng(13)
    s_all = np.arange(0, 200)
    pmf = np.where(s_all <= 6, s_all**1.5, 6**1.5 * 0.8 ** (s_all - 6.0))
    s = rng.choice(s_all, 10000, p=pmf / pmf.sum())
    samples, _, _ = group_runs([record(x) for x in s])
    summ, _ = summarize_sample(next(iter(samples.values())), 200, seed=1)
    assert summ["peak"]["s"] == 6 and summ["peak"]["bin_width"] == 1
    assert summ["peak"]["ci"][0] <= 6 <= summ["peak"]["ci"][1]
    left, tail = summ["power_law_left"], summ["tail"]
    assert left["alpha_ci"][0] < 1.5 < left["alpha_ci"][1] and left["s_max"] == 6
    assert tail["p_ci"][0] < 0.8 < tail["p_ci"][1] and tail["s_start"] == 6
    # <s> / (1 + <s>) describes the tail only for a pure geometric law: here it does not
    assert not (summ["p_from_mean"]["p_ci"][0] < 0.8 < summ["p_from_mean"]["p_ci"][1])
    assert summ["fractions"]["above_40"]["value"] < 0.002  # 0.8^34 ~ 5e-4 of the tail: "very rare"


# ---- Kaplan-Meier ---------------------------------------------------------------------------------


def test_kaplan_meier_hand_computed():
    # clogs at 1, 2, 3; censored at 2 (S >= 2: at risk below 2 only) and 4
    km = kaplan_meier([1, 2, 2, 3, 4], [True, True, False, True, False])
    assert km.sizes.tolist() == [1, 2, 3]
    assert km.at_risk.tolist() == [5, 3, 2]
    assert km.survival == pytest.approx([4 / 5, 4 / 5 * 2 / 3, 4 / 5 * 2 / 3 * 1 / 2])
    assert km(0) == 1 and km(3.5) == pytest.approx(4 / 15) and np.isnan(km(5))
    assert km_median(km)["median"] == 3


def test_kaplan_meier_without_censoring_is_the_empirical_survival():
    rng = np.random.default_rng(6)
    s = rng.integers(0, 40, 500)
    km = kaplan_meier(s, np.ones(s.size, bool))
    grid = np.arange(0, 40)
    assert km(grid) == pytest.approx([(s > g).mean() for g in grid], abs=1e-12)


def test_kaplan_meier_with_censoring_matches_analytic_survival():
    """Geometric sizes, P(S > s) = p^(s+1), independent censoring: the truth lies inside the pointwise
    99.7 % (3 sd) band at 5 sizes (a correct estimator fails this with probability < 1.5 %); treating
    the censored runs as clogs falls far below it."""
    rng = np.random.default_rng(7)
    p = 0.92
    true_s = geometric(rng, p, 4000)
    limit = geometric(rng, 0.96, true_s.size) + 1
    clogged = true_s < limit
    s = np.where(clogged, true_s, limit)
    assert 0.3 < 1 - clogged.mean() < 0.8  # a real share of censored runs
    km = kaplan_meier(s, clogged, level=0.997)
    grid = np.array([0, 5, 10, 20, 30])
    truth = p ** (grid + 1)
    lo, hi = km.band(grid)
    assert np.all((lo < truth) & (truth < hi))
    assert np.all(hi - lo < 0.06)  # and the band is informative (3 Greenwood sd <~ 0.015 here)
    naive = kaplan_meier(s, np.ones(s.size, bool))
    assert naive(20) < km.band(20)[0] - 0.05


def test_kaplan_meier_median_not_reached():
    km = kaplan_meier([3, 500, 500, 500], [True, False, False, False])
    med = km_median(km)
    assert med["median"] is None and not med["reached"] and med["lower_bound"] == 500


# ---- <s>(D) ---------------------------------------------------------------------------------------


def test_fit_divergent_exact_data():
    d = np.array([3.0, 3.25, 3.5, 3.75, 4.0])
    m = PAPER["A"] / (PAPER["D_c"] - d) ** PAPER["gamma"]
    fit = fit_divergent(d, m, np.full(d.size, 0.05))
    assert fit["A"] == pytest.approx(PAPER["A"], rel=1e-4)
    assert fit["D_c"] == pytest.approx(PAPER["D_c"], rel=1e-5)
    assert fit["gamma"] == pytest.approx(PAPER["gamma"], rel=1e-4)
    assert fit["chi2"] < 1e-8 and not fit["at_bound"]
    assert fit_divergent(d[:3], m[:3], np.full(3, 0.05))["A"] is None  # 3 points, 3 parameters: no fit


def test_mean_size_vs_outlet_recovers_parameters_from_runs():
    """Runs with geometric sizes and <s>(D) = 123.8 / (4.75 - D)^1.5, 400 runs at each of 7 D: the
    bootstrap intervals of A, D_c, gamma contain the truth, and D_c is located to a fraction of d."""
    rng = np.random.default_rng(8)
    recs = []
    for D in np.arange(3.0, 4.6, 0.25):
        m = PAPER["A"] / (PAPER["D_c"] - D) ** PAPER["gamma"]
        recs += [record(s, D=D) for s in geometric(rng, m / (1 + m), 400)]
    samples, _, _ = group_runs(recs)
    summaries, boots = {}, {}
    for cfg, smp in samples.items():
        summaries[cfg], boots[cfg] = summarize_sample(smp, 400, seed=1)
    ser = mean_size_series(list(samples.values()), summaries, boots)
    assert ser["n_points_fitted"] == 7
    ci = ser["bootstrap"]["ci"]
    for key in ("A", "D_c", "gamma"):
        assert ci[key][0] < PAPER[key] < ci[key][1], key
    assert ci["D_c"][1] - ci["D_c"][0] < 0.5  # about 0.15 d at this size (8 seeds tried: 0.13 - 0.2)
    assert ser["comparison"]["favoured"] == "divergent"


def test_information_criterion_picks_the_generating_form():
    rng = np.random.default_rng(9)
    sig = np.full(7, 0.03)
    d = np.linspace(3.0, 4.5, 7)
    m_div = PAPER["A"] / (PAPER["D_c"] - d) ** PAPER["gamma"] * np.exp(rng.normal(0, 0.03, d.size))
    comp = compare_mean_size_models(d, m_div, sig)
    assert comp["favoured_by_AIC"] == comp["favoured_by_BIC"] == "divergent"
    assert comp["delta_AIC"] > 10
    d2 = np.linspace(1.0, 6.0, 7)
    m_exp = 2.0 * np.exp(0.15 * d2**2) * np.exp(rng.normal(0, 0.03, d2.size))
    comp = compare_mean_size_models(d2, m_exp, sig)
    assert comp["favoured_by_AIC"] == comp["favoured_by_BIC"] == "exponential"
    assert comp["divergent"]["criteria"]["n_params"] == 3 and comp["exponential"]["criteria"]["n_points"] == 7


def test_divergent_fit_of_data_that_do_not_grow_gives_no_critical_outlet():
    d = np.array([3.0, 3.5, 4.0, 4.5])
    fit = fit_divergent(d, 100 * np.exp(-d), np.full(4, 0.05))  # <s> falling with D
    assert fit["gamma"] == 0 and fit["D_c"] is None and "no divergence" in fit["status"]


def test_information_criteria_count_points_and_parameters():
    sig = np.full(5, 0.1)
    ic = information_criteria(3.0, sig, 3)
    minus2lnL = 3.0 + 5 * math.log(2 * math.pi * 0.1**2)  # chi2 + sum ln(2 pi sigma^2)
    assert ic["AIC"] == pytest.approx(minus2lnL + 2 * 3) and ic["BIC"] == pytest.approx(minus2lnL + 3 * math.log(5))
    # a third parameter that buys a chi2 drop of 1 is not worth it (AIC +1), one of 10 is (AIC -8)
    assert information_criteria(2.0, sig, 3)["AIC"] - information_criteria(3.0, sig, 2)["AIC"] == pytest.approx(1)
    assert information_criteria(0.0, sig, 3)["AIC"] - information_criteria(10.0, sig, 2)["AIC"] == pytest.approx(-8)


# ---- critical angle -------------------------------------------------------------------------------


def test_logistic_critical_angle_recovered():
    rng = np.random.default_rng(10)
    theta = np.repeat([60, 70, 74, 76, 78, 80, 85], 80).astype(float)
    flows = rng.random(theta.size) < 1 / (1 + np.exp(-(theta - 77) / 2))
    fit = logistic_threshold_fit(theta, flows)
    assert fit["status"] == "ok"
    lo, hi = fit["theta_c_ci"]
    assert lo < 77 < hi and hi - lo < 3  # se ~ w / sqrt(n_eff) ~ 0.4 deg
    assert fit["width"] == pytest.approx(2, rel=0.5)


def test_logistic_separated_data_gives_a_bracket_not_a_number():
    theta = np.repeat([60.0, 75.0, 77.0, 80.0], 20)
    fit = logistic_threshold_fit(theta, theta >= 77)
    assert fit["theta_c"] is None and fit["bracket"] == [75.0, 77.0]
    assert logistic_threshold_fit(theta, np.zeros(theta.size, bool))["bracket"] == [80.0, None]


# ---- the whole analysis ---------------------------------------------------------------------------


def test_analyze_writes_report_and_figures(tmp_path):
    rng = np.random.default_rng(11)
    res = analyze(paper_like_records(rng), tmp_path, n_boot=200)
    for name in ("fig2", "fig3", "fig4", "fig5", "fig6", "fig7"):
        path = res["figures"][name]
        assert path and open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n", name
    assert res["skipped"] == {}
    text = (tmp_path / "report.md").read_text()
    assert json.loads((tmp_path / "analysis.json").read_text())["input"]["n_used"] == res["input"]["n_used"]
    div = res["mean_size_vs_D"]["comparison"]["divergent"]
    # the report states the fit it computed (analysis.json's numbers), not only the paper's
    from pyclog.analysis.report import _f

    assert f"A = {_f(div['A'], 4)}" in text and f"D_c = {_f(div['D_c'], 4)}" in text
    assert f"gamma = {_f(div['gamma'], 3)}" in text
    assert res["input"]["n_configurations"] == 12  # the float D ratios grouped
    # critical angle of the angle series: truth 77 deg
    fit = res["angle"][0]["logistic"]
    assert fit["theta_c_ci"][0] < 77 < fit["theta_c_ci"][1]
    ref = next(c for c in res["configurations"] if c["label"] == res["reference"]["label"])
    assert ref["n_runs"] == 300 and res["reference"]["is_paper_configuration"]
    m_true = PAPER["A"] / (PAPER["D_c"] - 3) ** PAPER["gamma"]
    assert ref["mean_size"]["ci"][0] < m_true < ref["mean_size"]["ci"][1]


def test_degenerate_inputs_do_not_crash(tmp_path):
    # nothing at all
    res = analyze([], tmp_path / "empty", n_boot=50)
    assert "No usable run" in (tmp_path / "empty" / "report.md").read_text()
    assert res["figures"]["fig2"] is None and "fig2" in res["skipped"]
    # every run censored: no clog, no peak, <s> only bounded from below
    recs = [record(5000, False, reason="emptied", seed=i) for i in range(5)]
    res = analyze(recs, tmp_path / "censored", n_boot=50)
    c = res["configurations"][0]
    assert c["peak"]["s"] is None and c["mean_size"]["value"] is None and c["mean_size"]["lower_bound"] == 5000
    assert c["tail"]["p"] is None and c["fractions"]["censored"]["value"] == 1
    assert "No run clogged" in (tmp_path / "censored" / "report.md").read_text()
    # a single D, three runs: the per-configuration numbers, no <s>(D) fit
    res = analyze([record(4), record(6), record(9)], tmp_path / "single", n_boot=50)
    assert res["configurations"][0]["mean_size"]["value"] == pytest.approx(19 / 3)
    assert res["mean_size_vs_D"].get("comparison") is None
    text = (tmp_path / "single" / "report.md").read_text()
    assert "no ⟨s⟩(D)" in text and "<s>" not in text and "fig5 skipped" in text
    # two D: points but no fit; bad records left out and counted
    bad = [{"avalanche_size": 3}, record(2, reason="plate_closed"), {**record(3), "censored": True}]
    res = analyze([record(4), record(5, D=3.5), record(8, D=3.5), *bad], tmp_path / "two", n_boot=50)
    assert sum(res["input"]["excluded"].values()) == 3 and res["input"]["n_used"] == 3
    assert "no <s>(D) fit" in res["mean_size_vs_D"]["status"]


def test_main_reads_a_results_file(tmp_path, capsys):
    rng = np.random.default_rng(12)
    results = [RunResult(seed=i, avalanche_size=int(s), clogged=True, censored=False, end_reason="clogged",
                         clog_time_s=0.1, open_time_s=0.2, settled=True, end_time_s=0.5, n_grains=150, outlet_d=3.0)
               for i, s in enumerate(geometric(rng, 0.8, 30))]
    path = tmp_path / "runs.h5"
    write_runs(path, tiny(), results)
    assert main([str(path), "--out", str(tmp_path / "out"), "--bootstrap", "50"]) == 0
    assert "30 runs in 1 configuration" in capsys.readouterr().out
    assert (tmp_path / "out" / "report.md").exists() and (tmp_path / "out" / "fig2_ps_linear.png").exists()
    assert main([str(tmp_path / "missing.h5")]) == 2
    # RunResult objects are accepted as records too
    assert group_runs(results)[0][next(iter(group_runs(results)[0]))].n_runs == 30


def test_analyze_compares_two_result_sets_on_the_tail(tmp_path):
    """--compare: the same configuration in two sets, one with 5% near-draining runs (s >= N/3, drained);
    the report has the tail fractions, the comparison rows (Fisher p small) and the survival figures."""
    rng = np.random.default_rng(5)
    n = 300
    a = [record(int(s), n_grains=n, seed=k) for k, s in enumerate(rng.geometric(0.15, 300))]
    b = [record(int(s), n_grains=n, seed=k) if k % 20 else record(150, clogged=False, n_grains=n, seed=k, reason="drained")
         for k, s in enumerate(rng.geometric(0.15, 300))]
    res = analyze(a, tmp_path / "cmp", n_boot=50, tail_threshold=40, compare_records=b, labels=("one", "two"))
    assert [x["threshold"] for x in res["tails"][0]["fractions"]] == [100, 40]
    (row,) = res["comparison"]
    t100 = row["tails"][0]
    assert (t100["a"]["k"], t100["b"]["k"]) == (0, 15) and t100["fisher_p"] < 1e-3
    text = (tmp_path / "cmp" / "report.md").read_text()
    assert "## Comparison: one against two" in text and "## The tail: runs with s >= T" in text
    for name in ("fig8_survival", "compare_survival_1"):
        assert res["figures"][name] and Path(res["figures"][name]).stat().st_size > 10_000
