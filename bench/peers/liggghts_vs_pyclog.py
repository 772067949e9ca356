"""pyclog and LIGGGHTS side by side on the same settled hopper bed: seconds per step, particle-steps/s.

    python bench/peers/liggghts_vs_pyclog.py [--quick] [--sizes 1000 5000 20000] [--steps 5000]
        [--settle 20000] [--ranks 1 2] [--precisions float64 mixed float32] [--replicas 4]
        [--lanes L] [--processes P] [--json results.json] [--workdir DIR]

The bed: the paper's flat hopper (data/presets/paper.toml: glass grains of d = 1 mm, E = 70 GPa,
nu = 0.25, e = 0.8, mu = 0.2, density 2500 kg/m^3; cylinder D0 = 15 d, outlet D = 3 d, dt = 5e-7 s)
holding N grains. N grains start on a simple-cubic lattice of spacing 1.00002 d (jitter < 1e-5 d, no
overlap) filling the cylinder from the floor up; LIGGGHTS lets them settle under gravity on a closed
floor for --settle steps (Hertz with tangential history, one MPI rank) and writes the bed. Both codes
then start from that bed (positions, velocities, angular velocities) in the same walls: the cylinder
(LIGGGHTS: an analytic `zcylinder` wall) and the flat bottom with the outlet open (LIGGGHTS: one mesh
wall, an annulus of 96 segments; pyclog: its analytic annulus, the plate disabled), and each is timed
for --steps steps after a warm-up (LIGGGHTS: its own "Loop time"; pyclog: wall-clock of Simulation.step
after the first launches compiled). The same neighbour skin (pyclog's 0.1 d) is given to both.
With --processes P each batch of --replicas copies also runs as P processes of one PoCL thread each,
the copies dealt out, timed together (their particle-steps per second summed): how `pyclog campaign
--executor dask-local` runs on a CPU. With --lanes L each batch also runs in L lanes of one process
(sub-devices of the CPU, one engine each, stepped side by side): how `pyclog run` and a campaign on
`local` run a batch on a CPU.

Nothing is installed: without `liggghts` or `mpirun` the script says how to get them and stops
(pyclog alone still runs with --pyclog-only). Timings are only comparable within one run on an
otherwise idle machine: LIGGGHTS on 2 ranks of a 2-core machine slows down many times when anything
else runs. The script records the CPU, the load average and the date with the figures.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
import warnings
from pathlib import Path

import numpy as np

from pyclog.bench import machine
from pyclog.core.constants import GRAVITY
from pyclog.core.engine import Simulation
from pyclog.hopper import presets
from pyclog.hopper.fill import scene_of_grains
from pyclog.hopper.geometry import PLATE

GET_PEERS = ("LIGGGHTS and MPI are not installed. On Debian/Ubuntu: `sudo apt-get install liggghts openmpi-bin` "
             "(LIGGGHTS 3.8, MPI-enabled); elsewhere build LIGGGHTS-PUBLIC from https://github.com/CFDEMproject/LIGGGHTS-PUBLIC. "
             "Or run pyclog alone with --pyclog-only.")


def hopper_config(n: int):
    """The paper's flat D = 3 d hopper (paper-flat-D3) with n grains."""
    return presets.get("paper-flat-D3").with_changes({"grains.count": int(n)})


def lattice_bed(cfg, seed: int = 0):
    """N grain centres on a simple-cubic lattice in the cylinder, from the floor up, m (no overlap).

    Spacing 1.00002 d, jitter below 1e-5 d per coordinate: gaps of at most 0.04 um, so even the top of
    a 20,000-grain column (137 layers) falls only ~5 um, about 1 ms, before the column rests (with
    2 um gaps, the N = 20,000 column was still falling at 3 cm/s after 20,000 steps)."""
    n, d = cfg["grains"]["count"], cfg.d
    r0 = 0.5 * cfg["hopper"]["diameter"]
    a = 1.00002 * d
    k = np.arange(-int(r0 / a) - 1, int(r0 / a) + 2)
    gx, gy = np.meshgrid(k * a, k * a, indexing="ij")
    inside = np.hypot(gx, gy) <= r0 - 0.51 * d
    layer = np.column_stack([gx[inside], gy[inside]])
    layers = math.ceil(n / len(layer))
    z = 0.5 * a + a * np.arange(layers)
    pos = np.column_stack([np.tile(layer, (layers, 1)), np.repeat(z, len(layer))])[:n]
    rng = np.random.default_rng(seed)
    return pos + rng.uniform(-0.9e-5, 0.9e-5, pos.shape) * d


