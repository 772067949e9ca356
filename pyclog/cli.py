"""The `pyclog` command: devices, presets, run, bench."""

from __future__ import annotations

import argparse
import json
import sys
import time
import tomllib

from . import __version__
from .errors import PyclogError


def _parse_value(text: str):
    try:
        return tomllib.loads(f"v = {text}")["v"]
    except tomllib.TOMLDecodeError:
        return text


def _load_config(args):
    from . import config, presets

    if args.scene and args.preset:
        raise PyclogError("give a scene file or --preset, not both")
    if args.preset:
        cfg = presets.get(args.preset)
    elif args.scene:
        cfg = config.load(args.scene)
    else:
        cfg = config.default_scene()
    changes = {}
    for item in args.set or []:
        if "=" not in item:
            raise PyclogError(f"--set expects section.key=value, got {item!r}")
        k, v = item.split("=", 1)
        changes[k.strip()] = _parse_value(v.strip())
    if args.precision:
        changes["numerics.precision"] = args.precision
    if changes:
        cfg = cfg.with_changes(changes)
    return cfg


def cmd_devices(args):
    from .device import list_devices

    devs = list_devices()
    if not devs:
        from .device import NO_DEVICE_HELP

        print(NO_DEVICE_HELP)
        return 1
    for d in devs:
        print(d.describe())
    return 0


def cmd_presets(args):
    from . import presets

    print(f"{'name':<20} {'grains':>7} {'steps':>10} {'particle-steps':>15}  description")
    for name in presets.names():
        cfg = presets.get(name)
        c = presets.cost(cfg)
        print(f"{name:<20} {cfg['grains']['count']:>7} {c['steps']:>10.3g} {c['particle_steps']:>15.3g}  "
              f"{presets.describe(name)}")
    print("\nsteps and particle-steps are upper bounds (full fill + discharge time). The paper presets are "
          "GPU-sized;\n`pyclog run --preset NAME --estimate` measures this device on the scene first.")
    return 0


def _estimate(cfg, device, quiet=False):
    """Time 300 steps of the scene on the device; return the estimated seconds per run (upper bound)."""
    from .engine import Simulation
    from .hopper import build_scene
    from .presets import cost

    sim = Simulation(build_scene(cfg, [cfg["protocol"]["seed"]]), device=device)
    sim.step(50)
    sim.finish()
    t = time.perf_counter()
    sim.step(300)
    sim.finish()
    per_step = (time.perf_counter() - t) / 300
    c = cost(cfg)
    seconds = c["steps"] * per_step
    return {"s_per_step": per_step, "particle_steps_per_s": cfg["grains"]["count"] / per_step,
            "steps": c["steps"], "estimated_s_per_run": seconds}


def cmd_run(args):
    from .protocol import Hooks, Progress, run_batch
    from .snapshots import OutputFiles
    from .store import write_runs

    cfg = _load_config(args)
    if args.preset and args.preset != "default" or args.estimate:
        est = _estimate(cfg, args.device)
        msg = (f"estimate: {est['steps']:.3g} steps at most per run, {est['s_per_step'] * 1e3:.3g} ms/step on this "
               f"device ({est['particle_steps_per_s']:.3g} particle-steps/s) -> up to "
               f"{est['estimated_s_per_run'] / 3600:.3g} h per run")
        print(msg, file=sys.stderr)
        if args.estimate:
            print(json.dumps(est) if args.json else msg)
            return 0
    seed0 = cfg["protocol"]["seed"] if args.seed is None else args.seed
    seeds = list(range(seed0, seed0 + args.runs))
    o = cfg["output"]
    every = o["snapshot_every"] or (2000 if args.snapshots else 0)
    hooks = OutputFiles(cfg, args.snapshots or o["directory"], every=every,
                        at_events=o["snapshots_at_events"] or bool(args.snapshots),
                        picture=o["arch_picture"] or args.picture or bool(args.snapshots))
    if not (hooks.every_steps or hooks.at_events or hooks.picture):
        hooks = Hooks()
    progress = Progress(False if args.quiet else None)
    failures = 0
    for start in range(0, len(seeds), args.batch):
        batch = seeds[start:start + args.batch]
        results = run_batch(cfg, batch, device=args.device, progress=progress, hooks=hooks, snapshot_every=every)
        if args.out:
            write_runs(args.out, cfg, results)
        for r in results:
            failures += not r.conservation_ok
            if args.json:
                print(json.dumps(r.summary()), flush=True)
            else:
                state = "clogged" if r.clogged else f"censored ({r.end_reason})"
                ct = f", last exit {r.clog_time_s:.3f} s after opening" if r.clogged else ""
                ct += f", after {r.restarts} restart(s) of the flow" if r.restarts else ""
                print(f"seed {r.seed}: s = {r.avalanche_size} grains, {state}{ct}; opened at "
                      f"{r.open_time_s:.3f} s; {r.steps} steps in {r.wall_s:.1f} s on {r.device}, {r.precision}"
                      + ("" if r.conservation_ok else "  [CONSERVATION FAILED]"), flush=True)
    if args.out and not args.quiet:
        print(f"results: {args.out}", file=sys.stderr)
    return 1 if failures else 0


