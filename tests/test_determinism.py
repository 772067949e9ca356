"""The same scene run twice gives bit-identical results (cell binning uses atomics, so the order in
which grains land in a cell varies from run to run; each list is sorted, so nothing downstream does)."""

from __future__ import annotations

import numpy as np
from conftest import _dense_cluster

from pyclog import Annulus, Cone, Cylinder, Material, Plane, Scene, Simulation

R = 0.5e-3
WALLS = (Annulus(z=-R, r_inner=1.5 * R, r_outer=5 * R, outer_edge=True),
         Cylinder(radius=4 * R, z_low=-3 * R, z_high=2 * R, lower_edge=True, upper_edge=True),
         Cone(r_low=1.5 * R, z_low=-4 * R, r_high=5 * R, z_high=2 * R, upper_edge=True), Plane(point=(0, 0, -4 * R)))


def mixed_cluster_scene() -> Scene:
    """120 dense polydisperse grains of two materials, spinning, among every wall kind (also the scene
    of scripts/fingerprint.py)."""
    rng = np.random.default_rng(17)
    x, r = _dense_cluster(rng, 120, radius=R, walls=WALLS)
    n = len(r)
    materials = (Material(young=70e6, restitution=0.5, friction=0.4),
                 Material("b", young=120e6, density=2000.0, restitution=0.8, friction=0.2))
    return Scene(positions=x, radii=r, materials=materials, material=rng.integers(0, 2, n),
                 velocities=rng.normal(0, 0.3, (n, 3)), angular_velocities=rng.normal(0, 300, (n, 3)),
                 walls=WALLS, dt=2e-6)


def test_same_scene_twice_is_bitwise_identical(device, precision):
    scene = mixed_cluster_scene()
    runs = []
    for _ in range(2):
        sim = Simulation(scene, device=device, precision=precision)
        sim.step(150)
        runs.append(sim)
    a, b = runs
    assert a.rebuilds >= 3  # the lists were rebuilt (re-binned) several times
    for get in ("positions", "velocities", "angular_velocities", "forces", "torques", "wall_history"):
        assert np.array_equal(getattr(a, get)(), getattr(b, get)()), get
    ha, hb = a.contact_history(), b.contact_history()
    assert ha.keys() == hb.keys() and all(np.array_equal(ha[k], hb[k]) for k in ha)
