"""The numbers behind the report: one summary per configuration, the <s>(D) series, the cone-angle series.

All sizes are avalanche sizes in grains; D in grain diameters d; angles in degrees. Bootstrap intervals
resample runs (with their censoring flags) within each configuration; each configuration draws from its
own random stream, seeded by (seed, configuration), so a result does not depend on what else is analysed.
"""

from __future__ import annotations

import math
import zlib

import numpy as np

from pyclog.analysis.distributions import (
    LEVEL,
    bootstrap_summaries,
    default_bin_width,
    fraction_above,
    fraction_clogged_below,
    peak_size,
    percentile_interval,
    proportion,
    size_histogram,
)
from pyclog.analysis.fits import (
    bootstrap_mean_size_fits,
    compare_mean_size_models,
    geometric_fit,
    logistic_threshold_fit,
    p_from_mean,
    power_law_fit,
)
from pyclog.analysis.records import Configuration, Sample
from pyclog.analysis.survival import kaplan_meier, km_median

NO_FLOW_BELOW = 3  # s < 3: the hopper clogged without flowing (arches formed during filling), as in the paper
RARE_ABOVE = 40  # "s > 40 is very rare" at D = 3 d
FREQUENT_ABOVE = 10  # "larger theta makes s > 10 more frequent"
MIN_CLOGS_FOR_MEAN_FIT = 5  # fewer clogs give no usable bootstrap error on ln <s>
UNIT_HISTOGRAM_UP_TO = 100  # a unit-bin P(s) is kept up to here (figure 6, inset of figure 3)


def rng_for(seed: int, config: Configuration) -> np.random.Generator:
    return np.random.default_rng([int(seed), zlib.crc32(config.label().encode())])


def _peak_block(value, boot_peaks, level):
    finite = boot_peaks[np.isfinite(boot_peaks)]
    return {"s": value, "ci": percentile_interval(finite, level) if value is not None else [None, None],
            "bootstrap_agreement": float(np.mean(finite == value)) if (value is not None and finite.size) else None}


def _unit_part(h, s_max) -> dict:
    d = h.as_dict()
    keep = [i for i, x in enumerate(d["s"]) if x <= s_max]
    return {k: ([v[i] for i in keep] if isinstance(v, list) else v) for k, v in d.items()}


