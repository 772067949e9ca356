"""Simulation.contacts(): each contact's forces rebuilt on the host agree with the device's totals."""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Plane, Scene, Simulation
from pyclog.core.reference import ReferenceSimulation
from pyclog.errors import ParameterError

R = 0.5e-3


def cluster_scene(n_replicas=2):
    """27 grains per replica on a slightly compressed 3x3x3 lattice in a corner of two planes, with random
    velocities and spins, so that after a few hundred steps contacts stick, slide, and touch walls."""
    rng = np.random.default_rng(3)
    g = np.arange(3) * 2 * R * (1 - 2e-4)
    lattice = np.array([[a, b, c] for a in g for b in g for c in g]) + R * (1 - 1e-4)
    pos = np.concatenate([lattice + rng.normal(0, 1e-7, lattice.shape) for _ in range(n_replicas)])
    n = len(pos)
    return Scene(positions=pos, radii=R, velocities=rng.normal(0, 0.05, (n, 3)),
                 angular_velocities=rng.normal(0, 200, (n, 3)), replica=np.repeat(np.arange(n_replicas), 27),
                 walls=(Plane(point=(0, 0, 0)), Plane(point=(0, 0, 0), normal=(1, 0, 0))), dt=2e-8)


# Tolerances: float64 rebuilds the kernel's arithmetic to ~1e-13 of the largest force (measured 6e-13);
# mixed computes delta in float64 like the host and the force in float32: 1e-6 (measured 1.2e-7);
# float32's overlaps lose eps32 |x| / delta ~ 1e-7 x 2.5e-3 m / 2e-7 m = 1.5e-3 of their digits to
# cancellation on the device, which the host (float64 on the same positions) does not: 3e-3.
TOL = {"float64": 1e-11, "mixed": 1e-6, "float32": 3e-3}


@pytest.mark.filterwarnings("ignore::pyclog.errors.PrecisionWarning")  # float32's resting overlaps: known
def test_contacts_sum_to_the_device_forces(device, precision):
    sim = Simulation(cluster_scene(), device=device, precision=precision)
    sim.step(200)
    c = sim.contacts()
    n = sim.n
    assert len(c) > 40 and c.slides.any() and (~c.slides).any() and (c.wall >= 0).any()
    f = np.zeros((n, 3))
    np.add.at(f, c.grain, c.force)
    pair = c.other >= 0
    np.add.at(f, c.other[pair], -c.force[pair])
    # torques: about each centre, (contact point - centre) x force; the partner's lever is a_j along n
    x = sim.positions()
    t = np.zeros((n, 3))
    np.add.at(t, c.grain, np.cross(c.point - x[c.grain], c.tangential_force))
    lever_j = (sim.scene.radii[c.other[pair]] - 0.5 * c.overlap[pair])[:, None]
    np.add.at(t, c.other[pair], np.cross(lever_j * c.normal[pair], -c.tangential_force[pair]))
    fd, td = sim.forces(), sim.torques()
    tol = TOL[precision]
    np.testing.assert_allclose(f, fd, rtol=0, atol=tol * np.abs(fd).max())
    np.testing.assert_allclose(t, td, rtol=0, atol=tol * np.abs(td).max())
    # Coulomb, as reported
    ft, fn = np.linalg.norm(c.tangential_force, axis=1), np.linalg.norm(c.normal_force, axis=1)
    # (the host's F_n and the kernel's u_t: to the precision's tolerance above)
    assert np.all(ft <= 0.2 * fn * (1 + tol) + tol * fn.max())
    np.testing.assert_allclose(ft[c.slides], 0.2 * fn[c.slides], rtol=tol, atol=tol * fn.max())
    # geometry: the contact point is a_i from the centre of i, against the normal
    np.testing.assert_allclose(np.linalg.norm(c.normal, axis=1), 1.0, rtol=1e-12)
    a_i = sim.scene.radii[c.grain] - 0.5 * c.overlap
    np.testing.assert_allclose(c.point, x[c.grain] - a_i[:, None] * c.normal, rtol=0, atol=1e-15)


def test_contacts_match_the_reference_pairs(device):
    """The same pairs as the float64 reference finds, and each grain's total force equals the
    reference's after the same steps (1e-10: the two integrate identically in float64)."""
    scene = cluster_scene(1)
    sim, ref = Simulation(scene, device=device, precision="float64"), ReferenceSimulation(scene)
    sim.step(100)
    ref.step(100)
    c = sim.contacts()
    pairs = sorted((int(i), int(j)) for i, j in zip(c.grain[c.other >= 0], c.other[c.other >= 0], strict=True))
    assert pairs == ref.pairs()
    f = np.zeros((sim.n, 3))
    np.add.at(f, c.grain, c.force)
    np.add.at(f, c.other[c.other >= 0], -c.force[c.other >= 0])
    np.testing.assert_allclose(f, ref.f, rtol=0, atol=1e-10 * np.abs(ref.f).max())


def test_contacts_of_one_replica(device):
    sim = Simulation(cluster_scene(2), device=device, precision="float64")
    sim.step(50)
    both, first, second = sim.contacts(), sim.contacts(0), sim.contacts(1)
    assert len(first) + len(second) == len(both)
    assert set(first.replica) == {0} and set(second.replica) == {1}
    # the replicas start from different random states but the same lattice: both have contacts
    assert len(first) and len(second)
    with pytest.raises(ParameterError, match="replica"):
        sim.contacts(2)


def test_no_contacts_when_apart(device):
    sim = Simulation(Scene(positions=[[0, 0, 0], [3 * R, 0, 0]], radii=R, gravity=(0, 0, 0), dt=1e-8), device=device)
    c = sim.contacts()
    assert len(c) == 0 and c.force.shape == (0, 3)
