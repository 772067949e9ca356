"""The `pyclog` command: devices, presets, schema, run, fill, campaign, analyze, validate, tradeoff, bench.

Over 600 lines on purpose: every subcommand's options and their checks before any work (exit 2 with
a message naming the option) read together here, so one option means the same in every command; the
work itself lives in the layers below, which never parse arguments.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import socket
import sys
import time
from pathlib import Path

from pyclog import __version__
from pyclog.errors import ParameterError, PyclogError
from pyclog.hopper.config import parse_set
from pyclog.hopper.progress import DEFAULT_EVERY_S, MODES

DEFAULT_CONFIRM_ABOVE = "1 h"  # work estimated over this asks for --yes (or a 'y' on a terminal)
CONFIRM_ABOVE_MAX_S = 10 * 86400.0
PROGRESS_EVERY_S = (0.1, 86400.0)  # the range of --progress-every, s
LARGE_SCENE = 20_000  # grains from which the measurement itself is announced


def _load_config(args, bed=None):
    """The scene of the command: a file, a preset, the bed's own scene (--from-bed), else the default;
    then --set and --precision."""
    from pyclog.hopper import config, presets

    if args.scene and args.preset:
        raise PyclogError("give a scene file or --preset, not both")
    if args.preset:
        cfg = presets.get(args.preset)
    elif args.scene:
        cfg = config.load(args.scene)
    elif bed is not None:
        cfg = bed.config()
    else:
        cfg = config.default_scene()
    changes = parse_set(args.set)
    if args.precision:
        changes["numerics.precision"] = args.precision
    if changes:
        cfg = cfg.with_changes(changes)
    return cfg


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


def _confirm_above(args) -> float:
    from pyclog.hopper.estimate import parse_duration

    given = args.confirm_above if args.confirm_above is not None else os.environ.get("PYCLOG_CONFIRM_ABOVE")
    name = "--confirm-above" if args.confirm_above is not None else "PYCLOG_CONFIRM_ABOVE"
    text = given if given and given.strip() else DEFAULT_CONFIRM_ABOVE
    try:
        seconds = parse_duration(text)
    except ValueError:
        seconds = None
    if seconds is None or not 0 <= seconds <= CONFIRM_ABOVE_MAX_S:
        raise ParameterError(name, text, "a duration from 0 to 10 days, like '90 s', '30 min', '2 h', '1 day'")
    return seconds


def _ask_to_go_on(what: str, seconds: float, args) -> None:
    """Work estimated over --confirm-above goes on with --yes, with a 'y' on a terminal, or not at all."""
    from pyclog.hopper.estimate import duration

    limit = _confirm_above(args)
    if seconds <= limit or args.yes:
        return
    why = (f"{what} estimated at {duration(seconds)}, over the confirmation threshold of {duration(limit)} "
           "(--confirm-above, PYCLOG_CONFIRM_ABOVE)")
    if sys.stdin is not None and sys.stdin.isatty() and sys.stderr.isatty():
        sys.stderr.write(f"pyclog: {why}. Go on? [y/N] ")
        sys.stderr.flush()
        if sys.stdin.readline().strip().lower() in ("y", "yes"):
            return
        raise PyclogError("not started")
    raise PyclogError(f"{why}; add --yes to run it anyway, or make it smaller")


class _NamedFiles:
    """Names on stderr, once, each file written under a folder (new or rewritten since the last look)."""

    def __init__(self, folder, quiet=False):
        self.folder, self.quiet = Path(folder), quiet
        self.seen = self._stamp()

    def _stamp(self) -> dict:
        if not self.folder.is_dir():
            return {}
        return {p: p.stat().st_mtime_ns for p in self.folder.rglob("*") if p.is_file()}

    def report(self):
        now = self._stamp()
        new = sorted(p for p, m in now.items() if self.seen.get(p) != m)
        self.seen = now
        if self.quiet or not new:
            return
        groups: dict = {}
        for p in new:
            groups.setdefault((p.parent, p.suffix), []).append(p)
        for (parent, suffix), files in sorted(groups.items()):
            if len(files) == 1:
                print(f"wrote {files[0]}", file=sys.stderr)
            else:
                print(f"wrote {len(files)} {suffix or 'extension-less'} files in {parent}/", file=sys.stderr)


SEED_MAX = 2**62  # protocol.seed's range
RUNS_MAX = 10_000_000  # the bound of every count without its own (--runs)


def _check_every(args):
    """--progress-every: seconds between progress lines, finite and in PROGRESS_EVERY_S."""
    lo, hi = PROGRESS_EVERY_S
    if not lo <= args.progress_every <= hi:  # NaN fails both comparisons
        raise ParameterError("--progress-every", args.progress_every, f"must be a number of seconds in [{lo:g}, {hi:g}]")


def _check_count(name: str, value, lo: int = 1, hi: int | None = None):
    if value is None:
        return
    hi = RUNS_MAX if hi is None else hi
    if not lo <= value <= hi:
        raise ParameterError(name, value, f"must be an integer in [{lo}, {hi}]")


def _check_run_options(args, cfg) -> list[int]:
    """The seeds of `pyclog run`, every option checked (a ParameterError names the first bad one)."""
    from pyclog.hopper.config import BATCH_MAX, check_batch

    _check_count("--runs", args.runs)
    _check_count("--batch", args.batch, 1, BATCH_MAX)
    _check_count("--seed", args.seed, 0, SEED_MAX)
    _check_every(args)
    _confirm_above(args)
    check_batch("--batch", min(args.batch, args.runs), cfg["grains"]["count"])
    if args.snapshots is not None and not args.snapshots.strip():
        raise ParameterError("--snapshots", args.snapshots, "must name a folder (the snapshots and pictures go there)")
    if args.replace and args.keep_both:
        raise PyclogError("give --replace or --keep-both, not both")
    seed0 = cfg["protocol"]["seed"] if args.seed is None else args.seed
    if seed0 + args.runs - 1 > SEED_MAX:
        raise ParameterError("--runs", args.runs, f"the last seed {seed0} + runs - 1 must be <= {SEED_MAX}")
    return list(range(seed0, seed0 + args.runs))


def _check_output_folder(option: str, folder) -> None:
    from pathlib import Path

    from pyclog.results.store import check_writable_folder

    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise PyclogError(f"{option} {path} is a file; snapshots and pictures go into a folder: give a folder name")
    check_writable_folder(path / "x", option)


def _check_device(spec):
    """The OpenCL device is found (and builds kernels) before any work; DeviceError otherwise."""
    from pyclog.core.device import select_device

    return select_device(spec)


def cmd_run(args):
    with contextlib.ExitStack() as held:  # the store's lock: from before any expensive work to the end
        return _cmd_run(args, held)


def _cmd_run(args, held):
    from pyclog.hopper.checkpoint import checkpoint_bytes, seed_span
    from pyclog.hopper.estimate import describe, measure, plural
    from pyclog.hopper.interrupt import Interrupted, SaveOnInterrupt
    from pyclog.hopper.progress import Progress, RunWork
    from pyclog.hopper.protocol import Hooks, run_batch
    from pyclog.hopper.snapshots import OutputFiles
    from pyclog.results.model_check import RUN_OPTIONS
    from pyclog.results.store import Writer, bytes_for_runs, check_models, check_target, config_digest, config_entry, make_run_id, run_rows

    bed = _load_bed(args)
    cfg = _load_config(args, bed)
    if bed is not None:
        from pyclog.hopper.bed import check_scene, restart_config

        check_scene(bed, cfg)  # before any work: the bed's grains and walls are fixed
        cfg = restart_config(cfg)
    seeds = _check_run_options(args, cfg)
    o = cfg["output"]
    every = o["snapshot_every"] or (2000 if args.snapshots else 0)
    at_events = o["snapshots_at_events"] or bool(args.snapshots)
    picture = o["arch_picture"] or args.picture or bool(args.snapshots)
    out_dir = args.snapshots or o["directory"]
    if every or at_events or picture:
        _check_output_folder("--snapshots" if args.snapshots else "output.directory", out_dir)
    if every or at_events:
        from pyclog.hopper.snapshots import require_writer

        require_writer()
    on_existing = "replace" if args.replace else "keep-both" if args.keep_both else "refuse"
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr))
    writer = None
    if args.out and not args.estimate:  # checked, then locked, before any expensive work (device, estimate)
        n, batch = cfg["grains"]["count"], min(args.batch, len(seeds))
        check_target(args.out, "runs", bytes_for_runs(batch * 3, n) + (checkpoint_bytes(n, batch) if o["checkpoint_minutes"] > 0 else 0))
        writer = held.enter_context(Writer(args.out, "runs", log))
    device = _check_device(args.device)
    ckpt, start0, pending = None, 0, None
    if writer is not None:
        state = writer.state
        digest = config_digest(cfg) if bed is None else _bed_digest(cfg, bed, args)
        if on_existing == "refuse":  # runs of another contact model: never mixed in silently
            check_models(args.out, state, RUN_OPTIONS)
        if o["checkpoint_minutes"] > 0:  # a killed command resumes: from its next batch, or its batch's checkpoint
            ckpt = _run_checkpoint(args, cfg, digest, seeds, on_existing, device, writer.path)
            start0, pending = ckpt.resume_point()
        waiting = {r["seed"] for r in pending or []}  # rows of the interrupted command, committed again by run id
        again = [s for s in seeds[start0:] if make_run_id(digest, s) in state.runs and s not in waiting]
        if again and on_existing == "refuse":
            raise PyclogError(f"--out {args.out} already holds seed(s) {', '.join(map(str, again[:5]))} of this scene; "
                              "--replace overwrites them, --keep-both keeps both, or give other --seed / --out")
    if cfg["grains"]["count"] >= LARGE_SCENE and not args.quiet:  # building and timing it takes a while
        print(f"estimate: measuring this device on the scene ({cfg['grains']['count']:,} grains) ...", file=sys.stderr,
              flush=True)
    est = measure(cfg, args.device)
    line = describe(est, args.runs - start0)
    if args.estimate:
        print(json.dumps(est.as_dict()) if args.json else line)
        return 0
    if not args.quiet:
        print(line, file=sys.stderr)
    _ask_to_go_on(plural(args.runs - start0, "run"), (args.runs - start0) * est.typical_s, args)
    hooks = OutputFiles(cfg, out_dir, every=every, at_events=at_events, picture=picture)
    if not (hooks.every_steps or hooks.at_events or hooks.picture):
        hooks = Hooks()
    named = _NamedFiles(out_dir, quiet=args.quiet)
    progress = Progress(stream=sys.stderr, mode="none" if args.quiet else args.progress, every=args.progress_every)
    failures, done_units, done_seeds = 0, 0.0, []
    worker = f"{socket.gethostname()}:{os.getpid()}"
    t_command = time.perf_counter()
    if start0 and log:
        log(f"resuming the interrupted command: seeds {seed_span(seeds[:start0])} are already in {args.out}")

    def report(results):
        nonlocal failures
        for r in results:
            failures += not r.conservation_ok
            if args.json:
                print(json.dumps(r.summary()), flush=True)
            else:
                state = "clogged" if r.clogged else f"censored ({r.end_reason})"
                ct = f", last exit {r.clog_time_s:.3f} s after opening" if r.clogged else ""
                ct += f", after {plural(r.restarts, 'restart')} of the flow" if r.restarts else ""
                print(f"seed {r.seed}: s = {plural(r.avalanche_size, 'grain')}, {state}{ct}; opened at "
                      f"{r.open_time_s:.3f} s; {r.steps} steps in {r.wall_s:.1f} s on {r.device}, {r.precision}"
                      + ("" if r.conservation_ok else "  [CONSERVATION FAILED]"), flush=True)

    stop = SaveOnInterrupt()
    with stop, contextlib.nullcontext(writer) as store:  # closed below, or by `held` on an error
        if pending:  # the batch ended before the kill, its commit may not have: committed (again) by run id
            rows = pending
            store.commit(rows, [config_entry(cfg, digest=digest) if bed is None else _bed_entry(cfg, bed, args)])
            ckpt.after_commit(start0 + args.batch)
            if log:
                log(f"resuming the interrupted command: seeds {seed_span([r['seed'] for r in rows])} ended before "
                    f"it was stopped; committed to {args.out}")
            report([_result_of_row(r) for r in rows])
            start0 += args.batch
        for start in range(start0, len(seeds), args.batch):
            batch = seeds[start:start + args.batch]
            label = (f"run {start + 1} of {len(seeds)}" if len(batch) == 1 else
                     f"runs {start + 1}-{start + len(batch)} of {len(seeds)}")
            progress.set_work(label, RunWork(est.typical_steps, est.s_per_step, len(batch), len(seeds) - start - len(batch),
                                             done_units, time.perf_counter() - t_command))
            try:
                results = run_batch(cfg, batch, device=args.device, progress=progress, hooks=hooks, snapshot_every=every,
                                    checkpoint=stop.checkpoint(None if ckpt is None else ckpt.batch(start)),
                                    scene=None if bed is None else _bed_scene(cfg, bed, batch, args))
            except KeyboardInterrupt:
                progress.close()
                raise Interrupted(_interrupted_text(args, done_seeds, batch, stop.saved)) from None
            if store is not None and bed is not None:
                from pyclog.bed_runs import bed_rows

                rows, entry = bed_rows(store, _bed_entry(cfg, bed, args), results, on_existing, worker)
            elif store is not None:
                rows, entry = run_rows(store, cfg, results, on_existing, worker)
            if store is not None:
                if ckpt is not None:  # the rows first, so that a kill in the commit neither loses nor doubles them
                    ckpt.before_commit(start, rows)
                store.commit(rows, [entry])
                if ckpt is not None:
                    ckpt.after_commit(start + args.batch)
            done_units += len(batch) * max(r.steps for r in results)
            done_seeds += batch
            report(results)
            named.report()
            if stop.requested:  # Ctrl-C came as the batch ended: its runs are committed, the rest waits
                raise Interrupted(_interrupted_text(args, done_seeds, [], None))
    held.close()  # the store closed: compacted and unlocked
    if ckpt is not None:
        ckpt.remove()  # every batch committed, and the store closed
    if args.out and not args.quiet:
        print(f"wrote {args.out} (the runs; `pyclog analyze {args.out}` for the statistics)", file=sys.stderr)
    return 1 if failures else 0


def _load_bed(args):
    """The bed of --from-bed (None without it); its jitter checked before any work."""
    if not getattr(args, "from_bed", None):
        if getattr(args, "bed_jitter", None) is not None:
            raise PyclogError("--bed-jitter needs --from-bed")
        return None
    from pyclog.hopper.bed import Bed

    if args.bed_jitter is not None and not args.bed_jitter >= 0:
        raise ParameterError("--bed-jitter", args.bed_jitter, "must be a speed >= 0 (m/s)")
    return Bed.load(args.from_bed)


def _jitter(cfg, args) -> float:
    from pyclog.hopper.bed import default_jitter

    return default_jitter(cfg) if args.bed_jitter is None else args.bed_jitter


def _bed_digest(cfg, bed, args) -> str:
    from pyclog.hopper.bed import bed_digest

    return bed_digest(cfg, bed, _jitter(cfg, args))


def _bed_entry(cfg, bed, args):
    from pyclog.bed_runs import bed_entry
    from pyclog.hopper.bed import bed_grid

    jitter = _jitter(cfg, args)
    return bed_entry(cfg, bed, jitter, bed_grid(bed, jitter, args.from_bed))


def _bed_scene(cfg, bed, seeds, args):
    from pyclog.hopper.bed import bed_scene

    return bed_scene(cfg, bed, seeds, _jitter(cfg, args))


def cmd_fill(args):
    """`pyclog fill`: one seed's fill, settled, saved as a bed for `pyclog run --from-bed`."""
    from pyclog.hopper.bed import fill_bed
    from pyclog.hopper.progress import Progress
    from pyclog.results.store import check_writable_folder

    cfg = _load_config(args)
    _check_count("--seed", args.seed, 0, SEED_MAX)
    seed = cfg["protocol"]["seed"] if args.seed is None else args.seed
    out = Path(args.out)
    if out.is_dir():
        raise PyclogError(f"--out {out} is a folder: give a file name such as {out / 'bed.h5'}")
    check_writable_folder(out, "--out")
    _check_device(args.device)
    progress = Progress(stream=sys.stderr, mode="none" if args.quiet else args.progress, every=args.progress_every)
    progress.set_label(f"filling (seed {seed})")
    bed = fill_bed(cfg, seed, device=args.device, progress=progress)
    bed.save(out)
    state = "at rest" if bed.settled else "NOT at rest (protocol.max_fill_time came first)"
    print(f"bed: {len(bed.diameters)} grains, {state} at t = {bed.time_s:.3f} s after {bed.steps} steps (seed {seed}, "
          f"{bed.precision} on {bed.device}); wrote {out} (`pyclog run --from-bed {out}`)")
    return 0


