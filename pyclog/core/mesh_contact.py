"""The contact rule of mesh walls, in float64 NumPy: the twin of clkernels/mesh.h.

A grain (centre x, radius R) and a triangle touch when the triangle's closest point q to x lies within
R: n = (x - q) / |x - q|, delta = R - |x - q|, as for the analytic sheets. q lies inside the face, on an
edge or on a vertex (the feature, found with the regions of Ericson, Real-Time Collision Detection 5.1.5).

A closest point within MESH_SNAP grain radii of an edge or a corner is moved onto it (snap), so that
triangles sharing a feature name the same one whatever the rounding.

One contact per feature (the usual rule, as in LIGGGHTS): a face contact always counts; an edge or
vertex contact of triangle T is dropped when another touching triangle T' of the same mesh contains
that edge (both its vertices) or that vertex and T' wins: T' touches at its face, or closer, or
equally close with a smaller index. Since the feature lies in T', T' is never farther than T, so of a
set of triangles meeting at an edge or vertex the grain touches exactly one: a grain on a flat mesh
gets one contact wherever it stands, and its overlap is the plane's. A grain in a concave corner (a
floor and a side) keeps both face contacts; contacts of different walls are never merged.

History: each (grain, mesh wall) keeps up to MESH_CONTACTS contacts with their tangential (and
rolling) springs and normals. A contact of this step takes over the spring of the contact of the last
step whose normal is the nearest to its own, if within MESH_MATCH_COS: a grain sliding or rolling
from one triangle to its neighbour keeps its spring, since its normal turns continuously.

Merging: of the contacts left, those whose normals lie within 20 deg of each other (MESH_MERGE_COS)
become one, the deepest: a grain in a shallow valley between two facets of a tessellated curve touches
it once, as it touches the curve once, rather than with the full overlap on both facets. A concave
corner sharper than 20 deg between normals (a floor and a side) keeps its two contacts.
"""

from __future__ import annotations

import numpy as np

from pyclog.core.constants import MESH_CONTACTS, MESH_EDGE, MESH_FACE, MESH_GATHER, MESH_MATCH_COS, MESH_MERGE_COS, MESH_VERTEX

FACE, EDGE, VERTEX = MESH_FACE, MESH_EDGE, MESH_VERTEX
MESH_SNAP = 1e-9  # grain radii: the snapping distance onto edges and vertices (float64; mesh.h)


def closest_point(x, a, b, c):
    """(q, kind, local) of point x on triangle (a, b, c): kind FACE, EDGE or VERTEX; local = the
    corners of the feature (indices 0..2, sorted) for an edge or a vertex (mesh_closest_point in mesh.h)."""
    ab, ac, ap = b - a, c - a, x - a
    d1, d2 = ab @ ap, ac @ ap
    if d1 <= 0 and d2 <= 0:
        return a.copy(), VERTEX, (0,)
    bp = x - b
    d3, d4 = ab @ bp, ac @ bp
    if d3 >= 0 and d4 <= d3:
        return b.copy(), VERTEX, (1,)
    vc = d1 * d4 - d3 * d2
    if vc <= 0 and d1 >= 0 and d3 <= 0:
        return a + (d1 / (d1 - d3)) * ab, EDGE, (0, 1)
    cp = x - c
    d5, d6 = ab @ cp, ac @ cp
    if d6 >= 0 and d5 <= d6:
        return c.copy(), VERTEX, (2,)
    vb = d5 * d2 - d1 * d6
    if vb <= 0 and d2 >= 0 and d6 <= 0:
        return a + (d2 / (d2 - d6)) * ac, EDGE, (0, 2)
    va = d3 * d6 - d5 * d4
    if va <= 0 and (d4 - d3) >= 0 and (d5 - d6) >= 0:
        return b + ((d4 - d3) / ((d4 - d3) + (d5 - d6))) * (c - b), EDGE, (1, 2)
    denom = 1.0 / (va + vb + vc)
    return a + ab * (vb * denom) + ac * (vc * denom), FACE, ()


