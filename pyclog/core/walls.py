"""Walls as exact analytic shapes: each is a contact partner of infinite radius and mass.

Every wall but the plane is a thin sheet, a surface of revolution about a vertical axis through
(cx, cy): an annulus (a disk when r_inner = 0), the inside of a cylinder, or a cone frustum. A grain
touches a wall at the point of the sheet closest to its centre. At a free (convex) edge, such as the
rim of an outlet, that point lies on the edge and the contact is a true edge contact. Where two walls
meet (the cone/cylinder junction, the plate under the floor) an edge must not add a second, spurious
contact, so each edge is switched on or off: ``inner_edge``/``outer_edge`` for an annulus,
``lower_edge``/``upper_edge`` for a cylinder or cone. An edge may also be *guarded* by another wall
(the plate): it then counts only while that wall is switched off.

A wall shape is one class here, and it carries everything about itself: its name (``kind``, the scene
and the build switch ``PYCLOG_WALL_<KIND>``), its id on the device (``kind_id``), its parameters for
the device (``params``), its contact geometry in the NumPy reference (``reference_contact``, the twin of
the kernel function ``<kind>_contact`` in clkernels/walls.h), its bounds for the cell grid (``extent``)
and its drawing (``surface``). Adding a shape means one class here and one kernel function there: the
class registers itself (``SHAPES``), and the program's dispatch over the shapes is generated from the
registry (``kernel_dispatch``).

Lengths are in metres, angles in degrees from the horizontal.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from pyclog.core.constants import EDGE_HIGH, EDGE_LOW, EDGE_LOW_GUARDED, INTS_PER_WALL, REALS_PER_WALL
from pyclog.errors import ParameterError

SHAPES: dict[str, type[Wall]] = {}  # kind -> class, every registered wall shape (in kind_id order)


@dataclass(frozen=True)
class Wall:
    """Common fields: a name, a material index, and whether the wall starts switched on.

    A shape subclass sets the class attributes ``kind`` (its name) and ``kind_id`` (its device id) and
    so registers itself; it implements params, reference_contact, extent and surface."""

    name: str = field(default="wall", kw_only=True)
    material: int = field(default=0, kw_only=True)
    enabled: bool = field(default=True, kw_only=True)

    kind: ClassVar[str]
    kind_id: ClassVar[int]
    guard: ClassVar[int] = -1  # shapes with a guarded edge make it a field
    dispatched: ClassVar[bool] = True  # one contact a wall through WALL_SHAPE_CONTACT (all but meshes)

    def __init_subclass__(cls, **kwargs):
        super().__init_subclass__(**kwargs)
        if "kind" in cls.__dict__:
            taken = {c.kind_id: k for k, c in SHAPES.items()}
            if cls.kind in SHAPES or cls.kind_id in taken:
                raise TypeError(f"wall shape {cls.__name__}: kind {cls.kind!r} or id {cls.kind_id} is taken")
            SHAPES[cls.kind] = cls

    def params(self) -> tuple[list[float], int]:
        """(the REALS_PER_WALL reals the kernel reads, m; the edge bits), checking the shape's fields."""
        raise NotImplementedError

    @staticmethod
    def reference_contact(p, low_on: bool, high_on: bool, x, radius: float):
        """(n, delta) of a grain (centre x, m; radius m) with the wall of packed parameters p, or None when
        they do not touch: the twin of ``<kind>_contact`` in clkernels/walls.h."""
        raise NotImplementedError

    def extent(self):
        """(lower, upper) corners of the box around the wall, m, or None for an unbounded one."""
        return None

    def surface(self, extent: float, segments: int):
        """The wall drawn as triangles: (points (P, 3) m, triangles (T, 3) point indices); unbounded
        walls are cut at half-size extent (m) about their centre, curved ones use segments."""
        raise NotImplementedError


def _edge_bits(low: bool, high: bool, guard: int = -1) -> int:
    return (EDGE_LOW if low else 0) | (EDGE_HIGH if high else 0) | (EDGE_LOW_GUARDED if guard >= 0 else 0)


