"""`pyclog bench`: particle-steps per second of the step loop on a random packed bed.

The bed: N glass grains (d = 1 mm, the paper's material) on a jittered simple-cubic lattice of
spacing 1.0 d in a box of planes, under gravity (packed_bed). The scaling bench uses a bed that does
the same work per grain at every N instead (resting_box). Build and warm-up (first launches compile on
PoCL) are timed apart from the steps.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pyclog.core.engine import Simulation
from pyclog.core.materials import Material
from pyclog.core.scene import Scene
from pyclog.core.step_workers import TRIAL_STEPS
from pyclog.core.walls import Plane


def packed_bed(n: int, seed: int = 0, d: float = 1e-3, material: Material | None = None,
               dt_rayleigh: float = 0.2, replicas: int = 1, jitter: float = 0.01) -> Scene:
    """n grains on the lattice jittered by up to +-jitter d per coordinate; with replicas > 1, that
    many independent copies of it in one batch (replica indices 0..R-1, the same walls), n x R grains.

    The default jitter (0.01 d) overlaps neighbours by up to 0.02 d: for glass that stored energy throws
    grains apart at m/s speeds within the first steps (a granular gas, frequent rebuilds); the default
    `pyclog bench` keeps it so its figures stay comparable. jitter = 1e-4 d (overlaps <= 0.2 um) keeps
    the bed near the lattice, but it does not rest: about half its neighbours start apart, grains
    rattle at up to cm/s, and the bed settles under its weight over ~1e5 steps, so its contacts per
    grain grow with the time stepped and with its depth (measured after 2000 steps: 1.5 laws a grain
    at N = 1e3, 2.0 at 1e5). For the same work per grain at every N: resting_box."""
    side = int(math.ceil(n ** (1 / 3)))
    return _lattice_in_box(n, side, side, spacing=d, jitter=jitter, lid=None, seed=seed, d=d, material=material,
                           dt_rayleigh=dt_rayleigh, replicas=replicas)


def _lattice_in_box(n: int, nx: int, ny: int, spacing: float, jitter: float, lid: float | None, seed: int, d: float,
                    material: Material | None, dt_rayleigh: float, replicas: int) -> Scene:
    """n grains of diameter d (m) on a simple-cubic lattice of nx x ny grains a layer and `spacing` (m), x
    fastest, each coordinate jittered by up to +-jitter d, in a box of planes: the floor, a lid at height
    lid (m) if given, and the four sides at 0 and nx, ny spacings; replicas copies of it in one batch."""
    rng = np.random.default_rng(seed)
    idx = np.arange(n)
    lattice = np.column_stack([idx % nx, (idx // nx) % ny, idx // (nx * ny)]).astype(float)
    pos = (lattice + 0.5) * spacing + rng.uniform(-jitter, jitter, (n, 3)) * d
    material = material or Material()
    box = (
        Plane(name="floor", point=(0, 0, 0), normal=(0, 0, 1)),
        *(() if lid is None else (Plane(name="lid", point=(0, 0, lid), normal=(0, 0, -1)),)),
        Plane(name="x0", point=(0, 0, 0), normal=(1, 0, 0)),
        Plane(name="x1", point=(nx * spacing, 0, 0), normal=(-1, 0, 0)),
        Plane(name="y0", point=(0, 0, 0), normal=(0, 1, 0)),
        Plane(name="y1", point=(0, ny * spacing, 0), normal=(0, -1, 0)),
    )
    from pyclog.core.materials import rayleigh_time

    return Scene(positions=np.tile(pos, (replicas, 1)), radii=0.5 * d, materials=(material,), walls=box,
                 dt=dt_rayleigh * rayleigh_time(material, 0.5 * d),
                 replica=np.repeat(np.arange(replicas, dtype=np.int32), n), n_replicas=replicas)


def lattice_shape(n: int) -> tuple[int, int, int]:
    """(nx, ny, nz) with nx ny nz = n exactly, nx <= ny <= nz, the closest to a cube (the least nz - nx)."""
    best = (1, 1, n)
    for a in range(1, round(n ** (1 / 3)) + 2):
        if n % a:
            continue
        for b in range(a, math.isqrt(n // a) + 1):
            c = n // a // b
            if (n // a) % b == 0 and c >= b and c - a < best[2] - best[0]:
                best = (a, b, c)
    return best


def resting_box(n: int, seed: int = 0, d: float = 1e-3, material: Material | None = None,
                dt_rayleigh: float = 0.2, replicas: int = 1, strain: float = 2e-4, jitter: float = 2e-5) -> Scene:
    """n grains on a simple-cubic lattice of nx x ny x nz = n (lattice_shape) and spacing (1 - strain) d,
    each coordinate jittered by up to +-jitter d, in a closed box of six planes that fit the lattice
    (floor, lid and four sides); with replicas > 1, that many copies of it in one batch.

    Every neighbour pair overlaps by strain d +- 2 jitter d (0.16-0.24 um for d = 1 mm) and every
    grain on a face its wall by about half that, far more than its weight adds at the bottom of a bed
    of 100 layers, so no contact opens: the bed rests (speeds below 1e-12 m/s within 4e4 steps at
    N = 1e3) and does the same work at every N and at any time stepped: 3 (1 - 1/side) pair laws and
    6 / side wall laws a grain for a cube of side grains (3.3 at N = 1e3, 3.03 at 1e6), no rebuild
    after the first, no sliding. The scaling bench's bed."""
    nx, ny, nz = lattice_shape(n)
    spacing = (1.0 - strain) * d
    return _lattice_in_box(n, nx, ny, spacing=spacing, jitter=jitter, lid=nz * spacing, seed=seed, d=d,
                           material=material, dt_rayleigh=dt_rayleigh, replicas=replicas)


