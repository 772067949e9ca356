"""A slice of the paper's figure 5 sized to a time budget on one device (`scripts/paper-fig5`).

The paper's figure 5 is <s>(D) of the flat hopper at N = 5000 (campaign preset paper-fig5: D = 3 ...
4 d, 10,000 seeds each). A slice keeps the paper's scene and outlets and takes as many seeds per
outlet as the budget allows: the seconds per step of batches of 1, 2, 4 ... replicas are measured on
the device (a short fill after a warm-up), each run is given its typical length (pyclog.hopper.estimate:
the fill, then the Beverloo time of the typical avalanche), and the seeds are what fits (the first
outlets only, when not one seed of each fits: the paper's runs are 2e6 steps of fill alone). The runs go
into a campaign store (the same layout as `pyclog campaign`), so `pyclog analyze STORE` reads them and a
later call with a larger budget adds seeds to the same store (the seeds run from first_seed on).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from pyclog.errors import PyclogError

OUTLETS = ("3 d", "3.25 d", "3.5 d", "3.75 d", "4 d")
SCENE = "preset:paper-flat-D3"


@dataclass(frozen=True)
class SlicePlan:
    outlets: tuple  # the outlets that fit (the first ones of those asked for)
    seeds_per_outlet: int
    batch: int  # replicas per batch
    s_per_step: float  # of a batch of `batch` replicas, measured
    run_steps: float  # typical steps of a run (the longest of the outlets')
    estimate_s: float  # device seconds of the whole slice


def campaign_of(seeds: int, batch: int, outlets=OUTLETS, scene: str = SCENE, changes: dict | None = None,
                first_seed: int = 1):
    """The slice as a Campaign (pyclog.results.campaign): the paper-fig5 grid, `seeds` seeds per outlet."""
    from pyclog.results.campaign import load_dict

    raw = {"campaign": {"name": "paper-fig5-slice", "scene": scene, "seeds": int(seeds), "first_seed": int(first_seed),
                        "batch": int(batch), "grid": {"hopper.outlet": list(outlets)}},
           "executor": {"kind": "local"}}
    if changes:
        raw["campaign"]["set"] = dict(changes)
    return load_dict(raw, repr(raw))


def measure_batch(cfg, replicas: int, device=None, steps: int = 200) -> float:
    """Seconds per step of a batch of `replicas` replicas of cfg filling, after 20 warm-up steps."""
    from pyclog.core.engine import Simulation
    from pyclog.hopper.fill import build_scene

    sim = Simulation(build_scene(cfg, list(range(1, replicas + 1))), device=device)
    sim.step(20)
    sim.finish()
    t0 = time.perf_counter()
    sim.step(steps)
    sim.finish()
    return (time.perf_counter() - t0) / steps


def plan(budget_s: float, outlets=OUTLETS, scene: str = SCENE, changes: dict | None = None, device=None,
         max_batch: int = 64, probe_steps: int = 200, max_seeds: int | None = None) -> SlicePlan | None:
    """The most seeds per outlet that fit budget_s on the device. Batches of 1, 2, 4, ... max_batch
    replicas are timed (a GPU's step costs nearly the same for 1 and 64 replicas, so the batch matters);
    a batch of b replicas runs its typical steps at its measured rate, and an outlet's seeds run in
    ceil(seeds / b) batches, one outlet after the other (a batch holds one scene). When not even one seed
    of every outlet fits, the first outlets that do; None when not even one run fits."""
    from pyclog.hopper.estimate import run_model

    probe = campaign_of(1, 1, outlets, scene, changes)
    cfg = probe.configs[0]
    steps = max(run_model(c).typical_steps for c in probe.configs)
    sizes = sorted({min(2**k, max_batch) for k in range(max_batch.bit_length() + 1)})
    rate = {b: measure_batch(cfg, b, device, probe_steps) for b in sizes}
    for k in range(len(outlets), 0, -1):
        best = None
        for b in sizes:
            batches = int(budget_s // (k * steps * rate[b]))  # per outlet
            seeds = min(batches * b, max_seeds or batches * b)
            if seeds >= 1 and (best is None or seeds > best.seeds_per_outlet):
                cost = k * -(-seeds // b) * steps * rate[b]
                best = SlicePlan(tuple(outlets[:k]), seeds, min(b, seeds), rate[b], steps, cost)
        if best is not None:
            return best
    return None


def run_slice(out, budget_s: float, outlets=OUTLETS, scene: str = SCENE, changes: dict | None = None, device=None,
              max_batch: int = 64, seeds: int | None = None, log=None) -> dict:
    """Plan the slice (unless seeds is given), run it into the store at out; returns the plan and the
    campaign summary."""
    from pyclog.results.campaign import run_campaign
    from pyclog.results.executors import make_executor

    if seeds is None:
        p = plan(budget_s, outlets, scene, changes, device, max_batch)
        if p is None:
            raise PyclogError(f"not even one run of the first outlet fits {budget_s:.0f} s on this device "
                              "(give a larger --budget, or --seeds to run anyway)")
        seeds, batch, outlets = p.seeds_per_outlet, p.batch, list(p.outlets)
        if log:
            log(f"plan: {seeds} seeds per outlet x {len(outlets)} outlets ({', '.join(outlets)}) in batches of "
                f"{batch}: {p.s_per_step * 1e3:.3g} ms/step, {p.run_steps:.3g} steps a run, about "
                f"{p.estimate_s:.0f} s in all (budget {budget_s:.0f} s)")
        planned = {**p.__dict__, "outlets": list(p.outlets)}
    else:
        batch, planned = min(seeds, max_batch), None
    campaign = campaign_of(seeds, batch, outlets, scene, changes)
    t0 = time.perf_counter()
    summary = run_campaign(campaign, out, make_executor({"kind": "local"}, device=device), log=log)
    return {"plan": planned, "seeds_per_outlet": seeds, "batch": batch, "outlets": list(outlets),
            "wall_s": time.perf_counter() - t0, **summary}
