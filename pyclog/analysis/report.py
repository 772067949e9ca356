"""`pyclog analyze`: every statistic of the paper's figures 2-6 from run records, figures and report.md.

analyze(records, out_dir) groups the runs by configuration (D, theta, N), computes the per-configuration
numbers (summary.summarize_sample), the <s>(D) fits of the flat series, the collapse, the cone-angle
series and the critical angle, draws the figures, writes report.md (each number beside the paper's) and
analysis.json, and returns the same numbers as a JSON-ready dict (non-finite values as None).

Over 600 lines: the report's sections (one per figure of the paper) each compute, state and compare
their numbers in one function, in the order the report reads; the statistics themselves are in
summary, fits, distributions, tails and survival, the drawing in figures.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
import os
import sys
from pathlib import Path

import numpy as np

from pyclog.analysis import figures
from pyclog.analysis.arches import arch_distributions, arch_section
from pyclog.analysis.distributions import LEVEL, size_histogram
from pyclog.analysis.records import Configuration, _as_dict, group_runs, load_records
from pyclog.analysis.summary import RARE_ABOVE, angle_series, collapse_consistency, mean_size_series, summarize_sample
from pyclog.analysis.tails import compare_groups, render_tails, survival_figure, tail_summaries
from pyclog.core.constants import PAPER_CRITICAL_ANGLE, PAPER_DIVERGENCE, PAPER_PEAK, PAPER_SECOND_PEAK
from pyclog.datafiles import is_packaged, stored_campaigns
from pyclog.hopper.estimate import plural

PAPER = {"peak": PAPER_PEAK, **PAPER_DIVERGENCE, "theta_c": PAPER_CRITICAL_ANGLE, "second_peak": PAPER_SECOND_PEAK}
REFERENCE_D = 3.0
PAPER_FIT = f"{PAPER['A']:g} / |D - {PAPER['D_c']:g}|^{PAPER['gamma']:g}"
PAPER_TENSION = (f"the paper's own fit, {PAPER_FIT}, gives <s> = "
                 f"{PAPER['A'] / (PAPER['D_c'] - REFERENCE_D) ** PAPER['gamma']:.1f} at D = {REFERENCE_D:g} d, "
                 f"which is hard to square with its peak at s = {PAPER['peak']} and 's > 40 very rare' at the same "
                 "D; the rows above compare with each statement separately")
FIGURE_FILES = {"fig2": "fig2_ps_linear.png", "fig3": "fig3_ps_tails.png", "fig4": "fig4_collapse.png",
                "fig5": "fig5_mean_size_vs_D.png", "fig6": "fig6_ps_theta.png", "fig7": "fig7_critical_angle.png"}


# ---- choosing the configurations of each figure ---------------------------------------------------


def _flat(cfg: Configuration) -> bool:
    return abs(cfg.theta_deg) < 1e-6


def _reference(samples) -> Configuration | None:
    """The flat configuration closest to D = 3 d (most runs on ties): the one of figures 2 and 3."""
    flat = [c for c in samples if _flat(c) and samples[c].n_runs > 0]
    if not flat:
        return None
    return min(flat, key=lambda c: (abs(c.outlet_d - REFERENCE_D), -samples[c].n_runs))


def _series(samples, fixed, varying):
    """Configurations grouped by the fields `fixed`, keeping groups with >= 2 values of `varying`."""
    groups: dict[tuple, list] = {}
    for cfg in samples:
        groups.setdefault(tuple(getattr(cfg, f) for f in fixed), []).append(cfg)
    return {k: sorted(v, key=lambda c: getattr(c, varying)) for k, v in groups.items()
            if len({getattr(c, varying) for c in v}) >= 2}


def _flat_series(samples) -> list[Configuration] | None:
    """The flat-hopper configurations of one N with the most outlet sizes (figures 4 and 5)."""
    flat = {k: v for k, v in _series(samples, ("theta_deg", "n_grains"), "outlet_d").items() if abs(k[0]) < 1e-6}
    if not flat:
        return None
    return max(flat.values(), key=lambda v: (len(v), sum(samples[c].n_runs for c in v)))


def _clean(x):
    """JSON-ready copy: numpy to Python, non-finite floats to None, tuples to lists."""
    if isinstance(x, dict):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_clean(v) for v in x]
    if isinstance(x, np.ndarray):
        return _clean(x.tolist())
    if isinstance(x, np.bool_ | bool):
        return bool(x)
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        return float(x) if math.isfinite(x) else None
    return x


# ---- the analysis ---------------------------------------------------------------------------------


def analyze(records, out_dir, *, n_boot: int = 2000, seed: int = 1, level: float = LEVEL,
            angle_threshold: int | None = None, draw: bool = True, tail_threshold: int | None = None,
            compare_records=None, labels=("A", "B")) -> dict:
    """Analyse run records; write the figures, report.md and analysis.json into out_dir.

    records: run dicts as from pyclog.results.store.read_runs (or objects with as_dict()). n_boot: bootstrap
    replicas per configuration; seed: of the bootstrap streams; level: confidence of every interval;
    angle_threshold: with it, a clog after more than this many grains also counts as "no clog" in the
    critical-angle fit. tail_threshold: a tail size T (grains) reported beside N/3 (tails.py).
    compare_records: a second set of run records; every configuration in both is compared, body and tail
    (labels: the names of the two sets). Returns the results as a JSON-ready dict (also written to analysis.json):

    input (records read, used, left out and why), settings, configurations (one summary per (D, theta,
    N): see summary.summarize_sample), reference (the flat configuration of figures 2-3), mean_size_vs_D
    (points, the two fitted forms, AIC/BIC, bootstrap parameter intervals), collapse (the curves of
    figure 4 and the agreement of their tail slopes), angle (one entry per (D, N) series with >= 2
    angles: per-angle fractions, peaks, Kaplan-Meier medians, the logistic theta_c), figures (name:
    path or None), skipped (name: why), report (path of report.md).
    """
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    records = list(records or [])
    samples, excluded, n_records = group_runs(records)
    summaries, boots = {}, {}
    for cfg, smp in samples.items():
        summaries[cfg], boots[cfg] = summarize_sample(smp, n_boot, seed, level)
    res: dict = {"input": {"n_records": n_records, "n_used": sum(s.n_runs for s in samples.values()),
                           "excluded": excluded, "n_configurations": len(samples)},
                 "settings": {"n_boot": n_boot, "seed": seed, "level": level, "angle_threshold": angle_threshold},
                 "configurations": [summaries[c] for c in samples], "figures": {}, "skipped": {},
                 "notes": [PAPER_TENSION]}
    res["settings"]["tail_threshold"] = tail_threshold
    res["input"]["models"] = models = model_counts(records)
    if len(models) > 1:
        res["notes"].append(f"the runs were computed under {len(models)} contact models ("
                            + ", ".join(f"{m}: {plural(n, 'run')}" for m, n in models.items())
                            + "); each configuration pools them. Analyse the runs of one model at a time to "
                            "compare them (the model is the stored column `model`; unknown: stored before "
                            "pyclog recorded it).")
    res["tails"] = tail_summaries(samples, tail_threshold, level)
    others = None
    if compare_records is not None:
        others, _, _ = group_runs(list(compare_records))
        res["comparison"] = compare_groups(samples, others, tail_threshold, level)
        res["comparison_labels"] = list(labels)

    ref = _reference(samples)
    res["reference"] = None if ref is None else {"label": ref.label(), "config": ref.as_dict(),
                                                  "is_paper_configuration": abs(ref.outlet_d - REFERENCE_D) < 1e-6}

    flat = _flat_series(samples)
    if flat is None:
        res["mean_size_vs_D"] = {"status": "fewer than 2 outlet sizes in a flat-hopper series: no <s>(D)"}
        res["collapse"] = {"status": "fewer than 2 outlet sizes in a flat-hopper series", "curves": []}
    else:
        ser = mean_size_series([samples[c] for c in flat], summaries, boots, level)
        ser["theta_deg"], ser["n_grains"] = flat[0].theta_deg, flat[0].n_grains
        res["mean_size_vs_D"] = ser
        curves = []
        for c in flat:
            m = summaries[c]["mean_size"]["value"]
            if not m:
                continue
            h = size_histogram(samples[c].sizes, samples[c].clogged, width=max(1, round(m / 10)), level=level)
            curves.append({"outlet_d": c.outlet_d, "mean_size": m, "n_runs": samples[c].n_runs, "bin_width": h.width,
                           **{k: v.tolist() for k, v in h.scaled(m).items()}})
        res["collapse"] = {"status": "ok" if len(curves) >= 2 else "fewer than 2 outlet sizes with a clog",
                           "curves": curves, "consistency": collapse_consistency([summaries[c] for c in flat])}

    angle = _series(samples, ("outlet_d", "n_grains"), "theta_deg")
    res["angle"] = [angle_series([samples[c] for c in cfgs], summaries, angle_threshold, level)
                    for _, cfgs in sorted(angle.items())]
    primary = None
    if angle:
        primary = min(angle.values(), key=lambda v: (abs(v[0].outlet_d - REFERENCE_D), -len(v)))
    res["angle_primary"] = None if primary is None else {"outlet_d": primary[0].outlet_d,
                                                         "n_grains": primary[0].n_grains}

    res["arches"] = arch_distributions(records)
    if draw:
        _draw(res, summaries, ref, primary, out)
        _draw_survival(res, samples, others, labels, out)
    res["report"] = str(out / "report.md")
    clean = _clean(res)
    _write_whole(out / "report.md", render_report(clean))
    _write_whole(out / "analysis.json", json.dumps(clean, indent=1))
    return clean


def _write_whole(path: Path, text: str):
    """Write a file whole or not at all (PATH.tmp, then renamed over PATH): a full disk leaves no
    empty or cut file, and a reader never sees half of one."""
    tmp = path.with_name(path.name + ".tmp")
    try:
        tmp.write_text(text)
        os.replace(tmp, path)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def model_counts(records) -> dict[str, int]:
    """{contact model identity: runs} of the records (pyclog.core.model_id); "unknown" for runs stored
    before the model was recorded."""
    out: dict[str, int] = {}
    for record in records:
        try:
            m = _as_dict(record).get("model") or "unknown"
        except (TypeError, ValueError):
            continue
        out[m] = out.get(m, 0) + 1
    return dict(sorted(out.items()))


def _draw(res, summaries, ref, primary, out: Path):
    figs, skipped = res["figures"], res["skipped"]

    def attempt(name, ok, why, fn, *args):
        if not ok:
            skipped[name] = why
            figs[name] = None
            return
        try:
            figs[name] = fn(*args, out / FIGURE_FILES[name])
        except Exception as exc:  # a figure must never stop the report
            skipped[name] = f"drawing failed: {type(exc).__name__}: {exc}"
            figs[name] = None

    has_ref = ref is not None and summaries[ref]["n_clogged"] > 0
    why_ref = "no flat-hopper configuration" if ref is None else f"no clog in {ref.label()}"
    attempt("fig2", has_ref, why_ref, figures.fig2_distribution, summaries.get(ref))
    attempt("fig3", has_ref, why_ref, figures.fig3_tails, summaries.get(ref))
    col = res["collapse"]
    attempt("fig4", len(col["curves"]) >= 2, col["status"], figures.fig4_collapse, col["curves"])
    ms = res["mean_size_vs_D"]
    n_pts = sum(p["mean_size"] is not None for p in ms.get("points", []))
    attempt("fig5", n_pts >= 2, ms.get("status") if n_pts < 2 else "", figures.fig5_mean_size, ms)
    prim_sum = [] if primary is None else [summaries[c] for c in primary]
    attempt("fig6", primary is not None, "fewer than 2 cone angles at one D and N", figures.fig6_angles, prim_sum)
    prim_ser = None
    if primary is not None:
        prim_ser = next(a for a in res["angle"] if a["outlet_d"] == primary[0].outlet_d
                        and a["n_grains"] == primary[0].n_grains)
    attempt("fig7", prim_ser is not None, "fewer than 2 cone angles at one D and N", figures.fig7_critical_angle,
            prim_ser)


def _draw_survival(res, samples, others, labels, out: Path):
    """Survival on log axes: every configuration (fig8) and, with a comparison, one figure per shared one."""
    def safe(name, fn):
        try:
            res["figures"][name] = fn()
        except Exception as exc:  # a figure must never stop the report
            res["skipped"][name] = f"drawing failed: {type(exc).__name__}: {exc}"
            res["figures"][name] = None

    shown = list(samples)[:8]
    if shown:
        thresholds = sorted({x["threshold"] for t in res["tails"] for x in t["fractions"]})
        safe("fig8_survival", lambda: survival_figure({c.label(): (samples[c].sizes, samples[c].clogged) for c in shown},
                                                      out / "fig8_survival.png", thresholds,
                                                      "survival of the flow" + (" (first 8 configurations)"
                                                                                if len(samples) > 8 else "")))
    for k, c in enumerate([c for c in samples if others and c in others][:6]):
        thresholds = [t["threshold"] for t in res["comparison"][k]["tails"]]
        safe(f"compare_survival_{k + 1}", lambda c=c, k=k, th=thresholds: survival_figure(
            {labels[0]: (samples[c].sizes, samples[c].clogged), labels[1]: (others[c].sizes, others[c].clogged)},
            out / f"compare_survival_{k + 1}.png", th, c.label()))


# ---- report.md ------------------------------------------------------------------------------------


def _f(x, digits=3):
    if x is None:
        return "n/a"
    if isinstance(x, bool):
        return str(x)
    if isinstance(x, int):
        return str(x)
    if x == 0:
        return "0"
    return f"{x:.{digits}g}"


def _ci(ci, digits=3):
    if not ci or (ci[0] is None and ci[1] is None):
        return "n/a"
    lo = _f(ci[0], digits) if ci[0] is not None else "-inf"
    hi = _f(ci[1], digits) if ci[1] is not None else "unbounded"
    return f"[{lo}, {hi}]"


def _pct(frac):
    if frac is None or frac.get("value") is None:
        return "n/a"
    lo, hi = frac["ci"]
    return f"{100 * frac['value']:.3g} % [{100 * lo:.3g}, {100 * hi:.3g}] ({frac['k']}/{frac['n']})"


def _cell(text) -> str:
    """A table cell: a literal | would end the cell."""
    return str(text).replace("|", "\\|")


def _config_of(res, cfg):
    for c in res["configurations"]:
        if c["config"] == cfg:
            return c
    return None


def render_report(res: dict) -> str:
    """report.md from the (cleaned) results of analyze()."""
    lv = f"{100 * res['settings']['level']:g} %"
    L = ["# pyclog analysis: first clog of a 3D hopper (Ma et al. 2018, figures 2-6)", ""]
    inp = res["input"]
    L.append(f"{inp['n_records']} run records read, {inp['n_used']} used in {inp['n_configurations']} "
             f"configuration(s). Intervals are {lv}; bootstrap: {res['settings']['n_boot']} replicas per "
             f"configuration, seed {res['settings']['seed']}.")
    for why, n in (inp["excluded"] or {}).items():
        L.append(f"- left out: {n} record(s): {why}")
    if inp.get("models"):
        L.append("- contact model: " + ", ".join(f"{m} ({n})" for m, n in inp["models"].items()))
    L.append("")
    if inp["n_used"] == 0:
        L += ["**No usable run: nothing to analyse.** No figure and no fitted number.", ""]

    L += _paper_table(res, lv)
    L += _configuration_table(res)
    L += render_tails(res)
    L += _reference_section(res, lv)
    L += _mean_size_section(res, lv)
    L += _collapse_section(res)
    L += _angle_section(res, lv)
    L += arch_section(res.get("arches") or [])
    L += ["## Figures", ""]
    for name, path in res["figures"].items():
        if path:
            L.append(f"- {name}: `{Path(path).name}`")
    for name, why in res["skipped"].items():
        L.append(f"- {name} skipped: {why}")
    if not res["figures"]:
        L.append("- figures not drawn")
    if res.get("notes"):
        L += ["", "## Notes", ""] + [f"- {n}" for n in res["notes"]]
    L += ["", "## Methods", "", METHODS]
    # <s> would be read as an HTML strike-through tag by Markdown renderers
    return ("\n".join(L) + "\n").replace("<s>", "⟨s⟩")


METHODS = """\
- Runs are grouped by (D, theta, N). Runs with end_reason `plate_closed` (control runs) are left out.
- A censored run (flow still on at the time limit, hopper drained or emptied) gives a lower bound,
  S >= s, on its avalanche size; it is never counted as a clog.
