"""Reading a Simulation's state back from the device: positions, velocities, forces, grain states,
exits, neighbour lists and contact histories, as float64 (N, 3) arrays in SI units.

Each read is a blocking copy of one device buffer (O(N) bytes); the step loop never needs one.
Every per-grain read is in grain-id order and names grains by id, whatever the memory order of the
grains on the device (pyclog.core.memory_order). Simulation (pyclog.core.engine) inherits these;
they read its buffers (pos, vel, ...) and sizes.
"""

from __future__ import annotations

import numpy as np

from pyclog.core import law
from pyclog.core.constants import GRAIN_ACTIVE, GRAIN_LEAVING, GRAIN_REMOVED, SPHERE_INERTIA


class ReadBack:
    """The read-back half of Simulation (its buffers and sizes are set by Simulation.__init__)."""

    def _read(self, buf, shape, dtype):
        out = np.empty(shape, dtype)
        self.cl.enqueue_copy(self.queue, out, buf, is_blocking=True)
        return out

    def _read_rows(self, buf, tail, dtype):
        """A per-grain buffer (N rows of shape tail), in grain-id order."""
        return self._by_id(self._read(buf, (self.n, *tail), dtype))

    def _read4(self, buf, dtype=None):
        return self._read_rows(buf, (4,), dtype or self.real)[:, :3].astype(float)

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
        state = self._read_rows(self.state, (), np.int32)
        state[state == GRAIN_LEAVING] = GRAIN_REMOVED
        return state

    def active(self):
        return self.grain_state() == GRAIN_ACTIVE

    def exit_steps(self):
        """Step at which each grain's centre fell below exit_z, -1 if it has not."""
        return self._read_rows(self.exit_step, (), np.int32)

    def exit_counts(self):
        """Grains exited so far, per replica."""
        return self._read(self.exit_count, (self.n_replicas,), np.int32)

    def _lists_by_id(self):
        """(count (N,), index (N, cap), shear (N, cap, 4)) of the current neighbour lists in grain-id
        order, the entries grain ids (-1 past each count), the Coulomb mode kept in shear's w slot."""
        count, index, history = self._entries_by_id()
        cap = index.shape[1]
        unused = np.arange(cap)[None, :] >= count[:, None]  # slots past each count hold nothing
        index = np.where(unused, -1, self.grain_of[np.where(unused, 0, index)]).astype(np.int32)
        self._term_lists = history[:, :, 4:].astype(float)  # the added terms' histories after u_t
        return count, index, history[:, :, :4].astype(float)

    def _entries_by_id(self):
        """(count (N,), index (N, cap) slots, history (N, cap, history_width)) of the current lists in
        grain-id order, one history row per list entry as if each grain kept its own copy
        (pyclog.core.pair_lists.expand); inactive grains' counts 0, unused rows 0, and the rows of a
        removed partner 0 (one leaving at the sink this step still counts, as in the forces)."""
        from pyclog.core.pair_lists import expand

        nb = self._nb[self._nb_cur]
        n, cap = self.n, nb["cap"]
        read = self._read
        count = read(nb["count"], (n,), np.int32)
        state = read(self.state, (n,), np.int32)  # by slot
        active = state == GRAIN_ACTIVE
        count[~active] = 0  # a removed grain's last list is stale (kept until the work list shrinks)
        count = np.clip(count, 0, cap)
        index = read(nb["index"], (n, cap), np.int32)
        listed = np.arange(cap)[None, :] < count[:, None]
        pairs = read(nb["shear"], (nb["pair_cap"], self.history_width), self.real)
        history = expand(count, read(nb["lower"], (n,), np.int32), read(nb["offset"], (n,), np.int32), index,
                         read(nb["pair"], (n, cap), np.int32), pairs, listed, state != GRAIN_REMOVED)
        return self._by_id(count), self._by_id(index), self._by_id(history)

    def neighbour_lists(self):
        """(count (N,), index (N, cap), shear (N, cap, 3)) of the current neighbour lists, by grain id
        (each list sorted by neighbour id)."""
        count, index, shear = self._lists_by_id()
        return count, index, shear[:, :, :3].copy()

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
        return self._wall_shear_by_id()[:, : self.n_walls, :3].copy()

    def _wall_shear_by_id(self):
        """(N, max(n_walls, 1), 4) grain-wall history with the Coulomb mode in the w slot, by grain id."""
        return self._wall_history_by_id()[:, :, :4]

    def _wall_history_by_id(self):
        """(N, max(n_walls, 1), history_width) the whole grain-wall history, by grain id."""
        return self._read_rows(self.wall_shear, (max(self.n_walls, 1), self.history_width), self.real).astype(float)

    def term_history(self, name: str):
        """({(i, j): h} for every listed pair whose history h of the added term name (pyclog.core.law.TERMS)
        is not zero, (N, n_walls, 3 x its real4s) the grain-wall ones), an xyz per real4 (in the units
        of the term's history); empty when the term is not compiled in."""
        term, compiled = law.term(name), law.added_terms(self.features.terms)
        if term not in compiled:
            return {}, np.zeros((self.n, self.n_walls, 3 * term.history_real4s))
        start = 4 * sum(t.history_real4s for t in compiled[: compiled.index(term)])
        xyz = [start + 4 * h + c for h in range(term.history_real4s) for c in range(3)]
        count, index, _ = self._lists_by_id()
        kept = self._term_lists[:, :, xyz]
        pairs = {(i, int(index[i, k])): kept[i, k] for i in range(self.n) for k in range(count[i]) if np.any(kept[i, k])}
        return pairs, self._wall_history_by_id()[:, : self.n_walls, [4 + j for j in xyz]].copy()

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
