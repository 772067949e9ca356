"""Walls as exact analytic shapes: each is a contact partner of infinite radius and mass.

Every wall but the plane is a thin sheet, a surface of revolution about a vertical axis through
(cx, cy): an annulus (a disk when r_inner = 0), the inside of a cylinder, or a cone frustum. A grain
touches a wall at the point of the sheet closest to its centre. At a free (convex) edge, such as the
rim of an outlet, that point lies on the edge and the contact is a true edge contact. Where two walls
meet (the cone/cylinder junction, the plate under the floor) an edge must not add a second, spurious
contact, so each edge is switched on or off: ``inner_edge``/``outer_edge`` for an annulus,
``lower_edge``/``upper_edge`` for a cylinder or cone. An edge may also be *guarded* by another wall
(the plate): it then counts only while that wall is switched off.

Lengths are in metres, angles in degrees from the horizontal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

# kind codes and edge bits: shared with clkernels/walls.h through pyclog.core.constants (re-exported here)
from pyclog.core.constants import EDGE_HIGH, EDGE_LOW, EDGE_LOW_GUARDED, INTS_PER_WALL, REALS_PER_WALL
from pyclog.core.constants import WALL_KIND_ANNULUS as ANNULUS
from pyclog.core.constants import WALL_KIND_CONE as CONE
from pyclog.core.constants import WALL_KIND_CYLINDER as CYLINDER
from pyclog.core.constants import WALL_KIND_PLANE as PLANE
from pyclog.errors import ParameterError

KIND_NAMES = {PLANE: "plane", ANNULUS: "annulus", CYLINDER: "cylinder", CONE: "cone"}


@dataclass(frozen=True)
class Wall:
    """Common fields: a name, a material index, and whether the wall starts switched on."""

    name: str = field(default="wall", kw_only=True)
    material: int = field(default=0, kw_only=True)
    enabled: bool = field(default=True, kw_only=True)


@dataclass(frozen=True)
class Plane(Wall):
    """An infinite one-sided plane through ``point`` whose unit ``normal`` points into the grains."""

    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    kind = PLANE

    def params(self):
        n = np.asarray(self.normal, float)
        norm = np.linalg.norm(n)
        if not norm > 0:
            raise ParameterError(f"wall '{self.name}'.normal", self.normal, "must be a non-zero vector")
        n = n / norm
        return [*self.point, *n, 0.0, 0.0], 0


@dataclass(frozen=True)
class Annulus(Wall):
    """A horizontal ring at height z between radii r_inner and r_outer (a disk when r_inner = 0)."""

    z: float = 0.0
    r_inner: float = 0.0
    r_outer: float = 1.0
    center: tuple[float, float] = (0.0, 0.0)
    inner_edge: bool = True
    outer_edge: bool = False
    guard: int = -1  # index of the wall that closes the inner hole (the plate): inner edge off while it is on

    kind = ANNULUS

    def params(self):
        if not (0 <= self.r_inner < self.r_outer):
            raise ParameterError(f"wall '{self.name}'.r_inner", self.r_inner,
                                 f"must satisfy 0 <= r_inner < r_outer = {self.r_outer}")
        flags = (EDGE_LOW if self.inner_edge else 0) | (EDGE_HIGH if self.outer_edge else 0)
        if self.guard >= 0:
            flags |= EDGE_LOW_GUARDED
        return [self.center[0], self.center[1], self.z, self.r_inner, self.r_outer, 0.0, 0.0, 0.0], flags


@dataclass(frozen=True)
class Cylinder(Wall):
    """The inside of a vertical cylinder of radius ``radius`` from z_low to z_high."""

    radius: float = 1.0
    z_low: float = 0.0
    z_high: float = 1.0
    center: tuple[float, float] = (0.0, 0.0)
    lower_edge: bool = False
    upper_edge: bool = False

    kind = CYLINDER

    def params(self):
        if not (self.radius > 0 and self.z_high > self.z_low):
            raise ParameterError(f"wall '{self.name}'", (self.radius, self.z_low, self.z_high),
                                 "needs radius > 0 and z_high > z_low")
        flags = (EDGE_LOW if self.lower_edge else 0) | (EDGE_HIGH if self.upper_edge else 0)
        return [self.center[0], self.center[1], self.radius, self.z_low, self.z_high, 0.0, 0.0, 0.0], flags


@dataclass(frozen=True)
class Cone(Wall):
    """The inside of a cone frustum: radius r_low at z_low widening to r_high at z_high.

    Its wall makes the angle atan((z_high - z_low) / (r_high - r_low)) with the horizontal.
    """

    r_low: float = 0.5
    z_low: float = 0.0
    r_high: float = 1.0
    z_high: float = 1.0
    center: tuple[float, float] = (0.0, 0.0)
    lower_edge: bool = True
    upper_edge: bool = False
    guard: int = -1

    kind = CONE

    @property
    def angle_deg(self) -> float:
        return math.degrees(math.atan2(self.z_high - self.z_low, self.r_high - self.r_low))

    def params(self):
        if not (0 <= self.r_low < self.r_high and self.z_high > self.z_low):
            raise ParameterError(f"wall '{self.name}'", (self.r_low, self.z_low, self.r_high, self.z_high),
                                 "a cone frustum needs 0 <= r_low < r_high and z_low < z_high")
        if self.angle_deg > 85.0 + 1e-9:
            raise ParameterError(f"wall '{self.name}'.angle", self.angle_deg,
                                 "cone angle from the horizontal must be <= 85 deg (use a Cylinder above)")
        flags = (EDGE_LOW if self.lower_edge else 0) | (EDGE_HIGH if self.upper_edge else 0)
        if self.guard >= 0:
            flags |= EDGE_LOW_GUARDED
        return [self.center[0], self.center[1], self.r_low, self.z_low, self.r_high, self.z_high, 0.0, 0.0], flags


def pack_walls(walls: list[Wall], n_materials: int):
    """Wall tables for the device: reals (n_walls, 8) and ints (n_walls, 4) = kind, flags, material, guard."""
    reals = np.zeros((max(len(walls), 1), REALS_PER_WALL))
    ints = np.zeros((max(len(walls), 1), INTS_PER_WALL), np.int32)
    for k, wall in enumerate(walls):
        values, flags = wall.params()
        if not all(math.isfinite(v) for v in values):
            raise ParameterError(f"wall '{wall.name}'", values, "all wall coordinates must be finite")
        if not (0 <= wall.material < n_materials):
            raise ParameterError(f"wall '{wall.name}'.material", wall.material,
                                 f"must index the scene's materials, 0..{n_materials - 1}")
        guard = getattr(wall, "guard", -1)
        if guard >= len(walls) or guard == k:
            raise ParameterError(f"wall '{wall.name}'.guard", guard, f"must be -1 or another wall's index < {len(walls)}")
        reals[k] = values
        ints[k] = (wall.kind, flags, wall.material, guard)
    return reals, ints
