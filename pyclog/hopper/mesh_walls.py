"""A hopper whose walls are triangle meshes: from STL files named in the scene's [walls] section, or the
paper's walls tessellated (walls.segments > 0). Walls, in this order: 0 the plate (removed at opening,
or slid away: walls.plate_opening), 1 the body (every other wall, one mesh). The body's rim (its edges
of one triangle: the outlet's rim, an open top) is guarded by the plate: it makes no contact while
the plate is there and has not started to move, as the outlet rim of the analytic hopper.

The files' coordinates are moved so that the outlet centre (walls.outlet_x, _y, _z, in the scene's
lengths) is the origin, the hopper's frame: the outlet region of the clog tests
(pyclog.hopper.outlet_region) is then a hole of diameter hopper.outlet there. Every mesh is read and
checked when the scene is loaded (pyclog.core.mesh: not found, open without walls.open = true, inverted
normals, degenerate triangles, a size that is not 2 to 1e5 grain diameters: wrong units).
"""

from __future__ import annotations

import hashlib
import math
from pathlib import Path

import numpy as np

from pyclog.core import mesh as meshmod
from pyclog.core.tessellate import tessellate
from pyclog.core.walls import Annulus, MeshWall, mesh_from_stl
from pyclog.errors import ParameterError

DIRECTIONS = {"+x": (1.0, 0.0, 0.0), "-x": (-1.0, 0.0, 0.0), "+y": (0.0, 1.0, 0.0), "-y": (0.0, -1.0, 0.0)}


def uses_meshes(cfg) -> bool:
    w = cfg["walls"]
    return w["segments"] > 0 or w["mesh"] != "none"


def _path(cfg, name: str) -> Path:
    p = Path(name)
    if not p.is_absolute() and Path(cfg.source).is_file():
        p = Path(cfg.source).parent / p  # relative to the scene file's folder
    return p


def _from_file(cfg, key: str, is_open: bool):
    w = cfg["walls"]
    try:
        m = mesh_from_stl(_path(cfg, w[key]), units=w["units"], name=key, is_open=is_open)
    except ParameterError as exc:
        raise ParameterError(f"walls.{key}", w[key], str(exc)) from None
    shift = np.array([w["outlet_x"], w["outlet_y"], w["outlet_z"]])
    m = meshmod.TriangleMesh(m.vertices - shift, m.triangles)
    meshmod.check_scale(m, key, cfg.d)
    return m


def _tessellated(analytic, segments: int):
    """(plate, body) of the paper's hopper (its analytic walls) cut into facets: the bottom and the cylinder
    welded into one body."""
    plate, bottom, cylinder = analytic
    plate_m = tessellate(plate, segments).mesh
    parts = [tessellate(bottom, segments).mesh, tessellate(cylinder, segments).mesh]
    corners = np.concatenate([m.vertices[m.triangles] for m in parts])
    body = meshmod.from_soup(corners, name="body", is_open=True)
    return plate_m, body


def yade_facets(cfg, segments: int, top: float):
    """(plate, body) with the facets of validation/yade/hopper.py (YADE's hopper of the validation): regular
    polygons of the circles' areas (circumradius r sqrt(2 pi / (N sin(2 pi / N)))), the floor's sectors cut
    from inner k to outer k + 1, the plate a fan about the centre, the cylinder's sides cut from bottom k
    to top k + 1 (wound to match the floor: contacts are two-sided, so the winding changes nothing else),
    up to top (m)."""
    h = cfg["hopper"]
    scale = math.sqrt(2 * math.pi / (segments * math.sin(2 * math.pi / segments)))
    ri, ro = 0.5 * h["outlet"] * scale, 0.5 * h["diameter"] * scale
    ang = 2 * math.pi * np.arange(segments + 1) / segments
    ring = np.column_stack([np.cos(ang), np.sin(ang), np.zeros(segments + 1)])
    inner, outer = ri * ring, ro * ring
    up = np.array([0.0, 0.0, top])
    floor, cyl, fan = [], [], []
    for k in range(segments):
        floor += [(inner[k], outer[k], outer[k + 1]), (inner[k], outer[k + 1], inner[k + 1])]
        cyl += [(outer[k], outer[k + 1] + up, outer[k + 1]), (outer[k], outer[k] + up, outer[k + 1] + up)]
        fan.append((np.zeros(3), inner[k], inner[k + 1]))
    body = meshmod.from_soup(np.array(floor + cyl), name="body", is_open=True)
    return meshmod.from_soup(np.array(fan), name="plate", is_open=True), body


