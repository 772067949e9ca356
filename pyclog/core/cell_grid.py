"""The cell grid of the neighbour search: cubes of side >= 2 R_max + skin over the grains, the walls
and the scene's domain, one grid per replica (clkernels/cells.cl bins the grains into it).
"""

from __future__ import annotations

import numpy as np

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
        ext = w.extent()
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