class TimedBed:
    """R packed beds of n grains on one engine (resting: the resting box, else packed_bed with that
    jitter), built and warmed up once, then timed in chunks of steps (`time`), so that several beds can
    be timed in turn."""

    def __init__(self, n: int, precision: str, device=None, warmup: int = 100, replicas: int = 1,
                 jitter: float = 0.01, resting: bool = False):
        self.n, self.replicas, self.precision = n, replicas, precision
        scene = resting_box(n, replicas=replicas) if resting else packed_bed(n, replicas=replicas, jitter=jitter)
        t0 = time.perf_counter()
        self.sim = sim = Simulation(scene, device=device, precision=precision)
        sim.step(warmup)
        # on a CPU, the engine first compares its step blocks of one worker and of one per core
        # (pyclog.core.step_workers): the timed steps start once it has chosen, in the blocks of a try
        for _ in range(8):
            if sim.workers is None or sim.workers.settled:
                break
            sim.step(TRIAL_STEPS)
        sim.finish()
        self.setup_and_warmup_s = time.perf_counter() - t0
        self.steps, self.seconds, self.rebuilds = 0, 0.0, 0
        self._workers0 = self._by_workers()

    def _by_workers(self) -> dict:
        return dict(self.sim.workers.steps) if self.sim.workers is not None else {}

    def steps_for(self, seconds: float, at_most: int, at_least: int = 20) -> int:
        """Steps that take about `seconds`, from 10 probe steps (not counted)."""
        t0 = time.perf_counter()
        self.sim.step(10)
        self.sim.finish()
        probe = (time.perf_counter() - t0) / 10
        self._workers0 = self._by_workers()
        return int(min(max(seconds / probe, at_least), at_most))

    def time(self, steps: int) -> float:
        """Run `steps` timed steps; their wall time per step, s."""
        rebuilds0 = self.sim.rebuilds
        t0 = time.perf_counter()
        self.sim.step(steps)
        self.sim.finish()
        elapsed = time.perf_counter() - t0
        self.steps += steps
        self.seconds += elapsed
        self.rebuilds += self.sim.rebuilds - rebuilds0
        return elapsed / steps

    def laws_per_grain(self) -> tuple[float, float]:
        """(grain pairs, grain-wall contacts) in contact now, per grain: the contact laws a step evaluates."""
        contacts = self.sim.contacts()
        grains = self.n * self.replicas
        walls = int(np.count_nonzero(contacts.wall >= 0))
        return (len(contacts) - walls) / grains, walls / grains

    def row(self, s_per_step: float | None = None) -> dict:
        """The bench row of the steps timed so far (s_per_step: another figure than their mean, e.g. the
        fastest chunk's)."""
        from pyclog.core.device import device_label

        s_per_step = self.seconds / self.steps if s_per_step is None else s_per_step
        grains = self.n * self.replicas
        now = self._by_workers()
        return {"device": device_label(self.sim.device), "precision": self.precision, "n": self.n,
                "replicas": self.replicas, "grains": grains, "steps": self.steps,
                "particle_steps_per_s": grains / s_per_step, "s_per_step": s_per_step,
                "s_per_particle_step": s_per_step / grains, "setup_and_warmup_s": self.setup_and_warmup_s,
                "rebuilds": self.rebuilds,
                # the timed steps run by each step-block worker count
                "step_workers": {w: k - self._workers0.get(w, 0) for w, k in now.items() if k > self._workers0.get(w, 0)}}


