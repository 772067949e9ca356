"""Mesh walls: one Hertz contact per feature (face, edge, vertex) equal to the analytic wall's, no bump
when a grain rolls across shared edges and vertices, two contacts in a concave corner, the device
against the float64 reference (a tessellated cylinder, a moving gate), and the refusal of bad meshes."""

from __future__ import annotations

import numpy as np
import pytest

from pyclog import Material, MeshWall, ParameterError, Plane, Scene, Simulation, mesh_from_arrays, mesh_from_stl
from pyclog.core import mesh as meshmod
from pyclog.core.device import program_source
from pyclog.core.features import Features
from pyclog.core.materials import effective_young
from pyclog.core.reference import ReferenceSimulation
from pyclog.core.stl import write_stl
from pyclog.core.tessellate import tessellate
from pyclog.core.walls import Annulus, Cylinder

R = 1e-3
SPACING = 5e-3


def flat_mesh(n=4, half=1e-2, z=0.0):
    """A square of (2 half)^2 in the plane z, cut into n x n squares of two triangles each (normals +z)."""
    xs = np.linspace(-half, half, n + 1)
    X, Y = np.meshgrid(xs, xs)
    v = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, z)])
    tris = []
    for j in range(n):
        for i in range(n):
            a = j * (n + 1) + i
            tris += [(a, a + 1, a + n + 2), (a, a + n + 2, a + n + 1)]
    return mesh_from_arrays(v, np.array(tris), is_open=True)


def contacts_kept(sim, k=0):
    return int((sim.mesh_history()[:, k, :, -1] == 1).sum())


# ---- features ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("where", [(1.3e-3, 2.1e-3), (2.5e-3, 2.5e-3), (5e-3, 1.2e-3), (0.0, 0.0), (5e-3, -5e-3),
                                   (-1e-2, -1e-2)],
                         ids=["face", "diagonal-edge", "edge", "vertex-of-6", "another-vertex-of-6", "mesh-corner-of-2"])
def test_a_grain_on_each_feature_gets_the_planes_hertz_force(device, where):
    """On a face, a shared edge (diagonal or grid line), a vertex shared by 6 triangles and the mesh's
    corner (a vertex of 2, on its rim: the closest point is still straight below), a resting
    grain touches the flat mesh once with the plane's Hertz force, to rounding (1e-12 relative: the
    closest point of an edge or vertex is computed, not read, and differs from the plane's in the
    last bits), on the device and in the reference."""
    pos = np.array([[where[0], where[1], 0.999 * R]])
    expected = Simulation(Scene(positions=pos, radii=R, walls=(Plane(),)), device=device).forces()[0]
    assert expected[2] > 0
    scene = Scene(positions=pos, radii=R, walls=(MeshWall(mesh=flat_mesh(), name="floor"),))
    sim = Simulation(scene, device=device)
    assert contacts_kept(sim) == 1
    for f in (sim.forces()[0], ReferenceSimulation(scene).f[0]):
        assert np.abs(f - expected).max() <= 1e-12 * expected[2], (f, expected)


def test_a_concave_corner_gives_both_face_contacts(device):
    """A floor and a side wall of one mesh meeting at a shared edge: a grain touching both has the two
    contacts of two planes (the edge contact each triangle sees at the corner is dropped)."""
    v = np.array([[-1e-2, -1e-2, 0], [1e-2, -1e-2, 0], [1e-2, 1e-2, 0], [-1e-2, 1e-2, 0],
                  [1e-2, -1e-2, 2e-2], [1e-2, 1e-2, 2e-2]], float)
    tris = np.array([(0, 1, 2), (0, 2, 3), (1, 4, 5), (1, 5, 2)])  # floor (+z), side x = 1e-2 (normal -x)
    mesh = mesh_from_arrays(v, tris, is_open=True)
    pos = np.array([[1e-2 - 0.998 * R, 0.0, 0.999 * R]])
    planes = (Plane(), Plane(point=(1e-2, 0, 0), normal=(-1, 0, 0)))
    expected = Simulation(Scene(positions=pos, radii=R, walls=planes), device=device).forces()[0]
    sim = Simulation(Scene(positions=pos, radii=R, walls=(MeshWall(mesh=mesh),)), device=device)
    assert contacts_kept(sim) == 2
    assert np.abs(sim.forces()[0] - expected).max() <= 1e-12 * np.abs(expected).max()


