"""The right tail of P(s) in a comparison of two samples: tail fractions, exact tests, survival on log axes.

KS and Mann-Whitney are driven by the body of the distribution: a few per cent of runs that nearly
drain (s of the order of N/3 or more) move the empirical CDF by a few per cent only, which KS cannot
see on a few hundred runs. The tail is compared directly here:

- tail fraction f(T): the fraction of runs with s >= T grains, with the exact (Clopper-Pearson)
  binomial interval. A clogged run counts by its s; a censored run with s >= T is in the tail (its
  size S >= s >= T); a censored run with s < T is undetermined and left out of the denominator.
- two samples: Fisher's exact test on the 2 x 2 table (in the tail, not) of the determined runs; where
  both samples ran the same seeds, McNemar's exact test on the paired outcomes (`mcnemar_exact`).
- beside it, KS and the k-sample Anderson-Darling test (which weights the tails of the CDF more) on
  the sizes of the clogged runs.
- the survival S(s) = P(S > s) (Kaplan-Meier, censored runs as lower bounds) drawn on log axes,
  where a tail difference is visible at a glance.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import stats

from pyclog.analysis.distributions import LEVEL


def clopper_pearson(k: int, n: int, level: float = LEVEL) -> list:
    """Exact binomial interval [lo, hi] for k successes in n trials ([None, None] when n = 0)."""
    if n <= 0:
        return [None, None]
    a = 1 - level
    lo = 0.0 if k <= 0 else float(stats.beta.ppf(a / 2, k, n - k + 1))
    hi = 1.0 if k >= n else float(stats.beta.ppf(1 - a / 2, k + 1, n - k))
    return [lo, hi]


def fraction_fisher(k_a: int, n_a: int, k_b: int, n_b: int) -> float:
    """Two-sided Fisher exact p that k_a of n_a runs and k_b of n_b runs come from one fraction (independent
    samples; for the same seeds run two ways, mcnemar_exact)."""
    return float(stats.fisher_exact([[k_a, n_a - k_a], [k_b, n_b - k_b]]).pvalue)


def mcnemar_exact(only_a: int, only_b: int) -> float:
    """Two-sided exact McNemar p of paired yes/no outcomes (the same seeds run two ways), from the
    discordant pairs: only_a seeds say yes in sample a alone, only_b in b alone (the binomial test at 1/2)."""
    n = only_a + only_b
    return 1.0 if n == 0 else float(stats.binomtest(only_a, n, 0.5).pvalue)


def tail_fraction(sizes, clogged, threshold: int, level: float = LEVEL) -> dict:
    """{threshold, k, n, value, ci, n_undetermined}: the fraction of runs with s >= threshold (grains)."""
    s, c = np.asarray(sizes), np.asarray(clogged, bool)
    inside = s >= threshold
    known = c | inside
    k, n = int(inside[known].sum()), int(known.sum())
    return {"threshold": int(threshold), "k": k, "n": n, "value": (k / n if n else None),
            "ci": clopper_pearson(k, n, level), "n_undetermined": int((~known).sum())}


def compare_tails(a_sizes, a_clogged, b_sizes, b_clogged, threshold: int, level: float = LEVEL) -> dict:
    """Tail fractions of two samples at one threshold and Fisher's exact two-sided p-value."""
    fa = tail_fraction(a_sizes, a_clogged, threshold, level)
    fb = tail_fraction(b_sizes, b_clogged, threshold, level)
    table = [[fa["k"], fa["n"] - fa["k"]], [fb["k"], fb["n"] - fb["k"]]]
    p = fraction_fisher(fa["k"], fa["n"], fb["k"], fb["n"]) if fa["n"] and fb["n"] else None
    return {"threshold": int(threshold), "a": fa, "b": fb, "fisher_p": p, "table": table}


def default_thresholds(n_grains: int | None, user: int | None = None) -> list[int]:
    """N/3 (rounded up; a run that takes a third of the bed has nearly drained it) and the user's threshold."""
    out = []
    if n_grains:
        out.append(int(math.ceil(n_grains / 3)))
    if user is not None and int(user) not in out:
        out.append(int(user))
    return out


def ks_ad(a, b) -> dict:
    """KS and k-sample Anderson-Darling p-values of two samples of sizes (None where a sample has < 2 values)."""
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.size < 2 or b.size < 2:
        return {"ks_p": None, "ks_statistic": None, "ad_p": None, "ad_statistic": None}
    ks = stats.ks_2samp(a, b)
    if np.unique(np.concatenate([a, b])).size < 2:
        ad_stat, ad_p = 0.0, 1.0
    else:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # anderson_ksamp warns when it caps its p-value to [0.001, 0.25]
            ad = stats.anderson_ksamp([a, b])
        ad_stat, ad_p = float(ad.statistic), float(ad.pvalue)
    return {"ks_p": float(ks.pvalue), "ks_statistic": float(ks.statistic), "ad_p": ad_p, "ad_statistic": ad_stat,
            "ad_note": "scipy caps the Anderson-Darling p-value to [0.001, 0.25]"}


def compare_samples(a_sizes, a_clogged, b_sizes, b_clogged, thresholds, level: float = LEVEL) -> dict:
    """Body and tail of two samples: KS and Anderson-Darling on the clogged sizes, and the tail fractions
    with Fisher's exact test at each threshold (grains)."""
    a_s, a_c = np.asarray(a_sizes), np.asarray(a_clogged, bool)
    b_s, b_c = np.asarray(b_sizes), np.asarray(b_clogged, bool)
    out = ks_ad(a_s[a_c], b_s[b_c])
    out["n"] = [int(a_s.size), int(b_s.size)]
    out["tails"] = [compare_tails(a_s, a_c, b_s, b_c, t, level) for t in thresholds]
    return out


