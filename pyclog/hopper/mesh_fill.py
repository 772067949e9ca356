"""Whether a hopper's mesh walls hold its fill: the rule of docs/mesh-walls.md ("The fill region"), checked
when the scene is loaded, before any work (pyclog.hopper.mesh_fill_check; the geometry in
pyclog.core.mesh_geometry, the refusals in pyclog.hopper.mesh_fill_advice).

The fill (pyclog.hopper.fill) places grain centres in the column of fill_region: radius R about the
vertical through the outlet centre (x = y = 0), z0 to z1. Every grain then lies in the fill's solid, the
cylinder of radius R + r_max from z0 - r_max to z1 + r_max (r_max the largest grain radius; a grain of
radius r_i has its centre within R + r_max - r_i of the axis). With mesh walls the hopper holds it when

1. no triangle of the walls (body and plate) enters that solid deeper than the overlap tolerance
   (overlap_tolerance: the overlap a grain reaches anyway when it lands on a wall at the fill's fastest
   impact speed, at most MAX_TOLERANCE of its radius); the depth is exact (the triangle clipped to the
   solid's heights, its nearest point to the axis), not sampled;
2. the walls surround the fill: a horizontal ray from the axis, at every height of the solid (steps of at
   most RAY_STEP grain diameters) and in each of the RAY_DIRECTIONS directions of pyclog.core.mesh_geometry, meets a triangle (an open top
   below the fill, a mesh beside the axis or a hole in its side lets rays out);
3. a closed body mesh (a solid wall) does not hold the fill inside its material (winding number < 1/2).

Otherwise a ParameterError names what to change: hopper.diameter (with the largest that fits),
walls.segments (with the fewest that fit), the outlet centre walls.outlet_x/_y/_z, or grains.count.
"""

from __future__ import annotations

import math

from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY
from pyclog.hopper.geometry import FILL_WALL_SPACING, diameter_range, fill_region, hopper_top, material_of

MAX_TOLERANCE = 0.05  # of the smallest grain radius: the most overlap the fill may start with, however soft
RAY_STEP = 0.5  # grain diameters between the heights of the rays
CLEARANCE = 0.5 * (FILL_WALL_SPACING - 1.0)  # of d_hi: the fill's own gap to a wall of diameter hopper.diameter


def fill_solid(cfg):
    """(z_low, z_high, radius) m of the cylinder about the z axis in which every grain of the fill lies."""
    z0, z1, radius = fill_region(cfg)
    r_max = 0.5 * diameter_range(cfg)[1]
    return z0 - r_max, z1 + r_max, radius + r_max


def overlap_tolerance(cfg) -> float:
    """The deepest a wall may enter the fill's solid, m: the peak overlap of the smallest grain meeting a
    wall head-on at sqrt(2 g H) (H the hopper's top above the outlet: the fastest impact of the fill),
    which the run meets anyway, and at most MAX_TOLERANCE of that grain's radius."""
    m = material_of(cfg)
    r = 0.5 * diameter_range(cfg)[0]
    speed = math.sqrt(2.0 * GRAVITY * hopper_top(cfg))
    mass = m.density * 4.0 / 3.0 * math.pi * r**3
    return min(mat.hertz_peak_overlap(mat.effective_young(m, m), r, mass, speed), MAX_TOLERANCE * r)


def room_below(cfg, z_top: float) -> int:
    """How many grains the fill region holds with its grains' tops below z_top, m (fill_region's rule)."""
    z0, z1, _ = fill_region(cfg)
    r_max = 0.5 * diameter_range(cfg)[1]
    n = cfg["grains"]["count"]
    return max(int(n * (z_top - r_max - z0) / max(z1 - z0, 1e-300)), 0)
