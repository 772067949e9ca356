"""`pyclog campaign`: a campaign file (or preset) run into its store, estimated and confirmed first."""

from __future__ import annotations

import contextlib
import json
import sys

from pyclog.cli_checks import ask_to_go_on, check_count, check_device, check_every, confirm_above
from pyclog.errors import PyclogError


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


def executor_advice(spec: dict, device) -> str:
    """With the in-process executor on a CPU of several cores: the faster way to run there ("" otherwise).
    device: the executor's pyopencl.Device (check_device's)."""
    if spec.get("kind", "local") != "local":
        return ""
    import pyopencl as cl

    from pyclog.results.executors import local_workers

    if not device.type & cl.device_type.CPU:
        return ""
    workers, _ = local_workers(gpus=0)
    if workers < 2:
        return ""
    return (f". On this CPU, `--executor dask-local` runs {workers} worker processes, one per core: on 2 cores a "
            "campaign ran 1.37x the runs per hour of this one process and its lanes (needs the `dask` extra)")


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
    check_count("--workers", args.workers, 1, WORKERS_MAX)
    check_every(args)
    confirm_above(args)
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
    device = None
    if spec.get("kind", "local") == "local":
        device = check_device(args.device)  # Dask executors check their workers' devices when they start
    left = campaign.total_runs - len(done)
    estimate_s = None
    if left:
        estimate_s, first = _campaign_estimate(campaign, done, args.device)
        where = "this device, one worker" if spec.get("kind", "local") == "local" else "this machine's device, one worker"
        line = (f"estimate: about {duration(estimate_s)} for {plural(left, 'run')} on {where} "
                f"({first.s_per_step * 1e3:.3g} ms/step on the first configuration){estimate_advice(estimate_s)}"
                f"{executor_advice(spec, device)}")
        if args.estimate:
            print(line)
            return 0
        if not args.quiet:
            print(line, file=sys.stderr)
        if spec.get("kind", "local") == "local":
            ask_to_go_on(f"the campaign ({plural(left, 'run')})", estimate_s, args)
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