def _clamp(t: float, lo: float, hi: float, low_on: bool, high_on: bool):
    """t clamped to [lo, hi], or None past an edge that is off (clamp_with_edges in walls.h)."""
    if t < lo:
        return lo if low_on else None
    if t > hi:
        return hi if high_on else None
    return t


def _radial(x, cx: float, cy: float):
    """(unit horizontal direction from the axis (cx, cy) to x, distance rho): radial_direction in walls.h."""
    dx, dy = x[0] - cx, x[1] - cy
    rho = math.hypot(dx, dy)
    e = np.array([dx / rho, dy / rho, 0.0]) if rho > 0 else np.array([1.0, 0.0, 0.0])
    return e, rho


def _sheet_contact(c, x, radius: float):
    """(n, delta) of a grain whose centre x has the closest point c on a sheet, or None (sheet_contact)."""
    if c is None:
        return None
    d = x - c
    length = float(np.linalg.norm(d))
    if length >= radius or length <= 0:
        return None
    return d / length, radius - length


def _band(center, r_a: float, z_a: float, r_b: float, z_b: float, segments: int):
    """The surface of revolution between the rings (r_a, z_a) and (r_b, z_b) as triangles."""
    phi = np.linspace(0.0, 2 * math.pi, segments + 1)[:-1]
    ring = np.column_stack([np.cos(phi), np.sin(phi)])
    a = np.column_stack([center[0] + r_a * ring[:, 0], center[1] + r_a * ring[:, 1], np.full(segments, z_a)])
    b = np.column_stack([center[0] + r_b * ring[:, 0], center[1] + r_b * ring[:, 1], np.full(segments, z_b)])
    tris = []
    for s in range(segments):
        t = (s + 1) % segments
        tris.extend([(s, t, segments + s), (t, segments + t, segments + s)])
    return np.concatenate([a, b]), np.array(tris, np.int64)


@dataclass(frozen=True)
class Plane(Wall):
    """An infinite one-sided plane through ``point`` whose unit ``normal`` points into the grains."""

    point: tuple[float, float, float] = (0.0, 0.0, 0.0)
    normal: tuple[float, float, float] = (0.0, 0.0, 1.0)

    kind = "plane"
    kind_id = 0

    def params(self):
        n = np.asarray(self.normal, float)
        norm = np.linalg.norm(n)
        if not norm > 0:
            raise ParameterError(f"wall '{self.name}'.normal", self.normal, "must be a non-zero vector")
        n = n / norm
        return [*self.point, *n, 0.0, 0.0], 0

    @staticmethod
    def reference_contact(p, low_on, high_on, x, radius):
        """p: point (3), unit normal (3); delta = R - (x - point) . n, one-sided."""
        normal = p[3:6]
        d = float((x - p[0:3]) @ normal)
        return (normal.copy(), radius - d) if radius - d > 0 else None

    def surface(self, extent, segments):
        n = np.asarray(self.normal, float) / np.linalg.norm(self.normal)
        e1 = np.cross(n, [1.0, 0, 0] if abs(n[0]) < 0.9 else [0, 1.0, 0])
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        p0 = np.asarray(self.point, float)
        pts = np.array([p0 + extent * (sx * e1 + sy * e2) for sx, sy in ((-1, -1), (1, -1), (1, 1), (-1, 1))])
        return pts, np.array([(0, 1, 2), (0, 2, 3)], np.int64)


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

    kind = "annulus"
    kind_id = 1
    UNBOUNDED = 1e3  # m: an annulus wider than this is a floor, left out of the cell grid's bounds

    def params(self):
        if not (0 <= self.r_inner < self.r_outer):
            raise ParameterError(f"wall '{self.name}'.r_inner", self.r_inner,
                                 f"must satisfy 0 <= r_inner < r_outer = {self.r_outer}")
        flags = _edge_bits(self.inner_edge, self.outer_edge, self.guard)
        return [self.center[0], self.center[1], self.z, self.r_inner, self.r_outer, 0.0, 0.0, 0.0], flags

    @staticmethod
    def reference_contact(p, low_on, high_on, x, radius):
        """p: cx, cy, z, r_inner, r_outer; the closest point at the clamped radius in the plane z."""
        e, rho = _radial(x, p[0], p[1])
        r = _clamp(rho, p[3], p[4], low_on, high_on)
        c = None if r is None else np.array([p[0] + r * e[0], p[1] + r * e[1], p[2]])
        return _sheet_contact(c, x, radius)

    def extent(self):
        if self.r_outer >= self.UNBOUNDED:
            return None
        c = np.array([self.center[0], self.center[1], self.z])
        r = np.array([self.r_outer, self.r_outer, 0.0])
        return c - r, c + r

    def surface(self, extent, segments):
        return _band(self.center, self.r_inner, self.z, min(self.r_outer, extent), self.z, segments)