def summarize_sample(sample: Sample, n_boot: int, seed: int, level: float = LEVEL) -> tuple[dict, dict]:
    """Every per-configuration number. Returns (summary dict, bootstrap arrays {"mean": ...}).

    summary keys: config, n_runs, n_clogged, n_censored, censored_by_reason, histogram (P(s) in
    Freedman-Diaconis bins), histogram_unit (unit bins, s <= max(100, peak)), peak,
    second_peak (mode of s >= 3), mean_size (<s> = sum of s over all runs / number of clogs, with its
    bootstrap interval and the standard error of ln <s>), mean_size_clogged_only, power_law_left,
    tail (geometric fit right of the peak), p_from_mean, geometric_all_runs, fractions, kaplan_meier,
    median, rescaled_decay (<s> / s_c = -<s> ln p, the slope of ln P(s / <s>) right of the peak).
    """
    rng = rng_for(seed, sample.config)
    s, c = sample.sizes, sample.clogged
    n_clog = sample.n_clogged
    width = default_bin_width(s[c])
    peak = peak_size(s, c, 0, width)
    s_peak = None if peak is None else int(round(peak))  # the integer split between left and right fits
    boot = bootstrap_summaries(s, c, n_boot, rng, tail_start=s_peak if peak is not None else 0, peak_width=width)
    boot2 = bootstrap_summaries(s, c, n_boot, rng, peak_min=NO_FLOW_BELOW, peak_width=width)
    mean = float(s.sum() / n_clog) if n_clog else None
    bm = boot["mean"]
    finite = bm[np.isfinite(bm) & (bm > 0)]
    sigma_log = float(np.std(np.log(finite), ddof=1)) if finite.size > 2 else None
    mean_block = {"value": mean, "ci": percentile_interval(bm, level) if mean is not None else [None, None],
                  "sigma_log": sigma_log, "fraction_bootstrap_without_clog": float(np.mean(~np.isfinite(bm))) if bm.size
                  else None, "lower_bound": None if mean is not None else (float(s.mean()) if s.size else None),
                  "estimator": "sum of s over all runs / number of clogs (= mean of s when nothing is censored)"}
    tail = geometric_fit(s, c, s_start=s_peak) if peak is not None else {"status": "no clog", "p": None}
    if peak is not None and "p_tail" in boot:
        tail["p_ci_bootstrap"] = percentile_interval(boot["p_tail"], level)
    left = power_law_fit(s, c, s_max=s_peak, s_min=1) if peak is not None else {"status": "no clog", "alpha": None}
    pm = p_from_mean(mean, mean_block["ci"]) if mean is not None else {"p": None, "p_ci": [None, None]}
    rescaled = {"value": None, "ci": [None, None]}
    if mean is not None and tail.get("p") is not None and 0 < tail["p"] < 1:
        rescaled["value"] = -mean * math.log(tail["p"])
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = -bm * np.log(boot["p_tail"])
        lam = lam[np.isfinite(lam)]
        rescaled["ci"] = percentile_interval(lam, level)
        rescaled["sigma"] = float(np.std(lam, ddof=1)) if lam.size > 2 else None
    km = kaplan_meier(s, c, level)
    summary = {
        "config": sample.config.as_dict(), "label": sample.config.label(), "n_runs": sample.n_runs,
        "n_clogged": n_clog, "n_censored": sample.n_censored, "censored_by_reason": sample.censored_by_reason(),
        "histogram": size_histogram(s, c, width, level).as_dict(),
        "histogram_unit": _unit_part(size_histogram(s, c, 1, level), max(UNIT_HISTOGRAM_UP_TO, s_peak or 0)),
        "peak": {**_peak_block(peak, boot["peak"], level), "bin_width": width, "split_s": s_peak},
        "second_peak": {**_peak_block(peak_size(s, c, NO_FLOW_BELOW, width), boot2["peak"], level), "bin_width": width},
        "mean_size": mean_block,
        "mean_size_clogged_only": float(s[c].mean()) if n_clog else None,
        "power_law_left": left, "tail": tail, "p_from_mean": pm,
        "geometric_all_runs": geometric_fit(s, c, 0, level),
        "fractions": {"censored": proportion(sample.n_censored, sample.n_runs, level),
                      "clogged_without_flow": fraction_clogged_below(s, c, NO_FLOW_BELOW, level),
                      "above_10": fraction_above(s, c, FREQUENT_ABOVE, level),
                      "above_40": fraction_above(s, c, RARE_ABOVE, level)},
        "kaplan_meier": km.as_dict(), "median": km_median(km), "rescaled_decay": rescaled,
    }
    return summary, boot


def mean_size_series(samples: list[Sample], summaries: dict, boots: dict, level: float = LEVEL) -> dict:
    """<s>(D) for one series of configurations (same theta and N), and the fits of both forms.

    A point enters the fits when it has at least 5 clogs, <s> > 0 and a bootstrap error on ln <s>.
    Returns {points: [...], n_points_fitted, comparison (compare_mean_size_models), bootstrap (parameter
    intervals), status, notes}.
    """
    samples = sorted(samples, key=lambda x: x.config.outlet_d)
    points, notes = [], []
    for smp in samples:
        summ = summaries[smp.config]
        m = summ["mean_size"]
        reason = None
        if smp.n_clogged < MIN_CLOGS_FOR_MEAN_FIT:
            reason = f"{smp.n_clogged} clog(s), {MIN_CLOGS_FOR_MEAN_FIT} needed"
        elif not m["value"] or m["value"] <= 0:
            reason = "<s> = 0"
        elif m["sigma_log"] is None or not np.isfinite(m["sigma_log"]):
            reason = "no bootstrap error"
        points.append({"outlet_d": smp.config.outlet_d, "mean_size": m["value"], "ci": m["ci"],
                       "sigma_log": m["sigma_log"], "lower_bound": m["lower_bound"], "n_runs": smp.n_runs,
                       "n_clogged": smp.n_clogged, "n_censored": smp.n_censored, "fitted": reason is None,
                       "not_fitted_because": reason})
    used = [p for p in points if p["fitted"]]
    out = {"points": points, "n_points_fitted": len(used), "comparison": None, "bootstrap": None, "notes": notes}
    if len(used) < 3:
        out["status"] = (f"{len(used)} outlet size(s) with a usable <s>: no <s>(D) fit (3 needed for "
                         "C exp(k D^2), 4 for A / (D_c - D)^gamma)")
        return out
    d = np.array([p["outlet_d"] for p in used])
    m = np.array([p["mean_size"] for p in used])
    sig = np.array([p["sigma_log"] for p in used])
    if np.any(sig <= 0):
        floor = float(sig[sig > 0].min()) if np.any(sig > 0) else 0.01
        notes.append(f"a zero bootstrap error on ln <s> was raised to {floor:.3g}")
        sig = np.maximum(sig, floor)
    out["comparison"] = compare_mean_size_models(d, m, sig)
    mb = np.stack([boots[smp.config]["mean"] for smp, p in zip(samples, points, strict=True) if p["fitted"]], axis=1)
    out["bootstrap"] = bootstrap_mean_size_fits(d, mb, sig, level)
    out["status"] = "ok"
    return out


