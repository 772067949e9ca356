"""Snapshots ParaView opens directly, and a PNG of the outlet region.

Per run (directory seed<seed>/), as VTK XML PolyData (.vtp, binary and zlib-compressed, written by
VTK's own writer) with ParaView collections (.pvd) whose time axis is the simulated time in seconds:

- grains.pvd -> grains_<step>.vtp: the grains as points, with radius (m), velocity (m/s), speed,
  angular_velocity (rad/s), force (N) and torque (N m) on each grain, and id; the first frame is the
  fill at t = 0, and the frames at the opening and at the end are in the series too;
- contacts.pvd -> contacts_<step>.vtp: the contact network, one line per contact from the centre of
  grain i to the centre of j (or to the contact point on a wall), with the force on i (N), its normal
  and tangential magnitudes, the overlap (m), whether it slides, and the pair;
- walls.pvd -> walls_<step>.vtp: the walls switched on at each frame, as triangulated surfaces with
  their index and name (the plate is gone from the frames after the opening);
- arch.vtp (at a clog): the grains around the outlet and their contacts.

In ParaView: open grains.pvd, apply "Point Gaussian" with scale array "radius" (or Glyph: sphere,
scale by radius, factor 2); open contacts.pvd and colour the lines by "force_normal" (Tube filter
scaled by it draws force chains); open walls.pvd, opacity 0.3. A replica that has ended is no
longer written.

The writer is VTK's (the `vtk` package: `pip install 'pyclog-dem[vtk]'`); without it, asking for
snapshots is refused before any work (require_writer).
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from pyclog.errors import PyclogError

VTK_MISSING = ("snapshots are written by VTK, which is not installed: pip install vtk "
               "(or install pyclog-dem[vtk])")


def require_writer() -> None:
    """PyclogError when VTK's writer is missing (checked before any work)."""
    try:
        import vtkmodules.vtkIOXML  # noqa: F401
    except ImportError:
        raise PyclogError(VTK_MISSING) from None


def _vtk_array(name: str, values):
    from vtkmodules.util.numpy_support import numpy_to_vtk

    a = np.asarray(values)
    if a.dtype.kind in "biu":
        a = a.astype(np.int32)
    elif a.dtype.kind in "US":  # names: one string per tuple
        from vtkmodules.vtkCommonCore import vtkStringArray

        out = vtkStringArray()
        out.SetName(name)
        for v in a.ravel():
            out.InsertNextValue(str(v))
        return out
    else:
        a = a.astype(np.float64)
    comps = 1 if a.ndim == 1 else int(np.prod(a.shape[1:]))
    out = numpy_to_vtk(np.ascontiguousarray(a.reshape(len(a), comps)), deep=True)
    out.SetName(name)
    return out


def _cells(conn):
    from vtkmodules.util.numpy_support import numpy_to_vtkIdTypeArray
    from vtkmodules.vtkCommonDataModel import vtkCellArray

    conn = np.asarray(conn, np.int64)
    cells = vtkCellArray()
    if len(conn):
        offsets = np.arange(0, conn.size + 1, conn.shape[1], dtype=np.int64)
        cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True), numpy_to_vtkIdTypeArray(conn.ravel(), deep=True))
    return cells


