"""The command line of `pyclog validate` (also `python -m pyclog.validate`): which checks run, in what
order, and the exit status (0 all pass, 1 a check fails, 2 a reference or scene is missing)."""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

from pyclog.validation.chung_ooi import check_chung_ooi
from pyclog.validation.common import DEFAULT_REPORT, Context
from pyclog.validation.forces import check_contact_forces
from pyclog.validation.hopper import TAIL_THRESHOLD, check_hopper
from pyclog.validation.report import _fmt, hopper_discussion, write_report
from pyclog.validation.restitution import check_restitution
from pyclog.validation.yade import regenerate

DESCRIPTION = "`pyclog validate`: pyclog against stored YADE 2023.02a references."


def main(argv=None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    ap = argparse.ArgumentParser(prog="pyclog validate", description=DESCRIPTION)
    ap.add_argument("--quick", action="store_true", help="contact-force and restitution checks only (well under a minute)")
    ap.add_argument("--report", type=Path, default=DEFAULT_REPORT, help="report folder (default ./pyclog-validation)")
    ap.add_argument("--regenerate", action="store_true",
                    help="first rerun the YADE scripts and refresh data/yade/ (needs yade on PATH; the hopper alone, "
                         "500 seeds, takes 1-2 h on one core)")
    ap.add_argument("--device", default=None, help="OpenCL device (index or name); default $PYCLOG_DEVICE, else the default")
    ap.add_argument("--no-float32", action="store_true", help="skip the float32 checks")
    ap.add_argument("--hopper-from", type=Path, default=None,
                    help="take pyclog's hopper runs from this JSON (a report's hopper_pyclog.json) instead of running them")
    ap.add_argument("--hopper-batch", type=int, default=50, help="replicas per pyclog hopper batch (default 50)")
    ap.add_argument("--hopper-compare", type=Path, nargs="+", action="extend", default=[], metavar="JSON",
                    help="other pyclog samples of the hopper scene (a report's hopper_pyclog.json, e.g. from an earlier "
                         "build, as in validation/hopper_samples/) to compare with YADE and with this run, for information")
    ap.add_argument("--tail-threshold", type=int, default=TAIL_THRESHOLD,
                    help=f"avalanche size (grains) of the tail compared beside s >= N/3 (default {TAIL_THRESHOLD})")
    args = ap.parse_args(argv)
    if args.tail_threshold < 1:
        ap.error(f"--tail-threshold {args.tail_threshold}: must be a size of at least 1 grain")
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
            steps += [("chung_ooi", check_chung_ooi),
                      ("hopper", lambda c: check_hopper(c, args.hopper_from, args.hopper_batch,
                                                        progress=lambda m: print(m, file=sys.stderr, flush=True),
                                                        tail_threshold=args.tail_threshold,
                                                        compare_with=args.hopper_compare))]
        for name, fn in steps:
            t0 = time.perf_counter()
            print(f"pyclog validate: {name} ...", file=sys.stderr, flush=True)
            res[name] = fn(ctx)
            ctx.timings[name] = time.perf_counter() - t0
        if "hopper" in res:
            res["hopper_discussion"] = hopper_discussion(res["hopper"])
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


if __name__ == "__main__":
    raise SystemExit(main())
