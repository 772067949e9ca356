"""Checks 4 and 5 of `pyclog validate` (full run only): avalanche-size distributions of two flat hoppers
(common.HOPPER_SCENES: the small one of validation/hopper_small.toml and the one of validation/hopper_tail.toml,
whose bed can nearly drain), YADE's stored runs (data/yade/) against pyclog's, the same fills for each seed,
then the body (KS, Anderson-Darling, chi-square) and the tail (fractions with Fisher's exact test) of P(s)."""

from __future__ import annotations

import json
import math
import time
from pathlib import Path

import numpy as np

from pyclog.analysis.tails import clopper_pearson, fraction_fisher
from pyclog.validation.common import HOPPER_SMALL, Context, HopperScene, load_json, rel_err


# ---- 4 and 5. avalanche histograms of the flat hoppers ------------------------------------------------------
def run_pyclog_hopper(ctx, seeds, batch=50, progress=None, scene: HopperScene = HOPPER_SMALL):
    """pyclog's runs of the scene, one per seed, by run_batch in batches of replicas."""
    from pyclog.hopper.protocol import run_batch

    cfg = scene.pyclog_config()
    runs = []
    t0 = time.perf_counter()
    for k in range(0, len(seeds), batch):
        chunk = seeds[k : k + batch]
        for r in run_batch(cfg, chunk, device=ctx.device):
            d = r.as_dict()
            runs.append({key: d[key] for key in ("seed", "avalanche_size", "clogged", "censored", "end_reason", "clog_time_s",
                                                 "open_time_s", "settled", "end_time_s", "exit_times_s", "steps",
                                                 "remaining", "precision", "device", "git_commit")})
        if progress:
            progress(f"pyclog {scene.name.replace('_', ' ')}: {len(runs)}/{len(seeds)} runs, {time.perf_counter() - t0:.0f} s")
    return {"scene_file": scene.scene_file, "scene_toml": cfg.to_toml(), "runs": runs,
            "wall_s": time.perf_counter() - t0, "batch": batch}


def scene_key(toml_text: str) -> str:
    """What makes two validated scenes (HopperConfig.to_toml) the same experiment: every section but
    [output] (file names, pictures), compared as data, so comments and new output keys do not count."""
    import tomllib

    raw = tomllib.loads(toml_text)
    raw.pop("output", None)
    return json.dumps(raw, sort_keys=True)


def _bins_for(a, b, min_expected=5):
    """Bin edges over s (integers) such that every bin holds >= min_expected runs of the pooled sample."""
    pooled = np.sort(np.concatenate([a, b]))
    edges = [0]
    count = 0
    for v in range(int(pooled.max()) + 1):
        count += int(np.sum(pooled == v))
        if count >= 2 * min_expected:
            edges.append(v + 1)
            count = 0
    if count and len(edges) > 1:
        edges[-1] = int(pooled.max()) + 1
    elif count:
        edges.append(int(pooled.max()) + 1)
    return edges


def _mean_ci(x, rng, n_boot=10000):
    x = np.asarray(x, float)
    m = float(x.mean())
    se = float(x.std(ddof=1) / math.sqrt(len(x)))
    boot = rng.choice(x, size=(n_boot, len(x)), replace=True).mean(axis=1)
    return {"n": len(x), "mean": m, "t95": [m - 1.96 * se, m + 1.96 * se],
            "boot95": [float(np.percentile(boot, 2.5)), float(np.percentile(boot, 97.5))], "median": float(np.median(x)),
            "std": float(x.std(ddof=1))}


TAIL_THRESHOLD = 40  # grains: "s > 40 is very rare" in the paper's D = 3 d hopper (its Fig. 2)
TAIL_S = TAIL_THRESHOLD  # grains: the large avalanches counted among the clogged runs (the report's "tail")


