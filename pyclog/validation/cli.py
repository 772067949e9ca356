"""The command line of `pyclog validate` (also `python -m pyclog.validate`): which checks run, in what
order, and the exit status (0 all pass, 1 a check fails, 2 a reference or scene is missing)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pyclog.errors import in_range
from pyclog.validation.chung_ooi import check_chung_ooi
from pyclog.validation.common import DEFAULT_REPORT, HOPPER_SCENES, Context
from pyclog.validation.common import fmt as _fmt
from pyclog.validation.forces import check_contact_forces
from pyclog.validation.hopper import TAIL_THRESHOLD, check_hopper, scene_of
from pyclog.validation.oblique_elastic import check_oblique_elastic
from pyclog.validation.report import hopper_discussion, write_report
from pyclog.validation.restitution import check_restitution
from pyclog.validation.yade import regenerate

DESCRIPTION = "`pyclog validate`: pyclog against stored YADE 2023.02a references."


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="pyclog validate", description=DESCRIPTION)
    ap.add_argument("--quick", action="store_true", help="contact-force and restitution checks only (well under a minute)")
    ap.add_argument("--report", type=Path, default=DEFAULT_REPORT, help="report folder (default ./pyclog-validation)")
    ap.add_argument("--regenerate", action="store_true",
                    help="first rerun the YADE scripts and refresh data/yade/ (needs yade and python3-tomli-w on PATH; "
                         "the hoppers, 500 seeds and twice 300, take 3-5 h on one core)")
    ap.add_argument("--device", default=None, help="OpenCL device (index or name); default $PYCLOG_DEVICE, else the default")
    ap.add_argument("--no-float32", action="store_true", help="skip the float32 checks")
    keys = [sc.key for sc in HOPPER_SCENES]
    ap.add_argument("--hopper-scenes", default="small,tail", metavar="LIST",
                    help=f"the hopper comparisons of a full run, comma-separated, of {', '.join(keys)} (default: small,tail); "
                         "small: validation/hopper_small.toml, 500 seeds; tail: validation/hopper_tail.toml, 300 seeds, also "
                         "against YADE from its own fills; "
                         "facets: the small hopper with pyclog's walls made of YADE's own facets (walls.layout = 'yade'), "
                         "500 seeds on mesh walls, tens of minutes on a 2-core CPU")
    ap.add_argument("--hopper-from", type=Path, nargs="+", action="extend", default=[], metavar="JSON",
                    help="take pyclog's hopper runs from these JSON files (a report's hopper_pyclog.json, "
                         "hopper_tail_pyclog.json) instead of running them; each is matched to its scene")
    ap.add_argument("--hopper-batch", type=in_range(int, 1, 4096), default=50, help="replicas per pyclog hopper batch (default 50)")
    ap.add_argument("--hopper-compare", type=Path, nargs="+", action="extend", default=[], metavar="JSON",
                    help="other pyclog samples of a hopper scene (a report's hopper_pyclog.json, e.g. from an earlier "
                         "build, as in validation/hopper_samples/) to compare with YADE and with this run, for information")
    ap.add_argument("--tail-threshold", type=in_range(int, 1, 10**8), default=None,
                    help=f"avalanche size (grains) of the tail compared beside s >= N/3 (default {TAIL_THRESHOLD})")
    args = ap.parse_args(argv)
    if args.tail_threshold is not None and args.tail_threshold < 1:
        ap.error(f"--tail-threshold {args.tail_threshold}: must be a size of at least 1 grain")
    chosen = [k.strip() for k in args.hopper_scenes.split(",") if k.strip()]
    unknown = [k for k in chosen if k not in keys]
    if unknown:
        ap.error(f"--hopper-scenes {args.hopper_scenes}: unknown {', '.join(unknown)} (allowed: {', '.join(keys)})")
    scenes = [sc for sc in HOPPER_SCENES if sc.key in chosen]
    try:
        samples = _samples_by_scene(args.hopper_from, "--hopper-from", scenes)
        compare = _samples_by_scene(args.hopper_compare, "--hopper-compare", scenes)
    except (OSError, ValueError, KeyError) as exc:
        print(f"pyclog validate: {exc}", file=sys.stderr)
        return 2
    for sc in scenes:
        if len(samples.get(sc.name, [])) > 1:
            ap.error(f"--hopper-from: {len(samples[sc.name])} samples of {sc.toml.name}; give one per scene")
    from pyclog.core.device import select_device

    t_all = time.perf_counter()
    try:
        if args.regenerate:
            regenerate(args.quick)
        ctx = Context(device=select_device(args.device), quick=args.quick, report=args.report, float32=not args.no_float32)
        if ctx.float32 and not ctx.device.double_fp_config:
            ctx.float32 = False
        res = {}
        steps = [("forces", check_contact_forces), ("restitution", check_restitution)]
        if not args.quick:
            steps += [("chung_ooi", check_chung_ooi), ("oblique_elastic", check_oblique_elastic)]
            for sc in scenes:
                steps.append((sc.name, lambda c, sc=sc: check_hopper(
                    c, (samples.get(sc.name) or [None])[0], args.hopper_batch,
                    progress=lambda m: print(m, file=sys.stderr, flush=True), tail_threshold=args.tail_threshold,
                    compare_with=compare.get(sc.name, []), scene=sc)))
        for name, fn in steps:
            t0 = time.perf_counter()
            print(f"pyclog validate: {name} ...", file=sys.stderr, flush=True)
            res[name] = fn(ctx)
            ctx.timings[name] = time.perf_counter() - t0
        for sc in scenes:
            if sc.name in res:
                res[f"{sc.name}_discussion"] = hopper_discussion(
                    res[sc.name], same_facets=("walls.layout", "yade") in sc.pyclog_changes)
        report = write_report(ctx, res, argv, time.perf_counter() - t_all)
    except (FileNotFoundError, RuntimeError) as exc:
        print(f"pyclog validate: {exc}", file=sys.stderr)
        return 2
    for c in ctx.checks:
        print(f"{c.status:8s} {c.group:14s} {c.name}: {_fmt(c.value)} (tol {_fmt(c.tol)})")
    failed = [c for c in ctx.checks if not c.passed]
    print(f"{len(ctx.checks) - len(failed)}/{len(ctx.checks)} checks pass; report: {report} "
          f"({time.perf_counter() - t_all:.0f} s)")
    return 1 if failed else 0


def _samples_by_scene(paths, option, scenes) -> dict:
    """pyclog samples (JSON files) grouped by the validated scene each was made from (HopperScene.name)."""
    import json

    out = {}
    for path in paths:
        sc = scene_of(json.loads(Path(path).read_text())["scene_toml"], scenes)
        if sc is None:
            raise ValueError(f"{option} {path}: made from none of the chosen hopper scenes "
                             f"({', '.join(str(s.toml.name) for s in scenes)})")
        out.setdefault(sc.name, []).append(path)
    return out


if __name__ == "__main__":
    raise SystemExit(main())
