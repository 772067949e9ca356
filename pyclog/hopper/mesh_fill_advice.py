"""The refusals of pyclog.hopper.mesh_fill: what reaches into the fill region or lets it out, where (in the
mesh file's own coordinates and units), and what to change, with the largest hopper.diameter or the
fewest walls.segments that fit when they can be computed."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from pyclog.core.mesh import UNITS
from pyclog.core.mesh_geometry import lateral_reach, ray_directions, rays_meet
from pyclog.errors import ParameterError
from pyclog.hopper.geometry import diameter_range
from pyclog.hopper.mesh_fill import CLEARANCE, fill_solid, overlap_tolerance, room_below

MAX_SEGMENTS = 4096  # walls.segments' upper bound (docs/schema.md)


def _d(x: float, cfg) -> str:
    return f"{x / cfg.d:.4g} d"


def _in_file(cfg, point) -> str:
    """A hopper-frame point (m) in the files' coordinates and units."""
    w = cfg["walls"]
    p = np.asarray(point) + np.array([w["outlet_x"], w["outlet_y"], w["outlet_z"]])
    u = UNITS[w["units"]]
    return "(" + ", ".join(f"{round(x / u, 6) + 0.0:.4g}" for x in p) + f") {w['units']}"


def _with_diameter(cfg, diameter: float):
    """cfg (a HopperConfig) with another hopper.diameter, not checked again: only fill_solid reads it."""
    values = {s: dict(f) for s, f in cfg.values.items()}
    values["hopper"]["diameter"] = diameter
    return dataclasses.replace(cfg, values=values)


def largest_diameter(cfg, corners) -> float | None:
    """The largest hopper.diameter, m, whose fill solid no triangle (corners (T, 3, 3) m, fixed) enters deeper
    than the tolerance, or None if none of at least max(2 d, the outlet) does. The fill solid's radius is
    D0 / 2 - CLEARANCE d_hi and its heights depend on D0 (the cone's top, the column's height), so it is
    iterated: D0 <- 2 (reach + tolerance) + 2 CLEARANCE d_hi, which only shrinks, until it fits."""
    d_hi = diameter_range(cfg)[1]
    smallest = max(2 * cfg.d, cfg["hopper"]["outlet"])
    diameter = cfg["hopper"]["diameter"]
    for _ in range(50):
        trial = _with_diameter(cfg, diameter)
        try:
            z_low, z_high, _ = fill_solid(trial)
            tol = overlap_tolerance(trial)
        except ParameterError:
            return None
        reach = float(lateral_reach(corners, z_low + tol, z_high - tol)[0].min())
        fits = 2 * (reach + tol) + 2 * CLEARANCE * d_hi
        if fits >= diameter:
            return diameter
        diameter = fits * (1 - 1e-12)
        if diameter <= smallest:
            return None
    return None


def _apothem(cfg, segments: int) -> float:
    """The least distance of the tessellated cylinder's facets from the axis, m: r0 cos(pi / N), or YADE's
    polygon of the circle's area (its circumradius r0 sqrt(2 pi / (N sin(2 pi / N))))."""
    r0 = 0.5 * cfg["hopper"]["diameter"]
    if cfg["walls"]["layout"] == "yade":
        r0 *= math.sqrt(2 * math.pi / (segments * math.sin(2 * math.pi / segments)))
    return r0 * math.cos(math.pi / segments)


