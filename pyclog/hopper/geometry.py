"""The paper's hopper as walls: its geometry, material and time step (the fill and the engine Scene
built from it: pyclog.hopper.fill).

Coordinates: z up, the outlet plane at z = 0, the hopper axis at x = y = 0. Walls, in this order:
0 the plate (a disk of the outlet's radius at z = 0, removed at opening), 1 the bottom (a flat
annulus when theta = 0, else a cone frustum from the outlet up to D0), 2 the cylinder of diameter D0.
The outlet rim is a convex edge (edge contacts on) guarded by the plate: it counts only once the
plate is gone. The bottom/cylinder junction is a concave corner (edges off there: no double contact).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY
from pyclog.core.scene import MAX_DT_RAYLEIGH_FRACTION
from pyclog.core.walls import Annulus, Cone, Cylinder
from pyclog.errors import ParameterError

# the fill keeps each grain centre this many of the largest radii from the hopper's wall (a gap of 0.025 d_hi)
FILL_WALL_SPACING = 1.05

if TYPE_CHECKING:  # annotations only: config calls fill_region and hopper_dt, so hopper must not import it
    from pyclog.hopper.config import HopperConfig

PLATE, BOTTOM, CYLINDER = 0, 1, 2


def material_of(cfg: HopperConfig) -> mat.Material:
    """The grains' and walls' material: every key of the scene's [material] section is a Material field."""
    return mat.Material("grain", **cfg["material"])


def cone_height(cfg: HopperConfig) -> float:
    h = cfg["hopper"]
    return 0.5 * (h["diameter"] - h["outlet"]) * math.tan(math.radians(h["angle"]))


def diameter_range(cfg):
    d, spread = cfg.d, cfg["grains"]["size_spread"]
    return d * (1 - spread), d * (1 + spread)


def fill_region(cfg: HopperConfig):
    """(z_bottom, z_top, radius) of the column in which grains are placed at the start, m.

    Its height holds N grains at packing fraction protocol.fill_fraction. With hopper.height given,
    a fill that does not fit is an error naming grains.count.
    """
    n = cfg["grains"]["count"]
    d_lo, d_hi = diameter_range(cfg)
    mean_volume = math.pi / 6 * (d_lo**3 + d_lo**2 * d_hi + d_lo * d_hi**2 + d_hi**3) / 4  # <d^3> uniform
    radius = 0.5 * cfg["hopper"]["diameter"] - 0.5 * d_hi * FILL_WALL_SPACING
    z_bottom = cone_height(cfg) + cfg["protocol"]["fill_gap"] + 0.5 * d_hi
    phi = cfg["protocol"]["fill_fraction"]
    height = n * mean_volume / (phi * math.pi * radius**2)
    z_top = z_bottom + max(height, d_hi)
    if cfg["hopper"]["height"] != "auto":
        top = cone_height(cfg) + cfg["hopper"]["height"]
        if z_top > top - 0.5 * d_hi:
            room = (top - 0.5 * d_hi - z_bottom) * phi * math.pi * radius**2 / mean_volume
            raise ParameterError("grains.count", n, f"the fill region of hopper.height = {cfg['hopper']['height']:g} m holds "
                                 f"at most {max(int(room), 0)} grains at fill_fraction {phi:g}",
                                 "use fewer grains, a taller hopper (or height = 'auto'), or a larger fill_fraction <= 0.35")
    return z_bottom, z_top, radius


def hopper_top(cfg: HopperConfig) -> float:
    if cfg["hopper"]["height"] != "auto":
        return cone_height(cfg) + cfg["hopper"]["height"]
    return fill_region(cfg)[1] + cfg.d


def damping_speed(cfg: HopperConfig) -> float:
    """The reference impact speed of damping_map = "step", m/s: numerics.damping_speed, or 'auto', the
    free-fall speed sqrt(2 g H) from the hopper's top H (above the outlet) to the outlet, the fastest
    impact of the fill and of the discharge above the outlet."""
    v = cfg["numerics"]["damping_speed"]
    return math.sqrt(2.0 * GRAVITY * hopper_top(cfg)) if v == "auto" else float(v)


def hopper_dt(cfg: HopperConfig) -> float:
    """The time step, s: numerics.dt, or numerics.dt_rayleigh x the Rayleigh time of the smallest grain."""
    nm = cfg["numerics"]
    t_r = mat.rayleigh_time(material_of(cfg), 0.5 * diameter_range(cfg)[0])
    dt = nm["dt_rayleigh"] * t_r if nm["dt"] == "auto" else nm["dt"]
    if dt > MAX_DT_RAYLEIGH_FRACTION * t_r and not nm["allow_large_dt"]:
        name = "numerics.dt_rayleigh" if nm["dt"] == "auto" else "numerics.dt"
        raise ParameterError(name, nm["dt_rayleigh"] if nm["dt"] == "auto" else dt,
                             f"the step {dt:.3g} s exceeds {MAX_DT_RAYLEIGH_FRACTION} x the Rayleigh time ({t_r:.3g} s)",
                             "choose a smaller step or set numerics.allow_large_dt = true to insist")
    return dt


def walls(cfg: HopperConfig, analytic: bool = False):
    """The scene's walls: the plate, the bottom and the cylinder; with mesh walls in [walls] (and not
    analytic), the plate and the body as meshes (pyclog.hopper.mesh_walls)."""
    from pyclog.hopper.mesh_walls import mesh_walls, uses_meshes

    if not analytic and uses_meshes(cfg):
        return mesh_walls(cfg, walls(cfg, analytic=True), hopper_top(cfg))
    h = cfg["hopper"]
    r0, r_out = 0.5 * h["diameter"], 0.5 * h["outlet"]
    hc = cone_height(cfg)
    plate = Annulus(name="plate", z=0.0, r_inner=0.0, r_outer=r_out, inner_edge=False, outer_edge=False)
    if h["angle"] == 0:
        bottom = Annulus(name="bottom", z=0.0, r_inner=r_out, r_outer=r0, inner_edge=True, outer_edge=False,
                         guard=PLATE)
    else:
        bottom = Cone(name="bottom", r_low=r_out, z_low=0.0, r_high=r0, z_high=hc, lower_edge=True,
                      upper_edge=False, guard=PLATE)
    cylinder = Cylinder(name="cylinder", radius=r0, z_low=hc, z_high=hopper_top(cfg), lower_edge=False,
                        upper_edge=False)
    return (plate, bottom, cylinder)
