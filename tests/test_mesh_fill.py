"""The fill region of a hopper with mesh walls is checked against the mesh at load (pyclog.hopper.mesh_fill):
the geometry (exact lateral reach of a triangle, horizontal rays, the winding number), scenes with a box silo
written as an STL (inside, too narrow, off the outlet, an open top too low, elsewhere, a solid), the
tessellated hoppers, the refusals naming their fields, and a run of a box silo whose grains start and
stay inside it."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_preflight import refused
from test_store import result
from tiny_hopper import TINY, tiny

from pyclog import ParameterError, Simulation
from pyclog.core.mesh_geometry import lateral_reach, ray_directions, rays_meet, winding_number
from pyclog.core.stl import write_stl
from pyclog.hopper import config, presets
from pyclog.hopper.fill import build_scene
from pyclog.hopper.geometry import walls
from pyclog.hopper.mesh_fill import fill_solid, overlap_tolerance
from pyclog.hopper.protocol import run_batch
from pyclog.results.store import write_runs

D = 1e-3  # the tiny hopper's grain diameter, m


def box_silo(half, height, hole, centre=(0.0, 0.0)):
    """Corners (T, 3, 3) m of an open square silo: a floor of half-width `half` at z = 0 with a square outlet of
    half-width `hole`, and four sides up to `height`, wound with their normals into the silo; and its plate,
    the square of the outlet."""
    cx, cy = centre
    sq = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float)
    o = np.column_stack([cx + half * sq[:, 0], cy + half * sq[:, 1], np.zeros(4)])
    i = np.column_stack([cx + hole * sq[:, 0], cy + hole * sq[:, 1], np.zeros(4)])
    up = np.array([0.0, 0.0, height])
    tris = []
    for k in range(4):
        n = (k + 1) % 4
        tris += [(o[k], o[n], i[n]), (o[k], i[n], i[k]), (o[n], o[k], o[k] + up), (o[n], o[k] + up, o[n] + up)]
    return np.array(tris), np.array([(i[0], i[1], i[2]), (i[0], i[2], i[3])])


def box_scene(tmp_path, half=3.0, height=20.0, centre=(0.0, 0.0), walls="", count=150):
    """The tiny hopper (D0 = 6 d, flat bottom, outlet 3 d) in a box silo of the given half-width, height and
    centre (in d), from STL files in mm."""
    body, plate = box_silo(half * D, height * D, 1.5 * D, (centre[0] * D, centre[1] * D))
    write_stl(tmp_path / "silo.stl", body * 1e3)
    write_stl(tmp_path / "gate.stl", plate * 1e3)
    text = TINY.format(outlet="3 d", angle=0.0, discharge=0.6, open_plate="true").replace("count = 150", f"count = {count}")
    path = tmp_path / "tiny.toml"
    path.write_text(text + '[walls]\nmesh = "silo.stl"\nplate = "gate.stl"\nunits = "mm"\nopen = true\n' + walls)
    return path


# ---- the geometry ------------------------------------------------------------------------------------
def test_lateral_reach_is_the_exact_minimum_over_the_triangle_between_the_heights():
    """Against a dense sampling of random triangles (barycentric grid of 200 x 200 points kept between the
    heights): the exact reach is never above the sampled one and within the sampling's spacing of it."""
    rng = np.random.default_rng(5)
    corners = rng.uniform(-1, 1, (60, 3, 3))
    z_low, z_high = -0.3, 0.4
    reach, where = lateral_reach(corners, z_low, z_high)
    s, t = np.meshgrid(np.linspace(0, 1, 201), np.linspace(0, 1, 201))
    keep = s + t <= 1
    s, t = s[keep], t[keep]
    for k, c in enumerate(corners):
        p = c[0] + s[:, None] * (c[1] - c[0]) + t[:, None] * (c[2] - c[0])
        p = p[(p[:, 2] >= z_low) & (p[:, 2] <= z_high)]
        if not len(p):
            assert reach[k] == np.inf
            continue
        sampled = np.hypot(p[:, 0], p[:, 1]).min()
        spacing = np.linalg.norm(c[1] - c[0]) / 200 + np.linalg.norm(c[2] - c[0]) / 200
        assert reach[k] <= sampled + 1e-12 and reach[k] >= sampled - spacing
        assert z_low - 1e-12 <= where[k, 2] <= z_high + 1e-12
        assert math.isclose(np.hypot(*where[k, :2]), reach[k], abs_tol=1e-12)
    assert np.isfinite(reach).sum() > 30  # most triangles meet the heights: the comparison is not empty


def test_a_triangle_across_the_axis_reaches_zero_and_one_outside_the_heights_none():
    across = np.array([[(-1, -1, 0.5), (2, -1, 0.5), (-1, 2, 0.5)]], float)
    above = across + np.array([0.0, 0.0, 5.0])
    assert lateral_reach(across, 0.0, 1.0)[0][0] == 0.0
    assert lateral_reach(above, 0.0, 1.0)[0][0] == np.inf


