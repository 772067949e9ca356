"""The experiment, per replica: fill -> settle -> open -> flow -> first clog (or censored).

The host checks the protocol every numerics.poll_steps steps (the device runs freely between):

- filling: the plate is closed; it ends when t >= min_fill_time and the mean kinetic energy per grain
  is below settle_energy x m g d, or at max_fill_time (then ``settled`` is False). The plate is then
  removed at once, for that replica only.
- flowing: grains whose centre falls exit_depth below the outlet are counted, once, with their step
  (on the device); sink_depth below the outlet they leave the simulation.
- first clog (pyclog.hopper.clog_criteria, protocol.clog_criterion): no grain has exited for clog_time and
  the criterion's rest test holds: "local" (the default), every grain within one outlet diameter of
  the outlet centre is slower than rest_speed; "global", the mean kinetic energy per grain of the
  replica is below clog_energy x m g d. The avalanche size s is the number of grains that exited.
  s = 0 happens when an arch formed during filling holds as soon as the plate goes.
  A clog also needs a grain over the hole (its centre more than a grain radius inside the rim, at
  any height: an arch or dome may stand well above the outlet): a hopper whose flow stopped with
  the outlet open has *drained* (what remains rests on
  the bottom beside the outlet, as in any flat hopper), which is censored, not a clog.
  With confirm_time > 0 a detected stop is confirmed only when no grain exits for confirm_time
  after it; an exit is a restart (counted in RunResult.restarts) and the run goes on.
- censored: still flowing after max_discharge_time, drained, or emptied; s is then a lower bound.
- with open_plate = false the plate stays, and the run ends censored after max_discharge_time.

A replica that has ended stops costing work: its grains are removed from the simulation.
"""

from __future__ import annotations

import math
import subprocess
import time
from dataclasses import asdict, dataclass, field
from enum import StrEnum
from functools import lru_cache
from pathlib import Path

import numpy as np

from pyclog import __version__
from pyclog.core import device as devmod
from pyclog.core.constants import GRAVITY as G
from pyclog.core.device import device_description, device_label
from pyclog.core.engine import Simulation
from pyclog.core.model_id import model_identity
from pyclog.errors import ParameterError
from pyclog.hopper.arch import outlet_arch
from pyclog.hopper.clog_criteria import ClogWatch, Criterion, Grains
from pyclog.hopper.config import HopperConfig
from pyclog.hopper.fill import build_scene
from pyclog.hopper.geometry import PLATE, material_of
from pyclog.hopper.outlet_region import OutletSummary, summary_is_exact, summary_parameters
from pyclog.hopper.progress import Progress, report_batch  # the status line of run_batch (importable from here too)