- P(s) = clogs of size s / (all runs x bin width): the probability per unit s that a run ends in a clog
  of size s (its sum is the fraction of runs that clogged). Error bars: Wilson score intervals.
- Peak: the most frequent clog size (unit bins; smallest on ties); its interval is the bootstrap
  percentile interval of the mode.
- <s> = (sum of s over all runs) / (number of clogs): the plain mean when nothing is censored, and the
  maximum-likelihood mean of a geometric (constant escape probability) law when runs are censored.
  Interval: bootstrap percentile (runs resampled with their censoring flags).
- Tail right of the peak: geometric law n(s) ~ p^s (1 - p) for s >= peak, maximum likelihood (censored
  runs contribute P(S >= s)), likelihood-ratio interval; decay size s_c = -1 / ln p grains. p from
  <s>: p = <s> / (1 + <s>), interval mapped from the bootstrap interval of <s>.
- Left of the peak: truncated discrete power law P(s) ~ s^alpha on 1 <= s <= peak, maximum likelihood,
  likelihood-ratio interval. Goodness of fit: Pearson chi-square with bins pooled to >= 5 expected.
- <s>(D): A / |D - D_c|^gamma with D_c > every D measured, and C exp(k D^2) (Thomas & Durian 2015),
  weighted least squares on ln <s> with the bootstrap error of ln <s>; parameter intervals: bootstrap
  percentile of refits. AIC = 2k - 2 ln L, BIC = k ln n - 2 ln L with k = 3 and 2 parameters and n
  outlet sizes; a difference above 2 is read as favouring the lower, otherwise undecided.
