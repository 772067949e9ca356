"""The mesh-wall half of Simulation: the device tables of its mesh walls (pyclog.core.mesh_grid), their
contacts' history, and the control of their motion. A scene without a mesh wall holds none of this and
compiles none of clkernels/mesh.h (PYCLOG_WALL_MESH is 0).
"""

from __future__ import annotations

import numpy as np

from pyclog.core.constants import MESH_CONTACTS
from pyclog.core.mesh_grid import mesh_tables


class MeshWalls:
    """Mixed into Simulation (pyclog.core.engine), which sets its buffers, cell grid and sizes first."""

    @property
    def has_mesh(self) -> bool:
        return "mesh" in self.features.walls

    @property
    def mesh_slot_width(self) -> int:
        """reals per kept contact of a (grain, mesh wall): the history, then the normal (w = 1: in use)."""
        return self.history_width + 4

    def _setup_mesh(self, s):
        """Upload the mesh tables (binned in the current cell grid) and an empty history."""
        if not self.has_mesh:
            self._mesh_arg_values = {}
            return
        P, R = self.preal, self.real
        vertices, tris, start, members = mesh_tables(s.walls, self.cell_size, self.cell_lo, self.cell_dims,
                                                     float(s.radii.max()))
        self.mesh_triangles_binned = int(len(members))
        w = max(self.n_walls, 1)
        self.mesh_shear = self._buf(np.zeros((self.n, w * MESH_CONTACTS * self.mesh_slot_width), R))
        self._wall_start = np.full((self.n_replicas, w), -1, np.int32)
        self.wall_start = self._buf(self._wall_start)
        grid = np.array([*self.cell_lo, 1.0 / self.cell_size], P)
        self._mesh_arg_values = {
            "mesh_tri": self._buf(tris), "mesh_vertex": self._buf(vertices.astype(P)),
            "mesh_cell_start": self._buf(start), "mesh_cell_tri": self._buf(members),
            "mesh_shear": self.mesh_shear, "wall_start": self.wall_start, "mesh_grid": self._buf(grid),
            "mesh_dims": self._buf(np.asarray(self.cell_dims, np.int32)), "mesh_dt": R(self.dt),
        }

    def start_wall_motion(self, wall: int | str, replicas=None):
        """Start the translation of mesh wall (index or name) now, for all replicas or the given ones:
        from the next step on it moves at its velocity until it has covered its travel."""
        from pyclog.errors import ParameterError

        k = wall if isinstance(wall, int) else [w.name for w in self.scene.walls].index(wall)
        if self.scene.walls[k].kind != "mesh":
            raise ParameterError("wall", wall, "only mesh walls move (give a MeshWall a velocity and a travel)")
        rows = slice(None) if replicas is None else np.atleast_1d(replicas)
        self._wall_start[rows, k] = self.step_count
        self.cl.enqueue_copy(self.queue, self.wall_start, self._wall_start)

    def wall_shift(self, wall: int, replica: int = 0) -> np.ndarray:
        """The displacement of wall (index) from its start position now, m (zero for all but moving meshes)."""
        w = self.scene.walls[wall]
        if w.kind != "mesh" or not self.has_mesh or self._wall_start[replica, wall] < 0:
            return np.zeros(3)
        return w.shift_at((self.step_count - int(self._wall_start[replica, wall])) * self.dt)

    def mesh_history(self) -> np.ndarray:
        """(N, n_walls, MESH_CONTACTS, mesh_slot_width) the mesh contacts kept per grain and wall, by grain id:
        each the history (u_t and its mode, [rolling spring]) then the normal (w = 1: in use)."""
        w = max(self.n_walls, 1)
        rows = self._read_rows(self.mesh_shear, (w * MESH_CONTACTS * self.mesh_slot_width,), self.real)
        return rows.reshape(self.n, w, MESH_CONTACTS, self.mesh_slot_width).astype(float)

    def _mesh_state(self, rows) -> dict:
        """The mesh part of checkpoint_state (rows: its reader of per-grain buffers by grain id)."""
        if not self.has_mesh:
            return {}
        w = max(self.n_walls, 1)
        return {"mesh_shear": rows(self.mesh_shear, (w * MESH_CONTACTS * self.mesh_slot_width,), self.real),
                "wall_start": self._wall_start.copy()}

    def _restore_mesh_state(self, s, slots):
        if not self.has_mesh:
            return
        self.cl.enqueue_copy(self.queue, self.mesh_shear, np.ascontiguousarray(slots(np.asarray(s["mesh_shear"]))))
        self._wall_start = np.array(s["wall_start"], np.int32)
        self.cl.enqueue_copy(self.queue, self.wall_start, self._wall_start)

    def mesh_contact_geometry(self, k: int, x, radius: float, replica: int, wall_on):
        """([(n, delta)] of the grain (centre x m, radius m) with mesh wall k now, in the order of its kept
        contacts (mesh_history), and the wall's velocity m/s): the host's twin of the kernel's geometry,
        for the read-back of contacts (pyclog.core.contacts)."""
        from scipy.spatial import cKDTree

        from pyclog.core.mesh_contact import merge_contacts, mesh_contacts

        w = self.scene.walls[k]
        trees = self.__dict__.setdefault("_mesh_trees", {})
        if k not in trees:
            c = w.mesh.vertices[w.mesh.triangles]
            centre = c.mean(axis=1)
            trees[k] = (cKDTree(centre), float(np.linalg.norm(c - centre[:, None], axis=2).max()), w.mesh.boundary_bits())
        tree, reach, bits = trees[k]
        shift = self.wall_shift(k, replica)
        start = int(self._wall_start[replica, k])
        moving = start >= 0 and w.travel > 0 and (self.step_count - start) * self.dt < w.travel / w.speed
        g = w.guard
        guarded = g >= 0 and bool(wall_on[g]) and self._wall_start[replica, g] < 0
        local = np.asarray(x, float) - shift
        hits = mesh_contacts(w.mesh.vertices, w.mesh.triangles, tree.query_ball_point(local, radius + reach), local,
                             radius, bits if guarded else None)
        v_wall = np.asarray(w.velocity, float) if moving else np.zeros(3)
        return [(n, delta) for _t, n, delta in merge_contacts(hits)[:MESH_CONTACTS]], v_wall
