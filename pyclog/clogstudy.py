"""`pyclog clogstudy`: how the clog criterion and its parameters move P(s) and its tail, on one scene.

Every setting (criterion x clog_time x rest parameter) is decided on the *same* trajectories: a
criterion only ends a run, it never changes the motion, so each replica runs until every setting has
decided (protocol.run_batch(watch=...)) and each setting reads its own first stop. One set of runs
thus gives P(s) under every setting, and the comparisons between settings are paired (same seeds,
same fills, same motion).

For each setting: the fraction of runs with s >= T (T = N/3 and --tail-threshold) with exact
intervals, the drained fraction, the mean clogged s; against the reference setting (the scene's own
criterion): Fisher's exact test on the tail fractions, and the exact paired test (McNemar: binomial
test on the runs that are in the tail under one setting and not the other), KS and Anderson-Darling
on the clogged sizes. Writes clogstudy.json (every run's decision under every setting), clogstudy.md
and figures into --out; --resume continues a study from its clogstudy.json.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from pyclog.errors import ParameterError, PyclogError, in_range
from pyclog.hopper.clog_criteria import Criterion

CLOG_TIMES = (0.05, 0.1, 0.2)
REST_SPEEDS = (0.003, 0.01, 0.03)  # m/s: a decade around the default 0.01
CLOG_ENERGIES = (1e-4, 1e-3, 1e-2)  # x m g d: energy goes as speed^2, so this is a decade in the speed sqrt(2 e g d)
# (1.4 to 14 mm/s for d = 1 mm), the span of REST_SPEEDS


def settings(cfg, clog_times=CLOG_TIMES, rest_speeds=REST_SPEEDS, clog_energies=CLOG_ENERGIES,
             confirm_time: float | None = None) -> dict[str, Criterion]:
    """{name: Criterion} of every combination, named like "local ct=0.1 v=0.01" / "global ct=0.1 e=0.001"."""
    out = {}
    extra = {} if confirm_time is None else {"confirm_time": confirm_time}
    for ct in clog_times:
        for v in rest_speeds:
            out[f"local ct={ct:g} v={v:g}"] = Criterion.from_config(cfg, name="local", clog_time=ct, rest_speed=v, **extra)
        for e in clog_energies:
            out[f"global ct={ct:g} e={e:g}"] = Criterion.from_config(cfg, name="global", clog_time=ct, clog_energy=e, **extra)
    return out


def _decision_row(d, t_open):
    return {"s": d.avalanche_size, "reason": d.reason, "t_s": round(d.time_s - t_open, 5), "restarts": d.restarts}


def run_study(cfg, seeds, crits: dict[str, Criterion], batch: int, device=None, done: dict | None = None,
              log=None, save=None) -> dict:
    """Runs every seed not in done (seed -> {setting: row}); returns seed -> {setting: row}."""
    from pyclog.hopper.protocol import run_batch

    runs = dict(done or {})
    todo = [s for s in seeds if s not in runs]
    t0 = time.perf_counter()
    for k in range(0, len(todo), batch):
        chunk = todo[k:k + batch]
        for res in run_batch(cfg, chunk, device=device, watch=crits):
            row = {name: _decision_row(d, res.open_time_s) for name, d in res.watched.items()}
            row["scene"] = {"s": res.avalanche_size, "reason": res.end_reason, "t_s": round(res.end_time_s - res.open_time_s, 5),
                            "restarts": res.restarts}
            runs[res.seed] = row
        if save:
            save(runs)
        if log:
            log(f"clogstudy: {len(runs)}/{len(seeds)} runs, {time.perf_counter() - t0:.0f} s")
    return runs


def summarize(runs: dict, names, n_grains: int, user_threshold: int | None, reference: str = "scene") -> dict:
    """Per setting: tail fractions, drained fraction, mean clogged s and the tests against the reference."""
    from pyclog.analysis.distributions import proportion
    from pyclog.analysis.tails import clopper_pearson, compare_samples, default_thresholds, mcnemar_exact

    seeds = sorted(runs)
    thresholds = default_thresholds(n_grains, user_threshold)

    def arrays(name):
        s = np.array([runs[k][name]["s"] for k in seeds])
        c = np.array([runs[k][name]["reason"] == "clogged" for k in seeds])
        reasons = [runs[k][name]["reason"] for k in seeds]
        return s, c, reasons

    rs, rc, _ = arrays(reference)
    out = {"n_runs": len(seeds), "seeds": [seeds[0], seeds[-1]] if seeds else None, "thresholds": thresholds,
           "reference": reference, "settings": {}}
    for name in [reference, *[n for n in names if n != reference]]:
        s, c, reasons = arrays(name)
        cmp = compare_samples(s, c, rs, rc, thresholds)
        paired = []
        for t in thresholds:
            known = (c | (s >= t)) & (rc | (rs >= t))
            a_in, b_in = (s >= t) & known, (rs >= t) & known
            up, down = int((a_in & ~b_in).sum()), int((~a_in & b_in).sum())
            p = mcnemar_exact(up, down)
            paired.append({"threshold": t, "in_tail_only_here": up, "in_tail_only_in_reference": down, "mcnemar_p": p})
        drained = sum(r == "drained" for r in reasons)
        mean = float(s[c].mean()) if c.any() else None
        out["settings"][name] = {
            "tails": [{**x["a"], "ci": clopper_pearson(x["a"]["k"], x["a"]["n"]), "fisher_p_vs_reference": x["fisher_p"]}
                      for x in cmp["tails"]],
            "paired": paired, "ks_p_vs_reference": cmp["ks_p"], "ad_p_vs_reference": cmp["ad_p"],
            "clogged": proportion(int(c.sum()), len(seeds)), "drained": proportion(drained, len(seeds)),
            "mean_clogged_s": mean, "restarts": int(sum(runs[k][name]["restarts"] for k in seeds)),
            "end_reasons": {r: reasons.count(r) for r in sorted(set(reasons))}}
    return out


def _fmt_frac(x):
    if x["value"] is None:
        return "n/a"
    return f"{x['k']}/{x['n']} = {x['value']:.3f} [{x['ci'][0]:.3f}, {x['ci'][1]:.3f}]"


def render(summary: dict, meta: dict) -> str:
    """clogstudy.md: settings, the tail table and which choices move the tail."""
    from pyclog.analysis.tails import clopper_pearson

    th = summary["thresholds"]
    ci5 = clopper_pearson(round(0.05 * summary["n_runs"]), summary["n_runs"])
    L = ["# Clog criteria: sensitivity of P(s) and its tail", "",
         f"Scene: `{meta['scene']}` ({meta['n_grains']} grains, outlet D = {meta['outlet_d']:g} d, theta = "
         f"{meta['theta_deg']:g} deg); {summary['n_runs']} runs, seeds {summary['seeds'][0]} to {summary['seeds'][1]}, "
         f"every setting decided on the same trajectories. Command: `{meta['command']}`.", "",
         f"Wall time {meta['wall_s'] / 60:.1f} min on {meta['device']} ({meta['precision']}); load average (1, 5, 15 min) "
         f"at the start {meta['load']}" + (f", at the end {meta['load_end']}" if meta.get("load_end") else "")
         + " (the machine was shared with other jobs).", "",
         f"**Size of this study: {summary['n_runs']} runs.** At this size the exact 95% interval of a tail fraction "
         f"of 5% is [{100 * ci5[0]:.1f}%, {100 * ci5[1]:.1f}%]: smaller changes of the tail cannot be resolved.", "",
         "Reference: the scene's own criterion (`" + meta["reference_label"] + "`). Tail: the fraction of runs with "
         "s >= T over all runs (a censored run with s >= T is in the tail, one with s < T is left out; drained runs "
         "are censored under every criterion), exact (Clopper-Pearson) 95% intervals. Tests against the reference: "
         "Fisher's exact test on the two fractions (as for independent samples) and the exact paired test (McNemar: "
         "the runs in the tail under one setting only), which uses that both settings read the same runs.", ""]
    head = "| setting | clogged | drained | mean clogged s | " + " | ".join(
        f"s >= {t} | Fisher p | paired p (+/-)" for t in th) + " | KS p | AD p |"
    L += [head, "|" + "---|" * (6 + 3 * len(th))]
    for name, st in summary["settings"].items():
        cells = [name, f"{st['clogged']['value']:.3f}", f"{st['drained']['value']:.3f}",
                 "n/a" if st["mean_clogged_s"] is None else f"{st['mean_clogged_s']:.1f}"]
        for t, pr in zip(st["tails"], st["paired"], strict=True):
            cells += [_fmt_frac(t), _p(t["fisher_p_vs_reference"]),
                      f"{_p(pr['mcnemar_p'])} (+{pr['in_tail_only_here']}/-{pr['in_tail_only_in_reference']})"]
        cells += [_p(st["ks_p_vs_reference"]), _p(st["ad_p_vs_reference"])]
        L.append("| " + " | ".join(cells) + " |")
    L += ["", "## Which choices move the tail", ""] + verdicts(summary) + [""]
    L += ["## Figures", "", "- `clogstudy_tail.png`: the tail fraction s >= N/3 of every setting with its interval.",
          "- `clogstudy_survival.png`: survival P(S > s) on log axes, the scene's criterion and every rest parameter of "
          "both criteria at the middle clog_time.", ""]
    return "\n".join(L) + "\n"


def verdicts(summary: dict, alpha: float = 0.05) -> list[str]:
    """One line per setting whose tail differs from the reference's (paired exact test at alpha), else a line saying none."""
    out = []
    ref = summary["settings"][summary["reference"]]
    for name, st in summary["settings"].items():
        if name == summary["reference"]:
            continue
        for t, pr, rt in zip(st["tails"], st["paired"], ref["tails"], strict=True):
            if pr["mcnemar_p"] < alpha and t["value"] is not None and rt["value"] is not None:
                out.append(f"- `{name}`: s >= {t['threshold']} in {t['value']:.3f} of runs against {rt['value']:.3f} "
                           f"({100 * (t['value'] - rt['value']):+.1f} points; paired p = {pr['mcnemar_p']:.2g}; "
                           f"drained {st['drained']['value']:.3f} against {ref['drained']['value']:.3f}).")
    if not out:
        out.append(f"- No setting moves the tail fraction at the {alpha:g} level (paired exact test) at this size.")
    out.append("- Each line is one test; with many settings some lines at p near 0.05 are expected by chance.")
    return out