- Survival of the flow: Kaplan-Meier S(s) = P(S > s), censored runs at risk below their s; Greenwood
  band on the log(-log) scale; median interval by Brookmeyer-Crowley.
- Critical angle: logistic fit of P(no clog | theta), profile-likelihood interval on theta_c (where half
  the runs do not clog). With N grains "no clog" means "did not clog before the N grains or the time
  ran out", so theta_c depends on N (the paper used N = 40000 near the critical angle)."""


def _paper_table(res, lv) -> list[str]:
    L = ["## Against the paper", "", f"| quantity | this analysis ({lv} interval) | runs | paper |", "|---|---|---|---|"]
    ref = res.get("reference")
    rs = _config_of(res, ref["config"]) if ref else None
    where = ""
    if ref and not ref["is_paper_configuration"]:
        where = f" (here {ref['label']}, not the paper's D = 3 d)"
    if rs:
        pk = rs["peak"]
        L.append(f"| peak of P(s), flat D = 3 d{where} | {_f(pk['s'])} {_ci(pk['ci'])} | {rs['n_clogged']} clogs "
                 f"| {PAPER['peak']} |")
        L.append(f"| P(s > {RARE_ABOVE}), flat D = 3 d{where} | {_pct(rs['fractions']['above_40'])} | {rs['n_runs']} "
                 f"| very rare |")
        pl = rs["power_law_left"]
        L.append(f"| exponent alpha of P(s) ~ s^alpha left of the peak | {_f(pl.get('alpha'))} "
                 f"{_ci(pl.get('alpha_ci'))}{'' if pl.get('alpha') is not None else ' (' + _cell(pl['status']) + ')'} "
                 f"| {pl.get('n_clogged', 0)} | power law (no value given) |")
        t = rs["tail"]
        L.append(f"| escape probability p, tail fit right of the peak | {_f(t.get('p'), 4)} "
                 f"{_ci(t.get('p_ci'), 4)} | {t.get('n_runs', 0)} | exponential decay (no value given) |")
        pm = rs["p_from_mean"]
        L.append(f"| p = <s>/(1+<s>) | {_f(pm['p'], 4)} {_ci(pm['p_ci'], 4)} | {rs['n_runs']} | (no value given) |")
        ms = rs["mean_size"]
        L.append(f"| <s> (grains) | {_f(ms['value'])} {_ci(ms['ci'])} | {rs['n_runs']} | "
                 f"{_f(PAPER['A'] / (PAPER['D_c'] - 3) ** PAPER['gamma'])} from the paper's fit at D = 3 d |")
    else:
        L.append("| peak, tails, p at flat D = 3 d | no flat-hopper configuration | 0 | 6 |")
    ms = res["mean_size_vs_D"]
    comp = ms.get("comparison")
    if comp and comp["divergent"].get("A") is not None:
        div, bci = comp["divergent"], (ms.get("bootstrap") or {}).get("ci", {})
        n_runs = sum(p["n_runs"] for p in ms["points"] if p["fitted"])
        for key, label in (("A", "A"), ("D_c", "D_c (d)"), ("gamma", "gamma")):
            L.append(f"| {label} of <s> = A/abs(D - D_c)^gamma | {_f(div[key])} {_ci(bci.get(key))} | "
                     f"{n_runs} runs, {div['n_points']} D | {PAPER[key]} |")
        L.append(f"| form favoured (AIC / BIC) | {comp['favoured_by_AIC']} / {comp['favoured_by_BIC']} "
                 f"(delta AIC = {_f(comp['delta_AIC'])}, delta BIC = {_f(comp['delta_BIC'])}) | {div['n_points']} D "
                 f"| divergent (assumed, not tested) |")
    else:
        L.append(f"| A, D_c, gamma | no fit: {_cell(ms.get('status', 'n/a'))} | - | {PAPER['A']:g}, {PAPER['D_c']:g}, {PAPER['gamma']:g} |")
    angles = res["angle"]
    if angles:
        for a in angles:
            fit = a["logistic"]
            n = fit["n_runs"]
            if fit.get("theta_c") is not None:
                val = f"{_f(fit['theta_c'])} {_ci(fit['theta_c_ci'])}"
                if fit["status"] != "ok":
                    val += f" ({fit['status']}; bracket {_ci(fit['bracket'])})"
            elif fit.get("bracket"):
                val = f"between {_ci(fit['bracket'])} ({fit['status']})"
            else:
                val = fit["status"]
            L.append(f"| critical angle theta_c (deg), D = {_f(a['outlet_d'])} d, N = {a['n_grains']} | {_cell(val)} | {n} "
                     f"| about 77 (N = 40000) |")
        for a in angles:
            for pa in a["per_angle"]:
                if pa["theta_deg"] > 45:
                    sp = pa["second_peak"]
                    L.append(f"| theta = {_f(pa['theta_deg'])} deg, D = {_f(a['outlet_d'])} d: clogged with s < 3 / "
                             f"peak of s >= 3 | {_pct(pa['clogged_without_flow'])} / {_f(sp['s'])} {_ci(sp['ci'])} | "
                             f"{pa['n_runs']} | peak at s < 3 and near s = 9 |")
    else:
        L.append("| critical angle | fewer than 2 cone angles at one D and N | 0 | about 77 |")
    return L + [""]