@dataclass(frozen=True)
class Cylinder(Wall):
    """The inside of a vertical cylinder of radius ``radius`` from z_low to z_high."""

    radius: float = 1.0
    z_low: float = 0.0
    z_high: float = 1.0
    center: tuple[float, float] = (0.0, 0.0)
    lower_edge: bool = False
    upper_edge: bool = False

    kind = "cylinder"
    kind_id = 2

    def params(self):
        if not (self.radius > 0 and self.z_high > self.z_low):
            raise ParameterError(f"wall '{self.name}'", (self.radius, self.z_low, self.z_high),
                                 "needs radius > 0 and z_high > z_low")
        flags = _edge_bits(self.lower_edge, self.upper_edge)
        return [self.center[0], self.center[1], self.radius, self.z_low, self.z_high, 0.0, 0.0, 0.0], flags

    @staticmethod
    def reference_contact(p, low_on, high_on, x, radius):
        """p: cx, cy, radius, z_low, z_high; the closest point at the clamped height on the mantle."""
        e, _rho = _radial(x, p[0], p[1])
        z = _clamp(x[2], p[3], p[4], low_on, high_on)
        c = None if z is None else np.array([p[0] + p[2] * e[0], p[1] + p[2] * e[1], z])
        return _sheet_contact(c, x, radius)

    def extent(self):
        return (np.array([self.center[0] - self.radius, self.center[1] - self.radius, self.z_low]),
                np.array([self.center[0] + self.radius, self.center[1] + self.radius, self.z_high]))

    def surface(self, extent, segments):
        return _band(self.center, self.radius, self.z_low, self.radius, self.z_high, segments)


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

    kind = "cone"
    kind_id = 3
    MAX_ANGLE = 85.0  # deg from the horizontal: steeper, the frustum is a cylinder in all but name

    @property
    def angle_deg(self) -> float:
        return math.degrees(math.atan2(self.z_high - self.z_low, self.r_high - self.r_low))

    def params(self):
        if not (0 <= self.r_low < self.r_high and self.z_high > self.z_low):
            raise ParameterError(f"wall '{self.name}'", (self.r_low, self.z_low, self.r_high, self.z_high),
                                 "a cone frustum needs 0 <= r_low < r_high and z_low < z_high")
        if self.angle_deg > self.MAX_ANGLE + 1e-9:
            raise ParameterError(f"wall '{self.name}'.angle", self.angle_deg,
                                 f"cone angle from the horizontal must be <= {self.MAX_ANGLE:g} deg (use a Cylinder above)")
        flags = _edge_bits(self.lower_edge, self.upper_edge, self.guard)
        return [self.center[0], self.center[1], self.r_low, self.z_low, self.r_high, self.z_high, 0.0, 0.0], flags

    @staticmethod
    def reference_contact(p, low_on, high_on, x, radius):
        """p: cx, cy, r_low, z_low, r_high, z_high; the closest point on the generator segment from
        (r_low, z_low) to (r_high, z_high) in the grain's meridian plane."""
        e, rho = _radial(x, p[0], p[1])
        ar, az = p[4] - p[2], p[5] - p[3]
        t = _clamp(((rho - p[2]) * ar + (x[2] - p[3]) * az) / (ar * ar + az * az), 0.0, 1.0, low_on, high_on)
        if t is None:
            return None
        r = p[2] + t * ar
        return _sheet_contact(np.array([p[0] + r * e[0], p[1] + r * e[1], p[3] + t * az]), x, radius)

    def extent(self):
        return (np.array([self.center[0] - self.r_high, self.center[1] - self.r_high, self.z_low]),
                np.array([self.center[0] + self.r_high, self.center[1] + self.r_high, self.z_high]))

    def surface(self, extent, segments):
        return _band(self.center, self.r_low, self.z_low, self.r_high, self.z_high, segments)