def write_vtp(path, points, point_data=None, lines=None, cell_data=None, polys=None, time_s=None, verts=None):
    """A VTK XML PolyData file (binary, zlib): points (P, 3) as vertices, or lines ((L, 2) point
    indices) or triangles ((T, 3)); verts: the point indices drawn as vertices beside lines (cell
    data then runs over the vertices first, then the lines); point_data / cell_data: {name: (P,) or
    (P, 3) array} (ints as Int32, strings as a string array); time_s: the dataset's time (s)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkPolyData
    from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pts = np.asarray(points, float).reshape(-1, 3)
    poly = vtkPolyData()
    vp = vtkPoints()
    vp.SetData(numpy_to_vtk(np.ascontiguousarray(pts), deep=True))
    poly.SetPoints(vp)
    if verts is not None:
        poly.SetVerts(_cells(np.asarray(verts).reshape(-1, 1)))
    elif lines is None and polys is None:
        poly.SetVerts(_cells(np.arange(len(pts)).reshape(-1, 1)))
    if lines is not None:
        poly.SetLines(_cells(np.asarray(lines).reshape(-1, 2)))
    elif polys is not None:
        poly.SetPolys(_cells(np.asarray(polys).reshape(-1, 3)))
    for target, data in ((poly.GetPointData(), point_data), (poly.GetCellData(), cell_data)):
        for name, values in (data or {}).items():
            target.AddArray(_vtk_array(name, values))
    if time_s is not None:  # ParaView shows it as the dataset's time
        poly.GetFieldData().AddArray(_vtk_array("TimeValue", np.array([float(time_s)])))
    w = vtkXMLPolyDataWriter()
    w.SetFileName(str(path))
    w.SetInputData(poly)
    w.SetDataModeToAppended()
    w.EncodeAppendedDataOff()  # raw bytes, not base64
    w.SetCompressorTypeToZLib()
    if not w.Write():
        raise OSError(f"VTK could not write {path}")
    return path


def write_pvd(path, entries):
    """A ParaView collection: entries = [(time_s, file name relative to the .pvd), ...]."""
    rows = "".join(f'<DataSet timestep="{t:.17g}" group="" part="0" file={quoteattr(str(f))}/>\n' for t, f in entries)
    Path(path).write_text('<?xml version="1.0"?>\n<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">\n'
                          f"<Collection>\n{rows}</Collection>\n</VTKFile>\n")
    return Path(path)


def grains_vtp(path, sim, replica: int = 0, keep=None):
    """The active grains of one replica (optionally only where keep is True) with their fields."""
    on = sim.active() & (sim.scene.replica == replica)
    if keep is not None:
        on &= keep
    idx = np.flatnonzero(on)
    v = sim.velocities()[idx]
    return write_vtp(path, sim.positions()[idx], {
        "radius": sim.scene.radii[idx], "velocity": v, "speed": np.linalg.norm(v, axis=1),
        "angular_velocity": sim.angular_velocities()[idx], "force": sim.forces()[idx],
        "torque": sim.torques()[idx], "id": idx.astype(np.int32)}, time_s=sim.time)


def contacts_vtp(path, sim, contacts, time_s=None):
    """The contact network: a line per contact, centre of i to centre of j (or to the wall contact point)."""
    x = sim.positions()
    c = contacts
    ends = np.where((c.other >= 0)[:, None], x[np.maximum(c.other, 0)], c.point) if len(c) else np.zeros((0, 3))
    pts = np.concatenate([x[c.grain], ends]) if len(c) else np.zeros((0, 3))
    lines = np.column_stack([np.arange(len(c)), len(c) + np.arange(len(c))])
    fn = np.einsum("ij,ij->i", c.normal_force, c.normal) if len(c) else np.zeros(0)
    return write_vtp(path, pts, lines=lines, cell_data={
        "force": c.force, "force_normal": fn, "force_tangential": np.linalg.norm(c.tangential_force, axis=1),
        "overlap": c.overlap, "slides": c.slides.astype(np.int32), "grain": c.grain.astype(np.int32),
        "other": c.other.astype(np.int32), "wall": c.wall.astype(np.int32)},
        time_s=sim.time if time_s is None else time_s)


def walls_vtp(path, walls, extent: float, segments: int = 96, enabled=None, time_s=None, shifts=None):
    """The walls (those where enabled is True, default all) as triangles, each drawn by its shape
    (Wall.surface: unbounded planes as squares of half-size extent, m, about their point; surfaces of
    revolution with the given number of segments; meshes as their triangles, moved by shifts[k], m, where
    given: Simulation.wall_shift); cell data "wall" is the wall's index in the scene, "name" its name."""
    pts, tris, index, names = [], [], [], []
    base = 0
    for k, w in enumerate(walls):
        if enabled is not None and not enabled[k]:
            continue
        p, t = w.surface(extent, segments)
        if shifts is not None:
            p = p + np.asarray(shifts[k], float)
        pts.append(p)
        tris.append(t + base)
        base += len(p)
        index += [k] * len(t)
        names += [w.name] * len(t)
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    return write_vtp(path, points, polys=np.concatenate(tris) if tris else np.zeros((0, 3), np.int64),
                     cell_data={"wall": np.array(index, np.int32), "name": np.array(names, dtype=str)}, time_s=time_s)


