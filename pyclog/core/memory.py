"""Device memory of a Simulation, buffer by buffer, from its sizes: what a batch of N grains needs.

device_bytes() states every buffer the engine allocates (pyclog.core.engine, memory_order), from the
sizes that fix them: grains, replicas, walls, materials, cells and their capacity, the neighbour-list
capacity per grain and the contacts each list set holds. Simulation.device_bytes() calls it with its
own sizes (a test holds it to the buffers actually allocated). "full_lists" gives the layout before
each contact was evaluated once (each grain kept its own copy of every pair's history), for the
comparison. largest_n() inverts it: the most grains that fit a memory size, at given sizes per grain.
beyond_cache() says whether a step's buffers overflow a device's cache (the engine then prefetches).
"""

from __future__ import annotations

from pyclog.core import law
from pyclog.core.constants import INTS_PER_WALL, N_FLAGS, REALS_PER_WALL, STEP_SYNC_INTS

LAYOUTS = ("pairs", "full_lists")


def device_bytes(n: int, precision: str = "float64", *, terms: tuple[str, ...] = (), n_walls: int = 1, n_replicas: int = 1,
                 n_materials: int = 1, n_cells: int, cell_cap: int, nb_cap: int, pair_cap: int | None = None,
                 layout: str = "pairs") -> dict[str, int]:
    """{buffer group: bytes} for a batch of n grains (the reorder scratch included; the OpenCL program
    and the driver's own memory not). terms: the added terms of the law compiled in (Features.terms); pair_cap:
    contacts per list set ("pairs" layout)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {LAYOUTS}")
    r = 8 if precision == "float64" else 4  # real
    p = 4 if precision == "float32" else 8  # preal
    s = 4 if precision == "float32" else 8  # the summary's reals
    hist = 4 * law.history_real4s(terms) * r  # one contact's history
    out = 4 * law.out_real4s(terms) * r  # one contact's pair_forces results
    w = max(n_walls, 1)
    grains = {
        "positions (pos, pos_at_build)": 2 * 4 * p * n,
        "velocities, spins, predicted, forces, torques": 6 * 4 * r * n,
        "mass": r * n,
        "ints per grain (material, replica, state, work, exit_step, grain_id, summary order, walls near)": 8 * 4 * n,
        "summary masses and radii": 2 * s * n,
        "grain-wall history": w * hist * n,
    }
    small = (4 * n_replicas + 4 * (N_FLAGS + STEP_SYNC_INTS) + 4 * law.pair_real4s(terms) * r * n_materials ** 2
             + REALS_PER_WALL * p * w
             + INTS_PER_WALL * 4 * w + 4 * n_replicas * w + 4 * (n_replicas + 1) + 4 * s * n_replicas)
    cells = 4 * n_cells + 4 * n_cells * cell_cap
    if layout == "pairs":
        if pair_cap is None:
            raise ValueError("the pairs layout needs pair_cap")
        per_set = 3 * 4 * n + 2 * 4 * n * nb_cap + hist * pair_cap
        lists = {"neighbour lists (2 sets: count, lower, offset, index, pair)": 2 * (3 * 4 * n + 2 * 4 * n * nb_cap),
                 "contact history (2 sets, once per pair)": 2 * hist * pair_cap,
                 "pair results (pair_out)": out * pair_cap}
        assert sum(lists.values()) == 2 * per_set + out * pair_cap
        rows = [4 * p, 4 * r, 4, w * hist, 4 * nb_cap]
    else:
        lists = {"neighbour lists (2 sets: count, index)": 2 * (4 * n + 4 * n * nb_cap),
                 "contact history (2 sets, both grains of a pair)": 2 * hist * n * nb_cap}
        rows = [4 * p, 4 * r, 4, w * hist, hist * nb_cap]
    scratch = max(n * max(rows), 4 * n * nb_cap)
    return {**grains, "small tables": small, "cells": cells, **lists, "reorder scratch": scratch}


def beyond_cache(cache_bytes: int, n: int, precision: str = "float64", **sizes) -> bool:
    """Whether a step over n grains reads more than cache_bytes (a device's CL_DEVICE_GLOBAL_MEM_CACHE_SIZE;
    PoCL gives the CPU's last-level cache): their buffers at the sizes given (those of device_bytes),
    without the reorder scratch, which no step touches."""
    buffers = device_bytes(n, precision, **sizes)
    return sum(buffers.values()) - buffers["reorder scratch"] > cache_bytes


def bytes_per_grain(n: int, **sizes) -> float:
    return sum(device_bytes(n, **sizes).values()) / n


def largest_n(memory_bytes: float, per_grain: dict, precision: str = "float64", terms: tuple[str, ...] = (),
              n_walls: int = 1, layout: str = "pairs") -> int:
    """The most grains whose buffers fit memory_bytes, with the sizes per grain of per_grain: {"cells",
    "neighbours" (list capacity), "contacts" (pair_cap / N)} and the cell capacity "cell_cap" (the
    sizes of a measured batch, scaled with N). Bisection on device_bytes (linear in N)."""
    def total(n):
        return sum(device_bytes(n, precision, terms=terms, n_walls=n_walls, n_cells=int(per_grain["cells"] * n) + 1,
                                cell_cap=int(per_grain["cell_cap"]), nb_cap=int(per_grain["neighbours"]),
                                pair_cap=int(per_grain.get("contacts", 0) * n) + 1, layout=layout).values())

    lo, hi = 0, 1
    while total(hi) <= memory_bytes:
        lo, hi = hi, hi * 2
    while hi - lo > 1:
        mid = (lo + hi) // 2
        lo, hi = (mid, hi) if total(mid) <= memory_bytes else (lo, mid)
    return lo
