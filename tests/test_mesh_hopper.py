"""Hopper scenes with mesh walls: [walls] files read and checked at load, the tessellated paper hopper,
the plate's rim guard, a sliding gate through the protocol, and the walls in the VTK snapshots."""

from __future__ import annotations

import numpy as np
import pytest
from test_snapshots import read_vtp
from tiny_hopper import TINY, tiny

from pyclog import ParameterError, Scene, Simulation
from pyclog.core.stl import write_stl
from pyclog.hopper import config
from pyclog.hopper.geometry import walls
from pyclog.hopper.protocol import run_batch
from pyclog.hopper.snapshots import snapshot


def body_stl(tmp_path, cfg, scale=1e3, name="body.stl", shift=(0.0, 0.0, 0.0)):
    """The tessellated body of cfg's hopper written as an STL in mm (scale 1e3), moved by shift (m)."""
    body = walls(cfg.with_changes({"walls.segments": 24}))[1].mesh
    return write_stl(tmp_path / name, (body.vertices[body.triangles] + shift) * scale)


def scene_text(tmp_path, walls_section):
    text = TINY.format(outlet="3 d", angle=30.0, discharge=0.6, open_plate="true") + "[walls]\n" + walls_section
    path = tmp_path / "scene.toml"
    path.write_text(text)
    return path


def test_a_scene_takes_its_walls_from_an_stl_file(tmp_path):
    """The body read from an STL in mm, its outlet centre stated in the file's coordinates, lands where
    the tessellated hopper is (the files' coordinates moved so the outlet centre is the origin)."""
    cfg = tiny(outlet="3 d", angle=30.0)
    body_stl(tmp_path, cfg, shift=(0.01, -0.02, 0.005))
    loaded = config.load(scene_text(tmp_path, 'mesh = "body.stl"\nunits = "mm"\nopen = true\n'
                                    'outlet_x = "10 mm"\noutlet_y = "-20 mm"\noutlet_z = "5 mm"\n'))
    plate, body = walls(loaded)
    twin = walls(cfg.with_changes({"walls.segments": 24}))[1].mesh
    np.testing.assert_allclose(body.mesh.vertices, twin.vertices, atol=1e-9)
    assert body.guard == 0 and plate.name == "plate"


def test_a_mesh_files_content_is_part_of_the_configuration(tmp_path, monkeypatch):
    """The scene text names the file by absolute path and SHA-256: a changed file is another configuration
    (other run ids), a stored text whose file changed is refused, and a text loaded elsewhere (a worker,
    another folder) finds the same file."""
    cfg = tiny(outlet="3 d", angle=30.0)
    body_stl(tmp_path, cfg)
    loaded = config.load(scene_text(tmp_path, 'mesh = "body.stl"\nunits = "mm"\nopen = true\n'))
    w = loaded["walls"]
    assert w["mesh"] == str((tmp_path / "body.stl").resolve()) and len(w["mesh_sha256"]) == 64
    text = loaded.to_toml()
    monkeypatch.chdir(tmp_path.parent)  # elsewhere: the stored text still finds the file
    again = config.load(text, is_text=True)
    assert config.config_digest(again) == config.config_digest(loaded)
    body_stl(tmp_path, cfg, shift=(0.0, 0.0, 1e-4))  # the file changes under the same name (raised 0.1 d: a
    # shift across would put a wall into the fill region, refused by pyclog.hopper.mesh_fill)
    with pytest.raises(ParameterError, match="walls.mesh_sha256"):
        config.load(text, is_text=True)
    changed = config.load(scene_text(tmp_path, 'mesh = "body.stl"\nunits = "mm"\nopen = true\n'))
    assert config.config_digest(changed) != config.config_digest(loaded)


@pytest.mark.parametrize("section, message", [
    ('mesh = "missing.stl"\nopen = true\nunits = "mm"\n', "not found"),
    ('mesh = "body.stl"\nunits = "mm"\n', "open mesh"),
    ('mesh = "body.stl"\nunits = "um"\nopen = true\n', "units"),
    ('mesh = "body.stl"\nunits = "mm"\nopen = true\nsegments = 12\n', "segments"),
    ('plate_opening = "slide"\n', "only a mesh plate slides"),
    ('units = "furlong"\n', "walls.units"),
])
def test_bad_wall_files_are_refused_at_load(tmp_path, section, message):
    body_stl(tmp_path, tiny(outlet="3 d", angle=30.0))
    with pytest.raises(ParameterError, match=message):
        config.load(scene_text(tmp_path, section))


def test_scenes_without_walls_keep_their_text_and_digest():
    cfg = tiny()
    assert "[walls]" not in cfg.to_toml()
    assert "[walls]" in cfg.with_changes({"walls.segments": 24}).to_toml()


def test_the_plate_guards_the_outlet_rim_of_a_mesh_hopper(device):
    """A flat-bottomed hopper: a grain on the plate whose sphere reaches over the outlet rim feels the
    plate alone while the plate is there (the body's rim is guarded), as in the analytic hopper; once the
    plate is gone it rests on the rim: an edge of the 96-gon next to its vertex at the grain's azimuth,
    whose force is the analytic rim's within the polygon's departure from the circle (the edge's
    midpoint lies r (1 - cos(pi / 96)) = 5e-4 r inside it: 2e-3 of the force)."""
    cfg = tiny(outlet="3 d", angle=0.0)
    d = cfg.d
    pos = np.array([[1.49 * d, 0.0, 0.499 * d]])
    results = []
    for ws in (walls(cfg), walls(cfg.with_changes({"walls.segments": 96}))):
        sim = Simulation(Scene(positions=pos, radii=0.5 * d, walls=ws), device=device)
        before = sim.forces()[0]
        sim.set_wall(0, False)
        sim._compute_forces(0.0)
        results.append((before, sim.forces()[0]))
    (plate_a, rim_a), (plate_m, rim_m) = results
    assert plate_a[0] == 0 and plate_a[2] > 0  # the plate alone
    assert np.abs(plate_m - plate_a).max() <= 1e-9 * plate_a[2]
    assert rim_a[0] < 0 and rim_a[2] > 0  # the rim alone, pushing in and up
    assert np.abs(rim_m - rim_a).max() <= 2e-3 * np.abs(rim_a).max()


def test_a_sliding_gate_opens_the_tessellated_hopper_and_shows_in_the_snapshots(tmp_path, device):
    """The whole protocol with the plate slid away at 0.5 m/s over 5 d: grains flow out (the gate
    opened); and a snapshot draws the plate where it has gone, the body where it stands."""
    cfg = tiny(outlet="4 d", angle=30.0, discharge=0.15, **{"walls.segments": 24, "walls.plate_opening": "slide",
                                                             "walls.plate_speed": 0.5, "walls.plate_travel": "5 d"})
    result = run_batch(cfg, [1], device=device)[0]
    assert result.exited > 0
    ws = walls(cfg)
    sim = Simulation(Scene(positions=np.array([[0, 0, 0.01]]), radii=0.5 * cfg.d, walls=ws), device=device)
    sim.start_wall_motion(0)
    sim.step(40)
    moved = sim.wall_shift(0)
    np.testing.assert_allclose(moved, [0.5 * 40 * sim.dt, 0, 0], rtol=1e-12)
    drawn = read_vtp(snapshot(sim, tmp_path / "frame", walls=True)[-1])
    plate_points = len(ws[0].mesh.vertices)
    np.testing.assert_allclose(drawn["points"][:plate_points], ws[0].mesh.vertices + moved, atol=1e-9)
    np.testing.assert_allclose(drawn["points"][plate_points:], ws[1].mesh.vertices, atol=1e-12)