def bench(n: int, precision: str, steps: int = 2000, device=None, warmup: int = 100, replicas: int = 1,
          seconds: float | None = None, jitter: float = 0.01, resting: bool = False) -> dict:
    """Particle-steps per second of R packed beds of n grains (TimedBed). With seconds, the timed steps
    are chosen (at most `steps`, at least 20) so that timing takes about that long, from 10 probe
    steps. With resting, the row also holds the contact laws a grain evaluates a step."""
    bed = TimedBed(n, precision, device=device, warmup=warmup, replicas=replicas, jitter=jitter, resting=resting)
    if seconds is not None:
        steps = bed.steps_for(seconds, steps)
    bed.time(steps)
    return _with_laws(bed.row(), bed) if resting else bed.row()


def _with_laws(row: dict, bed: TimedBed) -> dict:
    row["pairs_per_grain"], row["walls_per_grain"] = bed.laws_per_grain()
    return row


# Typical steps of one run, for "runs per hour": the paper's protocol is a fixed 6 s (1.2e7 steps);
# a default-scene run to its first clog took 118,200 steps (seed 1, an earlier build; the current
# build's seed 1 takes 105,800: granular runs diverge with any change of rounding, so this is a typical
# length, kept fixed so that runs-per-hour figures stay comparable).
TYPICAL_STEPS = {"default": 1.2e5, "paper-flat-D3": 1.2e7}


def bench_replicas(preset: str, replicas: int, steps: int = 200, device=None, precision=None,
                   warmup: int = 50) -> dict:
    """Particle-steps per second and runs per hour of a batch of R replicas of a hopper preset,
    timed during the fill (every grain moving, the costly phase)."""
    from pyclog.core.device import device_label
    from pyclog.hopper import presets
    from pyclog.hopper.fill import build_scene

    cfg = presets.get(preset)
    if precision:
        cfg = cfg.with_changes({"numerics.precision": precision})
    t0 = time.perf_counter()
    sim = Simulation(build_scene(cfg, list(range(1, replicas + 1))), device=device)
    sim.step(warmup)
    sim.finish()
    t1 = time.perf_counter()
    sim.step(steps)
    sim.finish()
    s_per_step = (time.perf_counter() - t1) / steps
    n = sim.n
    run_steps = TYPICAL_STEPS.get(preset, presets.cost(cfg)["steps"])
    return {"device": device_label(sim.device), "precision": sim.precision, "scene": preset, "replicas": replicas,
            "n": n, "steps": steps, "particle_steps_per_s": n / s_per_step, "s_per_step": s_per_step,
            "steps_per_run": run_steps, "runs_per_hour": 3600.0 * replicas / (run_steps * s_per_step),
            "setup_and_warmup_s": t1 - t0}


SCALING_N = (1000, 10_000, 100_000, 1_000_000)
SCALING_REPLICAS = (1, 4, 16, 64, 256)
SCALING_JITTER = 1e-4  # of d: a loose bed near the lattice (see packed_bed; bench/reorder.py)


