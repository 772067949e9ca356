"""The arches at the clogs: per configuration, the distribution of the number of grains that carry the
arch's load onto the outlet rim (arch_load_grains of each clogged run; definition in pyclog.arch)."""

from __future__ import annotations

from collections import Counter

import numpy as np

from .records import Configuration, _as_dict, _normalize


def arch_distributions(records) -> list[dict]:
    """[{config, label, n_clogged, n_with_arch, counts {k: runs}, mean, median}] per configuration with a
    clogged run; runs stored before the arch was recorded (no arch_load_grains) count in n_clogged only."""
    rows: dict[Configuration, list] = {}
    seen = set()
    for record in records or []:
        rec = _as_dict(record)
        rid = rec.get("run_id")
        if rid is not None:
            if rid in seen:
                continue
            seen.add(rid)
        norm = _normalize(record)
        if isinstance(norm, str) or not norm[2]:
            continue
        k = rec.get("arch_load_grains")
        rows.setdefault(norm[0], []).append(None if k is None else int(k))
    out = []
    for cfg in sorted(rows):
        ks = [k for k in rows[cfg] if k is not None]
        counts = dict(sorted(Counter(ks).items()))
        out.append({"config": cfg.as_dict(), "label": cfg.label(), "n_clogged": len(rows[cfg]), "n_with_arch": len(ks),
                    "counts": {str(k): v for k, v in counts.items()},
                    "mean": float(np.mean(ks)) if ks else None, "median": float(np.median(ks)) if ks else None})
    return out


def arch_section(rows: list[dict]) -> list[str]:
    """The report's markdown section."""
    if not rows:
        return []
    L = ["## Arches at the clog", "",
         "Grains carrying the arch's load onto the outlet rim: region grains (centre within one outlet diameter of "
         "the outlet centre) that touch a wall within one grain diameter of the rim and are joined to a grain over "
         "the hole by compressive contacts among grains within D/2 + d of the axis. Distribution over the clogged "
         "runs of each configuration.", "",
         "| configuration | clogged | with an arch record | mean | median | runs with k load carriers |",
         "|---|---|---|---|---|---|"]
    for r in rows:
        dist = ", ".join(f"{k}: {v}" for k, v in r["counts"].items()) or "-"
        mean = "-" if r["mean"] is None else f"{r['mean']:.2f}"
        med = "-" if r["median"] is None else f"{r['median']:g}"
        L.append(f"| {r['label']} | {r['n_clogged']} | {r['n_with_arch']} | {mean} | {med} | {dist} |")
    return L + [""]