def cmd_bench(args):
    from .bench import bench
    from .device import default_precision, select_device

    dev = select_device(args.device)
    precisions = {"both": ["float32", "float64"], "all": ["float32", "mixed", "float64"]}.get(
        args.precision, [args.precision])
    if default_precision(dev) != "float64":
        precisions = [p for p in precisions if p == "float32"]
        print("note: this device has no fp64; float64 and mixed skipped", file=sys.stderr)
    if args.replicas:
        from .bench import bench_replicas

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
                       f"{row['rebuilds']} rebuilds; build + warm-up {row['setup_and_warmup_s']:.1f} s)")
    return 0


def _print_row(row: dict, as_json: bool, text: str):
    print(json.dumps(row) if as_json else text, flush=True)


def cmd_campaign(args):
    from .campaign import CampaignProgress, campaign_presets, load, run_campaign
    from .campaign_store import CampaignStore
    from .executors import make_executor

    if args.list:
        for name, path in campaign_presets().items():
            first = path.read_text().splitlines()[0].lstrip("# ")
            print(f"{name:<14} {first}")
        return 0
    if not args.campaign:
        raise PyclogError("give a campaign file or preset name (`pyclog campaign --list`)")
    campaign = load(args.campaign)
    spec = dict(campaign.executor)
    if args.executor:
        spec["kind"] = args.executor
    if args.workers:
        spec["workers"] = args.workers
    if args.scheduler:
        spec["kind"], spec["scheduler"] = "dask", args.scheduler
    done = CampaignStore(args.out).open(campaign)  # checks the store before any work
    progress = CampaignProgress(campaign.total_runs, len(done), enabled=False if args.quiet else None)
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr))
    summary = run_campaign(campaign, args.out, make_executor(spec, device=args.device), progress, log=log)
    print(json.dumps(summary) if args.json else
          f"{summary['runs_in_store']}/{summary['total']} runs in {args.out} ({summary['runs_written']} new)")
    return 0


def cmd_analyze(args):
    from .analysis import main as analyze_main

    return analyze_main(args.rest)


def cmd_tradeoff(args):
    from .tradeoff import main as tradeoff_main

    return tradeoff_main(args.rest)


def cmd_clogstudy(args):
    from .clogstudy import main as clogstudy_main

    return clogstudy_main(args.rest)


def cmd_validate(args):
    from .validate import main as validate_main

    return validate_main(args.rest)


