"""The float64 NumPy reference: the same contact law, walls and integrator as the kernels, written
plainly, one contact at a time. Tests run a scene here and on a device and compare; the reference
decides what the right answer is (as OpenMM's Reference platform does).

Neighbours are found with a k-d tree (scipy), so the reference stays O(N log N) per step; it is meant
for small systems and short runs.
"""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from pyclog.core.constants import SHEAR_SLIDES as SLIDES
from pyclog.core.constants import SHEAR_STICKS as STICKS
from pyclog.core.constants import SPHERE_INERTIA, SQRT_5_6, STUCK_STEPS
from pyclog.core.walls import pack_walls, reference_wall_contact


def hertz_mindlin(n, delta, radius_eff, mass_eff, v_ij, spin, lever_i, inv_dist, pair, u_old, dt_shear,
                  attractive=True, sliding="elastic_cap"):
    """Force and torque on grain i and the new u_t of one contact (MODEL.md; see hertz_mindlin.h).

    n: unit normal from the partner to i; delta: overlap, m; v_ij = v_i - v_j, m/s;
    spin = a_i w_i + a_j w_j (a: centre-to-contact-point distance), m/s; inv_dist = 1/|r_ij| (0 for walls);
    pair = (Y*, G*, beta, mu); sliding: "elastic_cap" or "yade" (docs/model-sliding.md).
    Returns (force N, torque N m, u_t m), each a 3-vector.
    """
    f_n, f_t, u = contact_law(n, delta, radius_eff, mass_eff, v_ij, spin, inv_dist, pair, u_old, dt_shear,
                              attractive, sliding)[:3]
    return f_n * n + f_t, lever_i * np.cross(f_t, n), u


def normal_force(n, delta, radius_eff, mass_eff, v_ij, pair, attractive=True):
    """(F_n, sqrt(R* delta), v_n): the signed damped Hertz normal force along n (N), clamped at 0 unless
    attractive; F_n = k_n delta - gamma_n v_n, k_n = 4/3 Y* sqrt(R* delta) (hertz_mindlin.h)."""
    young_eff, _shear_eff, beta, _mu = pair
    sqrt_Rd = math.sqrt(radius_eff * delta)
    k_n = 4.0 / 3.0 * young_eff * sqrt_Rd
    v_n = float(v_ij @ n)
    gamma_n = -2.0 * SQRT_5_6 * beta * math.sqrt(2.0 * young_eff * mass_eff * sqrt_Rd)
    f_n = k_n * delta - gamma_n * v_n
    if not attractive:
        f_n = max(f_n, 0.0)
    return f_n, sqrt_Rd, v_n


def contact_law(n, delta, radius_eff, mass_eff, v_ij, spin, inv_dist, pair, u_old, dt_shear,
                attractive=True, sliding="elastic_cap"):
    """(F_n, F_t, u_t, mode) of one contact: the signed normal force along n (N), the tangential force
    on grain i (3-vector, N), the new tangential displacement (m), and what Coulomb did: STICKS (below
    mu |F_n|, spring + viscous shear) or SLIDES (the spring alone, capped at mu |F_n|; hertz_mindlin.h).
    The normal part (normal_force), then the tangential part (tangential_force)."""
    f_n, sqrt_Rd, v_n = normal_force(n, delta, radius_eff, mass_eff, v_ij, pair, attractive)
    if pair[3] == 0:  # no friction compiled in: no spring, no torque
        return f_n, np.zeros(3), np.zeros(3), STICKS
    f_t, u, mode = tangential_force(n, f_n, sqrt_Rd, v_n, mass_eff, v_ij, spin, inv_dist, pair, u_old, dt_shear,
                                    sliding)
    return f_n, f_t, u, mode


def tangential_force(n, f_n, sqrt_Rd, v_n, mass_eff, v_ij, spin, inv_dist, pair, u_old, dt_shear,
                     sliding="elastic_cap"):
    """(F_t, u_t, mode): the Mindlin spring with damping, capped by Coulomb (docs/model-sliding.md;
    mindlin_tangential in hertz_mindlin.h). f_n, sqrt_Rd, v_n: from normal_force; F_t on grain i (N) and
    the new u_t (m) are 3-vectors; mode: STICKS or SLIDES."""
    _young_eff, shear_eff, beta, mu = pair
    v_t = v_ij - v_n * n - np.cross(spin, n)
    u = u_old + dt_shear * (v_t - (u_old @ v_ij) * inv_dist * n)
    u = u - (u @ n) * n
    k_t = 8.0 * shear_eff * sqrt_Rd
    gamma_t = -2.0 * SQRT_5_6 * beta * math.sqrt(k_t * mass_eff)
    f_e = -k_t * u
    f_t = f_e - gamma_t * v_t
    f_t_max = mu * abs(f_n)
    f_e_len, f_t_len = float(np.linalg.norm(f_e)), float(np.linalg.norm(f_t))
    mode = STICKS
    if f_e_len > f_t_max or f_t_max <= 0:  # slides: the spring alone, capped along its own direction
        f_t = f_e * (f_t_max / f_e_len) if f_e_len > 0 else np.zeros(3)
        u, mode = (-f_t / k_t if k_t > 0 else np.zeros(3)), SLIDES
    elif sliding != "yade" and f_t_len > f_t_max:  # sticks: the viscous shear saturates at mu |F_n|
        f_t = saturated_shear(f_e, f_t - f_e, f_t_max)
    return f_t, u, mode