@dataclass
class RunResult:
    """One run's outcome. Times in s, measured from the opening of the plate unless named otherwise."""

    seed: int
    avalanche_size: int
    clogged: bool
    censored: bool
    end_reason: str  # "clogged", "max_discharge_time", "drained", "emptied", "plate_closed"
    clog_time_s: float | None  # time of the last exit before the clog (0 when s = 0); None if censored
    open_time_s: float  # simulated time at which the plate was removed (the filling time)
    settled: bool  # False when the fill hit max_fill_time before settling
    end_time_s: float  # simulated time (from t = 0) at which the run ended
    exit_times_s: list = field(default_factory=list)
    n_grains: int = 0
    exited: int = 0
    remaining: int = 0
    conservation_ok: bool = True
    outlet_d: float = 0.0  # outlet diameter in grain diameters
    theta_deg: float = 0.0
    precision: str = ""
    device: str = ""
    steps: int = 0
    wall_s: float = 0.0
    # at a clog (None otherwise): the grains that carry the arch's load onto the outlet rim (pyclog.hopper.arch)
    arch_load_grains: int | None = None
    restarts: int = 0  # confirm_time > 0: detected stops after which the flow restarted
    version: str = __version__
    git_commit: str = ""
    # the contact law that computed the run (pyclog.core.model_id; "" for runs stored before it was recorded)
    model: str = ""
    # the arch record at a clog (None otherwise): the outlet region's grains and contacts, arrays in SI
    # units (pyclog.hopper.arch.outlet_arch), stored with the run and written as arch.vtp with the snapshots.
    # Left out of ==: the arrays are a function of the scalars' trajectory (same seed, device and
    # precision: the same arch, bitwise; tests compare them with pyclog.hopper.arch.same_arch), and dataclass
    # equality cannot compare numpy arrays.
    arch: dict | None = field(default=None, compare=False, repr=False)

    def summary(self) -> dict:
        """The JSON line of `pyclog run --json`."""
        return {"seed": self.seed, "avalanche_size": self.avalanche_size, "clogged": self.clogged,
                "censored": self.censored, "clog_time_s": self.clog_time_s, "n_grains": self.n_grains,
                "outlet_d": self.outlet_d, "theta_deg": self.theta_deg, "precision": self.precision,
                "device": self.device, "wall_s": round(self.wall_s, 3), "end_reason": self.end_reason,
                "open_time_s": self.open_time_s, "steps": self.steps, "conservation_ok": self.conservation_ok,
                "arch_load_grains": self.arch_load_grains}

    def as_dict(self) -> dict:
        return asdict(self)

    # run_batch(watch=...): {name: Decision} of the extra criteria that followed this run's trajectory.
    # A plain class attribute, deliberately not annotated (so not a dataclass field): as_dict() and the
    # stores keep the scene's own outcome only.
    watched = None


@lru_cache(maxsize=1)
def git_commit() -> str:
    """The commit of the code this process loaded (read once, at the first run); outside a git
    repository (an installed wheel) "source-" and a digest of the installed code, which names the
    exact code as a commit does (the same digest for the same pyclog and kernels)."""
    try:
        out = subprocess.run(["git", "rev-parse", "HEAD"], cwd=Path(__file__).resolve().parent,
                             capture_output=True, text=True, timeout=5)
        if out.returncode == 0:
            dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                                   cwd=Path(__file__).resolve().parent, capture_output=True, text=True, timeout=5)
            return out.stdout.strip() + ("-dirty" if dirty.stdout.strip() else "")
    except (OSError, subprocess.SubprocessError):
        pass
    return f"source-{source_digest()}"


def source_digest() -> str:
    """SHA-256 (first 16 hex digits) of the pyclog modules and kernels this process loaded, by path."""
    import hashlib

    from pyclog.core.device import kernel_dir

    package = Path(__file__).resolve().parent.parent
    files = sorted(package.rglob("*.py")) + sorted(kernel_dir().glob("*.[ch]*"))
    h = hashlib.sha256()
    for f in files:
        name = f.relative_to(package).as_posix() if f.is_relative_to(package) else f"clkernels/{f.name}"
        h.update(name.encode() + b"\0" + f.read_bytes() + b"\0")
    return h.hexdigest()[:16]


class Hooks:
    """Optional observers: snapshots and pictures. Override what you need."""

    def every(self, sim, step, seeds):  # called every output.snapshot_every steps (when > 0)
        pass

    def opened(self, sim, replica, seed):
        pass

    def ended(self, sim, replica, result):
        pass


class Phase(StrEnum):
    """Where a replica stands in the protocol (its value is what a checkpoint keeps)."""

    FILLING = "filling"
    FLOWING = "flowing"
    CLOSED = "closed"  # open_plate = false: the plate stays, the run waits out max_discharge_time
    DONE = "done"


