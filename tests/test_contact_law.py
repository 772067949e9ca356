"""The Hertz-Mindlin contact law of the kernels: static Hertz forces, exact antisymmetry, and agreement
with the float64 NumPy reference (pyclog.core.reference) on dense random configurations with every wall kind.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from pyclog import Annulus, Cone, Cylinder, Material, Plane, Scene, Simulation
from pyclog.core.materials import effective_young
from pyclog.core.reference import ReferenceSimulation
from pyclog.core.walls import pack_walls, reference_wall_contact

R = 0.5e-3
GLASS = Material()
# unit roundoff of the contact arithmetic ("mixed": float32 contacts on float64 positions)
EPS = {"float64": float(np.finfo(np.float64).eps), "float32": float(np.finfo(np.float32).eps),
       "mixed": float(np.finfo(np.float32).eps)}

# Overlaps of the static tests, as fractions of R. float32 stops at 1e-6: below ~2e-7 R the overlap is
# below one float32 ulp of the centre distance 2R and cannot be represented at all. "mixed" computes
# delta from float64 positions and only then rounds it to float32, so it reaches the float64 range.
OVERLAPS = {"float64": [1e-9, 1e-7, 1e-5, 1e-3, 1e-1], "float32": [1e-6, 1e-5, 1e-4, 1e-3, 1e-1],
            "mixed": [1e-9, 1e-7, 1e-5, 1e-3, 1e-1]}

# In the static tests the overlap the kernel sees is exact: the centres lie on a coordinate axis, so
# |r_ij| = sqrt(d^2) = d exactly, and R_i + R_j - d (or R - z for a plane) is exact by Sterbenz's lemma.
# The expected force is computed from the same device-precision inputs, so the only error is the
# rounding of the ~10 operations of the force (and of Y*, R* in the pair table): 40 ulps is ample
# ("mixed": the float32 ulps of delta, R* and the force). The reference runs float64: its tolerance is
# float64's.
STATIC_RTOL = {p: 40 * e for p, e in EPS.items()}


def as_device(precision, value):
    """a position or radius as the device stores it, back in float64 (exactly); float64 in "mixed"."""
    return float(np.float32(value)) if precision == "float32" else float(value)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_static_hertz_sphere_sphere(backend, hertz_force, axis):
    """On every backend (the NumPy reference, each device x precision): F = 4/3 Y* sqrt(R*) delta^3/2."""
    precision = backend.precision
    young_eff = effective_young(GLASS, GLASS)
    for frac in OVERLAPS[precision]:
        d = as_device(precision, 2 * R - frac * R)
        pos = np.zeros((2, 3))
        pos[1, axis] = d
        sim = backend.simulation(Scene(positions=pos, radii=R, gravity=(0, 0, 0), dt=1e-8))
        r = as_device(precision, R)
        delta = 2 * r - d  # exact: both are device-precision numbers within a factor 2
        expected = hertz_force(young_eff, r / 2, delta)
        f = sim.forces()
        assert f[0, axis] == pytest.approx(-expected, rel=STATIC_RTOL[precision]), frac
        assert f[1, axis] == pytest.approx(expected, rel=STATIC_RTOL[precision]), frac
        others = [k for k in range(3) if k != axis]
        assert np.all(f[:, others] == 0.0)  # n is exactly along the axis: no other component
        assert np.all(sim.torques() == 0.0)  # no tangential motion: no torque


@pytest.mark.parametrize("normal", [(0, 0, 1), (0, 0, -1), (1, 0, 0), (0, -1, 0)])
def test_static_hertz_sphere_plane(backend, hertz_force, normal):
    """A wall is a sphere of infinite radius and mass: R* = R, Y* of grain and wall material (every backend)."""
    precision = backend.precision
    young_eff = effective_young(GLASS, GLASS)
    nvec = np.array(normal, float)
    for frac in OVERLAPS[precision]:
        h = as_device(precision, R - frac * R)
        sim = backend.simulation(Scene(positions=[nvec * h], radii=R, walls=(Plane(normal=normal),),
                                       gravity=(0, 0, 0), dt=1e-8))
        delta = as_device(precision, R) - h  # exact (Sterbenz)
        expected = hertz_force(young_eff, as_device(precision, R), delta) * nvec
        f = sim.forces()[0]
        np.testing.assert_allclose(f, expected, rtol=STATIC_RTOL[precision], atol=0)


def test_exact_antisymmetry(device, precision):
    """hertz_mindlin.h promises that swapping i and j gives exactly the opposite force and u_t.

    Two grains of different sizes and materials, with random velocities and spins, stay in contact for
    a few steps; at every step F_0 == -F_1 and u_01 == -u_10 bit for bit.
    """
    ma = Material("a", young=7e7, restitution=0.5, friction=0.3)
    mb = Material("b", density=2000.0, young=1.2e8, poisson=0.3, restitution=0.8, friction=0.5)
    rng = np.random.default_rng(5)
    failures = []
    for trial in range(10):
        r = R * rng.uniform(0.8, 1.2, 2)
        n = rng.normal(size=3)
        n /= np.linalg.norm(n)
        x = np.repeat(rng.normal(0.0, R, (1, 3)), 2, axis=0)
        x[1] += n * (r.sum() * 0.97)
        scene = Scene(positions=x, radii=r, materials=(ma, mb), material=[0, 1],
                      velocities=rng.normal(0, 0.05, (2, 3)), angular_velocities=rng.normal(0, 100, (2, 3)),
                      gravity=(0, 0, 0), dt=2e-6)
        sim = Simulation(scene, device=device, precision=precision)
        for _ in range(6):
            f = sim.forces()
            count, _, shear = sim.neighbour_lists()
            assert count.tolist() == [1, 1]
            assert np.any(f[0] != 0)
            if not (np.array_equal(f[0], -f[1]) and np.array_equal(shear[0, 0], -shear[1, 0])):
                failures.append((trial, sim.step_count, (f[0] + f[1]).tolist(), (shear[0, 0] + shear[1, 0]).tolist()))
            sim.step(1)
    assert not failures, f"F_0 + F_1 or u_01 + u_10 not exactly 0 (trial, step, F sum, u sum): {failures[:4]}"


# ---- kernels vs reference on dense random configurations -----------------------------------------
MAT_A = Material("soft_a", density=2500.0, young=7e7, poisson=0.25, restitution=0.5, friction=0.3)
MAT_B = Material("soft_b", density=2000.0, young=1.2e8, poisson=0.3, restitution=0.8, friction=0.5)

# Grains lie on both sides of the sheets, so every free end has its edge on (a grain sliding past an
# end whose edge is off would meet the face suddenly and deeply).
WALL_SETS = {
    "none": (),
    "plane": (Plane(point=(0, 0, -2 * R), normal=(0.2, 0.1, 1.0), material=1),),
    # an outlet hole of radius 1.5 R (inner edge on) and an outer edge, so both rims make edge contacts
    "annulus": (Annulus(z=-R, r_inner=1.5 * R, r_outer=5 * R, outer_edge=True),),
    "cylinder": (Cylinder(radius=4 * R, z_low=-3 * R, z_high=2 * R, lower_edge=True, upper_edge=True),),
    "cone": (Cone(r_low=1.5 * R, z_low=-4 * R, r_high=5 * R, z_high=2 * R, upper_edge=True, material=1),),
}
WALL_SETS["all"] = sum(WALL_SETS.values(), ())

# float64: kernels and reference do the same operations in the same order, up to the compiler's
# freedom (fused multiply-adds, sqrt); over 10 steps of a dense, expanding cluster the differences stay
# at rounding, ~1e-14..1e-13 of the largest value (measured <= 4.5e-13 over 5 seeds x 6 wall sets, the
# worst from contacts that open during the run, where delta -> 0 amplifies rounding by |x| / delta),
# so 1e-12 relative.
# float32: every position is rounded to eps32 |x| (|x| <= ~7 R here) at every step, i.e. the overlaps carry
# a relative error eps32 |x| / delta: ~4e-6 at the largest overlaps (0.1 R), but ~4e-4 for the contacts
# that open or form during the run (delta ~ 1e-3 R), whose damping forces (gamma ~ delta^(1/4)) are
# still a sizeable part of the largest force. Measured worst over 5 seeds x 6 wall sets after 10 steps:
# forces 7.6e-5, velocities 4.4e-5, torques 1.0e-4, spins 2.7e-4, histories 2.3e-4: tolerance 5e-4.
# mixed: positions, walls and overlaps in float64, so no cancellation; the contact arithmetic and the
# velocities carry float32 rounding, a few eps32 per step: measured <= 2.7e-6 (same 30 configurations),
# tolerance 1e-5.
# Positions are compared in units of R: float64 1e-12 R; float32 gains ~eps32 |x| ~ 4e-7 R per step
# plus the initial rounding, measured <= 2.3e-6 R after 10 steps: tolerance 1e-5 R; mixed: only the
# float32 velocities (dt v to eps32), measured <= 6.3e-9 R: tolerance 5e-8 R.
REF_TOL = {"float64": 1e-12, "float32": 5e-4, "mixed": 1e-5}
REF_TOL_X = {"float64": 1e-12, "float32": 1e-5, "mixed": 5e-8}


def wall_contacts(scene):
    """(face contacts, edge contacts) of the grains with the walls (planes count as faces)."""
    reals, ints = pack_walls(list(scene.walls), len(scene.materials))
    on = np.ones(len(scene.walls), bool)
    faces = edges = 0
    for x, r in zip(scene.positions, scene.radii, strict=True):
        for k, w in enumerate(scene.walls):
            if reference_wall_contact(reals[k], ints[k], on, x, r) is None:
                continue
            rho = math.hypot(x[0], x[1])
            if isinstance(w, Plane):
                edge = False
            elif isinstance(w, Annulus):
                edge = rho < w.r_inner or rho > w.r_outer
            elif isinstance(w, Cylinder):
                edge = x[2] < w.z_low or x[2] > w.z_high
            else:
                ar, az = w.r_high - w.r_low, w.z_high - w.z_low
                t = ((rho - w.r_low) * ar + (x[2] - w.z_low) * az) / (ar * ar + az * az)
                edge = t < 0 or t > 1
            edges += edge
            faces += not edge
    return faces, edges


def dense_scene(dense_cluster, walls, seed=7, n=100):
    rng = np.random.default_rng(seed)
    x, r = dense_cluster(rng, n, radius=R, walls=walls, n_materials=2)
    n = len(r)
    scene = Scene(positions=x, radii=r, materials=(MAT_A, MAT_B), material=rng.integers(0, 2, n),
                  velocities=rng.normal(0, 0.05, (n, 3)), angular_velocities=rng.normal(0, 100, (n, 3)),
                  walls=walls, dt=1e-6)
    return scene.replace(dt=0.1 * scene.rayleigh_time)


@pytest.mark.parametrize("walls", list(WALL_SETS))
def test_dense_cluster_matches_reference(device, precision, dense_cluster, state_errors, measurements, walls):
    scene = dense_scene(dense_cluster, WALL_SETS[walls])
    sim = Simulation(scene, device=device, precision=precision)
    ref = ReferenceSimulation(scene)
    n_contacts = sum(1 for i, j in ref.history if i < j)
    assert n_contacts >= 0.25 * scene.n_grains  # dense: many grain-grain contacts
    faces, edges = wall_contacts(scene)
    if walls != "none":
        assert faces >= 3, "the scene must exercise face contacts with its walls"
    if walls in ("annulus", "cylinder", "cone", "all"):
        assert edges >= 1, "the scene must exercise edge contacts"
    tol, tol_x = REF_TOL[precision], REF_TOL_X[precision]
    # at start-up (dt_shear = 0) only forces and torques are meaningful to compare
    err0 = state_errors(sim, ref, R)
    assert err0["F"] < tol and err0["T"] < tol, err0
    worst = {}
    for _ in range(2):
        sim.step(5)
        ref.step(5)
        err = state_errors(sim, ref, R)
        for k, v in err.items():
            worst[k] = max(worst.get(k, 0), v)
        assert err["K"] == 0, "kernel and reference disagree on which contacts carry a history"
        assert err["X"] < tol_x, err
        for key in ("F", "T", "V", "W", "U", "UW"):
            assert err[key] < tol, (key, err)
    measurements.add("kernel vs reference on dense clusters, worst relative difference over 10 steps",
                     f"walls={walls:8s} {precision}: {scene.n_grains} grains, {n_contacts} contacts: "
                     + " ".join(f"{k}={v:.1e}" for k, v in worst.items() if k != "K"))


def test_glass_cluster_matches_reference_float64(device, dense_cluster, state_errors):
    """The paper's glass (70 GPa) at a tenth of its Rayleigh time, float64 only: with 1000 x stiffer
    contacts the forces are 1000 x larger, but relative agreement must stay at rounding (1e-12)."""
    if not device.double_fp_config:
        pytest.skip("no fp64")
    rng = np.random.default_rng(11)
    x, r = dense_cluster(rng, 60, radius=R, max_overlap=0.01)
    n = len(r)
    scene = Scene(positions=x, radii=r, velocities=rng.normal(0, 0.05, (n, 3)),
                  angular_velocities=rng.normal(0, 100, (n, 3)), dt=5e-8)
    sim, ref = Simulation(scene, device=device, precision="float64"), ReferenceSimulation(scene)
    sim.step(10)
    ref.step(10)
    err = state_errors(sim, ref, R)
    assert err["K"] == 0
    for key in ("F", "T", "V", "W", "U", "X"):
        assert err[key] < 1e-12, (key, err)


def test_wall_switched_off_matches_reference(device, precision, dense_cluster, state_errors):
    """Switching a wall off mid-run (set_wall) acts like the reference with that wall off."""
    scene = dense_scene(dense_cluster, WALL_SETS["all"], seed=3)
    sim, ref = Simulation(scene, device=device, precision=precision), ReferenceSimulation(scene)
    sim.step(4)
    ref.step(4)
    sim.set_wall(2, False)  # the cylinder
    ref.wall_on[:, 2] = False
    sim.step(6)
    ref.step(6)
    err = state_errors(sim, ref, R)
    assert not np.any(sim.wall_history()[:, 2])  # no history on a switched-off wall
    for key in ("F", "T", "V", "W", "U", "UW"):
        assert err[key] < REF_TOL[precision], (key, err)
    assert err["X"] < REF_TOL_X[precision]
