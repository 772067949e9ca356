"""VTK output read back: grains with spins, the contact network, walls, the .pvd time series with the
simulated time, and the arch at a clog (pyclog.hopper.arch), with its count stored per run."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import numpy as np
import pytest
from tiny_hopper import TINY, tiny

from pyclog import Plane, Scene, Simulation, cli
from pyclog.core.constants import GRAVITY
from pyclog.hopper.arch import ROLE_LOAD_CARRIER, ROLE_OVER_HOLE, outlet_arch, same_arch
from pyclog.hopper.protocol import run_batch
from pyclog.hopper.snapshots import OutputFiles, contacts_vtp, grains_vtp, walls_vtp
from pyclog.results.store import read_arches, read_runs, write_runs

R = 0.5e-3


def read_vtp(path):
    """A .vtp file read back by VTK's own reader: points, cells, the named arrays and the time."""
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    reader = vtkXMLPolyDataReader()
    reader.SetFileName(str(path))
    reader.Update()
    poly = reader.GetOutput()

    def arrays(data):
        out = {}
        for k in range(data.GetNumberOfArrays()):
            a = data.GetAbstractArray(k)
            if a.IsA("vtkStringArray"):
                out[a.GetName()] = np.array([a.GetValue(i) for i in range(a.GetNumberOfValues())])
            else:
                out[a.GetName()] = vtk_to_numpy(a)
        return out

    pts = poly.GetPoints()
    res = {"n_points": poly.GetNumberOfPoints(),
           "points": vtk_to_numpy(pts.GetData()).reshape(-1, 3) if pts is not None else np.zeros((0, 3)),
           "point_data": arrays(poly.GetPointData()), "cell_data": arrays(poly.GetCellData())}
    for kind, cells in (("verts", poly.GetVerts()), ("lines", poly.GetLines()), ("polys", poly.GetPolys())):
        if cells.GetNumberOfCells():
            offsets = vtk_to_numpy(cells.GetOffsetsArray())
            conn = vtk_to_numpy(cells.GetConnectivityArray())
            res[kind] = np.split(conn, offsets[1:-1])
    field = arrays(poly.GetFieldData())
    res["time"] = float(field["TimeValue"][0]) if "TimeValue" in field else None
    return res


def cluster():
    rng = np.random.default_rng(5)
    g = np.arange(3) * 2 * R * (1 - 2e-4)
    pos = np.array([[a, b, c] for a in g for b in g for c in g]) + R * (1 - 1e-4)
    return Scene(positions=pos, radii=R, velocities=rng.normal(0, 0.05, pos.shape),
                 angular_velocities=rng.normal(0, 200, pos.shape), walls=(Plane(),), dt=2e-8)


def test_grains_and_contacts_files_read_back(device, tmp_path):
    sim = Simulation(cluster(), device=device)
    sim.step(100)
    g = read_vtp(grains_vtp(tmp_path / "g.vtp", sim))
    assert g["n_points"] == 27 and g["time"] == pytest.approx(sim.time, rel=1e-15)
    np.testing.assert_array_equal(g["points"], sim.positions())
    np.testing.assert_array_equal(g["point_data"]["angular_velocity"], sim.angular_velocities())
    np.testing.assert_array_equal(g["point_data"]["velocity"], sim.velocities())
    np.testing.assert_array_equal(g["point_data"]["radius"], sim.scene.radii)
    np.testing.assert_array_equal(g["point_data"]["force"], sim.forces())  # the force and torque on each grain
    np.testing.assert_array_equal(g["point_data"]["torque"], sim.torques())
    assert np.abs(sim.forces()).max() > 0
    head = (tmp_path / "g.vtp").read_bytes()[:2000]  # binary and compressed by VTK's zlib compressor
    assert b'compressor="vtkZLibDataCompressor"' in head and b'format="appended"' in head
    c = sim.contacts()
    f = read_vtp(contacts_vtp(tmp_path / "c.vtp", sim, c))
    assert len(f["lines"]) == len(c) > 0
    np.testing.assert_array_equal(f["cell_data"]["force"], c.force)
    x = sim.positions()
    for k, (a, b) in enumerate(f["lines"]):
        np.testing.assert_array_equal(f["points"][a], x[c.grain[k]])
        end = x[c.other[k]] if c.other[k] >= 0 else c.point[k]
        np.testing.assert_array_equal(f["points"][b], end)
    np.testing.assert_array_equal(f["cell_data"]["slides"], c.slides.astype(int))