def build_parser():
    p = argparse.ArgumentParser(prog="pyclog", description="OpenCL DEM for the first clog of a 3D hopper")
    p.add_argument("--version", action="version", version=f"pyclog {__version__}")
    sub = p.add_subparsers(dest="command")

    d = sub.add_parser("devices", help="list OpenCL platforms and devices (fp64 support shown)")
    d.set_defaults(func=cmd_devices)

    pr = sub.add_parser("presets", help="list the named scenes and their cost")
    pr.set_defaults(func=cmd_presets)

    r = sub.add_parser("run", help="run the hopper experiment (default: the embedded default scene)")
    r.add_argument("scene", nargs="?", help="scene file (TOML); default: the embedded default scene")
    r.add_argument("--preset", help="a named scene (see `pyclog presets`)")
    r.add_argument("--set", action="append", metavar="SECTION.KEY=VALUE", help="change a scene value")
    r.add_argument("--seed", type=int, help="seed of the first run (default: protocol.seed)")
    r.add_argument("--runs", type=int, default=1, help="number of runs (seeds seed, seed+1, ...)")
    r.add_argument("--batch", type=int, default=1, help="runs per device batch (replicas in one set of buffers)")
    r.add_argument("--out", default="pyclog-runs.h5", help="HDF5 results file (runs are added; '' for none)")
    r.add_argument("--json", action="store_true", help="one JSON object per run on stdout")
    r.add_argument("--quiet", action="store_true", help="no progress line")
    r.add_argument("--snapshots", metavar="DIR", help="VTK snapshots into DIR (every output.snapshot_every steps, "
                   "default 2000, at opening and at the end) and a PNG of the outlet region")
    r.add_argument("--picture", action="store_true", help="a PNG of the outlet region at the end of each run")
    r.add_argument("--estimate", action="store_true", help="only measure the speed and estimate the cost")
    r.add_argument("--device", help="OpenCL device index or name (default: $PYCLOG_DEVICE, else GPU, else CPU)")
    r.add_argument("--precision", choices=["float32", "float64", "mixed"])
    r.set_defaults(func=cmd_run)

    c = sub.add_parser("campaign", help="a grid of scenes x seeds, resumable, in-process or on Dask")
    c.add_argument("campaign", nargs="?", help="campaign file (TOML) or preset name (--list)")
    c.add_argument("--out", default="campaign.h5", help="the campaign store (HDF5); rerun to resume")
    c.add_argument("--executor", choices=["local", "dask-local", "dask", "jobqueue"], help="override [executor].kind")
    c.add_argument("--workers", type=int, help="dask-local: worker processes (default: one per GPU, else 1)")
    c.add_argument("--scheduler", help="an existing Dask scheduler, tcp://host:port")
    c.add_argument("--device", help="in-process executor: OpenCL device index or name")
    c.add_argument("--list", action="store_true", help="list the campaign presets")
    c.add_argument("--json", action="store_true")
    c.add_argument("--quiet", action="store_true")
    c.set_defaults(func=cmd_campaign)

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
    b.add_argument("--n", type=int, action="append", help="grains (repeatable; default 1000, 5000, 20000)")
    b.add_argument("--precision", choices=["float32", "float64", "mixed", "both", "all"], default="both",
                   help="both: float32 and float64; all: also mixed")
    b.add_argument("--steps", type=int, default=2000)
    b.add_argument("--replicas", type=int, action="append",
                   help="batches of R hopper replicas instead of the packed bed (repeatable: 1, 4, 16, 64)")
    b.add_argument("--scene", action="append", help="with --replicas: preset(s) (default: default, paper-flat-D3)")
    b.add_argument("--device")
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench)
    return p


PASS_THROUGH = {"analyze": cmd_analyze, "validate": cmd_validate, "tradeoff": cmd_tradeoff, "clogstudy": cmd_clogstudy}


def main(argv=None):
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv and argv[0] in PASS_THROUGH:  # these parse their own arguments (and --help)
        try:
            return PASS_THROUGH[argv[0]](argparse.Namespace(rest=argv[1:]))
        except PyclogError as exc:
            print(f"pyclog: error: {exc}", file=sys.stderr)
            return 2
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    try:
        return args.func(args)
    except PyclogError as exc:
        print(f"pyclog: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("\npyclog: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
