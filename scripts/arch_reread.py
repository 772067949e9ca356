"""Re-derive the roles and load carriers of stored arch records under pyclog's current definitions
(pyclog.hopper.arch, pyclog.hopper.outlet_region) and list the runs whose stored ones differ.

    python scripts/arch_reread.py STORE.h5 [STORE.h5 ...]

Per store: the clogged runs, those stored with an arch record, the runs whose load carriers or roles
differ, and the mean number of load carriers (arch_load_grains) as stored and as re-derived, per
outlet diameter. The stores are only read. Exit status 0 whether or not runs differ.
"""

from __future__ import annotations

import argparse
from collections import defaultdict
from pathlib import Path

import numpy as np

from pyclog.hopper.arch import arch_roles
from pyclog.results.store import read_runs


def reread(path: Path) -> list[str]:
    """The report lines of one store (the runs that differ are printed as they are found)."""
    rows: dict[float, list[tuple[int, int, bool, int]]] = defaultdict(list)
    clogged = 0
    for rec in read_runs(path):
        if not rec.get("clogged"):
            continue
        clogged += 1
        arch = rec.get("arch")
        if arch is None:
            continue
        D, d = rec["scene.hopper.outlet"], rec["scene.grains.diameter"]
        role, load = arch_roles(arch, D, d)
        same_load = np.array_equal(load, arch["load_grains"])
        moved = int((role != arch["role"]).sum())
        rows[rec["outlet_d"]].append((len(arch["load_grains"]), len(load), same_load, moved))
        if moved or not same_load:
            change = "unchanged" if same_load else f"{len(arch['load_grains'])} -> {len(load)}"
            print(f"  {path.name}: seed {rec['seed']} D = {rec['outlet_d']:g} d: {moved} of {len(role)} region grains "
                  f"change role; load carriers {change}")
    n_arch = sum(len(v) for v in rows.values())
    out = [f"{path}: {clogged} clogged runs, {n_arch} with an arch record"]
    for D_d in sorted(rows):
        r = rows[D_d]
        stored, now = np.mean([a for a, _, _, _ in r]), np.mean([b for _, b, _, _ in r])
        out.append(f"  D = {D_d:g} d: {len(r)} arches; load carriers differ in {sum(not s for _, _, s, _ in r)}, "
                   f"roles in {sum(m > 0 for *_, m in r)} ({sum(m for *_, m in r)} grains); mean load carriers "
                   f"{stored:.3f} stored, {now:.3f} re-derived")
    return out


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("stores", type=Path, nargs="+")
    args = ap.parse_args(argv)
    for path in args.stores:
        print("\n".join(reread(path)))


if __name__ == "__main__":
    main()
