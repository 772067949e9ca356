"""The analysis of `pyclog analyze`: analyze(records, out_dir) groups the runs by configuration (D,
theta, N), computes the per-configuration numbers (summary.summarize_sample), the <s>(D) fits of the
flat series, the collapse, the cone-angle series and the critical angle, draws the figures, writes
report.md (pyclog.analysis.report) and analysis.json, and returns the same numbers as a JSON-ready
dict (non-finite values as None)."""

from __future__ import annotations

import contextlib
import json
import math
import os
from pathlib import Path

import numpy as np

from pyclog.analysis import figures
from pyclog.analysis.arches import arch_distributions
from pyclog.analysis.distributions import LEVEL, size_histogram
from pyclog.analysis.records import Configuration, _as_dict, group_runs
from pyclog.analysis.report import FIGURE_FILES, PAPER_TENSION, REFERENCE_D, render_report
from pyclog.analysis.summary import angle_series, collapse_consistency, mean_size_series, summarize_sample
from pyclog.analysis.tails import compare_groups, survival_figure, tail_summaries
from pyclog.hopper.estimate import plural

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


