"""A hopper fill made the way a YADE script makes one, for the study of the fill protocol
(validation/tail_switches.py): its placement and its velocity distribution, each switchable alone.

YADE's usual recipe (validation/yade/hopper.py --fill yade) is SpherePack.makeCloud: random sequential
addition of non-overlapping spheres in a box, here the bounding box of pyclog's fill column, cut to the
column's cylinder, keeping the N lowest; each velocity component is then drawn uniformly in
[-fill_speed, fill_speed]. pyclog's own fill (pyclog.hopper.fill.random_fill) places grains in the
cylinder itself and gives them uniform random directions with speeds uniform in [0, fill_speed].

`cloud_positions` is the same kind of process as makeCloud (uniform attempts in the box, each kept
if it overlaps no sphere kept before, at most 1000 attempts a sphere), drawn with numpy's PCG64:
not YADE's random stream, so a seed gives other grains than YADE's, with the same statistics.
Monodisperse grains only, as the YADE hopper. Lengths in m, speeds in m/s.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from pyclog.errors import ParameterError
from pyclog.hopper.fill import _CellGrid, random_fill
from pyclog.hopper.geometry import fill_region

if TYPE_CHECKING:  # annotations only
    from pyclog.hopper.config import HopperConfig

# makeCloud's spheres crowd the box's walls and corners (about 0.67 of them, not pi/4, lie in the
# cylinder), so the box holds MARGIN times the column's grains over MARGIN times its height
MARGIN = 1.3
TRIES_PER_SPHERE = 1000  # makeCloud's limit


def cloud_top(cfg: HopperConfig) -> float:
    """Height of a hopper wall's top that holds every grain of the cloud fill, m: 1 d above the box's
    highest centre (YADE's cylinder in validation/yade/hopper.py --fill yade)."""
    _, z0, height, _ = cloud_box(cfg)
    return z0 + height + cfg.d


def cloud_box(cfg: HopperConfig) -> tuple[float, float, float, int]:
    """(rho, z0, height, spheres) of the cloud's box of centres, m: |x|, |y| <= rho, z0 <= z <= z0 + height,
    MARGIN times the fill column's height, to hold ceil(MARGIN N 4 / pi) spheres."""
    z0, z1, rho = fill_region(cfg)
    return rho, z0, MARGIN * (z1 - z0), math.ceil(MARGIN * cfg["grains"]["count"] * 4 / math.pi)


def column_of(centres: np.ndarray, cfg: HopperConfig) -> np.ndarray:
    """The N lowest of a cloud's centres (m) that lie in the fill column's cylinder; too few is refused,
    naming grains.count."""
    n, rho = cfg["grains"]["count"], fill_region(cfg)[2]
    inside = centres[np.hypot(centres[:, 0], centres[:, 1]) <= rho]
    if len(inside) < n:
        raise ParameterError("grains.count", n, f"only {len(inside)} of the cloud's {len(centres)} spheres lie in the "
                             "fill column", "raise MARGIN")
    return inside[np.argsort(inside[:, 2], kind="stable")[:n]]


def cloud_positions(cfg: HopperConfig, seed: int) -> np.ndarray:
    """(N, 3) centres of N grains: random sequential addition of up to ceil(MARGIN N 4 / pi) spheres in
    the box |x|, |y| <= rho, z0 <= z <= z0 + MARGIN (z1 - z0) (rho, z0, z1: pyclog's fill column), then
    those with centres in the cylinder of radius rho, the N lowest. As makeCloud, the cloud ends at the
    first sphere that finds no room in 1000 attempts."""
    if cfg["grains"]["size_spread"] != 0:
        raise ParameterError("grains.size_spread", cfg["grains"]["size_spread"], "the cloud fill places equal grains only",
                             "use size_spread = 0")
    d = cfg.d
    rho, z0, height, wanted = cloud_box(cfg)
    rng = np.random.default_rng([seed, 1])
    grid = _CellGrid(d, rho, z0, z0 + height)
    pos = np.empty((wanted, 3))
    diam = np.full(wanted, d)
    placed = 0
    while placed < wanted:
        for _ in range(TRIES_PER_SPHERE):
            u = rng.random(3)
            p = np.array([[rho * (2 * u[0] - 1), rho * (2 * u[1] - 1), z0 + height * u[2]]])
            if not grid.overlaps(p, np.array([0.5 * d]), pos[:placed], diam):
                break
        else:  # makeCloud's rule: a sphere that finds no room in 1000 tries ends the cloud (about 1 seed in 50 here)
            break
        pos[placed] = p[0]
        grid.add(p, np.array([placed]))
        placed += 1
    return column_of(pos[:placed], cfg)


def uniform_components(cfg: HopperConfig, seed: int) -> np.ndarray:
    """(N, 3) velocities, m/s, each component uniform in [-fill_speed, fill_speed] (rms speed fill_speed)."""
    v = cfg["protocol"]["fill_speed"]
    return np.random.default_rng([seed, 2]).uniform(-v, v, (cfg["grains"]["count"], 3))


def fill(cfg: HopperConfig, seed: int, placement: str = "cloud", velocities: str = "components"):
    """(positions, diameters, velocities) of one fill: placement "cloud" (cloud_positions) or "pyclog"
    (random_fill's), velocities "components" (uniform_components) or "pyclog" (random_fill's)."""
    if placement not in ("cloud", "pyclog") or velocities not in ("components", "pyclog"):
        raise ValueError(f"placement {placement!r}, velocities {velocities!r}: cloud/pyclog and components/pyclog")
    pos, diam, vel = random_fill(cfg, seed)
    if placement == "cloud":
        pos = cloud_positions(cfg, seed)
    if velocities == "components":
        vel = uniform_components(cfg, seed)
    return pos, diam, vel
