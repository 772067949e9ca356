"""Geometry of triangles (corners (T, 3, 3), m) about the vertical z axis, for the check that mesh walls hold
a hopper's fill (pyclog.hopper.mesh_fill): how near a triangle's part between two heights comes to the axis
(exact), whether horizontal rays from the axis meet the triangles, and the generalised winding number."""

from __future__ import annotations

import math

import numpy as np

RAY_DIRECTIONS = 8  # horizontal rays per height, at 2 pi (k + 0.309) / 8: off the axes and the diagonals


def lateral_reach(corners, z_low: float, z_high: float):
    """Per triangle (corners (T, 3, 3) m), the least distance from the z axis of its part with z_low <= z <=
    z_high, m (inf where it has none), and the point (T, 3) where it is reached. Exact: the minimum lies on
    the axis (the triangle meets it), on an edge clipped to the heights, or on a cut at z_low or z_high."""
    c = np.asarray(corners, float)
    n = len(c)
    best = np.full(n, np.inf)
    where = np.zeros((n, 3))

    def take(p, q, ok):
        d = q[:, :2] - p[:, :2]
        dd = np.einsum("ij,ij->i", d, d)
        t = np.clip(np.divide(-np.einsum("ij,ij->i", p[:, :2], d), dd, out=np.zeros(n), where=dd > 0), 0.0, 1.0)
        x = p + t[:, None] * (q - p)
        rho = np.where(ok, np.hypot(x[:, 0], x[:, 1]), np.inf)
        closer = rho < best
        best[closer] = rho[closer]
        where[closer] = x[closer]

    with np.errstate(divide="ignore", invalid="ignore"):
        edges = ((0, 1), (1, 2), (2, 0))
        for i, j in edges:  # the edges, clipped to the heights
            p, q = c[:, i], c[:, j]
            dz = q[:, 2] - p[:, 2]
            flat = dz == 0
            ta, tb = (z_low - p[:, 2]) / dz, (z_high - p[:, 2]) / dz
            lo = np.where(flat, 0.0, np.maximum(0.0, np.minimum(ta, tb)))
            hi = np.where(flat, 1.0, np.minimum(1.0, np.maximum(ta, tb)))
            ok = np.where(flat, (p[:, 2] >= z_low) & (p[:, 2] <= z_high), lo <= hi)
            lo, hi = np.where(ok, lo, 0.0), np.where(ok, hi, 0.0)
            take(p + lo[:, None] * (q - p), p + hi[:, None] * (q - p), ok)
        for z in (z_low, z_high):  # the cuts of the triangle at the two heights
            cuts, cut_ok = [], []
            for i, j in edges:
                p, q = c[:, i], c[:, j]
                dz = q[:, 2] - p[:, 2]
                ok = (dz != 0) & ((p[:, 2] - z) * (q[:, 2] - z) <= 0)
                t = np.where(ok, (z - p[:, 2]) / dz, 0.0)
                cuts.append(p + t[:, None] * (q - p))
                cut_ok.append(ok)
            for i, j in edges:
                take(cuts[i], cuts[j], cut_ok[i] & cut_ok[j])
        # the axis through the triangle (a non-vertical one: its projection on the xy plane has area)
        a, b, e = c[:, 0, :2], c[:, 1, :2], c[:, 2, :2]
        area = (b[:, 0] - a[:, 0]) * (e[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (e[:, 0] - a[:, 0])
        w1 = (-a[:, 0] * (e[:, 1] - a[:, 1]) + a[:, 1] * (e[:, 0] - a[:, 0])) / area  # barycentric of b
        w2 = ((b[:, 0] - a[:, 0]) * -a[:, 1] - (b[:, 1] - a[:, 1]) * -a[:, 0]) / area  # of e
        w0 = 1.0 - w1 - w2
        z_axis = w0 * c[:, 0, 2] + w1 * c[:, 1, 2] + w2 * c[:, 2, 2]
        hit = (np.abs(area) > 0) & (w0 >= 0) & (w1 >= 0) & (w2 >= 0) & (z_axis >= z_low) & (z_axis <= z_high)
    best[hit] = 0.0
    where[hit] = np.column_stack([np.zeros(int(hit.sum())), np.zeros(int(hit.sum())), z_axis[hit]])
    return best, where



def ray_directions(k: int = RAY_DIRECTIONS) -> np.ndarray:
    phi = 2.0 * math.pi * (np.arange(k) + 0.30901699437494745) / k
    return np.column_stack([np.cos(phi), np.sin(phi), np.zeros(k)])



def rays_meet(corners, heights, directions) -> np.ndarray:
    """(H, K): whether the horizontal ray from (0, 0, heights[h]) along directions[k] meets a triangle of
    corners (T, 3, 3) m (Moller-Trumbore, edges and corners included: a ray through a shared edge meets)."""
    c = np.asarray(corners, float)
    zlo, zhi = c[:, :, 2].min(axis=1), c[:, :, 2].max(axis=1)
    out = np.zeros((len(heights), len(directions)), bool)
    eps = 1e-9
    for h, z in enumerate(heights):
        tri = c[(zlo <= z) & (zhi >= z)]  # only triangles spanning the height can meet a horizontal ray
        if not len(tri):
            continue
        a, e1, e2 = tri[:, 0], tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
        s = np.array([0.0, 0.0, z]) - a  # (T, 3)
        u = directions[:, None, :]  # (K, 1, 3)
        pvec = np.cross(u, e2[None])  # (K, T, 3)
        det = np.einsum("ktj,tj->kt", pvec, e1)
        scale = np.linalg.norm(e1, axis=1) * np.linalg.norm(e2, axis=1)
        ok = np.abs(det) > 1e-12 * scale  # rays in a triangle's plane are not counted: the distance rule sees it
        inv = np.divide(1.0, det, out=np.zeros_like(det), where=ok)
        bu = np.einsum("ktj,tj->kt", pvec, s) * inv
        qvec = np.cross(s, e1)  # (T, 3)
        bv = np.einsum("kj,tj->kt", directions, qvec) * inv
        t = np.einsum("tj,tj->t", e2, qvec)[None] * inv
        met = ok & (bu >= -eps) & (bv >= -eps) & (bu + bv <= 1 + eps) & (t > 0)
        out[h] = met.any(axis=1)
    return out



def winding_number(corners, points) -> np.ndarray:
    """(P,) generalised winding number of the triangles (T, 3, 3) about points (P, 3) (van Oosterom and
    Strackee's solid angles / 4 pi): 1 inside a closed outward-wound surface, 0 outside."""
    out = np.zeros(len(points))
    for k, p in enumerate(points):
        a, b, c = (corners[:, i] - p for i in range(3))
        la, lb, lc = (np.linalg.norm(x, axis=1) for x in (a, b, c))
        num = np.einsum("ij,ij->i", a, np.cross(b, c))
        den = (la * lb * lc + np.einsum("ij,ij->i", a, b) * lc + np.einsum("ij,ij->i", a, c) * lb
               + np.einsum("ij,ij->i", b, c) * la)
        out[k] = 2.0 * np.arctan2(num, den).sum() / (4.0 * math.pi)
    return out
