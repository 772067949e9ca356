"""One model difference at a time on the hopper that can nearly drain, against YADE from the same fills.

    .venv/bin/python validation/tail_switches.py [--seeds 64] [--first 1] [--variants scene incremental ...]
                                                 [--json validation/report/tail_switches.json]
                                                 [--plot validation/report/tail_switches.png]

The scene is `validation/hopper_tail.toml` (check 5 of `pyclog validate`): 450 grains over an outlet of
3.25 d in a 6 d flat hopper, where about a quarter of the runs drain (the flow stops with the outlet
open, the bed above the ledge gone) instead of clogging. YADE's stored runs of it
(`data/yade/hopper_tail.json`) start from the same fills as pyclog's, seed by seed. Each variant switches
one of pyclog's model choices away from the scene file and runs --seeds seeds from --first on (default
1). `--replot A.json B.json ...` pools the runs of earlier passes over other seeds (passes over the
same seeds with other variants are joined first). Each variant is then
compared with YADE on the same seeds:
- the fraction of runs that drained (Fisher's exact test; and McNemar's exact test on the seeds' paired
  outcomes, since both codes start each seed from one fill);
- P(s) of the clogged runs (two-sample Kolmogorov-Smirnov and Mann-Whitney);
- the mean s of the clogged runs, with its 95 % interval.

The variants:
    scene         the scene file (clamped normal force, calibrated damping, total spring, elastic_cap sliding)
    incremental   numerics.tangential_spring = "incremental" (YADE's Mindlin update)
    rescaled      numerics.tangential_spring = "rescaled" (the stored force rescaled on unloading)
    yade_sliding  numerics.sliding = "yade" (YADE's Coulomb rule)
    yade_shear    incremental spring and YADE's sliding together (YADE's tangential law)
    attractive    numerics.normal_force = "attractive" (the damped normal force may pull)
    paper_damping numerics.damping_map = "paper" (the paper's beta(e); e is not exact)
    yade_facets   walls.layout = "yade", walls.segments = 32: pyclog's walls made of YADE's facets
and the fill, the way a YADE script makes one (pyclog.validation.cloud_fill), switched in parts:
    uniform_velocity  pyclog's placement, each velocity component uniform in [-fill_speed, fill_speed]
    cloud_placement   makeCloud's placement (a box cloud cut to the fill column), pyclog's velocities
    cloud_fill        both: YADE's recipe (`validation/yade/hopper.py --fill yade`) drawn by numpy
A fill variant starts each seed from another fill than YADE's stored run of that seed, so its paired
tests mean nothing; Fisher's test stands. --yade-own FILE (default data/yade/hopper_tail_yadefill.json
where it exists) adds YADE's runs from its own makeCloud fills: each variant's drained fraction is
compared with them too (Fisher), and the figure shows both YADE bands.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
VARIANTS = {
    "scene": {},
    "incremental": {"numerics.tangential_spring": "incremental"},
    "rescaled": {"numerics.tangential_spring": "rescaled"},
    "yade_sliding": {"numerics.sliding": "yade"},
    "yade_shear": {"numerics.tangential_spring": "incremental", "numerics.sliding": "yade"},
    "attractive": {"numerics.normal_force": "attractive"},
    "paper_damping": {"numerics.damping_map": "paper"},
    "yade_facets": {"walls.segments": 32, "walls.layout": "yade"},
}
FILLS = {  # variant: (placement, velocities) of pyclog.validation.cloud_fill.fill
    "uniform_velocity": ("pyclog", "components"),
    "cloud_placement": ("cloud", "pyclog"),
    "cloud_fill": ("cloud", "components"),
}
VARIANTS.update({name: {} for name in FILLS})
YADE_OWN = REPO / "data" / "yade" / "hopper_tail_yadefill.json"


def run_variant(base, name: str, seeds: list[int], batch: int) -> list[dict]:
    """The runs of one variant over seeds (in order), batch replicas at a time."""
    from pyclog.hopper.fill import scene_of_grains
    from pyclog.hopper.protocol import run_batch
    from pyclog.validation import cloud_fill

    cfg = base.with_changes(VARIANTS[name]) if VARIANTS[name] else base
    if FILLS.get(name, ("pyclog",))[0] == "cloud":  # the cloud's column is taller: so is the wall, as in YADE's
        cfg = cfg.with_changes({"hopper.height": cloud_fill.cloud_top(cfg)})
    runs = []
    for k in range(0, len(seeds), batch):
        part = seeds[k:k + batch]
        scene = scene_of_grains(cfg, [cloud_fill.fill(cfg, s, *FILLS[name]) for s in part]) if name in FILLS else None
        runs += [r.as_dict() for r in run_batch(cfg, part, scene=scene)]
    return runs


def against_yade_own(out: dict, path: Path) -> None:
    """Each row's drained fraction against YADE's runs from its own fills (Fisher), in place."""
    from pyclog.analysis.tails import fraction_fisher

    own = json.loads(path.read_text())["runs"]
    k, n = sum(r["end_reason"] == "drained" for r in own), len(own)
    out["yade_own_fill"] = {"file": str(path.relative_to(REPO)) if path.is_relative_to(REPO) else str(path),
                            "drained": k, "runs": n,
                            "clogged_sizes": [int(r["avalanche_size"]) for r in own if r["clogged"]]}
    for r in out["rows"]:
        r["drained_vs_yade_own_fisher_p"] = fraction_fisher(r["drained"], r["runs"], k, n)


def paired_p(a: np.ndarray, b: np.ndarray) -> float:
    """McNemar's exact p of paired booleans a, b (the same seeds run two ways)."""
    from pyclog.analysis.tails import mcnemar_exact

    return mcnemar_exact(int(np.sum(a & ~b)), int(np.sum(~a & b)))


