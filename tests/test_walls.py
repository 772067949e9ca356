"""Wall faces and edges: Hertz contacts with each sheet, edge contacts at a free rim, guarded edges, and
concave corners where two walls meet (their edges off) that give exactly the two face contacts."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from pyclog import Annulus, Cone, Cylinder, Material, Plane, Scene, Simulation
from pyclog.core.materials import effective_young

R = 0.5e-3
GLASS = Material()
Y_EFF = effective_young(GLASS, GLASS)
E64, E32 = float(np.finfo(np.float64).eps), float(np.finfo(np.float32).eps)
# (eps of the positions and overlaps, eps of the contact arithmetic)
EPS = {"float64": (E64, E64), "float32": (E32, E32), "mixed": (E64, E32)}


def hertz(delta):
    """Hertz force of a grain-wall contact (R* = R), N."""
    return 4.0 / 3.0 * Y_EFF * math.sqrt(R) * delta**1.5


def tolerance(precision, x, delta):
    """Relative tolerance of a wall force: the kernel's delta = R - |x - c| loses the digits of
    |x| / delta by cancellation (relative error ~ eps |x| / delta, times 1.5 in F ~ delta^(3/2)), and the
    ~20 operations of the geometry and the force each add an ulp: 10 eps |x| / delta + 100 eps
    ("mixed": the positions' float64 eps in the first term, float32's in the second)."""
    e_pos, e_arith = EPS[precision]
    return 10 * e_pos * (np.abs(x).max() + R) / delta + 100 * e_arith


def forces(device, precision, positions, walls, **kw):
    scene = Scene(positions=positions, radii=R, walls=walls, gravity=(0, 0, 0), dt=1e-8, **kw)
    return Simulation(scene, device=device, precision=precision)


def assert_force(f, expected, tol):
    scale = np.linalg.norm(expected) if np.any(expected) else 1.0
    assert np.abs(f - expected).max() <= tol * scale, (f, expected, np.abs(f - expected).max() / scale, tol)


# ---- faces -----------------------------------------------------------------------------------------
@pytest.mark.parametrize("frac", [1e-3, 1e-2, 1e-1])
def test_face_contacts_are_hertz(device, precision, frac):
    """A grain on the face of each sheet, at overlap frac x R, gets the Hertz force along the face
    normal (towards the grain's side), for grains on both sides and several azimuths."""
    if precision == "float32" and frac < 1e-2:
        pytest.skip("float32: delta = 1e-3 R is below ~1e3 ulps of |x|")
    delta = frac * R
    h = R - delta
    phi = 0.7  # azimuth of the grain around the axis
    e = np.array([math.cos(phi), math.sin(phi), 0.0])
    theta = math.radians(50.0)  # the cone's wall angle
    n_cone = -math.sin(theta) * e + np.array([0, 0, math.cos(theta)])  # inner normal at azimuth phi
    foot = 2.5 * R * e + np.array([0, 0, 2.5 * R * math.tan(theta) - 2 * R])  # on the cone, mid-segment
    cases = [
        ("annulus above", Annulus(z=0.0, r_inner=0.5 * R, r_outer=5 * R), 2 * R * e + [0, 0, h], [0, 0, 1]),
        ("annulus below", Annulus(z=0.0, r_inner=0.5 * R, r_outer=5 * R), 2 * R * e - [0, 0, h], [0, 0, -1]),
        ("cylinder inside", Cylinder(radius=2 * R, z_low=-R, z_high=R), (2 * R - h) * e, -e),
        ("cylinder outside", Cylinder(radius=2 * R, z_low=-R, z_high=R), (2 * R + h) * e, e),
        ("cone inside", Cone(r_low=R, z_low=R * math.tan(theta) - 2 * R, r_high=4 * R,
                             z_high=4 * R * math.tan(theta) - 2 * R), foot + h * n_cone, n_cone),
        ("cone outside", Cone(r_low=R, z_low=R * math.tan(theta) - 2 * R, r_high=4 * R,
                              z_high=4 * R * math.tan(theta) - 2 * R), foot - h * n_cone, -n_cone),
    ]
    for label, wall, x, normal in cases:
        x = np.asarray(x, float)
        sim = forces(device, precision, [x], (wall,))
        assert_force(sim.forces()[0], hertz(delta) * np.asarray(normal), tolerance(precision, x, delta)), label


# ---- free edges ------------------------------------------------------------------------------------
@pytest.mark.parametrize("phi", [0.0, 2.0, -2.6])
def test_outlet_rim_edge_contact(device, precision, phi):
    """A grain whose centre is inside the outlet hole (rho < r_inner), close to the rim: the closest
    point of the annulus is the rim point c, the force acts along c -> centre with the Hertz magnitude
    of the edge distance delta = R - |x - c|. With the inner edge switched off there is no contact."""
    r_in = 1.5 * R
    e = np.array([math.cos(phi), math.sin(phi), 0.0])
    rim = r_in * e
    for a, b in ((0.3 * R, 0.9 * R), (0.6 * R, 0.5 * R), (0.9 * R, -0.3 * R)):  # inward, up (or down)
        x = rim - a * e + np.array([0, 0, b])
        dist = math.hypot(a, b)
        delta = R - dist
        n = (x - rim) / dist
        sim = forces(device, precision, [x], (Annulus(z=0.0, r_inner=r_in, r_outer=6 * R),))
        f = sim.forces()[0]
        assert_force(f, hertz(delta) * n, tolerance(precision, x, delta))
        assert f @ e < 0  # pushed towards the axis (into the hole), not just up
        off = forces(device, precision, [x], (Annulus(z=0.0, r_inner=r_in, r_outer=6 * R, inner_edge=False),))
        assert not np.any(off.forces())


def test_cylinder_and_cone_free_edges(device, precision):
    """The upper rim of a cylinder and the lower rim of a cone (outlet) act as edges when on."""
    cyl = Cylinder(radius=2 * R, z_low=-2 * R, z_high=0.0, upper_edge=True)
    x = np.array([1.8 * R, 0.0, 0.85 * R])  # above the rim, just inside
    c = np.array([2 * R, 0.0, 0.0])
    delta = R - np.linalg.norm(x - c)
    assert_force(forces(device, precision, [x], (cyl,)).forces()[0], hertz(delta) * (x - c) / np.linalg.norm(x - c),
                 tolerance(precision, x, delta))
    cone = Cone(r_low=1.5 * R, z_low=0.0, r_high=4 * R, z_high=2.5 * R)  # lower_edge on by default
    x = np.array([0.0, 1.1 * R, -0.7 * R])  # in the outlet, below the rim
    c = np.array([0.0, 1.5 * R, 0.0])
    delta = R - np.linalg.norm(x - c)
    assert_force(forces(device, precision, [x], (cone,)).forces()[0], hertz(delta) * (x - c) / np.linalg.norm(x - c),
                 tolerance(precision, x, delta))


# ---- guarded edges ---------------------------------------------------------------------------------
def guarded_rim(kind):
    """(walls, grain position, expected edge force) for an outlet rim guarded by a plate below it."""
    plate = Plane(point=(0.0, 0.0, -3 * R), name="plate")
    if kind == "annulus":
        floor = Annulus(z=0.0, r_inner=1.5 * R, r_outer=6 * R, guard=1, name="floor")
        rim = np.array([1.5 * R, 0.0, 0.0])
    else:
        floor = Cone(r_low=1.5 * R, z_low=0.0, r_high=5 * R, z_high=3.5 * R, guard=1, name="floor")
        rim = np.array([1.5 * R, 0.0, 0.0])
    x = rim + np.array([-0.5 * R, 0.0, -0.6 * R])  # inside the hole, below the rim level, near it
    dist = np.linalg.norm(x - rim)
    return (floor, plate), x, hertz(R - dist) * (x - rim) / dist, R - dist


@pytest.mark.parametrize("kind", ["annulus", "cone"])
def test_guarded_edge_counts_only_without_the_plate(device, precision, kind):
    walls, x, edge_force, delta = guarded_rim(kind)
    tol = tolerance(precision, x, delta)
    sim = forces(device, precision, [x], walls)
    assert not np.any(sim.forces()), "edge guarded by the (closed) plate: no contact"
    sim.set_wall("plate", False)
    sim.step(1)  # no force before: the grain has not moved when the forces are evaluated
    assert np.array_equal(sim.positions()[0], forces(device, precision, [x], walls).positions()[0])
    assert_force(sim.forces()[0], edge_force, tol)
    assert not sim.wall_enabled_for(0)[1]
    sim.set_wall(1, True)
    sim.step(1)
    assert not np.any(sim.forces()), "plate closed again: edge off"


@pytest.mark.parametrize("kind", ["annulus", "cone"])
def test_guard_is_per_replica(device, precision, kind):
    walls, x, edge_force, delta = guarded_rim(kind)
    sim = forces(device, precision, [x, x], walls, replica=[0, 1])
    sim.set_wall("plate", False, replicas=[1])
    sim.step(1)
    f = sim.forces()
    assert not np.any(f[0])
    assert_force(f[1], edge_force, tolerance(precision, x, delta))


# ---- concave corners -------------------------------------------------------------------------------
THETA = math.radians(45.0)
RC = 2 * R  # a narrow tube keeps |x| small (float32)


def cone_into_cylinder(theta=THETA, cylinder_lower_edge=False):
    """A cylinder of radius RC above z = 0 and a cone of wall angle theta meeting it there."""
    r_low = 0.5 * R
    z_low = -(RC - r_low) * math.tan(theta)
    return (Cylinder(radius=RC, z_low=0.0, z_high=4 * R, lower_edge=cylinder_lower_edge),
            Cone(r_low=r_low, z_low=z_low, r_high=RC, z_high=0.0))


def cone_normal(theta):
    """Inner normal (rho, z) of the cone face and its downward generator direction."""
    return np.array([-math.sin(theta), math.cos(theta)]), np.array([-math.cos(theta), -math.sin(theta)])


def in_space(rho_z, phi=0.4):
    e = np.array([math.cos(phi), math.sin(phi), 0.0])
    return rho_z[0] * e + np.array([0, 0, rho_z[1]]), e


def test_grain_in_cylinder_cone_corner_gets_two_face_contacts(device, precision):
    d1, d2 = 0.03 * R, 0.05 * R  # overlaps with the cylinder and the cone
    n_c, _ = cone_normal(THETA)
    rho = RC - (R - d1)
    z = ((R - d2) - (R - d1) * math.sin(THETA)) / math.cos(THETA)  # distance R - d2 from the cone line
    x, e = in_space((rho, z))
    assert z > 0  # the centre is above the junction: the cylinder's face, the cone's face
    expected = hertz(d1) * -e + hertz(d2) * (n_c[0] * e + np.array([0, 0, n_c[1]]))
    sim = forces(device, precision, [x], cone_into_cylinder())
    assert_force(sim.forces()[0], expected, tolerance(precision, x, min(d1, d2)))


def test_grain_in_floor_cylinder_corner_gets_two_face_contacts(device, precision):
    """The flat hopper's corner: the floor's outer edge and the cylinder's lower edge are off."""
    d1, d2 = 0.04 * R, 0.02 * R
    walls = (Annulus(z=0.0, r_inner=0.5 * R, r_outer=RC), Cylinder(radius=RC, z_low=0.0, z_high=4 * R))
    x, e = in_space((RC - (R - d1), R - d2))
    expected = hertz(d1) * -e + hertz(d2) * np.array([0, 0, 1.0])
    sim = forces(device, precision, [x], walls)
    assert_force(sim.forces()[0], expected, tolerance(precision, x, min(d1, d2)))


def test_no_spurious_contact_from_the_junction_rim(device, precision):
    """A grain on a steep cone (80 deg) just below where it meets the cylinder: its centre is below the
    junction and within R of the cylinder's lower rim. With that edge off (as it must be at a junction)
    the grain feels only the cone face; switched on, the rim adds a spurious second contact."""
    theta = math.radians(80.0)
    d = 0.03 * R
    n_c, down = cone_normal(theta)
    centre = np.array([RC, 0.0]) + 0.2 * R * down + (R - d) * n_c  # foot 0.2 R below the junction
    x, e = in_space(centre)
    assert x[2] < 0
    rim = RC * e
    rim_gap = np.linalg.norm(x - rim)
    assert rim_gap < R  # the rim would overlap the grain
    cone_force = hertz(d) * (n_c[0] * e + np.array([0, 0, n_c[1]]))
    tol = tolerance(precision, x, min(d, R - rim_gap))
    f = forces(device, precision, [x], cone_into_cylinder(theta)).forces()[0]
    assert_force(f, cone_force, tol)
    spurious = forces(device, precision, [x], cone_into_cylinder(theta, cylinder_lower_edge=True)).forces()[0]
    assert_force(spurious - f, hertz(R - rim_gap) * (x - rim) / rim_gap, 10 * tol)


def test_a_wall_kind_is_registered_once_and_an_unknown_one_is_an_error():
    """Each shape is one class: its kind names its build switch and kernel function, its id is unique,
    and an id or an object that is no registered shape is refused, never taken for another shape."""
    from dataclasses import dataclass

    from pyclog.core import walls as wallmod
    from pyclog.errors import ParameterError

    assert set(wallmod.SHAPES) == {"plane", "annulus", "cylinder", "cone", "mesh"}
    assert len({c.kind_id for c in wallmod.SHAPES.values()}) == len(wallmod.SHAPES)
    src = (Path(wallmod.__file__).parent.parent.parent / "clkernels" / "walls.h").read_text()
    mesh_src = (Path(wallmod.__file__).parent.parent.parent / "clkernels" / "mesh.h").read_text()
    assert not wallmod.SHAPES["mesh"].dispatched and "#if PYCLOG_WALL_MESH" in mesh_src  # forces.cl calls mesh.h
    for kind in (k for k, c in wallmod.SHAPES.items() if c.dispatched):
        assert f"INLINE int {kind}_contact(" in src and f"#if PYCLOG_WALL_{kind.upper()}" in src
    reals, ints = wallmod.pack_walls([Cone()], 1)
    ints[0, 0] = 99
    with pytest.raises(ParameterError, match="wall kind"):
        wallmod.reference_wall_contact(reals[0], ints[0], [True], np.zeros(3), 1e-3)
    with pytest.raises(ParameterError, match="is not a wall shape"):
        wallmod.pack_walls([wallmod.Wall()], 1)
    with pytest.raises(TypeError, match="is taken"):
        @dataclass(frozen=True)
        class Another(wallmod.Wall):
            kind = "cone"
            kind_id = 7
    assert wallmod.SHAPES["cone"] is Cone
