"""The report of `pyclog validate`: report.md (the check table, where each tolerance comes from, the
tables of each check, the figures) and checks.json, written into the report folder. Every number the
text states is computed from the results it is given."""

from __future__ import annotations

import json
import math
import platform
import sys

from pyclog.validation.chung_ooi import RIGID
from pyclog.validation.common import HOPPER_SCENES, REPO, Context, load_json
from pyclog.validation.common import fmt as _fmt
from pyclog.validation.common import md_table as _table
from pyclog.validation.oblique_elastic import plot_oblique_elastic
from pyclog.validation.oblique_elastic import report_lines as oblique_report_lines
from pyclog.validation.plots import _pairs, plot_chung_ooi, plot_forces, plot_hopper, plot_restitution


# ---- the report ------------------------------------------------------------------------------------------------
def in_clone() -> bool:
    """Whether pyclog runs from its repository (where validation/ and docs/ are), not from a wheel."""
    return (REPO / "validation" / "README.md").exists()


def command_name() -> str:
    """How this run was typed: `pyclog validate`, or `python -m pyclog.validate`."""
    return "python -m pyclog.validate" if sys.argv and sys.argv[0].endswith("validate.py") else "pyclog validate"


def _commit():
    try:
        from pyclog.hopper.protocol import git_commit

        return git_commit()
    except Exception:  # noqa: BLE001 - the report must not fail on a missing git
        return "unknown"


def own_fill_lines(of: dict) -> list:
    """The report's paragraph on each code from its own fill (check 5)."""
    def frac(x):
        return f"{x['drained']}/{x['runs']} = {x['drained'] / x['runs']:.3f} [{x['drained_ci'][0]:.3f}, {x['drained_ci'][1]:.3f}]"

    return ["Each code from its own fill: YADE's runs of the same seeds from a fill made the way a YADE script makes "
            "one (`validation/yade/hopper.py --fill yade`: `SpherePack.makeCloud` in the fill column's bounding box, cut "
            "to the column, velocity components uniform in [-fill_speed, fill_speed]), against pyclog's runs above "
            "(pyclog's own fill) and YADE's runs from pyclog's fills.", "",
            _table(["sample", "drained (95% exact interval)", "clogged runs"],
                   [["YADE, its own fills", frac(of["yade_own"]), of["yade_own"]["clogged"]],
                    ["YADE, pyclog's fills", frac(of["yade_same"]), of["yade_same"]["clogged"]],
                    ["pyclog, its own fills", frac(of["pyclog"]), of["pyclog"]["clogged"]]]), "",
            f"Drained fraction, YADE's own fills against pyclog: Fisher p = {_fmt(of['drained_fisher_p'])}; YADE's own fills "
            f"against pyclog's fills in YADE: p = {_fmt(of['fill_effect_yade_p'])}. Clogged runs' s: KS p = {_fmt(of['ks_p'])} "
            f"(mean {of['mean_clogged']['yade_own']:.1f} in YADE from its own fills, {of['mean_clogged']['pyclog']:.1f} in "
            f"pyclog). YADE's runs from its own fills took {of['yade_runtime_s'] / 60:.0f} min of wall time, summed over the runs.", ""]


