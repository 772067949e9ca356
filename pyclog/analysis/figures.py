"""The paper's figures 2-6 (and the critical-angle fit) as PNG, from the analysis results.

Drawn with matplotlib's object interface (Figure + Agg canvas), so no global backend is set and no
window is opened. Every function takes the dicts built by pyclog.analysis.summary and a path, and
returns the path written. Axes: s = avalanche size in grains, P(s) = probability per unit s,
D = outlet diameter in grain diameters d, theta = cone angle in degrees.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure
from matplotlib.ticker import FixedLocator, LogLocator, NullFormatter, ScalarFormatter

from pyclog.core.constants import PAPER_CRITICAL_ANGLE, PAPER_DIVERGENCE, PAPER_PEAK

MEAN = r"$\langle s\rangle$"  # <s> in the labels


def _figure(width=6.4, height=4.6, **kw):
    fig = Figure(figsize=(width, height), **kw)
    FigureCanvasAgg(fig)
    return fig


def _save(fig, path) -> str:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    return str(path)


def _log_ticks(ax, axis: str = "x"):
    """Readable ticks on a log axis: below two decades, plain numbers at a few round values and no
    minor labels (matplotlib's default labels every minor tick there, and they overlap); above,
    labels only at the decades."""
    lo, hi = (ax.get_xlim() if axis == "x" else ax.get_ylim())
    target = ax.xaxis if axis == "x" else ax.yaxis
    target.set_minor_formatter(NullFormatter())
    if lo > 0 and hi / lo < 100:
        candidates = np.array([1, 2, 3, 5]) * 10.0 ** np.floor(np.log10(lo))
        ticks = np.concatenate([candidates * 10**k for k in range(4)])
        ticks = ticks[(ticks >= lo) & (ticks <= hi)]
        if ticks.size >= 2:
            target.set_major_locator(FixedLocator(ticks))
            fmt = ScalarFormatter()
            fmt.set_scientific(False)
            target.set_major_formatter(fmt)
            return
    target.set_major_locator(LogLocator(base=10, numticks=12))


def _errorbar(ax, h: dict, mask=None, log=False, **kw):
    s, p = np.asarray(h["s"], float), np.asarray(h["P"], float)
    lo, hi = np.asarray(h["P_lower"], float), np.asarray(h["P_upper"], float)
    m = np.ones(s.size, bool) if mask is None else np.asarray(mask, bool)
    if log:
        m &= p > 0
    yerr = np.vstack([p[m] - lo[m], hi[m] - p[m]])
    if log:
        yerr[0] = np.minimum(yerr[0], p[m] * 0.999)  # keep the lower bar on the log axis
    return ax.errorbar(s[m], p[m], yerr=yerr, fmt=kw.pop("fmt", "o"), ms=kw.pop("ms", 4), capsize=2, **kw)


def fig2_distribution(summary: dict, path) -> str:
    """Figure 2: P(s) on linear axes, with Wilson intervals, the peak marked."""
    h = summary["histogram"]
    fig = _figure()
    ax = fig.add_subplot()
    _errorbar(ax, h, label=f"{summary['n_runs']} runs ({summary['n_censored']} censored)")
    pk = summary["peak"]["s"]
    if pk is not None:
        ax.axvline(pk, color="C1", ls="--", label=f"peak s = {pk}")
    ax.axvline(PAPER_PEAK, color="0.5", ls=":", label=f"paper peak s = {PAPER_PEAK} (D = 3 d)")
    ax.set_xlabel("avalanche size s (grains)")
    ax.set_ylabel("P(s)")
    ax.set_title(f"P(s): {summary['label']}")
    ax.set_xlim(left=-0.5)
    ax.legend(fontsize=8)
    return _save(fig, path)


def fig3_tails(summary: dict, path) -> str:
    """Figure 3, two panels: left of the peak on log-log axes with the power-law fit, and right of the
    peak on semi-log axes with the geometric fit."""
    h = summary["histogram"]
    s = np.asarray(h["s"], float)
    n = summary["n_runs"]
    pk = summary["peak"]["s"]
    tail = summary["tail"]
    fig = _figure(11, 4.6)
    left_ax, ax = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    s0 = tail.get("s_start", pk)
    _errorbar(ax, h, mask=s >= pk, log=True, label="P(s), s >= peak")
    if tail.get("p") is not None and 0 < tail["p"] < 1:
        x = np.arange(s0, max(s.max(), s0 + 1) + 1)  # at least two sizes: a line, even when the tail is one size
        y = tail["n_runs"] / n * tail["p"] ** (x - s0) * (1 - tail["p"])
        lo, hi = tail["p_ci"]
        ax.plot(x, y, "C1-",
                label=f"p^s (1-p): p = {tail['p']:.4f} [{lo:.4f}, {hi:.4f}], s_c = {tail['decay_size']:.3g}")
    ax.set_yscale("log")
    ax.set_xlabel("avalanche size s (grains)")
    ax.set_ylabel("P(s)")
    ax.set_title("right of the peak (semi-log)", fontsize=10)
    ax.legend(fontsize=8, loc="upper right")
    left = summary["power_law_left"]
    hl = summary.get("histogram_unit")
    split = summary["peak"].get("split_s", pk)
    shown = False
    if hl and split is not None and split >= 1:
        sl = np.asarray(hl["s"], float)
        m = (sl >= 1) & (sl <= split)
        if np.any(m & (np.asarray(hl["P"]) > 0)):
            _errorbar(left_ax, hl, mask=m, log=True, label="P(s), 1 <= s <= peak (unit bins)")
            if left.get("alpha") is not None:
                x = np.arange(1, split + 1, dtype=float)
                z = np.exp(left["alpha"] * np.log(x))
                left_ax.plot(x, left["n_clogged"] / n * z / z.sum(), "C1-" if len(x) > 1 else "C1s",  # one size: a marker
                             label=f"s^alpha: alpha = {left['alpha']:.2f}")
            left_ax.set_xscale("log")
            left_ax.set_yscale("log")
            left_ax.set_xlim(0.8, split * 1.25)
            _log_ticks(left_ax, "x")
            left_ax.legend(fontsize=8, loc="lower right")
            shown = True
    if not shown:
        left_ax.text(0.5, 0.5, "no clogs left of the peak", ha="center", va="center", transform=left_ax.transAxes)
    left_ax.set_xlabel("avalanche size s (grains)")
    left_ax.set_ylabel("P(s)")
    left_ax.set_title("left of the peak (log-log)", fontsize=10)
    fig.suptitle(f"P(s) either side of the peak: {summary['label']}", fontsize=11)
    return _save(fig, path)


def fig4_collapse(collapse: list[dict], path) -> str:
    """Figure 4: P(s / <s>) = <s> P(s) against s / <s> for every outlet size, semi-log."""
    fig = _figure()
    ax = fig.add_subplot()
    xmax, ymin = 0.0, math.inf
    for i, c in enumerate(collapse):
        x, p = np.asarray(c["x"]), np.asarray(c["P"])
        lo, hi = np.asarray(c["P_lower"]), np.asarray(c["P_upper"])
        m = p > 0
        yerr = np.vstack([np.minimum(p[m] - lo[m], 0.999 * p[m]), hi[m] - p[m]])
        ax.errorbar(x[m], p[m], yerr=yerr, fmt="o-", ms=3, lw=0.8, capsize=1.5, color=f"C{i % 10}",
                    label=f"D = {c['outlet_d']:g} d ({MEAN} = {c['mean_size']:.3g}, {c['n_runs']} runs)")
        xmax = max(xmax, float(x[m].max()) if m.any() else 0.0)
        if m.any():
            ymin = min(ymin, float(np.min(p[m] - yerr[0])))
    xs = np.linspace(0, max(xmax, 1.0), 200)
    ax.plot(xs, np.exp(-xs), "k--", lw=1, label=f"exp(-s/{MEAN}) (geometric law, large {MEAN})")
    ax.set_yscale("log")
    if math.isfinite(ymin) and ymin > 0:  # the data set the range, not the reference line's far end
        ax.set_ylim(bottom=ymin / 3)
    ax.set_xlabel(f"s / {MEAN}")
    ax.set_ylabel(f"P(s / {MEAN})")
    ax.set_title(f"collapse of P(s / {MEAN}) (flat hopper)")
    ax.legend(fontsize=7)
    return _save(fig, path)


def fig5_mean_size(series: dict, path) -> str:
    """Figure 5: <s> against D with bootstrap intervals, the divergent fit A / |D - D_c|^gamma, the
    exponential form C exp(k D^2), and the paper's curve."""
    pts = [p for p in series["points"] if p["mean_size"] is not None]
    fig = _figure()
    ax = fig.add_subplot()
    d = np.array([p["outlet_d"] for p in pts])
    m = np.array([p["mean_size"] for p in pts])
    lo = np.array([p["ci"][0] if p["ci"][0] is not None else p["mean_size"] for p in pts])
    hi = np.array([p["ci"][1] if p["ci"][1] is not None else p["mean_size"] for p in pts])
    ax.errorbar(d, m, yerr=np.vstack([m - lo, hi - m]), fmt="o", capsize=3, color="k", label=f"{MEAN}, 95% bootstrap")
    bounds = [p for p in series["points"] if p["mean_size"] is None and p["lower_bound"] is not None]
    if bounds:
        ax.plot([p["outlet_d"] for p in bounds], [p["lower_bound"] for p in bounds], "k^", mfc="none",
                label="no clog: lower bound")
    comp = series.get("comparison") or {}
    dmin, dmax = float(d.min()), float(d.max())
    # log axis: the means span decades (a linear one flattens all but the largest to zero)
    top = float(np.nanmax(hi)) * 3 if hi.size else 10.0
    bottom = max(float(np.nanmin(lo[lo > 0])) / 3 if np.any(lo > 0) else 0.3, 0.1)
    div = comp.get("divergent") or {}
    if div.get("A") is not None and div.get("D_c") is not None:
        xx = np.linspace(dmin - 0.1, min(div["D_c"] - 1e-3, dmax + 0.5 * (div["D_c"] - dmax) + 0.2), 300)
        yy = div["A"] / np.abs(xx - div["D_c"]) ** div["gamma"]
        keep = (yy < top) & (yy > bottom)
        crit = comp["divergent"].get("criteria") or {}
        ax.plot(xx[keep], yy[keep], "C0-", label=f"A/|D-D_c|^γ: A = {div['A']:.3g}, D_c = {div['D_c']:.3g}, "
                                                f"γ = {div['gamma']:.3g}; AIC {crit.get('AIC', math.nan):.1f}")
        if div["D_c"] < dmax + 3 * max(dmax - dmin, 0.25):
            ax.axvline(div["D_c"], color="C0", ls=":", label=f"D_c = {div['D_c']:.3g} d (where the fit diverges)")
    ex = comp.get("exponential") or {}
    if ex.get("C") is not None:
        xx = np.linspace(dmin - 0.1, dmax + 0.3, 300)
        yy = ex["C"] * np.exp(ex["k"] * xx**2)
        keep = (yy < top) & (yy > bottom)
        crit = ex.get("criteria") or {}
        ax.plot(xx[keep], yy[keep], "C2--",
                label=f"C exp(k D^2): C = {ex['C']:.3g}, k = {ex['k']:.3g}; AIC {crit.get('AIC', math.nan):.1f}")
    xx = np.linspace(dmin - 0.1, min(PAPER_DIVERGENCE["D_c"] - 0.05, dmax + 0.3), 200)
    yy = PAPER_DIVERGENCE["A"] / np.abs(xx - PAPER_DIVERGENCE["D_c"]) ** PAPER_DIVERGENCE["gamma"]
    keep = (yy < top) & (yy > bottom)
    fit = PAPER_DIVERGENCE
    ax.plot(xx[keep], yy[keep], color="0.6", ls=":", label=f"paper: {fit['A']:g}/|D - {fit['D_c']:g}|^{fit['gamma']:g}")
    ax.set_xlabel("outlet diameter D (grain diameters d)")
    ax.set_ylabel(f"{MEAN} (grains)")
    ax.set_yscale("log")
    ax.set_ylim(bottom=bottom, top=top)
    ax.yaxis.set_minor_formatter(NullFormatter())
    ax.set_title("mean avalanche size against outlet size (flat hopper)")
    ax.legend(fontsize=7, loc="upper left")
    return _save(fig, path)


def fig6_angles(angle_summaries: list[dict], path, s_max_linear: int = 60) -> str:
    """Figure 6: P(s) for each cone angle (unit bins, linear, s <= s_max_linear) and the Kaplan-Meier survival of
    the flow P(S > s) (log-log), which keeps the censored runs as lower bounds."""
    fig = _figure(11, 4.6)
    ax, ax2 = fig.add_subplot(1, 2, 1), fig.add_subplot(1, 2, 2)
    for i, summ in enumerate(angle_summaries):
        h = summ["histogram_unit"]
        color = f"C{i % 10}"
        theta = summ["config"]["theta_deg"]
        if h["s"]:
            s = np.asarray(h["s"])
            m = s <= s_max_linear
            ax.plot(s[m], np.asarray(h["P"])[m], "o-", ms=3, lw=0.8, color=color,
                    label=f"theta = {theta:g} deg ({summ['n_runs']} runs, {summ['n_censored']} censored)")
        km = summ["kaplan_meier"]
        x = np.asarray(km["s"], float)
        y = np.asarray(km["S"], float)
        xs = np.unique(np.concatenate([[1.0], x[x >= 1], [max(km["largest_size"], 1)]]))
        idx = np.searchsorted(x, xs, side="right") - 1
        ys = np.where(idx >= 0, y[np.maximum(idx, 0)] if y.size else 1.0, 1.0)
        ok = ys > 0
        ax2.step(xs[ok], ys[ok], where="post", color=color, label=f"theta = {theta:g} deg")
    ax.set_xlabel("avalanche size s (grains)")
    ax.set_ylabel("P(s)")
    ax.set_title("P(s) for each cone angle")
    ax.legend(fontsize=7)
    ax2.set_xscale("log")
    ax2.set_yscale("log")
    ax2.set_xlabel("avalanche size s (grains)")
    ax2.set_ylabel("P(S > s) (Kaplan-Meier)")
    ax2.set_title("survival of the flow, censored runs as lower bounds")
    ax2.legend(fontsize=7)
    return _save(fig, path)


def fig7_critical_angle(series: dict, path) -> str:
    """The fraction of runs that do not clog against theta, with the logistic fit and theta_c."""
    fig = _figure()
    ax = fig.add_subplot()
    pa = series["per_angle"]
    th = np.array([a["theta_deg"] for a in pa])
    v = np.array([a["no_clog"]["value"] for a in pa], float)
    lo = np.array([a["no_clog"]["ci"][0] for a in pa], float)
    hi = np.array([a["no_clog"]["ci"][1] for a in pa], float)
    ax.errorbar(th, v, yerr=np.vstack([v - lo, hi - v]), fmt="o", capsize=3, color="k",
                label="runs without a clog (Wilson 95%)")
    fit = series["logistic"]
    if fit.get("width") is not None:
        xx = np.linspace(th.min() - 5, th.max() + 5, 300)
        ax.plot(xx, 1 / (1 + np.exp(-(xx - fit["theta_c"]) / fit["width"])), "C0-",
                label=f"logistic: theta_c = {fit['theta_c']:.3g} deg, w = {fit['width']:.3g} deg")
    if fit.get("theta_c") is not None:
        ax.axvline(fit["theta_c"], color="C0", ls=":", label=f"theta_c = {fit['theta_c']:.3g} deg (half the runs clog)")
        lo_c, hi_c = fit["theta_c_ci"]
        if lo_c is not None and hi_c is not None:
            ax.axvspan(lo_c, hi_c, color="C0", alpha=0.15, label="theta_c, 95% interval")
    elif fit.get("bracket") and None not in fit["bracket"]:
        ax.axvspan(*fit["bracket"], color="C0", alpha=0.15, label="theta_c bracket (separated data)")
    ax.axvline(PAPER_CRITICAL_ANGLE, color="0.5", ls="--", label=f"paper: {PAPER_CRITICAL_ANGLE:g} deg")
    ax.set_ylim(-0.05, 1.05)
    ax.set_xlabel("cone angle theta (degrees)")
    ax.set_ylabel("fraction of runs without a clog")
    ax.set_title(f"critical angle: D = {series['outlet_d']:g} d, N = {series['n_grains']}")
    ax.legend(fontsize=7)
    return _save(fig, path)