def run_batch(cfg: HopperConfig, seeds, device=None, progress: Progress | None = None,
              hooks: Hooks | None = None, snapshot_every: int | None = None,
              watch: dict[str, Criterion] | None = None, checkpoint=None,
              reorder_every: int | None = None, scene=None, profile=None, lanes: int | None = None) -> list[RunResult]:
    """Run one replica per seed in one batch, to the first clog or censoring; results in seed order.

    snapshot_every: steps between hooks.every() calls (default: output.snapshot_every; 0 for none).
    watch: extra criteria {name: Criterion} that follow the same trajectories (a criterion only ends a
    run, it never changes the motion); a replica then runs until its own and every watched criterion
    have decided, each result is the scene criterion's outcome at its decision, and result.watched
    holds the extra decisions (clog_criteria.Decision).
    checkpoint: a pyclog.hopper.checkpoint.BatchCheckpoint: the batch resumes from the state saved there
    (when its tag is this batch's) and saves its state there every checkpoint.interval_s of wall
    time, at the end of a poll; the results are bitwise those of an uninterrupted batch (wall_s
    counts the time before the checkpoint too).
    reorder_every: the engine's reordering of the grains in memory (Simulation's; no result depends on it).
    scene: the engine Scene to start from (one replica per seed) instead of the seeds' random fills,
    e.g. a settled bed (pyclog.hopper.bed).
    profile: a pyclog.core.profile.StepProfile to fill with the engine's times (Simulation's profile).
    lanes: on a CPU, the lanes the seeds are dealt to (pyclog.hopper.lanes; default $PYCLOG_LANES, else one
    per core); 1 runs one engine on the whole device. Any value gives the same results, bitwise.
    """
    from pyclog.hopper.lanes import Lanes, deal, lanes_for, wanted_lanes

    seeds = [int(s) for s in seeds]
    hooks = hooks or Hooks()
    wanted = wanted_lanes(lanes)  # a bad value is refused before any work
    device = devmod.select_device(device) if device is None or isinstance(device, str | int) else device
    every = cfg["output"]["snapshot_every"] if snapshot_every is None else snapshot_every
    # lanes only where nothing looks at the engine between polls but the protocol itself
    parts = lanes_for(device, len(seeds), wanted) if type(hooks) is Hooks and not every and scene is None \
        and profile is None else [device]
    if len(parts) > 1:
        batch = Lanes(Batch(cfg, part, lane, hooks, snapshot_every, watch, reorder_every, None, None)
                      for part, lane in zip(deal(seeds, len(parts)), parts, strict=True))
    else:
        batch = Batch(cfg, seeds, device, hooks, snapshot_every, watch, reorder_every, scene, profile)
    try:
        return _run(batch, progress or Progress(False), checkpoint)
    finally:
        if isinstance(batch, Lanes):
            batch.close()


def _run(batch, progress, checkpoint) -> list[RunResult]:
    """Poll batch (a Batch, or Lanes of them) to its end, saving it to checkpoint when due."""
    tag = batch.resume(checkpoint) if checkpoint is not None else None
    if batch.snap_every and batch.sim.step_count == 0:  # the series starts with the fill at t = 0
        batch.hooks.every(batch.sim, 0, batch.seeds)
    while not batch.done:
        batch.poll()
        batch.report(progress)
        # at the end of a poll the host and the device agree: the batch can be saved whole here
        if checkpoint is not None and checkpoint.due() and not batch.done:
            batch.save(checkpoint, tag)
    progress.close()
    return batch.results