def _interrupted_text(args, done_seeds: list[int], running: list[int], saved) -> str:
    """What a Ctrl-C kept of `pyclog run`, and how to go on."""
    from pyclog.hopper.checkpoint import seed_span
    from pyclog.hopper.estimate import plural

    if not args.out:
        kept = "nothing kept (--out '' stores no runs)"
    else:
        kept = (f"{plural(len(done_seeds), 'run')} of this command (seeds {seed_span(done_seeds)}) in {args.out}"
                if done_seeds else f"no run of this command finished, so none was added to {args.out}")
        if saved is not None:
            kept += f"; the running batch (seeds {seed_span(running)}) saved in {saved}"
        kept += "; run the same command again to resume"
    return kept


def _run_checkpoint(args, cfg, digest, seeds, on_existing, device, out):
    """The checkpoint of this `pyclog run` command (CheckpointError: the file there is another command's)."""
    from pyclog import __version__
    from pyclog.core.device import device_label
    from pyclog.hopper.checkpoint import RunCheckpoint

    command = {"scene": digest, "seeds": seeds, "batch": args.batch, "on_existing": on_existing,
               "precision": cfg["numerics"]["precision"], "device": device_label(device), "version": __version__}
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr, flush=True))
    return RunCheckpoint(out, command, cfg["output"]["checkpoint_minutes"], log)


