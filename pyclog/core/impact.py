"""The impact harness: binary collisions, many at once as replicas of one scene, on a backend, with
what they measure (restitution, peak force, peak overlap, contact duration, rebound spin).

A backend is an OpenCL device (pyopencl.Device, or None for the default one) with a precision, or
REFERENCE, the float64 NumPy reference (pyclog.core.backends: the same law, walls and integrator
written plainly). `pyclog validate`, `pyclog tradeoff` and the tests set up their
impacts here, so an impact means the same thing, and is measured the same way, in all three.

Geometry, no gravity:
  "ss"  two spheres head-on along the axis `axis` (0 x, 2 z), grain 0 of radius R, grain 1 of radius
        R * radius_ratio beyond it, at zero total momentum. Placed as YADE's restitution script does
        (centre None: grain 0 at the origin) or about the point `centre` midway across the initial gap
        (the trade-off study's layout, where float32 coordinates are those of a grain in a hopper);
  "sw"  one sphere falling onto the plane z = 0 with normal speed v_n and tangential speed v_t (x).
The initial surface gap is (2 + phase) v_n dt (as in validation/yade/restitution.py): first touch
within about three steps, at a fraction `phase` of a step that the caller can vary.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from pyclog.core import materials as mat
from pyclog.core.backends import REFERENCE, ReferenceRun
from pyclog.core.materials import Material
from pyclog.core.scene import Scene
from pyclog.core.walls import Plane
from pyclog.errors import InstabilityError


@dataclass
class Impact:
    """One binary collision ("ss" sphere-sphere or "sw" sphere-wall, see the module docstring); speeds m/s,
    lengths m. tag: anything the caller wants copied into the impact's result."""

    geom: str
    grain: Material
    radius: float
    v_n: float
    wall: Material | None = None
    v_t: float = 0.0
    phase: float = 0.5
    tag: dict = field(default_factory=dict)
    radius_ratio: float = 1.0  # "ss": radius of grain 1 / radius of grain 0
    axis: int = 0  # "ss": 0 (x) or 2 (z)
    centre: tuple | None = None  # "ss": the point midway across the initial gap, m (None: grain 0 at the origin)

    def masses(self):
        """(m_0, m_1) of the two bodies, kg (m_1 = inf for the wall)."""
        m0 = self.grain.density * 4 / 3 * math.pi * self.radius**3
        if self.geom == "sw":
            return m0, math.inf
        return m0, self.grain.density * 4 / 3 * math.pi * (self.radius * self.radius_ratio) ** 3

    def effective(self):
        """(Y*, R*, m*) of the contact (a wall: infinite radius and mass)."""
        if self.geom == "sw":
            return mat.effective_young(self.grain, self.wall), self.radius, self.masses()[0]
        r0, r1 = self.radius, self.radius * self.radius_ratio
        m0, m1 = self.masses()
        if self.radius_ratio == 1.0:
            return mat.effective_young(self.grain, self.grain), 0.5 * self.radius, 0.5 * m0
        return mat.effective_young(self.grain, self.grain), r0 * r1 / (r0 + r1), m0 * m1 / (m0 + m1)

    def hertz(self):
        """(duration s, peak overlap m, peak force N) of the elastic Hertz impact at v_n."""
        y, r, m = self.effective()
        t = mat.hertz_contact_duration(y, r, m, self.v_n)
        d = mat.hertz_peak_overlap(y, r, m, self.v_n)
        return t, d, 4 / 3 * y * math.sqrt(r) * d**1.5


