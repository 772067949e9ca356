"""Host time of the random hopper fill: the batched fill against the one-by-one fill it reproduces.

    python bench/fill_speed.py [--preset paper-flat-D3] [--seeds 5] [--spread 0.0]

Prints seconds per fill for both and checks that the fills are identical (fill version 1).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from pyclog.bench import machine
from pyclog.hopper import presets
from pyclog.hopper.fill import random_fill, random_fill_one_by_one


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="paper-flat-D3")
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--spread", type=float, default=0.0, help="grains.size_spread (0: equal grains)")
    a = ap.parse_args()
    cfg = presets.get(a.preset)
    if a.spread:
        cfg = cfg.with_changes({"grains.size_spread": a.spread, "numerics.allow_large_dt": True})
    times = {"one_by_one": [], "batched": []}
    for seed in range(1, a.seeds + 1):
        t0 = time.perf_counter()
        slow = random_fill_one_by_one(cfg, seed)
        t1 = time.perf_counter()
        fast = random_fill(cfg, seed)
        t2 = time.perf_counter()
        times["one_by_one"].append(t1 - t0)
        times["batched"].append(t2 - t1)
        assert all(np.array_equal(x, y) for x, y in zip(fast, slow, strict=True)), f"seed {seed}: fills differ"
    n = cfg["grains"]["count"]
    print(f"fill of {a.preset} (N = {n}, size_spread {a.spread}), {a.seeds} seeds, identical fills; "
          f"{machine()['cpu']}, load average {machine()['load_average'][0]:.2f}")
    for k, v in times.items():
        print(f"  {k:10s} median {np.median(v):.3f} s per fill ({min(v):.3f}-{max(v):.3f})")
    print(f"  speed-up {np.median(times['one_by_one']) / np.median(times['batched']):.1f}x")


if __name__ == "__main__":
    main()