def write_report(ctx: Context, res: dict, argv, total_s: float):
    from pyclog.core.device import device_label

    d = ctx.report
    d.mkdir(parents=True, exist_ok=True)
    figs = {}
    if "forces" in res:
        figs["forces"] = plot_forces(res["forces"], d)
    if "restitution" in res:
        figs["restitution"] = plot_restitution(res["restitution"], d)
    if "chung_ooi" in res:
        figs["chung_ooi"] = plot_chung_ooi(res["chung_ooi"], d)
    if "oblique_elastic" in res:
        figs["oblique_elastic"] = plot_oblique_elastic(res["oblique_elastic"], d)
    for sc in HOPPER_SCENES:
        if sc.name in res:
            figs[sc.name] = plot_hopper(res[sc.name], load_json(sc.yade_json)["runs"], ctx.hopper_runs[sc.name]["runs"], d,
                                        sc.name, sc.title)
            (d / f"{sc.name}_pyclog.json").write_text(json.dumps(ctx.hopper_runs[sc.name], indent=0) + "\n")
    yade_info = load_json("normal_force.json")["yade"]
    failed = [c for c in ctx.checks if not c.passed]
    L = ["# pyclog against YADE 2023.02a: validation report", ""]
    repo = "" if in_clone() else " (in pyclog's source repository and its source distribution, not in the installed package)"
    if in_clone():
        L += ["Made by these commands, from the repository root (the first one makes the committed report):", "",
              "```bash",
              "pyclog validate --report validation/report \\",
              "    --hopper-compare validation/hopper_samples/*.json     # checks 1-5",
              "pyclog validate --quick --report quick-report            # checks 1-2 only, well under a minute",
              "pyclog validate --regenerate                             # first reruns the YADE scripts (needs yade)",
              "```", ""]
    L += [f"This run: `{command_name()} {' '.join(argv)}`, {total_s:.0f} s in all "
          "(" + ", ".join(f"{k} {v:.0f} s" for k, v in ctx.timings.items()) + ").", "",
          f"* pyclog {__import__('pyclog').__version__}, commit `{_commit()}`, device {device_label(ctx.device)}, float64 "
          "(float32 where stated); " + f"{platform.platform()}, Python {platform.python_version()}",
          f"* references: `data/yade/*.json`, made with YADE {yade_info['yade_version']} (Debian package, double precision, "
          f"headless, one thread) by the scripts in `validation/yade/`{repo}; how, and how long: `data/yade/README.md`",
          "* every difference between YADE's Hertz-Mindlin law and docs/model.md that a tolerance below cites: "
          f"`validation/README.md` (\"item N\"){repo}",
          "* pyclog's side is run like-for-like with YADE: `normal_force = \"clamped\"` (YADE never lets the normal force "
          "pull) with the damping map of the YADE reference (YADE `betan = betas = sqrt(5/6)|beta|`); the paper's "
          "`attractive` force is shown beside it", "",
          f"**{len(ctx.checks) - len(failed)} of {len(ctx.checks)} checks pass"
          + (f"; {len(failed)} fail** (exit status 1)." if failed else "** (exit status 0).")
          + " \"info\" rows show an expected, explained difference and never fail.", ""]
    L += ["## Summary", "", _table(["group", "check", "measured", "tolerance", "status"],
                                   [[c.group, c.name, _fmt(c.value) + ("" if c.unit == "rel" else f" ({c.unit})"),
                                     ("-" if c.tol is None else ((">= " if c.at_least else "<= ") + _fmt(c.tol))), c.status]
                                    for c in ctx.checks]), ""]
    L += ["Units: `rel` relative difference, `abs` absolute, `scaled` measured / the point's own bound, given "
          "under \"where each tolerance comes from\" (pass below the tolerance), `eps32` in units of 1.2e-7, "
          "`p` a p-value (pass at or above), `count` a number of cases.", ""]

    def why(group):
        return ["Where each tolerance comes from:", ""] + [f"* **{c.name}** ({c.points} points): {c.why}." for c in ctx.checks
                                                           if c.group == group] + [""]

    def img(section):
        return [f"![{f}]({f})" for f in figs.get(section, [])] + [""]

    if "forces" in res:
        f = res["forces"]
        L += ["## 1. Contact forces", "",
              "Each pyclog force is the one the engine computes at construction for the imposed positions and velocities "
              "(many pairs as replicas of one scene; no step taken), as YADE's values are read after one step from the "
              "same state. Sphere-sphere pairs and a sphere on a plane, d = 1 mm, E = 70 GPa, nu = 0.25, mu = 0.2, "
              "e = 0.8 with the paper's map. The tangential path and the overlap change use grains of 1e30 kg whose "
              "velocities are imposed between steps (the overlap stays as imposed), at dt = 1e-9 s with 100 steps per "
              "u_c, like the YADE script.", ""] + img("forces")
        la = f["lever_arm"]
        L += ["Torque lever arm |T|/|F_t| / R on a fresh contact:", "",
              _table(["delta/R", "pyclog sphere-sphere", "pyclog wall", "YADE sphere-sphere", "YADE hertzian facet",
                      "YADE utils.wall"],
                     [[_fmt(dd), _fmt(la["pyclog"]["sphere_sphere"][k]), _fmt(la["pyclog"]["wall"][k]),
                       _fmt(la["yade"]["sphere_sphere"][k]), _fmt(la["yade"]["sphere_facet"][k]), _fmt(la["yade"]["sphere_wall"][k])]
                      for k, dd in enumerate(la["delta_over_R"])]), ""]
        oc = f["overlap_change"]
        L += ["Overlap change at fixed tangential displacement u_0 = u_c/2 (sphere-wall):", "",
              _table(["stage", "delta/R", "YADE F_t (N)", "pyclog F_t (N)", "docs/model.md k_t(delta) u_0 (N)"],
                     [[r["phase"], _fmt(r["delta_over_R"]), _fmt(-r["Ft_yade"]), _fmt(-p["Ft"]), _fmt(-p["Ft_model_u0"])]
                      for r, p in zip(oc["yade"], oc["pyclog"], strict=True)]), ""]
        L += why("1 forces")
    if "restitution" in res:
        r = res["restitution"]
        L += ["## 2. Restitution, contact duration, peak overlap", "",
              "Head-on impacts without gravity, sphere-sphere (two equal spheres at +-v/2) and sphere-wall, the initial "
              "gap (2 + phase) v dt as in the YADE script, e = v_out/v_in from the free flights. The fine step is YADE's, "
              "t_H(v)/200 (t_H: elastic Hertz time); \"continuous\" is the law's exact solution "
              "(`pyclog.validation.restitution.continuous_impact`). The law is self-similar, so at a step scaled with t_H every speed "
              "and both geometries give the same numbers: the table shows sphere-sphere at 1 m/s, the checks cover all 40 "
              "cases per variant.", ""]
        fine = {v: {(y["geom"], y["e_target"], y["v"]): (y, p) for y, p in _pairs(r, v, "fine")}
                for v in ("clamped+paper", "clamped+calibrated", "attractive+paper")}
        rows = []
        for e in (0.1, 0.3, 0.5, 0.8, 0.95):
            key = ("sphere_sphere", e, 1.0)
            cp, cc, ap = (fine[v].get(key) for v in ("clamped+paper", "clamped+calibrated", "attractive+paper"))
            rows.append([e, _fmt(cp[0]["e_measured"]) if cp else "-", _fmt(cp[1]["e_measured"]) if cp else "-",
                         _fmt(cp[1]["continuous"]["e"]) if cp else "-",
                         _fmt(cc[0]["e_measured"]) if cc else "n/a", _fmt(cc[1]["e_measured"]) if cc else "n/a",
                         _fmt(ap[1]["e_measured"]) if ap else "-",
                         (_fmt(cc[0]["duration_free_flight"] / cc[0]["hertz_duration"]) + " / "
                          + _fmt(cc[1]["duration_free_flight"] / cc[1]["hertz_duration"])) if cc else "-",
                         _fmt(ap[1]["duration_free_flight"] / ap[1]["hertz_duration"]) if ap else "-",
                         (_fmt(cc[0]["peak_overlap"] / cc[0]["hertz_peak_overlap"]) + " / "
                          + _fmt(cc[1]["peak_overlap"] / cc[1]["hertz_peak_overlap"])) if cc else "-",
                         _fmt(ap[1]["peak_overlap"] / ap[1]["hertz_peak_overlap"]) if ap else "-"])
        L += [_table(["e target", "YADE paper map", "pyclog clamped+paper", "continuous clamped+paper", "YADE calibrated",
                      "pyclog clamped+calibrated", "pyclog attractive+paper", "duration/t_H calibrated YADE / pyclog",
                      "duration/t_H attractive", "peak/Hertz calibrated YADE / pyclog", "peak/Hertz attractive"], rows), ""]
        lo_e = min(e for e in (0.1, 0.3, 0.5, 0.8, 0.95) if fine["clamped+paper"].get(("sphere_sphere", e, 1.0))
                   and fine["attractive+paper"].get(("sphere_sphere", e, 1.0)))
        cp_e = {e: fine["clamped+paper"][("sphere_sphere", e, 1.0)][1] for e in (lo_e, 0.8)
                if ("sphere_sphere", e, 1.0) in fine["clamped+paper"]}
        ap_lo = fine["attractive+paper"][("sphere_sphere", lo_e, 1.0)][1]
        L += ["What the paper's attractive choice changes: with the attractive force the paper's beta(e) gives e exactly "
              "(last e column); with YADE's clamped force the same beta gives too large an e ("
              + ", ".join(f"{p['e_measured']:.3g} for {e:g}" for e, p in cp_e.items()) + "), and the calibrated beta is "
              f"needed. The attractive contact lasts longer (the pull at the end: "
              f"{ap_lo['duration_free_flight'] / ap_lo['hertz_duration']:.2f} t_H instead of "
              f"{cp_e[lo_e]['duration_free_flight'] / cp_e[lo_e]['hertz_duration']:.2f} t_H at e = {lo_e:g} with the same "
              "beta) and reaches the same peak overlap (the force before the peak is the same).", ""]
        cal = r["calibration"]
        L += ["Clamped calibration (YADE `betan`):", "",
              _table(["e", "YADE bisection (leapfrog, t_H/10000)", "pyclog beta_calibrated (ODE)", "YADE `en` (Thornton fit)",
                      "paper map"],
                     [[c["e"], _fmt(c["betan"]), _fmt(c["betan_pyclog"]) if c["betan_pyclog"] else "raises ValueError",
                       _fmt(c["betan_yade_en_mode"]), _fmt(c["betan_paper_mode"])] for c in cal]), ""]
        coarse = {(y["geom"], y["e_target"], y["v"]): [] for y, _ in _pairs(r, "clamped+calibrated", "coarse")}
        for y, p in _pairs(r, "clamped+calibrated", "coarse"):
            if not p.get("refused"):
                coarse[(y["geom"], y["e_target"], y["v"])].append((y, p))
        att = {}
        for y, p in _pairs(r, "attractive+paper", "coarse"):
            if not p.get("refused"):
                att.setdefault((y["geom"], y["e_target"], y["v"]), []).append(p)
        rows = []
        for (g, e, v), lst in coarse.items():
            if e not in (0.3, 0.8):
                continue
            if not lst:
                continue
            ye = [y["e_measured"] for y, _ in lst]
            pe = [p["e_measured"] for _, p in lst]
            ae = [p["e_measured"] for p in att.get((g, e, v), [])]
            steps = [y["contact_steps"] for y, _ in lst]
            rows.append([g, e, v, f"{min(steps)}-{max(steps)}", f"{min(ye):.4f}-{max(ye):.4f}", f"{min(pe):.4f}-{max(pe):.4f}",
                         f"{min(ae):.4f}-{max(ae):.4f}" if ae else "-"])
        L += ["At the paper's step dt = 5e-7 s, over the 4 start phases (range min-max), clamped+calibrated:", "",
              _table(["geometry", "e", "v (m/s)", "YADE contact steps", "YADE e", "pyclog e", "pyclog attractive+paper e"], rows),
              ""] + img("restitution") + why("2 restitution")
    if "chung_ooi" in res:
        c = res["chung_ooi"]
        t4a = c["test4"]["aluminium_oxide"]
        rev = [a for a, v in zip(t4a["angle"], t4a["pyclog"]["v_cp"], strict=True) if v < 0]
        L += ["## 3. Chung & Ooi (2011) impact benchmarks", "",
              "Chung & Ooi, *Granular Matter* 13, 643-656 (2011). Materials as in their tests (and in YADE's own benchmark "
              f"scripts of the paper); a rigid plane is the same material {RIGID:g} times stiffer, in both codes. pyclog runs "
              "`clamped` + `calibrated` (YADE's law) unless stated.", "",
              "Tests 1-2, elastic normal impacts (e = 1) against analytic Hertz, at t_H/1000:", "",
              _table(["test", "material", "duration: pyclog / analytic - 1", "peak overlap", "peak force", "e - 1"],
                     [[t["test"], t["material"], _fmt(t["duration_free_flight"] / t["analytic_duration"] - 1),
                       _fmt(t["peak_overlap"] / t["analytic_peak_overlap"] - 1), _fmt(t["peak_force"] / t["analytic_peak_force"] - 1),
                       _fmt(t["e_measured"] - 1)] for t in c["tests12"]]), "",
              "Test 3, normal impacts on a rigid plane at 3.9 m/s (measured e):", "",
              _table(["material", "e in", "clamped+calibrated", "clamped+paper", "attractive+paper"],
                     [[m, e] + [_fmt(next(t["e_measured"] for t in c["test3"] if t["material"] == m and t["variant"] == v
                                          and t["e_target"] == e)) for v in ("clamped+calibrated", "clamped+paper", "attractive+paper")]
                      for m in ("aluminium_oxide", "cast_iron") for e in (0.2, 0.4, 0.6, 0.8, 1.0)]), "",
              f"Test 4, oblique impacts at {math.hypot(t4a['v_n0'][0], t4a['v_t0'][0]):.2g} m/s, e = {t4a['e']:g}, "
              f"mu = {t4a['mu']:g}, R = {t4a['R'] * 1e3:g} mm, at YADE's step t_H/500. The analytic "
              "limits (rigid body, Coulomb friction): the contact slides throughout when tan(theta) > 7 mu (1 + e)/2 "
              f"(theta > {c['test4_critical_angle']:.1f} deg), then e_t = 1 - mu (1 + e)/tan(theta) and omega R/v_t = "
              "5 mu (1 + e)/(2 tan theta); below it a rigid sphere would leave rolling (e_t = omega R/v_t = 5/7). With "
              "tangential compliance (Maw, Barber & Fawcett 1976) the tangential spring stores and returns energy at small "
              "angles (e_t > 5/7" + (f", contact-point velocity reversed from {min(rev):g} to {max(rev):g} deg" if rev else "")
              + "). The continuous curves are the laws integrated at t_H/10000: docs/model.md's total spring (pyclog's, by "
              "the NumPy reference `pyclog.core.reference` through `pyclog.core.impact`) and YADE's incremental spring "
              "(`pyclog.validation.chung_ooi.yade_law_reference`).", ""]
        t = c["test4"]["aluminium_oxide"]
        rows = []
        for k, a in enumerate(t["angle"]):
            rows.append([a, _fmt(t["pyclog"]["e_t"][k]), _fmt(t["ref_total"]["e_t"][k]), _fmt(t["yade_facet"]["e_t"][k]),
                         _fmt(t["ref_incremental"]["e_t"][k]), _fmt(t["yade_wall"]["e_t"][k]),
                         _fmt(t["analytic_sliding"]["e_t"][k]) if a >= c["test4_critical_angle"] else "(5/7 rigid)",
                         _fmt(t["pyclog"]["omega"][k] * t["R"] / t["v_t0"][k]), _fmt(t["yade_facet"]["omega"][k] * t["R"] / t["v_t0"][k])])
        L += ["Aluminium oxide (the alloy is in the plot):", "",
              _table(["angle (deg)", "e_t pyclog", "e_t total-spring law", "e_t YADE facet", "e_t incremental law",
                      "e_t YADE wall", "e_t rigid sliding", "omega R/v_t pyclog", "omega R/v_t YADE facet"], rows), ""]
        L += img("chung_ooi")
        if "oblique_elastic" in res:
            L += oblique_report_lines(res["oblique_elastic"]) + img("oblique_elastic")
        L += why("3 Chung & Ooi")
    for sc in HOPPER_SCENES:
        if sc.name not in res:
            continue
        st = res[sc.name]
        yp = st["yade_parameters"]
        cfg = sc.config()
        dd = yp["d"]
        ledge = 0.5 * (yp["hopper_diameter"] - yp["outlet_diameter"]) / dd
        L += [f"## {sc.number}. Avalanche-size histograms of {sc.title}", "",
              f"Scene `{st['scene']['file']}`: {yp['n_grains']} grains of d = {dd * 1e3:g} mm, "
              f"E = {cfg['material']['young'] / 1e6:g} MPa, hopper D0 = {yp['hopper_diameter'] / dd:g} d, "
              f"outlet D = {yp['outlet_diameter'] / dd:g} d, flat bottom, mu = {cfg['material']['friction']:g}, "
              f"e = {cfg['material']['restitution']:g} (clamped + calibrated), dt = {yp['dt']:.3g} s, the protocol of "
              "`pyclog.hopper.protocol` (fill, settle, open, first clog; checks every 100 steps). YADE: "
              "`validation/yade/hopper.py` builds the floor (an annulus with the outlet hole), the plate and the cylinder "
              f"from {yp['segments']}-sided polygons of facets (areas equal to the circles'), loads the same TOML and starts "
              "every seed from pyclog's fill, then applies the same protocol rules. pyclog: `run_batch`, "
              f"{ctx.hopper_runs[sc.name]['batch']} replicas per "
              f"batch. Seeds {st['seeds'][0]}-{st['seeds'][1]} in both codes (a seed's fill is the same in both; the "
              "runs then diverge, so the samples are compared as distributions, not pairwise). The avalanche size s is "
              f"compared over the clogged runs; censored runs (\"drained\": a stable rathole on the {ledge:g} d ledge, nothing "
              "over the hole) are compared as a fraction.", ""]
        rows = []
        for code in ("yade", "pyclog"):
            cm, am = st["clogged_mean"][code], st["all_mean_lower_bound"][code]
            rows.append([code, st["n_runs"][code], ", ".join(f"{k} {v}" for k, v in sorted(st["end_reasons"][code].items())),
                         f"{cm['mean']:.2f} [{cm['boot95'][0]:.2f}, {cm['boot95'][1]:.2f}]", f"{cm['median']:.0f}",
                         f"{am['mean']:.2f} [{am['boot95'][0]:.2f}, {am['boot95'][1]:.2f}]",
                         f"{st['open_time'][code]['mean']:.4f}", f"{st['flow_rate'][code]['mean']:.0f}"])
        L += [_table(["code", "runs", "end reasons", "<s> clogged runs [95% bootstrap CI]", "median s",
                      "<s> all runs (censored as lower bounds)", "mean opening time (s)", "mean flow rate (grains/s)"], rows), "",
              _table(["test (clogged runs' s)", "statistic", "p-value"],
                     [["Kolmogorov-Smirnov", _fmt(st["ks"]["statistic"]), _fmt(st["ks"]["p"])],
                      ["Anderson-Darling k-sample (p capped to [0.001, 0.25])", _fmt(st["anderson_darling"]["statistic"]),
                       _fmt(st["anderson_darling"]["p"])],
                      [f"chi-square, {len(st['chi2']['edges']) - 1} bins {st['chi2']['edges']}", _fmt(st["chi2"]["statistic"]),
                       _fmt(st["chi2"]["p"])],
                      ["Mann-Whitney U", _fmt(st["mann_whitney"]["statistic"]), _fmt(st["mann_whitney"]["p"])],
                      ["Welch t (means)", _fmt(st["welch_t"]["statistic"]), _fmt(st["welch_t"]["p"])],
                      ["Fisher exact, clogged vs censored counts " + str(st["censored_fisher"]["table"]), "-",
                       _fmt(st["censored_fisher"]["p"])],
                      ["Mann-Whitney U on the opening (fill) times, in polls", "-", _fmt(st["open_time"]["mann_whitney_p"])],
                      ["KS on the flow rates (s >= 5)", "-", _fmt(st["flow_rate"]["ks_p"])]]), "",
              "The tail, over all runs (a censored run with s >= T is in it, one with s < T is left out): "
              "fractions with exact (Clopper-Pearson) 95% intervals and Fisher's exact test.", "",
              _table(["threshold T (grains)", "YADE: runs with s >= T", "pyclog: runs with s >= T", "Fisher exact p"],
                     [[tf["threshold"]] + [f"{x['k']}/{x['n']} = {_fmt(x['value'])} [{_fmt(x['ci'][0])}, {_fmt(x['ci'][1])}]"
                                           for x in (tf["a"], tf["b"])] + [_fmt(tf["fisher_p"])]
                      for tf in st.get("tail_fractions", [])]), "",
              *([f"Drained runs (censored; s is then the bed above the ledge, a measure of the stagnant zone): YADE "
                 f"{st['drained']['yade']['n']} with <s> = {st['drained']['yade']['mean']:.1f} "
                 f"[{st['drained']['yade']['boot95'][0]:.1f}, {st['drained']['yade']['boot95'][1]:.1f}], pyclog "
                 f"{st['drained']['pyclog']['n']} with <s> = {st['drained']['pyclog']['mean']:.1f} "
                 f"[{st['drained']['pyclog']['boot95'][0]:.1f}, {st['drained']['pyclog']['boot95'][1]:.1f}]; KS p = "
                 f"{_fmt(st['drained']['ks_p'])}.", ""] if st.get("drained") else []),
              "Binned counts of the chi-square test: YADE " + str(st["chi2"]["yade"]) + ", pyclog " + str(st["chi2"]["pyclog"])
              + ".", "", f"YADE's {st['n_runs']['yade']} runs took {st['yade_runtime_s'] / 60:.0f} min of wall time on one "
              f"(shared) core; pyclog's took {ctx.hopper_runs[sc.name]['wall_s'] / 60:.1f} min.", ""]
        if st.get("own_fills"):
            L += own_fill_lines(st["own_fills"])
        if st.get("other_samples"):
            L += ["Other pyclog samples of the same scene (`--hopper-compare`, informational):", "",
                  _table(["file", "pyclog commit", "runs", "<s> clogged [95% CI]", "vs YADE: KS / chi2 / Welch p",
                          "vs this run: KS / chi2 / Welch p", "runs identical to this run's"],
                         [[o["file"], f"`{o['commit']}`", o["n"],
                           f"{o['clogged_mean']['mean']:.2f} [{o['clogged_mean']['boot95'][0]:.2f}, "
                           f"{o['clogged_mean']['boot95'][1]:.2f}]",
                           " / ".join(f"{o['vs_yade'][k]:.3f}" for k in ("ks", "chi2", "welch_t")),
                           " / ".join(f"{o['vs_this_run'][k]:.3f}" for k in ("ks", "chi2", "welch_t")),
                           o["identical_runs"]] for o in st["other_samples"]]), ""]
            if st.get("pooled"):
                pl = st["pooled"]
                L += [f"All {pl['n']} pyclog runs pooled ({pl['clogged']} clogged, <s> = {pl['clogged_mean']['mean']:.2f} "
                      f"[{pl['clogged_mean']['boot95'][0]:.2f}, {pl['clogged_mean']['boot95'][1]:.2f}], {pl['tail']} with "
                      f"s >= {st['tail']['s']}) against YADE's: "
                      + ", ".join(f"{k.replace('_', ' ')} p = {v:.3f}" for k, v in pl["vs_yade"].items())
                      + ".", ""]
        L += img(sc.name) + [res.get(f"{sc.name}_discussion", ""), ""] + why(sc.group)
    (d / "report.md").write_text("\n".join(L))
    (d / "checks.json").write_text(json.dumps([c.__dict__ | {"passed": bool(c.passed)} for c in ctx.checks], indent=1) + "\n")
    return d / "report.md"


