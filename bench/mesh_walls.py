"""Mesh walls against the analytic walls they tessellate: the cost of a step, and the discharge rate.

    python bench/mesh_walls.py speed [--preset paper-cone-30] [--segments 48 96 192] [--steps 300]
                                     [--json docs/bench/mesh-walls-speed.json]
    python bench/mesh_walls.py discharge [--segments 24 48 96] [--seeds 4] [--json ...]
    python bench/mesh_walls.py clogs [--segments 24 48 96] [--seeds 160] [--json ...] [--plot ...]

speed: the preset's hopper (walls.segments = 0, then each --segments: the plate and the body as meshes)
holding a packed bed: grains.count grains on a cubic lattice of spacing d (jittered by 1e-4 d, so it
stays packed) filling the cylinder and the cone down to the plate, every grain within 0.5 d of a wall
touching it, at dt = 0.2 Rayleigh times. Each wall set is timed in turn, twice, in one sitting (wall time of the steps only, after
a 50-step warm-up), and the machine's CPU and load are printed with the figures.

discharge: the tiny test hopper (150 soft grains, 6 d wide, cone of 30 deg, outlet 4 d: it empties
without clogging) run through the whole protocol for --seeds seeds with each wall set: the discharge
rate (grains/s from the 10th to the 90th percentile of the exit times), mean and standard error.

clogs: the tiny test hopper with an outlet of 3 d (cone of 30 deg: it clogs after some tens of grains)
run to the first clog for --seeds seeds (in batches of 16) with each wall set: the avalanche sizes s,
and for each tessellation against the analytic walls the two-sample Kolmogorov-Smirnov and
Mann-Whitney tests of P(s), Fisher's exact test of the fraction of runs that clogged, and the mean s
with its 95 % confidence interval; --plot draws the complementary distributions of s.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

from pyclog.bench import machine  # noqa: E402
from pyclog.core.engine import Simulation  # noqa: E402
from pyclog.core.materials import rayleigh_time  # noqa: E402
from pyclog.core.scene import Scene  # noqa: E402
from pyclog.hopper import presets  # noqa: E402
from pyclog.hopper.geometry import cone_height, material_of, walls  # noqa: E402


def packed_hopper(cfg, n: int, seed: int = 0):
    """n grain centres on a lattice of spacing d inside the hopper of cfg, from the plate up."""
    d, h = cfg.d, cfg["hopper"]
    r0, r_out, hc = 0.5 * h["diameter"], 0.5 * h["outlet"], cone_height(cfg)
    side = int(math.ceil(r0 / d))
    xs = np.arange(-side, side + 1) * d
    out = []
    z = 0.5 * d
    while len(out) < n:
        # the radius available at this height (cone below hc, cylinder above), less a grain radius
        # a grain clears the cone when its horizontal gap is R / sin(theta) (and R to the cylinder)
        sin_t = math.sin(math.radians(h["angle"]))
        cone_gap = r_out + (r0 - r_out) * z / hc - 0.51 * d / sin_t if hc > 0 else r0
        r_max = min(r0 - 0.51 * d, cone_gap) if z < hc + d else r0 - 0.51 * d
        X, Y = np.meshgrid(xs, xs)
        keep = np.hypot(X, Y) <= r_max
        out += [(x, y, z) for x, y in zip(X[keep], Y[keep], strict=True)]
        z += d
    pos = np.array(out[:n])
    return pos + np.random.default_rng(seed).uniform(-1e-4, 1e-4, pos.shape) * d


def speed(args):
    cfg = presets.get(args.preset)
    pos = packed_hopper(cfg, cfg["grains"]["count"])
    dt = 0.2 * rayleigh_time(material_of(cfg), 0.5 * cfg.d)  # a packed bed: the scaling bench's step
    sets = [0, *args.segments]
    sims = {}
    for s in sets:
        c = cfg.with_changes({"walls.segments": s}) if s else cfg
        ws = walls(c)
        sc = Scene(positions=pos, radii=0.5 * cfg.d, materials=(material_of(cfg),), walls=ws, dt=dt,
                   precision=args.precision)
        sims[s] = Simulation(sc)
        sims[s].step(50)
    rows = {s: [] for s in sets}
    for _ in range(2):
        for s in sets:
            t0 = time.perf_counter()
            sims[s].step(args.steps)
            sims[s].finish()
            rows[s].append((time.perf_counter() - t0) / args.steps)
    info = machine()
    out = {"machine": info, "preset": args.preset, "grains": len(pos), "precision": args.precision, "rows": []}
    print(f"{args.preset}, {len(pos)} grains packed, {args.precision}; {info}")
    for s in sets:
        tris = sum(len(w.mesh.triangles) for w in sims[s].scene.walls if w.kind == "mesh")
        best = min(rows[s])
        out["rows"].append({"segments": s, "triangles": tris, "s_per_step": best, "runs": rows[s]})
        label = "analytic" if s == 0 else f"{s} segments ({tris} triangles)"
        print(f"  {label:32s} {best:.3e} s/step (runs {', '.join(f'{x:.3e}' for x in rows[s])}), "
              f"x{best / min(rows[0]):.2f} of analytic")
    return out


def discharge(args):
    from tiny_hopper import tiny

    from pyclog.hopper.protocol import run_batch

    out = {"machine": machine(), "rows": []}
    for s in [0, *args.segments]:
        rates = []
        for seed in range(1, args.seeds + 1):
            cfg = tiny(outlet="4 d", angle=30.0, discharge=1.0, **({"walls.segments": s} if s else {}))
            r = run_batch(cfg, [seed])[0]
            t = np.sort(np.asarray(r.exit_times_s, float))
            lo, hi = int(0.1 * len(t)), int(0.9 * len(t))
            rates.append((hi - lo) / (t[hi] - t[lo]))
        m, se = float(np.mean(rates)), float(np.std(rates, ddof=1) / math.sqrt(len(rates)))
        out["rows"].append({"segments": s, "rates": rates, "mean": m, "stderr": se})
        print(f"  {'analytic' if s == 0 else f'{s} segments':12s} {m:8.1f} +- {se:5.1f} grains/s "
              f"({', '.join(f'{x:.0f}' for x in rates)})", flush=True)
    return out


def clogs(args):
    from scipy import stats
    from tiny_hopper import tiny

    from pyclog.hopper.protocol import run_batch

    out = {"machine": machine(), "seeds": args.seeds, "rows": []}
    seeds = list(range(1, args.seeds + 1))
    sizes, clogged = {}, {}
    for s in [0, *args.segments]:
        cfg = tiny(outlet="3 d", angle=30.0, discharge=1.0, **({"walls.segments": s} if s else {}))
        t0 = time.perf_counter()
        results = [r for k in range(0, len(seeds), 16) for r in run_batch(cfg, seeds[k:k + 16])]
        sizes[s] = np.array([r.avalanche_size for r in results if r.clogged])
        clogged[s] = sum(r.clogged for r in results)
        a = sizes[s]
        half = 1.96 * a.std(ddof=1) / math.sqrt(len(a)) if len(a) > 1 else float("nan")
        row = {"segments": s, "clogged": clogged[s], "runs": len(results), "sizes": a.tolist(),
               "mean_s": float(a.mean()), "ci95": [float(a.mean() - half), float(a.mean() + half)],
               "wall_s": time.perf_counter() - t0}
        if s:
            ref = sizes[0]
            row["ks_p"] = float(stats.ks_2samp(a, ref).pvalue)
            row["mann_whitney_p"] = float(stats.mannwhitneyu(a, ref).pvalue)
            row["fisher_p"] = float(stats.fisher_exact([[clogged[s], len(results) - clogged[s]],
                                                        [clogged[0], len(results) - clogged[0]]]).pvalue)
        out["rows"].append(row)
        label = "analytic" if s == 0 else f"{s} segments"
        tests = "" if not s else (f"; against analytic: KS p = {row['ks_p']:.2f}, Mann-Whitney p = "
                                  f"{row['mann_whitney_p']:.2f}, clogged fraction Fisher p = {row['fisher_p']:.2f}")
        print(f"  {label:12s} {clogged[s]}/{len(results)} clogged, <s> = {a.mean():.1f} "
              f"[{row['ci95'][0]:.1f}, {row['ci95'][1]:.1f}] (95 %){tests} ({row['wall_s']:.0f} s)", flush=True)
    if args.plot:
        plot_clogs(out, args.plot)
    return out


def plot_clogs(out: dict, path: str):
    """The complementary distribution of s of the clogged runs, one curve per wall set of `clogs`."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    for row in out["rows"]:
        a = np.sort(row["sizes"])
        ccdf = 1.0 - np.arange(len(a)) / len(a)
        label = "analytic walls" if row["segments"] == 0 else f"{row['segments']} segments"
        ax.step(a, ccdf, where="post", label=f"{label} ({len(a)} clogs of {row['runs']} runs)")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("avalanche size s (grains)")
    ax.set_ylabel("P(S >= s)")
    ax.set_title(f"first clogs of the tiny hopper (outlet 3 d, cone 30 deg), {out['seeds']} seeds a wall set",
                 fontsize=9)
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    print(f"plot: {path}")


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("what", choices=("speed", "discharge", "clogs"))
    ap.add_argument("--preset", default="paper-cone-30")
    ap.add_argument("--segments", type=int, nargs="+", default=None)
    ap.add_argument("--steps", type=int, default=300)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--precision", default="float64")
    ap.add_argument("--json")
    ap.add_argument("--plot", help="clogs: the figure of P(S >= s) per wall set")
    ap.add_argument("--replot", metavar="JSON", help="clogs: draw --plot from the rows of an earlier --json, running nothing")
    args = ap.parse_args(argv)
    if args.replot:
        if args.what != "clogs" or not args.plot:
            ap.error("--replot goes with clogs and --plot")
        plot_clogs(json.loads(Path(args.replot).read_text()), args.plot)
        return
    if args.segments is None:
        args.segments = {"speed": [48, 96, 192], "discharge": [24, 48, 96], "clogs": [24, 48, 96]}[args.what]
    out = {"speed": speed, "discharge": discharge, "clogs": clogs}[args.what](args)
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
