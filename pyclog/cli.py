"""The `pyclog` command: devices, presets, schema, run, fill, campaign, analyze, validate, tradeoff, bench.

Here: the parser (every subcommand's options, so one option means the same in every command), the
small commands and the dispatch. The checks of the options are in pyclog.cli_checks, `run` and
`fill` in pyclog.cli_run, `campaign` in pyclog.cli_campaign; the work itself lives in the layers
below, which never parse arguments.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path

from pyclog import __version__
from pyclog.cli_campaign import cmd_campaign
from pyclog.cli_checks import (
    DEFAULT_CONFIRM_ABOVE,
)
from pyclog.cli_run import cmd_fill, cmd_run
from pyclog.errors import PyclogError, in_range
from pyclog.hopper.progress import DEFAULT_EVERY_S, MODES


def cmd_devices(args):
    from pyclog.core.device import list_devices

    devs = list_devices()
    if not devs:
        from pyclog.core.device import NO_DEVICE_HELP

        print(NO_DEVICE_HELP)
        return 1
    for d in devs:
        print(d.describe())
    return 0


def cmd_presets(args):
    from pyclog.hopper import presets

    print(f"{'name':<20} {'grains':>7} {'steps':>10} {'particle-steps':>15}  description")
    for name in presets.names():
        cfg = presets.get(name)
        c = presets.cost(cfg)
        print(f"{name:<20} {cfg['grains']['count']:>7} {c['steps']:>10.3g} {c['particle_steps']:>15.3g}  "
              f"{presets.describe(name)}")
    print("\nsteps and particle-steps are upper bounds (max_fill_time + max_discharge_time). The paper presets "
          "are GPU-sized;\n`pyclog run --preset NAME --estimate` measures this device on the scene and estimates "
          "a typical run.")
    return 0


def cmd_schema(args):
    from pyclog.hopper.config import schema_rows
    from pyclog.hopper.schema_doc import schema_markdown

    if args.json:
        print(json.dumps(schema_rows(), indent=1))
    elif args.markdown:
        print(schema_markdown())
    else:
        for r in schema_rows():
            rng = f", range {r['range']}" if r["range"] else ""  # ranges are in the unit
            unit = f" {r['unit']}" if r["unit"] and not r["default"].startswith('"') else ""
            print(f"{r['key']}  (default {r['default']}{unit}{rng})\n    {r['meaning']}")
    return 0


def cmd_bench(args):
    from pyclog.core.device import default_precision, select_device
    from pyclog.hopper.precision_note import noted_precision_warnings

    dev = select_device(args.device)
    precisions = {"both": ["float32", "float64"], "all": ["float32", "mixed", "float64"]}.get(
        args.precision, [args.precision])
    if default_precision(dev) != "float64":
        precisions = [p for p in precisions if p == "float32"]
        print("note: this device has no fp64; float64 and mixed skipped", file=sys.stderr)
    with noted_precision_warnings("the benchmark's own float32 beds"):
        return _bench_rows(args, dev, precisions)


def _bench_rows(args, dev, precisions):
    from pyclog.bench import bench

    if args.scaling:
        return _bench_scaling(args, dev, precisions)
    if args.replicas:
        from pyclog.bench import bench_replicas

        for scene in args.scene or ["default", "paper-flat-D3"]:
            for r in args.replicas:
                row = bench_replicas(scene, r, steps=min(args.steps, 200), device=dev)
                _print_row(row, args.json, f"{row['device']}  {row['precision']:<8} {scene:<14} R = {r:>4}  N = {row['n']:>8}  "
                           f"{row['particle_steps_per_s']:>11.4g} particle-steps/s  {row['s_per_step'] * 1e3:>8.2f} ms/step  "
                           f"{row['runs_per_hour']:>10.4g} runs/h (at {row['steps_per_run']:.3g} steps a run)")
        return 0
    for n in args.n or [1000, 5000, 20000]:
        for prec in precisions:
            row = bench(n, prec, steps=args.steps, device=dev)
            _print_row(row, args.json, f"{row['device']}  {prec:<8} N = {n:>7}  {row['particle_steps_per_s']:>12.4g} "
                       f"particle-steps/s  {row['s_per_step'] * 1e6:>9.1f} us/step  ({row['steps']} steps, "
                       f"{row['rebuilds']} rebuilds; build + warm-up {row['setup_and_warmup_s']:.1f} s{_by_workers(row)})")
    return 0


def _by_workers(row) -> str:
    """The timed steps by step-block worker count (CPU step blocks), for a bench line."""
    counts = row.get("step_workers") or {}
    return "".join(f"; {k} with {n} worker{'s' if n > 1 else ''}" for n, k in sorted(counts.items()))


def _bench_scaling(args, dev, precisions):
    """`pyclog bench --scaling`: cost per particle-step over resting boxes of N grains and R replicas."""

    from pyclog.bench import SCALING_N, SCALING_REPLICAS, machine, scaling_figure, scaling_rows, single_bed_span

    sizes = args.n or ([1000, 10_000] if args.quick else list(SCALING_N))
    replicas = args.replicas or ([1, 4] if args.quick else list(SCALING_REPLICAS))
    seconds = 1.0 if args.quick and args.seconds is None else (args.seconds or 5.0)
    bad = [f"--n {n}" for n in sizes if n < 8] + [f"--replicas {r}" for r in replicas if r < 1]
    if bad or seconds <= 0 or args.max_grains < 8:
        raise SystemExit(f"pyclog bench: bad {', '.join(bad) or '--seconds/--max-grains'} (n >= 8, replicas >= 1, "
                         "seconds > 0, max-grains >= 8)")
    where = machine()
    print(f"# {where['cpu']}, {where['cores']} cores, load average {where['load_average']}, {where['date_utc']} UTC",
          flush=True)

    def show(row):
        _print_row(row, args.json, f"{row['device']}  {row['precision']:<8} N = {row['n']:>8} x R = {row['replicas']:>4}  "
                   f"{row['s_per_particle_step']:>10.3g} s/particle-step  {row['particle_steps_per_s']:>10.4g} particle-steps/s  "
                   f"{row['s_per_step'] * 1e3:>9.3f} ms/step  ({row['pairs_per_grain']:.3g} pair and "
                   f"{row['walls_per_grain']:.3g} wall laws a grain; {row['steps']} steps, {row['rebuilds']} rebuilds; "
                   f"build + warm-up {row['setup_and_warmup_s']:.1f} s{_by_workers(row)}"
                   + (f"; the fastest of {args.rounds} chunks: "
                      f"{', '.join(f'{c:.3g}' for c in row['rounds_s_per_particle_step'])})" if args.rounds > 1 else ")"))

    rows = []
    for prec in precisions:
        got = scaling_rows(sizes, replicas, prec, device=dev, max_grains=args.max_grains, seconds=seconds,
                           steps=args.steps, on_row=show, rounds=args.rounds,
                           log=lambda line: print(line, file=sys.stderr, flush=True))
        span = single_bed_span(got)
        if span is not None and not args.json:
            print(f"# {prec}: the single beds' cost per particle-step spans {span:.2f}x (largest / smallest)", flush=True)
        rows += got
    if args.plot and rows:
        title = f"pyclog bench --scaling: {rows[0]['device']}\n{where['cpu']}, load {where['load_average'][0]}, {where['date_utc']} UTC"
        print(f"plot: {scaling_figure(rows, args.plot, title)}", file=sys.stderr)
    if args.save:
        Path(args.save).write_text(json.dumps({"machine": where, "rows": rows}, indent=1) + "\n")
        print(f"rows: {args.save}", file=sys.stderr)
    return 0


def _print_row(row: dict, as_json: bool, text: str):
    print(json.dumps(row) if as_json else text, flush=True)


def cmd_analyze(args):
    from pyclog.analysis import main as analyze_main

    return analyze_main(args.rest)


def cmd_tradeoff(args):
    from pyclog.tradeoff import main as tradeoff_main

    return tradeoff_main(args.rest)


def cmd_clogstudy(args):
    from pyclog.clogstudy import main as clogstudy_main

    return clogstudy_main(args.rest)


def cmd_validate(args):
    from pyclog.validate import main as validate_main

    return validate_main(args.rest)


def _add_work_options(p):
    p.add_argument("--progress", choices=MODES, default="auto",
                   help="auto (default): a bar on a terminal, else lines; bar; lines: a line every "
                        "--progress-every seconds (logs); none")
    p.add_argument("--progress-every", type=float, default=DEFAULT_EVERY_S, metavar="SECONDS",
                   help=f"seconds between progress lines in 'lines' mode (default {DEFAULT_EVERY_S:g})")
    p.add_argument("--yes", action="store_true", help="run even if the estimate is over --confirm-above")
    p.add_argument("--confirm-above", metavar="DURATION",
                   help=f"ask for --yes above this estimate, e.g. '20 min', '2 h' (default $PYCLOG_CONFIRM_ABOVE, "
                        f"else {DEFAULT_CONFIRM_ABOVE})")


def build_parser():
    p = argparse.ArgumentParser(prog="pyclog", description="OpenCL DEM for the first clog of a 3D hopper")
    p.add_argument("--version", action="version", version=f"pyclog {__version__}")
    sub = p.add_subparsers(dest="command")

    d = sub.add_parser("devices", help="list OpenCL platforms and devices (fp64 support shown)",
                       description="List the OpenCL platforms and devices pyclog can use, with their fp64 support "
                                   "and whether each builds pyclog's kernels; `--device N` picks one by index or name.")
    d.set_defaults(func=cmd_devices)

    pr = sub.add_parser("presets", help="list the named scenes and their cost",
                        description="List the named scenes (`pyclog run --preset NAME`) with their grains and the "
                                    "largest number of steps and particle-steps of a run.")
    pr.set_defaults(func=cmd_presets)

    r = sub.add_parser("run", help="run the hopper experiment (default: the embedded default scene)")
    r.add_argument("scene", nargs="?", help="scene file (TOML); default: the embedded default scene")
    r.add_argument("--preset", help="a named scene (see `pyclog presets`)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="change a scene value")
    r.add_argument("--seed", type=int, help="seed of the first run (default: protocol.seed)")
    r.add_argument("--runs", type=int, default=1, help="number of runs (seeds seed, seed+1, ...)")
    r.add_argument("--batch", type=int, default=1, help="runs per device batch (replicas in one set of buffers); on a "
                   "CPU of several cores a batch runs in lanes, one per core, side by side (PYCLOG_LANES=1: one engine)")
    r.add_argument("--out", default="pyclog-runs.h5", help="HDF5 results file (runs are added; '' for none)")
    r.add_argument("--replace", action="store_true", help="a seed already in --out for this scene: overwrite its run")
    r.add_argument("--keep-both", action="store_true",
                   help="a seed already in --out for this scene: keep both runs (the new one's run id gets .2, .3, ...)")
    r.add_argument("--json", action="store_true", help="one JSON object per run on stdout")
    r.add_argument("--quiet", action="store_true", help="no estimate, progress or file names on stderr")
    r.add_argument("--snapshots", metavar="DIR", help="VTK snapshots into DIR (every output.snapshot_every steps, "
                   "default 2000, at opening and at the end) and a PNG of the outlet region")
    r.add_argument("--picture", action="store_true", help="a PNG of the outlet region at the end of each run")
    r.add_argument("--estimate", action="store_true",
                   help="only measure this device's speed on the scene and print the estimated time (once)")
    _add_work_options(r)
    r.add_argument("--device", help="OpenCL device index or name (default: $PYCLOG_DEVICE, else GPU, else CPU)")
    r.add_argument("--from-bed", metavar="BED.h5",
                   help="start every run from a settled bed saved by `pyclog fill` (its scene, unless SCENE or --preset "
                        "is given); the runs are stored as runs from that bed, not as independent fills")
    r.add_argument("--bed-jitter", type=float, metavar="M_PER_S",
                   help="with --from-bed: each run's seed adds a random velocity of speed below this to every grain, "
                        "so that discharges from one bed differ (default 1e-3 sqrt(g d); 0: every run the same)")
    r.add_argument("--precision", choices=["float32", "float64", "mixed"],
                   help="floating-point precision (numerics.precision; default float64 where the device has it): "
                        "mixed keeps float64 positions with float32 contact arithmetic")
    r.set_defaults(func=cmd_run)

    f = sub.add_parser("fill", help="fill the hopper with one seed, let it settle, and save the bed (for run --from-bed)")
    f.add_argument("scene", nargs="?", help="scene file (TOML); default: the embedded default scene")
    f.add_argument("--preset", help="a named scene (see `pyclog presets`)")
    f.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="change a scene value")
    f.add_argument("--seed", type=int, help="seed of the fill (default: protocol.seed)")
    f.add_argument("--out", required=True, help="the bed file to write (HDF5)")
    f.add_argument("--quiet", action="store_true", help="no progress on stderr")
    f.add_argument("--progress", choices=MODES, default="auto", help="auto (default): a bar on a terminal, else lines; "
                   "bar; lines; none")
    f.add_argument("--progress-every", type=float, default=DEFAULT_EVERY_S, metavar="SECONDS",
                   help=f"seconds between progress lines in 'lines' mode (default {DEFAULT_EVERY_S:g})")
    f.add_argument("--device", help="OpenCL device index or name (default: $PYCLOG_DEVICE, else GPU, else CPU)")
    f.add_argument("--precision", choices=["float32", "float64", "mixed"], help="floating-point precision of the fill")
    f.set_defaults(func=cmd_fill)

    c = sub.add_parser("campaign", help="a grid of scenes x seeds, resumable, in-process or on Dask")
    c.add_argument("campaign", nargs="?", help="campaign file (TOML) or preset name (--list)")
    c.add_argument("--out", default="campaign.h5", help="the campaign store (HDF5); rerun to resume")
    c.add_argument("--executor", choices=["local", "dask-local", "dask", "jobqueue"], help="override [executor].kind")
    c.add_argument("--workers", type=int, help="dask-local: worker processes (default: one per GPU; without a GPU, "
                   "one per core, each with cores / workers PoCL threads)")
    c.add_argument("--scheduler", help="an existing Dask scheduler, tcp://host:port")
    c.add_argument("--device", help="in-process executor: OpenCL device index or name")
    c.add_argument("--list", action="store_true", help="list the campaign presets")
    c.add_argument("--json", action="store_true", help="the summary as JSON on stdout")
    c.add_argument("--quiet", action="store_true", help="no estimate, log or progress on stderr")
    c.add_argument("--estimate", action="store_true", help="only print the estimated time of the missing runs")
    c.add_argument("--replace", action="store_true",
                   help="stored runs computed under another contact model: run them again, each replacing its run")
    c.add_argument("--keep-both", action="store_true",
                   help="stored runs computed under another contact model: keep them, add this model's runs beside them")
    _add_work_options(c)
    c.set_defaults(func=cmd_campaign)

    s = sub.add_parser("schema", help="every scene key with its unit, range, default and meaning")
    s.add_argument("--json", action="store_true", help="as JSON")
    s.add_argument("--markdown", action="store_true", help="as a Markdown table (docs/schema.md)")
    s.set_defaults(func=cmd_schema)

    a = sub.add_parser("analyze", help="P(s), fits, critical D and angle, figures and report.md (--help for more)",
                       add_help=False)
    a.add_argument("rest", nargs=argparse.REMAINDER)
    a.set_defaults(func=cmd_analyze)

    t = sub.add_parser("tradeoff", help="cost against error over precision, time step and stiffness", add_help=False)
    t.add_argument("rest", nargs=argparse.REMAINDER)
    t.set_defaults(func=cmd_tradeoff)

    cs = sub.add_parser("clogstudy", help="P(s) and its tail under each clog criterion, clog_time and rest threshold",
                        add_help=False)
    cs.add_argument("rest", nargs=argparse.REMAINDER)
    cs.set_defaults(func=cmd_clogstudy)

    v = sub.add_parser("validate", help="compare pyclog with the stored YADE references", add_help=False)
    v.add_argument("rest", nargs=argparse.REMAINDER)
    v.set_defaults(func=cmd_validate)

    b = sub.add_parser("bench", help="particle-steps per second on a random packed bed")
    b.add_argument("--n", type=in_range(int, 1, 10**8), action="append", help="grains (repeatable; default 1000, 5000, 20000)")
    b.add_argument("--precision", choices=["float32", "float64", "mixed", "both", "all"], default="both",
                   help="both: float32 and float64; all: also mixed")
    b.add_argument("--steps", type=in_range(int, 1, 10**9), default=2000,
                   help="timed steps per row (default 2000; with --replicas at most 200)")
    b.add_argument("--replicas", type=in_range(int, 1, 4096), action="append",
                   help="batches of R hopper replicas instead of the packed bed (repeatable: 1, 4, 16, 64)")
    b.add_argument("--scene", action="append", help="with --replicas: preset(s) (default: default, paper-flat-D3)")
    b.add_argument("--scaling", action="store_true",
                   help="cost per particle-step over resting beds of N = 1e3 ... 1e6 grains (a lattice pressed into a "
                        "closed box: the same contacts a grain at every N) and R = 1 ... 256 replicas of the smallest "
                        "(--n and --replicas choose others)")
    b.add_argument("--quick", action="store_true", help="with --scaling: N = 1e3, 1e4; R = 1, 4; about 1 s a row")
    b.add_argument("--seconds", type=in_range(float, 0.01, 86400.0, "s"),
                   help="with --scaling: timed seconds per row (default 5; steps at most --steps)")
    b.add_argument("--rounds", type=in_range(int, 1, 100), default=1,
                   help="with --scaling: build every bed first, then time them in turn in this many chunks of "
                        "seconds / rounds each and keep each row's fastest chunk (default 1: each bed built and timed "
                        "alone)")
    b.add_argument("--max-grains", type=in_range(int, 1, 10**8), default=1_000_000,
                   help="with --scaling: skip rows of more grains (default 1e6)")
    b.add_argument("--plot", help="with --scaling: write the cost per particle-step figure here (PNG)")
    b.add_argument("--save", help="with --scaling: write the rows and the machine here (JSON)")
    b.add_argument("--device", help="OpenCL device index or name (default: $PYCLOG_DEVICE, else GPU, else CPU)")
    b.add_argument("--json", action="store_true", help="one JSON object per row on stdout")
    b.set_defaults(func=cmd_bench)
    for choice in sub._choices_actions:  # `pyclog CMD --help` opens with the line `pyclog --help` lists
        command = sub.choices[choice.dest]
        command.description = command.description or choice.help[0].upper() + choice.help[1:] + "."
    return p


PASS_THROUGH = {"analyze": cmd_analyze, "validate": cmd_validate, "tradeoff": cmd_tradeoff, "clogstudy": cmd_clogstudy}


def main(argv=None):
    try:
        return _main(argv)
    except BrokenPipeError:
        # the reader went away (`pyclog presets | head -3`): stop quietly, and let the
        # interpreter's final flush of stdout go nowhere
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 1


def _main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in PASS_THROUGH:  # these parse their own arguments (and --help)
        try:
            return PASS_THROUGH[argv[0]](argparse.Namespace(rest=argv[1:]))
        except PyclogError as exc:
            print(f"pyclog: error: {exc}", file=sys.stderr)
            return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):  # no command: the list of commands, and a failure
        parser.print_help(sys.stderr)
        print("\npyclog: error: give a command, e.g. `pyclog run` (the default job) or `pyclog presets`", file=sys.stderr)
        return 2
    try:
        return args.func(args)
    except PyclogError as exc:
        print(f"pyclog: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:  # Interrupted says what was kept; a plain one, nothing to say
        print(f"\npyclog: interrupted{': ' + str(exc) if str(exc) else ''}", file=sys.stderr)
        return 130
    except BrokenPipeError:  # an OSError too, but not a file problem: main() ends quietly
        raise
    except OSError as exc:  # a file the checks could not foresee (removed, permissions changed meanwhile)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"pyclog: error: {exc.strerror or exc}{where}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