def hopper_statistics(yade_runs, py_runs, poll_interval=None, n_grains=None, tail_threshold=TAIL_THRESHOLD):
    """YADE against pyclog: the body (KS, Anderson-Darling, chi-square, Mann-Whitney, Welch) and the tail
    (fractions of runs with s >= N/3 and s >= tail_threshold, exact intervals, Fisher's exact test)."""
    from scipy import stats

    from pyclog.analysis.tails import compare_samples, default_thresholds

    def split(runs):
        s = np.array([r["avalanche_size"] for r in runs])
        clog = np.array([r["clogged"] for r in runs])
        return s, clog

    ys, yc_ = split(yade_runs)
    ps, pc = split(py_runs)
    a, b = ys[yc_], ps[pc]
    rng = np.random.default_rng(12345)
    seeds = [r["seed"] for r in yade_runs if "seed" in r]
    out = {"n_runs": {"yade": len(ys), "pyclog": len(ps)}, "seeds": [min(seeds), max(seeds)] if seeds else None,
           "end_reasons": {"yade": _count([r["end_reason"] for r in yade_runs]), "pyclog": _count([r["end_reason"] for r in py_runs])},
           "clogged_mean": {"yade": _mean_ci(a, rng), "pyclog": _mean_ci(b, rng)},
           "all_mean_lower_bound": {"yade": _mean_ci(ys, rng), "pyclog": _mean_ci(ps, rng)}}
    ks = stats.ks_2samp(a, b)
    out["ks"] = {"statistic": float(ks.statistic), "p": float(ks.pvalue)}
    import warnings

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # anderson_ksamp warns when it caps the p-value at 0.001 or 0.25
        ad = stats.anderson_ksamp([a, b])
    out["anderson_darling"] = {"statistic": float(ad.statistic), "p": float(ad.pvalue),
                               "note": "scipy caps this p-value to [0.001, 0.25]"}
    edges = _bins_for(a, b)
    ha = np.histogram(a, bins=edges)[0]
    hb = np.histogram(b, bins=edges)[0]
    chi = stats.chi2_contingency(np.array([ha, hb]))
    out["chi2"] = {"edges": edges, "yade": ha.tolist(), "pyclog": hb.tolist(), "statistic": float(chi.statistic),
                   "dof": int(chi.dof), "p": float(chi.pvalue)}
    mw = stats.mannwhitneyu(a, b, alternative="two-sided")
    out["mann_whitney"] = {"statistic": float(mw.statistic), "p": float(mw.pvalue)}
    wt = stats.ttest_ind(a, b, equal_var=False)
    out["welch_t"] = {"statistic": float(wt.statistic), "p": float(wt.pvalue)}
    cens = np.array([[int(yc_.sum()), int((~yc_).sum())], [int(pc.sum()), int((~pc).sum())]])
    fe = stats.fisher_exact(cens)
    out["censored_fisher"] = {"table": cens.tolist(), "p": float(fe.pvalue)}
    ot_y = np.array([r["open_time_s"] for r in yade_runs])
    ot_p = np.array([r["open_time_s"] for r in py_runs])
    # opening times are multiples of the poll interval; YADE's are stored to 10 digits, so compare poll indices
    if poll_interval:
        poll = float(poll_interval)
    elif len(set(ot_p)) > 1:
        poll = float(np.min(np.diff(np.unique(np.round(ot_p, 9)))))
    else:
        poll = 1.0
    iy, ip = np.round(ot_y / poll).astype(int), np.round(ot_p / poll).astype(int)
    out["open_time"] = {"yade": _mean_ci(ot_y, rng), "pyclog": _mean_ci(ot_p, rng), "poll_s": poll,
                        "mann_whitney_p": float(stats.mannwhitneyu(iy, ip, alternative="two-sided").pvalue)}

    def rate(runs):
        return np.array([r["avalanche_size"] / r["clog_time_s"] for r in runs if r["clogged"] and r["avalanche_size"] >= 5
                         and r["clog_time_s"]])

    ry, rp = rate(yade_runs), rate(py_runs)
    big = TAIL_S
    out["tail"] = {"s": big, "yade": int(np.sum(a >= big)), "pyclog": int(np.sum(b >= big))}
    # the tail over all runs (censored runs with s >= T are in it; see pyclog.analysis.tails)
    thresholds = default_thresholds(n_grains, tail_threshold)
    out["tail_fractions"] = compare_samples(ys, yc_, ps, pc, thresholds)["tails"]
    out["flow_rate"] = {"yade": _mean_ci(ry, rng), "pyclog": _mean_ci(rp, rng), "ks_p": float(stats.ks_2samp(ry, rp).pvalue),
                        "what": "s / (time of the last exit), clogged runs with s >= 5, grains/s"}
    # a drained run's s is the bed above the ledge around the hole: it measures the stagnant zone
    dy = np.array([r["avalanche_size"] for r in yade_runs if r["end_reason"] == "drained"])
    dp = np.array([r["avalanche_size"] for r in py_runs if r["end_reason"] == "drained"])
    if len(dy) >= 5 and len(dp) >= 5:
        out["drained"] = {"yade": _mean_ci(dy, rng), "pyclog": _mean_ci(dp, rng), "ks_p": float(stats.ks_2samp(dy, dp).pvalue),
                          "what": "avalanche size of the drained runs (censored), grains"}
    return out