def scaling_rows(sizes, replicas, precision: str, device=None, max_grains: int = 1_000_000,
                 seconds: float = 5.0, steps: int = 2000, on_row=None, rounds: int = 1, log=None) -> list[dict]:
    """Cost per particle-step over resting boxes (resting_box: the same contact laws a grain at every N
    and time) of each size (one replica each) and over batches of R replicas of the smallest bed, total
    grains at most max_grains (larger rows are skipped, not truncated), about `seconds` of timed steps
    each. Each row holds the laws a grain evaluates a step, counted after its timed steps
    ("pairs_per_grain", "walls_per_grain").

    With rounds > 1 every bed is built first and then timed in `rounds` chunks of seconds / rounds,
    bed after bed, round after round (in reverse order every other round), so that every row meets the
    machine's quiet and busy spells alike; a row's cost is then that of its fastest chunk (a busy machine
    only adds time, and more to small beds, whose steps meet the other cores thousands of times a second),
    each chunk's in "rounds_s_per_particle_step". The beds are held at once: their memory adds up.
    log: progress lines."""
    plan = [(n, 1) for n in sorted(sizes)] + [(min(sizes), r) for r in sorted(replicas) if r > 1]
    plan = [(n, r) for n, r in plan if n * r <= max_grains]
    if rounds == 1:
        rows = []
        for n, r in plan:
            rows.append(bench(n, precision, steps=steps, device=device, warmup=20, replicas=r, seconds=seconds,
                              resting=True))
            if on_row:
                on_row(rows[-1])
        return rows
    beds = []
    for n, r in plan:
        if log:
            log(f"building and warming up N = {n} x R = {r} ({len(beds) + 1} of {len(plan)})")
        beds.append(TimedBed(n, precision, device=device, warmup=20, replicas=r, resting=True))
    if log:
        log(f"timing {len(beds)} beds in {rounds} rounds of about {seconds / rounds:.3g} s each")
    chunk = [bed.steps_for(seconds / rounds, max(steps // rounds, 1), at_least=max(20 // rounds, 1)) for bed in beds]
    costs = [[] for _ in beds]
    for k in range(rounds):
        order = range(len(beds)) if k % 2 == 0 else reversed(range(len(beds)))
        for b in order:
            costs[b].append(beds[b].time(chunk[b]) / (beds[b].n * beds[b].replicas))
    rows = []
    for bed, c in zip(beds, costs, strict=True):
        row = _with_laws(bed.row(s_per_step=min(c) * bed.n * bed.replicas), bed)
        row["rounds_s_per_particle_step"] = c
        rows.append(row)
        if on_row:
            on_row(row)
    return rows


def single_bed_span(rows: list[dict]) -> float | None:
    """The largest over the smallest cost per particle-step of the single beds (R = 1) of one precision:
    1 is a cost exactly linear in N. None with fewer than two single beds."""
    costs = [r["s_per_particle_step"] for r in rows if r["replicas"] == 1]
    return max(costs) / min(costs) if len(costs) > 1 else None


def _label_log_axis(axis, limits):
    """Labels at 1, 1.2, 1.5, 2, 3, 5 and 8 times each power of ten within limits (finer where that gives fewer
    than three): a log axis spanning less than a decade otherwise shows one label or none."""
    from matplotlib.ticker import NullFormatter

    lo, hi = limits
    decades = range(math.floor(math.log10(lo)), math.ceil(math.log10(hi)) + 1)
    for marks in ((1, 1.2, 1.5, 2, 3, 5, 8), (1, 1.2, 1.4, 1.6, 1.8, 2, 2.5, 3, 3.5, 4, 5, 6, 7, 8, 9)):
        ticks = [m * 10.0**e for e in decades for m in marks if lo <= m * 10.0**e <= hi]
        if len(ticks) >= 3:  # a span of less than 2x gets the finer marks
            break
    axis.set_ticks(ticks)
    axis.set_ticklabels([f"{t:.2g}" for t in ticks])
    axis.set_minor_formatter(NullFormatter())


def scaling_figure(rows: list[dict], path, title: str = "") -> str:
    """Cost per particle-step (s) against total grains: one line for single beds of growing N, one
    for batches of replicas of the smallest bed. A flat line is linear cost in N. Rows timed in chunks
    (rounds) get a bar from their fastest chunk, the point, up to their median chunk."""
    from pathlib import Path

    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    fig = Figure(figsize=(6.4, 4.6))
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    for prec in sorted({r["precision"] for r in rows}):
        single = sorted((r for r in rows if r["precision"] == prec and r["replicas"] == 1), key=lambda r: r["grains"])
        batch = sorted((r for r in rows if r["precision"] == prec and r["replicas"] > 1), key=lambda r: r["grains"])
        line, = ax.plot([r["grains"] for r in single], [r["s_per_particle_step"] for r in single], "o-",
                        label=f"{prec}: one bed of N grains")
        if batch:
            base = [r for r in single if r["n"] == batch[0]["n"]]
            batch = base + batch
            ax.plot([r["grains"] for r in batch], [r["s_per_particle_step"] for r in batch], "s--", color=line.get_color(),
                    label=f"{prec}: R replicas of {batch[0]['n']} grains")
            for r in batch[1:]:
                ax.annotate(f"R={r['replicas']}", (r["grains"], r["s_per_particle_step"]), textcoords="offset points",
                            xytext=(4, 4), fontsize=7)
        chunked = [r for r in single + batch[1:] if len(r.get("rounds_s_per_particle_step") or ()) > 1]
        if chunked:
            ax.errorbar([r["grains"] for r in chunked], [r["s_per_particle_step"] for r in chunked],
                        yerr=[[0.0] * len(chunked), [float(np.median(r["rounds_s_per_particle_step"])) - r["s_per_particle_step"]
                                                     for r in chunked]],
                        fmt="none", ecolor=line.get_color(), alpha=0.5, capsize=3,
                        label=f"{prec}: up to the median chunk")
    ax.set_xscale("log")
    ax.set_yscale("log")
    _label_log_axis(ax.yaxis, ax.get_ylim())
    ax.set_xlabel("grains in the batch, N x R")
    ax.set_ylabel("wall time per particle-step, s")
    import textwrap

    ax.set_title("\n".join(textwrap.fill(line, 100) for line in title.splitlines()), fontsize=7)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.tight_layout()
    fig.savefig(path, dpi=130)
    return str(path)


def machine() -> dict:
    """Where a figure was measured: CPU model, cores, load average (1 min), date (UTC), Python platform."""
    import datetime
    import os
    import platform

    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    load = os.getloadavg() if hasattr(os, "getloadavg") else (float("nan"),) * 3
    return {"cpu": cpu, "cores": os.cpu_count(), "load_average": [round(x, 2) for x in load],
            "date_utc": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M"),
            "platform": platform.platform()}
