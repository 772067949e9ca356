"""The cell grid of the neighbour search: cubes of side >= 2 R_max + skin over the grains, the walls
and the scene's domain, one grid per replica (clkernels/cells.cl bins the grains into it).
"""

from __future__ import annotations

import numpy as np

from pyclog.core.walls import Annulus, Cone, Cylinder

MAX_CELLS = 50_000_000  # cells of all replicas together: beyond, the cells grow (fewer, larger)


def cell_grid(s, max_cells: int = MAX_CELLS):
    """(cell side m, lower corner (3,) m, cells per axis (3,) ints) for scene s: a margin of one cell
    around the grains, the domain and the finite walls; the side grows by 1.25 until every replica's
    grid fits max_cells together."""
    lo = s.positions.min(axis=0)
    hi = s.positions.max(axis=0)
    if s.domain is not None:
        lo = np.minimum(lo, s.domain[0])
        hi = np.maximum(hi, s.domain[1])
    for w in s.walls:
        ext = wall_extent(w)
        if ext is not None:
            lo, hi = np.minimum(lo, ext[0]), np.maximum(hi, ext[1])
    cell = 2.0 * float(s.radii.max()) + s.skin
    lo = lo - cell
    hi = hi + cell
    dims = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
    while dims.prod() * s.n_replicas > max_cells:
        cell *= 1.25
        dims = np.maximum(np.ceil((hi - lo) / cell).astype(int), 1)
    return cell, lo, dims


def wall_extent(w):
    """(lower, upper) corners of the box around a finite wall, m, or None (planes, very large annuli)."""
    big = 1e3
    if isinstance(w, Annulus) and w.r_outer < big:
        c = np.array([w.center[0], w.center[1], w.z])
        r = np.array([w.r_outer, w.r_outer, 0.0])
        return c - r, c + r
    if isinstance(w, Cylinder):
        return (np.array([w.center[0] - w.radius, w.center[1] - w.radius, w.z_low]),
                np.array([w.center[0] + w.radius, w.center[1] + w.radius, w.z_high]))
    if isinstance(w, Cone):
        return (np.array([w.center[0] - w.r_high, w.center[1] - w.r_high, w.z_low]),
                np.array([w.center[0] + w.r_high, w.center[1] + w.r_high, w.z_high]))
    return None