def compare(yade_runs: list[dict], runs: list[dict]) -> dict:
    """One variant's runs against YADE's runs of the same seeds (both in seed order)."""
    from scipy import stats

    from pyclog.analysis.tails import fraction_fisher

    drained_y = np.array([r["end_reason"] == "drained" for r in yade_runs])
    drained_p = np.array([r["end_reason"] == "drained" for r in runs])
    sy = np.array([r["avalanche_size"] for r in yade_runs if r["clogged"]])
    sp = np.array([r["avalanche_size"] for r in runs if r["clogged"]])
    n = len(runs)
    half = 1.96 * sp.std(ddof=1) / math.sqrt(len(sp)) if len(sp) > 1 else float("nan")
    return {
        "runs": n, "drained": int(drained_p.sum()), "drained_yade": int(drained_y.sum()),
        "drained_fisher_p": fraction_fisher(int(drained_p.sum()), n, int(drained_y.sum()), n),
        "drained_mcnemar_p": paired_p(drained_p, drained_y),
        "same_outcome": int(np.sum(drained_p == drained_y)),
        "clogged_mean_s": float(sp.mean()) if len(sp) else float("nan"), "clogged_ci95": [float(sp.mean() - half),
                                                                                        float(sp.mean() + half)],
        "clogged_mean_s_yade": float(sy.mean()) if len(sy) else float("nan"),
        "ks_p": float(stats.ks_2samp(sp, sy).pvalue) if len(sp) and len(sy) else float("nan"),
        "mann_whitney_p": float(stats.mannwhitneyu(sp, sy).pvalue) if len(sp) and len(sy) else float("nan"),
        "sizes": [int(r["avalanche_size"]) for r in runs], "end_reasons": [r["end_reason"] for r in runs],
    }


def split(p: dict, groups: list[tuple]) -> list[dict] | None:
    """A pass whose seeds are several groups' seeds end to end, cut into one pass per group (None if not)."""
    seeds, parts, at = tuple(p["seed_list"]), [], 0
    while at < len(seeds):
        g = next((g for g in groups if seeds[at:at + len(g)] == g), None)
        if g is None:
            return None
        rows = [{**r, "sizes": r["sizes"][at:at + len(g)], "end_reasons": r["end_reasons"][at:at + len(g)],
                 "wall_s": r["wall_s"] * len(g) / len(seeds)} for r in p["rows"]]
        parts.append({**p, "seed_list": list(g), "rows": rows})
        at += len(g)
    return parts


def merged(passes: list[dict]) -> list[dict]:
    """Passes over the same seeds (other variants) joined into one pass, in the order first seen; a pass
    over several of those passes' seeds end to end is cut to them first."""
    passes = [{**p, "seed_list": p.get("seed_list") or list(range(p["seeds"][0], p["seeds"][1] + 1))} for p in passes]
    groups = list(dict.fromkeys(tuple(p["seed_list"]) for p in passes))
    pieces = []
    for p in passes:
        cut = split(p, [g for g in groups if g != tuple(p["seed_list"])]) if len(groups) > 1 else None
        pieces += cut or [p]
    passes = pieces
    by_seeds: dict[tuple, dict] = {}
    for p in passes:
        seeds = tuple(p["seed_list"])
        if seeds not in by_seeds:
            by_seeds[seeds] = {**p, "seed_list": list(seeds), "machine": [p["machine"]], "rows": list(p["rows"])}
            continue
        into = by_seeds[seeds]
        known = {r["variant"] for r in into["rows"]}
        into["rows"] += [r for r in p["rows"] if r["variant"] not in known]
        into["machine"].append(p["machine"])
    out = list(by_seeds.values())
    names = [r["variant"] for r in out[0]["rows"]]
    for p in out[1:]:
        missing = set(names) ^ {r["variant"] for r in p["rows"]}
        if missing:
            raise SystemExit(f"--replot: seeds {p['seed_list'][0]}-{p['seed_list'][-1]} lack (or alone have) "
                             f"the variants {sorted(missing)}: pool passes that ran the same variants")
    return out