def _p(p):
    return "n/a" if p is None else f"{p:.2g}"


def draw(summary: dict, runs: dict, out: Path, reference_label: str) -> list[str]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from pyclog.analysis.tails import survival_figure

    files = []
    names = list(summary["settings"])
    fig, ax = plt.subplots(figsize=(8, 0.32 * len(names) + 1.5))
    for k, name in enumerate(names):
        t = summary["settings"][name]["tails"][0]
        if t["value"] is None:
            continue
        colour = "k" if name == summary["reference"] else ("C0" if name.startswith("local") else "C3")
        ax.errorbar(t["value"], k, xerr=[[t["value"] - t["ci"][0]], [t["ci"][1] - t["value"]]], fmt="o", color=colour,
                    capsize=3)
    ax.set_yticks(range(len(names)), [n if n != "scene" else f"scene ({reference_label})" for n in names], fontsize=7)
    ax.invert_yaxis()
    ax.set_xlabel(f"fraction of runs with s >= {summary['thresholds'][0]} (exact 95% interval)")
    ax.set_title(f"tail fraction by clog setting ({summary['n_runs']} runs, same trajectories)", fontsize=9)
    ax.grid(alpha=0.3)
    fig.tight_layout()
    files.append(str(out / "clogstudy_tail.png"))
    fig.savefig(files[-1], dpi=110)
    plt.close(fig)
    seeds = sorted(runs)
    cts = sorted({n.split()[1] for n in names if n != "scene"}, key=lambda x: float(x[3:]))
    middle = cts[len(cts) // 2]  # every rest parameter of both criteria at the middle clog_time
    pick = ["scene"] + [n for n in names if n != "scene" and n.split()[1] == middle]
    samples = {n: ([runs[k][n]["s"] for k in seeds], [runs[k][n]["reason"] == "clogged" for k in seeds]) for n in pick}
    files.append(survival_figure(samples, out / "clogstudy_survival.png", summary["thresholds"],
                                 f"survival by clog setting at clog_time {middle[3:]} s ({summary['n_runs']} runs; "
                                 "band: the scene's criterion)", bands=1))
    return files


def _floats(text, name):
    try:
        vals = tuple(float(x) for x in text.split(","))
    except ValueError:
        raise ParameterError(name, text, "a comma list of positive numbers, e.g. 0.05,0.1,0.2") from None
    if not vals or any(not (v > 0 and math.isfinite(v)) for v in vals):
        raise ParameterError(name, text, "a comma list of positive numbers, e.g. 0.05,0.1,0.2")
    return vals


def main(argv=None) -> int:
    from pyclog.hopper.config import parse_set

    ap = argparse.ArgumentParser(prog="pyclog clogstudy", description=__doc__.split("\n\n")[0])
    ap.add_argument("scene", nargs="?", help="scene file (TOML); default: the embedded default scene")
    ap.add_argument("--preset", help="a named scene (see `pyclog presets`)")
    ap.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="change a scene value")
    ap.add_argument("--runs", type=in_range(int, 1, 10**7), default=300,
                    help="seeds (default 300: several hundred resolve a tail near 5%%)")
    ap.add_argument("--seed", type=in_range(int, 0, 2**62), default=None, help="first seed (default: protocol.seed)")
    ap.add_argument("--batch", type=in_range(int, 1, 4096), default=50, help="replicas per device batch (default 50)")
    ap.add_argument("--clog-times", default=",".join(f"{x:g}" for x in CLOG_TIMES), help="s, comma list")
    ap.add_argument("--rest-speeds", default=",".join(f"{x:g}" for x in REST_SPEEDS), help="m/s ('local'), comma list")
    ap.add_argument("--clog-energies", default=",".join(f"{x:g}" for x in CLOG_ENERGIES), help="x m g d ('global'), comma list")
    ap.add_argument("--confirm-time", type=in_range(float, 0.0, 1e4, "s"), default=None,
                    help="s: confirm every setting's clogs (default: none)")
    ap.add_argument("--tail-threshold", type=in_range(int, 1, 10**8), default=None, help="a tail size T (grains) beside N/3")
    ap.add_argument("--out", default="clogstudy", help="output folder (clogstudy.json, clogstudy.md, figures)")
    ap.add_argument("--resume", action="store_true", help="keep the runs in OUT/clogstudy.json and run the missing seeds")
    ap.add_argument("--report-only", action="store_true",
                    help="no runs: rewrite the report and figures from OUT/clogstudy.json and OUT/clogstudy_summary.json")
    ap.add_argument("--device", help="OpenCL device index or name")
    ap.add_argument("--quiet", action="store_true")
    args = ap.parse_args(argv)
    from pyclog.hopper import config, presets

    if args.runs < 1:
        raise ParameterError("--runs", args.runs, "at least 1")
    if args.batch < 1:
        raise ParameterError("--batch", args.batch, "at least 1")
    if args.tail_threshold is not None and args.tail_threshold < 1:
        raise ParameterError("--tail-threshold", args.tail_threshold, "a size of at least 1 grain")
    if args.confirm_time is not None and not args.confirm_time >= 0:
        raise ParameterError("--confirm-time", args.confirm_time, "s, >= 0")
    if args.scene and args.preset:
        raise PyclogError("give a scene file or --preset, not both")
    cfg = presets.get(args.preset) if args.preset else (config.load(args.scene) if args.scene else config.default_scene())
    changes = parse_set(args.set)
    if changes:
        cfg = cfg.with_changes(changes)
    crits = settings(cfg, _floats(args.clog_times, "--clog-times"), _floats(args.rest_speeds, "--rest-speeds"),
                     _floats(args.clog_energies, "--clog-energies"), args.confirm_time)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    store = out / "clogstudy.json"
    done = {}
    if args.report_only:
        if not (store.exists() and (out / "clogstudy_summary.json").exists()):
            raise PyclogError(f"--report-only: no study in {out} (clogstudy.json and clogstudy_summary.json)")
        old = json.loads(store.read_text())
        runs = {int(k): v for k, v in old["runs"].items()}
        meta = json.loads((out / "clogstudy_summary.json").read_text())["meta"]
        return _write(out, runs, old["settings"], cfg, args.tail_threshold, meta)
    if args.resume and store.exists():
        old = json.loads(store.read_text())
        if old["scene_toml"] != cfg.to_toml().split("\n", 1)[1] or sorted(old["settings"]) != sorted(crits):
            raise PyclogError(f"{store} holds another scene or other settings: use another --out")
        done = {int(k): v for k, v in old["runs"].items()}
    seed0 = cfg["protocol"]["seed"] if args.seed is None else args.seed
    seeds = list(range(seed0, seed0 + args.runs))
    import os

    load = " ".join(f"{x:.2f}" for x in os.getloadavg())
    t0 = time.perf_counter()

    def save(runs):
        store.write_text(json.dumps({"scene_toml": cfg.to_toml().split("\n", 1)[1],
                                     "settings": {k: c.label() for k, c in crits.items()},
                                     "runs": {str(k): v for k, v in sorted(runs.items())}}, indent=0) + "\n")

    log = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    runs = run_study(cfg, seeds, crits, args.batch, args.device, done, log, save)
    save(runs)
    runs = {k: runs[k] for k in seeds if k in runs}
    from pyclog.core.device import device_label, select_device

    dev = select_device(args.device)
    load_end = " ".join(f"{x:.2f}" for x in os.getloadavg())
    meta = {"scene": args.scene or args.preset or "embedded default scene", "n_grains": cfg["grains"]["count"],
            "outlet_d": cfg["hopper"]["outlet"] / cfg.d, "theta_deg": cfg["hopper"]["angle"],
            "command": "pyclog clogstudy " + " ".join(argv if argv is not None else sys.argv[2:]),
            "wall_s": time.perf_counter() - t0, "device": device_label(dev), "precision": cfg["numerics"]["precision"],
            "load": load, "load_end": load_end, "reference_label": Criterion.from_config(cfg).label()}
    return _write(out, runs, crits, cfg, args.tail_threshold, meta)


def _write(out: Path, runs: dict, names, cfg, tail_threshold, meta) -> int:
    summary = summarize(runs, list(names), cfg["grains"]["count"], tail_threshold)
    (out / "clogstudy_summary.json").write_text(json.dumps({"meta": meta, **summary}, indent=1) + "\n")
    (out / "clogstudy.md").write_text(render(summary, meta))
    draw(summary, runs, out, meta["reference_label"])
    print(f"{summary['n_runs']} runs x {len(names) + 1} settings: {out / 'clogstudy.md'}")
    return 0
