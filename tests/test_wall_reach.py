"""The walls within reach: each build keeps, per grain, the analytic walls it may touch before the next
build (clkernels/walls.h: wall_near), and the force pass visits those alone. The set is the walls
within radius + skin of the grain at its build position, with every edge counted, and it changes no
result: a run whose sets are reset to "every wall" before each step gives the same bits."""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Annulus, Cone, Cylinder, Plane, Scene, Simulation
from pyclog.core.walls import pack_walls, shape_of
from pyclog.hopper import geometry
from pyclog.hopper.fill import scene_of_grains
from tests.tiny_hopper import tiny

R = 0.5e-3


def near_sets(sim) -> np.ndarray:
    """Bit k of row i: grain i (by id) may touch wall k until the next build."""
    return sim._read_rows(sim.wall_near, (), np.int32)


def expected_sets(scene, positions, radii) -> np.ndarray:
    """The same sets from the walls' float64 reference geometry: within radius + skin, both edges on."""
    reals, ints = pack_walls(list(scene.walls), len(scene.materials))
    out = np.zeros(len(positions), np.int32)
    for k in range(len(scene.walls)):
        shape = shape_of(int(ints[k, 0]))
        for i, (x, r) in enumerate(zip(positions, radii, strict=True)):
            if shape.reference_contact(reals[k], True, True, x, r + scene.skin) is not None:
                out[i] |= 1 << k
    return out


@pytest.mark.filterwarnings("ignore::pyclog.errors.PrecisionWarning")  # dt = 1e-8 s: no step is taken
def test_the_walls_near_a_grain_are_those_within_radius_plus_skin(device, precision):
    walls = (Plane(point=(0, 0, -2e-3), normal=(0, 0, 1)),
             Annulus(z=0.0, r_inner=1.5e-3, r_outer=6e-3, inner_edge=True, outer_edge=False),
             Cylinder(radius=6e-3, z_low=0.0, z_high=8e-3, lower_edge=False, upper_edge=True),
             Cone(r_low=1.5e-3, z_low=-4e-3, r_high=4e-3, z_high=-1e-3, lower_edge=True, upper_edge=True))
    # grains at random over the walls' region, no two overlapping and each at least 0.8 R from every wall
    # (overlaps below the engine's limit of 0.25 R): the first 1500 candidates that fit
    rng = np.random.default_rng(4)
    reals, ints = pack_walls(list(walls), 1)
    pos = np.zeros((0, 3))
    for x in rng.uniform((-7e-3, -7e-3, -3e-3), (7e-3, 7e-3, 9e-3), (20000, 3)):
        if len(pos) == 1500:
            break
        if len(pos) and np.min(np.sum((pos - x) ** 2, axis=1)) < (2.02 * R) ** 2:
            continue
        if all(shape_of(int(q[0])).reference_contact(p, True, True, x, 0.8 * R) is None
               for p, q in zip(reals, ints, strict=True)):
            pos = np.vstack([pos, x])
    n = len(pos)
    scene = Scene(positions=pos, radii=R, walls=walls, gravity=(0, 0, 0), dt=1e-8, skin=0.3e-3)
    sim = Simulation(scene, device=device, precision=precision)
    sim._rebuild()
    got = near_sets(sim)
    at_build = sim._read_rows(sim.pos_at_build, (4,), sim.preal)[:, :3]
    want = expected_sets(sim.scene, at_build.astype(float), np.full(n, R))
    assert np.array_equal(got, want)
    # every wall is near some grain and far from others: the test sees each shape both ways
    for k in range(len(walls)):
        assert 0 < np.count_nonzero(want & (1 << k)) < n


def hopper_scene(angle: float):
    """The tiny hopper (cone of angle deg) holding a loose lattice of its grains moving at 0.3 m/s."""
    cfg = tiny(angle=angle)
    n, d = cfg["grains"]["count"], cfg.d
    z0, z1, r = geometry.fill_region(cfg)
    a = 1.2 * d
    k = np.arange(-int(r / a), int(r / a) + 1) * a
    gx, gy, gz = np.meshgrid(k, k, z0 + a * np.arange(40), indexing="ij")
    inside = np.hypot(gx, gy) <= r
    pos = np.column_stack([gx[inside], gy[inside], gz[inside]])[:n]
    rng = np.random.default_rng(7)
    vel = rng.normal(0.0, 0.3, (n, 3))
    return scene_of_grains(cfg, [(pos, np.full(n, d), vel)])


@pytest.mark.parametrize("angle", [0.0, 30.0])
def test_visiting_only_the_walls_near_changes_no_bit(device, angle):
    scene = hopper_scene(angle)
    kept = Simulation(scene, device=device)
    every = Simulation(scene, device=device)
    all_walls = np.full(every.n, -1, np.int32)
    builds_seen = set()
    for _ in range(30):
        kept.step(20)
        for _ in range(20):  # the sets reset to every wall before each step: the pass visits them all
            every.cl.enqueue_copy(every.queue, every.wall_near, all_walls)
            every.step(1)
        builds_seen.add(kept.rebuilds)
    assert len(builds_seen) > 3, "the run must cross several builds"
    sets = near_sets(kept)
    assert 0 < np.count_nonzero(sets != -1) and np.count_nonzero(sets) < kept.n, "some grains far from every wall"
    for name in ("pos", "vel", "omega"):
        a = kept._read_rows(getattr(kept, name), (4,), kept.preal if name == "pos" else kept.real)
        b = every._read_rows(getattr(every, name), (4,), every.preal if name == "pos" else every.real)
        assert np.array_equal(a, b), name
    ws_a = kept._read_rows(kept.wall_shear, (max(kept.n_walls, 1), kept.history_width), kept.real)
    ws_b = every._read_rows(every.wall_shear, (max(every.n_walls, 1), every.history_width), every.real)
    assert np.array_equal(ws_a, ws_b)
    assert np.any(ws_a), "grains must have touched the walls with friction"
