"""Runs per hour on the CPU's cores: one process with a PoCL thread per core, or a process per core.

    python bench/cpu_workers.py [--preset small] [--runs 16] [--rounds 2] [--before DIR] [--awake]
                                [--campaign SEEDS] [--layouts NAME ...] [--json docs/bench/cpu-workers.json]

Whole runs of --preset (each to its first clog or censoring, as `pyclog run` and `pyclog campaign` run
them) in six layouts, each its own processes, started from this one:

    threads   one process, PoCL's default threads (one per core), one batch of --runs replicas on one
              engine (PYCLOG_LANES=1): its blocks of steps one launch each, with a worker per core
              where that is faster (pyclog.core.step_workers)
    launches  the same, the kernels launched one by one (PYCLOG_STEP_WORKERS=0), as before step blocks
    lanes     one process, the same batch dealt to one lane per core (sub-devices, pyclog.hopper.lanes):
              what `pyclog run` and `pyclog campaign` do on a CPU
    1 thread  one process, one PoCL thread (POCL_MAX_PTHREAD_COUNT=1), the same batch
    split     one process per core, one PoCL thread each, the --runs seeds dealt out in equal batches
    per core  one process per core, one PoCL thread each, a batch of --runs replicas each (other seeds)

With --before DIR (a checkout of another pyclog version, e.g. `git archive <commit> | tar -x -C DIR`) another
layout, `before`, runs that version as `threads` does, in the same rounds.

With --awake a layout `threads, awake` runs `threads` beside one busy loop per core at the lowest priority
(nice 19: about 1.5 % of a core while the runs want it), which keeps every core from going idle: a
diagnosis, not a way to run. It tests one explanation of why a second PoCL thread adds little: PoCL's
worker threads wait for the next kernel launch asleep (a condition variable), a step is five short
launches, and where waking a sleeping core is slow (a virtual machine's idle core goes back to the host),
the second thread would come late to every launch.

With --campaign S a campaign of S seeds of --preset in batches of --runs is run by `pyclog campaign` twice
per round, `--executor local` (one process) and `--executor dask-local` (one worker process per core on a
machine without a GPU), each into a new store: what a user gets, the tails of the batches included (a
batch lasts as long as its longest run; its last runs leave most of the machine idle unless another
worker's batch runs beside them).

Printed per layout: wall time, runs per hour, and the avalanche sizes of the seeds every layout ran
(the same seeds give the same avalanches in any layout: a replica's motion does not depend on its batch).
With --rounds K the layouts are repeated K times, in reverse order every other round, and the median
runs per hour is printed. `per core` is what `pyclog campaign --executor dask-local` does on a machine
without a GPU (pyclog.results.executors.local_workers).
"""

from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from pyclog.bench import machine
from pyclog.results.executors import usable_cores

CHILD = """
import json, sys, warnings
import pyclog
from pyclog.hopper import presets
from pyclog.hopper.protocol import run_batch
warnings.simplefilter("ignore")
results = run_batch(presets.get(sys.argv[1]), json.loads(sys.argv[2]))
print(json.dumps({"pyclog": pyclog.__file__, "avalanches": [r.avalanche_size for r in results]}))
"""
HERE = Path(__file__).resolve().parent.parent  # this checkout: the pyclog every layout but `before` runs