def hopper_discussion(st, same_facets: bool = False) -> str:
    """A plain reading of the comparison (filled in from the numbers); same_facets: pyclog's walls were
    YADE's own facets (walls.layout = "yade"), so the faceting is no difference between the codes."""
    cy, cp = st["clogged_mean"]["yade"], st["clogged_mean"]["pyclog"]
    p = {"KS": st["ks"]["p"], "Anderson-Darling": st["anderson_darling"]["p"], "chi-square": st["chi2"]["p"],
         "Mann-Whitney": st["mann_whitney"]["p"], "Welch t": st["welch_t"]["p"]}
    mdd = 2.8 * math.hypot(cy["std"] / math.sqrt(cy["n"]), cp["std"] / math.sqrt(cp["n"]))
    low5 = [k for k, v in p.items() if v < 0.05]
    if min(p.values()) >= 0.05:
        verdict = "The two distributions are statistically indistinguishable with these samples (every test p >= 0.05)"
    elif min(p.values()) >= 0.01:
        verdict = ("No test rejects equal distributions at the 1% level of the checks; at the 5% level "
                   + " and ".join(f"{k} (p = {p[k]:.3f})" for k in low5) + " do")
    else:
        verdict = "The two distributions differ (" + ", ".join(f"{k} p = {v:.2g}" for k, v in p.items()) + ")"
    tail = st.get("tail", {})
    text = (f"{verdict}: mean avalanche size of the clogged runs {cy['mean']:.1f} [{cy['boot95'][0]:.1f}, "
            f"{cy['boot95'][1]:.1f}] (YADE) and {cp['mean']:.1f} [{cp['boot95'][0]:.1f}, {cp['boot95'][1]:.1f}] (pyclog), "
            f"medians {cy['median']:.0f} and {cp['median']:.0f}")
    if tail:
        text += (f"; {tail['yade']} of YADE's and {tail['pyclog']} of pyclog's clogged runs have s >= {tail['s']} "
                 "(the mean is carried by these few large avalanches, the median and the rank tests by the bulk)")
    text += (f". With {cy['n']} and {cp['n']} clogged runs, the smallest difference of the means these samples would "
             f"detect (5% level, 80% power: 2.8 standard errors of the difference) is {mdd:.1f} grains, "
             f"{100 * mdd / cy['mean']:.0f}% of the mean. ")
    for o in st.get("other_samples", []):
        same_seeds = o["identical_runs"] > 0
        text += (f"Another pyclog sample ({o['file']}: seeds {o['seeds'][0]}-{o['seeds'][1]}, engine build `{o['commit']}`"
                 + (f"; {o['identical_runs']} of its runs are identical to this run's, the others diverged chaotically "
                    "through round-off" if same_seeds else "") + f") has <s> = {o['clogged_mean']['mean']:.1f} and "
                 f"{o['tail']} of {o['clogged']} clogged runs with s >= {tail['s']}; against YADE KS p = {o['vs_yade']['ks']:.2f}, "
                 f"chi-square p = {o['vs_yade']['chi2']:.2f}, Welch p = {o['vs_yade']['welch_t']:.2f}; against this run "
                 f"KS p = {o['vs_this_run']['ks']:.2f}, Welch p = {o['vs_this_run']['welch_t']:.2f}. ")
    if st.get("pooled"):
        pl = st["pooled"]
        pm = pl["clogged_mean"]
        mdd_pool = 2.8 * math.hypot(cy["std"] / math.sqrt(cy["n"]), pm["std"] / math.sqrt(pm["n"]))
        text += (f"All {pl['n']} pyclog runs pooled give <s> = {pm['mean']:.1f} [{pm['boot95'][0]:.1f}, "
                 f"{pm['boot95'][1]:.1f}] with {pl['tail']} of {pl['clogged']} clogged runs at s >= {tail['s']} "
                 f"({100 * pl['tail'] / pl['clogged']:.1f}%; YADE {tail.get('yade', 0)} of {cy['n']}, "
                 f"{100 * tail.get('yade', 0) / cy['n']:.1f}%). Against YADE the distribution tests "
                 + ("see no difference" if min(pl["vs_yade"][k] for k in ("ks", "anderson_darling", "chi2", "mann_whitney"))
                    >= 0.05 else "see a difference at the 5% level")
                 + f" (KS p = {pl['vs_yade']['ks']:.2f}, Anderson-Darling p >= {pl['vs_yade']['anderson_darling']:.2f}, "
                 f"chi-square p = {pl['vs_yade']['chi2']:.2f}, Mann-Whitney p = {pl['vs_yade']['mann_whitney']:.2f}); the "
                 f"means differ by {pm['mean'] - cy['mean']:+.1f} grains ({100 * (pm['mean'] - cy['mean']) / cy['mean']:+.0f}%, "
                 f"Welch p = {pl['vs_yade']['welch_t']:.2f}; smallest difference these pooled samples detect: "
                 f"{mdd_pool:.1f} grains). ")
        spread = [o["vs_this_run"]["welch_t"] for o in st.get("other_samples", [])]
        if spread and min(spread) < 0.2:
            text += (f"pyclog's own samples differ from one another in the mean by up to Welch p = {min(spread):.2f}: "
                     "the mean is carried by the few large avalanches and moves with them from sample to sample. ")
    walls = ("Both codes ran on the same flat facets (YADE's 32-gon cylinder and outlet, pyclog's walls.layout = "
             "'yade'); what still differs at the walls is the contact rule at their 96 shared edges (64 in the floor, "
             "32 in the cylinder): YADE gives a sphere near such an edge a contact with both facets, pyclog one "
             "contact (docs/mesh-walls.md), so YADE's walls are locally stiffer there. Beside the walls, YADE's "
             "tangential spring is " if same_facets else
             "YADE's walls are flat facets (a 32-gon cylinder and outlet; a sphere near one of the 96 edges shared by "
             "two coplanar facets, 64 in the floor and 32 in the cylinder, touches both, so the walls are locally "
             "stiffer there), its tangential spring is ")
    text += ("What differs between the two models, and could shift P(s): " + walls +
             "incremental (README item 5) and its viscous shear uncapped (item 9), its wall contacts' torque and spin "
             "arms differ (items 6, 8), its exits are counted at the 100-step polls (pyclog: every step), and its "
             "integrator lags the damping by half a step (item 10). The plate opens at the same times in both codes "
             f"(means {st['open_time']['yade']['mean'] * 1e3:.1f} and {st['open_time']['pyclog']['mean'] * 1e3:.1f} ms, "
             f"Mann-Whitney p = {st['open_time']['mann_whitney_p']:.2f}), and the flow rates agree (KS p = "
             f"{st['flow_rate']['ks_p']:.2f}).")
    return text
