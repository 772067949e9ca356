"""The engine's state for checkpoints (pyclog.hopper.checkpoint): everything that carries a batch from one
step to the next, read from the device and written back into a fresh Simulation of the same scene
so that it goes on bitwise (same device, same precision). Simulation inherits these methods.

Kernel arguments that a restore replaces (the neighbour-list sets, the cells at another capacity,
the work size) go through the Simulation's argument table (kernel_args.update), so every bound
kernel sees the new buffers.
"""

from __future__ import annotations

import hashlib

import numpy as np

from pyclog.core.constants import GRAIN_ACTIVE
from pyclog.errors import ParameterError


class EngineState:
    """checkpoint_state() and restore_state() of a Simulation."""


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
        (masses, materials, walls, replicas) is not saved: restore() checks that it is the same.
        Every per-grain array is in grain-id order and lists name grain ids, whatever the memory
        order of the grains (pyclog.core.memory_order), so a checkpoint restores in any order."""
        self.finish()
        nb = self._nb[self._nb_cur]
        rows = self._read_rows
        count = rows(nb["count"], (), np.int32)
        listed = (np.arange(nb["cap"])[None, :] < np.clip(count, 0, nb["cap"])[:, None])
        listed &= (rows(self.state, (), np.int32) == GRAIN_ACTIVE)[:, None]
        index = self.grain_of[rows(nb["index"], (nb["cap"],), np.int32)[listed]]  # the listed slots' ids
        # one history row per listed entry, the partner's copy of a pair mirrored from its owner's
        # (pyclog.core.pair_lists), as if each grain kept its own
        _, _, shear = self._entries_by_id()
        cells = self._read(self.cell_count, (self.n_cells,), np.int32)
        full = np.flatnonzero(cells)
        grains_in = self._read(self.cell_grains, (self.n_cells, self.cell_cap), np.int32)[full] if full.size else \
            np.zeros((0, self.cell_cap), np.int32)
        held = np.arange(self.cell_cap)[None, :] < np.minimum(cells[full], self.cell_cap)[:, None]
        grains_in = np.where(held, self.grain_of[np.where(held, grains_in, 0)], 0).astype(np.int32)
        work = self._read(self.work, (self.n,), np.int32)[: self.n_work]
        return {
            "n": np.int64(self.n), "n_replicas": np.int64(self.n_replicas), "precision": np.array(self.precision),
            "scene_key": np.array(self._scene_key()),
            "pos": rows(self.pos, (4,), self.preal), "vel": rows(self.vel, (4,), self.real),
            "omega": rows(self.omega, (4,), self.real), "vel_pred": rows(self.vel_pred, (4,), self.real),
            "omega_pred": rows(self.omega_pred, (4,), self.real),
            "force": rows(self.force, (4,), self.real), "torque": rows(self.torque, (4,), self.real),
            "pos_at_build": rows(self.pos_at_build, (4,), self.preal),
            "grain_state": rows(self.state, (), np.int32),
            "wall_near": rows(self.wall_near, (), np.int32),
            "work": np.sort(self.grain_of[work]).astype(np.int32),
            "exit_step": rows(self.exit_step, (), np.int32),
            "exit_count": self._read(self.exit_count, (self.n_replicas,), np.int32),
            "wall_on": self._wall_on.copy(),
            "wall_shear": rows(self.wall_shear, (max(self.n_walls, 1), self.history_width),
                               self.real).reshape(-1, self.history_width),
            "flags": self._flags.copy(),
            **self._mesh_state(rows),
            "nb_count": count, "nb_listed": listed, "nb_index": index, "nb_shear": shear[listed],
            "nb_caps": np.array([s["cap"] for s in self._nb], np.int64),
            "cells_full": full.astype(np.int64), "cells_count": cells[full], "cells_grains": grains_in,
            "host": np.array([self.step_count, self._host_rebuilds, self._sunk_at_refresh, self._nb_cur, self.nb_cap,
                              self.cell_cap, self.n_work], np.int64),
        }
    def _scene_key(self) -> str:
        """A digest of the scene's grains as they started (positions, velocities, radii, masses,
        replicas) and its step: what a checkpoint of this scene must have been taken from."""
        sc = self.scene
        h = hashlib.sha256()
        for a in (sc.positions, sc.velocities, sc.angular_velocities, sc.radii, sc.masses):
            h.update(np.ascontiguousarray(a, np.float64).tobytes())
        h.update(np.ascontiguousarray(sc.replica, np.int64).tobytes())
        h.update(np.float64(self.dt).tobytes())
        return h.hexdigest()[:16]

    def restore_state(self, state: dict, grain_of=None, check_scene: bool = True):
        """Write a checkpoint_state() back (this Simulation must hold the same scene, precision and device kind);
        the next step() goes on as the saved Simulation's would have, bitwise. ParameterError when
        the state is of another scene or precision. grain_of: the memory order to write it in (slot k
        holds grain grain_of[k]; default the scene's order); check_scene=False skips the digest of the
        scene (a reorder writes back what it has just read)."""
        s = state
        if (int(s["n"]), int(s["n_replicas"]), str(s["precision"])) != (self.n, self.n_replicas, self.precision):
            raise ParameterError("checkpoint", f"{int(s['n'])} grains in {int(s['n_replicas'])} replicas, "
                                 f"{s['precision']}", f"this batch has {self.n} grains in {self.n_replicas} "
                                 f"replicas, {self.precision}")
        if check_scene and str(s["scene_key"]) != self._scene_key():
            raise ParameterError("checkpoint", "its grains", "are not this scene's (other seeds, grains or time step)")
        step, host_rebuilds, sunk, nb_cur, nb_cap, cell_cap, n_work = (int(x) for x in s["host"])
        cl, q = self.cl, self.queue
        self.finish()
        self._set_order(np.arange(self.n, dtype=np.int32) if grain_of is None else grain_of)
        slots = self._by_slot  # id-ordered rows -> the memory order
        w = max(self.n_walls, 1)
        for buf, name in ((self.pos, "pos"), (self.vel, "vel"), (self.omega, "omega"), (self.vel_pred, "vel_pred"),
                          (self.omega_pred, "omega_pred"), (self.force, "force"), (self.torque, "torque"),
                          (self.pos_at_build, "pos_at_build"), (self.state, "grain_state"),
                          (self.exit_step, "exit_step")):
            cl.enqueue_copy(q, buf, np.ascontiguousarray(slots(np.asarray(s[name]))))
        cl.enqueue_copy(q, self.exit_count, np.ascontiguousarray(s["exit_count"]))
        # a checkpoint of before the walls' reach was kept: every wall near until the next build (the same results)
        near = np.asarray(s["wall_near"], np.int32) if "wall_near" in s else np.full(self.n, -1, np.int32)
        cl.enqueue_copy(q, self.wall_near, np.ascontiguousarray(slots(near)))
        wall_shear = np.asarray(s["wall_shear"]).reshape(self.n, w, self.history_width)
        cl.enqueue_copy(q, self.wall_shear, np.ascontiguousarray(slots(wall_shear)))
        self._restore_mesh_state(s, slots)
        self._wall_on = np.array(s["wall_on"], np.int32)
        cl.enqueue_copy(q, self.wall_enabled, self._wall_on)
        if n_work:
            work = np.sort(self.slot_of[np.asarray(s["work"], np.int64)]).astype(np.int32)
            cl.enqueue_copy(q, self.work, work)
        self._set_work_size(n_work)
        self.kernel_args.update(n_work=np.int32(self.n_work))
        # the neighbour-list sets at their saved capacities (buffers kept where they fit), the one in use
        # written back
        self.nb_cap = nb_cap
        listed = np.asarray(s["nb_listed"], bool)
        index = np.zeros((self.n, listed.shape[1]), np.int32)
        shear = np.zeros((self.n, listed.shape[1], self.history_width), self.real)
        index[listed] = self.slot_of[np.asarray(s["nb_index"], np.int64)]  # ids -> their slots
        shear[listed] = s["nb_shear"]
        # the set in use as the device keeps it: each pair's history once, with its grain of smaller id
        from pyclog.core.pair_lists import pack

        count = np.where(listed.any(1), listed.sum(1), 0).astype(np.int32)  # the listed entries of active grains
        half, offset, pair, history = pack(slots(count), slots(index), self.grain_of, slots(shear))
        self.pair_cap = max(self.pair_cap, len(history))
        self._nb = [nb if nb["cap"] == int(c) and nb["pair_cap"] >= self.pair_cap else self._nb_buffers(int(c), self.pair_cap)
                    for nb, c in zip(self._nb, s["nb_caps"], strict=True)]
        nb = self._nb[nb_cur]
        cl.enqueue_copy(q, nb["count"], np.ascontiguousarray(slots(np.asarray(s["nb_count"], np.int32))))
        for what, values in (("index", slots(index)), ("lower", half), ("offset", offset), ("pair", pair)):
            cl.enqueue_copy(q, nb[what], np.ascontiguousarray(values))
        if len(history):
            cl.enqueue_copy(q, nb["shear"], np.ascontiguousarray(history))
        zero = np.zeros(self.n, np.int32)
        for what in ("count", "lower"):
            cl.enqueue_copy(q, self._nb[1 - nb_cur][what], zero)
        # the cells at the saved capacity (empty between builds; any listed grains written back)
        if cell_cap != self.cell_cap:
            self.cell_cap = cell_cap
            self.cell_grains = self._empty(4 * self.n_cells * self.cell_cap)
            self.kernel_args.update(cell_grains=self.cell_grains, cell_cap=np.int32(self.cell_cap))
        self._set_nb_args()  # the build kernels take the sets, the cells and their capacity
        counts = np.zeros(self.n_cells, np.int32)
        counts[s["cells_full"]] = s["cells_count"]
        cl.enqueue_copy(q, self.cell_count, counts)
        if len(s["cells_full"]):
            grains = np.zeros((self.n_cells, self.cell_cap), np.int32)
            held = np.arange(self.cell_cap)[None, :] < np.minimum(np.asarray(s["cells_count"]), self.cell_cap)[:, None]
            ids = np.asarray(s["cells_grains"], np.int64)
            grains[s["cells_full"]] = np.where(held, self.slot_of[np.where(held, ids, 0)], 0)
            cl.enqueue_copy(q, self.cell_grains, grains)
        self._flags = np.array(s["flags"], np.int32)
        cl.enqueue_copy(q, self.flags, self._flags)
        self.step_count, self._host_rebuilds, self._sunk_at_refresh, self._nb_cur = step, host_rebuilds, sunk, nb_cur
        self.finish()