# ---- LIGGGHTS -------------------------------------------------------------------------------

def _material_lines(cfg, skin):
    m = cfg["material"]
    return f"""atom_style granular
atom_modify map array
boundary f f f
newton off
communicate single vel yes
units si
hard_particles yes
read_data bed.data
neighbor {skin:.9g} bin
neigh_modify delay 0
fix m1 all property/global youngsModulus peratomtype {m['young']:.9g}
fix m2 all property/global poissonsRatio peratomtype {m['poisson']:.9g}
fix m3 all property/global coefficientRestitution peratomtypepair 1 {m['restitution']:.9g}
fix m4 all property/global coefficientFriction peratomtypepair 1 {m['friction']:.9g}
pair_style gran model hertz tangential history
pair_coeff * *
timestep {cfg['numerics']['dt']:.9g}
fix gravi all gravity {GRAVITY:.9g} vector 0.0 0.0 -1.0
fix cyl all wall/gran model hertz tangential history primitive type 1 zcylinder {0.5 * cfg['hopper']['diameter']:.9g} 0.0 0.0
fix integr all nve/sphere
thermo 1000
thermo_style custom step atoms ke
thermo_modify lost ignore norm no
"""


def write_data(path: Path, cfg, pos, vel, omega):
    """A LAMMPS/LIGGGHTS data file (atom_style granular: id type diameter density x y z)."""
    n, d, rho = len(pos), cfg.d, cfg["material"]["density"]
    r0 = 0.5 * cfg["hopper"]["diameter"]
    zmax = max(float(pos[:, 2].max()) + 2 * d, 0.05)
    lines = ["pyclog peer benchmark bed", "", f"{n} atoms", "1 atom types", "",
             f"{-r0 - d:.9g} {r0 + d:.9g} xlo xhi", f"{-r0 - d:.9g} {r0 + d:.9g} ylo yhi",
             f"{-4 * d:.9g} {zmax:.9g} zlo zhi", "", "Atoms", ""]
    lines += [f"{i + 1} 1 {d:.9g} {rho:.9g} {x:.17g} {y:.17g} {z:.17g}" for i, (x, y, z) in enumerate(pos)]
    lines += ["", "Velocities", ""]
    lines += [f"{i + 1} {v[0]:.17g} {v[1]:.17g} {v[2]:.17g} {w[0]:.17g} {w[1]:.17g} {w[2]:.17g}"
              for i, (v, w) in enumerate(zip(vel, omega, strict=True))]
    path.write_text("\n".join(lines) + "\n")


def write_annulus_stl(path: Path, r_in: float, r_out: float, segments: int = 96):
    """The flat hopper bottom with its outlet, z = 0, as an ASCII STL of 2 x segments triangles."""
    t = np.linspace(0, 2 * np.pi, segments + 1)
    out = ["solid bottom"]
    for k in range(segments):
        a_in, b_in = (r_in * np.cos(t[k]), r_in * np.sin(t[k])), (r_in * np.cos(t[k + 1]), r_in * np.sin(t[k + 1]))
        a_out, b_out = (r_out * np.cos(t[k]), r_out * np.sin(t[k])), (r_out * np.cos(t[k + 1]), r_out * np.sin(t[k + 1]))
        for tri in ((a_in, a_out, b_out), (a_in, b_out, b_in)):
            out += ["facet normal 0 0 1", "outer loop"]
            out += [f"vertex {p[0]:.9g} {p[1]:.9g} 0" for p in tri]
            out += ["endloop", "endfacet"]
    out.append("endsolid bottom")
    path.write_text("\n".join(out) + "\n")


def read_dump(path: Path):
    """(positions, velocities, angular velocities) sorted by id from a LIGGGHTS custom dump."""
    text = path.read_text().splitlines()
    head = next(i for i, line in enumerate(text) if line.startswith("ITEM: ATOMS"))
    cols = text[head].split()[2:]
    data = np.loadtxt(text[head + 1:], ndmin=2)
    data = data[np.argsort(data[:, cols.index("id")])]
    get = lambda *names: data[:, [cols.index(c) for c in names]]  # noqa: E731
    return get("x", "y", "z"), get("vx", "vy", "vz"), get("omegax", "omegay", "omegaz")


def _mpirun(ranks: int) -> list[str]:
    cmd = ["mpirun", "-np", str(ranks)]
    if hasattr(os, "geteuid") and os.geteuid() == 0:
        cmd.append("--allow-run-as-root")
    return cmd + ["--oversubscribe", "--bind-to", "none"] if ranks > 1 else cmd