def mesh_walls(cfg, analytic, top: float):
    """(plate, body) MeshWalls of the scene (see the module docstring); analytic: its analytic walls (plate,
    bottom, cylinder: pyclog.hopper.geometry.walls), top: the hopper's top, m."""
    w, h = cfg["walls"], cfg["hopper"]
    if w["segments"] > 0 and w["layout"] == "yade":
        plate_m, body = yade_facets(cfg, w["segments"], top)
    elif w["segments"] > 0:
        plate_m, body = _tessellated(analytic, w["segments"])
    else:
        body = _from_file(cfg, "mesh", w["open"])
        if w["plate"] == "none":
            plate_m = tessellate(Annulus(z=0.0, r_inner=0.0, r_outer=0.5 * h["outlet"]), 48).mesh
        else:
            plate_m = _from_file(cfg, "plate", True)
    motion = {}
    if w["plate_opening"] == "slide":
        motion = {"velocity": tuple(w["plate_speed"] * c for c in DIRECTIONS[w["plate_direction"]]),
                  "travel": w["plate_travel"]}
    plate = MeshWall(mesh=plate_m, name="plate", **motion)
    return plate, MeshWall(mesh=body, name="body", guard=0)


def check_walls(cfg):
    """The cross-field rules of [walls], and every mesh read and checked now (before any work)."""
    w = cfg["walls"]
    if w["segments"] > 0 and w["mesh"] != "none":
        raise ParameterError("walls.segments", w["segments"], "tessellates the paper's hopper: leave walls.mesh = "
                             "\"none\" with it (or set segments = 0 to use the mesh file)")
    if w["layout"] != "revolution" and w["segments"] == 0:
        raise ParameterError("walls.layout", w["layout"], "is the layout of walls.segments > 0 facets: set segments too")
    if w["plate"] != "none" and w["mesh"] == "none":
        raise ParameterError("walls.plate", w["plate"], "a plate file needs the hopper's own walls too (walls.mesh)")
    if w["plate_opening"] == "slide" and not uses_meshes(cfg):
        raise ParameterError("walls.plate_opening", "slide", "only a mesh plate slides: give walls.mesh or walls.segments > 0")
    if w["layout"] == "yade" and cfg["hopper"]["angle"] != 0:
        raise ParameterError("walls.layout", "yade", "YADE's facet hopper has a flat bottom: needs hopper.angle = 0")
    for key, is_open in (("mesh", w["open"]), ("plate", True)):
        if w[key] != "none":
            _from_file(cfg, key, is_open)
            _pin_file(cfg, key)


def _pin_file(cfg, key: str):
    """Write the file's absolute path and the SHA-256 of its bytes into the scene: its text (and so its run
    ids) then names the file's content, and a worker that loads the text from a store finds the same file."""
    w = cfg["walls"]
    path = _path(cfg, w[key]).resolve()
    digest = hashlib.sha256(path.read_bytes()).hexdigest()
    if w[f"{key}_sha256"] not in ("none", digest):
        raise ParameterError(f"walls.{key}_sha256", w[f"{key}_sha256"], f"does not match {path} (SHA-256 {digest}): "
                             "the file changed since this scene was written; restore it, or leave the key out")
    w[key], w[f"{key}_sha256"] = str(path), digest



