"""`pyclog run` and `pyclog fill`: the runs of a scene (or of a settled bed) in batches, each batch
committed to the store in the order that a kill at any moment neither loses nor doubles (the rows
into the batch's checkpoint, then the commit, then the checkpoint moved on), and Ctrl-C kept."""

from __future__ import annotations

import contextlib
import json
import os
import socket
import sys
import time
from pathlib import Path

from pyclog import __version__
from pyclog.cli_checks import (
    LARGE_SCENE,
    SEED_MAX,
    NamedFiles,
    ask_to_go_on,
    check_count,
    check_device,
    check_output_folder,
    check_run_options,
    load_config,
)
from pyclog.errors import ParameterError, PyclogError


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
    cfg = load_config(args, bed)
    if bed is not None:
        from pyclog.hopper.bed import check_scene, restart_config

        check_scene(bed, cfg)  # before any work: the bed's grains and walls are fixed
        cfg = restart_config(cfg)
    seeds = check_run_options(args, cfg)
    o = cfg["output"]
    every = o["snapshot_every"] or (2000 if args.snapshots else 0)
    at_events = o["snapshots_at_events"] or bool(args.snapshots)
    picture = o["arch_picture"] or args.picture or bool(args.snapshots)
    out_dir = args.snapshots or o["directory"]
    if every or at_events or picture:
        check_output_folder("--snapshots" if args.snapshots else "output.directory", out_dir)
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
    device = check_device(args.device)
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
    ask_to_go_on(plural(args.runs - start0, "run"), (args.runs - start0) * est.typical_s, args)
    hooks = OutputFiles(cfg, out_dir, every=every, at_events=at_events, picture=picture)
    if not (hooks.every_steps or hooks.at_events or hooks.picture):
        hooks = Hooks()
    named = NamedFiles(out_dir, quiet=args.quiet)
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
                raise Interrupted(interrupted_text(args, done_seeds, batch, stop.saved)) from None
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
                raise Interrupted(interrupted_text(args, done_seeds, [], None))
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

    cfg = load_config(args)
    check_count("--seed", args.seed, 0, SEED_MAX)
    seed = cfg["protocol"]["seed"] if args.seed is None else args.seed
    out = Path(args.out)
    if out.is_dir():
        raise PyclogError(f"--out {out} is a folder: give a file name such as {out / 'bed.h5'}")
    check_writable_folder(out, "--out")
    check_device(args.device)
    progress = Progress(stream=sys.stderr, mode="none" if args.quiet else args.progress, every=args.progress_every)
    progress.set_label(f"filling (seed {seed})")
    bed = fill_bed(cfg, seed, device=args.device, progress=progress)
    bed.save(out)
    state = "at rest" if bed.settled else "NOT at rest (protocol.max_fill_time came first)"
    print(f"bed: {len(bed.diameters)} grains, {state} at t = {bed.time_s:.3f} s after {bed.steps} steps (seed {seed}, "
          f"{bed.precision} on {bed.device}); wrote {out} (`pyclog run --from-bed {out}`)")
    return 0


def interrupted_text(args, done_seeds: list[int], running: list[int], saved) -> str:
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
