"""Reading a Simulation's state back from the device: positions, velocities, forces, grain states,
exits, neighbour lists and contact histories, as float64 (N, 3) arrays in SI units.

Each read is a blocking copy of one device buffer (O(N) bytes); the step loop never needs one.
Simulation (pyclog.core.engine) inherits these; they read its buffers (pos, vel, ...) and sizes.
"""

from __future__ import annotations

import numpy as np

from pyclog.core.constants import GRAIN_ACTIVE, GRAIN_LEAVING, GRAIN_REMOVED, SPHERE_INERTIA


class ReadBack:
    """The read-back half of Simulation (its buffers and sizes are set by Simulation.__init__)."""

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
        normal and tangential force vectors, contact point, and whether it slides (pyclog.core.contacts)."""
        from pyclog.core.contacts import simulation_contacts

        return simulation_contacts(self, replica)

    def kinetic_energy(self, per_replica=False):
        """Translational + rotational kinetic energy of the active grains, J."""
        m, r = self.scene.masses, self.scene.radii
        v, w, on = self.velocities(), self.angular_velocities(), self.active()
        e = 0.5 * m * (v**2).sum(1) + 0.5 * SPHERE_INERTIA * m * r**2 * (w**2).sum(1)
        e = np.where(on, e, 0.0)
        if per_replica:
            return np.bincount(self.scene.replica, weights=e, minlength=self.n_replicas)
        return float(e.sum())