def _configuration_table(res) -> list[str]:
    if not res["configurations"]:
        return []
    L = ["## Configurations", "",
         "| D (d) | theta (deg) | N | runs | clogged | censored (reasons) | <s> | peak | p tail | p from <s> |",
         "|---|---|---|---|---|---|---|---|---|---|"]
    dagger = False
    for c in res["configurations"]:
        cfg = c["config"]
        reasons = ", ".join(f"{k} {v}" for k, v in c["censored_by_reason"].items())
        ms = c["mean_size"]
        mean = (f"{_f(ms['value'])} {_ci(ms['ci'])}" if ms["value"] is not None
                else (f"> {_f(ms['lower_bound'])} (no clog)" if ms["lower_bound"] is not None else "n/a"))
        if ms["value"] is not None and c["n_censored"]:
            mean += " †"
            dagger = True
        L.append(f"| {_f(cfg['outlet_d'])} | {_f(cfg['theta_deg'])} | {cfg['n_grains']} | {c['n_runs']} | "
                 f"{c['n_clogged']} | {c['n_censored']}{' (' + reasons + ')' if reasons else ''} | {mean} | "
                 f"{_f(c['peak']['s'])} | {_f(c['tail'].get('p'), 4)} | {_f(c['p_from_mean']['p'], 4)} |")
    if dagger:
        L += ["", "† censored runs: <s> = sum of s / number of clogs is the mean of a geometric law fitted with "
                  "the censored runs as lower bounds, an extrapolation that can exceed N."]
    return L + [""]


