"""The arches at the clogs: per configuration, the distribution of the number of grains that carry the
arch's load onto the outlet rim (definition in pyclog.hopper.arch), and, where the runs were stored with their
arch record (pyclog.results.store: /runs/arch), the arch's size: the grains of the outlet region, their
contacts, and the share of those contacts that slide."""

from __future__ import annotations

from collections import Counter

import numpy as np

from pyclog.analysis.records import Configuration, _as_dict, _normalize


def _arch_of(rec: dict) -> tuple[int | None, dict | None]:
    """(load carriers, arch sizes) of one clogged record: read off the stored arch when there is one,
    else the stored count arch_load_grains (runs stored before the arch arrays were)."""
    arch = rec.get("arch")
    if arch is not None:
        slides = np.asarray(arch["contact_slides"], bool)
        return len(arch["load_grains"]), {"grains": len(arch["grain_id"]), "contacts": len(slides),
                                          "sliding": int(slides.sum())}
    k = rec.get("arch_load_grains")
    return (None if k is None else int(k)), None


def arch_distributions(records) -> list[dict]:
    """[{config, label, n_clogged, n_with_arch, counts {k: runs}, mean, median, n_arrays, mean_grains,
    mean_contacts, sliding_fraction}] per configuration with a clogged run. Runs stored before the arch
    was recorded count in n_clogged only; n_arrays counts the runs stored with their arch arrays, over
    which mean_grains (outlet-region grains), mean_contacts and sliding_fraction (sliding contacts over
    all the arches' contacts) are taken (None without any)."""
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
        rows.setdefault(norm[0], []).append(_arch_of(rec))
    out = []
    for cfg in sorted(rows):
        ks = [k for k, _ in rows[cfg] if k is not None]
        sizes = [a for _, a in rows[cfg] if a is not None]
        counts = dict(sorted(Counter(ks).items()))
        n_contacts = sum(a["contacts"] for a in sizes)
        out.append({"config": cfg.as_dict(), "label": cfg.label(), "n_clogged": len(rows[cfg]), "n_with_arch": len(ks),
                    "counts": {str(k): v for k, v in counts.items()},
                    "mean": float(np.mean(ks)) if ks else None, "median": float(np.median(ks)) if ks else None,
                    "n_arrays": len(sizes),
                    "mean_grains": float(np.mean([a["grains"] for a in sizes])) if sizes else None,
                    "mean_contacts": float(np.mean([a["contacts"] for a in sizes])) if sizes else None,
                    "sliding_fraction": (sum(a["sliding"] for a in sizes) / n_contacts) if n_contacts else None})
    return out


def arch_section(rows: list[dict]) -> list[str]:
    """The report's markdown section."""
    if not rows:
        return []
    L = ["## Arches at the clog", "",
         "Grains carrying the arch's load onto the outlet rim: region grains (centre within one outlet diameter of "
         "the outlet centre) that touch a wall within one grain diameter of the rim and are joined to a grain over "
         "the hole by compressive contacts among grains within D/2 + d of the axis. Distribution over the clogged "
         "runs of each configuration. Where the runs were stored with their arch, the last columns give the mean "
         "number of outlet-region grains and of their contacts (grain-grain and grain-wall), and the share of those "
         "contacts that slide (|F_t| = mu |F_n|).", "",
         "| configuration | clogged | with an arch record | mean | median | runs with k load carriers "
         "| stored arches | region grains | contacts | sliding |",
         "|---|---|---|---|---|---|---|---|---|---|"]

    def num(v, fmt):
        return "-" if v is None else format(v, fmt)

    for r in rows:
        dist = ", ".join(f"{k}: {v}" for k, v in r["counts"].items()) or "-"
        sliding = "-" if r.get("sliding_fraction") is None else f"{100 * r['sliding_fraction']:.0f} %"
        L.append(f"| {r['label']} | {r['n_clogged']} | {r['n_with_arch']} | {num(r['mean'], '.2f')} | "
                 f"{num(r['median'], 'g')} | {dist} | {r.get('n_arrays', 0)} | {num(r.get('mean_grains'), '.1f')} | "
                 f"{num(r.get('mean_contacts'), '.1f')} | {sliding} |")
    return L + [""]