def run_liggghts(workdir: Path, script: str, ranks: int, log: str) -> str:
    (workdir / f"{log}.in").write_text(script)
    # -screen none crashes LIGGGHTS 3.8's mesh reader (it prints to the missing screen): a file instead
    cmd = _mpirun(ranks) + ["liggghts", "-in", f"{log}.in", "-log", f"{log}.log", "-echo", "none", "-screen", f"{log}.screen"]
    proc = subprocess.run(cmd, cwd=workdir, capture_output=True, text=True)
    out = (workdir / f"{log}.log").read_text() if (workdir / f"{log}.log").exists() else ""
    if proc.returncode != 0 or "ERROR" in out:
        err = [line for line in (out + proc.stderr).splitlines() if "ERROR" in line or "error" in line.lower()]
        sys.exit(f"LIGGGHTS failed ({' '.join(cmd)}, in {workdir}):\n" + "\n".join(err[-10:] or (out + proc.stderr).splitlines()[-20:]))
    return out


def settle_with_liggghts(workdir: Path, cfg, steps: int, skin: float):
    """LIGGGHTS settles the lattice on a closed floor and writes the bed; returns (pos, vel, omega, s)."""
    pos = lattice_bed(cfg)
    write_data(workdir / "bed.data", cfg, pos, np.zeros_like(pos), np.zeros_like(pos))
    script = _material_lines(cfg, skin) + f"""fix floor all wall/gran model hertz tangential history primitive type 1 zplane 0.0
run {steps}
write_dump all custom bed.dump id x y z vx vy vz omegax omegay omegaz radius modify sort id
"""
    t0 = time.perf_counter()
    run_liggghts(workdir, script, 1, "settle")
    bed = read_dump(workdir / "bed.dump")
    write_data(workdir / "bed.data", cfg, *bed)
    return (*bed, time.perf_counter() - t0)


def time_liggghts(workdir: Path, cfg, steps: int, warmup: int, ranks: int, skin: float, repeat: int = 1) -> float:
    """Seconds per step of LIGGGHTS on the bed in bed.data, outlet open: the fastest of `repeat`
    consecutive runs of `steps` steps (its own Loop time)."""
    h = cfg["hopper"]
    write_annulus_stl(workdir / "bottom.stl", 0.5 * h["outlet"], 0.5 * h["diameter"])
    script = _material_lines(cfg, skin) + f"""fix bottom all mesh/surface file bottom.stl type 1
fix walls all wall/gran model hertz tangential history mesh n_meshes 1 meshes bottom
run {warmup}
""" + f"run {steps}\n" * repeat
    out = run_liggghts(workdir, script, ranks, f"time_np{ranks}")
    loops = re.findall(r"Loop time of ([0-9.eE+-]+) on (\d+) procs for (\d+) steps", out)[1:]
    if len(loops) != repeat:
        sys.exit(f"expected {repeat} timed runs in the LIGGGHTS log {workdir / f'time_np{ranks}.log'}, found {len(loops)}")
    return min(float(sec) / int(n) for sec, _, n in loops)


# ---- pyclog ---------------------------------------------------------------------------------