def snap(q, kind, local, corners, tol):
    """A closest point within tol of an edge moved onto it, within tol of a corner onto the corner
    (mesh_snap in mesh.h): triangles sharing a feature then name the same one, whatever the rounding."""
    if kind == FACE:
        for k0, k1 in ((0, 1), (1, 2), (0, 2)):
            p0, d = corners[k0], corners[k1] - corners[k0]
            p = p0 + min(max(float((q - p0) @ d) / float(d @ d), 0.0), 1.0) * d
            if float((q - p) @ (q - p)) < tol * tol:
                q, kind, local = p, EDGE, (k0, k1)
                break
    if kind == EDGE:
        for j in local:
            if float((q - corners[j]) @ (q - corners[j])) < tol * tol:
                return corners[j].copy(), VERTEX, (j,)
    return q, kind, local


RIM_EDGE_BIT = {(0, 1): 1, (1, 2): 2, (0, 2): 4}


def on_rim(kind, local, bits) -> bool:
    """Is the feature (kind, local corners) on the mesh's rim, by the triangle's rim bits (boundary_bits)?"""
    if kind == VERTEX:
        return bool(bits & (8 << local[0]))
    return kind == EDGE and bool(bits & RIM_EDGE_BIT[local])


def mesh_contacts(vertices, triangles, candidates, x, radius, rim_bits=None):
    """[(triangle, n, delta)] of the grain (x m, radius m) with a mesh (vertices (V, 3) m at their current
    position, triangles (T, 3)), in triangle order, after the one-contact-per-feature rule; candidates:
    the triangle indices that may touch (any superset of those within radius of x); rim_bits (T,): given
    while a guard wall is on, the triangles' rim bits, whose features then make no contact."""
    cand = sorted(int(t) for t in candidates)
    hits = {}
    for t in cand:
        corner = triangles[t]
        corners = vertices[corner]
        q, kind, local = snap(*closest_point(x, *corners), corners, MESH_SNAP * radius)
        if rim_bits is not None and on_rim(kind, local, int(rim_bits[t])):
            continue
        d = float(np.linalg.norm(x - q))
        if d < radius and d > 0:
            hits[t] = (q, kind, tuple(int(corner[j]) for j in local), d)
    out = []
    for t, (q, kind, feature, d) in hits.items():
        if kind != FACE and any(_wins(t2, hits[t2], t, d) for t2 in hits
                                if t2 != t and all(v in triangles[t2] for v in feature)):
            continue
        out.append((t, (x - q) / d, radius - d))
    return out


def merge_contacts(hits):
    """Of contacts [(triangle, n, delta)] whose normals are within MESH_MERGE_COS of each other, the
    deepest only (the first of equals), in order (mesh_merge in mesh.h): the facets either side of a
    shallow valley of a facetted curve touch a grain once, as the curve would; the first MESH_GATHER
    are looked at, as on the device."""
    hits = hits[:MESH_GATHER]
    return [h for c, h in enumerate(hits)
            if not any(e != c and float(h[1] @ g[1]) > MESH_MERGE_COS and (g[2] > h[2] or (g[2] == h[2] and e < c))
                       for e, g in enumerate(hits))]


def _wins(t2, hit2, t, d):
    """Does touching triangle t2 (containing t's feature) take the contact from t at distance d?"""
    _q, kind2, _f, d2 = hit2
    return kind2 == FACE or d2 < d or (d2 == d and t2 < t)


def match_history(new_normals, old_normals, old_used):
    """For each new contact (in order) the index of the old contact whose spring it takes over, or -1:
    the unclaimed old contact (old_used True) with the largest n . n_old, if above MESH_MATCH_COS
    (mesh_match in mesh.h)."""
    claimed = np.zeros(len(old_normals), bool)
    out = []
    for n in new_normals:
        best, best_dot = -1, MESH_MATCH_COS
        for j in range(len(old_normals)):
            if old_used[j] and not claimed[j]:
                dot = float(n @ old_normals[j])
                if dot > best_dot:
                    best, best_dot = j, dot
        if best >= 0:
            claimed[best] = True
        out.append(best)
    return out


__all__ = ["closest_point", "mesh_contacts", "match_history", "MESH_CONTACTS"]
