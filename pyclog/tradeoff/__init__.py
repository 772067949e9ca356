"""`pyclog tradeoff`: speed against accuracy.

Sweeps precision (float64, mixed, float32), the time step (a fraction of the Rayleigh time) and the
stiffness (E = 70 GPa .. 70 MPa, the step scaled to match), measures the cost of each setting and its
error against the exact model solution or the most accurate setting, and writes tables (Markdown,
CSV) and error-against-cost plots with the Pareto front:

    python -m pyclog.tradeoff [--scene default|paper] [--quick] [--out DIR]

Modules: hertz (reference solutions), measures (impacts, elastic packing, static column, sliding),
hopper_measures (settled packing, Beverloo, P(s)), specialization (feature builds, build caches),
sweep (the plan and the run), report (tables and plots), damping (e against steps per contact for every
damping map: OUT/damping.*).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="pyclog tradeoff", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scene", choices=("default", "paper"), default="default",
                    help="the scene whose cost (grains, run length) and hopper coordinates are used (default: default)")
    ap.add_argument("--quick", action="store_true", help="a reduced grid and few runs (a couple of minutes)")
    ap.add_argument("--out", default="pyclog-tradeoff", help="output folder (default: pyclog-tradeoff)")
    ap.add_argument("--device", default=None, help="OpenCL device (index or name; default $PYCLOG_DEVICE or the first)")
    ap.add_argument("--sections", default="cost,grid,hopper,specialization,damping",
                    help="comma-separated subset of cost,grid,hopper,specialization,damping (damping: e against steps "
                    "per contact for every damping map, its own files damping.*)")
    ap.add_argument("--report-only", action="store_true", help="rewrite the tables and plots from OUT/results.json")
    ap.add_argument("--reference", default=None, help="campaign store with the reference P(s) runs "
                    "(default: the small-fig5 store shipped with pyclog)")
    args = ap.parse_args(argv)
    from pyclog.tradeoff import damping, report, sweep

    out = Path(args.out)
    command = "pyclog tradeoff " + " ".join(argv if argv is not None else sys.argv[1:])
    if args.report_only:
        import json

        files = damping.report_only(out)
        if (out / "results.json").exists():
            results = json.loads((out / "results.json").read_text())
            sweep.compare_psd(results, args.reference or sweep.Plan().reference_store)
            sweep._save(out, results)
            files += report.write(results, out)
        print("\n".join(str(out / f) for f in files))
        return 0
    plan = sweep.plan_for(args.scene, args.quick)
    if args.reference:
        plan.reference_store = args.reference
    sections = tuple(s.strip() for s in args.sections.split(",") if s.strip())
    bad = [s for s in sections if s not in ("cost", "grid", "hopper", "specialization", "damping")]
    if bad:
        ap.error(f"unknown sections {bad}")
    files = []
    if "damping" in sections:  # its own files: a damping-only run leaves the sweep's results.json alone
        from pyclog.core.device import select_device

        files += damping.write(damping.run(out, device=select_device(args.device), command=command), out)
    rest = tuple(s for s in sections if s != "damping")
    if rest:
        results = sweep.run(plan, out, device=args.device, sections=rest)
        files += report.write(results, out)
    print("\n".join(str(out / f) for f in files))
    return 0


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