def test_walls_are_triangulated_on_their_surfaces(tmp_path):
    cfg = tiny(angle=30.0)
    from pyclog.hopper.geometry import walls

    w = walls(cfg)
    f = read_vtp(walls_vtp(tmp_path / "w.vtp", w, 0.01, segments=32))
    assert set(f["cell_data"]["wall"]) == {0, 1, 2}
    names = dict(zip(f["cell_data"]["wall"], f["cell_data"]["name"], strict=True))
    assert names == {k: wall.name for k, wall in enumerate(w)} and "plate" in names.values()
    for tri, k in zip(f["polys"], f["cell_data"]["wall"], strict=True):
        p = f["points"][tri]
        rho = np.hypot(p[:, 0], p[:, 1])
        if k == 2:  # the cylinder
            np.testing.assert_allclose(rho, w[2].radius, rtol=1e-12)
        if k == 1:  # the cone: rho grows linearly from the outlet to the cylinder
            np.testing.assert_allclose(rho, w[1].r_low + (w[1].r_high - w[1].r_low) * p[:, 2] / w[1].z_high, rtol=1e-9)


@pytest.fixture(scope="module")
def clogged_run(device, tmp_path_factory):
    """Two seeds of the tiny hopper with every output on; seed 1 clogs at D = 3 d."""
    out = tmp_path_factory.mktemp("snaps")
    cfg = tiny(discharge=0.3)
    hooks = OutputFiles(cfg, out, every=3000, at_events=True)
    results = run_batch(cfg, [1, 2], device=device, hooks=hooks, snapshot_every=3000)
    return cfg, results, out


def _series(d, kind):
    root = ET.parse(d / f"{kind}.pvd").getroot()
    return [(float(e.get("timestep")), e.get("file")) for e in root.iter("DataSet")]


def test_time_series_start_at_zero_hold_every_frame_and_skip_ended_replicas(clogged_run):
    cfg, results, out = clogged_run
    for res in results:
        d = out / f"seed{res.seed}"
        entries = _series(d, "grains")
        assert entries and all((d / f).exists() for _, f in entries)
        times = [t for t, _ in entries]
        # from the fill at t = 0, written while the replica ran, never after its end (the batch goes on
        # for the other seed)
        assert times[0] == 0.0 and times == sorted(times) and times[-1] <= res.end_time_s
        files = [f for _, f in entries]
        assert "grains_at_opening.vtp" in files and f"grains_at_end_{res.end_reason}.vtp" == files[-1]
        assert {f for f in (p.name for p in d.glob("grains_*.vtp"))} == set(files)  # every frame is in the series
        for t, f in entries:  # the collection's time is the simulated time written in each file
            assert read_vtp(d / f)["time"] == pytest.approx(t, rel=1e-15)
        assert [t for t, _ in _series(d, "contacts")] == times
        walls = _series(d, "walls")
        assert [t for t, _ in walls] == times
        for (t, f), (_, g) in zip(walls, entries, strict=True):  # the plate until the opening, gone after it
            names = set(read_vtp(d / f)["cell_data"]["name"])
            assert {"bottom", "cylinder"} <= names  # every wall named
            opened = t > res.open_time_s or g == "grains_at_opening.vtp"  # a frame of the opening step may precede it
            assert ("plate" in names) != opened, (t, res.open_time_s, g, names)


