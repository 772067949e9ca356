"""The OpenCL engine: device buffers for a batch of replicas and the velocity-Verlet step loop.

One step: kick_drift -> [rebuild the neighbour lists if a grain moved more than half the skin] ->
contact_forces -> kick. The host reads one small flags buffer per step (rebuild request, instability
status); everything else stays on the device until asked for.
"""

from __future__ import annotations

import math
import warnings

import numpy as np

from . import device as devmod
from .errors import InstabilityError, PrecisionWarning
from .features import Features
from .precision import float32_problems
from .walls import pack_walls

# flag slots and status bits, as in clkernels/common.h
FLAG_REBUILD, FLAG_STATUS, FLAG_GRAIN, FLAG_NB_NEEDED, FLAG_CELL_NEEDED, FLAG_OMEGA_DT, N_FLAGS = 0, 1, 2, 3, 4, 5, 8
STATUS_NAN, STATUS_OVERLAP, STATUS_SPEED, STATUS_NB_OVERFLOW, STATUS_CELL_OVERFLOW = 1, 2, 4, 8, 16
STATUS_DAMPING, STATUS_UNRESOLVED = 32, 64
UNSTABLE = STATUS_NAN | STATUS_OVERLAP | STATUS_SPEED | STATUS_DAMPING | STATUS_UNRESOLVED
GRAIN_ACTIVE, GRAIN_REMOVED = 0, 1
INT_MAX = 2**31 - 1
GROUP = 64
MAX_CELLS = 50_000_000


class Simulation:
    """A scene living on an OpenCL device.

    >>> sim = Simulation(scene)          # default device, float64 where supported
    >>> sim.step(1000)
    >>> sim.positions()                   # (N, 3) m
    """

    def __init__(self, scene, device=None, precision: str | None = None, features: Features | None = None):
        import pyopencl as cl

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
        self.rebuilds = 0
        self._flags = np.zeros(N_FLAGS, np.int32)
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
        self.cl.enqueue_copy(self.queue, self._nb[0]["count"], zero)

    def _nb_buffers(self, cap):
        return {"cap": cap, "count": self._empty(4 * self.n), "index": self._empty(4 * self.n * cap),
                "shear": self._empty(4 * self.real().itemsize * self.n * cap)}

    def _kernels(self):
        p, R, i32 = self.program, self.real, np.int32
        g = [R(x) for x in self.scene.gravity]
        self.k_bin = self.cl.Kernel(p, "bin_grains")
        self.k_nb = self.cl.Kernel(p, "build_neighbours")
        self.k_force = self.cl.Kernel(p, "contact_forces")
        self.k_kick_drift = self.cl.Kernel(p, "kick_drift")
        self.k_kick = self.cl.Kernel(p, "kick")
        self.k_kick_drift.set_args(i32(self.n_work), self.work, R(self.dt), *g, self.pos, self.vel, self.omega, self.vel_pred,
                                   self.omega_pred, self.force, self.torque, self.mass, self.state,
                                   self.pos_at_build, self.preal(0.5 * self.scene.skin), self.flags)
        self.k_kick.set_args(i32(self.n_work), self.work, i32(0), R(self.dt), *g, self.pos, self.vel, self.omega, self.force,
                             self.torque, self.mass, self.replica, self.state, self.exit_z, self.sink_z,
                             self.exit_step, self.exit_count, R(self.scene.max_speed), self.flags)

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
        state = self.grain_state()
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
        self.k_kick_drift.set_arg(0, np.int32(self.n_work))
        self.k_kick.set_arg(0, np.int32(self.n_work))

    def _rebuild(self):
        cl, q, i32 = self.cl, self.queue, np.int32
        if hasattr(self, "k_kick"):
            self._refresh_work()
        while True:
            old, new = self._nb[self._nb_cur], self._nb[1 - self._nb_cur]
            if new["cap"] < self.nb_cap:
                new = self._nb[1 - self._nb_cur] = self._nb_buffers(self.nb_cap)
            self._flags[:] = 0
            self._flags[FLAG_GRAIN] = INT_MAX
            cl.enqueue_copy(q, self.flags, self._flags)
            cl.enqueue_fill_buffer(q, self.cell_count, np.int32(0), 0, 4 * self.n_cells)
            self.k_bin(q, self._global, None, i32(self.n_work), self.work, self.pos, self.replica, self.state,
                       *self._cell_args(), self.cell_count, self.cell_grains, i32(self.cell_cap), self.flags)
            self.k_nb(q, self._global, None, i32(self.n_work), self.work, self.pos, self.replica, self.state, *self._cell_args(),
                      self.cell_count, self.cell_grains, i32(self.cell_cap), self.preal(self.scene.skin),
                      old["count"], old["index"], old["shear"], i32(old["cap"]),
                      new["count"], new["index"], new["shear"], i32(new["cap"]), self.pos_at_build, self.flags)
            cl.enqueue_copy(q, self._flags, self.flags, is_blocking=True)
            status = int(self._flags[FLAG_STATUS])
            if status & STATUS_CELL_OVERFLOW:
                self.cell_cap = int(self._flags[FLAG_CELL_NEEDED] * 1.25) + 1
                self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
                continue
            if status & STATUS_NB_OVERFLOW:
                self.nb_cap = int(self._flags[FLAG_NB_NEEDED] * 1.25) + 1
                continue
            break
        self._nb_cur = 1 - self._nb_cur
        self.rebuilds += 1
        self._flags[:] = 0
        self._flags[FLAG_GRAIN] = INT_MAX
        cl.enqueue_copy(q, self.flags, self._flags)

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
        """Advance every replica by n_steps time steps."""
        cl, q = self.cl, self.queue
        for _ in range(int(n_steps)):
            cl.enqueue_nd_range_kernel(q, self.k_kick_drift, self._global, None)
            cl.enqueue_copy(q, self._flags, self.flags, is_blocking=True)
            if self._flags[FLAG_STATUS] & UNSTABLE:
                self._raise_instability()
            if self._flags[FLAG_REBUILD]:
                self._rebuild()
            self._compute_forces(self.dt)
            self.step_count += 1
            self.k_kick.set_arg(2, np.int32(self.step_count))
            cl.enqueue_nd_range_kernel(q, self.k_kick, self._global, None)
        self._check_flags()

    def _check_flags(self, at_start=False):
        self.cl.enqueue_copy(self.queue, self._flags, self.flags, is_blocking=True)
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
        return self._read(self.state, (self.n,), np.int32)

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

    def force_rebuild(self):
        """Rebuild the neighbour lists now (tests use this to check that history survives)."""
        self._rebuild()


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
