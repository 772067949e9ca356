"""What compiling only the features a scene needs buys, and what a build costs with each cache.

Step cost: the same scene run with its own build (Features.of(scene)) and with everything compiled
in (Features.everything(precision)), timed alternately several times in one process so that both
see the same machine load; the best time of each gives the speed-up, the paired ratios its noise.

Build cost: a fresh Python process per case, timing (a) the program build (clBuildProgram through
pyopencl) and (b) the first Simulation and its first two steps (PoCL generates the machine code of
each kernel at its first launch), then (c) a second Simulation with the same features in the same
process (pyclog's in-process program cache). Cases: no cache at all (POCL_KERNEL_CACHE=0 and
PYOPENCL_NO_CACHE=1), PoCL's cache cold (an empty POCL_CACHE_DIR) and warm (the same directory
again), and warm with PYOPENCL_NO_CACHE=1 (pyopencl skips its own disk cache on PoCL and NVIDIA
anyway: it leaves caching to the driver, see pyopencl.characterize.has_src_build_cache).
"""

from __future__ import annotations

import json
import os
import statistics
import subprocess
import sys
import tempfile
import time

from pyclog.bench import packed_bed
from pyclog.core.engine import Simulation
from pyclog.core.features import Features
from pyclog.core.materials import Material


def _timed_steps(sim, steps):
    sim.finish()
    t0 = time.perf_counter()
    sim.step(steps)
    sim.finish()
    return (time.perf_counter() - t0) / steps


def compare(scene, precision: str, steps: int = 300, repeats: int = 3, device=None) -> dict:
    """Particle-steps per second of the scene's own build against Features.everything(), timed
    alternately; the best of the repeats of each (least disturbed by other jobs) gives the
    speed-up, the median and range of the paired ratios show the noise."""
    own = Simulation(scene, device=device, precision=precision)
    every = Simulation(scene, device=device, precision=precision,
                       features=Features.everything(precision, attractive=scene.normal_force == "attractive"))
    own.step(20)
    every.step(20)
    t_own, t_all = [], []
    for _ in range(repeats):
        t_own.append(_timed_steps(own, steps))
        t_all.append(_timed_steps(every, steps))
    n = scene.n_grains
    a, b = min(t_own), min(t_all)
    ratios = [y / x for x, y in zip(t_own, t_all, strict=True)]
    return {"precision": precision, "n_grains": n, "features": _describe(own.features),
            "pss_specialized": n / a, "pss_everything": n / b, "speedup": b / a,
            "speedup_median": statistics.median(ratios), "speedup_min": min(ratios), "speedup_max": max(ratios),
            "repeats": repeats, "steps": steps}


def _describe(f: Features) -> str:
    on = [k for k in ("friction", "damping") if getattr(f, k)] + list(f.walls)
    return "+".join(on) or "none"


def settled_hopper_scene(cfg, seed: int = 1, device=None):
    """A settled packing of the hopper of cfg (plate closed) as a Scene, from one fill-only run."""
    from pyclog.hopper.fill import build_scene
    from pyclog.hopper.protocol import Hooks, run_batch

    class Keep(Hooks):
        def opened(self, sim, replica, seed_):
            self.x, self.v, self.on = sim.positions(), sim.velocities(), sim.active()

    keep = Keep()
    closed = cfg.with_changes({"protocol.open_plate": False, "protocol.max_discharge_time": 1e-6})
    run_batch(closed, [seed], device=device, hooks=keep)
    scene = build_scene(cfg, [seed])
    on = keep.on
    return scene.replace(positions=keep.x[on], velocities=keep.v[on], radii=scene.radii[on], replica=None,
                         material=None, masses=None, n_replicas=1)


def step_cost_table(hopper_cfg, n_bed: int = 2000, steps: int = 300, repeats: int = 3, precisions=("float64", "float32"),
                    device=None) -> list[dict]:
    rows = []
    glass = Material()
    cases = [
        ("packed bed, mu = 0.2, e = 0.8 (walls: planes only)", packed_bed(n_bed, material=glass)),
        ("packed bed, mu = 0 (no tangential history, no rotation)",
         packed_bed(n_bed, material=Material(friction=0.0))),
        ("packed bed, mu = 0, e = 1 (no friction, no damping)",
         packed_bed(n_bed, material=Material(friction=0.0, restitution=1.0))),
    ]
    if hopper_cfg is not None:
        cases.append((f"settled flat hopper ({hopper_cfg['grains']['count']} grains, no cone, no plane)",
                      settled_hopper_scene(hopper_cfg, device=device)))
    for name, scene in cases:
        for p in precisions:
            r = compare(scene, p, steps=steps, repeats=repeats, device=device)
            r["case"] = name
            rows.append(r)
    return rows


_BUILD_SCRIPT = r"""
import json, sys, time
t0 = time.perf_counter()
from pyclog.core import device as devmod
from pyclog.core.engine import Simulation
from pyclog.core.features import Features
from pyclog.hopper.presets import get
from pyclog.hopper.fill import build_scene
t_import = time.perf_counter() - t0
which = sys.argv[1]
scene = build_scene(get("default"), [1])
dev = devmod.select_device()
feats = Features.of(scene, "float64") if which == "specialized" else Features.everything("float64")
t0 = time.perf_counter()
devmod.build_program(dev, feats)
t_build = time.perf_counter() - t0
t0 = time.perf_counter()
sim = Simulation(scene, device=dev, features=feats)
sim.step(2)
sim.finish()
t_first = time.perf_counter() - t0
t0 = time.perf_counter()
sim2 = Simulation(scene, device=dev, features=feats)
sim2.step(2)
sim2.finish()
t_second = time.perf_counter() - t0
print(json.dumps({"import_s": t_import, "build_s": t_build, "first_sim_s": t_first, "second_sim_s": t_second}))
"""


def _build_once(which: str, env: dict) -> dict:
    full = dict(os.environ)
    for k in ("POCL_KERNEL_CACHE", "PYOPENCL_NO_CACHE", "POCL_CACHE_DIR"):
        full.pop(k, None)
    full.update(env)
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", _BUILD_SCRIPT, which], env=full, capture_output=True, text=True, timeout=600)
    if out.returncode != 0:
        raise RuntimeError(f"build timing failed ({env}): {out.stderr[-2000:]}")
    r = json.loads(out.stdout.strip().splitlines()[-1])
    r["process_s"] = time.perf_counter() - t0
    return r


def build_cost_table(quick: bool = False) -> list[dict]:
    rows = []
    for which in ("specialized", "everything"):
        cache = tempfile.mkdtemp(prefix="pyclog-pocl-cache-")
        cases = [("no cache (POCL_KERNEL_CACHE=0, PYOPENCL_NO_CACHE=1)", {"POCL_KERNEL_CACHE": "0", "PYOPENCL_NO_CACHE": "1"}),
                 ("PoCL cache, cold (empty POCL_CACHE_DIR)", {"POCL_CACHE_DIR": cache}),
                 ("PoCL cache, warm", {"POCL_CACHE_DIR": cache}),
                 ("PoCL cache warm, PYOPENCL_NO_CACHE=1", {"POCL_CACHE_DIR": cache, "PYOPENCL_NO_CACHE": "1"})]
        if quick:
            cases = cases[1:3]
        for name, env in cases:
            r = _build_once(which, env)
            r.update({"features": which, "case": name})
            rows.append(r)
    return rows


