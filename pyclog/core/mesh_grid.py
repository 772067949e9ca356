"""The device tables of the mesh walls: their triangles and vertices, and the triangles binned in the cells
of the neighbour grid (pyclog.core.cell_grid), as clkernels/mesh.h reads them.

A triangle goes into every spatial cell that its box reaches, the box taken over the whole path of its
wall's motion and grown by the largest grain radius (and a hair more, for the rounding of the kernels'
cell coordinate), except the cells whose centre lies farther from the triangle's plane than that reach
and half a cell diagonal (and the path's travel across the plane): a grain whose centre is in a cell
finds there every triangle it can touch, and only those near it, so a step costs in proportion to the
grains near walls and the triangles near each, never grains times triangles. Cells beyond the grid are
clamped into its outer layer, on both sides alike. The bins never change: walls move only along their
stated path.
"""

from __future__ import annotations

import math

import numpy as np


def mesh_tables(walls, cell: float, lo, dims, reach: float):
    """(vertices (V, 4) m, triangles (T, 4) int32 = corners and rim bits (TriangleMesh.boundary_bits), cell_start (cells * n_walls + 1),
    cell_tri) for the scene's walls (its non-mesh walls have empty bins); reach: the largest grain radius, m."""
    n_walls = max(len(walls), 1)
    dims = np.asarray(dims, np.int64)
    lo = np.asarray(lo, float)
    verts, tris, keys, members = [], [], [], []
    v_base = t_base = 0
    margin = reach + 1e-6 * cell
    for k, w in enumerate(walls):
        if w.kind != "mesh":
            continue
        m = w.mesh
        verts.append(m.vertices)
        t = m.triangles + v_base
        tris.append(np.column_stack([t, m.boundary_bits()]))
        corners = m.vertices[m.triangles]
        path = w.path()
        box_lo = np.minimum(corners.min(axis=1), corners.min(axis=1) + path) - margin
        box_hi = np.maximum(corners.max(axis=1), corners.max(axis=1) + path) + margin
        c_lo = np.clip(np.floor((box_lo - lo) / cell).astype(np.int64), 0, dims - 1)
        c_hi = np.clip(np.floor((box_hi - lo) / cell).astype(np.int64), 0, dims - 1)
        normal = np.cross(corners[:, 1] - corners[:, 0], corners[:, 2] - corners[:, 0])
        normal /= np.linalg.norm(normal, axis=1, keepdims=True)
        # a cell is kept only if its centre lies within reach + half its diagonal of the plane of the
        # triangle (swept along its path): long thin facets (a cone's) skip the cells beside them
        slack = margin + 0.5 * math.sqrt(3.0) * cell + abs(path @ normal.T) if len(t) else 0.0
        for j in range(len(t)):
            ix, iy, iz = (np.arange(c_lo[j, a], c_hi[j, a] + 1) for a in range(3))
            cz, cy, cx = np.meshgrid(iz, iy, ix, indexing="ij")
            centre = lo + (np.stack([cx, cy, cz], axis=-1).reshape(-1, 3) + 0.5) * cell
            near = np.abs((centre - corners[j, 0]) @ normal[j]) <= (slack[j] if np.ndim(slack) else slack)
            spatial = ((cz * dims[1] + cy) * dims[0] + cx).reshape(-1)[near]
            keys.append(spatial * n_walls + k)
            members.append(np.full(spatial.size, t_base + j))
        v_base += len(m.vertices)
        t_base += len(t)
    n_keys = int(dims.prod()) * n_walls
    if not tris:
        return np.zeros((1, 4)), np.zeros((1, 4), np.int32), np.zeros(n_keys + 1, np.int32), np.zeros(1, np.int32)
    key = np.concatenate(keys)
    member = np.concatenate(members)
    order = np.lexsort((member, key))
    key, member = key[order], member[order]
    start = np.searchsorted(key, np.arange(n_keys + 1)).astype(np.int32)
    vertices = np.zeros((v_base, 4))
    vertices[:, :3] = np.concatenate(verts)
    return vertices, np.concatenate(tris).astype(np.int32), start, member.astype(np.int32)
