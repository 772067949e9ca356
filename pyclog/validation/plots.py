"""The figures of `pyclog validate`: contact forces, restitution, the Chung & Ooi benchmarks and the
hopper's avalanche-size distributions, each drawn from the results of its check and written as PNG
into the report folder."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from pyclog.validation.common import EPS32, EPS64, YADE_HERTZ_FAC


# ---- plots ------------------------------------------------------------------------------------------------
def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    plt.rcParams.update({"font.size": 9, "axes.grid": True, "grid.alpha": 0.3, "legend.fontsize": 7.5})
    return plt


def _floor(x, f=1e-17):
    return np.maximum(np.abs(np.asarray(x, float)), f)


def _save(plt, fig, d: Path, name: str, rect=None) -> str:
    """Lay out, write d/name (110 dpi) and close the figure; returns the file name."""
    fig.tight_layout(rect=rect or (0, 0, 1, 1))
    fig.savefig(d / name, dpi=110)
    plt.close(fig)
    return name


def plot_forces(res, d: Path):
    plt = _plt()
    files = []
    el = res["elastic"]
    dr = np.array(el["delta_over_R"])
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    ax[0].loglog(dr, el["ss_pyclog"], "-", color="C0", label="pyclog sphere-sphere")
    ax[0].loglog(dr, el["ss_yade"], "o", mfc="none", color="C0", label="YADE sphere-sphere")
    ax[0].loglog(dr, el["sw_pyclog"], "-", color="C1", label="pyclog sphere-wall")
    ax[0].loglog(dr, el["sw_yade"], "s", mfc="none", color="C1", label="YADE wall, hertzian=True")
    ax[0].loglog(dr, el["sw_yade_default"], "x", color="C2", label="YADE utils.wall default (R* = R/2)")
    ax[0].loglog(dr, el["facet_yade_default"], "+", color="C3", label="YADE facet default (R* = 2R/3)")
    ax[0].set_xlabel("overlap delta / R")
    ax[0].set_ylabel("normal force (N)")
    ax[0].set_title("Hertz normal force, E = 70 GPa, d = 1 mm")
    ax[0].legend()
    ys, yw = np.array(el["ss_yade"]), np.array(el["sw_yade"])
    hz = math.sqrt(YADE_HERTZ_FAC / (1 + YADE_HERTZ_FAC))
    ax[1].loglog(dr, _floor(np.array(el["ss_pyclog"]) / ys - 1), "o-", label="sphere-sphere, float64")
    ax[1].loglog(dr, _floor(np.array(el["sw_pyclog"]) / yw - 1), "s-", label="sphere-wall, float64 (raw)")
    ax[1].loglog(dr, _floor(np.array(el["sw_pyclog"]) * hz / yw - 1), "s--", label="sphere-wall, x (1+1e-8)^-1/2")
    if "ss_pyclog_mixed" in el:
        ax[1].loglog(dr, _floor(np.array(el["ss_pyclog_mixed"]) / ys - 1), "v-", label="sphere-sphere, mixed")
    if "ss_pyclog32" in el:
        ax[1].loglog(dr, _floor(np.array(el["ss_pyclog32"]) / ys - 1), "^:", label="sphere-sphere, float32")
        ax[1].loglog(dr, 6 * EPS32 * 2 / dr + 64 * EPS32, "k:", lw=0.8, label="float32 bound 6 eps32 2R/delta")
    ax[1].loglog(dr, 6 * EPS64 * 2 / dr + 64 * EPS64, "k-.", lw=0.8, label="float64 bound")
    ax[1].set_xlabel("overlap delta / R")
    ax[1].set_ylabel("|F_pyclog / F_YADE - 1| (1e-17 = equal)")
    ax[1].set_title("relative difference")
    ax[1].legend()
    files.append(_save(plt, fig, d, "forces_normal.png"))

    dm = res["damping"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, (dr_, c) in enumerate(((1e-5, "C0"), (1e-4, "C1"), (1e-3, "C2"))):
        rows = [(i, r) for i, r in enumerate(dm["dss"]) if abs(r["delta_over_R"] - dr_) < 1e-12]
        v = np.array([r["v_approach"] for _, r in rows])
        fel = np.array([r["Fn_elastic_model"] for _, r in rows])
        yv = np.array([r["Fn_total_yade"] for _, r in rows]) / fel
        pc = np.array([dm["ss_n_clamped"][i] for i, _ in rows]) / fel
        pa = np.array([dm["ss_n_attractive"][i] for i, _ in rows]) / fel
        ax[0].plot(v, pc, "-", color=c, label=f"pyclog clamped, delta/R = {dr_:g}")
        ax[0].plot(v, pa, ":", color=c, label="pyclog attractive" if k == 0 else None)
        ax[0].plot(v, yv, "o", mfc="none", color=c, label="YADE" if k == 0 else None)
    ax[0].set_xscale("symlog", linthresh=0.01)
    ax[0].set_yscale("symlog", linthresh=1)
    ax[0].set_xlabel("normal approach speed (m/s), < 0: separating")
    ax[0].set_ylabel("total normal force / elastic force")
    ax[0].set_title("damping force, sphere-sphere, e = 0.8 (paper map)")
    ax[0].legend()
    for g, rows, key, mk in (("sphere-sphere", dm["tss"], "ss_t_clamped", "o"), ("sphere-wall", dm["tsw"], "sw_t_clamped", "s")):
        v = [r["v_t_rel"] for r in rows]
        ax[1].loglog(v, [r["shearViscous_norm"] for r in rows], mk, mfc="none", label=f"YADE {g} (uncapped)")
        ax[1].loglog(v, dm[key], mk + "-", ms=3, label=f"pyclog {g} (capped at mu Fn)")
        ax[1].axhline(rows[0]["mu_Fn"], ls=":", color="k", lw=0.8)
    ax[1].set_xlabel("tangential relative speed (m/s)")
    ax[1].set_ylabel("tangential force (N)")
    ax[1].set_title("tangential viscous force, delta/R = 1e-3 (dotted: mu Fn)")
    ax[1].legend()
    files.append(_save(plt, fig, d, "forces_damping.png"))

    tg = res["tangential"]
    oc = res["overlap_change"]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for g, c in (("sphere_sphere", "C0"), ("sphere_wall", "C1")):
        t = tg[g]
        ax[0].plot(np.array(t["u_yade"]) / t["u_c"], np.array(t["Ft_pyclog"]) / t["mu_Fn"], "-", color=c, label=f"pyclog {g}")
        ax[0].plot(np.array(t["u_yade"])[::3] / t["u_c"], np.array(t["Ft_yade"])[::3] / t["mu_Fn"], "o", ms=3, mfc="none",
                   color=c, label=f"YADE {g}")
    ax[0].set_xlabel("imposed tangential displacement / u_c (u_c = mu Fn / k_t)")
    ax[0].set_ylabel("F_t / (mu Fn)")
    ax[0].set_title("F_t at delta/R = 1e-3, path 0, 3u_c, -3u_c, 3u_c")
    ax[0].legend()
    dy = [r["delta_over_R"] * 1e3 for r in oc["yade"]]
    ax[1].plot(dy, [-r["Ft_yade"] for r in oc["yade"]], "o", ms=7, mfc="none", label="YADE (incremental spring)")
    ax[1].plot([r["delta_over_R"] * 1e3 for r in oc["pyclog"]], [-r["Ft"] for r in oc["pyclog"]], "s", label="pyclog (total spring)")
    dd = np.linspace(0.6, 2.1, 50)
    kt1 = -oc["pyclog"][0]["Ft"] / math.sqrt(oc["pyclog"][0]["delta_over_R"])
    ax[1].plot(dd, kt1 * np.sqrt(dd * 1e-3), "k:", lw=0.8, label="docs/model.md: k_t(delta) u_0")
    for k, r in enumerate(oc["yade"]):
        ax[1].annotate(["loaded", "overlap up", "overlap down"][k], (dy[k], -r["Ft_yade"]), fontsize=7,
                       xytext=(4, -10), textcoords="offset points")
    ax[1].set_xlabel("overlap delta / R (x 1e-3)")
    ax[1].set_ylabel("|F_t| (N) at fixed u_t = u_0")
    ax[1].set_title("overlap change at fixed u_t (sphere-wall)")
    ax[1].legend()
    files.append(_save(plt, fig, d, "forces_tangential.png"))
    return files


def _pairs(res, variant, kind):
    return res["py"].get(f"{variant}|{kind}", [])


def plot_restitution(res, d: Path):
    plt = _plt()
    files = []
    styles = {"clamped+paper": ("C0", "o"), "clamped+calibrated": ("C1", "s"), "attractive+paper": ("C2", "^")}
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.9))
    for variant, (c, mk) in styles.items():
        pairs = [(y, p) for y, p in _pairs(res, variant, "fine") if y["geom"] == "sphere_sphere" and y["v"] == 1.0]
        et = [y["e_target"] for y, _ in pairs]
        ax[0].plot(et, [p["e_measured"] for _, p in pairs], mk + "-", color=c, ms=4, label=f"pyclog {variant}")
        if not variant.startswith("attractive"):
            ax[0].plot(et, [y["e_measured"] for y, _ in pairs], mk, color=c, ms=9, mfc="none", label=f"YADE {variant.split('+')[1]} map")
        ax[1].plot(et, [p["duration_free_flight"] / p["hertz_duration"] for _, p in pairs], mk + "-", color=c, ms=4,
                   label=f"pyclog {variant}")
        ax[2].plot(et, [p["peak_overlap"] / p["hertz_peak_overlap"] for _, p in pairs], mk + "-", color=c, ms=4,
                   label=f"pyclog {variant}")
        if not variant.startswith("attractive"):
            ax[1].plot(et, [y["duration_free_flight"] / y["hertz_duration"] for y, _ in pairs], mk, color=c, ms=9, mfc="none",
                       label=f"YADE {variant.split('+')[1]} map")
            ax[2].plot(et, [y["peak_overlap"] / y["hertz_peak_overlap"] for y, _ in pairs], mk, color=c, ms=9, mfc="none",
                       label=f"YADE {variant.split('+')[1]} map")
    ax[0].plot([0, 1], [0, 1], "k:", lw=0.8)
    ax[0].set_xlabel("target e")
    ax[0].set_ylabel("measured e")
    ax[0].set_title("restitution at t_H/200 (every speed gives the same)")
    ax[1].set_xlabel("target e")
    ax[1].set_ylabel("contact duration / elastic Hertz time t_H")
    ax[1].set_title("contact duration (first touch to zero gap)")
    ax[2].set_xlabel("target e")
    ax[2].set_ylabel("peak overlap / elastic Hertz peak")
    ax[2].set_title("peak overlap")
    for a in ax:
        a.legend()
    files.append(_save(plt, fig, d, "restitution_fine.png"))

    fig, ax = plt.subplots(2, 3, figsize=(13, 7))
    for row, geom in enumerate(("sphere_sphere", "sphere_wall")):
        for col, (qty, lab) in enumerate((("e_measured", "measured e"), ("duration_free_flight", "duration / t_H"),
                                          ("peak_overlap", "peak overlap / Hertz peak"))):
            a = ax[row, col]
            for k, e in enumerate((0.3, 0.5, 0.8, 0.95)):
                c = f"C{k}"
                for variant, mk, off in (("clamped+calibrated", "o", -0.06), ("attractive+paper", "^", 0.06)):
                    pairs = [(y, p) for y, p in _pairs(res, variant, "coarse") if y["geom"] == geom and y["e_target"] == e]
                    if not pairs:
                        continue
                    norm = {"e_measured": lambda r: 1.0, "duration_free_flight": lambda r: r["hertz_duration"],
                            "peak_overlap": lambda r: r["hertz_peak_overlap"]}[qty]
                    v = np.array([y["v"] for y, _ in pairs]) * (1 + off)
                    a.plot(v, [p[qty] / norm(p) for _, p in pairs], mk, color=c, ms=4,
                           label=f"pyclog {variant}, e = {e}" if col == 0 and row == 0 else None)
                    if variant == "clamped+calibrated":
                        a.plot(v * (1 - 2 * off), [y[qty] / norm(y) for y, _ in pairs], "x", color=c, ms=5,
                               label=f"YADE calibrated map, e = {e}" if col == 0 and row == 0 else None)
            a.set_xscale("log")
            a.set_xlabel("impact speed (m/s)")
            a.set_ylabel(lab)
            a.set_title(f"{geom}, dt = 5e-7 s, 4 start phases")
    fig.legend(*ax[0, 0].get_legend_handles_labels(), loc="lower center", ncol=4, fontsize=7)
    files.append(_save(plt, fig, d, "restitution_coarse.png", rect=(0, 0.1, 1, 1)))
    return files


def plot_chung_ooi(res, d: Path):
    plt = _plt()
    files = []
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.8))
    for k, name in enumerate(("aluminium_oxide", "cast_iron")):
        for variant, mk in (("clamped+calibrated", "o"), ("clamped+paper", "s"), ("attractive+paper", "^")):
            rr = [r for r in res["test3"] if r["material"] == name and r["variant"] == variant]
            ax[0].plot([r["e_target"] for r in rr], [r["e_measured"] for r in rr], mk + ("-" if k == 0 else "--"), ms=4,
                       label=f"{name}, {variant}")
    ax[0].plot([0, 1], [0, 1], "k:", lw=0.8)
    ax[0].set_xlabel("input e")
    ax[0].set_ylabel("measured e")
    ax[0].set_title("Chung & Ooi test 3: sphere on a rigid plane, 3.9 m/s")
    ax[0].legend(fontsize=6)
    t12 = res["tests12"]
    names = [f"T{r['test']} {r['material']}" for r in t12]
    x = np.arange(len(t12))
    for j, (q, lab) in enumerate((("duration_free_flight", "duration"), ("peak_overlap", "peak overlap"), ("peak_force", "peak force"))):
        a_key = {"duration_free_flight": "analytic_duration", "peak_overlap": "analytic_peak_overlap",
                 "peak_force": "analytic_peak_force"}[q]
        ax[1].bar(x + 0.25 * (j - 1), [abs(r[q] / r[a_key] - 1) for r in t12], 0.25, label=lab)
    ax[1].set_yscale("log")
    ax[1].set_ylim(1e-8, 1e-4)
    ax[1].set_xticks(x, names, rotation=15)
    ax[1].set_ylabel("|pyclog / analytic Hertz - 1|")
    ax[1].set_title("tests 1-2: elastic impacts at t_H/1000")
    ax[1].legend()
    files.append(_save(plt, fig, d, "chung_ooi_normal.png"))

    t4 = res["test4"]
    fig, ax = plt.subplots(len(t4), 3, figsize=(13, 3.6 * len(t4)), squeeze=False)
    crit = res["test4_critical_angle"]
    for row, (name, t) in enumerate(t4.items()):
        ang = np.array(t["angle"])
        vn, vt = np.array(t["v_n0"]), np.array(t["v_t0"])
        R = t["R"]
        series = (("pyclog", "pyclog (total spring)", "o-", "C0"), ("yade_facet", "YADE facet (incremental)", "s", "C1"),
                  ("yade_wall", "YADE utils.wall", "x", "C2"), ("ref_total", "continuous total-spring law", "-", "k"),
                  ("ref_incremental", "continuous incremental law", "--", "0.4"))
        for key, lab, st, c in series:
            s = t[key]
            kw = {"ms": 4, "mfc": "none"} if "s" == st or "o" in st else {"lw": 0.9}
            ax[row, 0].plot(ang, s["e_t"], st, color=c, label=lab, **kw)
            ax[row, 1].plot(ang, np.array(s["omega"]) * R / vt, st, color=c, label=lab, **kw)
            ax[row, 2].plot(ang, np.degrees(np.arctan2(np.array(s["v_cp"]), np.array(s["e_n"]) * vn)), st, color=c, label=lab, **kw)
        sl = ang >= crit
        ax[row, 0].plot(ang[sl], np.array(t["analytic_sliding"]["e_t"])[sl], ":", color="C3", lw=2, label="rigid-body sliding")
        ax[row, 1].plot(ang[sl], (np.array(t["analytic_sliding"]["omega"]) * R / vt)[sl], ":", color="C3", lw=2,
                        label="rigid-body sliding")
        mu, e = t["mu"], t["e"]
        th = np.radians(ang[sl])
        ax[row, 2].plot(ang[sl], np.degrees(np.arctan((np.tan(th) - 3.5 * mu * (1 + e)) / e)), ":", color="C3", lw=2,
                        label="rigid-body sliding")
        for a in ax[row, :2]:
            a.axhline(5 / 7, color="C4", ls="-.", lw=0.8, label="rolling limit 5/7")
        for a in ax[row]:
            a.axvline(crit, color="0.6", lw=0.8)
            a.set_xlabel("incident angle from the normal (deg)")
        ax[row, 0].set_ylabel("tangential restitution v_t' / v_t")
        ax[row, 1].set_ylabel("spin after, omega R / v_t")
        ax[row, 2].set_ylabel("contact-point rebound angle (deg)")
        ax[row, 0].set_title(f"{name}: tangential restitution")
        ax[row, 1].set_title(f"{name}: spin after impact")
        ax[row, 2].set_title(f"{name}: rebound angle atan(v_cp'/v_n')")
        ax[row, 0].legend(fontsize=6)
    files.append(_save(plt, fig, d, "chung_ooi_oblique.png"))
    return files


def plot_hopper(st, yruns, pruns, d: Path, name="hopper", title="small hopper"):
    """The histograms, the CDF and the survival of one hopper comparison, as NAME_histograms.png and NAME_survival.png."""
    plt = _plt()
    fig, ax = plt.subplots(1, 3, figsize=(13, 3.9))
    ys = np.array([r["avalanche_size"] for r in yruns if r["clogged"]])
    ps = np.array([r["avalanche_size"] for r in pruns if r["clogged"]])
    top = int(max(ys.max(), ps.max())) + 1
    logb = np.unique(np.round(np.logspace(0, math.log10(top + 1), 16)).astype(int))
    linb = np.arange(0, top + 4, 4)
    for s, lab, c, mk in ((ys, "YADE", "C1", "s"), (ps, "pyclog", "C0", "o")):
        h = np.histogram(s, bins=logb)[0] / (len(s) * np.diff(logb))
        mid = np.sqrt(logb[:-1] * np.maximum(logb[1:] - 1, logb[:-1]))
        ax[0].plot(mid[h > 0], h[h > 0], mk + "-", color=c, ms=4, mfc="none", label=f"{lab} (n = {len(s)} clogged)")
        h = np.histogram(s, bins=linb)[0] / (len(s) * 4)
        ax[1].plot(linb[:-1][h > 0] + 1.5, h[h > 0], mk + "-", color=c, ms=4, mfc="none", label=lab)
        xs = np.sort(s)
        ax[2].step(xs, np.arange(1, len(xs) + 1) / len(xs), where="post", color=c, label=lab)
    ax[0].set_xscale("log")
    ax[0].set_yscale("log")
    ax[0].set_title("P(s) per unit s, logarithmic bins")
    ax[1].set_yscale("log")
    ax[1].set_title("P(s) per unit s, bins of 4 grains")
    ax[2].set_title(f"CDF: KS p = {st['ks']['p']:.2f}, chi2 p = {st['chi2']['p']:.2f}")
    for a in ax:
        a.set_xlabel("avalanche size s (grains)")
        a.legend()
    ax[0].set_ylabel("P(s)")
    ax[2].set_ylabel("fraction of clogged runs with size <= s")
    fig.suptitle(f"{title[:1].upper() + title[1:]}: avalanche sizes of the clogged runs, YADE and pyclog", fontsize=10)
    files = [_save(plt, fig, d, f"{name}_histograms.png", rect=(0, 0, 1, 0.95))]
    from pyclog.analysis.tails import survival_figure

    split = {lab: ([r["avalanche_size"] for r in runs], [r["clogged"] for r in runs])
             for lab, runs in (("pyclog", pruns), ("YADE", yruns))}  # the colours of the histograms (C0, C1)
    thresholds = [tf["threshold"] for tf in st.get("tail_fractions", [])]
    files.append(Path(survival_figure(split, d / f"{name}_survival.png", thresholds,
                                      f"{title[:1].upper() + title[1:]}: survival of the flow, all runs "
                                      "(censored as lower bounds)")).name)  # the report links names in its folder
    return files
