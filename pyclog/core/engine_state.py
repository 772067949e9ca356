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
        self.kernel_args.update(n_work=np.int32(self.n_work))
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
            self.kernel_args.update(cell_grains=self.cell_grains, cell_cap=np.int32(self.cell_cap))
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