def wall_shifts(sim, replica: int):
    """Each wall's displacement from its start position now, m (moving mesh walls; zero for the rest)."""
    return [sim.wall_shift(k, replica) for k in range(sim.n_walls)]


def snapshot(sim, path, replica: int = 0, contacts: bool = False, walls: bool = False,
             wall_extent: float | None = None) -> list[Path]:
    """Write one replica of a Simulation now: its active grains (PATH.vtp, the suffix replaced), and
    optionally its contact network (PATH_contacts.vtp) and the walls switched on for it
    (PATH_walls.vtp; planes drawn wall_extent m around their point, default: the grains' extent).
    Returns the paths written."""
    path = Path(path).with_suffix(".vtp")
    out = [grains_vtp(path, sim, replica)]
    if contacts:
        out.append(contacts_vtp(path.with_name(path.stem + "_contacts.vtp"), sim, sim.contacts(replica)))
    if walls:
        if wall_extent is None:
            x = sim.positions()[sim.active()]
            wall_extent = float(np.abs(x).max()) if len(x) else 0.01
        out.append(walls_vtp(path.with_name(path.stem + "_walls.vtp"), sim.scene.walls, wall_extent,
                             enabled=sim.wall_enabled_for(replica), time_s=sim.time, shifts=wall_shifts(sim, replica)))
    return out