def _gof(g):
    return "n/a" if not g else f"chi2 = {_f(g['chi2'])}, dof {g['dof']}, p-value {_f(g['p_value'])}"


def _reference_section(res, lv) -> list[str]:
    ref = res.get("reference")
    L = ["## P(s) of the flat hopper (figures 2 and 3)", ""]
    if not ref:
        return L + ["No flat-hopper configuration: figures 2 and 3 skipped.", ""]
    c = _config_of(res, ref["config"])
    L.append(f"Configuration: {ref['label']}; {c['n_runs']} runs, {c['n_clogged']} clogged, {c['n_censored']} "
             "censored.")
    if c["n_clogged"] == 0:
        lb = c["mean_size"]["lower_bound"]
        return L + ["", f"No run clogged: no P(s), no peak, no fit. Every s is a lower bound (mean {_f(lb)}).", ""]
    pk = c["peak"]
    L.append(f"- peak s = {_f(pk['s'])} (bins of {pk['bin_width']} grain(s)), bootstrap {_ci(pk['ci'])} "
             f"({_f(pk['bootstrap_agreement'])} of replicas give the same bin); paper: 6")
    L.append(f"- fraction with s > {RARE_ABOVE}: {_pct(c['fractions']['above_40'])}; paper: very rare")
    pl = c["power_law_left"]
    if pl.get("alpha") is not None:
        L.append(f"- left of the peak, P(s) ~ s^alpha on {pl['s_min']} <= s <= {pl['s_max']}: alpha = "
                 f"{_f(pl['alpha'])} {_ci(pl['alpha_ci'])} (se {_f(pl['alpha_se'])}), {pl['n_clogged']} clogs; "
                 f"fit: {_gof(pl['gof'])}")
    else:
        L.append(f"- left of the peak: no power-law fit ({pl['status']})")
    t = c["tail"]
    if t.get("p") is not None:
        L.append(f"- right of the peak (s >= {t['s_start']}), geometric p^s (1-p): p = {_f(t['p'], 4)} "
                 f"{_ci(t['p_ci'], 4)} (bootstrap {_ci(t.get('p_ci_bootstrap'), 4)}), decay size s_c = "
                 f"{_f(t['decay_size'])} {_ci(t['decay_size_ci'])} grains; {t['n_runs']} runs ({t['n_censored']} "
                 f"censored); fit: {_gof(t['gof'])}")
    else:
        L.append(f"- right of the peak: no estimate ({t['status']})")
    pm, ms = c["p_from_mean"], c["mean_size"]
    L.append(f"- <s> = {_f(ms['value'])} {_ci(ms['ci'])} grains; p = <s>/(1+<s>) = {_f(pm['p'], 4)} "
             f"{_ci(pm['p_ci'], 4)}. The two p agree only if the whole distribution is geometric; with a peak "
             "at s > 0 the tail value is the one that describes the decay.")
    return L + [""]