def test_arch_is_recorded_counted_stored_and_written(clogged_run, tmp_path):
    cfg, results, out = clogged_run
    clogged = [r for r in results if r.clogged]
    assert clogged, "the tiny hopper at D = 3 d clogs"
    for res in clogged:
        a = res.arch
        D = cfg["hopper"]["outlet"]
        assert np.all(np.linalg.norm(a["position"], axis=1) < D)
        assert (a["role"] == ROLE_OVER_HOLE).any() or (a["role"] == ROLE_LOAD_CARRIER).any()
        assert res.arch_load_grains == len(a["load_grains"]) == int((a["role"] == ROLE_LOAD_CARRIER).sum())
        assert res.arch_load_grains >= 1  # an arch stands on the rim
        # every load carrier touches a wall near the rim
        for gid in a["load_grains"]:
            k = (a["contact_grain"] == gid) & (a["contact_wall"] >= 0)
            p = a["contact_point"][k]
            assert np.any(np.hypot(np.hypot(p[:, 0], p[:, 1]) - D / 2, p[:, 2]) <= cfg.d)
        f = read_vtp(out / f"seed{res.seed}" / "arch.vtp")
        assert len(f["verts"]) == len(a["grain_id"]) and len(f["lines"]) == len(a["contact_grain"])
        assert int((f["point_data"]["role"] == ROLE_LOAD_CARRIER).sum()) == res.arch_load_grains
    for res in results:
        assert (res.arch is None) == (not res.clogged)
    path = tmp_path / "runs.h5"
    write_runs(path, cfg, results)
    back = {r["seed"]: r for r in read_runs(path)}
    for res in results:
        assert back[res.seed]["arch_load_grains"] == res.arch_load_grains
        assert same_arch(back[res.seed]["arch"], res.arch)  # the arch itself is stored, bitwise
    assert sorted(read_arches(path)) == sorted(r["run_id"] for r in back.values() if r["clogged"])


def test_analyze_reports_the_arch_distribution(clogged_run, tmp_path):
    cfg, results, _ = clogged_run
    path = tmp_path / "runs.h5"
    write_runs(path, cfg, results)
    from pyclog.analysis import analyze

    res = analyze(read_runs(path), tmp_path / "an", n_boot=50, draw=False)
    text = (tmp_path / "an" / "report.md").read_text()
    assert res["arches"][0]["n_with_arch"] == sum(r.clogged for r in results)
    assert "## Arches at the clog" in text
    k = [r.arch_load_grains for r in results if r.clogged][0]
    assert f"{k}: " in text


def test_arch_of_a_hand_built_arch(device):
    """Three grains bridging a 1.2 d hole in a flat bottom: two feet resting on the bottom 0.3 d from the
    rim and a keystone over the hole resting on both. The two feet carry the keystone onto the rim."""
    from pyclog.core.walls import Annulus

    d = 2 * R
    D = 1.2 * d
    squeeze = 1 - 1e-4  # small overlaps: every contact is loaded
    foot = D / 2 + 0.3 * d
    z_foot = R * squeeze
    z_key = z_foot + np.sqrt((d * squeeze) ** 2 - foot**2)
    pos = [[-foot, 0, z_foot], [foot, 0, z_foot], [0, 0, z_key]]
    scene = Scene(positions=pos, radii=R, walls=(Annulus(z=0.0, r_inner=D / 2, r_outer=0.01, inner_edge=True),),
                  dt=1e-8, gravity=(0, 0, -GRAVITY))
    sim = Simulation(scene, device=device)
    a = outlet_arch(sim, 0, D, d)
    assert sorted(a["load_grains"].tolist()) == [0, 1]
    assert a["role"].tolist() == [ROLE_LOAD_CARRIER, ROLE_LOAD_CARRIER, ROLE_OVER_HOLE]
    # without the keystone nothing is held over the hole: no load carriers
    sim = Simulation(Scene(positions=pos[:2], radii=R, walls=scene.walls, dt=1e-8), device=device)
    assert len(outlet_arch(sim, 0, D, d)["load_grains"]) == 0


def test_cli_snapshots(tmp_path, device):
    scene = tmp_path / "tiny.toml"
    scene.write_text(TINY.format(outlet="3 d", angle=0.0, discharge=0.2, open_plate="true"))
    snaps = tmp_path / "snaps"
    assert cli.main(["run", str(scene), "--quiet", "--out", "", "--snapshots", str(snaps),
                     "--set", "output.snapshot_every=5000"]) == 0
    files = set(p.name for p in (snaps / "seed1").iterdir())
    assert {"grains_at_opening.vtp", "contacts_at_opening.vtp", "walls_000000000.vtp", "walls.pvd", "grains.pvd",
            "contacts.pvd", "outlet.png"} <= files
