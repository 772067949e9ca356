"""The measures of the speed/accuracy study, each run on the OpenCL engine and compared with a
reference: the exact model solution where one exists (impacts, a static column, energy), else the
most accurate setting that was run (hopper-level measures, see hopper_measures.py).

Small systems are placed where grains sit in a hopper (``offset``, metres from the outlet centre),
not at the origin: float32 resolves a position x only to ~6e-8 |x|, and that, not the size of the
system, is what limits float32 contacts.
"""

from __future__ import annotations

import math
import time

import numpy as np

from pyclog.core import materials as mat
from pyclog.core.constants import GRAVITY as G
from pyclog.core.engine import Simulation
from pyclog.core.impact import Impact, run_impacts
from pyclog.core.materials import Material
from pyclog.core.scene import Scene
from pyclog.core.walls import Plane
from pyclog.tradeoff.hertz import column_overlaps, hertz_energy, impact_reference


def material_with(base: Material, **changes) -> Material:
    values = {k: getattr(base, k) for k in ("name", "density", "young", "poisson", "restitution", "friction")}
    values.update(changes)
    return Material(**values)


# ---- binary impacts -------------------------------------------------------------------------------
def impacts(material, speeds, dt_rayleigh: float, precision: str, radius: float = 0.5e-3,
            offset=(5e-3, 0.0, 12e-3), radius_ratio: float = 1.0, device=None, normal_force="attractive",
            damping_map="paper", max_contact_factor: float = 60.0, sample_every: int | None = 1,
            peak_force: bool = True) -> list[dict]:
    """Head-on sphere-sphere impacts, one replica per (material, speed), side by side in one Simulation.

    material: a Material, or several that differ only in restitution and friction (one step for all).
    Grain a (radius ``radius``) rises into grain b (radius ``radius * radius_ratio``) along z with
    relative speed v; no gravity. Measured per impact: the restitution (ratio of the relative normal
    speeds after/before), the peak of |F| on a (when peak_force), the contact duration (zero
    crossings of the gap |r_ab| - R_a - R_b interpolated linearly between samples) and the peak
    overlap; each with its relative error against the exact solution of the model
    (hertz.impact_reference). The positions are read every ``sample_every`` steps (1: every step,
    exact for the discrete trajectory; None: about 40 samples per contact, for quick checks).
    """
    materials = list(material) if isinstance(material, list | tuple) else [material]
    base = materials[0]
    ra, rb = radius, radius * radius_ratio
    m_a = base.density * 4 / 3 * math.pi * ra**3
    m_b = base.density * 4 / 3 * math.pi * rb**3
    r_eff, m_eff = ra * rb / (ra + rb), m_a * m_b / (m_a + m_b)
    t_r = mat.rayleigh_time(base, min(ra, rb))
    dt = dt_rayleigh * t_r
    cases = [(k, v) for k in range(len(materials)) for v in speeds]
    # a rises into b along z with zero total momentum, first touch within ~3 steps (gap 2.5 v dt)
    ims = [Impact("ss", materials[k], ra, v, radius_ratio=radius_ratio, axis=2, phase=0.5, centre=offset)
           for k, v in cases]
    refs = [impact_reference(materials[k], r_eff, m_eff, v, normal_force, damping_map) for k, v in cases]
    shortest = min(r.duration for r in refs)
    every = max(int(shortest / dt / 40), 1) if sample_every is None else int(sample_every)
    max_steps = int(max_contact_factor * max(r.duration for r in refs) / dt) + 50
    t0 = time.perf_counter()
    res = run_impacts(ims, dt, normal_force, damping_map, device=device, precision=precision, max_steps=max_steps,
                      every=every, read_forces=peak_force, spare_plane=False, refuse=False, allow_large_dt=True)
    wall = time.perf_counter() - t0
    out = []
    for j, (k, v) in enumerate(cases):
        ref, r = refs[j], res[j]
        done = r["ended"]
        e = r["e_measured"] if done else float("nan")
        dur = r["duration"] if done else float("nan")
        overlap = r["peak_overlap"]
        pf = r["peak_force"] if peak_force else float("nan")
        out.append({
            "speed": v, "dt": dt, "dt_rayleigh": dt_rayleigh, "precision": precision, "young": base.young,
            "restitution_target": materials[k].restitution, "restitution": e, "peak_force": pf,
            "duration": dur, "peak_overlap": overlap, "separated": bool(done),
            "steps_per_contact": ref.duration / dt, "sample_every": every,
            "ref_restitution": ref.restitution, "ref_peak_force": ref.peak_force, "ref_duration": ref.duration,
            "ref_peak_overlap": ref.peak_overlap,
            "err_restitution": abs(e - ref.restitution) / ref.restitution,
            "err_peak_force": abs(pf - ref.peak_force) / ref.peak_force,
            "err_duration": abs(dur - ref.duration) / ref.duration,
            "err_peak_overlap": abs(overlap - ref.peak_overlap) / ref.peak_overlap,
            "wall_s": wall, "steps": r["steps"],
        })
    return out


