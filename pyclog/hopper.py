"""The paper's hopper as walls and grains: geometry, the random fill, and the engine Scene.

Coordinates: z up, the outlet plane at z = 0, the hopper axis at x = y = 0. Walls, in this order:
0 the plate (a disk of the outlet's radius at z = 0, removed at opening), 1 the bottom (a flat
annulus when theta = 0, else a cone frustum from the outlet up to D0), 2 the cylinder of diameter D0.
The outlet rim is a convex edge (edge contacts on) guarded by the plate: it counts only once the
plate is gone. The bottom/cylinder junction is a concave corner (edges off there: no double contact).
"""

from __future__ import annotations

import math

import numpy as np

from . import materials as mat
from .config import HopperConfig
from .errors import ParameterError
from .scene import MAX_DT_RAYLEIGH_FRACTION, Scene
from .walls import Annulus, Cone, Cylinder

PLATE, BOTTOM, CYLINDER = 0, 1, 2


def material_of(cfg: HopperConfig) -> mat.Material:
    m = cfg["material"]
    return mat.Material("grain", m["density"], m["young"], m["poisson"], m["restitution"], m["friction"])


def cone_height(cfg: HopperConfig) -> float:
    h = cfg["hopper"]
    return 0.5 * (h["diameter"] - h["outlet"]) * math.tan(math.radians(h["angle"]))


def _diameter_range(cfg):
    d, spread = cfg.d, cfg["grains"]["size_spread"]
    return d * (1 - spread), d * (1 + spread)


def fill_region(cfg: HopperConfig):
    """(z_bottom, z_top, radius) of the column in which grains are placed at the start, m.

    Its height holds N grains at packing fraction protocol.fill_fraction. With hopper.height given,
    a fill that does not fit is an error naming grains.count.
    """
    n = cfg["grains"]["count"]
    d_lo, d_hi = _diameter_range(cfg)
    mean_volume = math.pi / 6 * (d_lo**3 + d_lo**2 * d_hi + d_lo * d_hi**2 + d_hi**3) / 4  # <d^3> uniform
    radius = 0.5 * cfg["hopper"]["diameter"] - 0.5 * d_hi * 1.05
    z_bottom = cone_height(cfg) + cfg["protocol"]["fill_gap"] + 0.5 * d_hi
    phi = cfg["protocol"]["fill_fraction"]
    height = n * mean_volume / (phi * math.pi * radius**2)
    z_top = z_bottom + max(height, d_hi)
    if cfg["hopper"]["height"] != "auto":
        top = cone_height(cfg) + cfg["hopper"]["height"]
        if z_top > top - 0.5 * d_hi:
            room = (top - 0.5 * d_hi - z_bottom) * phi * math.pi * radius**2 / mean_volume
            raise ParameterError("grains.count", n, f"the fill region of hopper.height = {cfg['hopper']['height']:g} m holds "
                                 f"at most {max(int(room), 0)} grains at fill_fraction {phi:g}",
                                 "use fewer grains, a taller hopper (or height = 'auto'), or a larger fill_fraction <= 0.35")
    return z_bottom, z_top, radius


def hopper_top(cfg: HopperConfig) -> float:
    if cfg["hopper"]["height"] != "auto":
        return cone_height(cfg) + cfg["hopper"]["height"]
    return fill_region(cfg)[1] + cfg.d


def hopper_dt(cfg: HopperConfig) -> float:
    """The time step, s: numerics.dt, or numerics.dt_rayleigh x the Rayleigh time of the smallest grain."""
    nm = cfg["numerics"]
    t_r = mat.rayleigh_time(material_of(cfg), 0.5 * _diameter_range(cfg)[0])
    dt = nm["dt_rayleigh"] * t_r if nm["dt"] == "auto" else nm["dt"]
    if dt > MAX_DT_RAYLEIGH_FRACTION * t_r and not nm["allow_large_dt"]:
        name = "numerics.dt_rayleigh" if nm["dt"] == "auto" else "numerics.dt"
        raise ParameterError(name, nm["dt_rayleigh"] if nm["dt"] == "auto" else dt,
                             f"the step {dt:.3g} s exceeds {MAX_DT_RAYLEIGH_FRACTION} x the Rayleigh time ({t_r:.3g} s)",
                             "choose a smaller step or set numerics.allow_large_dt = true to insist")
    return dt


def walls(cfg: HopperConfig):
    h = cfg["hopper"]
    r0, r_out = 0.5 * h["diameter"], 0.5 * h["outlet"]
    hc = cone_height(cfg)
    plate = Annulus(name="plate", z=0.0, r_inner=0.0, r_outer=r_out, inner_edge=False, outer_edge=False)
    if h["angle"] == 0:
        bottom = Annulus(name="bottom", z=0.0, r_inner=r_out, r_outer=r0, inner_edge=True, outer_edge=False,
                         guard=PLATE)
    else:
        bottom = Cone(name="bottom", r_low=r_out, z_low=0.0, r_high=r0, z_high=hc, lower_edge=True,
                      upper_edge=False, guard=PLATE)
    cylinder = Cylinder(name="cylinder", radius=r0, z_low=hc, z_high=hopper_top(cfg), lower_edge=False,
                        upper_edge=False)
    return (plate, bottom, cylinder)


def random_fill(cfg: HopperConfig, seed: int):
    """Positions, diameters and velocities of N grains placed at random, without overlap, in the fill
    region, with random initial velocities; all drawn from numpy's PCG64 generator seeded with seed.

    Velocities: uniform random directions, speeds uniform in [0, protocol.fill_speed].
    """
    rng = np.random.default_rng(seed)
    n = cfg["grains"]["count"]
    d_lo, d_hi = _diameter_range(cfg)
    diam = rng.uniform(d_lo, d_hi, n) if d_hi > d_lo else np.full(n, cfg.d)
    z0, z1, radius = fill_region(cfg)
    cell = d_hi
    grid: dict[tuple[int, int, int], list[int]] = {}
    pos = np.empty((n, 3))
    placed, attempts = 0, 0
    limit = 1000 * n + 10000
    while placed < n:
        attempts += 1
        if attempts > limit:
            raise ParameterError("grains.count", n, f"could place only {placed} grains without overlap in the fill region",
                                 "lower protocol.fill_fraction or the number of grains")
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
    parts = [random_fill(cfg, s) for s in seeds]
    n = cfg["grains"]["count"]
    p, nm, d = cfg["protocol"], cfg["numerics"], cfg.d
    r0 = 0.5 * cfg["hopper"]["diameter"]
    top = hopper_top(cfg)
    return Scene(
        positions=np.concatenate([q[0] for q in parts]),
        radii=0.5 * np.concatenate([q[1] for q in parts]),
        velocities=np.concatenate([q[2] for q in parts]),
        materials=(material_of(cfg),),
        replica=np.repeat(np.arange(len(seeds), dtype=np.int32), n),
        walls=walls(cfg),
        dt=hopper_dt(cfg),
        precision=nm["precision"],
        skin=nm["skin"],
        normal_force=nm["normal_force"],
        damping_map=nm["damping_map"],
        sliding=nm["sliding"],
        exit_z=-p["exit_depth"],
        sink_z=-p["sink_depth"],
        domain=((-r0, -r0, -p["sink_depth"] - d), (r0, r0, top + d)),
        allow_large_dt=nm["allow_large_dt"],
        max_omega_dt=nm["max_omega_dt"],
        n_replicas=len(seeds),
    )