def _count(items):
    c = {}
    for i in items:
        c[i] = c.get(i, 0) + 1
    return c


def scene_of(toml_text: str, scenes) -> HopperScene | None:
    """The validated scene (of `scenes`) that a sample or a YADE file was made from, or None."""

    key = scene_key(toml_text)
    for sc in scenes:
        if scene_key(sc.pyclog_config().to_toml()) == key:
            return sc
    return None


def own_fill_statistics(own: dict, same: dict, py_runs: list, cfg) -> dict:
    """YADE's runs from its own fills (own) against pyclog's runs from pyclog's fills (py_runs) and against
    YADE's runs from pyclog's fills (same): the drained fraction (Fisher) and P(s) of the clogs (KS)."""
    from scipy import stats

    if scene_key(own["scene_toml"]) != scene_key(cfg.to_toml()) or own["parameters"].get("fill") != "yade":
        raise RuntimeError("the YADE runs from YADE's own fills were made from another scene or fill: regenerate them")

    def summary(runs):
        k = sum(r["end_reason"] == "drained" for r in runs)
        return {"runs": len(runs), "drained": k, "clogged": sum(r["clogged"] for r in runs),
                "drained_ci": clopper_pearson(k, len(runs))}

    def fisher(a, b):
        return fraction_fisher(a["drained"], a["runs"], b["drained"], b["runs"])

    s_own = [r["avalanche_size"] for r in own["runs"] if r["clogged"]]
    s_py = [r["avalanche_size"] for r in py_runs if r["clogged"]]
    out = {"yade_own": summary(own["runs"]), "yade_same": summary(same["runs"]), "pyclog": summary(py_runs),
           "seeds": [own["runs"][0]["seed"], own["runs"][-1]["seed"]], "yade_runtime_s": sum(r["wall_s"] for r in own["runs"])}
    out["drained_fisher_p"] = fisher(out["yade_own"], out["pyclog"])
    out["fill_effect_yade_p"] = fisher(out["yade_own"], out["yade_same"])
    out["ks_p"] = float(stats.ks_2samp(s_own, s_py).pvalue)
    out["mean_clogged"] = {"yade_own": float(np.mean(s_own)), "pyclog": float(np.mean(s_py))}
    return out