@dataclass(frozen=True)
class MeshWall(Wall):
    """A wall of triangles (pyclog.core.mesh.TriangleMesh), two-sided like the sheets above; its contacts
    follow the one-contact-per-feature rule of pyclog.core.mesh_contact. It may translate: from the step
    at which the engine starts its motion (Simulation.start_wall_motion; the hopper protocol does at
    opening), at ``velocity`` (m/s) over ``travel`` (m), then it stays.

    >>> MeshWall(mesh=mesh_from_stl("silo.stl", units="mm", is_open=True), name="silo")
    """

    mesh: object = None  # a TriangleMesh
    velocity: tuple[float, float, float] = (0.0, 0.0, 0.0)
    travel: float = 0.0
    guard: int = -1  # a wall (the plate): while it is on and not moving, the mesh's rim makes no contact
    digest: str = field(default="", init=False)

    kind = "mesh"
    kind_id = 4
    dispatched = False  # its contacts are not one per wall: forces.cl calls mesh.h itself

    def __post_init__(self):
        from pyclog.core.mesh import TriangleMesh

        if not isinstance(self.mesh, TriangleMesh):
            raise ParameterError(f"wall '{self.name}'.mesh", type(self.mesh).__name__,
                                 "must be a TriangleMesh (pyclog.core.mesh.from_arrays, from_soup or mesh_from_stl)")
        object.__setattr__(self, "digest", self.mesh.digest)

    @property
    def speed(self) -> float:
        return float(np.linalg.norm(self.velocity))

    def params(self):
        v = [float(c) for c in self.velocity]
        if len(v) != 3 or not all(math.isfinite(c) for c in v) or not (math.isfinite(self.travel) and self.travel >= 0):
            raise ParameterError(f"wall '{self.name}'", (self.velocity, self.travel),
                                 "needs a finite velocity (3, m/s) and a travel >= 0 (m)")
        if self.travel > 0 and not self.speed > 0:
            raise ParameterError(f"wall '{self.name}'.velocity", self.velocity, "must be non-zero for a travel > 0")
        duration = self.travel / self.speed if self.travel > 0 else 0.0
        return [*v, duration, 0.0, 0.0, 0.0, 0.0], 0

    def path(self) -> np.ndarray:
        """The whole displacement of the motion, m (zero for a wall that stays)."""
        s = self.speed
        return np.asarray(self.velocity, float) * (self.travel / s) if self.travel > 0 and s > 0 else np.zeros(3)

    def shift_at(self, elapsed_s: float) -> np.ndarray:
        """The displacement (m) elapsed_s seconds after the motion started (negative: not started)."""
        s = self.speed
        if elapsed_s <= 0 or s == 0 or self.travel == 0:
            return np.zeros(3)
        return np.asarray(self.velocity, float) * min(elapsed_s, self.travel / s)

    @staticmethod
    def reference_contact(p, low_on, high_on, x, radius):
        raise TypeError("mesh walls have several contacts a grain: see pyclog.core.mesh_contact.mesh_contacts")

    def extent(self):
        lo, hi = self.mesh.bounds()
        d = self.path()
        return np.minimum(lo, lo + d), np.maximum(hi, hi + d)

    def surface(self, extent, segments, shift=(0.0, 0.0, 0.0)):
        return self.mesh.vertices + np.asarray(shift, float), self.mesh.triangles.astype(np.int64)