def shares(total: int, parts: int) -> list[int]:
    """total copies dealt to parts as evenly as can be (the first parts one more)."""
    return [total // parts + (k < total % parts) for k in range(parts)]


def time_engines(cfg, bed, precision: str, copies: list[int], devices: list, steps: int, warmup: int, repeat: int = 1,
                 reorder_every: int | None = None, ready=None) -> dict:
    """Seconds per step of pyclog engines stepped side by side (threads, when more than one), engine k holding
    copies[k] copies of the bed on devices[k], plate disabled (outlet open): the fastest of `repeat`
    consecutive runs of `steps` steps of all of them. reorder_every: the engines' (None: their default);
    ready: called between the warm-up and the timed steps (time_pyclog_processes starts them together there)."""
    import threading

    from pyclog.core.device import device_label

    cfg = cfg.with_changes({"numerics.precision": precision})
    pos, vel, omega = bed
    diam = np.full(len(pos), cfg.d)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # float32 on glass warns about resting overlaps: speed only here
        sims = [Simulation(scene_of_grains(cfg, [(pos, diam, vel, omega)] * r), device=d, reorder_every=reorder_every)
                for r, d in zip(copies, devices, strict=True) if r]
    for sim in sims:
        sim.set_wall(PLATE, False)

    def go(sim, k):
        sim.step(k)
        sim.finish()

    def side_by_side(k):
        if len(sims) == 1:
            go(sims[0], k)
            return
        threads = [threading.Thread(target=go, args=(sim, k)) for sim in sims]
        for t in threads:
            t.start()
        for t in threads:
            t.join()

    t0 = time.perf_counter()
    side_by_side(warmup)
    t_warm = time.perf_counter()
    if ready:
        ready()
    s = math.inf
    before = _block_steps(sims)
    for _ in range(repeat):
        t1 = time.perf_counter()
        side_by_side(steps)
        s = min(s, (time.perf_counter() - t1) / steps)
    after = _block_steps(sims)
    return {"s_per_step": s, "setup_and_warmup_s": t_warm - t0, "device": device_label(sims[0].device),
            "grains": sum(sim.n for sim in sims), "engines": len(sims),
            "step_workers": {str(w): after[w] - before.get(w, 0) for w in after}}


def _block_steps(sims) -> dict:
    """{worker count: steps} the engines' step blocks ran so far (empty where the kernels launch one by one)."""
    out = {}
    for sim in sims:
        if sim.workers is not None:
            for w, n in sim.workers.steps.items():
                out[w] = out.get(w, 0) + n
    return out


def time_pyclog(cfg, bed, precision: str, replicas: int, steps: int, warmup: int, device=None, repeat: int = 1,
                reorder_every: int | None = None, ready=None) -> dict:
    """Seconds per step of pyclog on R copies of the bed in one engine (time_engines)."""
    return time_engines(cfg, bed, precision, [replicas], [device], steps, warmup, repeat, reorder_every, ready)


CHILD = """
import json, sys
sys.path.insert(0, sys.argv[1])
import numpy as np
from liggghts_vs_pyclog import hopper_config, time_pyclog
a = json.loads(sys.argv[2])
b = np.load(a["bed"])
def ready():
    print("ready", flush=True)
    sys.stdin.readline()
t = time_pyclog(hopper_config(a["n"]), (b["pos"], b["vel"], b["omega"]), a["precision"], a["replicas"], a["steps"],
                a["warmup"], a["device"], a["repeat"], a["reorder_every"], ready=ready)
print(json.dumps(t), flush=True)
"""


def time_pyclog_processes(work: Path, n: int, bed, precision: str, replicas: int, processes: int, steps: int, warmup: int,
                          device=None, repeat: int = 1, reorder_every: int | None = None) -> dict:
    """pyclog on R copies of the bed dealt out to P processes of one PoCL thread each (R / P copies each, the way
    `pyclog campaign --executor dask-local` runs on a CPU), timed together: each process warms up, then all start
    their timed steps at once. Returns the seconds per step of the R copies together (grains / summed
    particle-steps per second) and each process's own."""
    path = work / "bed.npz"
    np.savez(path, pos=bed[0], vel=bed[1], omega=bed[2])
    env = dict(os.environ, POCL_MAX_PTHREAD_COUNT="1")
    procs = []
    for r in shares(replicas, processes):
        args = {"bed": str(path), "n": n, "precision": precision, "replicas": r, "steps": steps, "warmup": warmup,
                "device": device, "repeat": repeat, "reorder_every": reorder_every}
        procs.append(subprocess.Popen([sys.executable, "-c", CHILD, str(Path(__file__).parent), json.dumps(args)], env=env,
                                      stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True))
    for proc in procs:  # every process warmed up
        if proc.stdout.readline().strip() != "ready":
            sys.exit(f"a pyclog process failed before its timed steps (exit {proc.wait()})")
    for proc in procs:
        proc.stdin.write("go\n")
        proc.stdin.flush()
    each = []
    for proc in procs:
        out, _ = proc.communicate()
        if proc.returncode:
            sys.exit(f"a pyclog process failed (exit {proc.returncode})")
        each.append(json.loads(out))
    rate = sum(e["grains"] / e["s_per_step"] for e in each)
    grains = sum(e["grains"] for e in each)
    return {"s_per_step": grains / rate, "grains": grains, "device": each[0]["device"],
            "setup_and_warmup_s": max(e["setup_and_warmup_s"] for e in each),
            "processes": [{"grains": e["grains"], "s_per_step": e["s_per_step"]} for e in each]}


def time_pyclog_lanes(cfg, bed, precision: str, replicas: int, lanes: int, steps: int, warmup: int, device=None,
                      repeat: int = 1, reorder_every: int | None = None) -> dict:
    """pyclog on R copies of the bed dealt out to L lanes of this process (sub-devices of the CPU, one engine each,
    stepped side by side: how `pyclog run` and `pyclog campaign` run a batch on a CPU, pyclog.hopper.lanes):
    the seconds per step of the R copies together (time_engines; "engines": the lanes)."""
    from pyclog.core.device import cpu_lanes, select_device

    parts = cpu_lanes(select_device(device), lanes)
    return time_engines(cfg, bed, precision, shares(replicas, len(parts)), parts, steps, warmup, repeat, reorder_every)


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--quick", action="store_true",
                    help="defaults N = 1000, 500 settle, 300 timed, 50 warm-up steps: proves the chain works in ~10 s")
    ap.add_argument("--sizes", type=int, nargs="+", help="grains per bed (default 1000 5000 20000)")
    ap.add_argument("--steps", type=int, help="timed steps per code and row (default 5000)")
    ap.add_argument("--warmup", type=int, help="untimed steps before timing (default 200)")
    ap.add_argument("--settle", type=int, help="LIGGGHTS settling steps on the closed floor (default 20000)")
    ap.add_argument("--repeat", type=int, default=1,
                    help="time each row this many times in a row and keep the fastest (less sensitive to other jobs)")
    ap.add_argument("--ranks", type=int, nargs="+", default=[1, 2], help="LIGGGHTS MPI ranks")
    ap.add_argument("--precisions", nargs="+", default=["float64", "mixed", "float32"])
    ap.add_argument("--replicas", type=int, nargs="+", default=[4], help="pyclog batch sizes beyond 1 (copies of the bed)")
    ap.add_argument("--lanes", type=int, default=0,
                    help="also run each batch of --replicas in this many lanes of one process (sub-devices; 0: not)")
    ap.add_argument("--processes", type=int, default=0,
                    help="also run each batch of --replicas as this many processes of one PoCL thread each (0: not)")
    ap.add_argument("--pyclog-only", action="store_true", help="skip LIGGGHTS; pyclog starts from the unsettled lattice")
    ap.add_argument("--device", default=None, help="pyclog's OpenCL device (index or name; default as `pyclog devices`)")
    ap.add_argument("--reorder-every", type=int, default=None,
                    help="pyclog's neighbour-list builds between reorderings of the grains by cell (0 never; "
                         "default the engine's)")
    ap.add_argument("--json", default=None, help="write every row and the machine here")
    ap.add_argument("--workdir", default=None, help="keep LIGGGHTS inputs, logs and beds here (default: a temporary folder)")
    a = ap.parse_args(argv)
    defaults = {"sizes": [1000], "steps": 300, "warmup": 50, "settle": 500} if a.quick else \
        {"sizes": [1000, 5000, 20000], "steps": 5000, "warmup": 200, "settle": 20000}
    for k, v in defaults.items():
        if getattr(a, k) is None:
            setattr(a, k, v)
    bad = [(k, v) for k, v in (("--steps", a.steps), ("--settle", a.settle), ("--warmup", a.warmup), ("--repeat", a.repeat)) if v < 1] + \
          [("--sizes", v) for v in a.sizes if not 100 <= v <= 10**6] + [("--ranks", v) for v in a.ranks if v < 1] + \
          [("--replicas", v) for v in a.replicas if v < 1] + \
          [("--processes", a.processes)] * (a.processes < 0 or any(a.processes > v for v in a.replicas)) + \
          [("--lanes", a.lanes)] * (a.lanes < 0 or any(a.lanes > v for v in a.replicas))
    if bad:
        sys.exit("bad argument: " + ", ".join(f"{k} = {v}" for k, v in bad) + " (steps, settle, ranks, replicas >= 1; sizes 100..1e6; "
                 "processes and lanes from 0 to the smallest --replicas)")
    if not a.pyclog_only:
        missing = [t for t in ("liggghts", "mpirun") if shutil.which(t) is None]
        if missing:
            sys.exit(f"missing: {', '.join(missing)}. {GET_PEERS}")
    where = machine()
    print(f"# {where['cpu']}, {where['cores']} cores, load average {where['load_average']}, {where['date_utc']} UTC")
    print(f"# command: {' '.join([Path(sys.argv[0]).name] + (argv if argv is not None else sys.argv[1:]))}")
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        root = Path(a.workdir) if a.workdir else Path(tmp)
        for n in a.sizes:
            cfg = hopper_config(n)
            skin = cfg["numerics"]["skin"]
            work = root / f"n{n}"
            work.mkdir(parents=True, exist_ok=True)
            if a.pyclog_only:
                p = lattice_bed(cfg)
                bed, settle_s = (p, np.zeros_like(p), np.zeros_like(p)), 0.0
            else:
                *bed, settle_s = settle_with_liggghts(work, cfg, a.settle, skin)
                speed = np.linalg.norm(bed[1], axis=1)
                print(f"N = {n}: LIGGGHTS settled the bed in {settle_s:.1f} s ({a.settle} steps, 1 rank); "
                      f"highest grain at {bed[0][:, 2].max() / cfg.d:.1f} d; grain speeds then: mean "
                      f"{speed.mean():.2g} m/s, largest {speed.max():.2g} m/s")
                for ranks in a.ranks:
                    s = time_liggghts(work, cfg, a.steps, a.warmup, ranks, skin, a.repeat)
                    rows.append({"code": "LIGGGHTS", "variant": f"{ranks} MPI rank" + "s" * (ranks > 1), "ranks": ranks,
                                 "n": n, "grains": n, "s_per_step": s})
            for precision in a.precisions:
                for replicas in [1, *a.replicas]:
                    t = time_pyclog(cfg, bed, precision, replicas, a.steps, a.warmup, a.device, a.repeat, a.reorder_every)
                    rows.append({"code": "pyclog", "variant": precision + (f", {replicas} replicas" if replicas > 1 else ""),
                                 "precision": precision, "replicas": replicas, "n": n, "grains": t["grains"],
                                 "s_per_step": t["s_per_step"], "device": t["device"],
                                 "setup_and_warmup_s": t["setup_and_warmup_s"], "step_workers": t["step_workers"]})
                    if a.lanes and replicas > 1:
                        t = time_pyclog_lanes(cfg, bed, precision, replicas, a.lanes, a.steps, a.warmup, a.device,
                                              a.repeat, a.reorder_every)
                        rows.append({"code": "pyclog", "precision": precision, "replicas": replicas, "n": n,
                                     "variant": f"{precision}, {replicas} replicas, {t['engines']} lanes in one process",
                                     "grains": t["grains"], "s_per_step": t["s_per_step"], "device": t["device"],
                                     "setup_and_warmup_s": t["setup_and_warmup_s"], "step_workers": t["step_workers"]})
                    if a.processes and replicas > 1:
                        t = time_pyclog_processes(work, n, bed, precision, replicas, a.processes, a.steps, a.warmup,
                                                  a.device, a.repeat, a.reorder_every)
                        rows.append({"code": "pyclog", "precision": precision, "replicas": replicas, "n": n,
                                     "variant": f"{precision}, {replicas} replicas, {a.processes} processes x 1 thread",
                                     "processes": t["processes"], "grains": t["grains"], "s_per_step": t["s_per_step"],
                                     "device": t["device"], "setup_and_warmup_s": t["setup_and_warmup_s"]})
            _print_rows([r for r in rows if r["n"] == n], a.ranks)
    for r in rows:
        r["particle_steps_per_s"] = r["grains"] / r["s_per_step"]
    if a.json:
        Path(a.json).write_text(json.dumps({"machine": where, "args": vars(a), "rows": rows}, indent=1) + "\n")
        print(f"wrote {a.json}")


