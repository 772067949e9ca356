"""Tables (Markdown and CSV) and error-against-cost plots (with the Pareto front) from results.json."""

from __future__ import annotations

import csv
import json
import math
from pathlib import Path

import numpy as np

from pyclog.tradeoff.sweep import cost_of, scene_model

MARKERS = {70e9: "o", 7e9: "s", 7e8: "^", 7e7: "D", 7e6: "v"}
COLORS = {"float64": "tab:blue", "mixed": "tab:green", "float32": "tab:red"}


def _g(x, digits=3):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "-"
    if isinstance(x, str):
        return x
    if x == 0:
        return "0"
    if abs(x) >= 1e4 or abs(x) < 1e-3:
        return f"{x:.{digits - 1}e}"
    return f"{x:.{digits}g}"


def _md_table(header, rows) -> str:
    out = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    out += ["| " + " | ".join(str(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _write_csv(path: Path, header, rows):
    with open(path, "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(header)
        w.writerows(rows)


def _impact(row, speed, key):
    imp = row.get("impact")
    if not isinstance(imp, list):
        return float("nan")
    for x in imp:
        if x["speed"] == speed:
            return x[key] if x.get("separated", True) else float("nan")
    return float("nan")


def _err(row, section, key):
    r = row.get(section, {})
    return float("nan") if not isinstance(r, dict) or "error" in r else r.get(key, float("nan"))


def _status(row, section):
    r = row.get(section)
    if isinstance(r, dict) and "error" in r:
        return "unstable" if "Instability" in r["error"] else "error"
    return None


def grid_rows(results) -> tuple[list, list]:
    model = scene_model(results["meta"]["scene"])
    cost = results.get("cost", {})
    header = ["precision", "E (Pa)", "dt/T_R", "dt (s)", "M particle-steps/s", "steps per sim. s", "runs/h",
              "e err 0.1 m/s", "e err 1 m/s", "F_peak err", "t_c err", "steps/contact (1 m/s)",
              "elastic drift", "elastic excursion", "contacts/grain", "static overlap err (mean)",
              "static overlap err (max)", "spurious speed / sqrt(gd)"]
    rows = []
    for row in results.get("grid", []):
        pss = cost.get(row["precision"], {}).get("pss", float("nan"))
        c = cost_of(model, pss, row["young"], row["dt_rayleigh"])
        if _status(row, "impact"):
            imp = [_status(row, "impact")] * 4
            spc = "-"
        else:
            imp = [_impact(row, 0.1, "err_restitution"), _impact(row, 1.0, "err_restitution"),
                   max(_impact(row, 0.1, "err_peak_force"), _impact(row, 1.0, "err_peak_force")),
                   max(_impact(row, 0.1, "err_duration"), _impact(row, 1.0, "err_duration"))]
            spc = _impact(row, 1.0, "steps_per_contact")
        pk = [_status(row, "packing")] * 3 if _status(row, "packing") else [
            _err(row, "packing", "err_energy_drift"), _err(row, "packing", "err_energy_excursion"),
            _err(row, "packing", "contacts_per_grain")]
        col = [_status(row, "column")] * 3 if _status(row, "column") else [
            _err(row, "column", "err_mean_overlap"), _err(row, "column", "err_max_overlap"),
            _err(row, "column", "spurious_speed")]
        rows.append([row["precision"], row["young"], row["dt_rayleigh"], c["dt_scene"], pss / 1e6, c["steps_per_sim_s"],
                     c["runs_per_hour"], *imp, spc, *pk, *col])
    return header, rows


def hopper_rows(results) -> dict:
    hop = results.get("hopper", {})
    out = {}
    ref = hop.get("reference", {})
    psd_h = ["precision", "dt/T_R", "E (Pa)", "runs", "clogged", "censored (why)", "<s> +- SE",
             "vs campaign: |<s>-ref|/ref", "(<s>-ref)/SE", "KS p", "AD p",
             "vs first row: |<s>-best|/best", "KS p", "AD p", "KS D with censored as s = inf", "its p",
             "wall s per run (batched)", "M particle-steps/s",
             "mean overlap/d", "max overlap/d", "packing fraction", "coordination"]
    psd = []
    for e in hop.get("psd", []):
        v = e.get("vs_reference", {})
        b = e.get("vs_best", {})
        st = e.get("settled", {})
        sizes = np.array(e["sizes"], float)
        mean = f"{sizes.mean():.2f} +- {sizes.std(ddof=1) / math.sqrt(len(sizes)):.2f}" if len(sizes) > 1 else _g(
            sizes.mean() if len(sizes) else float("nan"))
        why = ", ".join(f"{k} {n}" for k, n in e.get("end_reasons", {}).items() if k != "clogged")
        psd.append([e["precision"], e["dt_rayleigh"], e["young"], e["runs"], e["clogged"],
                    f"{e['censored']}" + (f" ({why})" if why else ""), mean,
                    v.get("err_mean_s"), v.get("mean_diff_over_se"), v.get("ks_p"), v.get("ad_p"),
                    b.get("err_mean_s", "(reference)" if e is hop["psd"][0] else None), b.get("ks_p"), b.get("ad_p"),
                    b.get("ks_censored_statistic"), b.get("ks_censored_p"),
                    e["wall_s"] / e["runs"], e["particle_steps"] / e["wall_s"] / 1e6,
                    st.get("mean_overlap_d"), st.get("max_overlap_d_max"), st.get("packing_fraction"),
                    st.get("coordination")])
    out["psd"] = (psd_h, psd, ref)
    set_h = ["precision", "dt/T_R", "E (Pa)", "replicas", "mean overlap/d", "sd", "max overlap/d", "wall overlap/d",
             "packing fraction", "sd", "coordination", "height/d", "wall s"]
    settled = []
    for e in hop.get("settled", []) + [dict(x, replicas=x["settled"].get("replicas")) for x in hop.get("psd", [])]:
        st = e.get("settled", {})
        if not st:
            continue
        settled.append([e["precision"], e["dt_rayleigh"], e["young"], st.get("replicas"), st.get("mean_overlap_d"),
                        st.get("mean_overlap_d_sd"), st.get("max_overlap_d_max"), st.get("mean_wall_overlap_d"),
                        st.get("packing_fraction"), st.get("packing_fraction_sd"), st.get("coordination"),
                        st.get("height_d"), e["wall_s"]])
    out["settled"] = (set_h, settled)
    bev_h = ["precision", "dt/T_R", "D/d", "W (kg/s)", "+-", "exited", "end", "packing fraction", "wall s",
             "C (fit)", "k (fit)", "|W/W_ref - 1|"]
    bev = []
    entries = hop.get("beverloo", [])
    ref_pts = {p["outlet_d"]: p["rate_kg_s"] for p in entries[0]["points"]} if entries else {}
    for e in entries:
        for p in e["points"]:
            w_ref = ref_pts.get(p["outlet_d"])
            rel = abs(p["rate_kg_s"] / w_ref - 1) if w_ref else float("nan")
            bev.append([e["precision"], e["dt_rayleigh"], p["outlet_d"], p["rate_kg_s"], p["rate_err"], p["exited"],
                        p["end_reason"], p["packing_fraction"], p["wall_s"], e["fit"].get("C"), e["fit"].get("k"), rel])
    out["beverloo"] = (bev_h, bev)
    return out


def spec_rows(results):
    sp = results.get("specialization", {})
    step_h = ["case", "precision", "grains", "compiled in", "M p-steps/s specialized (best)", "M p-steps/s everything (best)",
              "speed-up (best/best)", "paired ratios: median", "range"]
    steps = [[r["case"], r["precision"], r["n_grains"], r["features"], r["pss_specialized"] / 1e6,
              r["pss_everything"] / 1e6, r["speedup"], r.get("speedup_median"), f"{r['speedup_min']:.2f}-{r['speedup_max']:.2f}"]
             for r in sp.get("steps", [])]
    build_h = ["build", "cache", "program build s", "first Simulation + 2 steps s", "second Simulation (in-process cache) s",
               "whole process s"]
    builds = [[r["features"], r["case"], r["build_s"], r["first_sim_s"], r["second_sim_s"], r["process_s"]]
              for r in sp.get("builds", [])]
    return (step_h, steps), (build_h, builds)


# ---- plots ------------------------------------------------------------------------------------------
def pareto(points):
    """Indices of the points no other point beats in both cost and error (lower is better)."""
    order = sorted(range(len(points)), key=lambda i: (points[i][0], points[i][1]))
    front, best = [], math.inf
    for i in order:
        if points[i][1] < best:
            front.append(i)
            best = points[i][1]
    return front


def _plot(path: Path, title: str, xlabel: str, ylabel: str, pts, hline=None):
    """pts: list of (cost, error, precision, young, label); hline: (value, label) of a noise level."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    pts = [p for p in pts if np.isfinite(p[0]) and np.isfinite(p[1])]
    if not pts:
        return False
    fig, ax = plt.subplots(figsize=(7.5, 5.2))
    floor = 1e-9
    for c, e, prec, young, label in pts:
        ax.scatter(c, max(e, floor), marker=MARKERS.get(young, "o"), color=COLORS.get(prec, "k"), s=28, alpha=0.8)
        if label:
            ax.annotate(label, (c, max(e, floor)), fontsize=6, xytext=(3, 2), textcoords="offset points")
    front = pareto([(p[0], max(p[1], floor)) for p in pts])
    fx = [pts[i][0] for i in front]
    fy = [max(pts[i][1], floor) for i in front]
    ax.step(fx, fy, where="post", color="k", lw=1, label="Pareto front")
    ax.set_xscale("log")
    ax.set_yscale("log")
    if hline is not None:
        ax.axhline(hline[0], color="gray", ls="--", lw=1)
        ax.annotate(hline[1], xy=(0.01, hline[0]), xycoords=("axes fraction", "data"), fontsize=7, color="gray",
                    xytext=(0, 3), textcoords="offset points")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    from matplotlib.lines import Line2D

    handles = [Line2D([], [], color=c, marker="o", ls="", label=p) for p, c in COLORS.items()]
    handles += [Line2D([], [], color="gray", marker=m, ls="", label=f"E = {y:.0e} Pa") for y, m in MARKERS.items()
                if any(p[3] == y for p in pts)]
    handles.append(Line2D([], [], color="k", lw=1, label="Pareto front"))
    ax.legend(handles=handles, fontsize=7, loc="best")
    ax.grid(True, which="both", alpha=0.2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return True


def plots(results, out: Path) -> list[str]:
    model = scene_model(results["meta"]["scene"])
    cost = results.get("cost", {})
    scene = results["meta"]["scene"]
    xlabel = f"cost: CPU seconds per run of the {scene} scene ({model['n']} grains, {model['t_run']:g} s simulated)"
    made = []
    measures = {
        "restitution": ("impact restitution: max |e - e_model|/e_model at 0.1 and 1 m/s",
                        lambda r: max(_impact(r, 0.1, "err_restitution"), _impact(r, 1.0, "err_restitution"))),
        "peak_force": ("impact peak force: max relative error at 0.1 and 1 m/s",
                       lambda r: max(_impact(r, 0.1, "err_peak_force"), _impact(r, 1.0, "err_peak_force"))),
        "contact_duration": ("impact contact duration: max relative error at 0.1 and 1 m/s",
                             lambda r: max(_impact(r, 0.1, "err_duration"), _impact(r, 1.0, "err_duration"))),
        "energy_drift": ("elastic packing (e = 1, mu = 0): |E_end - E_0| / E_0", lambda r: _err(r, "packing", "err_energy_drift")),
        "static_overlap": ("static column: largest relative error of a resting overlap",
                           lambda r: _err(r, "column", "err_max_overlap")),
    }
    for name, (title, fn) in measures.items():
        pts = []
        for r in results.get("grid", []):
            pss = cost.get(r["precision"], {}).get("pss", float("nan"))
            c = cost_of(model, pss, r["young"], r["dt_rayleigh"])
            label = f"{r['dt_rayleigh']:g}" if r["precision"] == "float64" else ""
            pts.append((c["s_per_run"], fn(r), r["precision"], r["young"], label))
        if _plot(out / f"pareto_{name}.png", title + "\n(labels: dt / T_R of the float64 points; error against the model "
                 "at the same E)", xlabel, "error", pts):
            made.append(f"pareto_{name}.png")
    hop = results.get("hopper", {})
    xh = "measured CPU seconds per run of the 'small' scene (600 grains, batches of replicas)"
    pts = []
    for e in hop.get("psd", [])[1:]:
        v = e.get("vs_best")
        if v and "ks_censored_statistic" in v:
            pts.append((e["wall_s"] / e["runs"], v["ks_censored_statistic"], e["precision"], e["young"],
                        f"{e['dt_rayleigh']:g}, p={v['ks_censored_p']:.2g}"))
    first = hop.get("psd", [{}])[0]
    if pts and _plot(out / "pareto_avalanche.png", "avalanche sizes: KS distance to the most accurate setting "
                     f"({first.get('precision')}, {first.get('dt_rayleigh')} T_R), censored runs as s = inf\n"
                     "(small scene, D = 3 d; labels: dt / T_R, KS p)", xh, "KS distance", pts):
        made.append("pareto_avalanche.png")
    settled = [x for x in hop.get("settled", []) + hop.get("psd", []) if x.get("settled")]
    ref = [x for x in settled if x["precision"] == "float64" and x["young"] == 7e6]
    if ref:
        best = min(ref, key=lambda x: x["dt_rayleigh"])
        m_ref = best["settled"]["mean_overlap_d"]
        pts = [(x["wall_s"] / max(x.get("runs", x.get("replicas", 1)), 1), abs(x["settled"]["mean_overlap_d"] / m_ref - 1),
                x["precision"], x["young"], f"{x['dt_rayleigh']:g}") for x in settled if x["young"] == 7e6 and x is not best]
        if _plot(out / "pareto_settled_overlap.png",
                 f"settled packing: mean overlap against float64, {best['dt_rayleigh']:g} T_R (7 MPa small scene)", xh, "error", pts):
            made.append("pareto_settled_overlap.png")
    bev = hop.get("beverloo", [])
    if len(bev) > 1:
        ref_pts = {p["outlet_d"]: p["rate_kg_s"] for p in bev[0]["points"]}
        pts = [(e["wall_s"], max(abs(p["rate_kg_s"] / ref_pts[p["outlet_d"]] - 1) for p in e["points"]), e["precision"],
                e["young"], f"{e['dt_rayleigh']:g}") for e in bev[1:]]
        pts = [p for p in pts if math.isfinite(p[1])]  # settings the engine stopped have no rate
        noise = float(np.nanmedian([p["rate_err"] / p["rate_kg_s"] for e in bev for p in e["points"]]))
        if _plot(out / "pareto_beverloo.png", "discharge rate W(D): largest |W/W_ref - 1| over D = 6-8 d "
                 f"(W_ref: {bev[0]['precision']}, {bev[0]['dt_rayleigh']:g} T_R)",
                 "measured CPU seconds for the three outlets (one run each)", "error", pts,
                 hline=(noise, f"statistical error of one rate (median, 1 sigma): {noise:.1%}")):
            made.append("pareto_beverloo.png")
    return made


def write(results_or_path, out: Path) -> list[str]:
    results = json.loads(Path(results_or_path).read_text()) if isinstance(results_or_path, str | Path) else results_or_path
    out.mkdir(parents=True, exist_ok=True)
    meta = results["meta"]
    if meta.get("command", "").split(" ")[0].endswith("__main__.py"):
        meta["command"] = "python -m pyclog.tradeoff " + meta["command"].split(" ", 1)[1]
    files = []
    gh, gr = grid_rows(results)
    _write_csv(out / "tradeoff.csv", gh, gr)
    files.append("tradeoff.csv")
    hopper = hopper_rows(results)
    for key in ("psd", "settled", "beverloo"):
        h, r = hopper[key][:2]
        _write_csv(out / f"hopper_{key}.csv", h, r)
        files.append(f"hopper_{key}.csv")
    (sh, sr), (bh, br) = spec_rows(results)
    _write_csv(out / "specialization.csv", sh, sr)
    _write_csv(out / "builds.csv", bh, br)
    files += ["specialization.csv", "builds.csv"]
    pngs = plots(results, out)
    files += pngs
    md = [f"# Speed against accuracy ({'quick' if meta['quick'] else 'full'} sweep, scene: {meta['scene']})", "",
          f"Command: `{meta['command']}`  ",
          f"Device: {meta['device']}; started {meta['started']}, finished {meta.get('finished', '?')} "
          f"({_g(meta.get('wall_s'))} s); pyclog {meta['version']} ({meta.get('git_commit', '?')}).", "",
          "Timings on this CPU are noisy (other jobs share the two cores): compare costs within this run only; "
          "the precisions were timed alternately in the same process so that their ratios are fair.", "",
          "## Cost per precision", "",
          f"Particle-steps per second on a packed bed of {meta['n_grains']} glass grains (the scene's grain count), "
          "best of alternate timings (the least disturbed by other jobs; the median and all timings are listed). "
          "Cost columns below: steps per simulated second = 1/dt with dt = (dt/T_R) x the "
          f"Rayleigh time of a grain of the scene's size at that E; runs/h = 3600 x (particle-steps/s) / (grains x "
          f"{meta['t_run']:g} s / dt), {meta['t_run_why']}.", ""]
    md.append(_md_table(["precision", "M particle-steps/s (best)", "median", "all timings"],
                        [[p, _g(v["pss"] / 1e6), _g(v.get("pss_median", float("nan")) / 1e6),
                          ", ".join(_g(x / 1e6) for x in v["pss_all"])] for p, v in results.get("cost", {}).items()]))
    offset_mm = tuple(round(x * 1e3, 2) for x in meta["impact_offset"])
    md += ["", "## Grid: impacts, elastic packing, static column", "",
           "Every error is against the exact solution of the model (float64 ODE of the damped Hertz impact; energy "
           "conservation; the static Hertz overlaps of a column): `e err` = |e - e_model|/e_model, `F_peak`, `t_c`: the "
           "largest relative error of the two speeds. Elastic packing: 125 grains, e = 1, mu = 0, in a closed box, rms "
           f"speed 0.1 m/s, {_g(meta['plan']['duration_rayleigh'])} Rayleigh times. Static column: {meta['column_n']} "
           f"grains resting on a floor at the scene's hopper coordinates. Impacts centred at {offset_mm} mm "
           "(where grains sit in the hopper: float32 resolves ~6e-8 of a coordinate). 'unstable': the engine stopped "
           "the run (InstabilityError).", ""]
    md.append(_md_table(gh, [[_g(c) for c in r] for r in gr]))
    md += ["", "## Hopper-level measures (soft scenes, few runs)", ""]
    ph, pr, ref = hopper["psd"]
    md += [f"P(s) of the 'small' scene (600 grains, 7 MPa, D0 = 8 d, D = 3 d), compared with the stored campaign "
           f"({ref.get('n', 0)} clogged runs, float64, 0.3 T_R, seeds {ref.get('seeds', '-')}, "
           f"`{Path(str(ref.get('source', '-'))).name}`, contact model {', '.join(ref.get('models') or ['-'])}; "
           "unknown: stored before pyclog recorded the model, see docs/stores.md) and with this sweep's first "
           "(most accurate) row; "
           "the runs here use seeds 100001+, independent of the campaign's. Censored runs are left out of <s> and the tests. "
           "KS: two-sample Kolmogorov-Smirnov; AD: k-sample Anderson-Darling (p clipped to [0.001, 0.25] by scipy). "
           "Settled packing columns: at the plate's opening, mean over the runs' packings.", ""]
    md.append(_md_table(ph, [[_g(c) for c in r] for r in pr]))
    sh_, sr_ = hopper["settled"]
    md += ["", "Settled packings (at the opening of the plate; fill-only batches and the P(s) runs):", ""]
    md.append(_md_table(sh_, [[_g(c) for c in r] for r in sr_]))
    bh_, br_ = hopper["beverloo"]
    bev = results.get("hopper", {}).get("beverloo", [])
    if bev:
        b0 = bev[0]
        md += ["", f"Beverloo: flat hopper D0 = {_g(b0['hopper_d'])} d, {b0['grains']} grains of the 'small' material "
               "(7 MPa), one run per outlet; W from the exits between 10% and 40% of the grains (straight-line fit, "
               "+- from four sub-windows); C and k from a straight line through W^(2/5) against D, with rho_b = the "
               "settled packing fraction x rho. Usual values: C ~ 0.58, k ~ 1.5. W_ref: the first setting.", ""]
        md.append(_md_table(bh_, [[_g(c) for c in r] for r in br_]))
    md += ["", "## Specialization", ""]
    md.append(_md_table(sh, [[_g(c) for c in r] for r in sr]))
    if br:
        md += ["", "Build cost (fresh process per row; default scene's features or Features.everything(), float64):", ""]
        md.append(_md_table(bh, [[_g(c) for c in r] for r in br]))
    md += ["", "## Time per section", ""]
    md.append(_md_table(["section", "s"], [[k, _g(v)] for k, v in results.get("timings", {}).items()]))
    md += ["", "Plots: " + ", ".join(f"[{p}]({p})" for p in pngs), ""]
    (out / "tradeoff.md").write_text("\n".join(md))
    files.append("tradeoff.md")
    return files
