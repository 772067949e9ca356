"""report.md of `pyclog analyze`: every number of the analysis (pyclog.analysis.pipeline.analyze) beside
the paper's, one section per figure of the paper, in the order the report reads."""

from __future__ import annotations

from pathlib import Path

from pyclog.analysis.arches import arch_section
from pyclog.analysis.summary import RARE_ABOVE
from pyclog.analysis.tails import render_tails
from pyclog.core.constants import PAPER_CRITICAL_ANGLE, PAPER_DIVERGENCE, PAPER_PEAK, PAPER_SECOND_PEAK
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


def model_text(model: str, runs: int) -> str:
    """A contact model of the runs in words ("unknown": stored before pyclog recorded the model)."""
    if model == "unknown":
        return (f"not recorded ({plural(runs, 'run')} stored before pyclog recorded it: the contact law before the "
                "sliding rule was fixed, hertz-mindlin-1)")
    return f"{model} ({plural(runs, 'run')})"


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
        L.append("- contact model: " + ", ".join(model_text(m, n) for m, n in inp["models"].items()))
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