def _print_rows(rows, ranks):
    peer = [r for r in rows if r["code"] == "LIGGGHTS"]
    ref = max(peer, key=lambda r: r["ranks"]) if peer else None
    label = f"vs LIGGGHTS {ref['ranks']} rank{'s' * (ref['ranks'] > 1)}" if ref else "vs LIGGGHTS"
    print(f"| N per bed | code | variant | grains | s/step | particle-steps/s | {label} |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        ps = r["grains"] / r["s_per_step"]
        ratio = f"{ps / (ref['grains'] / ref['s_per_step']):.2f}x" if ref else "-"
        print(f"| {r['n']} | {r['code']} | {r['variant']} | {r['grains']} | {r['s_per_step']:.3g} | {ps:.3g} | {ratio} |")
    blocks = [(r["variant"], r["step_workers"]) for r in rows if r.get("step_workers")]
    if blocks:  # which worker counts pyclog's step blocks ran the timed steps with (pyclog.core.step_workers)
        print("timed steps of pyclog's step blocks by worker count: "
              + "; ".join(f"{v}: " + ", ".join(f"{k} worker{'s' * (k != '1')} {n}" for k, n in sorted(w.items()))
                          for v, w in blocks))
    sys.stdout.flush()


if __name__ == "__main__":
    main()