def survival_curve(sizes, clogged):
    """(s, S) steps of the Kaplan-Meier survival S(s) = P(S > s) for plotting, s >= 1 (log axes)."""
    from pyclog.analysis.survival import kaplan_meier

    km = kaplan_meier(sizes, clogged)
    s = np.concatenate([[0], km.sizes])
    surv = np.concatenate([[1.0], km.survival])
    return s, surv, km


def survival_figure(samples: dict, path, thresholds=(), title: str = "", bands: int | None = None) -> str:
    """Survival P(S > s) of each sample {label: (sizes, clogged)} on log-log and semi-log axes, with the
    pointwise Kaplan-Meier band (of the first `bands` samples; all when None) and the tail thresholds
    marked; returns the file written."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 4))
    for k, (label, (sizes, clogged)) in enumerate(samples.items()):
        s, surv, km = survival_curve(sizes, clogged)
        colour = f"C{k}"
        n = len(np.asarray(sizes))
        for ax in axes:
            ax.step(np.maximum(s, 0.5), surv, where="post", color=colour, label=f"{label} (n = {n})")
            if km.sizes.size and (bands is None or k < bands):
                ax.fill_between(km.sizes, km.lower, km.upper, step="post", color=colour, alpha=0.15, lw=0)
    for ax in axes:
        for t in thresholds:
            ax.axvline(t, color="0.4", ls=":", lw=1)
        ax.set_yscale("log")
        ax.set_xlabel("avalanche size s (grains)")
        ax.set_ylabel("P(S > s), Kaplan-Meier")
        ax.grid(alpha=0.3, which="both")
    axes[0].set_xscale("log")
    axes[0].set_title("survival, log-log")
    axes[1].set_title("survival, semi-log" + (f" (dotted: s = {', '.join(str(t) for t in thresholds)})"
                                              if thresholds else ""))
    axes[0].legend(fontsize=7.5)
    if title:
        fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return str(path)


# ---- pyclog analyze: per configuration, and two result sets side by side ------------------------------


def tail_summaries(samples: dict, user_threshold: int | None = None, level: float = LEVEL) -> list[dict]:
    """{config, thresholds: [tail_fraction ...]} for each configuration of analysis.records.group_runs."""
    return [{"config": cfg.as_dict(), "label": cfg.label(),
             "fractions": [tail_fraction(smp.sizes, smp.clogged, t, level)
                           for t in default_thresholds(cfg.n_grains, user_threshold)]}
            for cfg, smp in samples.items()]


def compare_groups(samples: dict, others: dict, user_threshold: int | None = None, level: float = LEVEL) -> list[dict]:
    """compare_samples for every configuration present in both groupings (a = samples, b = others)."""
    out = []
    for cfg in samples:
        if cfg in others:
            a, b = samples[cfg], others[cfg]
            row = compare_samples(a.sizes, a.clogged, b.sizes, b.clogged,
                                  default_thresholds(cfg.n_grains, user_threshold), level)
            out.append({"config": cfg.as_dict(), "label": cfg.label(), **row})
    return out


def render_tails(res: dict) -> list[str]:
    """The report.md lines of the tail fractions and of the comparison (if any)."""
    def frac(x):
        v = x["value"]
        if v is None:
            return "n/a"
        lo, hi = x["ci"]
        return f"{x['k']}/{x['n']} = {v:.3g} [{lo:.3g}, {hi:.3g}]"

    L = []
    if res.get("tails"):
        L += ["## The tail: runs with s >= T", "",
              "Fraction of runs with s >= T over all runs (a censored run with s >= T is in the tail, one with "
              "s < T is left out), exact (Clopper-Pearson) intervals. T = N/3 (a run that took a third of the "
              "bed has nearly drained it) and the --tail-threshold, if given.", "",
              "| configuration | T (grains) | runs with s >= T | censored runs left out |", "|---|---|---|---|"]
        for t in res["tails"]:
            for x in t["fractions"]:
                L.append(f"| {t['label']} | {x['threshold']} | {frac(x)} | {x['n_undetermined']} |")
        L.append("")
    comp = res.get("comparison")
    if comp is not None:
        names = res.get("comparison_labels", ["A", "B"])
        L += [f"## Comparison: {names[0]} against {names[1]}", ""]
        if not comp:
            L += ["No configuration is present in both result sets.", ""]
        else:
            L += ["Body: KS and k-sample Anderson-Darling (p capped to [0.001, 0.25] by scipy) on the clogged "
                  "runs' sizes. Tail: Fisher's exact test on the fractions of runs with s >= T. Judge agreement "
                  "on the tail rows as well as on the body: KS cannot see a difference of a few per cent of "
                  "near-draining runs.", "",
                  f"| configuration | runs | KS p | AD p | T | {names[0]}: s >= T | {names[1]}: s >= T | Fisher p |",
                  "|---|---|---|---|---|---|---|---|"]
            for c in comp:
                for k, t in enumerate(c["tails"]):
                    head = (f"| {c['label']} | {c['n'][0]} / {c['n'][1]} | {_p(c['ks_p'])} | {_p(c['ad_p'])} "
                            if k == 0 else "| | | | ")
                    L.append(head + f"| {t['threshold']} | {frac(t['a'])} | {frac(t['b'])} | {_p(t['fisher_p'])} |")
            L.append("")
    return L


def _p(p):
    return "n/a" if p is None else f"{p:.3g}"