def pooled(passes: list[dict], yade_by_seed: dict) -> dict:
    """The rows of several passes (other seeds; passes over the same seeds with other variants are joined
    first) as one, compared again with YADE."""
    passes = merged(passes)
    out = {"scene": passes[0]["scene"], "machine": [p["machine"] for p in passes], "seed_list": [], "rows": []}
    for p in passes:
        out["seed_list"] += p["seed_list"]
    for name in [r["variant"] for r in passes[0]["rows"]]:
        rows = [next(r for r in p["rows"] if r["variant"] == name) for p in passes]
        runs = [{"avalanche_size": s, "clogged": e == "clogged", "end_reason": e}
                for r in rows for s, e in zip(r["sizes"], r["end_reasons"], strict=True)]
        out["rows"].append({"variant": name, "changes": rows[0]["changes"],
                            **compare([yade_by_seed[s] for s in out["seed_list"]], runs),
                            "wall_s": sum(r["wall_s"] for r in rows)})
    out["yade_clogged_sizes"] = [int(yade_by_seed[s]["avalanche_size"]) for s in out["seed_list"]
                                 if yade_by_seed[s]["clogged"]]
    return out


def against_scene(out: dict) -> None:
    """Each variant's drained runs against the scene variant's on the same seeds (paired McNemar), in place."""
    rows = {r["variant"]: r for r in out["rows"]}
    if "scene" not in rows:
        return
    base = np.array([e == "drained" for e in rows["scene"]["end_reasons"]])
    for r in out["rows"]:
        mine = np.array([e == "drained" for e in r["end_reasons"]])
        r["drained_vs_scene_mcnemar_p"] = paired_p(mine, base)