def test_rays_from_the_axis_meet_the_walls_of_a_box_and_leave_through_a_missing_side():
    body, _ = box_silo(3 * D, 10 * D, 1.5 * D)
    heights = np.linspace(0.5 * D, 9.5 * D, 10)
    assert rays_meet(body, heights, ray_directions()).all()
    assert not rays_meet(body, np.array([11 * D]), ray_directions()).any()  # above the open top
    without_a_side = np.delete(body, [2, 3], axis=0)  # the side at y = -half (k = 0) taken away
    met = rays_meet(without_a_side, heights, ray_directions())
    down = ray_directions()[:, 1] < -np.abs(ray_directions()[:, 0])  # rays towards -y that leave through it
    assert down.any() and not met[:, down].any() and met[:, ~down].all()


def test_winding_number_is_one_inside_a_closed_box_and_zero_in_the_hollow_of_a_tube():
    cube = np.array([[(0, 0, 0), (1, 1, 0), (1, 0, 0)], [(0, 0, 0), (0, 1, 0), (1, 1, 0)],
                     [(0, 0, 1), (1, 0, 1), (1, 1, 1)], [(0, 0, 1), (1, 1, 1), (0, 1, 1)],
                     [(0, 0, 0), (1, 0, 0), (1, 0, 1)], [(0, 0, 0), (1, 0, 1), (0, 0, 1)],
                     [(0, 1, 0), (1, 1, 1), (1, 1, 0)], [(0, 1, 0), (0, 1, 1), (1, 1, 1)],
                     [(0, 0, 0), (0, 0, 1), (0, 1, 1)], [(0, 0, 0), (0, 1, 1), (0, 1, 0)],
                     [(1, 0, 0), (1, 1, 0), (1, 1, 1)], [(1, 0, 0), (1, 1, 1), (1, 0, 1)]], float)
    w = winding_number(cube, np.array([[0.5, 0.5, 0.5], [0.2, 0.7, 0.9], [2.0, 0.5, 0.5]]))
    np.testing.assert_allclose(w, [1, 1, 0], atol=1e-12)
    outer, _ = box_silo(2.0, 1.0, 1.0)
    assert abs(winding_number(np.concatenate([outer, outer[:, ::-1] * [0.5, 0.5, 1]]), np.array([[0, 0, 0.5]]))[0]) < 0.5


# ---- scenes with a box silo -----------------------------------------------------------------------
def test_a_box_silo_that_holds_the_fill_loads(tmp_path):
    cfg = config.load(box_scene(tmp_path))
    z_low, z_high, radius = fill_solid(cfg)
    assert math.isclose(radius, 2.975 * D) and z_high < 20 * D  # the box's inscribed circle is 3 d: 0.025 d clear


def test_a_box_narrower_than_the_hopper_diameter_is_refused_with_the_largest_diameter_that_fits(tmp_path):
    with pytest.raises(ParameterError, match="hopper.diameter") as exc:
        config.load(box_scene(tmp_path, half=2.8))
    text = str(exc.value)
    assert "walls.mesh (triangle" in text and "walls.outlet_x" in text and "into the grains" in text
    fit = float(text.split("a hopper.diameter of at most ")[1].split(" d keeps the fill clear")[0])
    # the rule: the fill's solid of radius D0/2 - 0.025 d stays clear of the sides at 2.8 d, less the overlap
    # allowed (0.025 d: 5 % of the radius for these soft grains)
    assert fit == pytest.approx(2 * (2.8 + 0.025) + 0.05, abs=2e-3)
    text = box_scene(tmp_path, half=2.8).read_text().replace('diameter = "6 d"', f'diameter = "{fit} d"')
    (tmp_path / "fits.toml").write_text(text)
    config.load(tmp_path / "fits.toml")  # the advice holds
    (tmp_path / "wide.toml").write_text(text.replace(f'diameter = "{fit} d"', f'diameter = "{fit + 0.01} d"'))
    with pytest.raises(ParameterError, match="hopper.diameter"):
        config.load(tmp_path / "wide.toml")  # and is the largest, to 0.01 d


def test_a_box_off_the_outlet_centre_is_refused_and_fits_once_the_centre_is_given(tmp_path):
    with pytest.raises(ParameterError, match="hopper.diameter") as exc:
        config.load(box_scene(tmp_path, centre=(1.0, 0.0)))
    assert "walls.outlet_x" in str(exc.value) and "x = -2 to 4, y = -3 to 3, z = 0 to 20 mm" in str(exc.value)
    config.load(box_scene(tmp_path, centre=(1.0, 0.0), walls='outlet_x = "1 mm"\n'))