def _mean_size_section(res, lv) -> list[str]:
    ms = res["mean_size_vs_D"]
    L = ["## <s> against D (figure 5)", ""]
    if "points" not in ms:
        return L + [ms["status"] + ".", ""]
    L.append(f"Flat hopper, N = {ms['n_grains']}. <s> = sum of s / number of clogs; {lv} bootstrap interval.")
    L += ["", "| D (d) | runs | clogged | censored | <s> | interval | se of ln <s> | in fit |", "|---|---|---|---|---|---|---|---|"]
    for p in ms["points"]:
        mean = _f(p["mean_size"]) if p["mean_size"] is not None else f"> {_f(p['lower_bound'])}"
        L.append(f"| {_f(p['outlet_d'])} | {p['n_runs']} | {p['n_clogged']} | {p['n_censored']} | {mean} | "
                 f"{_ci(p['ci'])} | {_f(p['sigma_log'])} | {'yes' if p['fitted'] else 'no: ' + _cell(p['not_fitted_because'])} |")
    L.append("")
    comp = ms.get("comparison")
    if not comp:
        return L + [ms["status"] + ".", ""]
    div, ex = comp["divergent"], comp["exponential"]
    bci = (ms.get("bootstrap") or {}).get("ci", {})
    if div.get("A") is not None:
        L.append(f"- divergent <s> = A/|D - D_c|^gamma: A = {_f(div['A'], 4)} {_ci(bci.get('A'))}, D_c = "
                 f"{_f(div['D_c'], 4)} {_ci(bci.get('D_c'))} d, gamma = {_f(div['gamma'], 3)} {_ci(bci.get('gamma'))}; "
                 f"chi2 = {_f(div['chi2'])} for {div['dof']} dof (p-value {_f(div['p_value'])}). Paper: A = {PAPER['A']:g}, "
                 f"D_c = {PAPER['D_c']:g} d, gamma = {PAPER['gamma']:g}.")
        if div["status"] != "ok":
            L.append(f"  {div['status'][4:-1]}.")
        fb = (ms.get("bootstrap") or {}).get("fraction_D_c_at_bound")
        if fb:
            L.append(f"  {100 * fb:.3g} % of the bootstrap refits put D_c at the edge of the search range.")
        fz = (ms.get("bootstrap") or {}).get("fraction_gamma_zero")
        if fz:
            L.append(f"  {100 * fz:.3g} % of the bootstrap refits give gamma = 0 (no growth; D_c undefined there).")
    else:
        L.append(f"- divergent form: {div['status']}")
    if ex.get("C") is not None:
        L.append(f"- non-divergent <s> = C exp(k D^2): C = {_f(ex['C'], 4)} {_ci(bci.get('C'))}, k = {_f(ex['k'], 4)} "
                 f"{_ci(bci.get('k'))} per d^2; chi2 = {_f(ex['chi2'])} for {ex['dof']} dof (p-value {_f(ex['p_value'])}).")
    else:
        L.append(f"- exponential form: {ex['status']}")
    if comp.get("delta_AIC") is not None:
        dc, ec = div["criteria"], ex["criteria"]
        L += ["", "| form | parameters | points | -2 ln L | AIC | BIC |", "|---|---|---|---|---|---|",
              f"| A/abs(D - D_c)^gamma | 3 | {dc['n_points']} | {_f(-2 * dc['log_likelihood'], 4)} | {_f(dc['AIC'], 4)} "
              f"| {_f(dc['BIC'], 4)} |",
              f"| C exp(k D^2) | 2 | {ec['n_points']} | {_f(-2 * ec['log_likelihood'], 4)} | {_f(ec['AIC'], 4)} "
              f"| {_f(ec['BIC'], 4)} |", ""]
        L.append(f"delta AIC (exponential - divergent) = {_f(comp['delta_AIC'])}, delta BIC = {_f(comp['delta_BIC'])}; "
                 f"Akaike weight of the divergent form {_f(comp['akaike_weight_divergent'])}. Favoured: by AIC "
                 f"**{comp['favoured_by_AIC']}**, by BIC **{comp['favoured_by_BIC']}**.")
        if comp.get("caveat"):
            L.append(f"Caveat: {comp['caveat']}.")
    else:
        L.append("- no model comparison: both forms need a fit (at least 4 outlet sizes).")
    for n in ms.get("notes", []):
        L.append(f"- note: {n}")
    return L + [""]


