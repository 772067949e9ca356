"""The OpenCL engine: device buffers for a batch of replicas and the velocity-Verlet step loop.

One step: kick_drift -> [bin_grains, build_neighbours: a rebuild of the neighbour lists, when a grain
moved more than half the skin; otherwise they return at once] -> forces_and_kick (the forces and the
closing half kick). The rebuild is decided on the device, so the host enqueues a block of ``block_steps`` steps and
reads the small flags buffer once per block: the step counter, the rebuild count, and the status that
stops a block early (an instability, reported with its step and grains; or a neighbour-list or cell
capacity overflow, after which the host grows the buffers and resumes the same step, with the same
result as if the capacity had been large enough). Everything else stays on the device until asked for.
"""

from __future__ import annotations

import math
import warnings
from dataclasses import dataclass

import numpy as np

from . import device as devmod
from .errors import InstabilityError, PrecisionWarning
from .features import Features
from .precision import float32_problems
from .walls import pack_walls

# flag slots and status bits, as in clkernels/common.h
FLAG_REBUILD, FLAG_STATUS, FLAG_GRAIN, FLAG_NB_NEEDED, FLAG_CELL_NEEDED, FLAG_OMEGA_DT = 0, 1, 2, 3, 4, 5
FLAG_STEP, FLAG_HALT, FLAG_HALT_DRIFT, FLAG_NB_CUR, FLAG_REBUILDS, FLAG_SUNK, FLAG_OVERFLOW = 6, 7, 8, 9, 10, 11, 12
FLAG_REBUILD_ODD, N_FLAGS = 13, 16
REBUILD_SLOT = (FLAG_REBUILD, FLAG_REBUILD_ODD)  # the rebuild request of even and odd steps
STATUS_NAN, STATUS_OVERLAP, STATUS_SPEED, STATUS_NB_OVERFLOW, STATUS_CELL_OVERFLOW = 1, 2, 4, 8, 16
STATUS_DAMPING, STATUS_UNRESOLVED = 32, 64
UNSTABLE = STATUS_NAN | STATUS_OVERLAP | STATUS_SPEED | STATUS_DAMPING | STATUS_UNRESOLVED
GRAIN_ACTIVE, GRAIN_REMOVED, GRAIN_LEAVING = 0, 1, 2
# the slots the device keeps from block to block; the host rewrites the others when it resets the flags
KEPT_FLAGS = (FLAG_STEP, FLAG_NB_CUR, FLAG_REBUILDS, FLAG_SUNK, FLAG_REBUILD, FLAG_REBUILD_ODD)
INT_MAX = 2**31 - 1
GROUP = 64
MAX_CELLS = 50_000_000
# steps enqueued per read of the flags. Measured on PoCL (2-core Xeon, float64, one 600-grain
# replica of the small preset filling, machine shared, load 9-11; best of 4 x 500 steps, process CPU
# time per step): 1 step a block 1.4e-4 s, 10 to 200 steps 7.3-7.6e-5 s (flat), wall time still
# falling slowly up to 200 (1.4-1.6e-4 s under that load). 100 also hides a GPU's round trip of
# tens of microseconds, and an instability then costs at most 99 idle steps of launches.
BLOCK_STEPS = 100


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


