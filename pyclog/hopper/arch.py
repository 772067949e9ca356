"""The arch that blocks the outlet at the first clog: the grains near the outlet, their contacts, and
the grains that carry the arch's load onto the outlet rim.

Definitions (lengths from the outlet centre, on the axis at z = 0; D the outlet diameter, d the grain
diameter):

- the outlet region: the grains (not yet exited) whose centre lies within one outlet diameter D of
  the outlet centre; the arch record keeps them and every contact among them or with a wall;
- over the hole: a region grain whose centre is inside the outlet's cylinder, rho < D/2; nothing
  holds it from below but its contacts;
- a rim contact: a contact of a region grain with a wall whose contact point lies within one grain
  diameter d of the outlet rim (the circle rho = D/2, z = 0), pushing the grain away from the wall;
- the load carriers (arch_load_grains, stored per run): the region grains with a rim contact that
  are joined to a grain over the hole by a chain of compressive grain-grain contacts (F_n > 0) through
  grains of the arch band, rho < D/2 + d (over the hole or beside its rim). These are the grains
  through which the weight held over the hole reaches the rim: the feet of the arch.
"""

from __future__ import annotations

from collections import deque

import numpy as np

from pyclog.core.contacts import simulation_contacts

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
    region = on & (np.linalg.norm(x, axis=1) < outlet_diameter)
    ids = np.flatnonzero(region)
    c = simulation_contacts(sim, replica, grains=region)  # the contacts among region grains and with walls
    f_n = np.einsum("ij,ij->i", c.normal_force, c.normal) if len(c) else np.zeros(0)
    rho = np.hypot(x[:, 0], x[:, 1])
    over_hole = region & (rho < 0.5 * outlet_diameter)
    rho_c = np.hypot(c.point[:, 0], c.point[:, 1]) if len(c) else np.zeros(0)
    z_c = c.point[:, 2] if len(c) else np.zeros(0)
    rim = (c.wall >= 0) & (f_n > 0) & (np.hypot(rho_c - 0.5 * outlet_diameter, z_c) <= grain_diameter)
    on_rim = np.zeros(sim.n, bool)
    on_rim[c.grain[rim]] = True
    # grains joined to a grain over the hole through compressive contacts within the arch band
    band = region & (rho < 0.5 * outlet_diameter + grain_diameter)
    links: dict[int, list[int]] = {int(i): [] for i in ids}
    chain = (c.other >= 0) & (f_n > 0)
    chain &= band[c.grain] & band[np.maximum(c.other, 0)]
    for i, j in zip(c.grain[chain], c.other[chain], strict=True):
        links[int(i)].append(int(j))
        links[int(j)].append(int(i))
    reached = set(int(i) for i in np.flatnonzero(over_hole))
    todo = deque(reached)
    while todo:
        for j in links[todo.popleft()]:
            if j not in reached:
                reached.add(j)
                todo.append(j)
    load = np.array(sorted(i for i in reached if on_rim[i]), np.int64)
    role = np.where(over_hole[ids], ROLE_OVER_HOLE, ROLE_OTHER)
    role[np.isin(ids, load)] = ROLE_LOAD_CARRIER
    arch = {"grain_id": ids, "position": x[ids], "radius": sc.radii[ids], "role": role,
            "contact_grain": c.grain, "contact_other": c.other, "contact_wall": c.wall, "contact_point": c.point,
            "contact_normal": c.normal, "contact_force": c.force, "contact_normal_force": f_n,
            "contact_slides": c.slides, "load_grains": load}
    return as_arch(arch)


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

