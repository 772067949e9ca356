"""The check that a hopper's mesh walls hold its fill (the rule: pyclog.hopper.mesh_fill), run when the scene is
loaded (pyclog.hopper.config), before any work."""

from __future__ import annotations

import math

import numpy as np

from pyclog.core.mesh_geometry import lateral_reach, ray_directions, rays_meet, winding_number
from pyclog.hopper.geometry import walls
from pyclog.hopper.mesh_fill import RAY_STEP, fill_solid, overlap_tolerance
from pyclog.hopper.mesh_fill_advice import deepest_message, enclosure_message, solid_message
from pyclog.hopper.mesh_walls import uses_meshes


def _heights(z_low, z_high, d):
    """The heights of the rays, m: z_low to z_high in steps of at most RAY_STEP d (3 to 2000 of them)."""
    n = int(min(max(math.ceil((z_high - z_low) / (RAY_STEP * d)) + 1, 3), 2000))
    return np.linspace(z_low, z_high, n)


def _corners(wall):
    return wall.mesh.vertices[wall.mesh.triangles]


def check_fill(cfg):
    """Refuse a scene whose mesh walls do not hold its fill region (the rule of pyclog.hopper.mesh_fill), with a
    ParameterError naming the field to change; a scene without mesh walls passes at once."""
    if not uses_meshes(cfg):
        return
    plate, body = walls(cfg)
    z_low, z_high, radius = fill_solid(cfg)
    tol = overlap_tolerance(cfg)
    # the solid shrunk by the tolerance at its ends too: a floor exactly at its bottom (fill_gap = 0) is allowed
    lo, hi = z_low + tol, z_high - tol
    for name, wall in (("mesh", body), ("plate", plate)):
        reach, where = lateral_reach(_corners(wall), lo, hi)
        k = int(np.argmin(reach))
        if reach[k] < radius - tol:
            raise deepest_message(cfg, name, k, float(reach[k]), where[k], (z_low, z_high, radius), tol, body.mesh)
    corners = np.concatenate([_corners(body), _corners(plate)])
    heights = _heights(lo, hi, cfg.d)
    met = rays_meet(corners, heights, ray_directions())
    if not met.all():
        raise enclosure_message(cfg, heights, met, (z_low, z_high, radius), body, corners)
    if not body.mesh.boundary_bits().any():  # a closed body: a solid wall
        w = winding_number(_corners(body), np.column_stack([np.zeros(3), np.zeros(3), heights[[0, len(heights) // 2, -1]]]))
        if (w > 0.5).any():
            raise solid_message(cfg, float(w.max()))
