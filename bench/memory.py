"""Device memory per grain, before (each grain kept its own copy of every pair's history) and now
(each contact once), and the largest batch that fits a GPU's memory.

    python bench/memory.py [--n 1000000] [--bed 5000] [--steps 2000] [--json docs/bench/memory.json]

The sizes per grain that the buffers scale with (the neighbour-list capacity, the contacts a list set
holds, cells per grain and their capacity) are taken from a measured bed: the paper's flat hopper
holding --bed grains on bench/peers' lattice (a packing), stepped --steps steps with the outlet open.
pyclog.core.memory.device_bytes then gives every buffer at N = --n for float64 and float32, in both
layouts, and largest_n the most grains that fit 16 GB and 80 GB (buffers only: the program and the
driver's own memory come on top).
"""

from __future__ import annotations

import argparse
import json
import sys
import warnings
from pathlib import Path

import numpy as np

from pyclog.bench import machine
from pyclog.core.memory import device_bytes, largest_n


def measured_sizes(n: int, steps: int, device=None) -> dict:
    sys.path.insert(0, str(Path(__file__).parent / "peers"))
    from liggghts_vs_pyclog import hopper_config, lattice_bed

    from pyclog.core.engine import Simulation
    from pyclog.hopper.fill import scene_of_grains
    from pyclog.hopper.geometry import PLATE

    cfg = hopper_config(n)
    pos = lattice_bed(cfg)
    zero = np.zeros_like(pos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        sim = Simulation(scene_of_grains(cfg, [(pos, np.full(len(pos), cfg.d), zero, zero)]), device=device)
    sim.set_wall(PLATE, False)
    sim.step(steps)
    count, _, _ = sim.neighbour_lists()
    return {"grains": sim.n, "walls": sim.n_walls, "cells": sim.n_cells / sim.n, "cell_cap": sim.cell_cap,
            "neighbours": max(nb["cap"] for nb in sim._nb), "contacts": max(nb["pair_cap"] for nb in sim._nb) / sim.n,
            "listed_pairs_per_grain": float(count.sum() / 2 / sim.n), "largest_list": int(count.max())}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--n", type=float, default=1e6)
    ap.add_argument("--bed", type=int, default=5000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    n = int(a.n)
    per = measured_sizes(a.bed, a.steps)
    where = machine()
    print(f"pyclog device memory per grain; sizes per grain from the paper flat hopper bed of {per['grains']} grains "
          f"after {a.steps} steps: list capacity {per['neighbours']} (largest list {per['largest_list']}), "
          f"{per['listed_pairs_per_grain']:.2f} listed pairs a grain, pair arrays {per['contacts']:.2f} contacts a "
          f"grain, {per['cells']:.3f} cells a grain of capacity {per['cell_cap']}, {per['walls']} walls")
    print(f"command: python bench/memory.py {' '.join(argv if argv is not None else sys.argv[1:])}; {where['date_utc']} UTC")
    rows = []
    for precision in ("float64", "float32"):
        for layout, name in (("full_lists", "before (history per list entry)"), ("pairs", "now (each contact once)")):
            b = device_bytes(n, precision, n_walls=per["walls"], n_cells=int(per["cells"] * n) + 1,
                             cell_cap=per["cell_cap"], nb_cap=per["neighbours"], pair_cap=int(per["contacts"] * n) + 1,
                             layout=layout)
            fits = {f"{int(gb)} GB": largest_n(gb * 1e9, per, precision, n_walls=per["walls"], layout=layout)
                    for gb in (16, 80)}
            row = {"precision": precision, "layout": layout, "bytes_per_grain": sum(b.values()) / n,
                   "buffers_per_grain": {k: v / n for k, v in b.items()}, "largest_n": fits}
            rows.append(row)
            print(f"\n{precision}, {name}: {row['bytes_per_grain']:.0f} bytes a grain at N = {n:.0e}; "
                  f"largest N: {fits['16 GB']:.3g} in 16 GB, {fits['80 GB']:.3g} in 80 GB")
            for k, v in b.items():
                print(f"    {k:<82} {v / n:8.1f}")
    if a.json:
        Path(a.json).write_text(json.dumps({"machine": where, "sizes_per_grain": per, "n": n, "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