def plot(out: dict, path: str):
    import matplotlib

    from pyclog.analysis.tails import clopper_pearson

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = out["rows"]
    fig, ax = plt.subplots(1, 2, figsize=(10.5, 5.0))
    names = [r["variant"] for r in rows]
    frac = [r["drained"] / r["runs"] for r in rows]
    lo, hi = zip(*(clopper_pearson(r["drained"], r["runs"]) for r in rows), strict=True)
    y = np.arange(len(rows))
    ax[0].errorbar(frac, y, xerr=[np.subtract(frac, lo), np.subtract(hi, frac)], fmt="o", capsize=3, label="pyclog (95 %)")
    yd = rows[0]["drained_yade"] / rows[0]["runs"]
    ylo, yhi = clopper_pearson(rows[0]["drained_yade"], rows[0]["runs"])
    ax[0].axvspan(ylo, yhi, color="0.85", label="YADE, same seeds (95 %)")
    ax[0].axvline(yd, color="k", lw=1)
    own = out.get("yade_own_fill")
    if own:
        olo, ohi = clopper_pearson(own["drained"], own["runs"])
        ax[0].axvspan(olo, ohi, color="tab:orange", alpha=0.25, label=f"YADE, its own fills, {own['runs']} seeds (95 %)")
        ax[0].axvline(own["drained"] / own["runs"], color="tab:orange", lw=1)
    ax[0].set_yticks(y, names)
    ax[0].invert_yaxis()
    ax[0].set_xlabel("fraction of runs that drained")
    ax[0].legend(fontsize=7, loc="upper center", bbox_to_anchor=(0.5, -0.16), ncol=2)
    ax[0].set_title(f"drained runs, {rows[0]['runs']} seeds", fontsize=9)
    for r in rows:
        s = np.sort([x for x, e in zip(r["sizes"], r["end_reasons"], strict=True) if e == "clogged"])
        ax[1].step(s, 1.0 - np.arange(len(s)) / len(s), where="post", label=r["variant"])
    s = np.sort(out["yade_clogged_sizes"])
    ax[1].step(s, 1.0 - np.arange(len(s)) / len(s), where="post", color="k", lw=2, label="YADE")
    if own:
        s = np.sort(own["clogged_sizes"])
        ax[1].step(s, 1.0 - np.arange(len(s)) / len(s), where="post", color="tab:orange", lw=2, ls="--",
                   label="YADE, its own fills")
    ax[1].set_xscale("log")
    ax[1].xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax[1].set_xlabel("avalanche size s of the clogged runs (grains)")
    ax[1].set_ylabel("P(S >= s)")
    ax[1].legend(fontsize=7)
    ax[1].grid(True, which="both", alpha=0.3)
    ax[1].set_title("first clogs", fontsize=9)
    fig.suptitle("hopper_tail.toml: one model or fill choice switched at a time, against YADE", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--seeds", type=int, default=64, help="how many seeds of YADE's stored runs (1-300)")
    ap.add_argument("--first", type=int, default=1, help="the first seed")
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--batch", type=int, default=16, help="replicas in one pyclog batch")
    ap.add_argument("--yade-own", type=Path, default=YADE_OWN if YADE_OWN.exists() else None, metavar="JSON",
                    help="YADE's runs from its own fills (validation/yade/hopper.py --fill yade)")
    ap.add_argument("--json")
    ap.add_argument("--plot")
    ap.add_argument("--replot", metavar="JSON", nargs="+",
                    help="redo the comparisons and --plot from earlier --json files (pooled by variant), running nothing")
    a = ap.parse_args(argv)
    yade = json.loads((REPO / "data" / "yade" / "hopper_tail.json").read_text())
    by_seed = {r["seed"]: r for r in yade["runs"]}
    if a.replot:
        out = pooled([json.loads(Path(f).read_text()) for f in a.replot], by_seed)
        against_scene(out)
        if a.yade_own:
            against_yade_own(out, a.yade_own)
        for r in out["rows"]:
            print(f"  {r['variant']:14s} drained {r['drained']:3d}/{r['runs']} (YADE {r['drained_yade']}; Fisher p = "
                  f"{r['drained_fisher_p']:.2f}, McNemar p = {r['drained_mcnemar_p']:.2f}; against the scene variant "
                  f"McNemar p = {r.get('drained_vs_scene_mcnemar_p', float('nan')):.2f}; against YADE's own fills Fisher p = "
                  f"{r.get('drained_vs_yade_own_fisher_p', float('nan')):.2f})")
        if a.json:
            Path(a.json).write_text(json.dumps(out, indent=1))
        if a.plot:
            plot(out, a.plot)
        return 0
    from pyclog.bench import machine
    from pyclog.validation.common import HOPPER_TAIL

    seeds = list(range(a.first, a.first + a.seeds))
    missing = [s for s in seeds if s not in by_seed]
    if missing:
        ap.error(f"--seeds: YADE's stored runs hold seeds {min(by_seed)}-{max(by_seed)}; {len(missing)} asked for are not there")
    yade_runs = [by_seed[s] for s in seeds]
    base = HOPPER_TAIL.pyclog_config()  # the scene of check 5, as `pyclog validate` runs it
    out = {"machine": machine(), "scene": "validation/hopper_tail.toml", "seed_list": seeds,
           "yade_clogged_sizes": [int(r["avalanche_size"]) for r in yade_runs if r["clogged"]], "rows": []}
    print(f"hopper_tail.toml, seeds {seeds[0]}-{seeds[-1]}: YADE {sum(r['end_reason'] == 'drained' for r in yade_runs)} drained; "
          f"{out['machine']}", flush=True)
    for name in a.variants:
        t0 = time.perf_counter()
        runs = run_variant(base, name, seeds, a.batch)
        row = {"variant": name, "changes": VARIANTS[name], **compare(yade_runs, runs), "wall_s": time.perf_counter() - t0}
        out["rows"].append(row)
        print(f"  {name:14s} drained {row['drained']:3d}/{row['runs']} (YADE {row['drained_yade']}; Fisher p = "
              f"{row['drained_fisher_p']:.2f}, McNemar p = {row['drained_mcnemar_p']:.2f}, same outcome in "
              f"{row['same_outcome']}); clogged <s> = {row['clogged_mean_s']:.1f} [{row['clogged_ci95'][0]:.1f}, "
              f"{row['clogged_ci95'][1]:.1f}] (YADE {row['clogged_mean_s_yade']:.1f}; KS p = {row['ks_p']:.2f}, "
              f"Mann-Whitney p = {row['mann_whitney_p']:.2f}) ({row['wall_s']:.0f} s)", flush=True)
        if a.json:
            Path(a.json).write_text(json.dumps(out, indent=1))
    against_scene(out)
    if a.yade_own:
        against_yade_own(out, a.yade_own)
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    if a.plot:
        plot(out, a.plot)
        print(f"plot: {a.plot}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
