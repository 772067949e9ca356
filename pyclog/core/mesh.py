"""Triangle meshes for walls: welded vertices and triangles, checked before any work.

A mesh comes from an STL file (pyclog.core.stl) or from arrays. Its vertices are welded (corners closer
than WELD of the mesh's size become one vertex), so that triangles that meet share vertex indices: the
contact rule of mesh walls (pyclog.core.mesh_contact) recognises a shared edge or vertex by them.

Refused, with the mesh named: no triangles, non-finite coordinates, a degenerate triangle (zero area, or
a sliver whose height is below SLIVER of its longest side), an edge shared by more than two triangles,
two triangles wound oppositely across an edge (normals inverted on one side), a closed mesh whose
normals point inwards (negative enclosed volume), STL facet normals that contradict the winding, and an
open mesh (edges with one triangle only) unless it is declared open (a sheet with a rim, such as a
hopper wall with its outlet). Lengths in metres once scaled by the file's units (UNITS).
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from pyclog.errors import ParameterError

UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3, "um": 1e-6, "in": 0.0254}  # metres per unit of a mesh file
WELD = 1e-9  # vertices within this fraction of the mesh's bounding-box diagonal are one vertex
SLIVER = 1e-6  # a triangle whose height is below this fraction of its longest side is degenerate


@dataclass(frozen=True, eq=False)
class TriangleMesh:
    """vertices (V, 3) m and triangles (T, 3) vertex indices, checked (see the module docstring)."""

    vertices: np.ndarray
    triangles: np.ndarray

    @property
    def digest(self) -> str:
        h = hashlib.sha256(np.ascontiguousarray(self.vertices, np.float64).tobytes())
        h.update(np.ascontiguousarray(self.triangles, np.int64).tobytes())
        return h.hexdigest()[:16]

    def bounds(self):
        return self.vertices.min(axis=0), self.vertices.max(axis=0)

    def boundary_bits(self) -> np.ndarray:
        """(T,) per triangle, which of its features lie on the mesh's rim (edges of one triangle only):
        edges (0, 1), (1, 2), (0, 2) as bits 1, 2, 4; corners 0, 1, 2 on a rim edge as bits 8, 16, 32
        (clkernels/mesh.h switches them off while a guard wall is on)."""
        t = self.triangles
        pairs = ((0, 1), (1, 2), (0, 2))
        edges = np.concatenate([np.sort(t[:, list(p)], axis=1) for p in pairs])
        _, inv, count = np.unique(edges, axis=0, return_inverse=True, return_counts=True)
        rim = (count[inv.reshape(-1)] == 1).reshape(3, -1).T  # (T, 3) per edge
        rim_vertex = np.zeros(len(self.vertices), bool)
        for e, (j0, j1) in enumerate(pairs):
            rim_vertex[t[rim[:, e], j0]] = True
            rim_vertex[t[rim[:, e], j1]] = True
        bits = (rim * np.array([1, 2, 4])).sum(axis=1) + (rim_vertex[t] * np.array([8, 16, 32])).sum(axis=1)
        return bits.astype(np.int32)

    def normals(self) -> np.ndarray:
        """(T, 3) unit normals by the winding (right hand: a, b, c counter-clockwise seen from the normal side)."""
        v = self.vertices[self.triangles]
        n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
        return n / np.linalg.norm(n, axis=1, keepdims=True)


def from_arrays(vertices, triangles, name: str = "mesh", is_open: bool = False) -> TriangleMesh:
    """A checked mesh of vertices (V, 3) m and triangles (T, 3) indices into them."""
    v = np.asarray(vertices, float)
    t = np.asarray(triangles)
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 3:
        raise ParameterError(f"wall '{name}'.vertices", f"shape {v.shape}", "must have shape (V, 3), V >= 3")
    if t.ndim != 2 or t.shape[1] != 3 or len(t) < 1 or not np.issubdtype(t.dtype, np.integer):
        raise ParameterError(f"wall '{name}'.triangles", f"shape {t.shape}, {t.dtype}",
                             "must be integers of shape (T, 3), T >= 1")
    if not np.isfinite(v).all():
        raise ParameterError(f"wall '{name}'.vertices", "non-finite values", "must be finite (m)")
    if t.min() < 0 or t.max() >= len(v):
        raise ParameterError(f"wall '{name}'.triangles", f"indices {t.min()}..{t.max()}", f"must index the {len(v)} vertices")
    return _weld_and_check(v[t], name, is_open, None)


def from_soup(corners, name: str = "mesh", is_open: bool = False, stored_normals=None) -> TriangleMesh:
    """A checked mesh of facets (T, 3, 3) m (an STL's triangles), their corners welded into vertices;
    stored_normals (T, 3): the file's facet normals, checked against the winding (zero ones are ignored)."""
    c = np.asarray(corners, float)
    if c.ndim != 3 or c.shape[1:] != (3, 3) or len(c) < 1:
        raise ParameterError(f"wall '{name}'", f"facets of shape {c.shape}", "must have shape (T, 3, 3), T >= 1")
    if not np.isfinite(c).all():
        raise ParameterError(f"wall '{name}'", "non-finite coordinates", "must be finite")
    return _weld_and_check(c, name, is_open, stored_normals)


def _weld_and_check(corners, name, is_open, stored_normals) -> TriangleMesh:
    flat = corners.reshape(-1, 3)
    lo, hi = flat.min(axis=0), flat.max(axis=0)
    size = float(np.linalg.norm(hi - lo))
    if not size > 0:
        raise ParameterError(f"wall '{name}'", "all corners at one point", "a mesh needs triangles of non-zero size")
    key = np.round((flat - lo) / (WELD * size)).astype(np.int64)
    _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
    order = np.argsort(first)  # vertices numbered in the order they first appear
    rank = np.empty_like(order)
    rank[order] = np.arange(len(order))
    vertices = flat[first[order]]
    triangles = rank[inverse.reshape(-1)].reshape(-1, 3).astype(np.int64)
    mesh = TriangleMesh(vertices, triangles)
    check(mesh, name, is_open, stored_normals)
    return mesh


def check(mesh: TriangleMesh, name: str = "mesh", is_open: bool = False, stored_normals=None):
    """Refuse a bad mesh (see the module docstring) with a ParameterError naming the wall and the fault."""
    v, t = mesh.vertices, mesh.triangles
    field = f"wall '{name}'"
    p = v[t]
    e = np.stack([p[:, 1] - p[:, 0], p[:, 2] - p[:, 1], p[:, 0] - p[:, 2]], axis=1)
    longest = np.linalg.norm(e, axis=2).max(axis=1)
    twice_area = np.linalg.norm(np.cross(e[:, 0], -e[:, 2]), axis=1)
    height = np.divide(twice_area, longest, out=np.zeros_like(longest), where=longest > 0)
    bad = np.flatnonzero((t[:, 0] == t[:, 1]) | (t[:, 1] == t[:, 2]) | (t[:, 0] == t[:, 2]) | (height <= SLIVER * longest))
    if bad.size:
        raise ParameterError(field, f"{bad.size} degenerate triangle(s), the first is triangle {bad[0]}",
                             f"every triangle needs a height above {SLIVER:g} of its longest side (no zero-area facets)")
    directed = np.concatenate([t[:, [0, 1]], t[:, [1, 2]], t[:, [2, 0]]])
    owner = np.tile(np.arange(len(t)), 3)
    undirected = np.sort(directed, axis=1)
    _, inv_u, count_u = np.unique(undirected, axis=0, return_inverse=True, return_counts=True)
    inv_u = inv_u.reshape(-1)
    if (count_u > 2).any():
        k = int(np.flatnonzero(count_u[inv_u] > 2)[0])
        raise ParameterError(field, f"edge between vertices {tuple(int(x) for x in undirected[k])} is shared by "
                             f"{int(count_u[inv_u[k]])} triangles", "each edge may belong to one or two triangles (a manifold surface)")
    _, inv_d, count_d = np.unique(directed, axis=0, return_inverse=True, return_counts=True)
    inv_d = inv_d.reshape(-1)
    if (count_d > 1).any():
        k = np.flatnonzero(count_d[inv_d] > 1)
        a, b = (int(owner[j]) for j in k[:2])
        raise ParameterError(field, f"triangles {a} and {b} are wound oppositely across their shared edge",
                             "normals must be consistent: neighbouring triangles need the same winding (some are inverted)")
    boundary = int((count_u == 1).sum())
    if boundary and not is_open:
        raise ParameterError(field, f"an open mesh ({boundary} edges belong to one triangle only)",
                             "must be closed, or be declared open (open = true) if it is a sheet with a rim")
    if not boundary:
        volume = float(np.einsum("ij,ij->i", p[:, 0], np.cross(p[:, 1], p[:, 2])).sum()) / 6.0
        if volume < 0:
            raise ParameterError(field, f"a closed mesh of enclosed volume {volume:.3g} m^3 < 0",
                                 "its normals point inwards (inverted): reverse the winding of every triangle")
    if stored_normals is not None:
        sn = np.asarray(stored_normals, float)
        given = np.linalg.norm(sn, axis=1) > 0
        against = given & (np.einsum("ij,ij->i", sn, mesh.normals()) < 0)
        if against.any():
            raise ParameterError(field, f"{int(against.sum())} facet normal(s) contradict the winding, the first "
                                 f"at facet {int(np.flatnonzero(against)[0])}",
                                 "the stored normals must point to the side the corners wind counter-clockwise about")


def check_scale(mesh: TriangleMesh, name: str, diameter: float, low: float = 2.0, high: float = 1e5):
    """Refuse a mesh whose size is not between low and high grain diameters: a file read in the wrong
    units (mm taken as m is 1000 times too large)."""
    lo, hi = mesh.bounds()
    size = float((hi - lo).max())
    ratio = size / diameter
    if not low <= ratio <= high:
        raise ParameterError(f"wall '{name}'.units", f"a mesh {size:.4g} m across ({ratio:.3g} grain diameters)",
                             f"must span {low:g} to {high:g} grain diameters: check the file's units ({', '.join(UNITS)})")