def _result_of_row(row: dict):
    """The run record of a store row (for the lines `pyclog run` prints)."""
    import dataclasses

    from pyclog.hopper.protocol import RunResult

    names = {f.name for f in dataclasses.fields(RunResult)}
    values = {k: v for k, v in row.items() if k in names}
    values["exit_times_s"] = list(values["exit_times_s"])
    return RunResult(**values)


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
                       f"{row['rebuilds']} rebuilds; build + warm-up {row['setup_and_warmup_s']:.1f} s)")
    return 0


def _bench_scaling(args, dev, precisions):
    """`pyclog bench --scaling`: cost per particle-step over packed beds of N grains and R replicas."""
    from pathlib import Path

    from pyclog.bench import SCALING_N, SCALING_REPLICAS, machine, scaling_figure, scaling_rows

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
                   f"{row['s_per_step'] * 1e3:>9.3f} ms/step  ({row['steps']} steps, {row['rebuilds']} rebuilds; "
                   f"build + warm-up {row['setup_and_warmup_s']:.1f} s)")

    rows = []
    for prec in precisions:
        rows += scaling_rows(sizes, replicas, prec, device=dev, max_grains=args.max_grains, seconds=seconds,
                             steps=args.steps, on_row=show)
    if args.plot and rows:
        title = f"pyclog bench --scaling: {rows[0]['device']}\n{where['cpu']}, load {where['load_average'][0]}, {where['date_utc']} UTC"
        print(f"plot: {scaling_figure(rows, args.plot, title)}", file=sys.stderr)
    if args.save:
        Path(args.save).write_text(json.dumps({"machine": where, "rows": rows}, indent=1) + "\n")
        print(f"rows: {args.save}", file=sys.stderr)
    return 0