class Batch:
    """One batch of replicas through the protocol (run_batch): the engine, and per replica its phase,
    its clog watches (the scene's criterion first, then the watched ones) and its result."""

    def __init__(self, cfg: HopperConfig, seeds, device, hooks: Hooks, snapshot_every, watch, reorder_every, scene,
                 profile):
        self.cfg, self.seeds, self.hooks, self.watch = cfg, [int(s) for s in seeds], hooks, watch
        self.wall0 = time.perf_counter()
        self.scene = build_scene(cfg, self.seeds) if scene is None else scene
        self.sim = Simulation(self.scene, device=device, reorder_every=reorder_every, profile=profile or False)
        self.n, self.n_rep = cfg["grains"]["count"], len(self.seeds)
        self.p = cfg["protocol"]
        grain = material_of(cfg)
        m_grain = grain.density * math.pi / 6 * cfg.d**3
        self.settle_threshold = self.p["settle_energy"] * m_grain * G * cfg.d
        self.outlet_diameter = cfg["hopper"]["outlet"]
        # the device's outlet counts decide the local test only where they equal the host's bitwise (float64
        # and mixed builds): a float32 summary could put a grain on the other side of a boundary
        self.outlet_exact = summary_is_exact(self.sim.precision)
        self.criteria = [Criterion.from_config(cfg), *(watch or {}).values()]
        self.watches: list[list[ClogWatch]] = [[] for _ in range(self.n_rep)]
        self.poll_steps = cfg["numerics"]["poll_steps"]
        self.snap_every = cfg["output"]["snapshot_every"] if snapshot_every is None else snapshot_every
        self.replica_of = self.scene.replica
        self.commit = git_commit()
        self.model = model_identity(cfg)
        self.phase = [Phase.FILLING] * self.n_rep
        self.open_step: list[int | None] = [None] * self.n_rep
        self.settled = [False] * self.n_rep
        self.results: list[RunResult | None] = [None] * self.n_rep
        self.steps_done_at_last_snap = 0
        self.counts = np.zeros(self.n_rep, np.int64)

    @property
    def done(self) -> bool:
        return all(ph == Phase.DONE for ph in self.phase)

    # ---- a replica's end ------------------------------------------------------------------------------
    def record(self, r, reason, restarts=0):
        """Replica r's RunResult, now (its criterion decided; the watched ones may still follow it)."""
        sim, scene, cfg = self.sim, self.scene, self.cfg
        exit_steps = sim.exit_steps()[self.replica_of == r]
        state_on = sim.active()[self.replica_of == r]
        exited = int((exit_steps >= 0).sum())
        remaining = int((state_on & (exit_steps < 0)).sum())
        o = self.open_step[r]
        times = np.sort((exit_steps[exit_steps >= 0] - (o or 0)) * scene.dt)
        clogged = reason == "clogged"
        arch = outlet_arch(sim, r, cfg["hopper"]["outlet"], cfg.d) if clogged else None
        res = RunResult(
            seed=self.seeds[r], avalanche_size=exited, clogged=clogged, censored=not clogged, end_reason=reason,
            clog_time_s=(float(times[-1]) if exited else 0.0) if clogged else None,
            open_time_s=(o or 0) * scene.dt if o is not None else float("nan"), settled=self.settled[r],
            end_time_s=sim.time, exit_times_s=times.tolist(), n_grains=self.n, exited=exited, remaining=remaining,
            conservation_ok=(exited + remaining == self.n), outlet_d=cfg["hopper"]["outlet"] / cfg.d,
            theta_deg=cfg["hopper"]["angle"], precision=sim.precision, device=device_description(sim.device),
            steps=sim.step_count, wall_s=time.perf_counter() - self.wall0, restarts=restarts, git_commit=self.commit,
            arch_load_grains=None if arch is None else len(arch["load_grains"]), model=self.model, arch=arch)
        self.results[r] = res
        self.hooks.ended(sim, r, res)

    def finish(self, r, reason, restarts=0):
        """Replica r is done (every criterion decided): its grains leave the simulation."""
        if self.results[r] is None:
            self.record(r, reason, restarts)
        if self.watch:
            self.results[r].watched = dict(zip(self.watch, (w.decision for w in self.watches[r][1:]), strict=True))
        self.phase[r] = Phase.DONE
        self.sim.remove_grains(self.replica_of == r)

    # ---- one poll ---------------------------------------------------------------------------------------
    def poll(self):
        """poll_steps steps, then every replica's protocol checks."""
        sim = self.sim
        sim.step(self.poll_steps)
        t = sim.time
        if self.snap_every and sim.step_count - self.steps_done_at_last_snap >= self.snap_every:
            self.steps_done_at_last_snap = sim.step_count
            self.hooks.every(sim, sim.step_count, self.seeds)
        # one small read per poll: exits, kinetic energy and outlet region of every replica (the grains
        # themselves are read at most once per poll, and only when a clog test is due that the summary
        # cannot answer: the global criterion, or any in a float32 build)
        summary = sim.replica_summary(**summary_parameters(self.outlet_diameter))
        self.counts = summary.exits
        ke = summary.kinetic_energy / self.n
        state = None
        for r in range(self.n_rep):
            if self.phase[r] == Phase.FILLING:
                self._filling(r, t, ke[r])
            elif self.phase[r] == Phase.CLOSED:
                if t - self.open_step[r] * self.scene.dt >= self.p["max_discharge_time"]:
                    self.finish(r, "plate_closed")
            elif self.phase[r] == Phase.FLOWING:
                state = self._flowing(r, t, summary, state)

    def _filling(self, r, t, ke):
        """Open replica r's plate once it has settled (or at max_fill_time)."""
        p = self.p
        calm = t >= p["min_fill_time"] and ke < self.settle_threshold
        if calm or t >= p["max_fill_time"]:
            self.settled[r] = bool(calm)
            self.open_step[r] = self.sim.step_count
            self.watches[r] = [ClogWatch(c, t) for c in self.criteria]
            if p["open_plate"]:
                if self.cfg["walls"]["plate_opening"] == "slide":  # a gate: it slides away (mesh walls)
                    self.sim.start_wall_motion(PLATE, replicas=[r])
                else:
                    self.sim.set_wall(PLATE, False, replicas=[r])
                self.phase[r] = Phase.FLOWING
            else:
                self.phase[r] = Phase.CLOSED
            self.hooks.opened(self.sim, r, self.seeds[r])

    def _flowing(self, r, t, summary, state):
        """Replica r's watches see this poll's exits and, when due, its outlet region or grains; returns the
        grains read this poll (state: (x, v, w, on) of every grain, read once for all replicas, or None)."""
        ws, count = self.watches[r], self.counts[r]
        for w in ws:
            w.exits(t, count)
        if count >= self.n:
            for w in ws:
                w.end(t, "emptied")
        else:
            outlet = OutletSummary.of_replica(summary, r, self.outlet_diameter) if self.outlet_exact else None
            if state is None and any(w.needs_grains(t, outlet) for w in ws):
                sim = self.sim
                state = (sim.positions(), sim.velocities(), sim.angular_velocities(),
                         sim.active() & (sim.exit_steps() < 0))
            grains = None
            for w in ws:
                if w.needs_grains(t, outlet) and grains is None:
                    x, v, spin, on = state
                    mine = on & (self.replica_of == r)
                    grains = Grains(x[mine], v[mine], self.scene.radii[mine], self.scene.masses[mine], spin[mine])
                w.poll(t, grains if w.needs_grains(t, outlet) else outlet if w.due(t) else None)
            if t - self.open_step[r] * self.scene.dt >= self.p["max_discharge_time"]:
                for w in ws:
                    if not w.confirming:
                        w.end(t, "max_discharge_time")
        main = ws[0].decision
        if main is not None and self.results[r] is None:
            self.record(r, main.reason, main.restarts)
        if all(w.decision is not None for w in ws):
            self.finish(r, main.reason, main.restarts)
        return state

    def report(self, progress):
        rate = self.sim.step_count / max(time.perf_counter() - self.wall0, 1e-9)
        report_batch(progress, self.sim.time, self.sim.step_count, [str(ph) for ph in self.phase],
                     int(self.counts.sum()), rate)

    # ---- checkpoints ------------------------------------------------------------------------------------
    def tag(self) -> dict:
        """What this batch's checkpoint is of (pyclog.hopper.checkpoint.make_tag)."""
        from pyclog.hopper.checkpoint import make_tag
        from pyclog.hopper.config import config_digest

        return make_tag(config_digest(self.cfg), self.seeds, self.sim.precision, device_label(self.sim.device))

    def resume(self, checkpoint) -> dict:
        """The batch's checkpoint tag; the batch's state restored from the checkpoint when it holds this batch."""
        tag = self.tag()
        saved = checkpoint.load(tag)
        if saved is not None:
            self.restore(saved[0]["protocol"], saved[1], checkpoint)
        return tag

    def restore(self, host: dict, arrays: dict, checkpoint, announce: bool = True) -> bool:
        """Take the state saved by state() (host: its protocol part, arrays: its arrays); False, with a
        message, when it does not fit this batch (nothing is changed then: the batch starts from the beginning).
        announce: say where the batch resumes (Lanes says it once for all its lanes)."""
        sim = self.sim
        if host.get("criteria") != [repr(c) for c in self.criteria]:
            checkpoint.log(f"checkpoint {checkpoint.path} followed other clog criteria; ignored: the batch starts "
                           "from the beginning")
            return False
        try:
            sim.restore_state(arrays)  # checks the grains before it writes anything
        except (ParameterError, KeyError, ValueError) as exc:
            checkpoint.log(f"checkpoint {checkpoint.path} does not fit this batch ({exc}); ignored: the batch "
                           "starts from the beginning")
            return False
        self.phase = [Phase(ph) for ph in host["phase"]]
        self.open_step, self.settled = list(host["open_step"]), list(host["settled"])
        self.results = [None if d is None else _result_from(d, arrays, r) for r, d in enumerate(host["results"])]
        self.watches = [[_watch_from(self.criteria[k], w) for k, w in enumerate(ws)] for ws in host["watches"]]
        self.steps_done_at_last_snap = host["snapshot_step"]
        self.wall0 = time.perf_counter() - host["wall_s"]
        if announce:
            from pyclog.hopper.checkpoint import say_resuming

            say_resuming(checkpoint, self.seeds, sim.time, sim.step_count)
        return True

    def state(self) -> tuple[dict, dict]:
        """The batch's whole state at the end of a poll: (the protocol's part, JSON-able; the arrays)."""
        host = {"phase": [ph.value for ph in self.phase], "open_step": self.open_step, "settled": self.settled,
                "snapshot_step": self.steps_done_at_last_snap,
                "results": [None if res is None else _result_state(res) for res in self.results],
                "watches": [[_watch_state(w) for w in ws] for ws in self.watches],
                "criteria": [repr(c) for c in self.criteria], "wall_s": time.perf_counter() - self.wall0}
        arrays = self.sim.checkpoint_state()
        for r, res in enumerate(self.results):  # the arch of a finished replica: arrays beside the engine's
            if res is not None and res.arch is not None:
                arrays.update({f"{ARCH_KEY}{r}.{k}": v for k, v in res.arch.items()})
        return host, arrays

    def save(self, checkpoint, tag):
        checkpoint.save(tag, *self.state())


