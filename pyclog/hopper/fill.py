"""The random fill of the paper's hopper (grains placed without overlap in the fill region, with
random velocities) and the engine Scene of a batch of replicas built from fills.

A fill depends only on the scene and the seed (numpy's PCG64): the same seed gives the same grains
on every machine, and FILL_VERSION changes only when that would no longer hold.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
from scipy.spatial import cKDTree

from pyclog.core.scene import Scene
from pyclog.errors import ParameterError
from pyclog.hopper.geometry import damping_speed, diameter_range, fill_region, hopper_dt, hopper_top, material_of, walls

if TYPE_CHECKING:  # annotations only
    from pyclog.hopper.config import HopperConfig


FILL_VERSION = 1  # the fill for a seed; stored references (data/yade) carry checksums of version 1 fills


def random_fill(cfg: HopperConfig, seed: int):
    """Positions, diameters and velocities of N grains placed at random, without overlap, in the fill
    region, with random initial velocities; all drawn from numpy's PCG64 generator seeded with seed.

    Placement (fill version 1): attempt k draws u1, u2, u3 and proposes, for the next unplaced grain i
    (radius r_i), rho = (R - r_i + d_hi / 2) sqrt(u1), phi = 2 pi u2, z = z0 + (z1 - z0) u3; the attempt
    is kept if the grain overlaps no grain kept before. Velocities: uniform random directions, speeds
    uniform in [0, protocol.fill_speed].

    This is the sequential rule of `random_fill_one_by_one` (about 1.4 s for 5000 grains), computed
    faster: equal grains in numpy batches of attempts (0.1-0.2 s), unequal ones in a tight loop on
    Python floats (their positions depend on the verdicts before them). The draws are taken in blocks
    and the generator rewound to just after the last attempt used, so the velocities come from the same
    stream position: the result equals the one-by-one fill's bit for bit (tested), so fill version 1
    and the stored fill checksums stand.
    """
    rng = np.random.default_rng(seed)
    n = cfg["grains"]["count"]
    d_lo, d_hi = diameter_range(cfg)
    diam = rng.uniform(d_lo, d_hi, n) if d_hi > d_lo else np.full(n, cfg.d)
    z0, z1, radius = fill_region(cfg)
    place = _place_batched if d_hi == d_lo else _place_polydisperse
    pos = place(rng, n, diam, d_hi, z0, z1, radius)
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    speed = cfg["protocol"]["fill_speed"] * rng.random(n)
    return pos, diam, direction * speed[:, None]


def _attempt_limit(n: int) -> int:
    return 1000 * n + 10000


def _too_dense(n: int, placed: int) -> ParameterError:
    return ParameterError("grains.count", n, f"could place only {placed} grains without overlap in the fill region",
                          "lower protocol.fill_fraction or the number of grains")


def _place_batched(rng, n, diam, d_hi, z0, z1, radius):
    """Fill version 1 placement for equal grains, in numpy batches of attempts.

    Every attempt is for a grain of the same radius, so an attempt's position does not depend on
    the verdicts before it: a batch's positions come first, then its verdicts, against the grains kept
    (a cell grid) and against the earlier attempts of the batch (a k-d tree, then one pass in order)."""
    grid = _CellGrid(d_hi, radius + d_hi, z0, z1)
    pos = np.empty((n, 3))
    placed, attempts = 0, 0
    limit = _attempt_limit(n)
    while placed < n:
        if attempts >= limit:
            raise _too_dense(n, placed)
        batch = int(min(max(2 * (n - placed), 256), 8192, limit - attempts))
        state = rng.bit_generator.state
        u = rng.random(3 * batch).reshape(batch, 3)
        p, kept = _judge_batch(u, 0.5 * diam[0], d_hi, z0, z1, radius, pos, diam, grid)
        # the attempt that places grain n - 1 is the last one used
        used = int(min(np.searchsorted(np.cumsum(kept), n - placed) + 1, batch))
        new = np.flatnonzero(kept[:used])
        pos[placed:placed + new.size] = p[new]
        grid.add(p[new], np.arange(placed, placed + new.size))
        placed += new.size
        attempts += used
        rng.bit_generator.state = state
        rng.random(3 * used)  # the generator stands just after the last attempt used
    return pos


def _place_polydisperse(rng, n, diam, d_hi, z0, z1, radius):
    """Fill version 1 placement, one attempt at a time on Python floats.

    With unequal grains an attempt's position depends on its grain, hence on how many attempts before
    it were kept, so batches of guessed verdicts rarely hold; a tight loop with the draws taken in
    blocks is faster than that (and than numpy on single grains). Same arithmetic, in the same order,
    as `random_fill_one_by_one`."""
    limit = _attempt_limit(n)
    half = (0.5 * diam).tolist()
    cell = d_hi
    grid: dict[tuple[int, int, int], list[int]] = {}
    px, py, pz = [0.0] * n, [0.0] * n, [0.0] * n
    span, two_pi = z1 - z0, 2 * math.pi
    placed, attempts = 0, 0
    near = [(dx, dy, dz) for dx in (-1, 0, 1) for dy in (-1, 0, 1) for dz in (-1, 0, 1)]
    while placed < n:
        if attempts >= limit:
            raise _too_dense(n, placed)
        block = int(min(max(4 * (n - placed), 1024), limit - attempts))
        state = rng.bit_generator.state
        draws = rng.random(3 * block).tolist()
        used = 0
        for k in range(block):
            r_i = half[placed]
            rho = (radius - r_i + 0.5 * d_hi) * math.sqrt(draws[3 * k])
            phi = two_pi * draws[3 * k + 1]
            x, y, z = rho * math.cos(phi), rho * math.sin(phi), z0 + span * draws[3 * k + 2]
            key = (int(x // cell), int(y // cell), int(z // cell))
            ok = True
            for dx, dy, dz in near:
                for j in grid.get((key[0] + dx, key[1] + dy, key[2] + dz), ()):
                    ex, ey, ez = px[j] - x, py[j] - y, pz[j] - z
                    t = r_i + half[j]
                    if (ex * ex + ey * ey) + ez * ez < t * t:
                        ok = False
                        break
                if not ok:
                    break
            used = k + 1
            if ok:
                px[placed], py[placed], pz[placed] = x, y, z
                grid.setdefault(key, []).append(placed)
                placed += 1
                if placed == n:
                    break
        attempts += used
        rng.bit_generator.state = state
        rng.random(3 * used)  # the generator stands just after the last attempt used
    return np.column_stack([px, py, pz])


def _judge_batch(u, r_grain, d_hi, z0, z1, radius, pos, diam, grid):
    """Positions of a batch of attempts for grains of radius r_grain, m, and whether each is kept."""
    r = np.full(len(u), r_grain)
    rho = (radius - r + 0.5 * d_hi) * np.sqrt(u[:, 0])
    phi = 2 * math.pi * u[:, 1]
    # math.cos/sin, not numpy's: numpy's SIMD versions may differ from libm's in the last bit
    p = np.column_stack([rho * np.fromiter(map(math.cos, phi), float, len(phi)),
                         rho * np.fromiter(map(math.sin, phi), float, len(phi)),
                         z0 + (z1 - z0) * u[:, 2]])
    kept = ~grid.overlaps(p, r, pos, diam)
    # conflicts inside the batch: a later attempt loses to an earlier one that is kept
    pairs = cKDTree(p).query_pairs(d_hi * (1 + 1e-9), output_type="ndarray")
    if len(pairs):
        i, j = pairs.min(axis=1), pairs.max(axis=1)
        d = p[i] - p[j]
        hit = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2] < (r[j] + r[i]) ** 2
        i, j = i[hit], j[hit]
        order = np.lexsort((i, j))
        for a, b in zip(i[order].tolist(), j[order].tolist(), strict=True):
            if kept[a]:
                kept[b] = False
    return p, kept


class _CellGrid:
    """Grains kept so far, by cubic cell of side `cell` (>= the largest contact distance), m.

    A dense array of cells x slots of grain indices (-1: empty), padded by one cell on every side
    so that each of the 27 cells around a point in the region exists; slots grow when a cell fills."""

    def __init__(self, cell, half_width, z0, z1):
        self.cell = cell
        self.lo = np.array([-half_width, -half_width, z0]) // cell - 1
        hi = np.array([half_width, half_width, z1]) // cell + 1
        self.shape = (hi - self.lo + 1).astype(int)
        self.slots = np.full((int(np.prod(self.shape)), 4), -1, dtype=np.int64)
        self.count = np.zeros(len(self.slots), dtype=np.int64)
        sy, sz = self.shape[1], self.shape[2]
        self.offsets = np.array([(dx * sy + dy) * sz + dz for dx in (-1, 0, 1) for dy in (-1, 0, 1)
                                 for dz in (-1, 0, 1)])

    def _cells(self, p):
        k = (p // self.cell - self.lo).astype(np.int64)
        return (k[:, 0] * self.shape[1] + k[:, 1]) * self.shape[2] + k[:, 2]

    def add(self, p, index):
        if not len(index):
            return
        c = self._cells(p)
        order = np.argsort(c, kind="stable")
        c, index = c[order], index[order]
        first = np.searchsorted(c, c, side="left")
        slot = self.count[c] + np.arange(len(c)) - first
        if slot.max() >= self.slots.shape[1]:
            grown = np.full((len(self.slots), int(slot.max()) + 4), -1, dtype=np.int64)
            grown[:, :self.slots.shape[1]] = self.slots
            self.slots = grown
        self.slots[c, slot] = index
        np.add.at(self.count, c, 1)

    def overlaps(self, p, r, pos, diam):
        """Whether a grain of radius r at p would overlap a kept grain (the one-by-one fill's test)."""
        near = self.slots[self._cells(p)[:, None] + self.offsets[None, :]].reshape(len(p), -1)
        b, s = np.nonzero(near >= 0)  # (attempt, neighbour) pairs: about 15 per attempt at the fill's density
        j = near[b, s]
        d = pos[j] - p[b]
        hit = (d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) + d[:, 2] * d[:, 2] < (r[b] + 0.5 * diam[j]) ** 2
        out = np.zeros(len(p), bool)
        out[b[hit]] = True
        return out


def random_fill_one_by_one(cfg: HopperConfig, seed: int):
    """The fill of `random_fill`, one attempt at a time in Python: the definition of fill version 1,
    kept as the reference the batched fill is tested against (about 1 s for 5000 grains)."""
    rng = np.random.default_rng(seed)
    n = cfg["grains"]["count"]
    d_lo, d_hi = diameter_range(cfg)
    diam = rng.uniform(d_lo, d_hi, n) if d_hi > d_lo else np.full(n, cfg.d)
    z0, z1, radius = fill_region(cfg)
    cell = d_hi
    grid: dict[tuple[int, int, int], list[int]] = {}
    pos = np.empty((n, 3))
    placed, attempts = 0, 0
    limit = _attempt_limit(n)
    while placed < n:
        attempts += 1
        if attempts > limit:
            raise _too_dense(n, placed)
        r_i = 0.5 * diam[placed]
        rho = (radius - r_i + 0.5 * d_hi) * math.sqrt(rng.random())
        phi = 2 * math.pi * rng.random()
        p = np.array([rho * math.cos(phi), rho * math.sin(phi), rng.uniform(z0, z1)])
        key = tuple((p // cell).astype(int))
        ok = True
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for dz in (-1, 0, 1):
                    for j in grid.get((key[0] + dx, key[1] + dy, key[2] + dz), ()):
                        if np.sum((pos[j] - p) ** 2) < (r_i + 0.5 * diam[j]) ** 2:
                            ok = False
                            break
                    if not ok:
                        break
                if not ok:
                    break
            if not ok:
                break
        if ok:
            pos[placed] = p
            grid.setdefault(key, []).append(placed)
            placed += 1
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1)[:, None]
    speed = cfg["protocol"]["fill_speed"] * rng.random(n)
    return pos, diam, direction * speed[:, None]


def build_scene(cfg: HopperConfig, seeds) -> Scene:
    """An engine Scene holding one replica per seed, in the order given."""
    seeds = list(seeds)
    if not seeds:
        raise ParameterError("seeds", seeds, "at least one seed is needed")
    return scene_of_grains(cfg, [random_fill(cfg, s) for s in seeds])


def scene_of_grains(cfg: HopperConfig, fills) -> Scene:
    """The hopper of cfg holding one replica per fill: (positions (N, 3) m, diameters (N,) m,
    velocities (N, 3) m/s[, angular velocities (N, 3) rad/s]), N = grains.count for each.

    How a bed made elsewhere (another code's settled packing, a snapshot) enters the hopper."""
    n = cfg["grains"]["count"]
    for k, f in enumerate(fills):
        if len(f[0]) != n:
            raise ParameterError("grains.count", n, f"fill {k} holds {len(f[0])} grains", "give one position per grain")
    p, nm, d = cfg["protocol"], cfg["numerics"], cfg.d
    r0 = 0.5 * cfg["hopper"]["diameter"]
    top = hopper_top(cfg)
    spins = [f[3] if len(f) > 3 else np.zeros((n, 3)) for f in fills]
    return Scene(
        positions=np.concatenate([q[0] for q in fills]),
        radii=0.5 * np.concatenate([q[1] for q in fills]),
        velocities=np.concatenate([q[2] for q in fills]),
        angular_velocities=np.concatenate(spins),
        materials=(material_of(cfg),),
        replica=np.repeat(np.arange(len(fills), dtype=np.int32), n),
        walls=walls(cfg),
        dt=hopper_dt(cfg),
        precision=nm["precision"],
        skin=nm["skin"],
        normal_force=nm["normal_force"],
        damping_map=nm["damping_map"],
        damping_speed=damping_speed(cfg),
        sliding=nm["sliding"],
        tangential_spring=nm["tangential_spring"],
        exit_z=-p["exit_depth"],
        sink_z=-p["sink_depth"],
        domain=((-r0, -r0, -p["sink_depth"] - d), (r0, r0, top + d)),
        allow_large_dt=nm["allow_large_dt"],
        max_omega_dt=nm["max_omega_dt"],
        n_replicas=len(fills),
    )
