"""The cost of a commit to a campaign store, at the start and at the end of a large campaign.

    python -m pyclog.results.store_bench                      # 100,000 runs in tasks of 16, a temporary folder
    python -m pyclog.results.store_bench --runs 2000 --out DIR

A synthetic campaign (10 configurations of the default scene) is committed task by task exactly as
the campaign driver commits it, with made-up runs in place of simulations (a fake runner: the store
does not look at the numbers): avalanche sizes drawn from an exponential of mean 60 grains, as many
exit times. Printed: the commit time per task (median and 99th percentile of the wall time, mean
CPU time) over the first and the last 500 tasks, the journal size, the time to compact it into the HDF5 base on close, the store size
and the time to read every run back. The wall time of a commit is mostly its fsync (the disk's
latency, noisy on a shared machine); its CPU time is what the store itself costs.
"""

from __future__ import annotations

import argparse
import os
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from pyclog.errors import in_range


def fake_results(task, rng) -> list[dict]:
    from pyclog.hopper.protocol import RunResult

    out = []
    for seed in task.seeds:
        s = int(rng.exponential(60.0))
        clogged = bool(rng.random() < 0.9)
        out.append(RunResult(seed=seed, avalanche_size=s, clogged=clogged, censored=not clogged,
                             end_reason="clogged" if clogged else "max_discharge_time",
                             clog_time_s=float(rng.random()) if clogged else None, open_time_s=0.2, settled=True,
                             end_time_s=2.0, exit_times_s=np.sort(rng.random(s)).tolist(), n_grains=5000,
                             exited=s, remaining=5000 - s, outlet_d=3.0, precision="float64", device="fake",
                             steps=10**6, wall_s=1.0, git_commit="bench").as_dict())
    return out


def bench(runs: int, batch: int, out: Path, log=print) -> dict:
    from pyclog.results.campaign import load_dict
    from pyclog.results.campaign_store import CampaignStore

    configs = 10
    raw = {"campaign": {"name": "store-bench", "seeds": -(-runs // configs), "batch": batch,
                        "grid": {"hopper.outlet": [f"{2.5 + 0.1 * k:.1f} d" for k in range(configs)]}}}
    campaign = load_dict(raw, "# store benchmark\n")
    path = out / "bench.h5"
    rng = np.random.default_rng(1)
    times, cpu = [], []
    t_all = time.perf_counter()
    with CampaignStore(path).writer(campaign) as w:
        tasks = campaign.tasks(w.done)
        for i, task in enumerate(tasks):
            rows = [w.row(task, r, "fake") for r in fake_results(task, rng)]
            t, c = time.perf_counter(), time.process_time()
            w.append(rows)
            times.append(time.perf_counter() - t)
            cpu.append(time.process_time() - c)
            if log and (i + 1) % 1000 == 0:
                log(f"  {i + 1}/{len(tasks)} tasks, last commit {times[-1] * 1e3:.2f} ms")
        journal = path.with_name(path.name + ".journal").stat().st_size
        t = time.perf_counter()
    compact_s = time.perf_counter() - t  # the writer's close: the journal compacted into the base
    total_s = time.perf_counter() - t_all
    t = time.perf_counter()
    from pyclog.results.store import read_runs

    n_read = len(read_runs(path))
    read_s = time.perf_counter() - t
    k = min(500, len(times) // 2)
    first, last = np.array(times[:k]), np.array(times[-k:])
    return {"runs": n_read, "tasks": len(times), "batch": batch, "window": k,
            "commit_ms_first_median": 1e3 * np.median(first), "commit_ms_first_p99": 1e3 * np.percentile(first, 99),
            "commit_ms_last_median": 1e3 * np.median(last), "commit_ms_last_p99": 1e3 * np.percentile(last, 99),
            "commit_cpu_ms_first": 1e3 * np.mean(cpu[:k]), "commit_cpu_ms_last": 1e3 * np.mean(cpu[-k:]),
            "journal_MiB": journal / 2**20, "compact_s": compact_s, "store_MiB": path.stat().st_size / 2**20,
            "read_s": read_s, "total_s": total_s}


def main(argv=None):
    p = argparse.ArgumentParser(prog="python -m pyclog.results.store_bench", description=__doc__.split("\n\n")[0])
    p.add_argument("--runs", type=in_range(int, 1, 10**7), default=100_000)
    p.add_argument("--batch", type=in_range(int, 1, 10**6), default=16, help="runs per task (one commit)")
    p.add_argument("--out", help="folder for the store (default: a temporary folder, removed after)")
    args = p.parse_args(argv)
    folder = Path(args.out) if args.out else Path(tempfile.mkdtemp(prefix="pyclog-store-bench-"))
    folder.mkdir(parents=True, exist_ok=True)
    try:
        print(f"store benchmark: {args.runs} runs in tasks of {args.batch}, store in {folder}; "
              f"load {os.getloadavg()[0]:.2f}")
        r = bench(args.runs, args.batch, folder)
        print(f"{r['runs']} runs in {r['tasks']} commits ({r['total_s']:.0f} s in all)")
        for part in ("first", "last"):
            print(f"commit per task, {part} {r['window']}: median {r[f'commit_ms_{part}_median']:.2f} ms wall "
                  f"(p99 {r[f'commit_ms_{part}_p99']:.2f} ms; fsync included), "
                  f"{r[f'commit_cpu_ms_{part}']:.2f} ms CPU")
        print(f"journal {r['journal_MiB']:.1f} MiB; compaction on close {r['compact_s']:.1f} s; "
              f"store {r['store_MiB']:.1f} MiB; read back in {r['read_s']:.1f} s")
    finally:
        if not args.out:
            shutil.rmtree(folder, ignore_errors=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