def collapse_consistency(summaries: list[dict]) -> dict:
    """Whether the rescaled tail slopes <s> / s_c agree across D (the collapse of figure 4).

    Chi-square of the values about their weighted mean, bootstrap standard deviations as errors.
    """
    vals = [(x["rescaled_decay"]["value"], x["rescaled_decay"].get("sigma")) for x in summaries]
    vals = [(v, s) for v, s in vals if v is not None and s]
    if len(vals) < 2:
        return {"status": "fewer than 2 outlet sizes with a tail fit", "n": len(vals)}
    v = np.array([x[0] for x in vals])
    w = 1 / np.array([x[1] for x in vals]) ** 2
    mean = float((w * v).sum() / w.sum())
    c2 = float((w * (v - mean) ** 2).sum())
    from scipy.stats import chi2

    return {"status": "ok", "n": len(vals), "weighted_mean": mean, "chi2": c2, "dof": len(vals) - 1,
            "p_value": float(chi2.sf(c2, len(vals) - 1))}


def flow_event(sizes, clogged, threshold: int | None):
    """Per run: True where the flow did not clog (censored), or, with a threshold, clogged above it."""
    ev = ~np.asarray(clogged, bool)
    if threshold is not None:
        ev = ev | (np.asarray(sizes) > threshold)
    return ev


def angle_series(samples: list[Sample], summaries: dict, threshold: int | None = None,
                 level: float = LEVEL) -> dict:
    """The cone-angle series at one D and N: per-angle numbers, the critical angle, the median bracket.

    The critical angle theta_c is where half the runs do not clog: logistic fit of the per-run event
    "the run ended without a clog" (censored: flow still on at the time limit, hopper drained or
    emptied; with a threshold also "clogged after more than threshold grains"). Censored runs are never
    counted as clogs. The Kaplan-Meier median is a second, model-free look: theta_c lies between the
    largest angle whose median is reached and the smallest whose median is not.
    """
    samples = sorted(samples, key=lambda x: x.config.theta_deg)
    per_angle = []
    th_all, ev_all = [], []
    for smp in samples:
        summ = summaries[smp.config]
        ev = flow_event(smp.sizes, smp.clogged, threshold)
        th_all.append(np.full(smp.n_runs, smp.config.theta_deg))
        ev_all.append(ev)
        per_angle.append({"theta_deg": smp.config.theta_deg, "n_runs": smp.n_runs, "n_clogged": smp.n_clogged,
                          "censored_by_reason": summ["censored_by_reason"],
                          "no_clog": proportion(int(ev.sum()), smp.n_runs, level),
                          "censored": summ["fractions"]["censored"],
                          "clogged_without_flow": summ["fractions"]["clogged_without_flow"],
                          "above_10": summ["fractions"]["above_10"], "peak": summ["peak"],
                          "second_peak": summ["second_peak"], "median": summ["median"]})
    fit = logistic_threshold_fit(np.concatenate(th_all), np.concatenate(ev_all), level)
    reached = [a["theta_deg"] for a in per_angle if a["median"]["reached"]]
    unreached = [a["theta_deg"] for a in per_angle if not a["median"]["reached"]]
    bracket = None
    if unreached:
        lo = max([t for t in reached if t < min(unreached)], default=None)
        bracket = [lo, min(unreached)]
    first = samples[0].config
    return {"outlet_d": first.outlet_d, "n_grains": first.n_grains, "threshold": threshold,
            "event": "the run ended without a clog" + (f", or clogged with s > {threshold}" if threshold else ""),
            "per_angle": per_angle, "logistic": fit, "median_bracket": bracket}

