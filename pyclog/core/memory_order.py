"""Grains in memory by cell: which memory slot holds which grain, and the reordering that keeps
neighbours near each other in memory (fewer cache misses in the neighbour search and the force sums).

A grain's id is its index in the scene, and everything a user reads or writes speaks ids. The device
keeps the grain of id grain_of[k] in slot k (slot_of is the inverse) and a buffer grain_id (= grain_of)
for the kernels. Every order the kernels depend on is an order of ids, never of slots: each neighbour
list is sorted by neighbour id (so a grain's force sum adds its contacts in the same order in any
memory order), its tangential history is merged by id, the spin of a pair is summed in id order, an
instability records the smallest grain id and the replica summary runs over its grains in id order.
A run therefore gives bitwise the same result whatever the memory order, and whether or how often
it is reordered.

Simulation.reorder() moves the grains to the order of their cells (replica, then cell z, y, x, as
clkernels/cells.cl keys them; ties by id; removed grains last) between two blocks of steps, where host
and device agree: it takes the state a checkpoint takes (in id order) and writes it back in the new
memory order. Simulation inherits these methods.
"""

from __future__ import annotations

import numpy as np

from pyclog.core.constants import GRAIN_ACTIVE

# neighbour-list builds between two reorderings (Simulation(reorder_every=...)); 0: never reorder
REORDER_EVERY = 20


class MemoryOrder:
    """The memory order of a Simulation's grains (its buffers are set by Simulation.__init__)."""

    def _by_id(self, rows):
        """Per-grain rows in slot order -> in grain-id order."""
        return rows if self._identity else rows[self.slot_of]

    def _by_slot(self, rows):
        """Per-grain rows in grain-id order -> in slot order (what the device buffers hold)."""
        return rows if self._identity else rows[self.grain_of]

    def _init_order(self):
        """Slot k holds grain k (the order of the scene) until the first reordering."""
        self.grain_of = np.arange(self.n, dtype=np.int32)
        self.slot_of = self.grain_of.copy()
        self._identity = True
        self.grain_id = self._buf(self.grain_of)
        self._rebuilds_at_reorder = None  # the first step() reorders
        self.reorders = 0

    def _set_order(self, grain_of):
        """Put grain grain_of[k] in slot k: write the per-grain constants (masses, materials, replicas,
        the summary's masses and radii, the ids) and the replica summary's slot list in that order. The
        state itself (positions, velocities, lists ...) is written by restore_state."""
        cl, q, s = self.cl, self.queue, self.scene
        grain_of = np.ascontiguousarray(grain_of, np.int32)
        self.grain_of = grain_of
        self.slot_of = np.empty_like(grain_of)
        self.slot_of[grain_of] = np.arange(self.n, dtype=np.int32)
        self._identity = bool((grain_of == np.arange(self.n)).all())
        for buf, values in ((self.mass, np.asarray(s.masses).astype(self.real)),
                            (self.material, np.asarray(s.material).astype(np.int32)),
                            (self.replica, np.asarray(s.replica).astype(np.int32)),
                            (self.mass_s, np.asarray(s.masses, float).astype(self.sreal)),
                            (self.radius_s, np.asarray(s.radii, float).astype(self.sreal)),
                            (self.grain_id, np.arange(self.n, dtype=np.int32))):
            cl.enqueue_copy(q, buf, np.ascontiguousarray(values[grain_of]))
        # the summary adds each replica's grains in id order: their slots, in that order
        order = np.argsort(np.asarray(s.replica), kind="stable")
        cl.enqueue_copy(q, self.rep_grains, np.ascontiguousarray(self.slot_of[order], np.int32))

    def cell_order(self, positions, active) -> np.ndarray:
        """grain_of for the grains at positions (N, 3; m, id order): by replica, then cell z, y, x of the
        engine's grid, ties by id; inactive grains (removed, costing no work) last."""
        lo, d = self.cell_lo, self.cell_dims
        t = (np.asarray(positions, float) - lo) / self.cell_size
        c = np.clip(np.nan_to_num(np.floor(t), nan=0.0), 0, d - 1).astype(np.int64)
        rep = np.asarray(self.scene.replica, np.int64)
        key = ((rep * d[2] + c[:, 2]) * d[1] + c[:, 1]) * d[0] + c[:, 0]
        key[~np.asarray(active, bool)] = self.n_replicas * int(d.prod())  # past every cell
        return np.argsort(key, kind="stable").astype(np.int32)

    def _reorder_due(self) -> bool:
        if not self.reorder_every:
            return False
        return self._rebuilds_at_reorder is None or self.rebuilds - self._rebuilds_at_reorder >= self.reorder_every

    def reorder(self):
        """Move the grains to the memory order of their cells now (between steps). Changes no result."""
        self.finish()
        self._read_flags()  # a resumed step may have counted sunk grains since the last read
        state = self.checkpoint_state()
        grain_of = self.cell_order(state["pos"][:, :3], state["grain_state"] == GRAIN_ACTIVE)
        self.restore_state(state, grain_of=grain_of, check_scene=False)
        self._rebuilds_at_reorder = self.rebuilds
        self.reorders += 1