def _print_row(row: dict, as_json: bool, text: str):
    print(json.dumps(row) if as_json else text, flush=True)


def _campaign_estimate(campaign, done, device):
    """Seconds for the campaign's missing runs on this device, one worker: the seconds per particle-step
    measured on the first configuration, the typical steps of each configuration from its model."""
    from pyclog.hopper.estimate import measure, run_model

    first = measure(campaign.configs[0], device)
    per_particle_step = first.s_per_step / campaign.configs[0]["grains"]["count"]
    total = 0.0
    for k, cfg in enumerate(campaign.configs):
        left = sum(1 for s in campaign.seeds if campaign.run_id(k, s) not in done)
        total += left * run_model(cfg).typical_steps * cfg["grains"]["count"] * per_particle_step
    return total, first


LONG_CAMPAIGN_S = 86400.0  # an estimate over a day comes with what to do about it


def estimate_advice(seconds: float) -> str:
    """What to do about a campaign estimated over a day on this device ("" below that)."""
    if seconds <= LONG_CAMPAIGN_S:
        return ""
    from pyclog.datafiles import stored_campaigns

    small = ", ".join(stored_campaigns()) or "small-fig5"
    return (". That is work for a GPU (`pyclog devices` lists this machine's; `--device`) or for many of them "
            "(`--executor dask` or `jobqueue`); on a CPU, a scaled-down campaign runs in about an hour: "
            f"{small} (`pyclog campaign --list`)")


