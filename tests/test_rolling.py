"""Rolling resistance (pyclog.core.law.rolling_resistance, clkernels/hertz_mindlin.h): an elastic-plastic
spring on the relative rolling, capped at mu_r R* |F_n|, compiled only when a material has
rolling_friction > 0.

Against theory, for a sphere of radius R on a plane (R* = R, F_n = m g cos theta), rolling without
slip (friction mu = 0.5, far above what rolling needs) once the spring is fully mobilised:

* on a flat plane the constant resisting torque mu_r R m g decelerates the rolling sphere at
  a = 5/7 mu_r g (I = 2/5 m R^2), so a sphere launched rolling at v0 stops after 7 v0^2 / (10 mu_r g);
* on an incline of angle theta the sphere is held while tan theta <= mu_r (the torque of the static
  friction force m g sin theta R that holds it must not exceed mu_r R m g cos theta) and rolls down
  at a = 5/7 g (sin theta - mu_r cos theta) above.

The only departure from the ideal is the spring's mobilisation, an angle mu_r |F_n| / (k_t R) of
order 1e-6 rad here, and the impact of the release: 1% covers both in every precision (measured:
2e-5 of the distance in float64). A pile's angle of repose grows with mu_r (slow test).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyclog import Cylinder, Material, ParameterError, Plane, Scene, Simulation
from pyclog.core.features import Features
from pyclog.core.materials import effective_young
from pyclog.core.reference import ReferenceSimulation

R = 0.5e-3
G = 9.81


def resting_sphere(mu_r, gravity=(0.0, 0.0, -G), v0=0.0, **material):
    """One sphere resting on the plane z = 0 at its static Hertz overlap, rolling at v0 along x."""
    mat = Material(young=70e6, friction=0.5, restitution=0.5, rolling_friction=mu_r, **material)
    m = mat.density * 4.0 / 3.0 * math.pi * R**3
    g_n = -gravity[2]
    overlap = (3.0 * m * g_n / (4.0 * effective_young(mat, mat) * math.sqrt(R))) ** (2.0 / 3.0)
    return Scene(positions=[[0.0, 0.0, R - overlap]], radii=R, materials=(mat,), velocities=[[v0, 0, 0]],
                 angular_velocities=[[0, v0 / R, 0]], walls=(Plane(),), dt=2e-6, gravity=gravity)


def test_rolling_friction_compiles_in_only_when_a_material_has_it():
    assert Features.of(resting_sphere(0.1)).rolling
    assert not Features.of(resting_sphere(0.0)).rolling
    with pytest.raises(ParameterError, match="rolling_friction"):
        Material(rolling_friction=1.5)
    with pytest.raises(ParameterError, match="needs friction > 0"):
        Scene(positions=[[0, 0, 0]], radii=R, materials=(Material(friction=0.0, rolling_friction=0.1),))


@pytest.mark.parametrize("mu_r", [0.05, 0.2])
def test_a_rolling_sphere_stops_where_theory_says(device, precision, mu_r):
    v0 = 0.05
    sim = Simulation(resting_sphere(mu_r, v0=v0), device=device, precision=precision)
    x, v = [], []
    while not v or v[-1] > 0:
        sim.step(50)
        x.append(sim.positions()[0, 0])
        v.append(sim.velocities()[0, 0])
        assert len(v) < 5000, "the sphere never stopped"
    # the stop lies between the last two samples (50 steps = 1e-4 s, < 1e-5 of the distance)
    expected = 7.0 * v0**2 / (10.0 * mu_r * G)
    assert x[-1] == pytest.approx(expected, rel=1e-2)
    spin_stop = sim.angular_velocities()[0, 1] * R
    assert abs(spin_stop) < 0.02 * v0  # it rolled, it did not slide: the spin stopped with it


@pytest.mark.parametrize("ratio", [0.8, 1.25])
def test_a_sphere_on_an_incline_starts_to_roll_above_tan_theta_equal_mu_r(device, ratio):
    mu_r = 0.1
    theta = math.atan(ratio * mu_r)
    gravity = (G * math.sin(theta), 0.0, -G * math.cos(theta))  # the plane tilted by theta about y
    sim = Simulation(resting_sphere(mu_r, gravity=gravity), device=device, precision="float64")
    sim.step(5000)  # 0.01 s: the release transient
    x1, v1 = sim.positions()[0, 0], sim.velocities()[0, 0]
    sim.step(20000)  # 0.04 s more
    x2, v2 = sim.positions()[0, 0], sim.velocities()[0, 0]
    if ratio < 1:
        assert abs(x2 - x1) < 1e-3 * R and abs(v2) < 1e-4  # held: the spring alone keeps it
    else:
        a = 5.0 / 7.0 * G * (math.sin(theta) - mu_r * math.cos(theta))
        assert (v2 - v1) / 0.04 == pytest.approx(a, rel=1e-2)


def test_the_kernels_roll_as_the_reference_does(device, precision, dense_cluster, state_errors):
    """A dense cluster with two materials of different rolling friction, spinning, against the float64
    reference: forces, torques, spins and both springs (tolerances as test_features states them)."""
    rng = np.random.default_rng(5)
    walls = (Plane(point=(0, 0, -4 * R)), Cylinder(radius=6 * R, z_low=-4 * R, z_high=4 * R))
    x, r = dense_cluster(rng, 60, radius=R, walls=walls)
    n = len(r)
    materials = (Material(young=70e6, restitution=0.6, friction=0.4, rolling_friction=0.3),
                 Material("b", young=120e6, restitution=0.8, friction=0.3, rolling_friction=0.05))
    scene = Scene(positions=x, radii=r, materials=materials, material=rng.integers(0, 2, n),
                  velocities=rng.normal(0, 0.05, (n, 3)), angular_velocities=rng.normal(0, 200, (n, 3)),
                  walls=walls, dt=2e-6)
    sim = Simulation(scene, device=device, precision=precision)
    ref = ReferenceSimulation(scene)
    sim.step(40)
    ref.step(40)
    err = state_errors(sim, ref, R)
    tol = {"float64": 1e-9, "mixed": 2e-3, "float32": 2e-3}[precision]
    for key in ("F", "T", "V", "U"):
        assert err[key] < tol, (key, err)
    pairs, walls_m = sim.term_history("rolling")
    assert pairs and np.any(walls_m)  # the springs are loaded
    scale = max(float(np.abs(v).max()) for v in ref.term_history["rolling"].values())
    common = [k for k in pairs if k in ref.term_history["rolling"]]
    assert len(common) >= 0.9 * len(ref.term_history["rolling"])
    worst = max(float(np.abs(pairs[k] - ref.term_history["rolling"][k]).max()) for k in common) / scale
    assert worst < tol
    for (i, j), m in pairs.items():  # each pair's two sides hold exactly opposite springs
        if (j, i) in pairs:
            assert np.array_equal(pairs[(j, i)], -m)


def repose_ratio(device, mu_r) -> float:
    """Height over radius of the heap left by a column of 300 grains released on a rough floor."""
    rng = np.random.default_rng(3)
    mat = Material(young=7e6, friction=0.5, restitution=0.3, rolling_friction=mu_r)
    side = 4
    layers = 300 // (side * side) + 1
    grid = np.array([(i, j, k) for k in range(layers) for i in range(side) for j in range(side)])[:300]
    x = (grid - [side / 2 - 0.5, side / 2 - 0.5, 0]) * 2.05 * R + [0, 0, 1.1 * R]
    x[:, :2] += rng.uniform(-0.02 * R, 0.02 * R, (len(x), 2))
    scene = Scene(positions=x, radii=R, materials=(mat,), walls=(Plane(),), dt=1e-5, gravity=(0, 0, -G))
    sim = Simulation(scene, device=device, precision="float64")
    sim.step(60000)  # 0.6 s: the column collapses and comes to rest
    p = sim.positions()
    rho = np.hypot(p[:, 0] - p[:, 0].mean(), p[:, 1] - p[:, 1].mean())
    return (p[:, 2].max() + R) / np.quantile(rho, 0.95)


@pytest.mark.slow
def test_a_piles_angle_of_repose_grows_with_rolling_friction(device):
    low, mid, high = (repose_ratio(device, mu_r) for mu_r in (0.0, 0.1, 0.4))
    assert low < mid < high and high > 1.3 * low, (low, mid, high)


def test_the_rolling_springs_follow_reorders_and_checkpoints_bitwise(device):
    """The tiny hopper's fill with rolling friction: an engine that reorders at every build, and one
    restored from its checkpoint after 1000 steps (reordering or not), step on bitwise as the engine
    that never reorders: the rolling spring travels with its contact as u_t does."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from tiny_hopper import tiny

    from pyclog.hopper.fill import build_scene

    scene = build_scene(tiny(**{"material.rolling_friction": 0.2}), [1, 2])
    assert Features.of(scene).rolling

    def state(sim):
        pairs, walls = sim.term_history("rolling")
        return (sim.positions(), sim.angular_velocities(), sim.torques(), walls,
                sorted((k, tuple(v)) for k, v in pairs.items()))

    plain = Simulation(scene, device=device, reorder_every=0)
    plain.step(2000)
    want = state(plain)
    assert want[4] and np.any(want[3])
    shuffled = Simulation(scene, device=device, reorder_every=1)
    shuffled.step(1000)
    assert shuffled.reorders > 1
    saved = shuffled.checkpoint_state()
    shuffled.step(1000)
    runs = [shuffled]
    for every in (1, 0):
        other = Simulation(scene, device=device, reorder_every=every)
        other.restore_state(saved)
        other.step(1000)
        runs.append(other)
    for sim in runs:
        got = state(sim)
        for a, b in zip(got[:4], want[:4], strict=True):
            assert np.array_equal(a, b)
        assert got[4] == want[4]
