"""Neighbour-list skin against cost per step: the trade between builds and longer lists, per phase.

    python bench/skin.py [--preset small] [--replicas 16] [--skins 0.05 0.1 0.2 0.3] [--fill-steps 3000]
                         [--discharge-steps 3000] [--rounds 1] [--json docs/bench/skin-cpu.json]

No result depends on the skin (a test holds a run bitwise to one with another skin: every touching pair
is listed whatever the skin, and listed pairs that do not touch add nothing), so it is a speed setting
alone. For each skin (in grain diameters) a batch of R replicas of the preset fills for --fill-steps
steps (grains falling: frequent builds), then opens every outlet and discharges for --discharge-steps;
printed per phase: steps per build, device time per step (OpenCL profiling events: the sum over
kernels, which a loaded machine inflates less than wall time) and its part in the builds. With
--rounds K the sweep is repeated K times, the skins in reverse order every other round (so that a drift
of the machine's speed does not favour one end), and each skin's median over the rounds is printed
beside the default's (0.1 d).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from pyclog.bench import machine
from pyclog.core.engine import Simulation
from pyclog.core.profile import StepProfile


def sweep(preset: str, replicas: int, skins, fill_steps: int, discharge_steps: int, device=None) -> list[dict]:
    from pyclog.hopper import presets
    from pyclog.hopper.fill import build_scene
    from pyclog.hopper.geometry import PLATE

    cfg = presets.get(preset)
    rows = []
    for skin in skins:
        scene = build_scene(cfg.with_changes({"numerics.skin": f"{skin} d"}), list(range(1, replicas + 1)))
        prof = StepProfile()
        sim = Simulation(scene, device=device, profile=prof)
        prof.phase = "warm-up"
        sim.step(100)
        prof.phase = "fill"
        sim.step(fill_steps)
        sim.set_wall(PLATE, False)
        prof.phase = "discharge"
        sim.step(discharge_steps)
        sim.finish()
        s = prof.summary()
        row = {"skin_d": skin}
        for phase in ("fill", "discharge"):
            p = s[phase]
            build = sum(p["kernels"][k]["s"] for k in ("bin_grains", "build_neighbours") if k in p["kernels"])
            row[phase] = {"steps_per_build": p["steps_per_rebuild"], "device_s_per_step": p["device_s"] / p["steps"],
                          "build_share": build / p["device_s"], "wall_s_per_step": p["wall_s"] / p["steps"]}
        rows.append(row)
        print(f"skin {skin:5.2f} d  " + "  ".join(
            f"{ph}: a build every {row[ph]['steps_per_build'] or float('inf'):6.1f} steps, device "
            f"{row[ph]['device_s_per_step'] * 1e6:8.1f} us/step ({100 * row[ph]['build_share']:4.1f} % builds)"
            for ph in ("fill", "discharge")), flush=True)
    return rows


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--preset", default="small")
    ap.add_argument("--replicas", type=int, default=16)
    ap.add_argument("--skins", type=float, nargs="+", default=[0.05, 0.1, 0.2, 0.3])
    ap.add_argument("--fill-steps", type=int, default=3000)
    ap.add_argument("--discharge-steps", type=int, default=3000)
    ap.add_argument("--rounds", type=int, default=1, help="repeat the sweep, alternating the skins' order")
    ap.add_argument("--json")
    a = ap.parse_args(argv)
    if a.rounds < 1:
        ap.error(f"--rounds {a.rounds}: at least 1")
    where = machine()
    print(f"pyclog skin sweep: {a.preset} x {a.replicas}; {where['cpu']}, load average {where['load_average']}, "
          f"{where['date_utc']} UTC\ncommand: python bench/skin.py {' '.join(argv if argv is not None else sys.argv[1:])}")
    rounds = []
    for k in range(a.rounds):
        order = a.skins if k % 2 == 0 else a.skins[::-1]
        rounds.append(sweep(a.preset, a.replicas, order, a.fill_steps, a.discharge_steps))
    rows = rounds[0]
    medians = summary(rounds, a.skins) if a.rounds > 1 else None
    print(f"load average at the end: {machine()['load_average']}")
    if a.json:
        Path(a.json).write_text(json.dumps({"machine": where, "rows": rows, "rounds": rounds, "medians": medians}, indent=1))
    return 0


def summary(rounds, skins, default=0.1) -> list[dict]:
    """Per skin and phase, the median device time per step over the rounds, and its ratio to the default skin's."""
    import statistics

    out = []
    for skin in skins:
        row = {"skin_d": skin}
        for ph in ("fill", "discharge"):
            times = [next(r for r in rnd if r["skin_d"] == skin)[ph]["device_s_per_step"] for rnd in rounds]
            row[ph] = {"median_device_s_per_step": statistics.median(times), "min": min(times), "max": max(times)}
        out.append(row)
    base = next((r for r in out if r["skin_d"] == default), None)
    print(f"medians over {len(rounds)} rounds (device us per step; x: against skin {default} d):")
    for r in out:
        print(f"skin {r['skin_d']:5.2f} d  " + "  ".join(
            f"{ph}: {r[ph]['median_device_s_per_step'] * 1e6:8.1f} ({r[ph]['min'] * 1e6:.0f}-{r[ph]['max'] * 1e6:.0f})"
            + (f" x{r[ph]['median_device_s_per_step'] / base[ph]['median_device_s_per_step']:.3f}" if base else "")
            for ph in ("fill", "discharge")))
    return out


if __name__ == "__main__":
    raise SystemExit(main())
