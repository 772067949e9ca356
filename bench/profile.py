"""Where pyclog's time goes: device time per kernel and per phase, over whole hopper runs and a packed bed.

    python bench/profile.py [--preset small] [--replicas 16] [--bed 5000] [--bed-steps 2000]
                            [--precision float64] [--json docs/bench/profile-cpu.json]

Two profiles (pyclog.core.profile: OpenCL profiling events on every launch, collected once per block
of steps, so the step loop is not slowed by them):

1. whole runs of a hopper preset (default `small`) in one batch of R replicas (default 16, seeds 1..R),
   to the first clog or censoring, with the phases "fill" (until the last replica opens its outlet)
   and "discharge" (after); per phase the steps, the neighbour-list builds (how often, and a build's
   own device time: the build kernels' time beyond their idle launches) and each kernel's share;
2. the paper's flat hopper (D0 = 15 d, D = 3 d, glass, dt = 5e-7 s) holding a lattice bed of --bed
   grains (the bed of bench/peers, pyclog alone: unsettled, gaps below 0.04 um), outlet open, timed
   for --bed-steps steps after 200 warm-up steps.

Shares of device time per kernel are what to compare across machines and loads; absolute times depend
on the load (printed with them: CPU, load average, date).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
import warnings
from pathlib import Path

import numpy as np

from pyclog.bench import machine
from pyclog.core.profile import StepProfile, format_summary


class PhaseHooks:
    """The protocol's hooks that name the profile's phase: fill until every replica has opened."""

    def __init__(self, profile: StepProfile, replicas: int):
        from pyclog.hopper.protocol import Hooks

        self.base = Hooks()
        self.profile, self.left = profile, replicas
        profile.phase = "fill"

    def every(self, sim, step, seeds):
        pass

    def opened(self, sim, replica, seed):
        self.left -= 1
        if self.left == 0:
            self.profile.phase = "discharge"

    def ended(self, sim, replica, result):
        pass


def profile_runs(preset: str, replicas: int, precision: str | None = None, device=None) -> dict:
    from pyclog.hopper import presets
    from pyclog.hopper.protocol import run_batch

    cfg = presets.get(preset)
    if precision:
        cfg = cfg.with_changes({"numerics.precision": precision})
    prof = StepProfile()
    t0 = time.perf_counter()
    results = run_batch(cfg, list(range(1, replicas + 1)), device=device, hooks=PhaseHooks(prof, replicas),
                        snapshot_every=0, profile=prof)
    wall = time.perf_counter() - t0
    return {"what": f"{preset} x {replicas}", "wall_s": wall, "runs_per_hour": 3600 * replicas / wall,
            "avalanches": [r.avalanche_size for r in results], "steps": max(r.steps for r in results),
            "profile": prof.summary()}


def profile_bed(n: int, steps: int, precision: str = "float64", device=None, warmup: int = 200) -> dict:
    sys.path.insert(0, str(Path(__file__).parent / "peers"))
    from liggghts_vs_pyclog import hopper_config, lattice_bed

    from pyclog.core.engine import Simulation
    from pyclog.hopper.fill import scene_of_grains
    from pyclog.hopper.geometry import PLATE

    cfg = hopper_config(n).with_changes({"numerics.precision": precision})
    pos = lattice_bed(cfg)
    zero = np.zeros_like(pos)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        prof = StepProfile()
        sim = Simulation(scene_of_grains(cfg, [(pos, np.full(len(pos), cfg.d), zero, zero)]), device=device,
                         profile=prof)
    sim.set_wall(PLATE, False)
    prof.phase = "warm-up"
    sim.step(warmup)
    sim.finish()
    prof.phase = "bed"
    t1 = time.perf_counter()
    sim.step(steps)
    sim.finish()
    s = (time.perf_counter() - t1) / steps
    summary = prof.summary()
    summary.pop("total")
    summary.pop("warm-up")
    return {"what": f"paper flat hopper bed, N = {n}", "s_per_step": s, "particle_steps_per_s": n / s,
            "profile": summary}


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--replicas", type=int, default=16)
    ap.add_argument("--bed", type=int, default=5000, help="grains of the paper bed (0: skip)")
    ap.add_argument("--bed-steps", type=int, default=2000)
    ap.add_argument("--precision", default="float64")
    ap.add_argument("--device")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    from pyclog.core.device import device_label, select_device

    dev = select_device(a.device)
    where = machine()
    head = (f"pyclog profile: {device_label(dev)}, {a.precision}\n{where['cpu']} ({where['cores']} cores), load average "
            f"{where['load_average']} at the start, {where['date_utc']} UTC\n"
            f"command: python bench/profile.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    print(head, flush=True)
    out = {"machine": where, "device": device_label(dev), "precision": a.precision, "rows": []}
    if a.replicas:
        row = profile_runs(a.preset, a.replicas, a.precision, dev)
        out["rows"].append(row)
        print(f"\n== whole runs: {row['what']}: {row['wall_s']:.1f} s wall, {row['runs_per_hour']:.0f} runs/h, "
              f"{row['steps']} steps, avalanches {row['avalanches']}")
        print(format_summary(row["profile"]), flush=True)
    if a.bed:
        row = profile_bed(a.bed, a.bed_steps, a.precision, dev)
        out["rows"].append(row)
        print(f"\n== {row['what']}: {row['s_per_step']:.3e} s/step, {row['particle_steps_per_s']:.3g} particle-steps/s")
        print(format_summary(row["profile"]), flush=True)
    out["load_average_end"] = machine()["load_average"]
    print(f"\nload average at the end: {out['load_average_end']}")
    if a.json:
        Path(a.json).write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