def run_impacts(impacts, dt, normal_force="clamped", damping_map="calibrated", *, device=None, precision=None,
                max_factor=50.0, max_steps=None, every=1, record=False, sliding="elastic_cap", read_forces=True,
                spare_plane=True, refuse=True, **scene_options) -> list[dict]:
    """Integrate every impact (one replica each) until all have separated; one dict per impact.

    device: an OpenCL device (None: the default) or REFERENCE. The run stops when every contact has
    ended or after max_steps steps (default: max_factor x the longest elastic Hertz duration). The
    state is read every `every` steps. Measured: e_measured (the normal relative speed after over
    before, from the free flight two steps after the last contact ended), contact_steps (samples that
    saw overlap > 0), force_steps (of those, the normal force > 0), peak_overlap, peak_force (the
    largest normal force sampled, N), duration (contact time from the zero crossings of the gap,
    interpolated linearly between samples), duration_free_flight (t_out - t_in of the straight free
    flights before and after), and for "sw" v_t_after, v_n_after, omega_after. hertz_* are the elastic
    Hertz values; record=True adds the trace (step, overlap, F_n, F_x on grain 0) of each contact.

    An impact the engine refuses (an InstabilityError) is taken out and the others are run again; its
    dict then holds "refused" (the engine's reason) and NaN measurements (refuse=False: the error is
    raised, with .replica naming the impacts). spare_plane keeps a
    switched-off plane in an all-"ss" scene, so that every impact scene builds the same program.
    """
    todo = list(range(len(impacts)))
    refused = {}
    kw = dict(device=device, precision=precision, max_factor=max_factor, max_steps=max_steps, every=every,
              record=record, sliding=sliding, read_forces=read_forces, spare_plane=spare_plane, **scene_options)
    while True:
        try:
            res = _run_once([impacts[k] for k in todo], dt, normal_force, damping_map, **kw)
            break
        except InstabilityError as exc:
            bad = {int(r) for r in exc.replica} if getattr(exc, "replica", None) else set()
            if not bad or not refuse:
                raise
            for b in bad:
                refused[todo[b]] = exc.reason
            todo = [k for i, k in enumerate(todo) if i not in bad]
            if not todo:
                res = []
                break
    out = [None] * len(impacts)
    for k, r in zip(todo, res, strict=True):
        out[k] = r
    nan = float("nan")
    for k, reason in refused.items():
        t_h, d_h, f_h = impacts[k].hertz()
        out[k] = {"e_measured": nan, "ended": False, "contact_steps": 0, "force_steps": 0, "duration": nan,
                  "duration_free_flight": nan, "peak_overlap": nan, "peak_force": nan, "hertz_duration": t_h,
                  "hertz_peak_overlap": d_h, "hertz_peak_force": f_h, "dt": dt, "refused": reason, **impacts[k].tag}
    return out


def _scene(impacts, dt, normal_force, damping_map, precision, sliding, spare_plane, scene_options):
    mats = []
    for im in impacts:
        for m in (im.grain, im.wall):
            if m is not None and m not in mats:
                mats.append(m)
    wall_mats = []
    for im in impacts:
        if im.geom == "sw" and im.wall not in wall_mats:
            wall_mats.append(im.wall)
    walls = [Plane(name=f"plane{k}", material=mats.index(m), enabled=False) for k, m in enumerate(wall_mats)]
    if not walls and spare_plane:
        walls = [Plane(enabled=False)]
    pos, vel, rad, midx, rep, first = [], [], [], [], [], []
    for k, im in enumerate(impacts):
        g0 = (2.0 + im.phase) * im.v_n * dt
        R = im.radius
        first.append(len(pos))
        if im.geom == "ss":
            R1 = R * im.radius_ratio
            if im.centre is None:  # grain 0 at the origin, +-v/2 for equal grains
                x0 = [0.0, 0.0, 0.0]
                x1 = list(x0)
                x1[im.axis] = R + R + g0 if im.radius_ratio == 1.0 else R + R1 + g0
            else:
                x0, x1 = [float(c) for c in im.centre], [float(c) for c in im.centre]
                x0[im.axis] = x0[im.axis] - R - 0.5 * g0
                x1[im.axis] = x1[im.axis] + R1 + 0.5 * g0
            m0, m1 = im.masses()
            if im.radius_ratio == 1.0 and im.centre is None:
                v0, v1 = 0.5 * im.v_n, -0.5 * im.v_n
            else:
                v0, v1 = im.v_n * m1 / (m0 + m1), -im.v_n * m0 / (m0 + m1)
            pos += [x0, x1]
            vel += [[v0 if c == im.axis else 0.0 for c in range(3)], [v1 if c == im.axis else 0.0 for c in range(3)]]
            rad += [R, R1]
            midx += [mats.index(im.grain)] * 2
            rep += [k, k]
        else:
            pos.append([0.0, 0.0, R + g0])
            vel.append([im.v_t, 0.0, -im.v_n])
            rad.append(R)
            midx.append(mats.index(im.grain))
            rep.append(k)
    scene = Scene(positions=pos, radii=rad, velocities=vel, materials=tuple(mats), material=midx, replica=rep,
                  walls=tuple(walls), gravity=(0, 0, 0), dt=dt, precision=precision, normal_force=normal_force,
                  damping_map=damping_map, sliding=sliding, n_replicas=len(impacts), **scene_options)
    return scene, wall_mats, first