def test_a_box_far_from_the_outlet_centre_does_not_surround_the_fill(tmp_path):
    with pytest.raises(ParameterError, match="walls.mesh") as exc:
        config.load(box_scene(tmp_path, centre=(40.0, 0.0)))
    assert "does not surround the fill region" in str(exc.value) and "walls.outlet_y" in str(exc.value)


def test_an_open_top_below_the_fill_is_refused_naming_the_grains_that_fit(tmp_path):
    """The box is open at the top: it holds the fill if its sides reach above the fill's grains, and names
    grains.count with the number that fits when they do not."""
    config.load(box_scene(tmp_path, height=20.0))  # the fill's grains reach z = 16.5 d (150 grains)
    with pytest.raises(ParameterError, match="grains.count") as exc:
        config.load(box_scene(tmp_path, height=10.0))
    text = str(exc.value)
    assert "surrounds them only up to about z = " in text and "meets no wall" in text
    room = int(text.split("at most ")[1].split(" grains")[0])
    assert 60 < room < 100
    config.load(box_scene(tmp_path, height=10.0, count=room))  # the advice holds


def test_a_closed_solid_around_the_fill_is_refused(tmp_path):
    body, plate = box_silo(3 * D, 20 * D, 1.5 * D)
    h = 20 * D
    top = np.array([[(-3, -3, 0), (3, -3, 0), (3, 3, 0)], [(-3, -3, 0), (3, 3, 0), (-3, 3, 0)]]) * D + [0, 0, h]
    floor = top[:, ::-1] - [0, 0, h]
    sides = body[[2, 3, 6, 7, 10, 11, 14, 15]][:, ::-1]  # wound outwards
    write_stl(tmp_path / "solid.stl", np.concatenate([floor, sides, top]) * 1e3)
    write_stl(tmp_path / "gate.stl", (plate + [0, 0, -D]) * 1e3)
    text = TINY.format(outlet="3 d", angle=0.0, discharge=0.6, open_plate="true")
    (tmp_path / "s.toml").write_text(text + '[walls]\nmesh = "solid.stl"\nplate = "gate.stl"\nunits = "mm"\n')
    with pytest.raises(ParameterError, match="walls.mesh") as exc:
        config.load(tmp_path / "s.toml")
    assert "lies inside its material" in str(exc.value)


def test_a_thick_walled_closed_silo_holds_the_fill_in_its_hollow(tmp_path):
    """A silo drawn as a solid (a closed square tube, walls 1 d thick: an inner and an outer face, wound
    outwards of the material) meets every ray twice and holds the fill in its hollow (winding number 0)."""
    sq = np.array([(-1, -1), (1, -1), (1, 1), (-1, 1)], float)
    o, i = (np.column_stack([h * D * sq, np.zeros(4)]) for h in (4.0, 3.0))
    up = np.array([0.0, 0.0, 20 * D])
    tris = []
    for k in range(4):
        n = (k + 1) % 4
        tris += [(o[k] + up, o[n] + up, i[n] + up), (o[k] + up, i[n] + up, i[k] + up),  # top ring, up
                 (i[n], o[n], o[k]), (i[k], i[n], o[k]),  # bottom ring, down
                 (o[k], o[n], o[n] + up), (o[k], o[n] + up, o[k] + up),  # outer face, out
                 (i[n], i[k], i[k] + up), (i[n], i[k] + up, i[n] + up)]  # inner face, towards the axis
    write_stl(tmp_path / "tube.stl", np.array(tris) * 1e3)
    write_stl(tmp_path / "floor.stl", np.array([(i[0], i[1], i[2]), (i[0], i[2], i[3])]) * 1e3)
    text = TINY.format(outlet="3 d", angle=0.0, discharge=0.6, open_plate="true")
    (tmp_path / "t.toml").write_text(text + '[walls]\nmesh = "tube.stl"\nplate = "floor.stl"\nunits = "mm"\n')
    cfg = config.load(tmp_path / "t.toml")  # closed (open = false): a solid, and the fill in its hollow
    assert not walls(cfg)[1].mesh.boundary_bits().any()


def test_a_plate_in_the_fill_region_is_refused(tmp_path):
    body, plate = box_silo(3 * D, 20 * D, 1.5 * D)
    write_stl(tmp_path / "silo.stl", body * 1e3)
    write_stl(tmp_path / "gate.stl", (plate + [0, 0, 5 * D]) * 1e3)
    text = TINY.format(outlet="3 d", angle=0.0, discharge=0.6, open_plate="true")
    (tmp_path / "p.toml").write_text(text + '[walls]\nmesh = "silo.stl"\nplate = "gate.stl"\nunits = "mm"\nopen = true\n')
    with pytest.raises(ParameterError, match="walls.plate"):
        config.load(tmp_path / "p.toml")