def deepest_message(cfg, name: str, k: int, reach: float, point, solid, tol: float, body) -> ParameterError:
    """The refusal of a triangle (triangle k of walls.`name`) whose nearest point to the fill's axis is
    `point` (hopper frame, m), `reach` from it: inside the fill solid (z_low, z_high, radius) by more than tol;
    body: the body's TriangleMesh."""
    w, h = cfg["walls"], cfg["hopper"]
    z_low, z_high, radius = solid
    depth = radius - reach
    where = (f"the fill region's grains lie within {_d(radius, cfg)} of the vertical through the outlet centre, "
             f"from z = {_d(z_low, cfg)} to {_d(z_high, cfg)}; {{what}}: {_d(reach, cfg)} from it at "
             f"z = {_d(point[2], cfg)}, {_d(depth, cfg)} into the grains ({_d(tol, cfg)} of overlap allowed, "
             "as much as a grain landing on a wall overlaps it)")
    if name == "mesh" and w["segments"] > 0:
        n = w["segments"]
        need = next((m for m in range(3, MAX_SEGMENTS + 1) if _apothem(cfg, m) >= radius - tol), None)
        chord = _d(0.5 * h["diameter"] - _apothem(cfg, n), cfg)
        what = f"the facets of the {n}-sided tessellation (chords {chord} inside hopper.diameter / 2)"
        hint = (None if need is not None and need <= n else f"at least {need} segments fit" if need
                else "no walls.segments up to 4096 fits: widen hopper.diameter")
        return ParameterError("walls.segments", n, where.format(what=what), hint)
    if name == "plate":
        return ParameterError("walls.plate", w["plate"], where.format(what=f"its triangle {k} at {_in_file(cfg, point)}"),
                              "the plate closes the outlet, below the fill region: check the file's outlet_z and units")
    fit = largest_diameter(cfg, body.vertices[body.triangles]) if reach > 0 else None
    advice = []
    if point[2] < z_low + diameter_range(cfg)[1]:  # within a grain of the fill's bottom
        advice.append("the mesh rises into the fill's bottom: raise protocol.fill_gap, or give hopper.angle the mesh's cone angle")
    if fit is not None:
        advice.append(f"a hopper.diameter of at most {math.floor(fit / cfg.d * 1000) / 1000:g} d keeps the fill clear of "
                      "this mesh")
    elif reach == 0:
        advice.append("the fill's axis itself meets the mesh")
    else:
        advice.append("no hopper.diameter wider than the outlet (and at least 2 d) fits this mesh")
    advice.append("or, if the mesh is off the fill's axis, put walls.outlet_x, walls.outlet_y on the silo's axis "
                  f"(the mesh spans {_span(cfg, body)})")
    return ParameterError("hopper.diameter", h["diameter"],
                          where.format(what=f"walls.mesh (triangle {k} at {_in_file(cfg, point)})"), "; ".join(advice))


def _span(cfg, mesh) -> str:
    w = cfg["walls"]
    lo, hi = mesh.bounds()
    shift = np.array([w["outlet_x"], w["outlet_y"], w["outlet_z"]])
    lo, hi, u = lo + shift, hi + shift, UNITS[w["units"]]
    return ", ".join(f"{a} = {lo[i] / u:.4g} to {hi[i] / u:.4g}" for i, a in enumerate("xyz")) + f" {w['units']}"


def _walls_top(corners, met_at: float, open_at: float, d: float) -> float:
    """The height, m, between met_at (every ray meets a wall) and open_at (one does not), to 1e-6 d, above
    which a ray from the axis meets no wall (bisection)."""
    while open_at - met_at > 1e-6 * d:
        z = 0.5 * (met_at + open_at)
        if rays_meet(corners, np.array([z]), ray_directions()).all():
            met_at = z
        else:
            open_at = z
    return met_at


def enclosure_message(cfg, heights, met, solid, body, corners) -> ParameterError:
    """The refusal of walls (corners (T, 3, 3) m, body and plate) that let a horizontal ray from the fill's
    axis out: met (H, K) per height and direction of pyclog.core.mesh_geometry.rays_meet."""
    z_low, z_high, _ = solid
    bad = ~met.all(axis=1)
    first = int(np.argmax(bad))
    u = ray_directions()[int(np.argmin(met[first]))]
    ray = f"a horizontal ray from the fill's axis at z = {_d(heights[first], cfg)} along ({u[0]:.3f}, {u[1]:.3f}, 0) meets no wall"
    if first > 0 and bad[first:].all():  # surrounded below, open above: the walls end under the fill's top
        top = _walls_top(corners, float(heights[first - 1]), float(heights[first]), cfg.d)
        return ParameterError("grains.count", cfg["grains"]["count"],
                              f"the fill region's grains reach z = {_d(z_high, cfg)} but walls.mesh surrounds them only up "
                              f"to about z = {_d(top, cfg)} ({ray})",
                              f"at most {room_below(cfg, top)} grains fit below it: fewer grains, a larger "
                              "protocol.fill_fraction (<= 0.35), or a taller mesh")
    return ParameterError("walls.mesh", cfg["walls"]["mesh"],
                          f"does not surround the fill region (z = {_d(z_low, cfg)} to {_d(z_high, cfg)} about the vertical "
                          f"through the outlet centre): {ray}",
                          "walls.outlet_x, walls.outlet_y, walls.outlet_z (the files' coordinates) must put the outlet "
                          f"centre under the silo, on its axis (the mesh spans {_span(cfg, body.mesh)})")


def solid_message(cfg, winding: float) -> ParameterError:
    return ParameterError("walls.mesh", cfg["walls"]["mesh"],
                          f"is a closed surface (a solid wall) and the fill region lies inside its material (winding "
                          f"number {winding:.3g} about the fill's axis)",
                          "give the silo as an open sheet (open = true), or move the outlet centre (walls.outlet_x, "
                          "walls.outlet_y, walls.outlet_z) into its hollow")
