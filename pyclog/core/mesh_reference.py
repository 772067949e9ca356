"""Mesh walls in the float64 NumPy reference (pyclog.core.reference): the contacts of
pyclog.core.mesh_contact, the law of the analytic walls, and the history carried from contact to contact.

Candidates come from a k-d tree of the triangles' centroids (each triangle within its circumradius of
its centroid), independently of the device's cell bins (pyclog.core.mesh_grid), so that a bin that
misses a triangle shows up as a difference.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pyclog.core.constants import MESH_CONTACTS
from pyclog.core.law import ContactSite, hertz_mindlin
from pyclog.core.mesh_contact import match_history, merge_contacts, mesh_contacts


class ReferenceMesh:
    """One mesh wall's triangles and the kept contacts of every grain with it."""

    def __init__(self, index: int, wall, n_grains: int, n_replicas: int):
        self.index, self.wall = index, wall
        m = wall.mesh
        self.triangles = m.triangles
        corners = m.vertices[m.triangles]
        self.centroids = corners.mean(axis=1)
        self.reach = float(np.linalg.norm(corners - self.centroids[:, None], axis=2).max())
        self.tree = cKDTree(self.centroids)
        self.rim_bits = m.boundary_bits()
        # per grain: [(normal, u_t, {added term: its history})] of the last step's contacts, in their order
        self.kept: list[list] = [[] for _ in range(n_grains)]
        self.start = np.full(n_replicas, -1)  # the step the motion started at, per replica (-1: not yet)

    def shift_velocity(self, replica: int, step: int, dt: float):
        """(displacement m, velocity m/s) of the wall at step, as mesh_shift in mesh.h."""
        s0 = self.start[replica]
        if s0 < 0 or self.wall.travel == 0:
            return np.zeros(3), np.zeros(3)
        elapsed = (step - s0) * dt
        moving = elapsed < self.wall.travel / self.wall.speed
        return self.wall.shift_at(elapsed), (np.asarray(self.wall.velocity, float) if moving else np.zeros(3))

    def forces(self, sim, i, on, step: int, dt_shear: float):
        """(force, torque) on grain i from this wall, updating its kept contacts; sim: the reference; on:
        the replica's wall switches."""
        f, t = np.zeros(3), np.zeros(3)
        k = self.index
        g = self.wall.guard
        guarded = g >= 0 and bool(on[g]) and (g not in sim.meshes or sim.meshes[g].start[sim.scene.replica[i]] < 0)
        if not on[k]:
            self.kept[i] = []
            return f, t
        shift, v_wall = self.shift_velocity(int(sim.scene.replica[i]), step, sim.scene.dt)
        x, radius = sim.x[i] - shift, sim.r[i]  # the grain in the wall's frame
        cand = self.tree.query_ball_point(x, radius + self.reach)
        hits = merge_contacts(mesh_contacts(self.wall.mesh.vertices, self.triangles, cand, x, radius,
                                            self.rim_bits if guarded else None))[:MESH_CONTACTS]
        old = self.kept[i]
        take = match_history([n for _t, n, _d in hits], [o[0] for o in old], [True] * len(old))
        mat, wall_mat = sim.scene.material[i], self.wall.material
        pair = sim.table[mat, wall_mat]
        new = []
        for (_tri, n, delta), j in zip(hits, take, strict=True):
            u_old = old[j][1] if j >= 0 else np.zeros(3)
            lever = radius - 0.5 * delta
            c = hertz_mindlin(n, delta, radius, sim.m[i], sim.v_pred[i] - v_wall, lever * sim.w_pred[i], lever, 0.0,
                              pair, u_old, dt_shear, sim.attractive, sim.sliding, sim.spring)
            f += c.force
            t += c.torque
            site = ContactSite(n, delta, radius, c.f_n, sim.w_pred[i], pair, dt_shear)
            terms = {}
            for term in sim.terms:  # the added terms, their histories carried with the contact's
                history = old[j][2][term.name] if j >= 0 else np.zeros(3 * term.history_real4s)
                torque, terms[term.name] = term.site_reference(site, sim.term_columns[term.name][mat, wall_mat], history)
                t += torque
            new.append((n, c.shear, terms))
        self.kept[i] = new
        return f, t
