"""Momentum conservation in free space: a colliding, frictional cloud without walls or gravity.

Velocity Verlet with pairwise forces F_ij = -F_ji conserves the total linear momentum exactly (in
exact arithmetic), and also the total angular momentum L = sum(m x cross v) + sum(I w), I = 2/5 m R^2:
each kick adds dt/2 (sum x_i cross F_i + sum T_i) at one set of positions, and for a pair this is
r_ij cross F_t + (a_i + a_j) F_t cross n = 0 because the levers a = R - delta/2 add up to |r_ij|.
So both are conserved to rounding.
"""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Material, Scene, Simulation
from pyclog.core.constants import SPHERE_INERTIA

R = 0.5e-3


def cloud(rng, n=60):
    """Non-overlapping grains (radii 0.8-1.2 R) in a ball about the origin, converging on its centre
    with random spins, so that they collide many times, with friction, within a few hundred steps."""
    pos, rad = [], []
    while len(pos) < n:
        p = rng.uniform(-6 * R, 6 * R, 3)
        r = R * rng.uniform(0.8, 1.2)
        if np.linalg.norm(p) < 6 * R and all(np.linalg.norm(p - q) > r + s for q, s in zip(pos, rad, strict=True)):
            pos.append(p)
            rad.append(r)
    x = np.array(pos)
    v = -x / (6 * R) * 1.5 + rng.normal(0, 0.1, x.shape)
    return x, np.array(rad), v, rng.normal(0, 300, x.shape)


def momenta(sim):
    m, r = sim.scene.masses, sim.scene.radii
    x, v, w = sim.positions(), sim.velocities(), sim.angular_velocities()
    p = (m[:, None] * v).sum(axis=0)
    orbital = np.cross(x, m[:, None] * v)
    spin = (SPHERE_INERTIA * m * r**2)[:, None] * w
    p_scale = (m * np.linalg.norm(v, axis=1)).sum()
    l_scale = np.linalg.norm(orbital, axis=1).sum() + np.linalg.norm(spin, axis=1).sum()
    return p, orbital.sum(axis=0) + spin.sum(axis=0), p_scale, l_scale


# Tolerances, relative to sum m|v| and sum(|m x cross v| + |I w|): every step rounds each velocity to
# eps |v| and each position to eps |x|, so over K steps the sums drift like a random walk,
# ~sqrt(K N) eps relative at most. float64 (K = 1000, N = 60): ~2e-14, tolerance 1e-12.
# float32 (and mixed, whose velocities are float32): ~1e-5, tolerance 1e-4. Measured: see the summary.
TOL = {"float64": 1e-12, "float32": 1e-4, "mixed": 1e-4}


def test_linear_and_angular_momentum_conserved(device, precision, measurements):
    rng = np.random.default_rng(4)
    x, r, v, w = cloud(rng)
    materials = (Material(young=70e6, restitution=0.5, friction=0.5),
                 Material("b", young=120e6, density=2000.0, poisson=0.3, restitution=0.7, friction=0.3))
    scene = Scene(positions=x, radii=r, velocities=v, angular_velocities=w, materials=materials,
                  material=rng.integers(0, 2, len(r)), gravity=(0, 0, 0), dt=2e-6)
    sim = Simulation(scene, device=device, precision=precision)
    p0, l0, p_scale, l_scale = momenta(sim)
    e0 = sim.kinetic_energy()
    worst_p = worst_l = 0.0
    pairs = set()
    for _ in range(100):
        sim.step(10)
        pairs |= {k for k in sim.contact_history() if k[0] < k[1]}
        p, L, _, _ = momenta(sim)
        worst_p = max(worst_p, np.abs(p - p0).max() / p_scale)
        worst_l = max(worst_l, np.abs(L - l0).max() / l_scale)
    # the test means something only if the grains collided, with friction, many times
    assert len(pairs) >= 50
    assert sim.kinetic_energy() < 0.9 * e0
    assert np.abs(sim.torques()).max() > 0 or np.abs(sim.angular_velocities() - w).max() > 1.0
    measurements.add("momentum conservation, colliding frictional cloud, 1000 steps (relative drift)",
                     f"{precision}: {len(pairs)} pairs touched; linear {worst_p:.1e}, angular {worst_l:.1e}, "
                     f"KE {sim.kinetic_energy() / e0:.2f} of initial")
    assert worst_p < TOL[precision]
    assert worst_l < TOL[precision]


def test_imposed_velocities_and_spins_are_what_the_next_steps_integrate(device, precision):
    """Simulation.set_velocities between steps: a free grain (no gravity, no contact) then moves by
    exactly v t and keeps its spin (float64: to rounding of the sum of 100 steps, 1e-12 relative;
    float32/mixed: 1e-5, the float32 velocity). Bad shapes and non-finite values are refused."""
    from pyclog import ParameterError

    m = Material(friction=0.3)
    scene = Scene(positions=[[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]], radii=0.5e-3, materials=(m,), gravity=(0, 0, 0),
                  dt=1e-7)
    sim = Simulation(scene, device=device, precision=precision)
    sim.step(3)
    v = np.array([[0.1, -0.2, 0.3], [0.0, 0.0, 0.0]])
    w = np.array([[0.0, 0.0, 0.0], [5.0, 0.0, -2.0]])
    x0 = sim.positions()
    sim.set_velocities(v, w)
    sim.step(100)
    tol = 1e-12 if precision == "float64" else 1e-5
    np.testing.assert_allclose(sim.positions() - x0, v * 100 * scene.dt, rtol=tol, atol=1e-16)
    np.testing.assert_allclose(sim.velocities(), v, rtol=tol)
    np.testing.assert_allclose(sim.angular_velocities(), w, rtol=tol)
    with pytest.raises(ParameterError, match="velocities"):
        sim.set_velocities([[0, 0, 0]])
    with pytest.raises(ParameterError, match="angular_velocities"):
        sim.set_velocities(angular_velocities=[[np.nan, 0, 0], [0, 0, 0]])
