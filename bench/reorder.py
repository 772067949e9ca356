"""Particle-steps per second with the grains reordered in memory by cell, and without.

    python bench/reorder.py [--sizes 5000 20000 100000] [--precisions float64 float32]
                            [--seconds 4] [--json docs/bench/reorder-cpu.json]
    python bench/reorder.py --hopper paper-flat-D3 --replicas 1 4 [--every 0 5 20 100]
                            [--warmup 2000] [--steps 2000] [--json ...]

The bed is `pyclog bench`'s packed bed near the lattice (jitter 1e-4 d, about half its neighbour pairs
touching at the start, pyclog.bench.packed_bed) in two memory orders before any reordering: the lattice's own (x fastest,
then y, then z: already the cell order, as a fill that places grains layer by layer nearly is) and
shuffled (the grain ids in random order, as in a bed whose grains have mixed). Each is timed with
reorder_every = 0 (never) and the default (the engine reorders at the first step, then every
REORDER_EVERY builds). Also printed: the wall time of the first reordering (Simulation.reorder(),
from the scene's order to the cells'; about 1-4 steps' worth).

--hopper: a hopper preset's fill instead (R replicas, grains placed at random in the fill region, so in
no cell order, then falling: frequent neighbour-list builds), timed after --warmup steps for each
reorder_every in --every; this is what the default REORDER_EVERY was chosen by.

Timings are wall time of the steps only (build and warm-up excluded), one run per row; the machine's
CPU, load average and date are printed with them and stored in the JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings

import numpy as np

from pyclog.bench import SCALING_JITTER, machine, packed_bed
from pyclog.core.device import device_label
from pyclog.core.engine import Simulation
from pyclog.core.memory_order import REORDER_EVERY
from pyclog.core.scene import Scene
from pyclog.errors import PrecisionWarning


def shuffled(scene: Scene, seed: int = 1) -> Scene:
    """The same bed with the grain ids in random order."""
    p = np.random.default_rng(seed).permutation(scene.n_grains)
    return scene.replace(**{k: getattr(scene, k)[p] for k in ("positions", "radii", "velocities", "angular_velocities",
                                                               "material", "replica", "masses")})


def time_steps(scene: Scene, precision: str, reorder_every: int, seconds: float, warmup: int = 20) -> dict:
    with warnings.catch_warnings():  # float32's warnings on static overlaps concern accuracy, not speed
        warnings.simplefilter("ignore", PrecisionWarning)
        sim = Simulation(scene, precision=precision, reorder_every=reorder_every)
    first_reorder_s = None
    if reorder_every:
        sim.reorder()  # the first launches of the permutation kernels compile them (PoCL)
        sim.restore_state(sim.checkpoint_state())  # back to the scene's order, to time a real reordering
        t0 = time.perf_counter()
        sim.reorder()
        first_reorder_s = time.perf_counter() - t0
    sim.step(warmup)
    sim.step(10)
    sim.finish()
    t0 = time.perf_counter()
    sim.step(10)
    sim.finish()
    probe = (time.perf_counter() - t0) / 10
    steps = int(min(max(seconds / probe, 20), 5000))
    rebuilds, reorders = sim.rebuilds, sim.reorders
    t0 = time.perf_counter()
    sim.step(steps)
    sim.finish()
    s_per_step = (time.perf_counter() - t0) / steps
    return {"device": device_label(sim.device), "steps": steps, "s_per_step": s_per_step,
            "particle_steps_per_s": sim.n / s_per_step, "rebuilds_timed": sim.rebuilds - rebuilds,
            "reorders_timed": sim.reorders - reorders, "first_reorder_s": first_reorder_s}


def hopper_rows(preset: str, replicas, precision: str | None, everies, warmup: int, steps: int) -> list[dict]:
    from pyclog.hopper import presets
    from pyclog.hopper.fill import build_scene

    cfg = presets.get(preset)
    if precision:
        cfg = cfg.with_changes({"numerics.precision": precision})
    rows = []
    for r in replicas:
        scene = build_scene(cfg, list(range(1, r + 1)))
        base = None
        for every in everies:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", PrecisionWarning)
                sim = Simulation(scene, reorder_every=every)
            sim.step(warmup)
            sim.finish()
            rebuilds, reorders = sim.rebuilds, sim.reorders
            t0 = time.perf_counter()
            sim.step(steps)
            sim.finish()
            s_per_step = (time.perf_counter() - t0) / steps
            row = {"scene": preset, "replicas": r, "n": sim.n, "precision": sim.precision, "reorder_every": every,
                   "warmup": warmup, "steps": steps, "s_per_step": s_per_step,
                   "particle_steps_per_s": sim.n / s_per_step, "rebuilds_timed": sim.rebuilds - rebuilds,
                   "reorders_timed": sim.reorders - reorders, "device": device_label(sim.device)}
            base = base or row["particle_steps_per_s"]
            row["vs_first"] = row["particle_steps_per_s"] / base
            rows.append(row)
            print(f"{preset} x {r} ({sim.n} grains, {sim.precision}) reorder_every {every:>4}: "
                  f"{row['particle_steps_per_s']:.3e} particle-steps/s ({row['vs_first']:.2f}x the first), "
                  f"{row['rebuilds_timed']} builds, {row['reorders_timed']} reorders", flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[5000, 20_000, 100_000])
    ap.add_argument("--precisions", nargs="+", default=["float64", "float32"])
    ap.add_argument("--seconds", type=float, default=4.0, help="timed wall time per row, s")
    ap.add_argument("--json", help="write the rows and the machine here")
    ap.add_argument("--hopper", help="time a hopper preset's fill instead of the packed beds")
    ap.add_argument("--replicas", type=int, nargs="+", default=[1])
    ap.add_argument("--every", type=int, nargs="+", default=[0, 5, 20, 100])
    ap.add_argument("--warmup", type=int, default=2000)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--precision", help="the hopper's precision (default: the preset's)")
    args = ap.parse_args(argv)
    where = machine()
    print(f"{where['cpu']} | load {where['load_average']} | {where['date_utc']} UTC | REORDER_EVERY = {REORDER_EVERY}")
    if args.hopper:
        rows = hopper_rows(args.hopper, args.replicas, args.precision, args.every, args.warmup, args.steps)
        return finish(args, argv, where, rows)
    print(f"{'N':>7} {'precision':>9} {'order':>9} {'off p-steps/s':>14} {'on p-steps/s':>13} {'on/off':>7} "
          f"{'1st reorder s':>13} {'rebuilds':>8}")
    rows = []
    for n in args.sizes:
        lattice = packed_bed(n, jitter=SCALING_JITTER)
        for order, scene in (("lattice", lattice), ("shuffled", shuffled(lattice))):
            for precision in args.precisions:
                off = time_steps(scene, precision, 0, args.seconds)
                on = time_steps(scene, precision, REORDER_EVERY, args.seconds)
                row = {"n": n, "precision": precision, "order": order, "off": off, "on": on,
                       "ratio": on["particle_steps_per_s"] / off["particle_steps_per_s"]}
                rows.append(row)
                print(f"{n:>7} {precision:>9} {order:>9} {off['particle_steps_per_s']:>14.3e} "
                      f"{on['particle_steps_per_s']:>13.3e} {row['ratio']:>7.2f} {on['first_reorder_s']:>13.3f} "
                      f"{on['rebuilds_timed']:>8}", flush=True)
    return finish(args, argv, where, rows)


def finish(args, argv, where, rows):
    where_end = machine()
    if args.json:
        with open(args.json, "w") as fh:
            json.dump({"command": "python bench/reorder.py " + " ".join(sys.argv[1:] if argv is None else argv), "machine": where,
                       "load_average_end": where_end["load_average"], "reorder_every": REORDER_EVERY, "rows": rows},
                      fh, indent=1)
    print(f"load at the end {where_end['load_average']}")


if __name__ == "__main__":
    main()