def test_a_convex_ridge_gives_one_edge_contact(device):
    """Two faces meeting at a ridge (a roof): a grain above the ridge line touches its edge once, with
    the Hertz force of a plane at the same distance along the same normal."""
    v = np.array([[-1e-2, -1e-2, 0], [0, -1e-2, 5e-3], [0, 1e-2, 5e-3], [-1e-2, 1e-2, 0],
                  [1e-2, -1e-2, 0], [1e-2, 1e-2, 0]], float)
    tris = np.array([(0, 1, 2), (0, 2, 3), (1, 4, 5), (1, 5, 2)])
    mesh = mesh_from_arrays(v, tris, is_open=True)
    pos = np.array([[0.0, 1e-3, 5e-3 + 0.999 * R]])
    plane = Plane(point=(0, 1e-3, 5e-3), normal=(0, 0, 1))
    expected = Simulation(Scene(positions=pos, radii=R, walls=(plane,)), device=device).forces()[0]
    sim = Simulation(Scene(positions=pos, radii=R, walls=(MeshWall(mesh=mesh),)), device=device)
    assert contacts_kept(sim) == 1
    assert np.abs(sim.forces()[0] - expected).max() <= 1e-12 * expected[2]


# ---- rolling across edges -----------------------------------------------------------------------------
@pytest.mark.parametrize("direction", [(1.0, 0.0), (1.0, 1.0)], ids=["across-edges", "along-diagonal-through-vertex"])
def test_a_grain_rolling_across_shared_edges_feels_no_bump(device, direction):
    """A grain rolling down a flat mesh tilted by 10 deg (started at its resting overlap, rolling without
    slip at 0.8 m/s: static friction holds it to rolling, so its tangential spring is loaded) across grid
    edges, diagonal edges and a vertex of 6 triangles follows its trajectory on the tilted plane to
    rounding (positions within 1e-15 m; spins, forces and the spring within 1e-9 relative, over 400
    steps): no extra contact, no jump of the normal force, and the loaded spring carried from triangle to
    triangle (were it dropped at an edge, the friction would vanish there for a few steps)."""
    theta = np.radians(10.0)
    c, s_ = np.cos(theta), np.sin(theta)
    rot = np.array([[c, 0, s_], [0, 1, 0], [-s_, 0, c]])  # local +x runs downhill
    flat = flat_mesh()
    mesh = mesh_from_arrays(flat.vertices @ rot.T, flat.triangles, is_open=True)
    normal = rot @ [0, 0, 1.0]
    glass = Material(friction=0.5)
    g = 100.0  # m/s^2: a well-resolved resting overlap (~1e-8 m)
    mass = glass.density * 4.0 / 3.0 * np.pi * R**3
    delta_rest = (mass * g * c / (4.0 / 3.0 * effective_young(glass, glass) * np.sqrt(R))) ** (2.0 / 3.0)
    e_local = np.array([*direction, 0.0]) / np.linalg.norm(direction)
    start_local = np.array([SPACING - 2e-4, SPACING - 2e-4 if direction[1] else 1.3e-3, R - delta_rest])
    pos = (rot @ start_local)[None, :]
    v = 0.8 * (rot @ e_local)
    spin = np.cross(normal, v) / R  # rolling without slip
    runs = []
    for wall in (Plane(normal=tuple(normal)), MeshWall(mesh=mesh)):
        sc = Scene(positions=pos, radii=R, velocities=v[None], angular_velocities=spin[None], walls=(wall,), dt=1e-6,
                   materials=(glass,), gravity=(0.0, 0.0, -g))
        sim = Simulation(sc, device=device)
        seen = []
        for _ in range(8):
            sim.step(50)
            spring = sim.wall_history()[0, 0] if wall.kind == "plane" else sim.mesh_history()[0, 0, 0, :3]
            seen.append((sim.positions()[0], sim.angular_velocities()[0], sim.forces()[0], spring))
        runs.append(seen)
    assert np.linalg.norm(runs[0][-1][0] - pos[0]) > 3e-4  # it crossed the edges
    assert all(f @ normal > 0.5 * mass * g * c for _x, _w, f, _u in runs[0])  # pressed on the wall all along
    for (x_p, w_p, f_p, u_p), (x_m, w_m, f_m, u_m) in zip(*runs, strict=True):
        assert np.abs(u_p).max() > 0 and np.abs(u_m - u_p).max() <= 1e-9 * np.abs(u_p).max()  # the same spring
        assert np.abs(x_m - x_p).max() <= 1e-15, (x_m, x_p)
        assert np.abs(w_m - w_p).max() <= 1e-9 * np.abs(w_p).max()
        assert np.abs(f_m - f_p).max() <= 1e-9 * np.abs(f_p).max()