def arch_picture(sim, path, outlet_diameter: float, hopper_diameter: float, cone_height: float,
                 replica: int = 0, title: str = ""):
    """A side view (x-z) of the grains in a slab |y| < d around the outlet, coloured by speed."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    on = sim.active() & (sim.scene.replica == replica)
    x, v, r = sim.positions()[on], sim.velocities()[on], sim.scene.radii[on]
    d = 2 * float(r.max()) if len(r) else outlet_diameter / 3
    height = cone_height + 3 * outlet_diameter
    keep = (np.abs(x[:, 1]) < d) & (x[:, 2] < height)
    fig, ax = plt.subplots(figsize=(6, 5))
    circles = [Circle((xi[0] / d, xi[2] / d), ri / d) for xi, ri in zip(x[keep], r[keep], strict=True)]
    pc = PatchCollection(circles, cmap="viridis", edgecolor="k", linewidth=0.3)
    speed = np.linalg.norm(v[keep], axis=1) if keep.any() else np.zeros(0)
    pc.set_array(speed)
    ax.add_collection(pc)
    r0, ro = 0.5 * hopper_diameter / d, 0.5 * outlet_diameter / d
    wall_x = [-r0, -r0, -ro, None, ro, r0, r0]
    wall_z = [height / d, cone_height / d, 0, None, 0, cone_height / d, height / d]
    ax.plot([w for w in wall_x[:3]], wall_z[:3], "k-", lw=2)
    ax.plot(wall_x[4:], wall_z[4:], "k-", lw=2)
    ax.set_xlim(-r0 - 0.5, r0 + 0.5)
    ax.set_ylim(-2, height / d)
    ax.set_aspect("equal")
    ax.set_xlabel("x / d")
    ax.set_ylabel("z / d")
    ax.set_title(title or f"outlet region at t = {sim.time:.3f} s (slab |y| < d)")
    fig.colorbar(pc, ax=ax, label="speed (m/s)")
    fig.tight_layout()
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


class OutputFiles:
    """Protocol hooks that write snapshots and pictures into directory/seed<seed>/.

    every: steps between snapshots of grains, contacts and walls (0: none), from t = 0, collected in
    grains.pvd, contacts.pvd and walls.pvd; at_events: the packing at the opening and at the end
    (in the series too), and the arch at a clog; picture: a PNG of the outlet region at the end. A
    replica that has ended is no longer written."""

    def __init__(self, cfg, directory, every=0, at_events=False, picture=False):
        from pyclog.hopper.geometry import cone_height

        if every or at_events:
            require_writer()
        self.cfg, self.dir = cfg, Path(directory)
        self.every_steps, self.at_events, self.picture = every, at_events, picture
        self.cone_height = cone_height(cfg)
        self._series: dict[int, list] = {}  # seed: [(time, grains file, contacts file, walls file)]
        self._walls: dict[int, tuple] = {}  # seed: (walls switched on, their file) of the last frame
        self._ended: set[int] = set()

    def _walls_file(self, sim, r, seed, stem) -> str:
        """The walls of this frame: the file of the last frame while the same walls are on, else a new one."""
        shifts = wall_shifts(sim, r)
        on = (tuple(bool(x) for x in sim.wall_enabled_for(r)), tuple(tuple(float(c) for c in s) for s in shifts))
        last = self._walls.get(seed)
        if last is not None and last[0] == on:
            return last[1]
        name = f"walls_{stem}.vtp"
        walls_vtp(self.dir / f"seed{seed}" / name, sim.scene.walls, 0.6 * self.cfg["hopper"]["diameter"],
                  enabled=on[0], time_s=sim.time, shifts=shifts)
        self._walls[seed] = (on, name)
        return name

    def _frame(self, sim, r, seed, stem):
        d = self.dir / f"seed{seed}"
        grains_vtp(d / f"grains_{stem}.vtp", sim, r)
        contacts_vtp(d / f"contacts_{stem}.vtp", sim, sim.contacts(r))
        series = self._series.setdefault(seed, [])
        series.append((sim.time, f"grains_{stem}.vtp", f"contacts_{stem}.vtp", self._walls_file(sim, r, seed, stem)))
        series.sort(key=lambda e: e[0])
        for k, kind in enumerate(("grains", "contacts", "walls"), start=1):
            write_pvd(d / f"{kind}.pvd", [(e[0], e[k]) for e in series])

    def every(self, sim, step, seeds):
        if not self.every_steps:
            return
        for r, seed in enumerate(seeds):
            if seed not in self._ended:
                self._frame(sim, r, seed, f"{step:09d}")

    def opened(self, sim, r, seed):
        if self.at_events:
            self._frame(sim, r, seed, "at_opening")

    def ended(self, sim, r, res):
        self._ended.add(res.seed)
        if self.at_events:
            self._frame(sim, r, res.seed, f"at_end_{res.end_reason}")
            if getattr(res, "arch", None):
                write_arch_vtp(self.dir / f"seed{res.seed}" / "arch.vtp", res.arch, sim.time)
        if self.picture:
            h = self.cfg["hopper"]
            arch_picture(sim, self.dir / f"seed{res.seed}" / "outlet.png", h["outlet"], h["diameter"],
                         self.cone_height, r, title=f"seed {res.seed}: s = {res.avalanche_size}, {res.end_reason}")


def write_arch_vtp(path, arch: dict, time_s: float | None = None):
    """The arch as one VTK PolyData file: the region grains as vertices (radius, role, id) and their
    contacts as lines (grain centre to partner centre or to the wall contact point) with the force
    (the record of pyclog.hopper.arch.outlet_arch)."""
    ids, pos = arch["grain_id"], arch["position"]
    n, cg, co = len(ids), arch["contact_grain"], arch["contact_other"]
    where = {int(g): k for k, g in enumerate(ids)}
    wall_pts = arch["contact_point"][co < 0]
    points = np.concatenate([pos.reshape(-1, 3), wall_pts.reshape(-1, 3)])
    start = np.array([where[int(g)] for g in cg], np.int64)
    end = np.empty(len(cg), np.int64)
    end[co >= 0] = [where[int(g)] for g in co[co >= 0]]
    end[co < 0] = n + np.arange(int((co < 0).sum()))
    m = len(cg)
    radius = np.concatenate([arch["radius"], np.zeros(len(wall_pts))])
    role = np.concatenate([arch["role"], np.full(len(wall_pts), -1)]).astype(np.int32)
    grain = np.concatenate([ids, np.full(len(wall_pts), -1)]).astype(np.int32)
    force = np.concatenate([np.zeros((n, 3)), arch["contact_force"].reshape(-1, 3)])
    return write_vtp(path, points, point_data={"radius": radius, "role": role, "id": grain},
                     lines=np.column_stack([start, end]), verts=np.arange(n),
                     cell_data={"force": force, "force_normal": np.concatenate([np.zeros(n), arch["contact_normal_force"]]),
                                "is_contact": np.concatenate([np.zeros(n), np.ones(m)]).astype(np.int32)},
                     time_s=time_s)
