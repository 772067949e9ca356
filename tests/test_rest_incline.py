"""A sphere at rest on a plane (Hertz static overlap) and on an incline (rolling and sliding)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyclog import Material, Plane, Scene, Simulation
from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY as G

R = 0.5e-3


def static_overlap(material, load):
    """Hertz overlap under a load: (F / (4/3 Y* sqrt(R)))^(2/3), R* = R for a wall."""
    return (load / (4.0 / 3.0 * mat.effective_young(material, material) * math.sqrt(R))) ** (2.0 / 3.0)


# The plane passes through z = -R, so the grain's centre rests near the origin, where float32 keeps
# the most digits of its position. (With the centre at z ~ R instead, a float32 grain freezes: once
# the step v dt falls below half an ulp of z the position stops changing, and the grain "rests" with
# a constant phantom velocity whose damping force makes up for a wrong overlap: -1.8% of the static
# overlap at E = 70 MPa, z = R; see the report.)
# Tolerances: float64 settles to ~1e-9 of the static overlap (measured 3e-11 soft, 2e-9 glass), so
# 1e-6; float32 resolves delta = R - (z + R) only to one ulp of R (6e-11 m = 1.1e-3 of the 5.1e-8 m
# overlap at 70 MPa), measured 3.9e-4, so 3e-3. "At rest": |v| below 1e-6 (float64) or 1e-3 (float32,
# the same quantisation) of sqrt(g delta), the speed scale of the contact oscillation.
# mixed (float64 positions and overlap, float32 force): the equilibrium is found to a few eps32,
# measured 6e-8 (soft) and 2e-8 (glass): 1e-6 for both overlap and speed.
REST_TOL = {"float64": 1e-6, "float32": 3e-3, "mixed": 1e-6}
REST_SPEED = {"float64": 1e-6, "float32": 1e-3, "mixed": 1e-6}


@pytest.mark.parametrize("young, dt, gap, steps", [
    (70e6, 2e-6, 0.02 * R, 4000),  # soft: drops 10 um, settled after ~2000 steps
    (70e9, 1e-7, 0.001 * R, 8000),  # the paper's glass, float64 only: settled after ~6000 steps
], ids=["soft", "glass"])
def test_sphere_comes_to_rest_at_hertz_overlap(device, precision, young, dt, gap, steps):
    if young > 1e9 and precision == "float32":
        pytest.skip("glass at rest needs float64 positions: its 5e-10 m overlap is 1e-6 of R, ~10 float32 ulps "
                    "of R (measured: 3% off)")
    material = Material(young=young, restitution=0.1)
    scene = Scene(positions=[[0.0, 0.0, gap]], radii=R, materials=(material,),
                  walls=(Plane(point=(0.0, 0.0, -R)),), dt=dt)
    sim = Simulation(scene, device=device, precision=precision)
    expected = static_overlap(material, scene.masses[0] * G)
    sim.step(steps)
    z, v = sim.positions()[0, 2], sim.velocities()[0]
    overlap = R - (z + R)
    assert overlap == pytest.approx(expected, rel=REST_TOL[precision])
    assert np.linalg.norm(v) < REST_SPEED[precision] * math.sqrt(G * expected)
    assert sim.forces()[0, 2] == pytest.approx(scene.masses[0] * G, rel=REST_TOL[precision])


ALPHA = math.radians(20.0)
# rolling needs mu >= 2/7 tan(alpha) = 0.104: mu = 0.5 rolls, mu = 0.05 slides.


def incline_run(device, precision, friction, steps=2500, dt=2e-6):
    """A soft sphere released at rest on a 20 deg incline through the origin region; returns the times,
    the downhill speeds, the rolling speeds omega x (a n) . d (a = R - delta/2, the kernel's lever),
    and the forces on the grain."""
    n = np.array([math.sin(ALPHA), 0.0, math.cos(ALPHA)])
    downhill = np.array([math.cos(ALPHA), 0.0, -math.sin(ALPHA)])
    material = Material(young=70e6, restitution=0.3, friction=friction)
    m = 4.0 / 3.0 * math.pi * R**3 * material.density
    delta = static_overlap(material, m * G * math.cos(ALPHA))
    # start at the static normal overlap, the centre near the origin (float32)
    scene = Scene(positions=[-delta * n], radii=R, materials=(material,),
                  walls=(Plane(point=tuple(-R * n), normal=tuple(n)),), dt=dt)
    sim = Simulation(scene, device=device, precision=precision)
    lever = R - 0.5 * delta
    t, v, roll, forces = [], [], [], []
    for _ in range(steps):
        sim.step(1)
        t.append(sim.time)
        v.append(sim.velocities()[0] @ downhill)
        roll.append(np.cross(sim.angular_velocities()[0], lever * n) @ downhill)
        forces.append(sim.forces()[0])
    return np.array(t), np.array(v), np.array(roll), np.array(forces), n


def acceleration(t, v):
    """Slope of v(t) after the first millisecond (the tangential spring's start-up transient)."""
    keep = t > 1e-3
    return float(np.polyfit(t[keep], v[keep], 1)[0])


# Acceleration tolerance 1e-3: the rigid-sphere results are exact up to O(delta/R) = 1e-4 (the lever
# R - delta/2) and the decaying tangential-spring transient; measured 3e-5 (rolling) and 1e-8 (sliding)
# in both precisions.
def test_rolls_without_slipping_with_enough_friction(device, precision):
    t, v, roll, _forces, _n = incline_run(device, precision, friction=0.5)
    assert acceleration(t, v) == pytest.approx(5.0 / 7.0 * G * math.sin(ALPHA), rel=1e-3)
    late = t > 2e-3
    # omega a = v: the contact point does not slip (to 1e-3 of v; measured 5e-5 with a = R - delta)
    np.testing.assert_allclose(roll[late], v[late], rtol=1e-3)


def test_slides_with_little_friction(device, precision):
    mu = 0.05
    t, v, roll, forces, n = incline_run(device, precision, friction=mu)
    assert acceleration(t, v) == pytest.approx(G * (math.sin(ALPHA) - mu * math.cos(ALPHA)), rel=1e-3)
    late = t > 2e-3
    # it slides: the contact point moves (rolling speed ~0.4 v here, far from v)
    assert np.all(roll[late] < 0.6 * v[late])
    # and the tangential force is at the Coulomb limit mu |F_n| (to rounding: float64 1e-10, float32 1e-5,
    # ~100 ulps of the rescaling f_t * (mu |f_n| / |f_t|) and of the projection on n)
    f_n = forces @ n
    f_t = np.linalg.norm(forces - np.outer(f_n, n), axis=1)
    tol = 1e-10 if precision == "float64" else 1e-5
    np.testing.assert_allclose(f_t[late], mu * np.abs(f_n[late]), rtol=tol)
