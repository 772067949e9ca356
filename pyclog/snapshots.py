"""Snapshots ParaView opens directly (legacy VTK polydata), and a PNG of the outlet region.

In ParaView: open the .vtk files (a numbered series loads as one time series), then apply
"Point Gaussian" with scale array "radius" (or Glyph: sphere, scale by radius, factor 2).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def write_vtk(path: str | Path, positions, radii, velocities, ids=None, time_s: float | None = None):
    """Grains as VTK points with radius (m), velocity (m/s), speed and id. Binary big-endian."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = np.asarray(positions, ">f8")
    n = len(x)
    ids = np.arange(n) if ids is None else np.asarray(ids)
    v = np.asarray(velocities, ">f8")
    with open(path, "wb") as f:
        title = "pyclog grains" + (f" t={time_s:.6g} s" if time_s is not None else "")
        f.write(f"# vtk DataFile Version 3.0\n{title}\nBINARY\nDATASET POLYDATA\nPOINTS {n} double\n".encode())
        f.write(x.tobytes())
        f.write(f"\nVERTICES {n} {2 * n}\n".encode())
        f.write(np.column_stack([np.ones(n), np.arange(n)]).astype(">i4").tobytes())
        f.write(f"\nPOINT_DATA {n}\nSCALARS radius double 1\nLOOKUP_TABLE default\n".encode())
        f.write(np.asarray(radii, ">f8").tobytes())
        f.write(b"\nSCALARS speed double 1\nLOOKUP_TABLE default\n")
        f.write(np.linalg.norm(np.asarray(velocities, float), axis=1).astype(">f8").tobytes())
        f.write(b"\nSCALARS id int 1\nLOOKUP_TABLE default\n")
        f.write(ids.astype(">i4").tobytes())
        f.write(b"\nVECTORS velocity double\n")
        f.write(v.tobytes())
        f.write(b"\n")
    return path


def snapshot(sim, path, replica: int = 0):
    """Write the active grains of one replica of a Simulation."""
    on = sim.active() & (sim.scene.replica == replica)
    idx = np.flatnonzero(on)
    return write_vtk(path, sim.positions()[idx], sim.scene.radii[idx], sim.velocities()[idx], idx, sim.time)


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

    every: steps between VTK snapshots (0: none); at_events: the packing at opening and at the end;
    picture: a PNG of the outlet region at the end.
    """

    def __init__(self, cfg, directory, every=0, at_events=False, picture=False):
        from .hopper import cone_height

        self.cfg, self.dir = cfg, Path(directory)
        self.every_steps, self.at_events, self.picture = every, at_events, picture
        self.cone_height = cone_height(cfg)

    def every(self, sim, step, seeds):
        if self.every_steps:
            for r, seed in enumerate(seeds):
                snapshot(sim, self.dir / f"seed{seed}" / f"grains_{step:09d}.vtk", r)

    def opened(self, sim, r, seed):
        if self.at_events:
            snapshot(sim, self.dir / f"seed{seed}" / "at_opening.vtk", r)

    def ended(self, sim, r, res):
        if self.at_events:
            snapshot(sim, self.dir / f"seed{res.seed}" / f"at_end_{res.end_reason}.vtk", r)
        if self.picture:
            h = self.cfg["hopper"]
            arch_picture(sim, self.dir / f"seed{res.seed}" / "outlet.png", h["outlet"], h["diameter"],
                         self.cone_height, r, title=f"seed {res.seed}: s = {res.avalanche_size}, {res.end_reason}")