def mesh_from_stl(path, units: str = "m", name: str = "mesh", is_open: bool = False):
    """The checked TriangleMesh of an STL file (binary or ASCII) whose lengths are in units (mesh.UNITS)."""
    from pyclog.core import mesh, stl

    if units not in mesh.UNITS:
        raise ParameterError(f"wall '{name}'.units", units, f"must be one of {', '.join(mesh.UNITS)}")
    corners, normals = stl.read_stl(path)
    return mesh.from_soup(corners * mesh.UNITS[units], name=name, is_open=is_open, stored_normals=normals)


SHAPE_OF_ID = {cls.kind_id: cls for cls in SHAPES.values()}


def shape_of(kind_id: int) -> type[Wall]:
    """The wall class of a device kind id; an unknown id is an error, never another shape."""
    try:
        return SHAPE_OF_ID[int(kind_id)]
    except KeyError:
        raise ParameterError("wall kind", kind_id, f"must be one of the registered shapes {sorted(SHAPE_OF_ID)}") from None


def reference_wall_contact(reals, ints, wall_on, x, radius):
    """(n, delta) of a grain with one packed wall (reals, ints = kind_id, edge bits, material, guard), or
    None when they do not touch: the edges switched by their bits and guard, then the shape's geometry
    (wall_contact in clkernels/walls.h)."""
    kind_id, edges, _material, guard = (int(v) for v in ints)
    low_on = bool(edges & EDGE_LOW) and not (edges & EDGE_LOW_GUARDED and guard >= 0 and wall_on[guard])
    return shape_of(kind_id).reference_contact(reals, low_on, bool(edges & EDGE_HIGH), x, radius)


def kernel_defines() -> dict[str, str]:
    """WALL_KIND_<KIND> id for every registered shape (the program prelude)."""
    return {f"WALL_KIND_{kind.upper()}": str(cls.kind_id) for kind, cls in SHAPES.items()}


def kernel_dispatch(kinds) -> str:
    """The prelude macro that calls the contact function of each compiled shape (kinds: their names):
    ``WALL_SHAPE_CONTACT(kind_id, p, low_on, high_on, x, radius, n, delta)`` is 1 when they touch."""
    calls = "".join(f"(kind) == WALL_KIND_{k.upper()} ? {k}_contact(p, low_on, high_on, x, radius, n, delta) : "
                    for k, cls in SHAPES.items() if k in kinds and cls.dispatched)
    return f"#define WALL_SHAPE_CONTACT(kind, p, low_on, high_on, x, radius, n, delta) ({calls}0)\n"


def pack_walls(walls: list[Wall], n_materials: int):
    """Wall tables for the device: reals (n_walls, 8) and ints (n_walls, 4) = kind id, edge bits, material, guard."""
    reals = np.zeros((max(len(walls), 1), REALS_PER_WALL))
    ints = np.zeros((max(len(walls), 1), INTS_PER_WALL), np.int32)
    for k, wall in enumerate(walls):
        if getattr(type(wall), "kind", None) not in SHAPES:
            raise ParameterError(f"wall '{getattr(wall, 'name', k)}'", type(wall).__name__,
                                 f"is not a wall shape; the shapes are {', '.join(SHAPES)}")
        values, flags = wall.params()
        if not all(math.isfinite(v) for v in values):
            raise ParameterError(f"wall '{wall.name}'", values, "all wall coordinates must be finite")
        if not (0 <= wall.material < n_materials):
            raise ParameterError(f"wall '{wall.name}'.material", wall.material,
                                 f"must index the scene's materials, 0..{n_materials - 1}")
        if wall.guard >= len(walls) or wall.guard == k:
            raise ParameterError(f"wall '{wall.name}'.guard", wall.guard, f"must be -1 or another wall's index < {len(walls)}")
        reals[k] = values
        ints[k] = (wall.kind_id, flags, wall.material, wall.guard)
    return reals, ints