# ---- device against the reference ---------------------------------------------------------------------
def test_the_device_follows_the_reference_in_a_tessellated_cylinder(device):
    """Grains falling into a 12-sided tessellated cylinder on a tessellated floor (faces, edges, vertices,
    contacts moving between triangles, friction and its history): the float64 kernel follows the NumPy
    reference to 1e-9 m over 400 steps."""
    rng = np.random.default_rng(3)
    cyl = Cylinder(radius=3.2e-3, z_low=0.0, z_high=3e-2, name="side")
    floor = Annulus(z=0.0, r_inner=0.0, r_outer=3.4e-3, name="floor")
    walls = (tessellate(cyl, segments=12, rows=2), tessellate(floor, segments=12, rows=2))
    n = 12
    phi = np.radians(np.arange(n) * 37.0 + rng.uniform(-2, 2, n))  # facets, vertical edges and between
    rho = 2.2e-3
    pos = np.column_stack([rho * np.cos(phi), rho * np.sin(phi), 0.95e-3 + 2.5e-3 * np.arange(n)])
    pos[5, 2] = 14.6e-3  # near the vertices between the two rows
    e = np.column_stack([np.cos(phi), np.sin(phi), np.zeros(n)])
    vel = 0.5 * e + rng.normal(0, 0.2, (n, 3))
    vel[0, 2] = -0.5  # onto the floor
    sc = Scene(positions=pos, radii=R * 0.9, velocities=vel, walls=walls, dt=2e-7)
    sim, ref = Simulation(sc, device=device), ReferenceSimulation(sc)
    touched = 0
    for _ in range(4):
        sim.step(100)
        ref.step(100)
        touched += contacts_kept(sim, 0) + contacts_kept(sim, 1)
        assert np.abs(sim.positions() - ref.x).max() <= 1e-9
    assert touched > 0


def test_a_gate_slides_open_on_the_device_as_in_the_reference(device):
    """A mesh plate under a resting grain translates sideways at 0.5 m/s over 4 mm: the grain slides on
    it with friction until the plate's rim passes under it, then falls; the device follows the
    reference (1e-9 m) and reports the plate's shift."""
    plate = MeshWall(mesh=flat_mesh(n=2, half=3e-3), name="gate", velocity=(0.5, 0.0, 0.0), travel=4e-3)
    pos = np.array([[-2e-3, 0.0, R]])
    sc = Scene(positions=pos, radii=R, walls=(plate,), dt=1e-6, materials=(Material(friction=0.5),))
    sim, ref = Simulation(sc, device=device), ReferenceSimulation(sc)
    sim.step(1000)
    ref.step(1000)
    sim.start_wall_motion("gate")
    ref.start_wall_motion(0)
    for _ in range(9):
        sim.step(1000)
        ref.step(1000)
        assert np.abs(sim.positions() - ref.x).max() <= 1e-9
    np.testing.assert_allclose(sim.wall_shift(0), [4e-3, 0, 0], rtol=1e-12)
    assert 0 < sim.positions()[0, 0] + 2e-3 < 1e-3  # dragged along a little
    assert sim.positions()[0, 2] < R - 1e-4  # fell once the rim had passed


def test_a_mesh_scene_checkpoints_bitwise(device):
    sc = Scene(positions=np.array([[1e-3, 2e-3, 0.99 * R]]), radii=R, velocities=np.array([[0.3, 0.1, 0]]),
               walls=(MeshWall(mesh=flat_mesh()),), dt=1e-6, materials=(Material(friction=0.5),))
    a = Simulation(sc, device=device)
    a.step(50)
    state = a.checkpoint_state()
    a.step(300)
    b = Simulation(sc, device=device)
    b.restore_state(state)
    b.step(300)
    assert np.array_equal(a.positions(), b.positions()) and np.array_equal(a.mesh_history(), b.mesh_history())


def test_a_scene_without_a_mesh_compiles_no_mesh_code():
    sc = Scene(positions=np.zeros((1, 3)) + [0, 0, 1e-3], radii=R, walls=(Plane(),))
    f = Features.of(sc)
    assert f.defines()["PYCLOG_WALL_MESH"] == 0 and "mesh" not in f.walls
    assert "WALL_KIND_MESH ?" not in program_source(f)


