"""Snapshots ParaView opens directly, and a PNG of the outlet region.

Per run (directory seed<seed>/), as VTK XML PolyData (.vtp) with ParaView collections (.pvd) whose
time axis is the simulated time in seconds:

- grains.pvd -> grains_<step>.vtp: the grains as points, with radius (m), velocity (m/s), speed,
  angular_velocity (rad/s) and id;
- contacts.pvd -> contacts_<step>.vtp: the contact network, one line per contact from the centre of
  grain i to the centre of j (or to the contact point on a wall), with the force on i (N), its normal
  and tangential magnitudes, the overlap (m), whether it slides, and the pair;
- walls.vtp: the walls as triangulated surfaces (the plate included, with its wall index);
- at_opening / at_end_<reason> / arch (at a clog) snapshots as single grains_ and contacts_ files.

In ParaView: open grains.pvd, apply "Point Gaussian" with scale array "radius" (or Glyph: sphere,
scale by radius, factor 2); open contacts.pvd and colour the lines by "force_normal" (Tube filter
scaled by it draws force chains); open walls.vtp, opacity 0.3. A replica that has ended is no
longer written.
"""

from __future__ import annotations

from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np


def _array(name, values, kind="Float64"):
    a = np.asarray(values)
    comps = 1 if a.ndim == 1 else a.shape[1]
    fmt = "%.17g" if kind == "Float64" else "%d"
    text = " ".join(fmt % x for x in a.ravel()) if a.size else ""
    return (f'<DataArray type="{kind}" Name={quoteattr(name)} NumberOfComponents="{comps}" format="ascii">'
            f"{text}</DataArray>\n")


def write_vtp(path, points, point_data=None, lines=None, cell_data=None, polys=None, time_s=None, verts=None):
    """A VTK XML PolyData file: points (P, 3) as vertices, or lines ((L, 2) point indices) or
    triangles ((T, 3)); verts: the point indices drawn as vertices beside lines (cell data then runs
    over the vertices first, then the lines); point_data / cell_data: {name: (P,) or (P, 3) array}
    (ints as Int32)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    pts = np.asarray(points, float).reshape(-1, 3)
    n = len(pts)
    parts = ['<?xml version="1.0"?>\n<VTKFile type="PolyData" version="0.1" byte_order="LittleEndian">\n<PolyData>\n']
    if time_s is not None:  # ParaView shows it as the dataset's time
        parts.append(f'<FieldData><DataArray type="Float64" Name="TimeValue" NumberOfTuples="1" format="ascii">'
                     f"{time_s:.17g}</DataArray></FieldData>\n")
    cells = {"Verts": None, "Lines": None, "Polys": None}
    if lines is not None:
        cells["Lines"] = np.asarray(lines, np.int64).reshape(-1, 2)
    elif polys is not None:
        cells["Polys"] = np.asarray(polys, np.int64).reshape(-1, 3)
    if verts is not None:
        cells["Verts"] = np.asarray(verts, np.int64).reshape(-1, 1)
    elif lines is None and polys is None:
        cells["Verts"] = np.arange(n, dtype=np.int64).reshape(-1, 1)
    counts = {k: (0 if v is None else len(v)) for k, v in cells.items()}
    parts.append(f'<Piece NumberOfPoints="{n}" NumberOfVerts="{counts["Verts"]}" NumberOfLines="{counts["Lines"]}" '
                 f'NumberOfStrips="0" NumberOfPolys="{counts["Polys"]}">\n')
    parts.append("<Points>" + _array("Points", pts) + "</Points>\n")
    for kind, conn in cells.items():
        if conn is None:
            continue
        offsets = np.arange(1, len(conn) + 1) * conn.shape[1]
        parts.append(f"<{kind}>" + _array("connectivity", conn.ravel(), "Int64") + _array("offsets", offsets, "Int64")
                     + f"</{kind}>\n")
    for tag, data in (("PointData", point_data), ("CellData", cell_data)):
        if data:
            parts.append(f"<{tag}>" + "".join(_array(k, v, "Int32" if np.asarray(v).dtype.kind in "biu" else "Float64")
                                              for k, v in data.items()) + f"</{tag}>\n")
    parts.append("</Piece>\n</PolyData>\n</VTKFile>\n")
    path.write_text("".join(parts))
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
        "angular_velocity": sim.angular_velocities()[idx], "id": idx.astype(np.int32)}, time_s=sim.time)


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


def walls_vtp(path, walls, extent: float, segments: int = 96):
    """Every wall as triangles, each drawn by its shape (Wall.surface: unbounded planes as squares of
    half-size extent, m, about their point; surfaces of revolution with the given number of segments);
    cell data "wall" is the wall index."""
    pts, tris, index = [], [], []
    base = 0
    for k, w in enumerate(walls):
        p, t = w.surface(extent, segments)
        pts.append(p)
        tris.append(t + base)
        index.extend([k] * len(t))
        base += len(p)
    points = np.concatenate(pts) if pts else np.zeros((0, 3))
    triangles = np.concatenate(tris) if tris else np.zeros((0, 3), np.int64)
    return write_vtp(path, points, polys=triangles.reshape(-1, 3), cell_data={"wall": np.array(index, np.int32)})


def snapshot(sim, path, replica: int = 0):
    """Write the active grains of one replica of a Simulation (a .vtp file; path's suffix is replaced)."""
    return grains_vtp(Path(path).with_suffix(".vtp"), sim, replica)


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

    every: steps between snapshots of grains and contacts (0: none), collected in grains.pvd and
    contacts.pvd; at_events: the packing at opening and at the end, and the arch at a clog;
    picture: a PNG of the outlet region at the end. A replica that has ended is no longer written.
    """

    def __init__(self, cfg, directory, every=0, at_events=False, picture=False):
        from pyclog.hopper.geometry import cone_height

        self.cfg, self.dir = cfg, Path(directory)
        self.every_steps, self.at_events, self.picture = every, at_events, picture
        self.cone_height = cone_height(cfg)
        self._series: dict[int, list] = {}
        self._ended: set[int] = set()
        self._walls_written: set[int] = set()

    def _walls(self, sim, seed):
        if seed not in self._walls_written:
            self._walls_written.add(seed)
            walls_vtp(self.dir / f"seed{seed}" / "walls.vtp", sim.scene.walls, 0.6 * self.cfg["hopper"]["diameter"])

    def _both(self, sim, r, seed, stem):
        d = self.dir / f"seed{seed}"
        self._walls(sim, seed)
        grains_vtp(d / f"grains_{stem}.vtp", sim, r)
        contacts_vtp(d / f"contacts_{stem}.vtp", sim, sim.contacts(r))
        return f"grains_{stem}.vtp", f"contacts_{stem}.vtp"

    def every(self, sim, step, seeds):
        if not self.every_steps:
            return
        for r, seed in enumerate(seeds):
            if seed in self._ended:
                continue
            g, c = self._both(sim, r, seed, f"{step:09d}")
            series = self._series.setdefault(seed, [])
            series.append((sim.time, g, c))
            d = self.dir / f"seed{seed}"
            write_pvd(d / "grains.pvd", [(t, gf) for t, gf, _ in series])
            write_pvd(d / "contacts.pvd", [(t, cf) for t, _, cf in series])

    def opened(self, sim, r, seed):
        if self.at_events:
            self._both(sim, r, seed, "at_opening")

    def ended(self, sim, r, res):
        self._ended.add(res.seed)
        if self.at_events:
            self._both(sim, r, res.seed, f"at_end_{res.end_reason}")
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
