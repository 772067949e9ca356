"""The contacts of a Simulation as a user reads them: one row per touching pair (grain-grain or
grain-wall) with its overlap, normal and tangential force, contact point and whether it slides.

The forces are rebuilt on the host, in float64, from what the last force evaluation of the device
used: the positions, the predicted velocities and spins (velocity Verlet's half-step estimate that
the contact law saw), and the tangential spring's history it stored with its Coulomb mode
(hertz_mindlin.h keeps "sticks" or "slides" in the history's w slot). The history holds the spring's
force F_e (pyclog.core.law.spring_of_history: F_e = -k_t u_t for the total spring, the stored force
itself for the incremental and rescaled ones), so the law is a closed formula (docs/model-sliding.md):

    sliding:  F_t = F_e                        (the spring already sits at mu |F_n|)
    sticking: F_t = F_e - s gamma_t v_t,       s = 1, or below 1 so that |F_t| = mu |F_n| ("elastic_cap")

so the rows reproduce the device's forces to its rounding, and sum to Simulation.forces().
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pyclog.core.constants import SHEAR_SLIDES
from pyclog.core.law import hertz_normal, history_of_spring, mindlin_stiffness, spring_of_history, sticking_shear
from pyclog.core.walls import pack_walls, reference_wall_contact


@dataclass(frozen=True)
class Contacts:
    """Every contact of the selected replicas; arrays of length C (vectors: (C, 3)), SI units.

    grain: the grain i the force acts on; other: the partner grain j, or -1 for a wall; wall: the
    wall index k, or -1 for a grain pair (each grain pair appears once, with i < j); replica;
    overlap: delta, m; normal: unit n from the partner to i; point: the contact point
    x_i - (R_i - delta/2) n, m; normal_force, tangential_force: on grain i, N (the partner feels the
    opposite); slides: True where Coulomb caps the tangential force (|F_t| = mu |F_n|);
    slip: the tangential velocity of the contact point of i relative to the partner that the law saw,
    m/s; shear: the tangential displacement u_t, m (for the incremental and rescaled springs, which keep
    their force F_e, the displacement -F_e / k_t that it stands for).
    """

    grain: np.ndarray
    other: np.ndarray
    wall: np.ndarray
    replica: np.ndarray
    overlap: np.ndarray
    normal: np.ndarray
    point: np.ndarray
    normal_force: np.ndarray
    tangential_force: np.ndarray
    slides: np.ndarray
    slip: np.ndarray
    shear: np.ndarray

    def __len__(self) -> int:
        return len(self.grain)

    @property
    def force(self) -> np.ndarray:
        """Total contact force on grain i, N."""
        return self.normal_force + self.tangential_force

    def select(self, keep) -> Contacts:
        keep = np.asarray(keep)
        return Contacts(**{k: getattr(self, k)[keep] for k in self.__dataclass_fields__})


def contact_force(n, delta, radius_eff, mass_eff, v_ij, spin, pair, u, sliding_now, attractive, sliding_rule,
                  spring="total"):
    """(F_n vector, F_t vector, slip v_t, u_t) on grain i of one contact from its stored spring history u
    and mode: the reference's terms (pyclog.core.law) at the stored spring; u_t is the tangential
    displacement the spring stands for (u itself for the total spring, -F_e / k_t otherwise)."""
    pair = tuple(float(x) for x in pair)
    v_n = float(v_ij @ n)
    normal = hertz_normal(delta, radius_eff, mass_eff, v_n, pair, attractive)
    v_t = v_ij - v_n * n - np.cross(spin, n)
    if pair[3] <= 0:
        return normal.f_n * n, np.zeros(3), v_t, u
    k_t = mindlin_stiffness(pair[1], normal.sqrt_Rd)
    f_t = spring_of_history(u, k_t, spring)
    u_t = u if spring == "total" else history_of_spring(f_t, k_t, "total")
    if not sliding_now:
        f_t = sticking_shear(f_t, v_t, k_t, mass_eff, pair, normal.f_n, sliding_rule)
    return normal.f_n * n, f_t, v_t, u_t


def simulation_contacts(sim, replica=None, grains=None) -> Contacts:
    """The contacts of one replica (or of all, replica=None) of a Simulation, between steps; grains: an
    optional (N,) mask, keeping only the contacts whose both grains (or whose grain, for a wall) are in it."""
    sc = sim.scene
    x = sim.positions()
    v = sim._read4(sim.vel_pred)
    w = sim._read4(sim.omega_pred) if sim.features.friction else np.zeros((sim.n, 3))
    on = sim.active()
    if replica is not None:
        if not 0 <= int(replica) < sim.n_replicas:
            from pyclog.errors import ParameterError

            raise ParameterError("replica", replica, f"must lie in 0..{sim.n_replicas - 1}")
        on &= sc.replica == int(replica)
    if grains is not None:
        on &= np.asarray(grains, bool)
    r, m, mat = sc.radii, sc.masses, sc.material
    table = sc.pair_table()
    attractive, rule, spring = sc.normal_force == "attractive", sc.sliding, sc.tangential_spring
    count, index, shear = sim._lists_by_id()
    rows = []
    for i in np.flatnonzero(on):
        for k in range(count[i]):
            j = int(index[i, k])
            if j <= i or not on[j]:
                continue
            d = x[i] - x[j]
            dist = float(np.linalg.norm(d))
            delta = r[i] + r[j] - dist
            if delta <= 0:
                continue
            n = d / dist
            a_i, a_j = r[i] - 0.5 * delta, r[j] - 0.5 * delta
            u, mode = shear[i, k, :3], shear[i, k, 3]
            f_n, f_t, v_t, u_t = contact_force(n, delta, r[i] * r[j] / (r[i] + r[j]), m[i] * m[j] / (m[i] + m[j]),
                                               v[i] - v[j], a_i * w[i] + a_j * w[j], table[mat[i], mat[j]], u,
                                               _slides(mode), attractive, rule, spring)
            rows.append((i, j, -1, delta, n, x[i] - a_i * n, f_n, f_t, _slides(mode), v_t, u_t))
    if sim.n_walls:
        reals, ints = pack_walls(list(sc.walls), len(sc.materials))
        wall_shear = sim._wall_shear_by_id()
        for i in np.flatnonzero(on):
            wall_on = sim.wall_enabled_for(int(sc.replica[i]))
            for k in range(sim.n_walls):
                if sc.walls[k].kind == "mesh":
                    rows += _mesh_rows(sim, k, i, wall_on, x, v, w, table, attractive, rule, spring)
                    continue
                hit = reference_wall_contact(reals[k], ints[k], wall_on, x[i], r[i]) if wall_on[k] else None
                if hit is None:
                    continue
                n, delta = hit
                a_i = r[i] - 0.5 * delta
                u, mode = wall_shear[i, k, :3], wall_shear[i, k, 3]
                f_n, f_t, v_t, u_t = contact_force(n, delta, r[i], m[i], v[i], a_i * w[i], table[mat[i], ints[k][2]],
                                                   u, _slides(mode), attractive, rule, spring)
                rows.append((i, -1, k, delta, n, x[i] - a_i * n, f_n, f_t, _slides(mode), v_t, u_t))
    return _pack(rows, sc.replica)


def _mesh_rows(sim, k, i, wall_on, x, v, w, table, attractive, rule, spring):
    """The contacts of grain i with mesh wall k, each with its kept history (Simulation.mesh_history)."""
    if not wall_on[k]:
        return []
    sc = sim.scene
    r, m = sc.radii[i], sc.masses[i]
    hits, v_wall = sim.mesh_contact_geometry(k, x[i], r, int(sc.replica[i]), wall_on)
    kept = sim.mesh_history()[i, k]
    rows = []
    for c, (n, delta) in enumerate(hits):
        a_i = r - 0.5 * delta
        u, mode = kept[c, :3], kept[c, 3]
        f_n, f_t, v_t, u_t = contact_force(n, delta, r, m, v[i] - v_wall, a_i * w[i], table[sc.material[i], sc.walls[k].material],
                                           u, _slides(mode), attractive, rule, spring)
        rows.append((i, -1, k, delta, n, x[i] - a_i * n, f_n, f_t, _slides(mode), v_t, u_t))
    return rows


def _slides(mode_slot: float) -> bool:
    """The Coulomb mode kept in u_t's w slot: 4 x (steps stuck above the omega dt limit) + mode."""
    return int(round(mode_slot)) % 4 == SHEAR_SLIDES


def _pack(rows, replica_of) -> Contacts:
    if not rows:
        z3, zi = np.zeros((0, 3)), np.zeros(0, np.int64)
        return Contacts(zi, zi, zi, zi, np.zeros(0), z3, z3, z3, z3, np.zeros(0, bool), z3, z3)
    cols = list(zip(*rows, strict=True))
    grain = np.array(cols[0], np.int64)
    return Contacts(grain=grain, other=np.array(cols[1], np.int64), wall=np.array(cols[2], np.int64),
                    replica=np.asarray(replica_of)[grain].astype(np.int64), overlap=np.array(cols[3], float),
                    normal=np.array(cols[4], float), point=np.array(cols[5], float),
                    normal_force=np.array(cols[6], float), tangential_force=np.array(cols[7], float),
                    slides=np.array(cols[8], bool), slip=np.array(cols[9], float), shear=np.array(cols[10], float))