# ---- files and bad meshes -----------------------------------------------------------------------------
@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_stl_files_read_back_as_the_mesh(tmp_path, binary):
    m = flat_mesh()
    path = write_stl(tmp_path / "floor.stl", m.vertices[m.triangles] * 1e3, binary=binary)  # in mm
    back = mesh_from_stl(path, units="mm", is_open=True)
    assert back.triangles.shape == m.triangles.shape and len(back.vertices) == len(m.vertices)
    np.testing.assert_allclose(back.vertices[back.triangles], m.vertices[m.triangles], atol=1e-9)


def box_soup():
    c = np.array([[x, y, z] for z in (0, 1) for y in (0, 1) for x in (0, 1)], float) * 1e-2
    quads = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]  # outward
    return np.array([c[[a, b, cc]] for a, b, cc, d in quads for a, b, cc in ((a, b, cc), (a, cc, d))])


@pytest.mark.parametrize("fault, message", [
    ("degenerate", "degenerate"), ("non-manifold", "shared by 3"), ("flipped", "wound oppositely"),
    ("open", "open mesh"), ("inside-out", "point inwards"), ("normals", "contradict the winding")])
def test_bad_meshes_are_refused_with_the_fault_named(fault, message):
    soup = box_soup()
    meshmod.from_soup(soup, name="box")  # the good box passes
    normals = None
    if fault == "degenerate":
        soup = np.concatenate([soup, [[soup[0, 0], soup[0, 1], soup[0, 1]]]])
    elif fault == "non-manifold":
        soup = np.concatenate([soup, [[soup[0, 0], soup[0, 1], [0.5e-2, 0.5e-2, -1e-2]]]])
    elif fault == "flipped":
        soup[3] = soup[3][::-1]
    elif fault == "open":
        soup = soup[:-2]
    elif fault == "inside-out":
        soup = soup[:, ::-1]
    elif fault == "normals":
        normals = -np.cross(soup[:, 1] - soup[:, 0], soup[:, 2] - soup[:, 0])
    with pytest.raises(ParameterError, match=message) as info:
        meshmod.from_soup(soup, name="box", stored_normals=normals)
    assert "wall 'box'" in str(info.value)


def test_a_missing_file_and_wrong_units_are_refused(tmp_path):
    with pytest.raises(ParameterError, match="not found"):
        mesh_from_stl(tmp_path / "none.stl")
    path = write_stl(tmp_path / "box.stl", box_soup())
    box = mesh_from_stl(path, units="m")
    meshmod.check_scale(box, "box", diameter=2e-3)  # 1 cm across: 5 grain diameters
    with pytest.raises(ParameterError, match="units"):
        meshmod.check_scale(mesh_from_stl(path, units="um"), "box", diameter=2e-3)
    with pytest.raises(ParameterError, match="units"):
        mesh_from_stl(path, units="furlong")


def test_a_shallow_valley_touches_once_with_the_deeper_facet(device):
    """Two facets meeting in a valley 10 deg deep (normals 10 deg apart, below the 20 deg of merging):
    a grain over the valley touches once, with the force of the deeper facet's plane alone."""
    s = np.tan(np.radians(10.0))
    v = np.array([[-1e-2, -1e-2, 1e-2 * s], [0, -1e-2, 0], [0, 1e-2, 0], [-1e-2, 1e-2, 1e-2 * s],
                  [1e-2, -1e-2, 0], [1e-2, 1e-2, 0]], float)
    tris = np.array([(0, 1, 2), (0, 2, 3), (1, 4, 5), (1, 5, 2)])  # a slope down to x = 0, then flat
    mesh = mesh_from_arrays(v, tris, is_open=True)
    pos = np.array([[0.05e-3, 0.0, 0.999 * R]])  # over the flat side, its sphere reaching over the slope
    sim = Simulation(Scene(positions=pos, radii=R, walls=(MeshWall(mesh=mesh),)), device=device)
    n_slope = np.array([s, 0, 1.0]) / np.hypot(s, 1.0)
    d_slope = float(pos[0] @ n_slope)
    assert d_slope < R  # both facets overlap the grain
    deeper = Plane(point=(0, 0, 0), normal=tuple(n_slope)) if d_slope < pos[0, 2] else Plane()
    expected = Simulation(Scene(positions=pos, radii=R, walls=(deeper,)), device=device).forces()[0]
    assert contacts_kept(sim) == 1
    assert np.abs(sim.forces()[0] - expected).max() <= 1e-12 * np.abs(expected).max()
    ref = ReferenceSimulation(Scene(positions=pos, radii=R, walls=(MeshWall(mesh=mesh),)))
    assert np.abs(ref.f[0] - expected).max() <= 1e-12 * np.abs(expected).max()
