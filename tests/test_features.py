"""Build-time features: every combination builds and computes the same physics as the reference, and
a specialised build gives the all-features build's results to rounding."""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pyopencl as cl
import pytest

from pyclog import Annulus, Cone, Cylinder, Material, Plane, Scene, Simulation
from pyclog.core.features import Features
from pyclog.core.reference import ReferenceSimulation
from pyclog.core.tessellate import tessellate
from pyclog.core.walls import SHAPES

R = 0.5e-3
WALLS = (Annulus(z=-R, r_inner=1.5 * R, r_outer=5 * R, outer_edge=True),
         Cylinder(radius=4 * R, z_low=-3 * R, z_high=2 * R, lower_edge=True, upper_edge=True),
         Cone(r_low=1.5 * R, z_low=-4 * R, r_high=5 * R, z_high=2 * R, upper_edge=True),
         Plane(point=(0, 0, -4 * R)),
         tessellate(Cone(r_low=R, z_low=-2 * R, r_high=4.5 * R, z_high=1.5 * R), segments=6))
# as in test_contact_law: float64 agrees with the reference to rounding, float32 to 5e-4 (cancellation
# in the overlaps of contacts that open or form during the run)
TOL = {"float64": 1e-12, "float32": 5e-4, "mixed": 1e-5}


@pytest.fixture(scope="module")
def clusters(dense_cluster):
    rng = np.random.default_rng(31)
    return {True: dense_cluster(rng, 40, radius=R, walls=WALLS), False: dense_cluster(rng, 40, radius=R)}


def scene_for(clusters, friction, damping, attractive, walls, seed=0):
    x, r = clusters[walls]
    rng = np.random.default_rng(seed)
    n = len(r)
    material = Material(young=70e6, restitution=0.5 if damping else 1.0, friction=0.3 if friction else 0.0)
    return Scene(positions=x, radii=r, materials=(material,), velocities=rng.normal(0, 0.05, (n, 3)),
                 angular_velocities=rng.normal(0, 100, (n, 3)), walls=WALLS if walls else (), dt=2e-6,
                 normal_force="attractive" if attractive else "clamped")


# without walls: in the slow set (the all-walls case exercises the same physics with the walls too)
@pytest.mark.parametrize("walls", [pytest.param(False, marks=pytest.mark.slow), True], ids=["no-walls", "all-walls"])
def test_every_physics_combination_builds_and_matches_reference(device, precision, clusters, state_errors, walls):
    """2^3 physics flags (friction, damping, attractive) x walls off / every kind on (a mesh too). Each scene is
    made so that Features.of(scene) is exactly that combination; its specialised program builds, runs
    all five kernels (a rebuild included) and agrees with the reference."""
    for friction, damping, attractive in itertools.product([False, True], repeat=3):
        scene = scene_for(clusters, friction, damping, attractive, walls)
        expected = Features(precision=precision, friction=friction, damping=damping, attractive=attractive,
                            walls=tuple(SHAPES) if walls else ())
        assert Features.of(scene, precision) == expected
        sim = Simulation(scene, device=device, precision=precision)
        # the physics switches are the scene's; how builds pack contacts follows the device (group_pack)
        assert sim.features == dataclasses.replace(expected, group_pack=bool(device.type & cl.device_type.GPU))
        ref = ReferenceSimulation(scene)
        sim.step(3)
        sim.force_rebuild()
        sim.step(3)
        ref.step(6)
        err = state_errors(sim, ref, R)
        label = (friction, damping, attractive, walls)
        for key in ("F", "T", "V", "U", "UW", "UM"):
            assert err[key] < TOL[precision], (label, key, err)
        if not friction:  # no rotation is integrated without friction: spins keep their values
            stored = np.float64 if precision == "float64" else np.float32  # spins are "real"
            assert np.array_equal(sim.angular_velocities(), scene.angular_velocities.astype(stored).astype(float))
            assert not np.any(sim.torques()) and not sim.contact_history()


@pytest.mark.parametrize("kind", [Plane, Annulus, Cylinder, Cone])
def test_wall_kind_flags(kind):
    scene = Scene(positions=[[0, 0, 5e-3]], radii=R, walls=(kind(),))
    f = Features.of(scene)
    assert f.walls == (kind.__name__.lower(),) == (kind.kind,)
    assert f.has_walls
    assert not Features.of(Scene(positions=[[0, 0, 0]], radii=R)).has_walls


def test_defines_are_plain_switches():
    """Only 0/1 switches reach the compiler, never scene text."""
    for f in (Features(), Features.everything("float32"), Features(friction=False, attractive=False)):
        defines = f.defines()
        assert {"PYCLOG_DOUBLE", "PYCLOG_FRICTION", "PYCLOG_DAMPING", "PYCLOG_ATTRACTIVE", "PYCLOG_WALLS",
                "PYCLOG_WALL_PLANE", "PYCLOG_WALL_ANNULUS", "PYCLOG_WALL_CYLINDER", "PYCLOG_WALL_CONE"} <= set(defines)
        assert all(k.isidentifier() and k.startswith("PYCLOG_") for k in defines)
        assert all(type(v) is int and v in (0, 1) for v in defines.values())


@pytest.mark.parametrize("what", ["mu=0", "e=1"])
def test_specialised_build_equals_everything_build(device, precision, clusters, what):
    """A scene that needs less than everything (no friction, or no damping) compiles a specialised
    program; it gives what the all-features program gives on the same scene,
    to rounding (the compiler may contract the remaining arithmetic differently: 1e-13 float64; float32
    5e-6, a few ulps of the forces amplified by eps32 |x| / delta ~ 2e-6 in the overlaps)."""
    scene = scene_for(clusters, friction=what != "mu=0", damping=what != "e=1", attractive=True, walls=True)
    features = Features.of(scene, precision)
    assert features != Features.everything(precision)
    if what == "mu=0":
        assert features.friction is False
    special = Simulation(scene, device=device, precision=precision)
    full = Simulation(scene, device=device, precision=precision, features=Features.everything(precision))
    assert full.features == Features.everything(precision)
    tol = 1e-13 if precision == "float64" else 5e-6  # mixed: float32 arithmetic, no cancellation: 5e-6 is ample
    for _ in range(3):
        special.step(4)
        full.step(4)
        for get in ("forces", "velocities", "positions", "angular_velocities"):
            a, b = getattr(special, get)(), getattr(full, get)()
            scale = np.abs(b).max() if get != "positions" else R
            assert np.abs(a - b).max() <= tol * scale, (get, np.abs(a - b).max() / scale)