# ---- the protocol's state in a checkpoint (JSON: Python floats round-trip exactly) ----------------------
ARCH_KEY = "result-arch-"  # + replica + "." + field: a finished replica's arch record in the arrays


def _result_state(res: RunResult) -> dict:
    d = res.as_dict()
    d["arch"] = res.arch is not None  # the record itself goes with the arrays (ARCH_KEY)
    d["watched"] = None if res.watched is None else {k: asdict(v) for k, v in res.watched.items()}
    return d


def _result_from(d: dict, arrays: dict, replica: int) -> RunResult:
    from pyclog.hopper.clog_criteria import Decision

    d = dict(d)
    watched = d.pop("watched")
    if d.pop("arch", False):
        prefix = f"{ARCH_KEY}{replica}."
        d["arch"] = {k[len(prefix):]: v for k, v in arrays.items() if k.startswith(prefix)}
    res = RunResult(**d)
    res.watched = None if watched is None else {k: Decision(**v) for k, v in watched.items()}
    return res


def _watch_state(w: ClogWatch) -> dict:
    return {"last_exit_t": w.last_exit_t, "count": w.count, "candidate": w.candidate, "restarts": w.restarts,
            "decision": None if w.decision is None else asdict(w.decision)}


def _watch_from(criterion: Criterion, d: dict) -> ClogWatch:
    from pyclog.hopper.clog_criteria import Decision

    w = ClogWatch(criterion, d["last_exit_t"])
    w.count, w.restarts = d["count"], d["restarts"]
    w.candidate = None if d["candidate"] is None else (d["candidate"][0], d["candidate"][1])
    w.decision = None if d["decision"] is None else Decision(**d["decision"])
    return w

