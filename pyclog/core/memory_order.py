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
and device agree. The host reads the positions and states (O(N) bytes) and works out the order; the
device copies every per-grain buffer that carries state (positions, velocities, spins and their
predicted values, forces, torques, positions at the last build, states, exit steps, the grain-wall
history and the neighbour lists in use, their entries renamed; each contact's history stays where it is,
its grain's block offset moving with the grain) into the new order (clkernels/reorder.cl);
the host writes the per-grain constants, the work list and the summary's slot list. The cells are
empty between steps, and the other neighbour-list set is written whole by the next build before
anything reads it. Simulation inherits these methods.
"""

from __future__ import annotations

import numpy as np

from pyclog.core.constants import GRAIN_ACTIVE, MESH_CONTACTS

# neighbour-list builds between two reorderings (Simulation(reorder_every=...)); 0: never reorder.
# A build follows a grain's move by half the skin (0.05 d by default), so the fastest grain crosses a cell
# (2 R_max + skin = 1.1 d) in about 22 builds: every 20 keeps the order within about a cell of the
# fastest grain's move. A reordering costs about 1-6 steps' worth on the device (bench/reorder.py; measured on
# PoCL, 2-core Xeon, loaded: 0.02-0.05 s at N = 20,000, 0.1-0.25 s at N = 100,000), so at a build every
# 50-100 steps in a flowing hopper it costs well under 1% of a run; a shuffled packed bed of 20,000
# to 100,000 grains steps 1.9-3.3x faster in cell order (docs/bench/reorder.md).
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
        self.reorders = 0  # reorder() calls so far (a call that finds the cell order already kept moves nothing)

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

    def cell_order(self, positions, replica, active, ids) -> np.ndarray:
        """The order of the grains at positions (N, 3; m) by replica, then cell z, y, x of the engine's
        grid, ties by id; inactive grains (removed, costing no work) last: indices into the arrays."""
        lo, d = self.cell_lo, self.cell_dims
        t = (np.asarray(positions, float) - lo) / self.cell_size
        c = np.clip(np.nan_to_num(np.floor(t), nan=0.0), 0, d - 1).astype(np.int64)
        key = ((np.asarray(replica, np.int64) * d[2] + c[:, 2]) * d[1] + c[:, 1]) * d[0] + c[:, 0]
        key[~np.asarray(active, bool)] = self.n_replicas * int(d.prod())  # past every cell
        return np.lexsort((ids, key)).astype(np.int32)

    def _reorder_due(self) -> bool:
        if not self.reorder_every:
            return False
        return self._rebuilds_at_reorder is None or self.rebuilds - self._rebuilds_at_reorder >= self.reorder_every

    def reorder(self):
        """Move the grains to the memory order of their cells now (between steps). Changes no result."""
        cl, q, n = self.cl, self.queue, self.n
        self.finish()
        self._read_flags()  # a resumed step may have counted sunk grains since the last read
        pos = self._read(self.pos, (n, 4), self.preal)
        state = self._read(self.state, (n,), np.int32)
        replica = np.asarray(self.scene.replica)[self.grain_of]
        come_from = self.cell_order(pos[:, :3], replica, state == GRAIN_ACTIVE, self.grain_of)  # new slot -> old
        if not np.array_equal(come_from, np.arange(n)):
            go_to = np.empty_like(come_from)
            go_to[come_from] = np.arange(n, dtype=np.int32)
            self._permute_on_device(come_from, go_to)
            work = self._read(self.work, (n,), np.int32)[: self.n_work]
            self._set_order(self.grain_of[come_from])
            if self.n_work:
                cl.enqueue_copy(q, self.work, np.sort(go_to[work]).astype(np.int32))
            self.finish()
        self._rebuilds_at_reorder = self.rebuilds
        self.reorders += 1

    def _permute_on_device(self, come_from, go_to):
        """Every per-grain buffer that carries state: new slot k <- old slot come_from[k] (go_to: the
        inverse), the current neighbour lists' entries renamed by go_to."""
        cl, q, n = self.cl, self.queue, self.n
        nb = self._nb[self._nb_cur]
        r4, p4 = 4 * self.real().itemsize, 4 * self.preal().itemsize  # bytes of a real4, a preal4
        h = self.history_width * self.real().itemsize  # bytes of one contact's history
        rows = [(self.pos, p4), (self.pos_at_build, p4), (self.vel, r4), (self.omega, r4), (self.vel_pred, r4),
                (self.omega_pred, r4), (self.force, r4), (self.torque, r4), (self.state, 4), (self.exit_step, 4), (self.wall_near, 4),
                (self.wall_shear, max(self.n_walls, 1) * h), (nb["pair"], 4 * nb["cap"]), (nb["lower"], 4),
                (nb["offset"], 4)]
        if self.has_mesh:
            rows.append((self.mesh_shear, max(self.n_walls, 1) * MESH_CONTACTS * self.mesh_slot_width * self.real().itemsize))
        # the contacts themselves (history) stay where they are: offset and pair name them, not slots
        need = max(n * max(b for _, b in rows), 4 * n * nb["cap"])
        if getattr(self, "_scratch_bytes", 0) < need:
            self._scratch = self._empty(need)
            self._scratch_bytes = need
        come_from_buf, go_to_buf = self._buf(come_from), self._buf(go_to)
        if not hasattr(self, "_k_permute"):
            self._k_permute = (self.cl.Kernel(self.program, "permute_rows"), self.cl.Kernel(self.program, "permute_lists"))
        k_rows, k_lists = self._k_permute
        i32 = np.int32

        def launch(kernel, words, *args):
            size = (max(int(np.ceil(words / 256)), 1) * 256,)
            kernel(q, size, None, *args)

        # the lists first: their renaming reads the old counts
        launch(k_lists, n * nb["cap"], i32(n), i32(nb["cap"]), come_from_buf, go_to_buf, nb["count"], nb["index"],
               self._scratch)
        cl.enqueue_copy(q, nb["index"], self._scratch, byte_count=4 * n * nb["cap"])
        for buf, row_bytes in [*rows, (nb["count"], 4)]:
            words = row_bytes // 4
            launch(k_rows, n * words, i32(n), i32(words), come_from_buf, buf, self._scratch)
            cl.enqueue_copy(q, buf, self._scratch, byte_count=n * row_bytes)
        # the other set: written whole by the next build; no stale count points at the old order
        for what in ("count", "lower"):
            cl.enqueue_fill_buffer(q, self._nb[1 - self._nb_cur][what], np.int32(0), 0, 4 * n)
