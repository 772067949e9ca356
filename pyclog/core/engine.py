"""The OpenCL engine: device buffers for a batch of replicas and the velocity-Verlet step loop.

One step: kick_drift -> [bin_grains, build_neighbours: a rebuild of the neighbour lists, when a grain
moved more than half the skin; otherwise they return at once] -> pair_forces (the law once per contact)
-> forces_and_kick (each grain's sum of its contacts and walls, and the closing half kick). The rebuild
is decided on the device, so the host enqueues a block of ``block_steps`` steps and reads the small
flags buffer once per block: the step counter, the rebuild count, and the status that stops a block
early (an instability, reported with its step and grains; or a capacity overflow of the neighbour
lists, the cells or the contacts, after which the host grows the buffers and resumes the same step,
with the same result as if the capacity had been large enough). Everything else stays on the device
until asked for. On a CPU the block is one launch of step_block (clkernels/step_block.cl: the five
bodies in turn, its workers meeting at global barriers, each grain's next drift in the pass of its sum;
pyclog.core.step_workers counts them), which saves the driver's hand-over of five launches a step;
GPUs, and profiles, launch the kernels one by one. Both give the same bits.

Beside this module: the kernels' shared constants (constants.py), the argument table the kernels are
bound by name to (kernel_args.py), the cell grid (cell_grid.py), the read-back methods Simulation
inherits (readback.py), the checkpoint state (engine_state.py), the memory order of the grains and
their reordering by cell (memory_order.py), the host's view of the half lists (pair_lists.py), the
device memory (memory.py), the profile (profile.py) and the diagnosis of an unstable run
(diagnostics.py). Still ~600 lines, above the ~400 of the other modules: the block loop, the neighbour-list builds
(two sets alternating by step parity) and the overflow recovery are one state machine over the
flags buffer, and read best together.
"""

from __future__ import annotations

import contextlib
import dataclasses
import math
import time
import warnings
from dataclasses import dataclass

import numpy as np

from pyclog.core import device as devmod
from pyclog.core import huge_pages, law
from pyclog.core.cell_grid import cell_grid
from pyclog.core.constants import BUILD_GROUP as GROUP
from pyclog.core.constants import (
    FLAG_CELL_NEEDED,
    FLAG_GRAIN,
    FLAG_HALT,
    FLAG_NB_CUR,
    FLAG_NB_NEEDED,
    FLAG_OVERFLOW,
    FLAG_PAIRS,
    FLAG_REBUILD,
    FLAG_REBUILD_ODD,
    FLAG_REBUILDS,
    FLAG_STATUS,
    FLAG_STEP,
    FLAG_SUNK,
    FLAG_SYNC_FAILED,
    GRAIN_ACTIVE,
    GRAIN_LEAVING,
    GRAIN_REMOVED,
    N_FLAGS,
    NO_GRAIN,
    STATUS_CELL_OVERFLOW,
    STATUS_NB_OVERFLOW,
    STATUS_PAIR_OVERFLOW,
    STEP_SYNC_INTS,
)
from pyclog.core.constants import STATUS_UNSTABLE as UNSTABLE
from pyclog.core.diagnostics import instability_error
from pyclog.core.engine_state import EngineState
from pyclog.core.features import Features, check_build
from pyclog.core.kernel_args import ArgumentTable, arg_names
from pyclog.core.memory import beyond_cache
from pyclog.core.memory_order import REORDER_EVERY, MemoryOrder
from pyclog.core.mesh_engine import MeshWalls
from pyclog.core.precision import float32_problems
from pyclog.core.readback import ReadBack
from pyclog.core.step_workers import StepWorkers, block_workers, device_lock, wanted_step_workers
from pyclog.core.walls import pack_walls
from pyclog.errors import PrecisionWarning

REBUILD_SLOT = (FLAG_REBUILD, FLAG_REBUILD_ODD)  # the rebuild request of even and odd steps
# the slots the device keeps from block to block; the host rewrites the others when it resets the flags
KEPT_FLAGS = (FLAG_STEP, FLAG_NB_CUR, FLAG_REBUILDS, FLAG_SUNK, FLAG_REBUILD, FLAG_REBUILD_ODD)
# steps enqueued per read of the flags. Measured on PoCL (2-core Xeon, float64, one 600-grain
# replica of the small preset filling, machine shared, load 9-11; best of 4 x 500 steps, process CPU
# time per step): 1 step a block 1.4e-4 s, 10 to 200 steps 7.3-7.6e-5 s (flat), wall time still
# falling slowly up to 200 (1.4-1.6e-4 s under that load). 100 also hides a GPU's round trip of
# tens of microseconds, and an instability then costs at most 99 idle steps of launches.
BLOCK_STEPS = 100
# contacts per grain that a list set's pair arrays hold to start with (a packing has about 3 pairs a grain
# within the skin); the first build that needs more grows them to 1.25 times its count
PAIRS_PER_GRAIN = 4
# grains a cell holds and neighbours a grain's list holds to start with, grown on overflow as the pairs are
CELL_CAP = 8
NEIGHBOUR_CAP = 16