def _run_once(impacts, dt, normal_force, damping_map, *, device, precision, max_factor, max_steps, every, record,
              sliding, read_forces, spare_plane, **scene_options):
    scene, wall_mats, first = _scene(impacts, dt, normal_force, damping_map, precision, sliding, spare_plane,
                                     scene_options)
    if isinstance(device, str) and device == REFERENCE:
        sim = ReferenceRun(scene)
    else:
        from pyclog.core.engine import Simulation

        sim = Simulation(scene, device=device, precision=precision)
    for k, m in enumerate(wall_mats):
        sim.set_wall(k, True, replicas=[i for i, im in enumerate(impacts) if im.geom == "sw" and im.wall == m])

    def step(n):
        try:
            sim.step(n)
        except InstabilityError as exc:  # name the replicas of the grains it names
            exc.replica = sorted({int(scene.replica[g]) for g in exc.grains})
            raise

    n = len(impacts)
    started, ended = np.zeros(n, bool), np.zeros(n, bool)
    contact_steps, force_steps = np.zeros(n, int), np.zeros(n, int)
    peak, fmax = np.zeros(n), np.zeros(n)
    t_in, t_out = np.full(n, np.nan), np.full(n, np.nan)
    is_ss = np.array([im.geom == "ss" for im in impacts])
    i0 = np.array(first)
    i1 = np.where(is_ss, i0 + 1, i0)
    axis = np.array([im.axis if im.geom == "ss" else 2 for im in impacts])
    R0 = np.array([im.radius for im in impacts])
    R1 = np.array([im.radius * im.radius_ratio for im in impacts])
    if max_steps is None:
        max_steps = int(max(max_factor * im.hertz()[0] / dt for im in impacts)) + 20

    # the overlap as each layout's caller has always computed it (the same number to rounding): R0 + R1 - |r|,
    # or the negative of the gap |r| - R0 - R1 for the centre layout
    gap_form = np.array([im.geom == "ss" and im.centre is not None for im in impacts])

    def overlaps(x):
        dist = np.linalg.norm(x[i1] - x[i0], axis=1)
        return np.where(is_ss, np.where(gap_form, -(dist - R0 - R1), R0 + R1 - dist), R0 - x[i0, 2])

    d_prev = overlaps(sim.positions())
    traces = [[] for _ in impacts] if record else None
    h = every * dt
    while sim.step_count < max_steps:
        step(every)
        x = sim.positions()
        delta = overlaps(x)
        if read_forces:
            f = sim.forces()
            fn = np.where(is_ss, f[i1, axis], f[i0, 2])
            fn = np.where(gap_form, np.linalg.norm(f[i0], axis=1), fn)  # head-on: |F| on grain 0 is F_n
        else:
            f, fn = None, np.zeros(n)
        touching = delta > 0
        active = touching & ~ended
        new_start = active & ~started
        new_end = started & ~touching & ~ended
        t_now = sim.step_count * dt
        t_in = np.where(new_start, t_now - h * delta / np.where(delta > d_prev, delta - d_prev, 1.0), t_in)
        t_out = np.where(new_end, np.where(delta < d_prev, t_now + h * delta / np.where(delta < d_prev, d_prev - delta,
                                                                                            1.0), t_now), t_out)
        ended |= new_end
        started |= active
        contact_steps += active
        force_steps += active & (fn > 0)
        peak = np.where(active, np.maximum(peak, delta), peak)
        fmax = np.where(active, np.maximum(fmax, fn), fmax)
        if record:
            for k in np.flatnonzero(active):
                traces[k].append((sim.step_count, float(delta[k]), float(fn[k]), float(f[i0[k], 0]) if read_forces
                                  else float("nan")))
        d_prev = delta
        if ended.all():
            break
    step(2)  # free flight: the velocities are final, even if a kernel saw the contact a step longer
    K = sim.step_count
    x, v, w = sim.positions(), sim.velocities(), sim.angular_velocities()
    out = []
    for k, im in enumerate(impacts):
        if im.geom == "ss":
            a = im.axis
            vsep = float(v[i1[k], a] - v[i0[k], a])
            gap = float(np.linalg.norm(x[i1[k]] - x[i0[k]]) - R0[k] - R1[k])
        else:
            vsep = float(v[i0[k], 2])
            gap = float(x[i0[k], 2] - im.radius)
        g0 = (2.0 + im.phase) * im.v_n * dt
        t_free = K * dt - gap / vsep if vsep > 0 else float("nan")
        t_h, d_h, f_h = im.hertz()
        r = {"e_measured": vsep / im.v_n if ended[k] else float("nan"), "ended": bool(ended[k]),
             "contact_steps": int(contact_steps[k]), "force_steps": int(force_steps[k]),
             "duration": float(t_out[k] - t_in[k]) if ended[k] else float("nan"),
             "duration_free_flight": t_free - g0 / im.v_n, "peak_overlap": float(peak[k]),
             "peak_force": float(fmax[k]) if read_forces else float("nan"),
             "hertz_duration": t_h, "hertz_peak_overlap": d_h, "hertz_peak_force": f_h, "dt": dt, "steps": K,
             **im.tag}
        if im.geom == "sw":
            r.update(v_t_after=float(v[i0[k], 0]), v_n_after=vsep, omega_after=float(w[i0[k], 1]))
        if record:
            r["trace"] = traces[k]
        out.append(r)
    return out