class Simulation:
    """A scene living on an OpenCL device.

    >>> sim = Simulation(scene)          # default device, float64 where supported
    >>> sim.step(1000)
    >>> sim.positions()                   # (N, 3) m
    """

    def __init__(self, scene, device=None, precision: str | None = None, features: Features | None = None,
                 block_steps: int | None = None):
        """block_steps: steps enqueued between two reads of the flags (default BLOCK_STEPS). Any value
        gives the same trajectory, bitwise; larger ones cost fewer host round trips, and an
        instability stops the block where it happens, so they cost nothing when a run fails."""
        import pyopencl as cl

        from .errors import ParameterError

        block_steps = BLOCK_STEPS if block_steps is None else block_steps
        if isinstance(block_steps, bool) or not isinstance(block_steps, int | np.integer) or not 1 <= block_steps <= 1_000_000:
            raise ParameterError("block_steps", block_steps, "an integer from 1 to 1,000,000 (steps per read of the flags)")
        self.block_steps = int(block_steps)

        self.cl = cl
        self.scene = scene
        self.device = devmod.select_device(device) if device is None or isinstance(device, str | int) else device
        precision = precision or scene.precision or devmod.default_precision(self.device)
        devmod.check_precision(self.device, precision)
        needed = Features.of(scene, precision)
        if features is not None:
            _check_features(features, needed)
        self.features = features or needed
        self.precision = self.features.precision
        # real: velocities, forces, contact law; preal: positions and walls (float64 in "mixed")
        self.real = np.float64 if self.precision == "float64" else np.float32
        self.preal = np.float32 if self.precision == "float32" else np.float64
        if self.precision == "float32":
            for problem in float32_problems(scene):
                warnings.warn(f"float32 precision: {problem}. Use precision 'mixed' (float64 positions, float32 "
                              "contacts) or 'float64'.", PrecisionWarning, stacklevel=2)
        self.ctx, self.queue = devmod.context_and_queue(self.device)
        self.program = devmod.build_program(self.device, self.features)
        self.n = scene.n_grains
        self.n_replicas = scene.n_replicas
        self.n_walls = len(scene.walls)
        self.dt = float(scene.dt)
        self.step_count = 0
        self._host_rebuilds = 0
        self._sunk_at_refresh = 0
        self._flags = np.zeros(N_FLAGS, np.int32)
        self._flags[FLAG_GRAIN] = INT_MAX
        self._upload(scene)
        self._setup_cells(scene)
        self._kernels()
        self._rebuild()
        self._compute_forces(dt_shear=0.0)
        self._check_flags(at_start=True)

    # ---- set-up --------------------------------------------------------------------------------
    def _buf(self, array):
        mf = self.cl.mem_flags
        array = np.ascontiguousarray(array)
        return self.cl.Buffer(self.ctx, mf.READ_WRITE | mf.COPY_HOST_PTR, hostbuf=array)

    def _empty(self, nbytes):
        return self.cl.Buffer(self.ctx, self.cl.mem_flags.READ_WRITE, max(int(nbytes), 4))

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
        table = s.pair_table()
        self.n_materials = table.shape[0]
        self.pair_table = self._buf(table.reshape(-1, 4).astype(R))
        reals, ints = pack_walls(list(s.walls), self.n_materials)
        self.wall_real = self._buf(reals.astype(P))
        self.wall_int = self._buf(ints)
        self._wall_on = np.ones((self.n_replicas, max(self.n_walls, 1)), np.int32)
        for k, w in enumerate(s.walls):
            self._wall_on[:, k] = int(w.enabled)
        self.wall_enabled = self._buf(self._wall_on)
        self.wall_shear = self._buf(np.zeros((self.n * max(self.n_walls, 1), 4), R))
        self.exit_z = P(-np.inf if s.exit_z is None else s.exit_z)
        self.sink_z = P(-np.inf if s.sink_z is None else s.sink_z)
        # the replica summary: each replica's grains in id order, and float64 masses and radii
        # (float32 in float32 builds) as the host's sums use them
        self.sreal = np.float32 if self.precision == "float32" else np.float64
        replica = np.asarray(s.replica)
        order = np.argsort(replica, kind="stable").astype(np.int32)
        self.rep_grains = self._buf(order)
        self.rep_start = self._buf(np.searchsorted(replica[order], np.arange(self.n_replicas + 1)).astype(np.int32))
        self.mass_s = self._buf(np.asarray(s.masses, float).astype(self.sreal))
        self.radius_s = self._buf(np.asarray(s.radii, float).astype(self.sreal))
        self.summary = self._empty(4 * self.sreal().itemsize * self.n_replicas)

    def _setup_cells(self, s):
        lo = s.positions.min(axis=0)
        hi = s.positions.max(axis=0)
        if s.domain is not None:
            lo = np.minimum(lo, s.domain[0])
            hi = np.maximum(hi, s.domain[1])
        for w in s.walls:
            ext = _wall_extent(w)
            if ext is not None:
                lo, hi = np.minimum(lo, ext[0]), np.maximum(hi, ext[1])
        cell = 2.0 * float(s.radii.max()) + s.skin
        lo = lo - cell
        hi = hi + cell
        dims = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
        while dims.prod() * self.n_replicas > MAX_CELLS:
            cell *= 1.25
            dims = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
        self.cell_size = cell
        self.cell_lo = lo
        self.cell_dims = dims
        self.n_cells = int(dims.prod()) * self.n_replicas
        self.cell_cap = 8
        self.cell_count = self._empty(4 * self.n_cells)
        self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
        self.nb_cap = 16
        self._nb = [self._nb_buffers(self.nb_cap), self._nb_buffers(self.nb_cap)]
        self._nb_cur = 0
        zero = np.zeros(self.n, np.int32)
        for nb in self._nb:
            self.cl.enqueue_copy(self.queue, nb["count"], zero)

    def _nb_buffers(self, cap):
        return {"cap": cap, "count": self._empty(4 * self.n), "index": self._empty(4 * self.n * cap),
                "shear": self._empty(4 * self.real().itemsize * self.n * cap)}

    def _kernels(self):
        """The step's kernels, with their arguments set once (set_arg costs more than a launch): one
        instance of each per parity of the step number (their last argument)."""
        p, R, i32 = self.program, self.real, np.int32
        g = [R(x) for x in self.scene.gravity]
        self.k_force = self.cl.Kernel(p, "contact_forces")
        self.k_summary = self.cl.Kernel(p, "replica_summary")
        self.k_kick_drift, self.k_bin, self.k_nb, self.k_step = [], [], [], []
        for parity in (0, 1):
            drift, bin_, nb, step = (self.cl.Kernel(p, name) for name in
                                     ("kick_drift", "bin_grains", "build_neighbours", "forces_and_kick"))
            drift.set_args(i32(self.n_work), self.work, R(self.dt), *g, self.pos, self.vel, self.omega, self.vel_pred,
                           self.omega_pred, self.force, self.torque, self.mass, self.state,
                           self.pos_at_build, self.preal(0.5 * self.scene.skin), self.flags, i32(parity))
            bin_.set_args(i32(self.n_work), self.work, self.pos, self.replica, self.state, *self._cell_args(),
                          self.cell_count, self.cell_grains, i32(self.cell_cap), self.flags, i32(parity))
            step.set_args(i32(self.n_work), self.work, R(self.dt), *g, self.pos, self.vel, self.omega, self.vel_pred,
                          self.omega_pred, self.mass, self.material, self.replica, self.state, *self._nb_args(),
                          self.pair_table, i32(self.n_materials), i32(self.n_walls), self.wall_real, self.wall_int,
                          self.wall_enabled, self.wall_shear, R(self.scene.max_overlap_fraction),
                          R(self.scene.max_omega_dt), *self._cell_args(), self.cell_count, self.exit_z, self.sink_z,
                          self.exit_step, self.exit_count, R(self.scene.max_speed), self.force, self.torque,
                          self.flags, i32(parity))
            self.k_kick_drift.append(drift)
            self.k_bin.append(bin_)
            self.k_nb.append(nb)
            self.k_step.append(step)
        self._set_nb_args()

    def _per_grain_kernels(self):
        return self.k_kick_drift + self.k_bin + self.k_nb + self.k_step

    def _nb_args(self):
        """Both neighbour-list sets (count, index, shear, capacity): the device picks the current one."""
        return [x for nb in self._nb for x in (nb["count"], nb["index"], nb["shear"], np.int32(nb["cap"]))]

    def _set_nb_args(self):
        args = self._nb_args()
        for parity in (0, 1):
            for k, a in enumerate(args):
                self.k_step[parity].set_arg(15 + k, a)
            self.k_nb[parity].set_args(np.int32(self.n_work), self.work, self.pos, self.replica, self.state,
                                       *self._cell_args(), self.cell_count, self.cell_grains, np.int32(self.cell_cap),
                                       self.preal(self.scene.skin), *args, self.pos_at_build, self.flags,
                                       np.int32(parity))

    # ---- neighbour lists -----------------------------------------------------------------------
    def _cell_args(self):
        R, i32 = self.preal, np.int32
        lo, d = self.cell_lo, self.cell_dims
        return [R(lo[0]), R(lo[1]), R(lo[2]), R(1.0 / self.cell_size), i32(d[0]), i32(d[1]), i32(d[2])]

    def _set_work_size(self, n_work):
        self.n_work = int(n_work)
        self._global = (max(int(math.ceil(self.n_work / GROUP)), 1) * GROUP,)

    def _refresh_work(self):
        """Visit only the active grains from now on (the work list holds their ids, ascending)."""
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
        for k in self._per_grain_kernels():
            k.set_arg(0, np.int32(self.n_work))

    def _write_flags(self, build_parity=None):
        """Reset the status slots on the device, keeping the step counter, the current list set, the
        counts and the rebuild requests; build_parity: also request a build in that parity's slot."""
        kept = self._flags[list(KEPT_FLAGS)].copy()
        self._flags[:] = 0
        self._flags[list(KEPT_FLAGS)] = kept
        self._flags[FLAG_GRAIN] = INT_MAX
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
            if self._nb[new]["cap"] < self.nb_cap:
                self._nb[new] = self._nb_buffers(self.nb_cap)
                self._set_nb_args()
            self._write_flags(build_parity=parity)
            cl.enqueue_fill_buffer(q, self.cell_count, np.int32(0), 0, 4 * self.n_cells)
            cl.enqueue_nd_range_kernel(q, self.k_bin[parity], self._global, None)
            cl.enqueue_nd_range_kernel(q, self.k_nb[parity], self._global, None)
            cl.enqueue_copy(q, self._flags, self.flags, is_blocking=True)
            status = int(self._flags[FLAG_STATUS])
            if status & STATUS_CELL_OVERFLOW:
                self.cell_cap = int(self._flags[FLAG_CELL_NEEDED] * 1.25) + 1
                self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
                for k in self.k_bin + self.k_nb:
                    k.set_arg(13, self.cell_grains)
                    k.set_arg(14, np.int32(self.cell_cap))
                continue
            if status & STATUS_NB_OVERFLOW:
                self.nb_cap = int(self._flags[FLAG_NB_NEEDED] * 1.25) + 1
                continue
            break
        old = 1 - new
        if self._nb[old]["cap"] < self.nb_cap:  # the next build writes the old set: as large as the new
            self._nb[old] = self._nb_buffers(self.nb_cap)
            self._set_nb_args()
        # device builds start from empty cells
        cl.enqueue_fill_buffer(q, self.cell_count, np.int32(0), 0, 4 * self.n_cells)

    def _rebuild(self):
        """Rebuild the neighbour lists now, from the host."""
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
        R, i32 = self.real, np.int32
        nb = self._nb[self._nb_cur]
        self.k_force(self.queue, self._global, None, i32(self.n_work), self.work, R(dt_shear), self.pos, self.vel_pred,
                     self.omega_pred, self.mass, self.material, self.replica, self.state, nb["count"],
                     nb["index"], nb["shear"], i32(nb["cap"]), self.pair_table, i32(self.n_materials),
                     i32(self.n_walls), self.wall_real, self.wall_int, self.wall_enabled, self.wall_shear,
                     R(self.scene.max_overlap_fraction), R(self.scene.max_omega_dt), self.force, self.torque, self.flags)

    def step(self, n_steps: int = 1):
        """Advance every replica by n_steps time steps (in blocks of block_steps, one read of the
        flags per block)."""
        cl, q = self.cl, self.queue
        target = self.step_count + int(n_steps)
        kernels = [[k[parity] for k in (self.k_kick_drift, self.k_bin, self.k_nb, self.k_step)] for parity in (0, 1)]
        while self.step_count < target:
            for s in range(self.step_count + 1, min(self.step_count + self.block_steps, target) + 1):
                for kernel in kernels[s % 2]:
                    cl.enqueue_nd_range_kernel(q, kernel, self._global, None)
            flags = self._read_flags()
            # an instability flagged by a step's forces halts the block at the next drift (the host
            # always reported it there, after that drift); at the end of the call, at once
            if flags[FLAG_HALT]:
                self._raise_instability()
            if flags[FLAG_OVERFLOW]:
                self._resume_after_overflow()
            # shorten the work list once a sixteenth of it has sunk (reading the states costs O(N))
            if flags[FLAG_SUNK] - self._sunk_at_refresh > self.n_work // 16:
                self._refresh_work()
        if self._flags[FLAG_STATUS] & UNSTABLE:
            self._raise_instability()

    def _resume_after_overflow(self):
        """The build of step step_count overflowed a capacity (the drift of that step is done, its
        forces are not): build again with larger buffers, from the same positions and the same old
        lists, then finish the step, as if the capacity had sufficed."""
        parity = self.step_count % 2
        self._build(parity)  # the request stays: forces_and_kick uses the new set, the next drift settles it
        self._write_flags()
        self._nb_cur = int(self._flags[FLAG_NB_CUR] ^ 1)
        self.cl.enqueue_nd_range_kernel(self.queue, self.k_step[parity], self._global, None)

    def _check_flags(self, at_start=False):
        self._read_flags()
        if self._flags[FLAG_STATUS] & UNSTABLE:
            self._raise_instability(at_start)

    def _raise_instability(self, at_start=False):
        status, grain = int(self._flags[FLAG_STATUS]), int(self._flags[FLAG_GRAIN])
        omega_dt = 1e-4 * int(self._flags[FLAG_OMEGA_DT])
        reasons = []
        if status & STATUS_NAN:
            reasons.append("NaN or Inf in a position or velocity")
        if status & STATUS_OVERLAP:
            reasons.append(f"an overlap above {self.scene.max_overlap_fraction:g} of the grain radius")
        if status & STATUS_SPEED:
            reasons.append(f"a speed above max_speed = {self.scene.max_speed:g} m/s (energy blow-up)")
        if status & STATUS_DAMPING:
            reasons.append("a contact damped too strongly for the step (gamma_n dt / m* > 1: the explicit "
                           "integration of the damping turns unstable; raise the restitution or reduce dt)")
        if status & STATUS_UNRESOLVED:
            reasons.append(f"a contact too stiff for the step (omega dt = {omega_dt:.4g} > max_omega_dt = "
                           f"{self.scene.max_omega_dt:g}: a normal impact then lasts only ~{4.0 / omega_dt:.1f} steps "
                           "and its restitution is wrong, above 1 too; or a sticking tangential spring has stayed "
                           "that stiff for 20 steps, and its motion drifts)")
        grains = self._bad_grains(status, grain)
        raise InstabilityError(" and ".join(reasons), self.step_count, self.time, grains,
                               self._advice(status, at_start, omega_dt, grains))

    def _advice(self, status, at_start, omega_dt, grains):
        """What to change, by cause: a step too long for the contacts, or grains too soft for the impacts."""
        tr = self.scene.rayleigh_time
        step = (f"The time step dt = {self.dt:.3g} s is {self.dt / tr:.3g} x the Rayleigh time ({tr:.3g} s)")
        if at_start and status & STATUS_OVERLAP:
            return "The grains were inserted overlapping: place them further apart."
        if status & STATUS_UNRESOLVED:
            dt_ok = self.dt * 0.5 / omega_dt  # omega dt = 0.5: ~8 steps per impact, e within ~2% (issue 6 sweep)
            return (f"{step}: reduce dt to {dt_ok:.3g} s ({dt_ok / tr:.3g} x the Rayleigh time, about 8 steps per "
                    "impact) or less, or soften the "
                    "grains (a smaller Young's modulus: omega grows as E^(2/5) v^(1/5) in an impact), or make the impacts slower.")
        if status & STATUS_OVERLAP and not status & (STATUS_NAN | STATUS_SPEED | STATUS_DAMPING):
            # the step resolves the contact (omega dt below the limit): the overlap is the model's own
            return ("The grains are too soft for the impacts: " + self._soft_impact_speed(grains)
                    + " Use stiffer grains (a larger Young's modulus: the peak overlap scales as E^(-2/5) v^(4/5)) or "
                    f"slower impacts, or raise max_overlap_fraction ({self.scene.max_overlap_fraction:g}) if such "
                    "overlaps are acceptable; a smaller step does not reduce them.")
        return (f"{step}: reduce dt (0.1-0.3 x the Rayleigh time is safe) or soften the grains "
                "(smaller Young's modulus, which lengthens the contacts); also check that no grains "
                "start overlapping and that impact speeds are below max_speed.")

    def _soft_impact_speed(self, grains):
        """The head-on impact speed at which the first named pair reaches the overlap limit (Hertz)."""
        from . import materials as mat

        if not grains:
            return ""
        sc, x = self.scene, self.positions()
        i, j = grains[0], None
        gaps = [(np.linalg.norm(x[i] - x[k]) - sc.radii[i] - sc.radii[k], k) for k in grains[1:]
                if sc.replica[k] == sc.replica[i]]
        if gaps and min(gaps)[0] < 0:
            j = min(gaps)[1]
        mi, ri = sc.materials[sc.material[i]], sc.radii[i]
        if j is None:  # a wall: R* = R_i, m* = m_i
            y, r_eff, m_eff, what = mat.effective_young(mi, mi), ri, sc.masses[i], f"grain {i} and a wall"
        else:
            mj, rj = sc.materials[sc.material[j]], sc.radii[j]
            y, r_eff = mat.effective_young(mi, mj), ri * rj / (ri + rj)
            m_eff, what = sc.masses[i] * sc.masses[j] / (sc.masses[i] + sc.masses[j]), f"grains {i} and {j}"
            ri = min(ri, rj)
        # the peak overlap grows as v^(4/5): invert the Hertz peak overlap of a 1 m/s impact
        v = (sc.max_overlap_fraction * ri / mat.hertz_peak_overlap(y, r_eff, m_eff, 1.0)) ** 1.25
        return f"{what} reach an overlap of {sc.max_overlap_fraction:g} R in a head-on impact at {v:.3g} m/s."

    def _bad_grains(self, status, first):
        """Every grain involved (at most 16 named): the kernels flag the smallest id; the rest are
        found here from the state."""
        grains = set() if first == INT_MAX else {first}
        x, v, on = self.positions(), self.velocities(), self.active()
        if status & STATUS_NAN:
            grains |= set(np.flatnonzero(~(np.isfinite(x).all(1) & np.isfinite(v).all(1)))[:16].tolist())
        if status & STATUS_SPEED:
            grains |= set(np.flatnonzero(on & (np.linalg.norm(v, axis=1) > self.scene.max_speed))[:16].tolist())
        if status & STATUS_OVERLAP and np.isfinite(x[on]).all():
            from scipy.spatial import cKDTree

            idx = np.flatnonzero(on)
            r, rep = self.scene.radii, self.scene.replica
            for a, b in cKDTree(x[idx]).query_pairs(2 * float(r.max())):
                i, j = idx[a], idx[b]
                if rep[i] != rep[j]:  # replicas share the space, not their contacts
                    continue
                overlap = r[i] + r[j] - np.linalg.norm(x[i] - x[j])
                if overlap > self.scene.max_overlap_fraction * min(r[i], r[j]):
                    grains |= {int(i), int(j)}
        if status & STATUS_UNRESOLVED and first != INT_MAX and np.isfinite(x[on]).all():
            r, rep = self.scene.radii, self.scene.replica
            # the flags are read after the next drift: the partners are within the neighbour reach
            reach = r + r[first] + self.scene.skin
            touching = on & (rep == rep[first]) & (np.linalg.norm(x - x[first], axis=1) < reach)
            grains |= set(np.flatnonzero(touching)[:16].tolist())
        return sorted(grains)[:16]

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
        self.cl.enqueue_copy(self.queue, self.state, state)
        self._refresh_work()
        self.finish()

    def set_velocities(self, velocities=None, angular_velocities=None):
        """Impose the velocities (N, 3; m/s) and/or the spins (N, 3; rad/s) of every grain between steps.

        The next step starts from them (its first half kick still uses the forces of the last step).
        Both the current and the predicted values the next force evaluation sees are replaced.
        """
        from .errors import ParameterError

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
                self.cl.enqueue_copy(self.queue, buf, self._vec4(a))
        self.finish()

    def finish(self):
        self.queue.finish()

    # ---- reading back --------------------------------------------------------------------------
    def _read(self, buf, shape, dtype):
        out = np.empty(shape, dtype)
        self.cl.enqueue_copy(self.queue, out, buf, is_blocking=True)
        return out

    def _read4(self, buf, dtype=None):
        return self._read(buf, (self.n, 4), dtype or self.real)[:, :3].astype(float)

    def positions(self):
        return self._read4(self.pos, self.preal)

    def velocities(self):
        """Velocities at the current full step, m/s."""
        return self._read4(self.vel)

    def angular_velocities(self):
        return self._read4(self.omega)

    def forces(self):
        """Total contact force on each grain (gravity not included), N."""
        return self._read4(self.force)

    def torques(self):
        return self._read4(self.torque)

    def grain_state(self):
        """GRAIN_ACTIVE or GRAIN_REMOVED, per grain."""
        state = self._read(self.state, (self.n,), np.int32)
        state[state == GRAIN_LEAVING] = GRAIN_REMOVED
        return state

    def active(self):
        return self.grain_state() == GRAIN_ACTIVE

    def exit_steps(self):
        """Step at which each grain's centre fell below exit_z, -1 if it has not."""
        return self._read(self.exit_step, (self.n,), np.int32)

    def exit_counts(self):
        """Grains exited so far, per replica."""
        return self._read(self.exit_count, (self.n_replicas,), np.int32)

    def neighbour_lists(self):
        """(count (N,), index (N, cap), shear (N, cap, 3)) of the current neighbour lists."""
        nb = self._nb[self._nb_cur]
        cap = nb["cap"]
        count = self._read(nb["count"], (self.n,), np.int32)
        count[~self.active()] = 0  # a removed grain's last list is stale (kept until the work list shrinks)
        index = self._read(nb["index"], (self.n, cap), np.int32)
        shear = self._read(nb["shear"], (self.n, cap, 4), self.real)[:, :, :3]
        unused = np.arange(cap)[None, :] >= count[:, None]  # slots past each count hold nothing
        index[unused] = -1
        shear[unused] = 0
        return count, index, shear.astype(float)

    def contact_history(self):
        """{(i, j): u_t} for every listed pair with a non-zero tangential displacement, m."""
        count, index, shear = self.neighbour_lists()
        out = {}
        for i in range(self.n):
            for k in range(count[i]):
                if np.any(shear[i, k]):
                    out[(i, int(index[i, k]))] = shear[i, k]
        return out

    def wall_history(self):
        """(N, n_walls, 3) tangential displacements of the grain-wall contacts, m."""
        w = max(self.n_walls, 1)
        return self._read(self.wall_shear, (self.n, w, 4), self.real)[:, : self.n_walls, :3].astype(float)

    def contacts(self, replica: int | None = None):
        """Every contact of one replica (or all), between steps: pair (grain, grain or wall), overlap,
        normal and tangential force vectors, contact point, and whether it slides (pyclog.contacts)."""
        from .contacts import simulation_contacts

        return simulation_contacts(self, replica)

    def kinetic_energy(self, per_replica=False):
        """Translational + rotational kinetic energy of the active grains, J."""
        m, r = self.scene.masses, self.scene.radii
        v, w, on = self.velocities(), self.angular_velocities(), self.active()
        e = 0.5 * m * (v**2).sum(1) + 0.5 * 0.4 * m * r**2 * (w**2).sum(1)
        e = np.where(on, e, 0.0)
        if per_replica:
            return np.bincount(self.scene.replica, weights=e, minlength=self.n_replicas)
        return float(e.sum())

    def replica_summary(self, reach: float, hole_radius: float, centre=(0.0, 0.0, 0.0)) -> ReplicaSummary:
        """Per-replica exits, kinetic energy and outlet state (see ReplicaSummary), reading O(replicas)
        bytes: reach (m) bounds the 3D distance from centre of the grains whose speed counts;
        hole_radius (m) is the outlet's, whose axis passes through centre."""
        S = self.sreal
        k = self.k_summary
        k.set_args(np.int32(self.n_replicas), self.rep_start, self.rep_grains, self.pos, self.vel, self.omega,
                   self.mass_s, self.radius_s, self.state, self.exit_step, *(S(c) for c in centre), S(reach),
                   S(hole_radius), self.summary)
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
            for k in self.k_bin:
                k.set_arg(13, self.cell_grains)
                k.set_arg(14, np.int32(self.cell_cap))
        self.nb_cap = max(self.nb_cap, int(neighbours))
        self._set_nb_args()
        self._rebuild()

    def force_rebuild(self):
        """Rebuild the neighbour lists now (tests use this to check that history survives)."""
        self._rebuild()

    # ---- checkpoints (pyclog.checkpoint) ---------------------------------------------------------
    def checkpoint_state(self) -> dict:
        """Everything that carries the batch from one step to the next, between two calls of step():
        {name: numpy array}, enough for restore_state() on a fresh Simulation of the same scene to go on
        bitwise as this one would (same device, same precision).

        Device: positions (with radii), velocities, spins, their predicted values, forces and
        torques (the next half kick uses them), positions at the last build, grain states, the
        work list, exit steps and counts, the walls switched per replica, the grain-wall history,
        the flags (step counter, current list set, rebuild requests, counts), the neighbour lists
        in use (each grain's listed slots and their tangential history; the other set is written
        whole by the next build before anything reads it) and the cells that hold grains (none
        between builds). Host: the capacities, the work size, the rebuild counts. The scene itself
        (masses, materials, walls, replicas) is not saved: restore() checks that it is the same."""
        self.finish()
        real4 = (self.n, 4)
        nb = self._nb[self._nb_cur]
        count = self._read(nb["count"], (self.n,), np.int32)
        listed = (np.arange(nb["cap"])[None, :] < np.clip(count, 0, nb["cap"])[:, None])
        listed &= (self._read(self.state, (self.n,), np.int32) == GRAIN_ACTIVE)[:, None]
        index = self._read(nb["index"], (self.n, nb["cap"]), np.int32)
        shear = self._read(nb["shear"], (self.n, nb["cap"], 4), self.real)
        cells = self._read(self.cell_count, (self.n_cells,), np.int32)
        full = np.flatnonzero(cells)
        grains_in = self._read(self.cell_grains, (self.n_cells, self.cell_cap), np.int32)[full] if full.size else \
            np.zeros((0, self.cell_cap), np.int32)
        return {
            "n": np.int64(self.n), "n_replicas": np.int64(self.n_replicas), "precision": np.array(self.precision),
            "scene_key": np.array(self._scene_key()),
            "pos": self._read(self.pos, real4, self.preal), "vel": self._read(self.vel, real4, self.real),
            "omega": self._read(self.omega, real4, self.real), "vel_pred": self._read(self.vel_pred, real4, self.real),
            "omega_pred": self._read(self.omega_pred, real4, self.real),
            "force": self._read(self.force, real4, self.real), "torque": self._read(self.torque, real4, self.real),
            "pos_at_build": self._read(self.pos_at_build, real4, self.preal),
            "grain_state": self._read(self.state, (self.n,), np.int32),
            "work": self._read(self.work, (self.n,), np.int32)[: self.n_work].copy(),
            "exit_step": self._read(self.exit_step, (self.n,), np.int32),
            "exit_count": self._read(self.exit_count, (self.n_replicas,), np.int32),
            "wall_on": self._wall_on.copy(),
            "wall_shear": self._read(self.wall_shear, (self.n * max(self.n_walls, 1), 4), self.real),
            "flags": self._flags.copy(),
            "nb_count": count, "nb_listed": listed, "nb_index": index[listed], "nb_shear": shear[listed],
            "nb_caps": np.array([s["cap"] for s in self._nb], np.int64),
            "cells_full": full.astype(np.int64), "cells_count": cells[full], "cells_grains": grains_in,
            "host": np.array([self.step_count, self._host_rebuilds, self._sunk_at_refresh, self._nb_cur, self.nb_cap,
                              self.cell_cap, self.n_work], np.int64),
        }

    def _scene_key(self) -> str:
        """A digest of the scene's grains as they started (positions, velocities, radii, masses,
        replicas) and its step: what a checkpoint of this scene must have been taken from."""
        import hashlib

        sc = self.scene
        h = hashlib.sha256()
        for a in (sc.positions, sc.velocities, sc.angular_velocities, sc.radii, sc.masses):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        h.update(np.ascontiguousarray(sc.replica, np.int64).tobytes())
        h.update(np.float64(self.dt).tobytes())
        return h.hexdigest()[:16]

    def restore_state(self, state: dict):
        """Write a checkpoint_state() back (this Simulation must hold the same scene, precision and device kind);
        the next step() goes on as the saved Simulation's would have, bitwise. ParameterError when
        the state is of another scene or precision."""
        from .errors import ParameterError

        s = state
        if (int(s["n"]), int(s["n_replicas"]), str(s["precision"])) != (self.n, self.n_replicas, self.precision):
            raise ParameterError("checkpoint", f"{int(s['n'])} grains in {int(s['n_replicas'])} replicas, "
                                 f"{s['precision']}", f"this batch has {self.n} grains in {self.n_replicas} "
                                 f"replicas, {self.precision}")
        if str(s["scene_key"]) != self._scene_key():
            raise ParameterError("checkpoint", "its grains", "are not this scene's (other seeds, grains or time step)")
        step, host_rebuilds, sunk, nb_cur, nb_cap, cell_cap, n_work = (int(x) for x in s["host"])
        cl, q = self.cl, self.queue
        self.finish()
        for buf, name in ((self.pos, "pos"), (self.vel, "vel"), (self.omega, "omega"), (self.vel_pred, "vel_pred"),
                          (self.omega_pred, "omega_pred"), (self.force, "force"), (self.torque, "torque"),
                          (self.pos_at_build, "pos_at_build"), (self.state, "grain_state"),
                          (self.exit_step, "exit_step"), (self.exit_count, "exit_count"),
                          (self.wall_shear, "wall_shear")):
            cl.enqueue_copy(q, buf, np.ascontiguousarray(s[name]))
        self._wall_on = np.array(s["wall_on"], np.int32)
        cl.enqueue_copy(q, self.wall_enabled, self._wall_on)
        if n_work:
            cl.enqueue_copy(q, self.work, np.ascontiguousarray(s["work"], np.int32))
        self._set_work_size(n_work)
        for k in self._per_grain_kernels():
            k.set_arg(0, np.int32(self.n_work))
        # the neighbour-list sets at their saved capacities, the one in use written back
        self.nb_cap = nb_cap
        self._nb = [self._nb_buffers(int(c)) for c in s["nb_caps"]]
        nb = self._nb[nb_cur]
        index = np.zeros((self.n, nb["cap"]), np.int32)
        shear = np.zeros((self.n, nb["cap"], 4), self.real)
        listed = np.asarray(s["nb_listed"], bool)
        index[listed], shear[listed] = s["nb_index"], s["nb_shear"]
        cl.enqueue_copy(q, nb["count"], np.ascontiguousarray(s["nb_count"], np.int32))
        cl.enqueue_copy(q, nb["index"], index)
        cl.enqueue_copy(q, nb["shear"], shear)
        zero = np.zeros(self.n, np.int32)
        cl.enqueue_copy(q, self._nb[1 - nb_cur]["count"], zero)
        # the cells at the saved capacity (empty between builds; any listed grains written back)
        if cell_cap != self.cell_cap:
            self.cell_cap = cell_cap
            self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
            for k in self.k_bin:
                k.set_arg(13, self.cell_grains)
                k.set_arg(14, np.int32(self.cell_cap))
        self._set_nb_args()  # the build kernels take the sets, the cells and their capacity
        counts = np.zeros(self.n_cells, np.int32)
        counts[s["cells_full"]] = s["cells_count"]
        cl.enqueue_copy(q, self.cell_count, counts)
        if len(s["cells_full"]):
            grains = np.zeros((self.n_cells, self.cell_cap), np.int32)
            grains[s["cells_full"]] = s["cells_grains"]
            cl.enqueue_copy(q, self.cell_grains, grains)
        self._flags = np.array(s["flags"], np.int32)
        cl.enqueue_copy(q, self.flags, self._flags)
        self.step_count, self._host_rebuilds, self._sunk_at_refresh, self._nb_cur = step, host_rebuilds, sunk, nb_cur
        self.finish()


