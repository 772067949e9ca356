"""The analytic walls as triangle meshes: the same surfaces cut into facets, for mesh walls that stand in
for them (the convergence checks of docs/mesh-walls.md, the tessellated hopper of the benchmark).

A surface of revolution (annulus, cylinder, cone) becomes `segments` facets around and `rows` along its
generator, its vertices on the analytic surface (so the facets lie inside a curved wall by up to
r (1 - cos(pi / segments))); a plane becomes a square of half-size `extent` about its point.
"""

from __future__ import annotations

import math

import numpy as np

from pyclog.core import mesh as meshmod
from pyclog.core.walls import Annulus, Cone, Cylinder, MeshWall, Plane
from pyclog.errors import ParameterError


def _revolution(center, rings, segments):
    """Triangles between consecutive rings [(r, z)] around the axis through center (cx, cy)."""
    phi = 2.0 * math.pi * np.arange(segments) / segments
    pts, tris = [], []
    for k, (r, z) in enumerate(rings):
        pts.append(np.column_stack([center[0] + r * np.cos(phi), center[1] + r * np.sin(phi), np.full(segments, z)]))
        if k:
            a, b = (k - 1) * segments, k * segments
            for s in range(segments):
                t = (s + 1) % segments
                tris += [(a + s, a + t, b + s), (a + t, b + t, b + s)]
    return np.concatenate(pts), np.array(tris, np.int64)


def tessellate(wall, segments: int = 48, rows: int = 1, extent: float = 1.0) -> MeshWall:
    """The MeshWall of the same name, material and state as the analytic wall, cut into facets."""
    if not (isinstance(segments, int) and segments >= 3 and isinstance(rows, int) and rows >= 1):
        raise ParameterError("tessellate", (segments, rows), "needs segments >= 3 and rows >= 1 (integers)")
    if isinstance(wall, Plane):
        p, t = wall.surface(extent, segments)
    elif isinstance(wall, Annulus):
        r = np.linspace(wall.r_inner, wall.r_outer, rows + 1)
        if wall.r_inner > 0:
            p, t = _revolution(wall.center, [(x, wall.z) for x in r], segments)
        else:  # a disk: a fan about its centre, then the rings
            p, t = _revolution(wall.center, [(x, wall.z) for x in r[1:]], segments)
            p = np.concatenate([p, [[wall.center[0], wall.center[1], wall.z]]])
            fan = [(len(p) - 1, (s + 1) % segments, s) for s in range(segments)]  # wound as the rings
            t = np.concatenate([np.array(fan, np.int64).reshape(-1, 3), t.reshape(-1, 3)])
    elif isinstance(wall, Cylinder):
        z = np.linspace(wall.z_low, wall.z_high, rows + 1)
        p, t = _revolution(wall.center, [(wall.radius, x) for x in z], segments)
    elif isinstance(wall, Cone):
        s = np.linspace(0.0, 1.0, rows + 1)
        p, t = _revolution(wall.center, [(wall.r_low + u * (wall.r_high - wall.r_low), wall.z_low + u * (wall.z_high - wall.z_low))
                                         for u in s], segments)
    else:
        raise ParameterError(f"wall '{wall.name}'", type(wall).__name__, "only planes, annuli, cylinders and cones tessellate")
    m = meshmod.from_arrays(p, t, name=wall.name, is_open=True)
    return MeshWall(mesh=m, name=wall.name, material=wall.material, enabled=wall.enabled)