def contact_stability(delta, radius_eff, mass_eff, pair, loaded, stuck_before, omega2_limit):
    """(damping rate gamma_n / m* in 1/s, omega^2 of the fastest mode in 1/s^2, stuck steps) of one
    contact: the stability observer beside the law (contact_stability in hertz_mindlin.h; docs/model.md,
    "Time step and the stability checks"). The step follows the contact while damping rate x dt <= 1 and
    omega dt <= max_omega_dt. loaded: the tangential spring carries a displacement; stuck_before: the
    steps in a row it had been above omega2_limit = (max_omega_dt / dt)^2 before this one. The normal
    mode is k_n' / m* = 3/2 k_n / m*; the tangential spring acts on 2/7 m* (the contact points of two
    spheres, I = 2/5 m R^2), and counts once it has stayed above the limit for STUCK_STEPS steps."""
    young_eff, shear_eff, beta, mu = pair
    sqrt_Rd = math.sqrt(radius_eff * delta)
    k_n = 4.0 / 3.0 * young_eff * sqrt_Rd
    gamma_n = -2.0 * SQRT_5_6 * beta * math.sqrt(2.0 * young_eff * mass_eff * sqrt_Rd)
    omega2 = 1.5 * k_n / mass_eff
    stuck = 0
    if mu > 0:
        omega2_t = 3.5 * 8.0 * shear_eff * sqrt_Rd / mass_eff
        stuck = stuck_before + 1 if loaded and omega2_t > omega2_limit else 0
        if stuck > STUCK_STEPS:
            omega2 = max(omega2, omega2_t)
    return gamma_n / mass_eff, omega2, stuck


def saturated_shear(f_e, f_d, f_t_max):
    """F_e + s F_d with |F_e + s F_d| = f_t_max, 0 <= s < 1: a sticking contact's viscous shear F_d
    saturating so that spring (|F_e| <= f_t_max) and shear stay within the Coulomb limit."""
    e, d = f_e / f_t_max, f_d / f_t_max  # in units of mu |F_n|, as the kernel does
    a, b, c = float(d @ d), 2.0 * float(e @ d), float(e @ e) - 1.0
    root = math.sqrt(max(b * b - 4.0 * a * c, 0.0))
    s = (root - b) / (2.0 * a) if b < 0 and a > 0 else (-2.0 * c / (b + root) if b + root > 0 else 0.0)
    s = min(max(s, 0.0), 1.0)  # rounding can put c slightly above 0
    return f_e + s * f_d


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
        self.active = np.ones(self.n, bool)
        self.exit_step = np.full(self.n, -1)
        self.step_count = 0
        self.exit_z = -np.inf if s.exit_z is None else s.exit_z
        self.sink_z = -np.inf if s.sink_z is None else s.sink_z
        self.attractive = s.normal_force == "attractive"
        self.sliding = s.sliding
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
        new_history = {}
        mat = self.scene.material
        for i, j in self.pairs():
            for a, b in ((i, j), (j, i)):
                r = self.x[a] - self.x[b]
                dist = float(np.linalg.norm(r))
                delta = self.r[a] + self.r[b] - dist
                n = r / dist
                la, lb = self.r[a] - 0.5 * delta, self.r[b] - 0.5 * delta
                fa, ta, u = hertz_mindlin(
                    n, delta, self.r[a] * self.r[b] / (self.r[a] + self.r[b]),
                    self.m[a] * self.m[b] / (self.m[a] + self.m[b]), self.v_pred[a] - self.v_pred[b],
                    la * self.w_pred[a] + lb * self.w_pred[b], la, 1.0 / dist, self.table[mat[a], mat[b]],
                    self.history.get((a, b), np.zeros(3)), dt_shear, self.attractive, self.sliding)
                f[a] += fa
                t[a] += ta
                new_history[(a, b)] = u
        self.history = new_history
        for i in np.flatnonzero(self.active):
            on = self.wall_on[self.scene.replica[i]]
            for k in range(self.n_walls):
                hit = reference_wall_contact(self.wall_real[k], self.wall_int[k], on, self.x[i], self.r[i]) if on[k] else None
                if hit is None:
                    self.wall_history[i, k] = 0.0
                    continue
                n, delta = hit
                lever = self.r[i] - 0.5 * delta
                fa, ta, u = hertz_mindlin(n, delta, self.r[i], self.m[i], self.v_pred[i], lever * self.w_pred[i],
                                          lever, 0.0, self.table[mat[i], self.wall_int[k][2]],
                                          self.wall_history[i, k], dt_shear, self.attractive, self.sliding)
                f[i] += fa
                t[i] += ta
                self.wall_history[i, k] = u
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