def _collapse_section(res) -> list[str]:
    col = res["collapse"]
    L = ["## Collapse of P(s / <s>) (figure 4)", ""]
    if col["status"] != "ok":
        return L + [col["status"] + ".", ""]
    ds = ", ".join(f"D = {_f(c['outlet_d'])} d (<s> = {_f(c['mean_size'])}, {c['n_runs']} runs)" for c in col["curves"])
    L.append(f"Curves: {ds}.")
    cons = col.get("consistency") or {}
    for c in res["configurations"]:
        if abs(c["config"]["theta_deg"]) < 1e-6 and c["rescaled_decay"]["value"] is not None and \
                res["mean_size_vs_D"].get("n_grains") == c["config"]["n_grains"]:
            L.append(f"- D = {_f(c['config']['outlet_d'])} d: tail slope of ln P(s/<s>), <s>/s_c = "
                     f"{_f(c['rescaled_decay']['value'])} {_ci(c['rescaled_decay']['ci'])}")
    if cons.get("status") == "ok":
        L.append(f"- agreement of the slopes across D: chi2 = {_f(cons['chi2'])} for {cons['dof']} dof, p-value "
                 f"{_f(cons['p_value'])} (a collapse right of the peak means equal slopes; 1 for a pure geometric "
                 "law with large <s>).")
    return L + [""]


def _angle_section(res, lv) -> list[str]:
    L = ["## Cone angle (figure 6) and critical angle", ""]
    if not res["angle"]:
        return L + ["Fewer than 2 cone angles at one D and N: no angle analysis.", ""]
    for a in res["angle"]:
        L.append(f"### D = {_f(a['outlet_d'])} d, N = {a['n_grains']}")
        L.append(f"Event for the critical angle: {a['event']}. Censored runs are lower bounds, never clogs.")
        L += ["", "| theta (deg) | runs | clogged | censored | clogged with s < 3 | s > 10 | peak | peak of s >= 3 | "
              "KM median s |", "|---|---|---|---|---|---|---|---|---|"]
        for pa in a["per_angle"]:
            med = pa["median"]
            mtxt = (f"{_f(med['median'])} {_ci(med['ci'])}" if med["reached"] else f"> {_f(med['lower_bound'])} (not reached)")
            L.append(f"| {_f(pa['theta_deg'])} | {pa['n_runs']} | {pa['n_clogged']} | {_pct(pa['censored'])} | "
                     f"{_pct(pa['clogged_without_flow'])} | {_pct(pa['above_10'])} | {_f(pa['peak']['s'])} | "
                     f"{_f(pa['second_peak']['s'])} {_ci(pa['second_peak']['ci'])} | {mtxt} |")
        fit = a["logistic"]
        L.append("")
        if fit.get("width") is not None:
            L.append(f"- logistic fit: theta_c = {_f(fit['theta_c'])} {_ci(fit['theta_c_ci'])} deg (profile "
                     f"likelihood), width {_f(fit['width'])} deg; {fit['n_runs']} runs, {fit['n_events']} without a "
                     "clog. Paper: about 77 deg (N = 40000).")
        else:
            extra = f"; bracket {_ci(fit['bracket'])} deg" if fit.get("bracket") else ""
            L.append(f"- logistic fit: {fit['status']}{extra}; {fit['n_runs']} runs, {fit['n_events']} without a clog.")
        if a["median_bracket"]:
            lo, hi = a["median_bracket"]
            L.append(f"- Kaplan-Meier median: reached up to {_f(lo)} deg, not reached from {_f(hi)} deg "
                     "(theta_c between them)")
        else:
            L.append("- Kaplan-Meier median reached at every angle: no divergence seen in the tested range")
        L.append("")
    return L