def layouts(runs: int, n_cores: int) -> dict[str, list[tuple[int | None, list[int]]]]:
    """Each layout: its processes as (PoCL threads or None for PoCL's default, seeds)."""
    seeds = list(range(1, runs + 1))
    per = -(-runs // n_cores)
    return {
        "threads": [(None, seeds)],
        "launches": [(None, seeds)],
        "lanes": [(None, seeds)],
        "1 thread": [(1, seeds)],
        "split": [(1, seeds[k:k + per]) for k in range(0, runs, per)],
        "per core": [(1, list(range(1 + k * runs, 1 + (k + 1) * runs))) for k in range(n_cores)],
    }


SPIN = "import os\nos.nice(19)\nwhile True:\n    pass\n"


def run_layout(preset: str, procs, pythonpath: Path | None = None, awake: int = 0, lanes: bool = False,
               launches: bool = False) -> dict:
    """Start every process of a layout at once (pythonpath: the pyclog they import; awake: busy loops at nice 19
    beside them; lanes: the batch in lanes, else on one engine; launches: the kernels launched one by one,
    PYCLOG_STEP_WORKERS=0); wall time until the last ends."""
    spinners = [subprocess.Popen([sys.executable, "-c", SPIN]) for _ in range(awake)]
    try:
        return _run_layout(preset, procs, pythonpath, lanes, launches)
    finally:
        for s in spinners:
            s.kill()
            s.wait()


def _run_layout(preset: str, procs, pythonpath: Path | None, lanes: bool, launches: bool) -> dict:
    # each process imports the pyclog of its root alone: PYTHONPATH names it, and the process starts in an
    # empty folder (`python -c` puts its working folder first on sys.path, before PYTHONPATH: started in
    # a checkout, a `before` process would import that checkout instead), and says which it imported
    root = (pythonpath or HERE).resolve()
    t0 = time.perf_counter()
    started = []
    with tempfile.TemporaryDirectory() as elsewhere:
        for threads, seeds in procs:
            env = dict(os.environ)
            env.pop("POCL_MAX_PTHREAD_COUNT", None)
            env.pop("PYCLOG_LANES", None)
            env.pop("PYCLOG_STEP_WORKERS", None)
            if launches:
                env["PYCLOG_STEP_WORKERS"] = "0"
            if not lanes:
                env["PYCLOG_LANES"] = "1"
            if threads:
                env["POCL_MAX_PTHREAD_COUNT"] = str(threads)
            env["PYTHONPATH"] = str(root)
            started.append((seeds, subprocess.Popen([sys.executable, "-c", CHILD, preset, json.dumps(seeds)], env=env,
                                                    cwd=elsewhere, stdout=subprocess.PIPE, text=True)))
        avalanches = {}
        for seeds, proc in started:
            out, _ = proc.communicate()
            if proc.returncode:
                sys.exit(f"a run process failed (exit {proc.returncode}, seeds {seeds[0]}-{seeds[-1]})")
            told = json.loads(out)
            if not Path(told["pyclog"]).resolve().is_relative_to(root):
                sys.exit(f"a run process imported {told['pyclog']}, not the pyclog of {root}")
            avalanches.update(zip(seeds, told["avalanches"], strict=True))
    wall = time.perf_counter() - t0
    return {"wall_s": wall, "runs": len(avalanches), "runs_per_hour": 3600 * len(avalanches) / wall,
            "avalanches": avalanches}


CAMPAIGN = """[campaign]
name = "cpu-workers"
scene = "preset:{preset}"
seeds = {seeds}
first_seed = 1
batch = {batch}
"""


def run_campaign_layout(preset: str, seeds: int, batch: int, executor: str, folder: Path) -> dict:
    """`pyclog campaign` of `seeds` seeds in batches of `batch`, into a new store in folder: wall time, avalanches."""
    from pyclog.results.campaign_store import read_campaign

    folder.mkdir(parents=True, exist_ok=True)
    spec, store = folder / "campaign.toml", folder / f"{executor}.h5"
    spec.write_text(CAMPAIGN.format(preset=preset, seeds=seeds, batch=batch))
    store.unlink(missing_ok=True)
    pyclog = Path(sys.executable).parent / "pyclog"
    command = [str(pyclog), "campaign", str(spec), "--out", str(store), "--executor", executor, "--quiet", "--yes"]
    t0 = time.perf_counter()
    done = subprocess.run(command, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if done.returncode:
        sys.exit(f"{' '.join(command)} failed (exit {done.returncode}):\n{done.stderr[-2000:]}")
    avalanches = {int(r["seed"]): int(r["avalanche_size"]) for r in read_campaign(store)}
    return {"wall_s": wall, "runs": len(avalanches), "runs_per_hour": 3600 * len(avalanches) / wall,
            "avalanches": avalanches}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--preset", default="small")
    ap.add_argument("--runs", type=int, default=16, help="replicas per batch (default 16)")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--before", type=Path, help="a checkout of another pyclog version, run as `threads` is")
    ap.add_argument("--awake", action="store_true", help="add `threads, awake`: every core kept from idling (a diagnosis)")
    ap.add_argument("--campaign", type=int, default=0, metavar="SEEDS",
                    help="also run a campaign of this many seeds with the local and dask-local executors (0: not)")
    ap.add_argument("--layouts", nargs="+", help="run only these layouts (names as printed; default all); "
                    "`threads` is always run, as the reference")
    ap.add_argument("--json", type=Path)
    a = ap.parse_args(argv)
    if a.runs < 1 or a.rounds < 1:
        ap.error("--runs and --rounds must be at least 1")
    if a.before and not (a.before / "pyclog" / "__init__.py").is_file():
        ap.error(f"--before {a.before}: no pyclog package there (pyclog/__init__.py)")
    n_cores = usable_cores()
    plan = layouts(a.runs, n_cores)
    if a.before:
        plan["before"] = plan["threads"]
    if a.awake:
        plan["threads, awake"] = plan["threads"]
    if a.campaign:
        plan["campaign, local"] = [(None, list(range(1, a.campaign + 1)))]
        plan["campaign, dask-local"] = [(1, list(range(1, a.campaign + 1)))] * n_cores
    if a.layouts:
        unknown = sorted(set(a.layouts) - set(plan))
        if unknown:
            ap.error(f"--layouts: unknown {unknown}; with these options: {list(plan)}")
        plan = {k: v for k, v in plan.items() if k == "threads" or k in a.layouts}
    where = machine()
    print(f"# {where['cpu']}, {n_cores} cores, load average {where['load_average']} at the start, {where['date_utc']} UTC")
    print(f"# command: python bench/cpu_workers.py {shlex.join(argv if argv is not None else sys.argv[1:])}")
    rows = {name: [] for name in plan}
    for r in range(a.rounds):
        for name in (list(plan) if r % 2 == 0 else list(plan)[::-1]):
            if name.startswith("campaign, "):
                with tempfile.TemporaryDirectory() as tmp:
                    row = run_campaign_layout(a.preset, a.campaign, a.runs, name.split(", ")[1], Path(tmp))
            else:
                row = run_layout(a.preset, plan[name], a.before if name == "before" else None,
                                 n_cores if name == "threads, awake" else 0, lanes=name == "lanes",
                                 launches=name == "launches")
            rows[name].append(row)
            print(f"round {r + 1}: {name:14s} {len(plan[name])} process(es), {row['runs']} runs in {row['wall_s']:.1f} s: "
                  f"{row['runs_per_hour']:.0f} runs/h", flush=True)
    common = sorted(set.intersection(*(set(rows[n][0]["avalanches"]) for n in plan)))
    same = all(row["avalanches"][s] == rows["threads"][0]["avalanches"][s] for n in plan for row in rows[n] for s in common)
    base = statistics.median(x["runs_per_hour"] for x in rows["threads"])
    print(f"\n{a.preset}, {a.runs} replicas a batch, medians over {a.rounds} round(s):")
    print("| layout | processes x PoCL threads | runs | runs/h | vs threads |\n|---|---|---|---|---|")
    summary = {}
    for name, procs in plan.items():
        med = statistics.median(x["runs_per_hour"] for x in rows[name])
        threads = procs[0][0] or n_cores
        print(f"| {name} | {len(procs)} x {threads} | {rows[name][0]['runs']} | {med:.0f} | {med / base:.2f}x |")
        summary[name] = {"pyclog": str(a.before) if name == "before" else "this checkout", "processes": len(procs),
                         "threads": threads, "runs": rows[name][0]["runs"],
                         "runs_per_hour_median": med, "rounds": rows[name]}
    print(f"seeds run by every layout: {len(common)}; their avalanches the same in every layout and round: {same}")
    print(f"load average at the end: {machine()['load_average']}")
    if a.json:
        a.json.write_text(json.dumps({"machine": where, "preset": a.preset, "runs": a.runs, "rounds": a.rounds,
                                      "cores": n_cores, "layouts": summary, "same_avalanches": same}, indent=1) + "\n")
        print(f"wrote {a.json}")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
