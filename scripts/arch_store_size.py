"""Bytes per run that the stored arch record costs: runs of one scene written to two stores, with and
without their arch arrays, and the difference per clogged run printed.

    python scripts/arch_store_size.py [--preset small] [--outlet "3 d"] [--seeds 8] [--batch 8]
"""

from __future__ import annotations

import argparse
import dataclasses
import tempfile
from pathlib import Path

import numpy as np

from pyclog.hopper import presets
from pyclog.hopper.arch import arch_sizes
from pyclog.hopper.protocol import run_batch
from pyclog.results.store import write_runs


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--outlet", default="3 d")
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--batch", type=int, default=8)
    args = ap.parse_args(argv)
    cfg = presets.get(args.preset).with_changes({"hopper.outlet": args.outlet})
    seeds = list(range(1, args.seeds + 1))
    results = []
    for k in range(0, len(seeds), args.batch):
        results += run_batch(cfg, seeds[k:k + args.batch])
    clogged = [r for r in results if r.arch is not None]
    def sizes_of(runs):
        with tempfile.TemporaryDirectory() as tmp:
            with_arch, without = Path(tmp) / "with.h5", Path(tmp) / "without.h5"
            write_runs(with_arch, cfg, runs)
            write_runs(without, cfg, [dataclasses.replace(r, arch=None) for r in runs])
            return with_arch.stat().st_size, without.stat().st_size

    a, b = sizes_of(results)
    a1, b1 = sizes_of(clogged[:1]) if clogged else (0, 0)
    sizes = np.array([arch_sizes(r.arch) for r in clogged]).reshape(-1, 3)
    raw = sum(sum(v.nbytes for v in r.arch.values()) for r in clogged)
    print(f"scene: preset {args.preset}, outlet {args.outlet}, {cfg['grains']['count']} grains; {len(results)} runs, "
          f"{len(clogged)} clogged")
    if clogged:
        print(f"arch per clogged run: {sizes[:, 0].mean():.1f} grains (min {sizes[:, 0].min()}, max {sizes[:, 0].max()}), "
              f"{sizes[:, 1].mean():.1f} contacts (min {sizes[:, 1].min()}, max {sizes[:, 1].max()}), "
              f"{sizes[:, 2].mean():.1f} load carriers; raw arrays {raw / len(clogged):.0f} B")
    print(f"store with arches {a} B, without {b} B: {(a - b) / max(len(clogged), 1):.0f} B per clogged run "
          f"for the arch, {b / len(results):.0f} B per run without it (the base file; both include a fixed "
          "overhead of the HDF5 layout and the scene text)")
    if len(clogged) > 1:  # the fixed cost of the arch datasets (one run's store) taken out
        more = (a - b) - (a1 - b1)
        print(f"marginal: {more / (len(clogged) - 1):.0f} B per further clogged run for its arch; the arch datasets "
              f"cost {a1 - b1 - more / (len(clogged) - 1):.0f} B once per store")


if __name__ == "__main__":
    main()
