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

from .contacts import simulation_contacts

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
    return {"grain_id": ids.astype(np.int64), "position": x[ids], "radius": sc.radii[ids], "role": role.astype(np.int64),
            "contact_grain": c.grain, "contact_other": c.other, "contact_wall": c.wall, "contact_point": c.point,
            "contact_force": c.force, "contact_normal_force": f_n, "contact_slides": c.slides,
            "load_grains": load}