# ---- command line ---------------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> argparse.ArgumentParser:
    p.add_argument("results", nargs="+", help="results file(s): `pyclog run --out` files or a campaign store; "
                   f"or the name of a store shipped with pyclog ({', '.join(stored_campaigns()) or 'none'})")
    p.add_argument("--out", help="folder for report.md, analysis.json and the figures "
                                 "(default: <first results file>_analysis beside it)")
    p.add_argument("--bootstrap", type=int, default=2000, help="bootstrap replicas per configuration (default 2000)")
    p.add_argument("--seed", type=int, default=1, help="seed of the bootstrap (default 1)")
    p.add_argument("--angle-threshold", type=int, default=None,
                   help="also count a clog after more than this many grains as 'no clog' for the critical angle")
    p.add_argument("--tail-threshold", type=int, default=None,
                   help="a tail size T (grains): the fraction of runs with s >= T is reported (and compared) beside N/3")
    p.add_argument("--compare", nargs="+", metavar="RESULTS", default=None,
                   help="a second set of results files: each configuration in both is compared (KS, Anderson-Darling, "
                        "tail fractions with Fisher's exact test, survival figures)")
    p.add_argument("--labels", nargs=2, default=("A", "B"), metavar=("FIRST", "SECOND"),
                   help="names of the two result sets in the comparison (default A B)")
    p.add_argument("--json", action="store_true", help="print the results as JSON on stdout")
    return p


def _stored_or_path(name: str) -> Path:
    """A results file, or the name of a campaign store shipped with pyclog (small-fig5, small-fig6)."""
    stored = stored_campaigns()
    return stored[name] if name in stored and not Path(name).exists() else Path(name)


BOOTSTRAP_MAX = 1_000_000  # bootstrap replicas per configuration
OUTPUT_FILES = ("report.md", "analysis.json")


def _input_problem(paths) -> str | None:
    """Why a results file cannot be read (None: each is a regular file), said before any work: a folder,
    a FIFO or a device would otherwise fail deep in HDF5, or wait for ever."""
    for p in map(Path, paths):
        if not p.exists():
            return f"{p}: no such results file"
        if p.is_dir():
            return f"{p} is a folder, not a results file: give the .h5 file `pyclog run --out` or `pyclog campaign --out` wrote"
        if not p.is_file():
            return f"{p} is not a regular file (a pipe or a device): give a results file (.h5)"
    return None


def _output_problem(out: Path) -> str | None:
    """Why the output folder cannot take the report (None: it can): a file by that name, a folder
    where files cannot be created (read-only, no permission), or report files that are not files."""
    from pyclog.results.store import StoreError, check_writable_folder

    if out.exists() and not out.is_dir():
        return f"--out {out} is a file; the report, analysis.json and the figures go into a folder: give a folder name"
    try:
        check_writable_folder(out / "x", "--out")
    except StoreError as exc:
        return str(exc)
    for name in OUTPUT_FILES:
        p = out / name
        if (p.exists() or p.is_symlink()) and not p.is_file():
            return f"{p} exists and is not a regular file (a folder, a pipe, a device): move it away or give another --out"
    return None


def main(argv=None) -> int:
    """`pyclog analyze RESULTS.h5 [RESULTS.h5 ...] [--out DIR]`; returns the exit status."""
    args = add_arguments(argparse.ArgumentParser(prog="pyclog analyze", description=__doc__.splitlines()[0])) \
        .parse_args(argv)
    args.results = [str(_stored_or_path(r)) for r in args.results]
    first = Path(args.results[0])
    # beside the results file, unless that is a store shipped inside the package: then here
    out = Path(args.out) if args.out else (Path(first.stem + "_analysis") if is_packaged(first)
                                           else first.with_name(first.stem + "_analysis"))
    if args.tail_threshold is not None and args.tail_threshold < 1:
        print(f"pyclog analyze: --tail-threshold {args.tail_threshold}: must be a size of at least 1 grain", file=sys.stderr)
        return 2
    if not 1 <= args.bootstrap <= BOOTSTRAP_MAX:
        print(f"pyclog analyze: --bootstrap {args.bootstrap}: must be a number of replicas in [1, {BOOTSTRAP_MAX}]",
              file=sys.stderr)
        return 2
    problem = _input_problem([*args.results, *(args.compare or [])]) or _output_problem(out)
    if problem:
        print(f"pyclog analyze: {problem}", file=sys.stderr)
        return 2
    paths = list(args.results)
    try:
        records = load_records(paths)
        paths = list(args.compare or [])
        other = load_records(paths) if args.compare else None
    except (OSError, KeyError, ValueError) as exc:
        print(f"pyclog analyze: cannot read {', '.join(str(p) for p in paths)}: {exc}", file=sys.stderr)
        return 2
    try:
        res = analyze(records, out, n_boot=args.bootstrap, seed=args.seed, angle_threshold=args.angle_threshold,
                      tail_threshold=args.tail_threshold, compare_records=other, labels=tuple(args.labels))
    except OSError as exc:  # a full disk, a file system turned read-only meanwhile
        where = f" {exc.filename}" if getattr(exc, "filename", None) else f" into {out}"
        print(f"pyclog analyze: cannot write{where} ({exc.strerror or exc}); report.md and analysis.json are "
              "written whole or not at all: free some space and run it again", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(res))
    else:
        n_fig = sum(1 for v in res["figures"].values() if v)
        print(f"{plural(res['input']['n_used'], 'run')} in {plural(res['input']['n_configurations'], 'configuration')}: "
              f"report {res['report']}, {plural(n_fig, 'figure')} in {out}")
    return 0
