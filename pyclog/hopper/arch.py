"""The arch that blocks the outlet at the first clog: the grains near the outlet, their contacts, and
the grains that carry the arch's load onto the outlet rim.

Definitions (lengths from the outlet centre, on the axis at z = 0; D the outlet diameter, d the grain
diameter; near the outlet and over the hole are those of pyclog.hopper.outlet_region, which says why):

- the outlet region: the grains (not yet exited) near the outlet, centre within one outlet diameter D
  of the outlet centre; the arch record keeps them and every contact among them or with a wall;
- over the hole: a region grain whose centre lies more than its radius inside the rim,
  rho < D/2 - R: it lies wholly inside the hole's cylinder, so only its contacts with other grains
  hold it up (the grains the clog criterion's covered test counts);
- a rim contact: a contact of a region grain with a wall whose contact point lies within one grain
  diameter d of the outlet rim (the circle rho = D/2, z = 0), pushing the grain away from the wall;
- the load carriers (arch_load_grains, stored per run): the region grains with a rim contact that
  are joined to a grain over the hole by a chain of compressive grain-grain contacts (F_n > 0) through
  grains of the arch band, rho < D/2 + d (over the hole or beside its rim). These are the grains
  through which the weight held over the hole reaches the rim: the feet of the arch.

arch_roles computes the roles from a stored record's own fields, so stored arches can be re-read
under these definitions without rerunning.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from pyclog.core.contacts import simulation_contacts
from pyclog.hopper.outlet_region import hole_radius, near_outlet, over_hole

ROLE_OTHER, ROLE_OVER_HOLE, ROLE_LOAD_CARRIER = 0, 1, 2


def outlet_arch(sim, replica: int, outlet_diameter: float, grain_diameter: float) -> dict:
    """The arch record of one replica (between steps, at the clog): arrays in SI units.

    grain_id, position (m), radius (m), role (ROLE_*) per region grain; contact_grain, contact_other
    (-1: wall), contact_wall (-1: grain), contact_point (m), contact_force (on contact_grain, N),
    contact_normal_force (N, > 0 compressive), contact_slides per contact; load_grains: the ids of
    the load carriers (module docstring)."""
    sc = sim.scene
    on = sim.active() & (sc.replica == replica) & (sim.exit_steps() < 0)
    x = sim.positions()
    region = on & near_outlet(x, outlet_diameter)
    ids = np.flatnonzero(region)
    c = simulation_contacts(sim, replica, grains=region)  # the contacts among region grains and with walls
    f_n = np.einsum("ij,ij->i", c.normal_force, c.normal) if len(c) else np.zeros(0)
    arch = {"grain_id": ids, "position": x[ids], "radius": sc.radii[ids],
            "contact_grain": c.grain, "contact_other": c.other, "contact_wall": c.wall, "contact_point": c.point,
            "contact_normal": c.normal, "contact_force": c.force, "contact_normal_force": f_n,
            "contact_slides": c.slides}
    arch["role"], arch["load_grains"] = arch_roles(arch, outlet_diameter, grain_diameter)
    return as_arch(arch)


def arch_roles(arch: dict, outlet_diameter: float, grain_diameter: float) -> tuple[np.ndarray, np.ndarray]:
    """(role per region grain, sorted grain ids of the load carriers) of an arch record, from its
    grain_id, position, radius and contact fields (module docstring); D and d in m."""
    ids = np.asarray(arch["grain_id"], np.int64)
    x = np.asarray(arch["position"], float).reshape(-1, 3)
    grain, other = np.asarray(arch["contact_grain"], np.int64), np.asarray(arch["contact_other"], np.int64)
    f_n = np.asarray(arch["contact_normal_force"], float)
    point = np.asarray(arch["contact_point"], float).reshape(-1, 3)
    rho = np.hypot(x[:, 0], x[:, 1])
    over = over_hole(x, np.asarray(arch["radius"], float), outlet_diameter)
    rim_r = hole_radius(outlet_diameter)
    rim = (np.asarray(arch["contact_wall"]) >= 0) & (f_n > 0)
    rim &= np.hypot(np.hypot(point[:, 0], point[:, 1]) - rim_r, point[:, 2]) <= grain_diameter
    on_rim = set(grain[rim].tolist())
    # grains joined to a grain over the hole through compressive contacts within the arch band
    band = set(ids[rho < rim_r + grain_diameter].tolist())
    links: dict[int, list[int]] = {int(i): [] for i in ids}
    for i, j, f in zip(grain.tolist(), other.tolist(), f_n.tolist(), strict=True):
        if j >= 0 and f > 0 and i in band and j in band:
            links[i].append(j)
            links[j].append(i)
    reached = set(ids[over].tolist())
    todo = deque(reached)
    while todo:
        for j in links[todo.popleft()]:
            if j not in reached:
                reached.add(j)
                todo.append(j)
    load = np.array(sorted(i for i in reached if i in on_rim), np.int64)
    role = np.where(over, ROLE_OVER_HOLE, ROLE_OTHER)
    role[np.isin(ids, load)] = ROLE_LOAD_CARRIER
    return role, load


# ---- the record's layout (the stores keep it field by field: pyclog.results.store) ----------------------------
# name: (dtype, components, axis, units, description). axis: "grain" (one entry per region grain),
# "contact" (one per contact) or "load" (one per load carrier); components 3 for vectors.
ARCH_FIELDS = {
    "grain_id": ("<i8", 1, "grain", "", "index of each region grain in the simulation (Scene order)"),
    "position": ("<f8", 3, "grain", "m", "centre of each region grain at the clog"),
    "radius": ("<f8", 1, "grain", "m", "radius of each region grain"),
    "role": ("<i8", 1, "grain", "", "0 other region grain, 1 over the hole, 2 load carrier (pyclog.hopper.arch)"),
    "contact_grain": ("<i8", 1, "contact", "", "the grain each contact force acts on (a grain_id)"),
    "contact_other": ("<i8", 1, "contact", "", "the partner grain (a grain_id), or -1 for a wall"),
    "contact_wall": ("<i8", 1, "contact", "", "the wall index of the scene, or -1 for a grain pair"),
    "contact_point": ("<f8", 3, "contact", "m", "contact point"),
    "contact_normal": ("<f8", 3, "contact", "", "unit normal from the partner to contact_grain"),
    "contact_force": ("<f8", 3, "contact", "N", "total contact force on contact_grain (normal + tangential); the "
                      "tangential part is contact_force - contact_normal_force contact_normal"),
    "contact_normal_force": ("<f8", 1, "contact", "N", "normal force along contact_normal (> 0: compressive)"),
    "contact_slides": ("|b1", 1, "contact", "", "Coulomb caps the tangential force (|F_t| = mu |F_n|)"),
    "load_grains": ("<i8", 1, "load", "", "grain_id of the load carriers (arch_load_grains of them)"),
}
ARCH_AXES = ("grain", "contact", "load")


def as_arch(arch: dict) -> dict:
    """The arch record in its stored layout: every field of ARCH_FIELDS with its dtype and shape
    (ValueError naming the field when one is missing or does not fit)."""
    out, sizes = {}, {}
    for name, (dtype, comps, axis, _, _) in ARCH_FIELDS.items():
        if name not in arch:
            raise ValueError(f"arch record: field {name!r} is missing")
        a = np.asarray(arch[name]).astype(dtype, copy=False)
        a = a.reshape(-1, 3) if comps == 3 else a.reshape(-1)
        if sizes.setdefault(axis, len(a)) != len(a):
            raise ValueError(f"arch record: field {name!r} has {len(a)} entries, the other {axis} fields {sizes[axis]}")
        out[name] = np.ascontiguousarray(a)
    return out


def arch_sizes(arch: dict) -> tuple[int, int, int]:
    """(region grains, contacts, load carriers) of an arch record."""
    return len(arch["grain_id"]), len(arch["contact_grain"]), len(arch["load_grains"])


def same_arch(a: dict | None, b: dict | None) -> bool:
    """Two arch records bitwise equal, dtypes included (None: no arch)."""
    if a is None or b is None:
        return a is None and b is None
    return all(np.asarray(a[k]).dtype == np.asarray(b[k]).dtype and np.array_equal(a[k], b[k]) for k in ARCH_FIELDS)