def test_pyclog_run_refuses_a_narrow_mesh_before_any_work(tmp_path, capsys):
    """Exit 2 naming the field, and the store it would add to left as it was (refused() compares every file)."""
    box_scene(tmp_path, half=2.8)
    write_runs(tmp_path / "runs.h5", tiny(), [result(1)])
    refused(capsys, ["run", str(tmp_path / "tiny.toml"), "--quiet", "--out", str(tmp_path / "runs.h5")], tmp_path,
            "hopper.diameter", "a hopper.diameter of at most")


def test_a_stored_scene_that_the_check_refuses_is_still_read_back():
    """A run stored before the check (12 facets on the tiny hopper: their chords 0.1 d inside its wall) is read
    back (its resolved values), though a run of that scene is refused."""
    text = tiny(angle=30.0, **{"walls.segments": 24}).to_toml().replace("segments = 24", "segments = 12")
    with pytest.raises(ParameterError, match="walls.segments"):
        config.load(text, is_text=True)
    assert "seed = 7" in config.run_scene_text(text, 7)


# ---- the tessellated hoppers --------------------------------------------------------------------------
@pytest.mark.parametrize("scene, changes", [
    ("tiny", {"walls.segments": 24}), ("tiny", {"walls.segments": 96}),
    ("small", {"walls.segments": 32, "walls.layout": "yade"}), ("small", {"walls.segments": 32}),
    ("paper-cone-30", {"walls.segments": 48}), ("paper-cone-30", {"walls.segments": 96}),
])
def test_the_tessellated_hoppers_hold_their_fill(scene, changes):
    base = tiny(angle=30.0) if scene == "tiny" else (config.load("validation/hopper_small.toml") if scene == "small"
                                                    else presets.get(scene))
    base.with_changes(changes)  # checked at load


def test_too_few_segments_for_stiff_grains_are_refused_with_the_fewest_that_fit():
    """The paper's glass hopper (D0 = 15 d) in 32 facets: their chords lie r0 (1 - cos(pi / 32)) = 0.036 d inside
    the circle, 0.011 d into the fill's grains (which reach to 0.025 d of it), where a glass grain landing at
    the fill's speed overlaps a wall by 0.0014 d only."""
    base = presets.get("paper-cone-30")
    assert overlap_tolerance(base) == pytest.approx(0.00137 * base.d, rel=0.01)
    with pytest.raises(ParameterError, match="walls.segments") as exc:
        base.with_changes({"walls.segments": 32})
    assert "chords 0.03611 d inside" in str(exc.value) and "at least 38 segments fit" in str(exc.value)
    base.with_changes({"walls.segments": 38})


# ---- a run ---------------------------------------------------------------------------------------------
def test_a_box_silo_run_starts_and_stays_with_its_grains_inside(tmp_path, device):
    """3000 steps of the fill in the box silo: every grain starts inside its sides and floor and stays there,
    and no grain is thrown (speeds below the free fall from the top plus the fill's speed). The same fill in the
    box that is refused (half-width 2.8 d) would start with grains across its sides."""
    cfg = config.load(box_scene(tmp_path))
    scene = build_scene(cfg, [3])
    r = scene.radii
    half = 3 * D
    assert (np.abs(scene.positions[:, :2]).max(axis=1) + r <= half).all() and (scene.positions[:, 2] - r > 0).all()
    sim = Simulation(scene, device=device)
    sim.step(3000)  # 0.046 s: the fill falls 1 to 10 d, the lowest grains land on the floor and the plate
    x, v = sim.positions(), sim.velocities()
    assert (x[:, 2] - r).min() < 0.01 * D  # landed
    # inside, to the overlap of these soft grains pressed against a wall (0.0015 d measured)
    assert (np.abs(x[:, :2]).max(axis=1) + r <= half + 0.01 * D).all() and (x[:, 2] - r > -0.01 * D).all()
    assert np.linalg.norm(v, axis=1).max() < math.sqrt(2 * 9.81 * 20 * D) + cfg["protocol"]["fill_speed"]
    across = np.abs(scene.positions[:, :2]).max(axis=1) + r > 2.8 * D  # the fill does not depend on the mesh
    assert across.sum() > 5


def test_a_box_silo_scene_runs_the_whole_protocol(tmp_path, device):
    """Fill, settle, the plate removed, discharge through the square outlet of the STL box: grains leave, and
    the run ends as a run of the analytic hopper does (no instability)."""
    path = box_scene(tmp_path)
    path.write_text(path.read_text().replace("max_discharge_time = 0.6", "max_discharge_time = 0.15"))
    result = run_batch(config.load(path), [1], device=device)[0]
    assert result.settled and result.exited > 0 and result.end_reason in ("clogged", "max_discharge_time", "drained")