@dataclass(frozen=True)
class ReplicaSummary:
    """What the protocol polls, per replica (arrays of length n_replicas), reduced on the device.

    The sums run in grain-id order with the host's expressions: in float64 and mixed builds they
    equal the NumPy values bitwise (float32 builds sum in float32)."""

    exits: np.ndarray  # grains that crossed exit_z so far
    kinetic_energy: np.ndarray  # J, translational + rotational, of the active grains
    outlet_max_speed: np.ndarray  # m/s, the fastest active, not exited grain within reach of the centre (0 if none)
    outlet_grains: np.ndarray  # how many active, not exited grains are within reach of the centre
    over_hole: np.ndarray  # how many active, not exited grains have their axis distance < hole_radius - R


class Simulation(ReadBack, EngineState, MemoryOrder, MeshWalls):
    """A scene living on an OpenCL device.

    >>> sim = Simulation(scene)          # default device, float64 where supported
    >>> sim.step(1000)
    >>> sim.positions()                   # (N, 3) m
    """

    def __init__(self, scene, device=None, precision: str | None = None, features: Features | None = None,
                 block_steps: int | None = None, reorder_every: int | None = None, profile=False,
                 step_workers: int | None = None):
        """block_steps: steps enqueued between two reads of the flags (default BLOCK_STEPS). Any value
        gives the same trajectory, bitwise; larger ones cost fewer host round trips, and an
        instability stops the block where it happens, so they cost nothing when a run fails.
        reorder_every: neighbour-list builds between two reorderings of the grains in memory by cell
        (pyclog.core.memory_order; default REORDER_EVERY, 0 never). Any value gives the same
        trajectory, bitwise; it only changes how well the caches hold neighbours.
        profile: True or a pyclog.core.profile.StepProfile to fill: time every launch with OpenCL
        profiling events and the host's tasks, per phase (self.profile; results are the same).
        step_workers: how a CPU runs a block of steps (pyclog.core.step_workers): None (default:
        PYCLOG_STEP_WORKERS, else timed), 0 one launch per kernel, N one launch per block with N
        workers. Any value gives the same trajectory, bitwise. GPUs, and profiles, launch the kernels
        one by one."""
        import pyopencl as cl

        from pyclog.errors import ParameterError

        block_steps = BLOCK_STEPS if block_steps is None else block_steps
        if isinstance(block_steps, bool) or not isinstance(block_steps, int | np.integer) or not 1 <= block_steps <= 1_000_000:
            raise ParameterError("block_steps", block_steps, "an integer from 1 to 1,000,000 (steps per read of the flags)")
        self.block_steps = int(block_steps)
        reorder_every = REORDER_EVERY if reorder_every is None else reorder_every
        if isinstance(reorder_every, bool) or not isinstance(reorder_every, int | np.integer) or \
                not 0 <= reorder_every <= 1_000_000:
            raise ParameterError("reorder_every", reorder_every,
                                 "an integer from 0 (never) to 1,000,000 (neighbour-list builds between reorderings)")
        self.reorder_every = int(reorder_every)
        fixed_workers = wanted_step_workers(step_workers)

        self.cl = cl
        self.scene = scene
        self.device = devmod.select_device(device) if device is None or isinstance(device, str | int) else device
        precision = precision or scene.precision or devmod.default_precision(self.device)
        devmod.check_precision(self.device, precision)
        needed = Features.of(scene, precision)
        if features is not None:
            check_build(features, needed)
        # the builds hand out contacts per work-group on GPUs, per grain elsewhere (Features.group_pack); the
        # force passes prefetch on a CPU whose cache the batch overflows at the starting capacities, about a
        # cell a grain (Features.prefetch)
        gpu = bool(self.device.type & cl.device_type.GPU)
        n = len(scene.positions)
        self.features = features or dataclasses.replace(
            needed, group_pack=gpu, prefetch=not gpu and beyond_cache(
                self.device.global_mem_cache_size, n, precision, terms=needed.terms, n_walls=len(scene.walls),
                n_replicas=scene.n_replicas, n_materials=len(scene.materials), n_cells=n, cell_cap=CELL_CAP,
                nb_cap=NEIGHBOUR_CAP, pair_cap=PAIRS_PER_GRAIN * n))
        self.precision = self.features.precision
        # reals of history per contact (HISTORY_REAL4S real4 in the kernels): u_t and its Coulomb mode,
        # then each compiled added term's; of pair_forces' results per contact (OUT_REAL4S real4):
        # (F, delta), (C, touching), then each added term's torque (pyclog.core.law)
        self.history_width = 4 * law.history_real4s(self.features.terms)
        self.out_width = 4 * law.out_real4s(self.features.terms)
        # real: velocities, forces, contact law; preal: positions and walls (float64 in "mixed")
        self.real = np.float64 if self.precision == "float64" else np.float32
        self.preal = np.float32 if self.precision == "float32" else np.float64
        if self.precision == "float32":
            for problem in float32_problems(scene):
                warnings.warn(f"float32 precision: {problem}. Use precision 'mixed' (float64 positions, float32 "
                              "contacts) or 'float64'.", PrecisionWarning, stacklevel=2)
        self.ctx, self.queue = devmod.context_and_queue(self.device)
        # the large buffers of a CPU on huge pages
        self._huge_pages = huge_pages.HostMemory() if huge_pages.wanted(self.device) else None
        self.profile = None
        if profile:
            from pyclog.core.profile import StepProfile

            self.profile = profile if isinstance(profile, StepProfile) else StepProfile()
            self.queue = cl.CommandQueue(self.ctx, properties=cl.command_queue_properties.PROFILING_ENABLE)
        self.program = devmod.build_program(self.device, self.features)
        self._setup_step_block(fixed_workers)
        self.n = scene.n_grains
        self.n_replicas = scene.n_replicas
        self.n_walls = len(scene.walls)
        self.dt = float(scene.dt)
        self.step_count = 0
        self._host_rebuilds = 0
        self._sunk_at_refresh = 0
        self._flags = np.zeros(N_FLAGS, np.int32)
        self._flags[FLAG_GRAIN] = NO_GRAIN
        self._upload(scene)
        self._setup_cells(scene)
        self._setup_mesh(scene)
        self._kernels()
        self._rebuild()
        self._compute_forces(dt_shear=0.0)
        self._check_flags(at_start=True)

    # ---- set-up --------------------------------------------------------------------------------
    def _buf(self, array):
        mf = self.cl.mem_flags
        array = np.ascontiguousarray(array)
        if self._huge_pages and array.nbytes >= huge_pages.HUGE_PAGE:
            return self._huge_pages.buffer(self.cl, self.ctx, array.nbytes, array)
        return self.cl.Buffer(self.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=array)

    def _empty(self, nbytes):
        """An uninitialised buffer of nbytes (zeroed where it lies on huge pages)."""
        mf = self.cl.mem_flags
        if self._huge_pages and nbytes >= huge_pages.HUGE_PAGE:
            return self._huge_pages.buffer(self.cl, self.ctx, int(nbytes))
        return self.cl.Buffer(self.ctx, mf.READ_WRITE, max(int(nbytes), 4))

    def _vec4(self, xyz, w=None, dtype=None):
        a = np.zeros((self.n, 4), dtype or self.real)
        a[:, :3] = xyz
        if w is not None:
            a[:, 3] = w
        return a

    def _upload(self, s):
        R = self.real
        P = self.preal
        self.pos = self._buf(self._vec4(s.positions, s.radii, P))
        self.vel = self._buf(self._vec4(s.velocities))
        self.omega = self._buf(self._vec4(s.angular_velocities))
        self.vel_pred = self._buf(self._vec4(s.velocities))
        self.omega_pred = self._buf(self._vec4(s.angular_velocities))
        self.force = self._buf(self._vec4(0.0))
        self.torque = self._buf(self._vec4(0.0))
        self.pos_at_build = self._buf(self._vec4(s.positions, s.radii, P))
        # the walls each grain may touch until the next build (clkernels/walls.h): all until the first
        self.wall_near = self._buf(np.full(self.n, -1, np.int32))
        self.mass = self._buf(s.masses.astype(R))
        self.material = self._buf(s.material.astype(np.int32))
        self.replica = self._buf(s.replica.astype(np.int32))
        self.state = self._buf(np.zeros(self.n, np.int32))
        # the work list: the grains the kernels visit (the active ones), refreshed at every rebuild,
        # so that grains removed at the sink or with an ended replica stop costing work
        self.work = self._buf(np.arange(self.n, dtype=np.int32))
        self._set_work_size(self.n)
        self.exit_step = self._buf(np.full(self.n, -1, np.int32))
        self.exit_count = self._buf(np.zeros(self.n_replicas, np.int32))
        self.flags = self._buf(self._flags)
        # PAIR_REAL4S real4 per material pair: (Y*, G*, beta, mu), then the compiled terms' columns
        table = s.pair_table(self.features.terms)
        self.n_materials = table.shape[0]
        self.pair_table = self._buf(table.reshape(self.n_materials ** 2, -1).astype(R))
        reals, ints = pack_walls(list(s.walls), self.n_materials)
        self.wall_real = self._buf(reals.astype(P))
        self.wall_int = self._buf(ints)
        self._wall_on = np.ones((self.n_replicas, max(self.n_walls, 1)), np.int32)
        for k, w in enumerate(s.walls):
            self._wall_on[:, k] = int(w.enabled)
        self.wall_enabled = self._buf(self._wall_on)
        self.wall_shear = self._buf(np.zeros((self.n * max(self.n_walls, 1), self.history_width), R))
        self.exit_z = P(-np.inf if s.exit_z is None else s.exit_z)
        self.sink_z = P(-np.inf if s.sink_z is None else s.sink_z)
        # the replica summary: each replica's grains in id order, and float64 masses and radii
        # (float32 in float32 builds) as the host's sums use them
        self.sreal = np.float32 if self.precision == "float32" else np.float64
        replica = np.asarray(s.replica)
        order = np.argsort(replica, kind="stable").astype(np.int32)
        self.rep_grains = self._buf(order)  # slots in id order (slot = id until a reorder)
        self.rep_start = self._buf(np.searchsorted(replica[order], np.arange(self.n_replicas + 1)).astype(np.int32))
        self.mass_s = self._buf(np.asarray(s.masses, float).astype(self.sreal))
        self.radius_s = self._buf(np.asarray(s.radii, float).astype(self.sreal))
        self.summary = self._empty(4 * self.sreal().itemsize * self.n_replicas)
        self._init_order()

    def _setup_cells(self, s):
        cell, lo, dims = cell_grid(s)
        self.cell_size = cell
        self.cell_lo = lo
        self.cell_dims = dims
        self.n_cells = int(dims.prod()) * self.n_replicas
        self.cell_cap = CELL_CAP
        self.cell_count = self._empty(4 * self.n_cells)
        self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
        self.nb_cap = NEIGHBOUR_CAP
        # contacts each set's pair arrays hold (one per pair, owned by its grain of smaller id), grown
        # on overflow as the list capacity is
        self.pair_cap = PAIRS_PER_GRAIN * self.n + GROUP
        self._nb = [self._nb_buffers(self.nb_cap, self.pair_cap), self._nb_buffers(self.nb_cap, self.pair_cap)]
        self._nb_cur = 0
        self._pair_out_cap = 0
        self._ensure_pair_out()

    def _nb_buffers(self, cap, pair_cap):
        """One neighbour-list set (clkernels/common.h): per grain count, lower (its entries of smaller id)
        and offset (its block of contacts); per list entry index and pair (the link of a lower entry);
        per contact the history. Counts and lowers start at zero (no lists yet)."""
        n = self.n
        nb = {"cap": cap, "pair_cap": pair_cap, "count": self._empty(4 * n), "lower": self._empty(4 * n),
              "offset": self._empty(4 * n), "index": self._empty(4 * n * cap), "pair": self._empty(4 * n * cap),
              "shear": self._empty(self.history_width * self.real().itemsize * pair_cap)}
        for what in ("count", "lower"):
            self.cl.enqueue_fill_buffer(self.queue, nb[what], np.int32(0), 0, 4 * n)
        return nb

    def _ensure_pair_out(self):
        """The per-contact results of pair_forces, one array for both sets, as large as the larger."""
        need = max(nb["pair_cap"] for nb in self._nb)
        if need > self._pair_out_cap:
            self._pair_out_cap = need
            self.pair_out = self._empty(self.out_width * self.real().itemsize * need)
            if hasattr(self, "kernel_args"):
                self.kernel_args.update(pair_out=self.pair_out)

    def _setup_step_block(self, fixed):
        """On PoCL's CPU driver (and a build without group packing, not profiled; on another CPU driver
        when step_workers asks): whole blocks of steps in one launch of step_block
        (clkernels/step_block.cl), its workers counted by self.workers."""
        cl = self.cl
        self.workers = None
        self.step_sync = self._buf(np.zeros(STEP_SYNC_INTS, np.int32))  # the workers' meeting point (step_block.cl)
        cpu = bool(self.device.type & cl.device_type.CPU)
        if fixed == 0 or not cpu or self.features.group_pack or self.profile is not None:
            return  # (group packing: no step_block in the program)
        if fixed is None and not block_workers(self.device):
            return  # a CPU driver whose scheduling of work-groups pyclog does not know: kernel launches
        most = int(self.device.max_compute_units)
        if fixed is not None and fixed > most:
            from pyclog.errors import ParameterError

            raise ParameterError("step_workers", fixed, f"0 (one launch per kernel) or 1 to {most} (the compute "
                                 f"units of {self.device.name.strip()})")
        self.workers = StepWorkers(most, fixed)
        self._device_lock = device_lock(self.device)

    def _kernels(self):
        """The step's kernels, bound by name to one argument table (set_arg costs more than a launch):
        one instance of each per parity of the step number (their argument `parity`)."""
        R, P, i32 = self.real, self.preal, np.int32
        sc = self.scene
        self.kernel_args = ArgumentTable({
            "n_work": i32(self.n_work), "work": self.work, "dt": R(self.dt), "gravity": self._real4(*sc.gravity, 0.0),
            "pos": self.pos, "vel": self.vel, "omega": self.omega, "vel_pred": self.vel_pred,
            "omega_pred": self.omega_pred, "force": self.force, "torque": self.torque, "mass": self.mass,
            "material": self.material, "replica": self.replica, "state": self.state, "flags": self.flags,
            "pos_at_build": self.pos_at_build, "grain_id": self.grain_id, "half_skin": P(0.5 * sc.skin), "skin": P(sc.skin),
            **self._cell_args(), "cell_count": self.cell_count, "cell_grains": self.cell_grains,
            "cell_cap": i32(self.cell_cap), **self._nb_args(),
            "pair_table": self.pair_table, "n_materials": i32(self.n_materials), "n_walls": i32(self.n_walls),
            "wall_real": self.wall_real, "wall_int": self.wall_int, "wall_enabled": self.wall_enabled,
            "wall_shear": self.wall_shear, "wall_near": self.wall_near, "max_overlap_fraction": R(sc.max_overlap_fraction),
            "max_omega_dt": R(sc.max_omega_dt), "max_speed": R(sc.max_speed), "exit_z": self.exit_z,
            "sink_z": self.sink_z, "exit_step": self.exit_step, "exit_count": self.exit_count,
            "n_replicas": i32(self.n_replicas), "rep_start": self.rep_start, "rep_grains": self.rep_grains,
            "mass_s": self.mass_s, "radius_s": self.radius_s, "summary": self.summary, "pair_out": self.pair_out,
            **self._mesh_arg_values,
        })
        self.kernel_args.values["step_sync"] = self.step_sync
        p = self.program
        self.k_force = self.cl.Kernel(p, "contact_forces")
        self.k_pair_eval = self.cl.Kernel(p, "pair_forces")  # with its own dt_shear, outside the step loop
        self.k_link = self.cl.Kernel(p, "link_pairs")
        self.k_summary = self.cl.Kernel(p, "replica_summary")
        self.k_kick_drift, self.k_bin, self.k_nb, self.k_step = (
            [self.kernel_args.bind(self.cl.Kernel(p, name), parity=i32(parity)) for parity in (0, 1)]
            for name in ("kick_drift", "bin_grains", "build_neighbours", "forces_and_kick"))
        self.k_pair = [self.kernel_args.bind(self.cl.Kernel(p, "pair_forces"), parity=i32(parity), dt_shear=R(self.dt))
                       for parity in (0, 1)]
        if self.workers is not None:
            self.k_block = self.kernel_args.bind(self.cl.Kernel(p, "step_block"), n_steps=i32(0), first_parity=i32(0))
            names = arg_names(self.k_block)
            self._block_arg = {"n_steps": names.index("n_steps"), "first_parity": names.index("first_parity")}
            self._block_set = (0, 0)

    def _nb_args(self):
        """Both neighbour-list sets (their arrays and capacities): the device picks the current one."""
        return {f"{what}_{k}": (np.int32(nb[what]) if what in ("cap", "pair_cap") else nb[what])
                for k, nb in enumerate(self._nb)
                for what in ("count", "index", "lower", "offset", "pair", "shear", "cap", "pair_cap")}

    def _set_nb_args(self):
        self._ensure_pair_out()
        self.kernel_args.update(**self._nb_args())

    # ---- neighbour lists -----------------------------------------------------------------------
    def _real4(self, x, y, z, w, real=None):
        """A real4 (or preal4) kernel argument, each component rounded to the build's precision."""
        from pyopencl import cltypes

        R = real or self.real
        return cltypes.make_double4(x, y, z, w) if R is np.float64 else cltypes.make_float4(
            *(R(v) for v in (x, y, z, w)))

    def _cell_args(self):
        """The cell grid: cell_lo = (its lowest corner, 1 / the cell side) and cell_n = (cells along x, y, z, 0)."""
        from pyopencl import cltypes

        lo, d = self.cell_lo, self.cell_dims
        return {"cell_lo": self._real4(lo[0], lo[1], lo[2], 1.0 / self.cell_size, self.preal),
                "cell_n": cltypes.make_int4(int(d[0]), int(d[1]), int(d[2]), 0)}

    def _set_work_size(self, n_work):
        self.n_work = int(n_work)
        self._global = (max(int(math.ceil(self.n_work / GROUP)), 1) * GROUP,)

    def _refresh_work(self):
        """Visit only the active grains from now on (the work list holds their slots, ascending)."""
        self._sunk_at_refresh = int(self._flags[FLAG_SUNK])
        state = self._read(self.state, (self.n,), np.int32)
        if (state == GRAIN_LEAVING).any():  # nobody visits them again to finish their removal
            state[state == GRAIN_LEAVING] = GRAIN_REMOVED
            self.cl.enqueue_copy(self.queue, self.state, state)
        active = np.flatnonzero(state == GRAIN_ACTIVE).astype(np.int32)
        if active.size == self.n_work:
            return
        # grains leaving the work list keep no force or torque (nobody visits them again)
        for buf in (self.force, self.torque):
            values = self._read(buf, (self.n, 4), self.real)
            values[state != GRAIN_ACTIVE] = 0
            self.cl.enqueue_copy(self.queue, buf, values)
        if active.size:
            self.cl.enqueue_copy(self.queue, self.work, active)
        self._set_work_size(active.size)
        self.kernel_args.update(n_work=np.int32(self.n_work))

    def _write_flags(self, build_parity=None):
        """Reset the status slots on the device, keeping the step counter, the current list set, the
        counts and the rebuild requests; build_parity: also request a build in that parity's slot."""
        kept = self._flags[list(KEPT_FLAGS)].copy()
        self._flags[:] = 0
        self._flags[list(KEPT_FLAGS)] = kept
        self._flags[FLAG_GRAIN] = NO_GRAIN
        if build_parity is not None:
            self._flags[REBUILD_SLOT[build_parity]] = 1
        self.cl.enqueue_copy(self.queue, self.flags, self._flags)

    def _read_flags(self):
        self.cl.enqueue_copy(self.queue, self._flags, self.flags, is_blocking=True)
        self.step_count = int(self._flags[FLAG_STEP])
        # a build in the last step is settled by the next drift: its set is already the current one
        self._nb_cur = int(self._flags[FLAG_NB_CUR] ^ self._flags[REBUILD_SLOT[self.step_count % 2]])
        return self._flags

    def _settle(self):
        """Settle a build of the last step on the host, as the next drift would."""
        last = REBUILD_SLOT[self.step_count % 2]
        if self._flags[last]:
            self._flags[FLAG_NB_CUR] ^= 1
            self._flags[FLAG_REBUILDS] += 1
            self._flags[last] = 0
        self._flags[REBUILD_SLOT[1 - self.step_count % 2]] = 0

    def _build(self, parity):
        """Build the set after FLAG_NB_CUR from it with the kernels of that parity, growing the
        capacities until they suffice."""
        cl, q = self.cl, self.queue
        new = 1 - int(self._flags[FLAG_NB_CUR])
        while True:
            if self._nb[new]["cap"] < self.nb_cap or self._nb[new]["pair_cap"] < self.pair_cap:
                self._nb[new] = self._nb_buffers(self.nb_cap, self.pair_cap)
                self._set_nb_args()
            self._write_flags(build_parity=parity)
            cl.enqueue_fill_buffer(q, self.cell_count, np.int32(0), 0, 4 * self.n_cells)
            cl.enqueue_nd_range_kernel(q, self.k_bin[parity], self._global, None)
            cl.enqueue_nd_range_kernel(q, self.k_nb[parity], self._global, (GROUP,) if self.features.group_pack else None)
            cl.enqueue_copy(q, self._flags, self.flags, is_blocking=True)
            status = int(self._flags[FLAG_STATUS])
            if status & STATUS_CELL_OVERFLOW:
                self.cell_cap = int(self._flags[FLAG_CELL_NEEDED] * 1.25) + 1
                self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
                self.kernel_args.update(cell_grains=self.cell_grains, cell_cap=np.int32(self.cell_cap))
                continue
            if status & STATUS_NB_OVERFLOW:
                self.nb_cap = int(self._flags[FLAG_NB_NEEDED] * 1.25) + 1
                continue
            if status & STATUS_PAIR_OVERFLOW:
                self.pair_cap = int(self._flags[FLAG_PAIRS] * 1.25) + 1
                continue
            break
        # the lower entries of the new lists find their pairs (device loop builds: in forces_and_kick)
        self._link(new)
        old = 1 - new
        if self._nb[old]["cap"] < self.nb_cap or self._nb[old]["pair_cap"] < self.pair_cap:
            # the next build writes the old set: as large as the new
            self._nb[old] = self._nb_buffers(self.nb_cap, self.pair_cap)
            self._set_nb_args()
        # device builds start from empty cells
        cl.enqueue_fill_buffer(q, self.cell_count, np.int32(0), 0, 4 * self.n_cells)

    def _link(self, which):
        k = self.k_link
        k(self.queue, self._global, None, *self.kernel_args.args_for(k, link_set=np.int32(which)))

    def _rebuild(self):
        """Rebuild the neighbour lists now, from the host."""
        with self._timed("host build"):
            self._rebuild_now()
            self.finish()

    def _rebuild_now(self):
        if self.k_step:
            self._refresh_work()
        self._settle()
        parity = (self.step_count + 1) % 2  # a slot that no step has a request in
        self._build(parity)
        self._flags[FLAG_NB_CUR] ^= 1
        self._flags[REBUILD_SLOT[parity]] = 0
        self._nb_cur = int(self._flags[FLAG_NB_CUR])
        self._host_rebuilds += 1
        self._write_flags()

    @property
    def rebuilds(self) -> int:
        """Neighbour-list builds so far (those the device decided and those the host asked for)."""
        return self._host_rebuilds + int(self._flags[FLAG_REBUILDS] + self._flags[REBUILD_SLOT[self.step_count % 2]])

    # ---- the step ------------------------------------------------------------------------------
    def _compute_forces(self, dt_shear):
        """Evaluate the forces of the current lists now (no step; the flags name the current set)."""
        own = {"dt_shear": self.real(dt_shear), "parity": np.int32(0)}
        for k in (self.k_pair_eval, self.k_force):
            k(self.queue, self._global, None, *self.kernel_args.args_for(k, **own))

    def step(self, n_steps: int = 1):
        """Advance every replica by n_steps time steps (in blocks of block_steps, one read of the
        flags per block)."""
        cl, q = self.cl, self.queue
        target = self.step_count + int(n_steps)
        kernels = [[k[parity] for k in (self.k_kick_drift, self.k_bin, self.k_nb, self.k_pair, self.k_step)]
                   for parity in (0, 1)]
        build_local = (GROUP,) if self.features.group_pack else None  # a build packing per work-group
        local = [None, None, build_local, None, None]
        prof = self.profile
        names = [k.function_name for k in kernels[0]]
        while self.step_count < target:
            if self._reorder_due():
                with self._timed("reorder"):
                    self.reorder()
            t0, steps0, rebuilds0 = (time.perf_counter(), self.step_count, self.rebuilds) if prof else (0, 0, 0)
            if self.workers is None:
                for s in range(self.step_count + 1, min(self.step_count + self.block_steps, target) + 1):
                    for name, kernel, size in zip(names, kernels[s % 2], local, strict=True):
                        ev = cl.enqueue_nd_range_kernel(q, kernel, self._global, size)
                        if prof:
                            prof.launched(name, ev)
                with self._timed("read flags"):
                    flags = self._read_flags()
            else:
                flags = self._step_block(target)
            if prof:
                prof.collect()
                prof.counted(self.step_count - steps0, self.rebuilds - rebuilds0, time.perf_counter() - t0)
            # an instability flagged by a step's forces halts the block at the next drift (the host
            # always reported it there, after that drift); at the end of the call, at once
            if flags[FLAG_HALT]:
                self._raise_instability()
            if flags[FLAG_OVERFLOW]:
                with self._timed("overflow"):
                    self._resume_after_overflow()
            # shorten the work list once a sixteenth of it has sunk (reading the states costs O(N))
            if flags[FLAG_SUNK] - self._sunk_at_refresh > self.n_work // 16:
                with self._timed("work list"):
                    self._refresh_work()
        if self._flags[FLAG_STATUS] & UNSTABLE:
            self._raise_instability()

    def _step_block(self, target: int) -> np.ndarray:
        """One block of steps (at most block_steps, fewer for a try of the other worker count, none past
        target) in one launch of step_block; returns the flags read after it."""
        workers, steps = self.workers.pick(self.block_steps)
        # above 1 worker, the device's lock: another engine of this process with a block of several
        # workers on the device would keep some of them waiting
        locked = workers > 1 and self._device_lock.acquire(blocking=False)
        workers = workers if locked else 1
        first, last = self.step_count + 1, min(self.step_count + steps, target)
        t0 = time.perf_counter()
        try:
            wanted = (last - first + 1, first % 2)
            if wanted != self._block_set:
                for name, value in zip(("n_steps", "first_parity"), wanted, strict=True):
                    self.k_block.set_arg(self._block_arg[name], np.int32(value))
                self._block_set = wanted
            self.cl.enqueue_nd_range_kernel(self.queue, self.k_block, (workers,), (1,))
            flags = self._read_flags()
        finally:
            if locked:
                self._device_lock.release()
        self.workers.took(workers, time.perf_counter() - t0, last - first + 1)
        if flags[FLAG_SYNC_FAILED]:
            self._sync_failed(workers)
        return flags

    def _sync_failed(self, workers: int):
        from pyclog.errors import DeviceError

        self.cl.enqueue_fill_buffer(self.queue, self.step_sync, np.int32(0), 0, self.step_sync.size)
        raise DeviceError(
            f"a block of steps ran with {workers} workers on {self.device.name.strip()}, which did not run them all at "
            "once (a worker waited seconds for the others), so the block stopped part-way and this simulation's "
            "state is no longer valid. Run with PYCLOG_STEP_WORKERS=1 (one worker a block) or 0 (one launch per "
            "kernel); both give the same results")

    def _timed(self, task):
        """A host task, timed when profiling (its device work finished inside it)."""
        if self.profile is None:
            return contextlib.nullcontext()
        return self.profile.host(task)

    def _resume_after_overflow(self):
        """The build of step step_count overflowed a capacity (the drift of that step is done, its
        forces are not): build again with larger buffers, from the same positions and the same old
        lists, then finish the step, as if the capacity had sufficed."""
        parity = self.step_count % 2
        self._build(parity)  # the request stays: forces_and_kick uses the new set, the next drift settles it
        self._write_flags()
        self._nb_cur = int(self._flags[FLAG_NB_CUR] ^ 1)
        for k in (self.k_pair[parity], self.k_step[parity]):
            self.cl.enqueue_nd_range_kernel(self.queue, k, self._global, None)

    def _check_flags(self, at_start=False):
        self._read_flags()
        if self._flags[FLAG_STATUS] & UNSTABLE:
            self._raise_instability(at_start)

    def _raise_instability(self, at_start=False):
        raise instability_error(self, at_start)

    # ---- control -------------------------------------------------------------------------------
    @property
    def time(self) -> float:
        """Simulated time, s."""
        return self.step_count * self.dt

    def set_wall(self, wall: int | str, enabled: bool, replicas=None):
        """Switch wall (index or name) on or off, for all replicas or the given ones."""
        k = wall if isinstance(wall, int) else [w.name for w in self.scene.walls].index(wall)
        rows = slice(None) if replicas is None else np.atleast_1d(replicas)
        self._wall_on[rows, k] = int(bool(enabled))
        self.cl.enqueue_copy(self.queue, self.wall_enabled, self._wall_on)

    def wall_enabled_for(self, replica: int = 0) -> np.ndarray:
        return self._wall_on[replica, : self.n_walls].astype(bool)

    def remove_grains(self, mask):
        """Take grains out of the simulation (they keep their last position and cost nothing)."""
        state = self.grain_state()
        state[np.asarray(mask, bool)] = GRAIN_REMOVED
        self.cl.enqueue_copy(self.queue, self.state, np.ascontiguousarray(self._by_slot(state)))
        self._refresh_work()
        self.finish()

    def set_velocities(self, velocities=None, angular_velocities=None):
        """Impose the velocities (N, 3; m/s) and/or the spins (N, 3; rad/s) of every grain between steps.

        The next step starts from them (its first half kick still uses the forces of the last step).
        Both the current and the predicted values the next force evaluation sees are replaced.
        """
        from pyclog.errors import ParameterError

        for name, values, bufs in (("velocities", velocities, (self.vel, self.vel_pred)),
                                   ("angular_velocities", angular_velocities, (self.omega, self.omega_pred))):
            if values is None:
                continue
            a = np.asarray(values, float)
            if a.shape != (self.n, 3):
                raise ParameterError(name, f"array of shape {a.shape}", f"must have shape ({self.n}, 3)")
            if not np.isfinite(a).all():
                raise ParameterError(name, "non-finite values", "must be finite")
            if name == "angular_velocities" and not self.features.friction and np.any(a):
                raise ParameterError(name, "non-zero spins", "rotation is compiled out of this build (mu = 0): spins must be 0")
            for buf in bufs:
                self.cl.enqueue_copy(self.queue, buf, self._vec4(self._by_slot(a)))
        self.finish()

    def finish(self):
        self.queue.finish()
        if self._huge_pages:
            self._huge_pages.release()

    def replica_summary(self, reach: float, hole_radius: float, centre=(0.0, 0.0, 0.0)) -> ReplicaSummary:
        """Per-replica exits, kinetic energy and outlet state (see ReplicaSummary), reading O(replicas)
        bytes: reach (m) bounds the 3D distance from centre of the grains whose speed counts;
        hole_radius (m) is the outlet's, whose axis passes through centre. The hopper protocol passes
        pyclog.hopper.outlet_region.summary_parameters(), where the outlet region is defined."""
        S = self.sreal
        k = self.k_summary
        cx, cy, cz = (S(c) for c in centre)
        k.set_args(*self.kernel_args.args_for(k, cx=cx, cy=cy, cz=cz, reach=S(reach), hole_radius=S(hole_radius)))
        size = max(int(math.ceil(self.n_replicas / GROUP)), 1) * GROUP
        self.cl.enqueue_nd_range_kernel(self.queue, k, (size,), None)
        out = self._read(self.summary, (self.n_replicas, 4), S).astype(float)
        return ReplicaSummary(self.exit_counts(), out[:, 0], out[:, 1], out[:, 2].astype(int), out[:, 3].astype(int))

    def reserve(self, neighbours: int = 0, per_cell: int = 0):
        """Grow the neighbour-list capacity (per grain) and the cell capacity (grains per cell) to at
        least these now, and rebuild: later builds then need no overflow round trip. Results do not
        depend on the capacities."""
        if per_cell > self.cell_cap:
            self.cell_cap = int(per_cell)
            self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
            self.kernel_args.update(cell_grains=self.cell_grains, cell_cap=np.int32(self.cell_cap))
        self.nb_cap = max(self.nb_cap, int(neighbours))
        self._set_nb_args()
        self._rebuild()

    def device_bytes(self, layout: str = "pairs") -> dict[str, int]:
        """The device memory of this batch's buffers at its current capacities, by group
        (pyclog.core.memory.device_bytes; the reorder scratch counted as allocated at the first reorder)."""
        from pyclog.core.memory import device_bytes

        return device_bytes(self.n, self.precision, terms=self.features.terms, n_walls=self.n_walls,
                            n_replicas=self.n_replicas, n_materials=self.n_materials, n_cells=self.n_cells,
                            cell_cap=self.cell_cap, nb_cap=max(nb["cap"] for nb in self._nb),
                            pair_cap=max(nb["pair_cap"] for nb in self._nb), layout=layout)

    def force_rebuild(self):
        """Rebuild the neighbour lists now (tests use this to check that history survives)."""
        self._rebuild()