def _wall_extent(w):
    from .walls import Annulus, Cone, Cylinder

    big = 1e3
    if isinstance(w, Annulus) and w.r_outer < big:
        c = np.array([w.center[0], w.center[1], w.z])
        r = np.array([w.r_outer, w.r_outer, 0.0])
        return c - r, c + r
    if isinstance(w, Cylinder):
        return (np.array([w.center[0] - w.radius, w.center[1] - w.radius, w.z_low]),
                np.array([w.center[0] + w.radius, w.center[1] + w.radius, w.z_high]))
    if isinstance(w, Cone):
        return (np.array([w.center[0] - w.r_high, w.center[1] - w.r_high, w.z_low]),
                np.array([w.center[0] + w.r_high, w.center[1] + w.r_high, w.z_high]))
    return None


def _check_features(given: Features, needed: Features):
    """A build may have more features than the scene needs, never fewer, and the same physics."""
    missing = [name for name in ("friction", "damping", "plane", "annulus", "cylinder", "cone")
               if getattr(needed, name) and not getattr(given, name)]
    if missing:
        from .errors import ParameterError

        raise ParameterError("features", given, f"the scene needs {', '.join(missing)} compiled in")
    if (given.attractive != needed.attractive or given.precision != needed.precision
            or given.sliding != needed.sliding):
        from .errors import ParameterError

        raise ParameterError("features", given, f"must have attractive = {needed.attractive}, sliding = "
                             f"{needed.sliding!r} and precision = {needed.precision!r} as the scene does (they "
                             "change the physics, not just the build)")
