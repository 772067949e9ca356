#!/usr/bin/env python3
"""What a checkpoint of a batch costs: size, device read, file write, read and restore, and the check
that the restored batch goes on bitwise.

    .venv/bin/python bench/checkpoint_cost.py [--preset default] [--replicas 8] [--steps 2000] [--device SPEC]

Builds a batch of R replicas of the preset, runs it `--steps` steps (into the fill, where the grains
touch), then times Simulation.checkpoint_state (the device read), checkpoint.write (npz, fsync,
rename) into a temporary folder, checkpoint.read and restore_state on a fresh Simulation; both
batches then run 200 more steps and their states are compared bit for bit. Prints one line per
figure, with the machine's load average (the figures are wall times).
"""

from __future__ import annotations

import argparse
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from pyclog.core.device import device_label
from pyclog.core.engine import Simulation
from pyclog.hopper import checkpoint as ck
from pyclog.hopper import presets
from pyclog.hopper.fill import build_scene


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--preset", default="default")
    ap.add_argument("--replicas", type=int, default=8)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--device")
    args = ap.parse_args()
    cfg = presets.get(args.preset)
    scene = build_scene(cfg, range(1, args.replicas + 1))
    sim = Simulation(scene, device=args.device)
    sim.step(args.steps)
    print(f"# {args.preset} x {args.replicas} replicas = {sim.n:,} grains, {sim.precision}, {device_label(sim.device)}; "
          f"load average {' '.join(f'{x:.1f}' for x in os.getloadavg())}")
    t = time.perf_counter()
    state = sim.checkpoint_state()
    t_state = time.perf_counter() - t
    with tempfile.TemporaryDirectory() as folder:
        path = Path(folder) / "batch.ckpt"
        t = time.perf_counter()
        ck.write(path, {"tag": {"format": ck.FORMAT}}, state)
        t_write = time.perf_counter() - t
        size = path.stat().st_size
        t = time.perf_counter()
        _, back = ck.read(path)
        t_read = time.perf_counter() - t
    other = Simulation(scene, device=args.device)
    t = time.perf_counter()
    other.restore_state(back)
    t_restore = time.perf_counter() - t
    sim.step(200)
    other.step(200)
    a, b = sim.checkpoint_state(), other.checkpoint_state()
    same = all(np.asarray(a[k]).tobytes() == np.asarray(b[k]).tobytes() for k in a)
    print(f"file size        {size / 2**20:10.2f} MiB  ({size / sim.n:,.0f} bytes per grain; neighbour capacity {sim.nb_cap})")
    print(f"checkpoint_state {t_state * 1e3:10.1f} ms   (reading the device)")
    print(f"write            {t_write * 1e3:10.1f} ms   (npz, fsync, rename)")
    print(f"read             {t_read * 1e3:10.1f} ms")
    print(f"restore_state    {t_restore * 1e3:10.1f} ms")
    print(f"bitwise after 200 more steps: {'yes' if same else 'NO'}")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