# ---- a static column: the overlaps of grains at rest under gravity ---------------------------------
def static_column(material: Material, dt_rayleigh: float, precision: str, n: int = 10, radius: float = 0.5e-3,
                  offset=(5e-3, 0.0), floor_z: float = 0.0, duration_rayleigh: float = 400.0, samples: int = 80,
                  device=None) -> dict:
    """n equal grains stacked on a floor (a Plane at z = floor_z) at x, y = offset, started at the
    exact Hertz equilibrium (float64), run for duration_rayleigh Rayleigh times.

    Measured: the time-averaged overlap of every contact against the exact static one (mean and
    largest relative error), the spread of the overlaps in time, and the largest speed, the
    spurious motion of a packing that should stay at rest, as a fraction of sqrt(g d).
    """
    exact = np.array(column_overlaps(material, radius, n))
    z = np.empty(n)
    z[0] = floor_z + radius - exact[0]
    for k in range(1, n):
        z[k] = z[k - 1] + 2 * radius - exact[k]
    pos = np.column_stack([np.full(n, offset[0]), np.full(n, offset[1]), z])
    t_r = mat.rayleigh_time(material, radius)
    dt = dt_rayleigh * t_r
    scene = Scene(positions=pos, radii=radius, materials=(material,), walls=(Plane(point=(0, 0, floor_z)),),
                  dt=dt, allow_large_dt=True)
    sim = Simulation(scene, device=device, precision=precision)
    steps = max(int(duration_rayleigh / dt_rayleigh), samples)
    every = max(steps // samples, 1)
    t0 = time.perf_counter()
    series, vmax = [], 0.0
    done = 0
    while done < steps:
        sim.step(every)
        done += every
        x = sim.positions()[:, 2]
        ov = np.empty(n)
        ov[0] = radius - (x[0] - floor_z)
        ov[1:] = 2 * radius - np.diff(x)
        series.append(ov)
        vmax = max(vmax, float(np.abs(sim.velocities()).max()))
    wall = time.perf_counter() - t0
    series = np.array(series)
    late = series[len(series) // 2:]
    mean = late.mean(axis=0)
    rel = np.abs(mean - exact) / exact
    return {"dt": dt, "dt_rayleigh": dt_rayleigh, "precision": precision, "young": material.young,
            "exact_top_overlap_d": exact[-1] / (2 * radius), "exact_bottom_overlap_d": exact[0] / (2 * radius),
            "err_mean_overlap": float(rel.mean()), "err_max_overlap": float(rel.max()),
            "overlap_spread": float((late.std(axis=0) / exact).max()),
            "spurious_speed": vmax / math.sqrt(G * 2 * radius), "steps": steps, "wall_s": wall}


# ---- an elastic packing: energy over many contacts --------------------------------------------------
def elastic_packing(material: Material, dt_rayleigh: float, precision: str, side: int = 5, radius: float = 0.5e-3,
                    gap: float = 1e-3, speed: float = 0.1, offset=(3e-3, -2.5e-3, 9e-3), duration_rayleigh: float = 400.0,
                    samples: int = 100, seed: int = 0, device=None) -> dict:
    """side^3 grains of an elastic (e = 1, mu = 0) material on a cubic lattice of spacing d (1 + gap)
    in a closed box of six planes, no gravity, random velocities of rms ``speed`` (sqrt(g d) ~ 0.1 m/s
    is the hopper's velocity scale). Energy = kinetic + Hertz elastic (grain-grain and grain-wall),
    evaluated in float64 on the host from the positions and velocities read back.

    Measured: the drift |E(end) - E(0)| / E(0) (the mean over the last tenth of the samples), the
    largest excursion max |E(t) - E(0)| / E(0), and the number of contacts each grain made
    (contact formations seen between samples: a lower bound).
    """
    from scipy.spatial import cKDTree

    elastic = material_with(material, restitution=1.0, friction=0.0)
    rng = np.random.default_rng(seed)
    d = 2 * radius
    a = d * (1 + gap)
    idx = np.arange(side**3)
    lattice = np.column_stack([idx % side, (idx // side) % side, idx // side**2]).astype(float)
    o = np.asarray(offset, float)
    pos = o + (lattice + 0.5) * a
    vel = rng.normal(size=pos.shape) * speed / math.sqrt(3)
    vel -= vel.mean(axis=0)
    lo, hi = o + 0.5 * a - radius - 0.5 * gap * d, o + (side - 0.5) * a + radius + 0.5 * gap * d
    walls = []
    for k in range(3):
        n_lo = [0.0, 0.0, 0.0]
        n_lo[k] = 1.0
        n_hi = [0.0, 0.0, 0.0]
        n_hi[k] = -1.0
        p_lo = [0.0, 0.0, 0.0]
        p_lo[k] = lo[k]
        p_hi = [0.0, 0.0, 0.0]
        p_hi[k] = hi[k]
        walls += [Plane(name=f"lo{k}", point=tuple(p_lo), normal=tuple(n_lo)),
                  Plane(name=f"hi{k}", point=tuple(p_hi), normal=tuple(n_hi))]
    t_r = mat.rayleigh_time(elastic, radius)
    dt = dt_rayleigh * t_r
    scene = Scene(positions=pos, radii=radius, velocities=vel, materials=(elastic,), walls=tuple(walls),
                  gravity=(0, 0, 0), dt=dt, allow_large_dt=True)
    sim = Simulation(scene, device=device, precision=precision)
    m = scene.masses
    y_eff = mat.effective_young(elastic, elastic)

    def energy():
        x, v = sim.positions(), sim.velocities()
        kin = 0.5 * float((m * (v**2).sum(1)).sum())
        pairs = cKDTree(x).query_pairs(d, output_type="ndarray")
        ov = d - np.linalg.norm(x[pairs[:, 0]] - x[pairs[:, 1]], axis=1) if len(pairs) else np.zeros(0)
        u = float(hertz_energy(y_eff, radius / 2, ov).sum())
        ow = np.concatenate([radius - (x - lo), radius - (hi - x)]).ravel()
        u += float(hertz_energy(y_eff, radius, ow).sum())
        touching = {tuple(p) for p, o_ in zip(pairs.tolist(), ov, strict=True) if o_ > 0}
        return kin + u, touching

    e0, contacts = energy()
    steps = max(int(duration_rayleigh / dt_rayleigh), samples)
    every = max(steps // samples, 1)
    t0 = time.perf_counter()
    series, formed, done = [], 0, 0
    while done < steps:
        sim.step(every)
        done += every
        e, now = energy()
        formed += len(now - contacts)
        contacts = now
        series.append(e)
    wall = time.perf_counter() - t0
    series = np.array(series)
    tail = series[-max(len(series) // 10, 1):].mean()
    return {"dt": dt, "dt_rayleigh": dt_rayleigh, "precision": precision, "young": material.young,
            "err_energy_drift": abs(tail - e0) / e0, "energy_drift_signed": (tail - e0) / e0,
            "err_energy_excursion": float(np.abs(series - e0).max() / e0),
            "contacts_per_grain": 2.0 * formed / len(pos), "steps": steps, "wall_s": wall,
            "n_grains": len(pos)}


# ---- sliding to rolling: a sphere launched along a floor -----------------------------------------
def slide_to_roll(material: Material, dt_rayleigh: float, precision: str, speed: float = 0.05, radius: float = 0.5e-3,
                  offset=(5e-3, 0.0, 0.0), device=None, extra_time: float = 2.0,
                  min_rayleigh: float = 600.0) -> dict:
    """A sphere resting on a floor (at its static Hertz overlap) is launched horizontally at ``speed``
    with no spin. Friction turns sliding into rolling after t = 2 v0 / (7 mu g), at v = 5/7 v0 and
    w = v / R, whatever mu > 0 (angular momentum about the contact point is conserved, I = 2/5 m R^2);
    with mu = 0 it slides on at v0 without spin. Run for extra_time x that time (0.01 s for mu = 0), at
    least min_rayleigh Rayleigh times; v and w are averaged over the last quarter of the run.
    """
    mu = material.friction
    overlap = column_overlaps(material, radius, 1)[0]
    pos = [[offset[0], offset[1], offset[2] + radius - overlap]]
    t_r = mat.rayleigh_time(material, radius)
    dt = dt_rayleigh * t_r
    scene = Scene(positions=pos, radii=radius, velocities=[[speed, 0, 0]], materials=(material,),
                  walls=(Plane(point=(0, 0, offset[2])),), dt=dt, allow_large_dt=True)
    sim = Simulation(scene, device=device, precision=precision)
    t_roll = 2 * speed / (7 * mu * G) if mu > 0 else 0.01
    # long enough to roll, and for the tangential spring's oscillation (sticking) to be averaged out
    steps = int(max(extra_time * t_roll / dt, min_rayleigh / dt_rayleigh)) + 10
    sim.step(int(0.75 * steps))
    v_s, w_s = [], []
    every = max(steps // 100, 1)
    for _ in range(25):
        sim.step(every)
        v_s.append(sim.velocities()[0])
        w_s.append(sim.angular_velocities()[0])
    v, w, x = np.mean(v_s, axis=0), np.mean(w_s, axis=0), sim.positions()[0]
    return {"mu": mu, "dt": dt, "steps": sim.step_count, "t_roll": t_roll, "speed": float(v[0]), "spin": float(w[1]),
            "v_ratio": float(v[0] / speed), "roll_ratio": float(w[1] * radius / v[0]) if v[0] else float("nan"),
            "height": float(x[2] - offset[2]), "vz": float(v[2]), "features": sim.features}
