"""The float64 NumPy reference: the same contact law (pyclog.core.law), walls (pyclog.core.walls) and
integrator as the kernels, written plainly, one contact at a time. Tests run a scene here and on a
device and compare; the reference decides what the right answer is (as OpenMM's Reference platform does).

Neighbours are found with a k-d tree (scipy), so the reference stays O(N log N) per step; it is meant
for small systems and short runs.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from pyclog.core.constants import SPHERE_INERTIA
from pyclog.core.law import ContactSite, added_terms, hertz_mindlin
from pyclog.core.mesh_reference import ReferenceMesh
from pyclog.core.walls import pack_walls, reference_wall_contact


class ReferenceSimulation:
    """The scene integrated in float64 NumPy with the kernels' scheme (see clkernels/integrate.cl)."""

    def __init__(self, scene):
        s = self.scene = scene
        self.n = s.n_grains
        self.x = s.positions.astype(float).copy()
        self.v = s.velocities.astype(float).copy()
        self.w = s.angular_velocities.astype(float).copy()
        self.v_pred, self.w_pred = self.v.copy(), self.w.copy()
        self.r, self.m = s.radii.astype(float), s.masses.astype(float)
        self.inertia = SPHERE_INERTIA * self.m * self.r**2
        self.g = np.array(s.gravity, float)
        self.table = s.pair_table()
        self.wall_real, self.wall_int = pack_walls(list(s.walls), len(s.materials))
        self.n_walls = len(s.walls)
        self.wall_on = np.ones((s.n_replicas, max(self.n_walls, 1)), bool)
        for k, wall in enumerate(s.walls):
            self.wall_on[:, k] = wall.enabled
        self.history: dict[tuple[int, int], np.ndarray] = {}
        self.wall_history = np.zeros((self.n, max(self.n_walls, 1), 3))
        # the law's added terms the scene needs (pyclog.core.law.added_terms): their
        # pair-table columns and their histories by term name, kept as u_t is (an xyz per real4 of history)
        self.terms = [term for term in added_terms() if term.needed(s)]
        self.term_columns = {term.name: s.term_table(term.name) for term in self.terms}
        self.term_history: dict[str, dict[tuple[int, int], np.ndarray]] = {term.name: {} for term in self.terms}
        self.wall_term_history = {term.name: np.zeros((self.n, max(self.n_walls, 1), 3 * term.history_real4s))
                                  for term in self.terms}
        self.active = np.ones(self.n, bool)
        self.exit_step = np.full(self.n, -1)
        self.step_count = 0
        self.exit_z = -np.inf if s.exit_z is None else s.exit_z
        self.sink_z = -np.inf if s.sink_z is None else s.sink_z
        self.attractive = s.normal_force == "attractive"
        self.sliding = s.sliding
        self.spring = s.tangential_spring
        # mesh walls (pyclog.core.mesh_reference), by wall index; eval_step: the step of the positions
        # the forces are evaluated at (the step about to complete)
        self.meshes = {k: ReferenceMesh(k, w, self.n, s.n_replicas) for k, w in enumerate(s.walls) if w.kind == "mesh"}
        self.eval_step = 0
        self.f, self.t = self.contact_forces(0.0)

    def pairs(self):
        """Every touching pair (i < j) of active grains in the same replica."""
        idx = np.flatnonzero(self.active)
        if idx.size < 2:
            return []
        tree = cKDTree(self.x[idx])
        out = []
        for a, b in tree.query_pairs(2.0 * float(self.r.max())):
            i, j = sorted((int(idx[a]), int(idx[b])))
            if self.scene.replica[i] != self.scene.replica[j]:
                continue
            if np.linalg.norm(self.x[i] - self.x[j]) < self.r[i] + self.r[j]:
                out.append((i, j))
        return sorted(out)

    def contact_forces(self, dt_shear):
        """Forces and torques at the current positions with the predicted velocities; advances u_t."""
        f, t = np.zeros((self.n, 3)), np.zeros((self.n, 3))
        new_history, new_terms = {}, {term.name: {} for term in self.terms}
        mat = self.scene.material
        for i, j in self.pairs():
            for a, b in ((i, j), (j, i)):
                r = self.x[a] - self.x[b]
                dist = float(np.linalg.norm(r))
                delta = self.r[a] + self.r[b] - dist
                n = r / dist
                la, lb = self.r[a] - 0.5 * delta, self.r[b] - 0.5 * delta
                radius_eff = self.r[a] * self.r[b] / (self.r[a] + self.r[b])
                c = hertz_mindlin(
                    n, delta, radius_eff,
                    self.m[a] * self.m[b] / (self.m[a] + self.m[b]), self.v_pred[a] - self.v_pred[b],
                    la * self.w_pred[a] + lb * self.w_pred[b], la, 1.0 / dist, self.table[mat[a], mat[b]],
                    self.history.get((a, b), np.zeros(3)), dt_shear, self.attractive, self.sliding, self.spring)
                f[a] += c.force
                t[a] += c.torque
                new_history[(a, b)] = c.shear
                site = ContactSite(n, delta, radius_eff, c.f_n, self.w_pred[a] - self.w_pred[b],
                                   self.table[mat[a], mat[b]], dt_shear)
                for term in self.terms:
                    torque, new_terms[term.name][(a, b)] = term.site_reference(
                        site, self.term_columns[term.name][mat[a], mat[b]],
                        self.term_history[term.name].get((a, b), np.zeros(3 * term.history_real4s)))
                    t[a] += torque
        self.history, self.term_history = new_history, new_terms
        for i in np.flatnonzero(self.active):
            on = self.wall_on[self.scene.replica[i]]
            for k in range(self.n_walls):
                if k in self.meshes:
                    fm, tm = self.meshes[k].forces(self, i, on, self.eval_step, dt_shear)
                    f[i] += fm
                    t[i] += tm
                    continue
                hit = reference_wall_contact(self.wall_real[k], self.wall_int[k], on, self.x[i], self.r[i]) if on[k] else None
                if hit is None:
                    self.wall_history[i, k] = 0.0
                    for history in self.wall_term_history.values():
                        history[i, k] = 0.0
                    continue
                n, delta = hit
                lever = self.r[i] - 0.5 * delta
                c = hertz_mindlin(n, delta, self.r[i], self.m[i], self.v_pred[i], lever * self.w_pred[i],
                                  lever, 0.0, self.table[mat[i], self.wall_int[k][2]],
                                  self.wall_history[i, k], dt_shear, self.attractive, self.sliding, self.spring)
                f[i] += c.force
                t[i] += c.torque
                self.wall_history[i, k] = c.shear
                site = ContactSite(n, delta, self.r[i], c.f_n, self.w_pred[i], self.table[mat[i], self.wall_int[k][2]],
                                   dt_shear)
                for term in self.terms:
                    history = self.wall_term_history[term.name]
                    torque, history[i, k] = term.site_reference(
                        site, self.term_columns[term.name][mat[i], self.wall_int[k][2]], history[i, k])
                    t[i] += torque
        return f, t

    def step(self, n_steps=1):
        dt = self.scene.dt
        on = self.active[:, None]
        for _ in range(n_steps):
            a = self.f / self.m[:, None] + self.g
            alpha = self.t / self.inertia[:, None]
            self.v = np.where(on, self.v + 0.5 * dt * a, self.v)
            self.w = np.where(on, self.w + 0.5 * dt * alpha, self.w)
            self.x = np.where(on, self.x + dt * self.v, self.x)
            self.v_pred = np.where(on, self.v + 0.5 * dt * a, self.v_pred)
            self.w_pred = np.where(on, self.w + 0.5 * dt * alpha, self.w_pred)
            self.eval_step = self.step_count + 1
            self.f, self.t = self.contact_forces(dt)
            self.step_count += 1
            a = self.f / self.m[:, None] + self.g
            self.v = np.where(on, self.v + 0.5 * dt * a, self.v)
            self.w = np.where(on, self.w + 0.5 * dt * self.t / self.inertia[:, None], self.w)
            fell = self.active & (self.x[:, 2] < self.exit_z) & (self.exit_step < 0)
            self.exit_step[fell] = self.step_count
            sunk = self.active & (self.x[:, 2] < self.sink_z)
            self.active &= ~sunk
            self.v[sunk] = 0.0
            self.w[sunk] = 0.0
            on = self.active[:, None]

    def start_wall_motion(self, k: int, replicas=None):
        """Start mesh wall k's translation now (Simulation.start_wall_motion)."""
        rows = slice(None) if replicas is None else np.atleast_1d(replicas)
        self.meshes[k].start[rows] = self.step_count