def _leading_comment(text: str) -> str:
    """The comment lines a campaign file opens with, as one sentence (its description)."""
    lines = []
    for line in text.splitlines():
        if not line.startswith("#"):
            break
        lines.append(line.lstrip("#").strip())
    return " ".join(lines)


def cmd_campaign(args):
    with contextlib.ExitStack() as held:  # the store's lock: from before any expensive work to the end
        return _cmd_campaign(args, held)


def _cmd_campaign(args, held):
    from pyclog.hopper.estimate import duration, plural
    from pyclog.hopper.interrupt import Interrupted
    from pyclog.hopper.progress import CampaignProgress
    from pyclog.results.campaign import campaign_presets, load, run_campaign, store_bytes
    from pyclog.results.campaign_store import CampaignStore, check_matches, done_runs
    from pyclog.results.executors import WORKERS_MAX, check_spec, make_executor
    from pyclog.results.store import check_target

    if args.list:
        for name, path in campaign_presets().items():
            print(f"{name:<14} {_leading_comment(path.read_text())}")
        return 0
    if not args.campaign:
        raise PyclogError("give a campaign file or preset name (`pyclog campaign --list`)")
    campaign = load(args.campaign)
    _check_count("--workers", args.workers, 1, WORKERS_MAX)
    _check_every(args)
    _confirm_above(args)
    spec = dict(campaign.executor)
    if args.executor:
        spec["kind"] = args.executor
    if args.workers:
        spec["workers"] = args.workers
    if args.scheduler:
        spec["kind"], spec["scheduler"] = "dask", args.scheduler
    if not args.out:
        raise PyclogError("--out: a campaign needs a store (an HDF5 file name)")
    if args.replace and args.keep_both:
        raise PyclogError("give --replace or --keep-both, not both")
    check_spec(spec)
    state = check_target(args.out, "campaign", store_bytes(campaign, spec))
    check_matches(args.out, state, campaign)  # before any work: a store of another campaign is refused
    on_stale = "replace" if args.replace else "keep-both" if args.keep_both else "refuse"
    log = None if args.quiet else (lambda m: print(m, file=sys.stderr))
    writer = None
    if not args.estimate:  # locked before any expensive work (the device, the estimate)
        writer = held.enter_context(CampaignStore(args.out, log).writer(campaign, on_stale))
    # runs of another contact model: run again, kept, or (with runs to add beside them) refused
    done = set(writer.done) if writer is not None else done_runs(args.out, state, campaign, on_stale)
    if spec.get("kind", "local") == "local":
        _check_device(args.device)  # Dask executors check their workers' devices when they start
    left = campaign.total_runs - len(done)
    estimate_s = None
    if left:
        estimate_s, first = _campaign_estimate(campaign, done, args.device)
        where = "this device, one worker" if spec.get("kind", "local") == "local" else "this machine's device, one worker"
        line = (f"estimate: about {duration(estimate_s)} for {plural(left, 'run')} on {where} "
                f"({first.s_per_step * 1e3:.3g} ms/step on the first configuration){estimate_advice(estimate_s)}")
        if args.estimate:
            print(line)
            return 0
        if not args.quiet:
            print(line, file=sys.stderr)
        if spec.get("kind", "local") == "local":
            _ask_to_go_on(f"the campaign ({plural(left, 'run')})", estimate_s, args)
    elif args.estimate:
        print(f"estimate: nothing to run, {plural(campaign.total_runs, 'run')} already in {args.out}")
        return 0
    progress = CampaignProgress(campaign.total_runs, len(done), mode="none" if args.quiet else args.progress,
                                every=args.progress_every, estimate_s=estimate_s)
    try:
        summary = run_campaign(campaign, args.out, make_executor(spec, device=args.device), progress, log=log,
                               on_stale=on_stale, store=writer)
    except KeyboardInterrupt:
        progress.close()
        raise Interrupted(f"the runs committed so far are in {args.out}; run the same command again to resume "
                          "(a task under way resumes from its last checkpoint)") from None
    print(json.dumps(summary) if args.json else
          f"{summary['runs_in_store']}/{summary['total']} runs in {args.out} ({summary['runs_written']} new)")
    return 0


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
    r.add_argument("--batch", type=int, default=1, help="runs per device batch (replicas in one set of buffers)")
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
    c.add_argument("--workers", type=int, help="dask-local: worker processes (default: one per GPU, else 1)")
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
    b.add_argument("--n", type=int, action="append", help="grains (repeatable; default 1000, 5000, 20000)")
    b.add_argument("--precision", choices=["float32", "float64", "mixed", "both", "all"], default="both",
                   help="both: float32 and float64; all: also mixed")
    b.add_argument("--steps", type=int, default=2000, help="timed steps per row (default 2000; with --replicas at most 200)")
    b.add_argument("--replicas", type=int, action="append",
                   help="batches of R hopper replicas instead of the packed bed (repeatable: 1, 4, 16, 64)")
    b.add_argument("--scene", action="append", help="with --replicas: preset(s) (default: default, paper-flat-D3)")
    b.add_argument("--scaling", action="store_true",
                   help="cost per particle-step over packed beds of N = 1e3 ... 1e6 grains and R = 1 ... 256 replicas "
                        "of the smallest (--n and --replicas choose others)")
    b.add_argument("--quick", action="store_true", help="with --scaling: N = 1e3, 1e4; R = 1, 4; about 1 s a row")
    b.add_argument("--seconds", type=float, help="with --scaling: timed seconds per row (default 5; steps at most --steps)")
    b.add_argument("--max-grains", type=int, default=1_000_000, help="with --scaling: skip rows of more grains (default 1e6)")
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