def check_hopper(ctx: Context, hopper_from=None, batch=50, progress=None, tail_threshold=None, compare_with=(),
                 scene: HopperScene = HOPPER_SMALL):
    """Check 4 (the small hopper) or 5 (the hopper with a tail). hopper_from: take pyclog's runs from this JSON
    instead of running them; compare_with: other pyclog samples of the same scene (JSON files as
    hopper_pyclog.json), compared for information."""
    yd = load_json(scene.yade_json)
    toml_rel = scene.scene_file
    cfg = scene.config()
    this_scene = scene_key(cfg.to_toml())
    if scene_key(yd["scene_toml"]) != this_scene:
        raise RuntimeError(f"data/yade/{scene.yade_json} was made from another scene than {toml_rel}: regenerate it")
    tail_threshold = scene.tail_threshold if tail_threshold is None else tail_threshold
    yruns = yd["runs"]
    seeds = [r["seed"] for r in yruns]
    # the fills are the same in both codes (pyclog.hopper.fill.random_fill): check the stored checksums
    from pyclog.hopper.fill import random_fill

    bad = 0
    for r in yruns[:: max(1, len(yruns) // 10)]:
        pos, diam, vel = random_fill(cfg, r["seed"])
        bad += int(rel_err([pos.sum(), vel.sum(), diam.sum()], r["fill_checksum"], 1e-300) > 1e-9)
    if hopper_from:
        py = json.loads(Path(hopper_from).read_text())
        if scene_key(py["scene_toml"]) != scene_key(scene.pyclog_config().to_toml()):
            raise RuntimeError(f"{hopper_from} was made from another scene than {toml_rel}")
        yade_seeds = set(seeds)
        missing = sorted(yade_seeds - {r["seed"] for r in py["runs"]})
        if missing:
            raise RuntimeError(f"{hopper_from} lacks {len(missing)} of YADE's seeds (first {missing[:5]}): "
                               "rerun without --hopper-from")
        py = dict(py, runs=[r for r in py["runs"] if r["seed"] in yade_seeds])
    else:
        py = run_pyclog_hopper(ctx, seeds, batch, progress, scene)
    ctx.hopper_runs[scene.name] = py
    n_grains = cfg["grains"]["count"]
    poll_s = yd["parameters"]["exit_time_resolution_s"]
    st = hopper_statistics(yruns, py["runs"], poll_s, n_grains, tail_threshold)
    st["scene"] = {"key": scene.key, "number": scene.number, "file": str(toml_rel), "title": scene.title}
    # other pyclog samples of the same scene (e.g. from an earlier engine build), given as arguments:
    # compared with YADE and with this run's sample, for information
    st["other_samples"] = []
    for extra in map(Path, compare_with):
        other = json.loads(extra.read_text())
        if scene_key(other["scene_toml"]) != scene_key(scene.pyclog_config().to_toml()):
            raise RuntimeError(f"{extra} was made from another scene than {toml_rel}")
        vs_y = hopper_statistics(yruns, other["runs"], poll_s)
        vs_p = hopper_statistics(other["runs"], py["runs"], poll_s)
        st["other_samples"].append({
            "file": extra.name, "commit": other["runs"][0].get("git_commit", "?"), "n": len(other["runs"]),
            "seeds": [min(r["seed"] for r in other["runs"]), max(r["seed"] for r in other["runs"])],
            "tail": int(sum(1 for r in other["runs"] if r["clogged"] and r["avalanche_size"] >= TAIL_S)),
            "clogged": int(sum(1 for r in other["runs"] if r["clogged"])),
            "clogged_mean": vs_y["clogged_mean"]["pyclog"], "vs_yade": {k: vs_y[k]["p"] for k in ("ks", "chi2", "welch_t")},
            "vs_this_run": {k: vs_p[k]["p"] for k in ("ks", "chi2", "welch_t")},
            "identical_runs": sum(1 for a, b in zip(other["runs"], py["runs"], strict=False)
                                  if a["seed"] == b["seed"] and a["avalanche_size"] == b["avalanche_size"]
                                  and a["steps"] == b["steps"])})
        st.setdefault("_pool", list(py["runs"])).extend(other["runs"])
    if "_pool" in st:
        pool = st.pop("_pool")
        ps = hopper_statistics(yruns, pool, poll_s)
        st["pooled"] = {"n": len(pool), "clogged_mean": ps["clogged_mean"]["pyclog"], "tail": ps["tail"]["pyclog"],
                        "clogged": ps["clogged_mean"]["pyclog"]["n"],
                        "vs_yade": {k: ps[k]["p"] for k in ("ks", "anderson_darling", "chi2", "mann_whitney", "welch_t",
                                                            "censored_fisher")}}
    if scene.yade_own_fill_json:
        st["own_fills"] = own_fill_statistics(load_json(scene.yade_own_fill_json), yd, py["runs"], cfg)
    st["fill_checksum_mismatches"] = bad
    st["yade_parameters"] = yd["parameters"]
    st["yade_runtime_s"] = sum(r["wall_s"] for r in yruns)
    g = scene.group
    ctx.add(g, "same initial fills in both codes (stored YADE checksums vs pyclog.hopper.fill.random_fill)", float(bad), 0.0,
            "every run starts from pyclog's fill for its seed; checked on every tenth seed", len(yruns[:: max(1, len(yruns) // 10)]),
            "count")
    alpha = 0.01
    for key, label in (("ks", "Kolmogorov-Smirnov"), ("anderson_darling", "Anderson-Darling (k-sample)"),
                       ("chi2", "chi-square on binned P(s)")):
        ctx.add(g, f"avalanche sizes of clogged runs, YADE vs pyclog: {label} p-value", st[key]["p"], alpha,
                f"same distribution at the 1% level (each test alone; {len(yruns)} YADE and {len(py['runs'])} pyclog runs)", 1,
                "p", at_least=True)
    ctx.add(g, "fraction of censored runs (drained / not clogged), Fisher exact p-value", st["censored_fisher"]["p"], alpha,
            "same censoring probability at the 1% level", 1, "p", at_least=True)
    for tf in st["tail_fractions"]:
        ctx.add(g, f"fraction of runs with s >= {tf['threshold']} (the tail), Fisher exact p-value",
                tf["fisher_p"], alpha, f"same tail fraction at the 1% level (YADE {tf['a']['k']}/{tf['a']['n']}, "
                f"pyclog {tf['b']['k']}/{tf['b']['n']}; censored runs with s >= {tf['threshold']} count as in it)", 1, "p",
                at_least=True)
    if st.get("own_fills"):
        of = st["own_fills"]
        ctx.add(g, "drained fraction, each code from its own fill (YADE makeCloud vs pyclog random_fill): Fisher exact p-value",
                of["drained_fisher_p"], alpha, f"the near-draining mode is as common in both codes at the 1% level (YADE "
                f"{of['yade_own']['drained']}/{of['yade_own']['runs']}, pyclog {of['pyclog']['drained']}/{of['pyclog']['runs']})",
                1, "p", at_least=True)
        ctx.add(g, "avalanche sizes of clogged runs, each code from its own fill: Kolmogorov-Smirnov p-value", of["ks_p"], alpha,
                f"same distribution at the 1% level ({of['yade_own']['clogged']} and {of['pyclog']['clogged']} clogged runs)",
                1, "p", at_least=True)
        ctx.add(g, "drained fraction, YADE from its own fill vs from pyclog's: Fisher exact p-value", of["fill_effect_yade_p"],
                None, "informational: how much the fill protocol moves YADE's drained fraction "
                f"({of['yade_own']['drained']}/{of['yade_own']['runs']} vs {of['yade_same']['drained']}/{of['yade_same']['runs']})",
                1, "p")
    if st.get("drained"):
        dr = st["drained"]
        ctx.add(g, "grains out of a drained bed (censored s of the drained runs), YADE vs pyclog: KS p-value",
                dr["ks_p"], None, f"informational: how much of the bed a drain leaves on the ledge around the hole "
                f"(YADE {dr['yade']['n']} drained runs, mean {dr['yade']['mean']:.1f}; pyclog {dr['pyclog']['n']}, "
                f"mean {dr['pyclog']['mean']:.1f}); the checks above compare how often a bed drains", 1, "p")
    return st
